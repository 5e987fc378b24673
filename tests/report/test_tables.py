"""The text tables (what a person reads)."""

from __future__ import annotations

from roa_cli.report.bounds import Bound, BoundTable
from roa_cli.report.tables import bound_table, compare_table, fmt, sweep_table
from roa_cli.sweep import FamilyAt, SweepPoint, SweepResult


def _table():
    return BoundTable("s", "quotient", [
        Bound("primary", "cos", 0.65, True, "simulated: diverged", {"p": [-0.46, 1e-17]}),
        Bound("secondary", "constant", 0.503, True, "re-simulated: non-convergent",
              {"t_min": 36.05, "p": [0.45, 0.78]}),
        Bound("secondary", "jump", 0.4, False, "re-simulation converged: not a bound"),
        Bound("limit-cycle", "branch 5", 0.507, True, "collocation", {"period": 7.4})],
        {"equilibria": "no /bifurcation group"})


def test_fmt():
    assert fmt(None) == "none" and fmt(float("nan")) == "none" and fmt(0.5) == "0.5000"


def test_bound_table_rows_and_combined_line():
    text = bound_table(_table(), "title").splitlines()
    assert text[0] == "title"
    row = [ln for ln in text if ln.startswith("primary")][0]
    assert "0.6500" in row and "verified" in row and "p = (-0.46, 0)" in row
    jump = [ln for ln in text if " jump " in ln][0]
    assert "unverified" in jump
    assert "R_hat = 0.503: the smallest verified bound, from secondary (constant, " \
           "p = (0.45, 0.78), t_min = 36.05)" in text
    assert text[-1] == "  absent: equilibria: no /bifurcation group"


def test_sweep_table_columns():
    pts = [SweepPoint(1.0, "bounded", True, 0, families={"c": FamilyAt("c", 1.2, None, 1.1,
                                                                       3.0, True)}),
           SweepPoint(3.0, "unstable", False, 2, reason="x"),
           SweepPoint(5.0, "bounded", True, 0, families={"c": FamilyAt("c", 0.4, None, 0.3,
                                                                       1.0, False)})]
    sw = SweepResult("tau", ("c",), pts, secondary=True)
    lines = sweep_table(sw, {1.0: 0.9, 3.0: None, 5.0: 0.35}).splitlines()
    assert lines[0].split() == ["tau", "status", "R_hat", "c", "R_hat_T", "c", "R_hat_LC"]
    assert lines[1].split() == ["1", "bounded", "1.2000", "1.1000", "0.9000"]
    assert lines[2].split() == ["3", "unstable", "none", "none", "none"]
    assert lines[3].split() == ["5", "bounded", "0.4000", "0.3000*", "0.3500"]
    assert lines[-1] == "unstable equilibrium (no bound) at tau = 3"


def test_compare_table():
    a, b = _table(), BoundTable("t", "pc", [Bound("primary", "cos", 0.7, True, "")], {})
    lines = compare_table(["A", "B"], [a, b]).splitlines()
    assert lines[1].split() == ["primary", "cos", "0.6500", "0.7000"]
    assert [ln for ln in lines if " jump " in ln][0].split()[-2:] == ["0.4000*", "-"]
    assert lines[-3].split() == ["R_hat", "0.5030", "0.7000"]
    assert lines[-2].split() == ["norm", "quotient", "pc"]
