"""roa test's library side: one initial function of the cubic study (R_X = 1 exactly)."""

from __future__ import annotations

import math

import pytest

from roa_cli.errors import ExpressionError, InputError, StoreMismatchError
from roa_cli.probe import best_bound, parse_phi, probe
from roa_cli.report.figures import plot_probe
from roa_cli.study.load import load_study
from tests.report._runs import write_study
from tests.report.conftest import cubic_run, scan_only  # noqa: F401 (the shared run files)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return load_study(write_study(tmp_path_factory.mktemp("probe")))


@pytest.mark.parametrize("p, verdict", [(0.9, "converged"), (-0.99, "converged"),
                                         (1.01, "diverged"), (-1.2, "diverged")])
def test_verdict_on_either_side_of_the_exact_boundary(study, p, verdict):
    res = probe(study, parse_phi(study, [f"x1={p}"]), backend="numpy")
    assert res.verdict == verdict and res.converged == (verdict == "converged")
    assert res.norm == abs(p)                      # ||[p, 0]||_PC, states not given are 0
    assert res.phi == {"x1": str(p), "x2": "0"}
    assert 0 < res.t_decided < 60


def test_norm_is_the_sup_over_the_whole_history(study):
    res = probe(study, parse_phi(study, ["x1=0.3*cos(pi*theta)", "x2=0.4*sin(pi*theta/2)"]),
                backend="numpy")
    # sup over theta in [-1, 0] of sqrt(0.09 cos^2 + 0.16 sin^2(pi theta / 2)): at theta = -1
    assert math.isclose(res.norm, 0.5, rel_tol=1e-10)
    assert res.verdict == "converged"


def test_parse_errors(study):
    with pytest.raises(InputError, match="not a state"):
        parse_phi(study, ["y=1"])
    with pytest.raises(InputError, match="twice"):
        parse_phi(study, ["x1=1", "x1=2"])
    with pytest.raises(InputError, match="STATE=EXPR"):
        parse_phi(study, ["x1"])
    with pytest.raises(ExpressionError):
        parse_phi(study, ["x1=__import__('os')"])
    with pytest.raises(ExpressionError):
        parse_phi(study, ["x1=x2"])                 # states are not allowed in phi


def test_best_bound_and_a_new_smaller_bound(study, scan_only, cubic_run):
    best = best_bound(str(scan_only), study)        # primary only: R_hat in (1, 1.001]
    assert best["source"] == "primary" and 1.0 < best["R_hat"] <= 1.001
    p = 1.0 + (best["R_hat"] - 1.0) / 2             # non-convergent, below the bound
    res = probe(study, parse_phi(study, [f"x1={p!r}"]), backend="numpy", best=best)
    assert res.verdict == "diverged" and res.below_best and res.new_bound
    full = best_bound(str(cubic_run), study)       # with the equilibria: exactly 1
    assert full["source"] == "equilibria" and abs(full["R_hat"] - 1.0) < 1e-12
    res = probe(study, parse_phi(study, ["x1=0.5"]), backend="numpy", best=full)
    assert res.below_best and not res.new_bound
    assert res.to_json()["below_best_bound"] is True


def test_best_bound_refuses_another_study(tmp_path, scan_only):
    other = load_study(write_study(tmp_path, open(write_study(tmp_path)).read()
                                   .replace("a: -1", "a: -2"), "other.yaml"))
    with pytest.raises(StoreMismatchError):
        best_bound(str(scan_only), other)


def test_plot(study, tmp_path):
    res = probe(study, parse_phi(study, ["x1=0.5"]), backend="numpy",
                best={"R_hat": 1.0, "source": "equilibria", "name": "e"})
    path = tmp_path / "t.png"
    plot_probe(res, str(path), states=study.system.states, space="pc", converged_below=1e-3,
               escaped_above=2.0)
    assert path.stat().st_size > 1000
