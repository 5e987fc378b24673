"""ex:swingEq part (iii): primary initial functions of the delayed swing equation at tau = 20.

The paper: the four families phi_2^1..phi_2^4 (constant, jump, cos, sin; phi_1 = p1, the
Q-norm eq:QNorm_PC) scanned in a star-like scheme (fig:p1_p2_plane) give
min_k R_hat^k_Q = R_hat^3_Q = 0.65, the cos family. That is the first non-convergent modulus
of a march in steps of 0.05; `roa scan` bisects each ray's bracket to 1e-3 below it, so its
bound lies in (0.60, 0.65] (docs/results-swing.md: 0.6344 with 72 rays).

Fast test (make test): 8 rays, the constant and cos families, the study's own t_end = 2000
(3 to 6 s; t_end = 1000 gives the same simulated points and bounds, 500 too for these rays,
but it saves nothing). The eight directions k * 45 deg are among the 72 of the full scan and a
ray's march and bisection see only its own verdicts (batch invariance, docs/engine.md), so each
8-ray bound is the full scan's per-ray crossing on one of those rays: cos 0.6484 at 225 deg,
constant 0.6953 at 270 deg. The bands asserted, and why:

- cos in (0.60, 0.65]: the march's first non-convergent modulus on the best ray is 0.65 (the
  paper's reading); bisection stays inside the last step (0.60, 0.65];
- constant in (0.65, 0.70]: above the cos family (the paper: the minimum is cos), and at most
  its own 0.05 reading 0.70.

Both brackets of the best cos ray are checked with an independent integration (scipy DOP853 by
the method of steps, nothing of roa's engine). Reproductions (make reproduce, about 2 minutes):
the full 72-ray scan of four families, and the 101 x 101 grid of the constant family
(fig:DOA_pixel_const). ROA_SWING_RUN=path reuses a finished 72-ray scan (read only).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from roa_cli.scan.run import run_scan
from roa_cli.store.trajectories import read_index
from roa_cli.study.load import load_study

SWING = Path(__file__).resolve().parents[2] / "studies" / "swing.yaml"
FOUR = ["constant", "jump", "cos", "sin"]
STEP = 0.05                  # the study's scan.step, the paper's march
PAPER_MIN = 0.65             # min_k R_hat^k_Q = R_hat^3_Q (ex:swingEq (iii))
NC = ("diverged", "escaped")


# --- an independent integrator ---------------------------------------------------------------

def swing_mos(p1: float, phi2, a=0.05, at=0.125, w=0.5, tau=20.0, t_end=2000.0,
              blow=1e3, rtol=1e-10, atol=1e-12) -> tuple[str, float]:
    """eq:delayedSwingEq from phi = (p1, phi2(theta)) by the method of steps: scipy's DOP853
    on [k tau, (k + 1) tau], the delayed x2 from phi2 on the first interval and from the
    previous interval's dense output after it (every breakpoint of a smooth phi2 is a
    multiple of tau, an interval end). Verdicts by the engine's rules, checked at interval
    ends: diverged when |x_i| > blow, converged when ||x_t||_Q = sqrt(x1(t)^2 +
    sup_[t - tau, t] x2^2) < 1e-3, at t_end escaped (>= 2) or undecided."""
    ye = math.asin(w)

    def big(t, y):
        return max(abs(y[0]), abs(y[1])) - blow

    big.terminal = True
    lag = phi2                      # x2(s) for s = t - tau: phi2 on [-tau, 0], then dense
    y = np.array([p1, phi2(0.0)])
    r = math.inf
    for k in range(int(round(t_end / tau))):
        t0 = k * tau

        def f(t, y, lag=lag):
            return [y[1], -a * y[1] - at * lag(t - tau) + w - math.sin(y[0] + ye)]

        sol = solve_ivp(f, (t0, t0 + tau), y, method="DOP853", rtol=rtol, atol=atol,
                        dense_output=True, events=big)
        if sol.status == 1 or not np.all(np.isfinite(sol.y)):
            return "diverged", float(sol.t[-1])
        y = sol.y[:, -1]
        grid = np.linspace(t0, t0 + tau, 4001)
        sup2 = max(float(np.max(np.abs(sol.sol(grid)[1]))), float(np.max(np.abs(sol.y[1]))))
        r = math.hypot(y[0], sup2)
        if r < 1e-3:
            return "converged", t0 + tau
        lag = (lambda s, d=sol.sol: float(d(s)[1]))
    return ("escaped" if r >= 2.0 else "undecided"), t_end


def cos_phi2(p2: float, tau: float = 20.0):
    """phi_2^3(theta; p2) = p2 cos(4 pi / tau theta), theta in [-tau, 0] (fig:ROA_pixel)."""
    om = 4 * math.pi / tau
    return lambda th: p2 * math.cos(om * th)


# --- reading a run file -----------------------------------------------------------------------

def rays_of(f, family: str, pass_name: str = "pass0") -> dict:
    g = f["scan"][family]["rays"][pass_name]
    d = g["direction"][...]
    return {"direction": d, "angle": np.degrees(np.arctan2(d[:, 1], d[:, 0])),
            "lo": g["last_convergent"][...], "hi": g["first_nonconvergent"][...]}


def march_reading(f, family: str, nrays: int) -> np.ndarray:
    """Per ray: the smallest non-convergent modulus on the march k * STEP (pass 0), the value
    the paper reads; NaN where the ray stayed convergent."""
    idx = read_index(f["scan"][family])
    k = idx.modulus / STEP
    on = (idx.pass_ == 0) & (np.abs(k - np.round(k)) < 1e-9) & np.isin(idx.verdict, NC)
    out = np.full(nrays, np.nan)
    for r in range(nrays):
        s = on & (idx.ray == r)
        if s.any():
            out[r] = idx.modulus[s].min()
    return out


# --- fast: 8 rays, two families ----------------------------------------------------------------

@pytest.fixture(scope="module")
def eight(tmp_path_factory):
    path = tmp_path_factory.mktemp("swing8") / "swing8.h5"
    res = run_scan(load_study(SWING), path, families=["constant", "cos"], rays=8)
    with h5py.File(path, "r") as f:
        rays = {fam: rays_of(f, fam) for fam in ("constant", "cos")}
        march = {fam: march_reading(f, fam, 8) for fam in ("constant", "cos")}
    return res, rays, march


def test_eight_rays_cos_below_constant_in_their_bands(eight):
    res, _, _ = eight
    R = {b.family: b.R_hat for b in res.bounds}
    assert res.best.family == "cos"
    assert R["cos"] < R["constant"]
    assert 0.60 < R["cos"] <= PAPER_MIN
    assert PAPER_MIN < R["constant"] <= 0.70


def test_eight_rays_bisected_below_the_march_reading(eight):
    res, rays, march = eight
    for fam, r in rays.items():
        fin = np.isfinite(r["hi"])
        assert fin.all(), fam                       # every ray leaves the basin before |p| = 3
        assert np.all(r["hi"] - r["lo"] <= 1e-3 + 1e-12), fam
        # the bisected crossing lies inside the march step that found it
        assert np.all(r["hi"] <= march[fam] + 1e-12), fam
        assert np.all(r["hi"] > march[fam] - STEP), fam
        assert np.allclose(np.ceil(r["hi"] / STEP - 1e-9) * STEP, march[fam]), fam
    # the paper's number is the cos family's reading off the 0.05 march
    assert np.nanmin(march["cos"]) == pytest.approx(PAPER_MIN, abs=1e-12)
    b = {x.family: x for x in res.bounds}["cos"]
    assert b.R_hat < np.nanmin(march["cos"])


def test_best_cos_bracket_agrees_with_an_independent_method_of_steps(eight):
    _, rays, _ = eight
    r = rays["cos"]
    i = int(np.nanargmin(r["hi"]))
    d = r["direction"][i]
    assert r["angle"][i] == pytest.approx(-135.0)
    for m, want in ((r["lo"][i], ("converged",)), (r["hi"][i], NC)):
        p1, p2 = m * d
        got, _ = swing_mos(p1, cos_phi2(p2))
        assert got in want, (m, got)


# --- reproductions ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def full(tmp_path_factory):
    path = os.environ.get("ROA_SWING_RUN")
    res = None
    if not path:
        path = tmp_path_factory.mktemp("swing72") / "swing72.h5"
        res = run_scan(load_study(SWING), path, families=FOUR)
    with h5py.File(path, "r") as f:
        R = {fam: float(f["scan"][fam].attrs["R_hat"]) for fam in FOUR}
        rays = {fam: rays_of(f, fam) for fam in FOUR}
        march = {fam: march_reading(f, fam, rays[fam]["hi"].size) for fam in FOUR}
        best = str(f["scan"].attrs["R_hat_family"])
    return res, R, rays, march, best


@pytest.mark.reproduce
def test_full_scan_cos_attains_the_minimum(full):
    _, R, rays, _, best = full
    assert all(r["hi"].size == 72 for r in rays.values())
    assert best == "cos" and min(R, key=R.get) == "cos"
    assert 0.60 <= R["cos"] <= 0.66
    # each family's bound is a bisected crossing: its bracket is narrower than 1e-3
    for fam, r in rays.items():
        i = int(np.nanargmin(r["hi"]))
        assert R[fam] == pytest.approx(r["hi"][i], abs=1e-12), fam
        assert 0 < r["hi"][i] - r["lo"][i] <= 1e-3 + 1e-12, fam


@pytest.mark.reproduce
def test_full_scan_reads_065_off_the_05_march(full):
    _, R, rays, march, _ = full
    reading = {fam: float(np.nanmin(m)) for fam, m in march.items()}
    assert min(reading, key=reading.get) == "cos"
    assert reading["cos"] == pytest.approx(PAPER_MIN, abs=1e-12)
    for fam, r in rays.items():
        fin = np.isfinite(r["hi"])
        assert np.allclose(np.ceil(r["hi"][fin] / STEP - 1e-9) * STEP, march[fam][fin]), fam
    # bisection lands below the grid value, by less than one step
    assert PAPER_MIN - STEP < R["cos"] < PAPER_MIN


@pytest.mark.reproduce
def test_eight_rays_are_the_full_scans_rays(full, eight):
    """Rays are independent: the 8-ray scan's brackets are the 72-ray scan's on rays 0, 9, ..."""
    _, _, rays72, _, _ = full
    _, rays8, _ = eight
    for fam in ("constant", "cos"):
        np.testing.assert_allclose(rays8[fam]["direction"], rays72[fam]["direction"][::9],
                                   atol=1e-12)
        np.testing.assert_array_equal(rays8[fam]["lo"], rays72[fam]["lo"][::9])
        np.testing.assert_array_equal(rays8[fam]["hi"], rays72[fam]["hi"][::9])


@pytest.mark.reproduce
def test_full_scan_argmin_confirmed_by_an_independent_method_of_steps(full):
    _, R, rays, _, _ = full
    r = rays["cos"]
    i = int(np.nanargmin(r["hi"]))
    for m, want in ((r["lo"][i], ("converged",)), (r["hi"][i], NC)):
        p1, p2 = m * r["direction"][i]
        got, _ = swing_mos(p1, cos_phi2(p2))
        assert got in want, (m, got)


@pytest.mark.reproduce
def test_grid_101_of_the_constant_family(tmp_path, full):
    _, R, _, _, _ = full
    path = tmp_path / "grid.h5"
    res = run_scan(load_study(SWING), path, families=["constant"], scheme="grid")
    assert res.trajectories == 101 * 101
    with h5py.File(path, "r") as f:
        idx = read_index(f["scan"]["constant"])
    assert len(idx) == 101 * 101
    axis = np.linspace(-1.5, 1.5, 101)
    np.testing.assert_array_equal(np.unique(idx.p[:, 0]), axis)
    np.testing.assert_array_equal(np.unique(idx.p[:, 1]), axis)
    assert not np.any(idx.verdict == "failed")
    # ||phi||_Q = |p| for the constant family (eq:QNorm_EuclideanNorm)
    np.testing.assert_allclose(idx.norm, np.hypot(idx.p[:, 0], idx.p[:, 1]), rtol=1e-12)
    nc = np.isin(idx.verdict, NC)
    grid_min = float(idx.norm[nc].min())
    assert res.best.R_hat == pytest.approx(grid_min)
    # the grid spacing is 0.03: its smallest non-convergent norm is within a grid diagonal of
    # the star's crossing; the origin's neighbourhood converges
    assert abs(grid_min - R["constant"]) < 0.03 * math.sqrt(2)
    assert np.all(idx.verdict[idx.norm < 0.6] == "converged")
