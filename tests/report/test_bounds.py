"""The bound table: every bound with its status, the combined R_hat = smallest verified one."""

from __future__ import annotations

import h5py

from roa_cli.report.bounds import Bound, BoundTable, collect


def test_cubic_run_combines_to_the_exact_radius(cubic):
    table = collect(cubic)
    # R_X = 1 exactly; the equilibria x1 = +-1 give it exactly, the simulations from above
    assert abs(table.R_hat - 1.0) < 1e-12
    best = table.best()
    assert best.source == "equilibria" and abs(abs(best.attained_by["x"][0]) - 1) < 1e-12
    src = table.sources()
    assert set(src) == {"primary", "secondary", "limit_cycle", "equilibria"}
    assert 1.0 < src["primary"] <= 1.001 and 1.0 < src["secondary"] <= 1.001
    assert src["limit_cycle"] is None
    assert all(b.verified for b in table.rows if b.value is not None)
    assert "limit-cycle" in table.absent and "primary" not in table.absent
    js = table.to_json()
    assert js["R_hat"] == table.R_hat and js["attained_by"]["source"] == "equilibria"
    assert {b["source"] for b in js["bounds"]} == {"primary", "secondary", "equilibria"}


def test_scan_only_file_names_what_is_missing(scan_only):
    with h5py.File(scan_only, "r") as f:
        table = collect(f)
    assert 1.0 < table.R_hat <= 1.001 and table.best().source == "primary"
    assert set(table.absent) == {"secondary", "limit-cycle", "equilibria"}
    assert "roa secondary" in table.absent["secondary"]


def _table(rows):
    return BoundTable("s", "pc", rows, {})


def test_unverified_bounds_are_listed_but_not_used():
    rows = [Bound("primary", "a", 0.9, True, ""),
            Bound("secondary", "a", 0.5, False, "re-simulation converged"),
            Bound("limit-cycle", "branch 0", 0.7, True, ""),
            Bound("equilibria", "e", None, False, "none")]
    t = _table(rows)
    assert t.R_hat == 0.7 and t.best().source == "limit-cycle"
    assert t.sources() == {"primary": 0.9, "secondary": None, "limit_cycle": 0.7,
                           "equilibria": None}


def test_no_bound_is_null_never_a_number():
    t = _table([Bound("primary", "a", None, False, "no non-convergent function")])
    assert t.R_hat is None and t.best() is None
    assert t.to_json()["R_hat"] is None and t.to_json()["attained_by"] is None
    assert _table([]).sources() == {"primary": None, "secondary": None, "limit_cycle": None,
                                    "equilibria": None}
