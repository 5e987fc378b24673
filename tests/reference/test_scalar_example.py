"""ex:scalarExample: x' = -x - x(t - tau) + x^3, four families, tau = 1 and tau = 5.

The paper reads R_hat(Phi) = 1.1 at tau = 1 and 0.4 at tau = 5 off a 0.1 grid; bisection gives
the critical |p| of each family to 1e-3. Each crossing found by `roa scan` is checked with an
independent method-of-steps integration (scipy) just below and just above it.
"""

import math

import h5py
import numpy as np
import pytest

from roa_cli.scan.run import run_scan
from roa_cli.study.load import load_study

from .mos import method_of_steps

PHI = {  # the families of the study files, as plain functions of (theta, p, tau)
    "constant": lambda th, p, tau: p,
    "linear_increasing": lambda th, p, tau: p * (th + tau) / tau,
    "jump": lambda th, p, tau: p if th == 0 else 0.0,
    "linear_decreasing": lambda th, p, tau: p * th / tau,
}


@pytest.fixture(scope="module", params=[1, 5])
def scanned(request, tmp_path_factory):
    tau = request.param
    study = load_study(f"studies/scalar_tau{tau}.yaml")
    path = tmp_path_factory.mktemp("scalar") / f"tau{tau}.h5"
    res = run_scan(study, path)
    crossings = {}
    with h5py.File(path, "r") as f:
        for fam in PHI:
            r = f["scan"][fam]["rays/pass0"]
            crossings[fam] = [(float(d[0]), float(lo), float(hi)) for d, lo, hi in
                              zip(r["direction"][...], r["last_convergent"][...],
                                  r["first_nonconvergent"][...])]
    return tau, res, crossings


def test_paper_values_on_a_01_grid(scanned):
    tau, res, _ = scanned
    grid_value = math.ceil(res.best.R_hat * 10 - 1e-9) / 10
    assert grid_value == {1: 1.1, 5: 0.4}[tau]
    assert res.best.R_hat < grid_value          # bisection is below the grid reading


def test_the_papers_statements_on_families(scanned):
    tau, res, _ = scanned
    R = {b.family: b.R_hat for b in res.bounds}
    if tau == 1:
        assert min(R, key=R.get) == "jump"                 # smallest attracted set
        # linear decreasing: convergent much further out than the others (the paper tested
        # only up to where all its functions converged)
        assert R["linear_decreasing"] > 2.5
    else:
        assert max(R, key=R.get) == "jump"                 # the largest attracted set
        assert R["linear_decreasing"] < 1.0


def test_both_signs_bisected_to_tolerance(scanned):
    tau, _, crossings = scanned
    for fam, rays in crossings.items():
        assert {d for d, _, _ in rays} == {1.0, -1.0}
        for _, lo, hi in rays:
            assert 0 < hi - lo <= 1e-3
        # the equation is odd: both signs cross at the same modulus
        assert rays[0][2] == pytest.approx(rays[1][2], abs=1e-3)


def test_crossings_agree_with_an_independent_method_of_steps(scanned):
    tau, _, crossings = scanned
    f = lambda x, xd: -x - xd + x ** 3
    for fam, rays in crossings.items():
        _, lo, hi = rays[0]
        for p, want in ((lo - 3e-3, "converged"), (hi + 3e-3, "diverged")):
            phi = lambda s, p=p: PHI[fam](s, p, tau)
            _, _, got = method_of_steps(f, phi, p if fam != "linear_decreasing" else 0.0, tau,
                                        t_end={1: 100.0, 5: 1000.0}[tau])
            assert got == want, (fam, p)
