"""``roa test STUDY --phi x1=EXPR --phi x2=EXPR [--run RUN.h5] [--plot FILE]`` (R1)."""

from __future__ import annotations

import pytest

from tests.report._runs import cached_run, write_study

FIELDS = {"converged", "verdict", "norm", "t_decided"}


@pytest.mark.parametrize("x1, x2, converged", [("0", "-0.5", True), ("0.45", "0.78", False)])
def test_swing_acceptance(roa, studies, x1, x2, converged):
    # constant initial functions of ex:swingEq at tau = 20: (0, -0.5) converges, the red point
    # (0.45, 0.78) of fig:ROA_pixel and fig:p1_p2_plane does not (t_num shortened to 600:
    # the first converges at t = 557.2)
    result = roa("test", studies / "swing.yaml", "--phi", f"x1={x1}", "--phi", f"x2={x2}",
                 "--t-end", "600", "--backend", "numpy", "--json")
    assert result.exit_code == 0, result.stderr
    data = result.json
    assert FIELDS <= set(data)
    assert data["converged"] is converged
    assert data["verdict"] == ("converged" if converged else "escaped")
    assert abs(data["norm"] - (float(x1) ** 2 + float(x2) ** 2) ** 0.5) < 1e-12
    assert data["best_bound"] is None and data["below_best_bound"] is None


def test_below_best_bound_from_a_run(roa, tmp_path_factory, tmp_path):
    run = cached_run(tmp_path_factory)
    study = write_study(tmp_path)
    result = roa("test", study, "--phi", "x1=0.5*cos(pi*theta)", "--run", run,
                 "--plot", tmp_path / "t.svg", "--backend", "numpy", "--json")
    assert result.exit_code == 0, result.stderr
    data = result.json
    assert data["converged"] is True and data["norm"] == 0.5
    assert data["best_bound"]["source"] == "equilibria"
    assert abs(data["best_bound"]["R_hat"] - 1) < 1e-12
    assert data["below_best_bound"] is True and data["new_bound"] is False
    assert (tmp_path / "t.svg").exists() and data["plot"] == str(tmp_path / "t.svg")
    text = roa("test", study, "--phi", "x1=1.2", "--run", run, "--backend", "numpy")
    assert text.exit_code == 0
    assert "verdict: diverged" in text.stdout and "not below the best known bound" in \
        text.stdout


def test_bad_input(roa, studies, tmp_path_factory):
    swing = studies / "swing.yaml"
    r = roa("test", swing, "--phi", "x3=1", "--json")
    assert r.exit_code == 2 and "not a state" in r.stderr and r.stdout == ""
    r = roa("test", swing, "--phi", "x1=import os")
    assert r.exit_code == 2
    r = roa("test", swing, "--phi", "x1=0", "--plot", "out.gif")
    assert r.exit_code == 2 and "--plot" in r.stderr
    r = roa("test", swing, "--phi", "x1=0", "--run", cached_run(tmp_path_factory))
    assert r.exit_code == 2 and "another study" in r.stderr
    r = roa("test", swing)
    assert r.exit_code == 2                            # --phi is required
