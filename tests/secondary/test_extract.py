"""Extraction: row minima of the stored r(t_k), and the rebuilt minimising states x_{t_min}."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from roa_cli.dde.initial import HistoryTable
from roa_cli.norms import PCNorm
from roa_cli.secondary.extract import row_minima, state_segment
from roa_cli.store import trajectories
from roa_cli.store.trajectories import SampleReader, TrajectorySet, read_index

from .conftest import exact_x, phi_exact

FAMILIES = ("constant", "ramp", "jump")


# ---- row minima ------------------------------------------------------------------------------

def _brute_force(group, rows):
    reader = SampleReader(group)
    r_min, k_min = [], []
    for row in rows:
        t, _, r = reader.samples(int(row))
        r = np.where(np.isnan(r), np.inf, r)
        k = int(np.argmin(r))
        r_min.append(r[k])
        k_min.append(int(round(t[k] / reader.dt)))
    return np.array(r_min), np.array(k_min)


def test_row_minima_agree_with_a_brute_force_scan_of_each_trajectory(scanned_file):
    """The minima kept at full precision during the scan against the stored r(t_k), which
    is log r quantised to quanta[-1] (relative error at most half of it)."""
    with h5py.File(scanned_file, "r") as f:
        for name in FAMILIES:
            g = f["scan"][name]
            q = float(g.attrs["quanta"][-1])
            rows = np.arange(len(read_index(g)))[::-1]          # any order
            r_min, k_min = row_minima(g, rows)
            want_r, want_k = _brute_force(g, rows)
            assert np.all(np.abs(r_min - want_r) <= r_min * q / 2 * 1.001)
            reader = SampleReader(g)
            for row, k, rm in zip(rows, k_min, r_min):
                _, _, r = reader.samples(int(row))
                assert abs(r[k] - rm) <= rm * q / 2 * 1.001


def test_row_minima_combine_pieces_and_take_the_first_minimum(tmp_path, monkeypatch):
    """A trajectory written in several pieces (early spills), ties resolved to the earliest t,
    a row without samples, and rows that are not asked for."""
    monkeypatch.setattr(trajectories, "_FLUSH_SAMPLES", 4)
    monkeypatch.setattr(trajectories, "_PIECE_MAX", 4)     # early spills end on piece bounds
    with h5py.File(tmp_path / "set.h5", "w") as f:
        ts = TrajectorySet(f.create_group("s"), 1, 1, 0.5)
        ts.expect([0, 1, 2], [[0.0], [1.0], [2.0]], [1.0, 1.0, 1.0], [0] * 3, [-1] * 3,
                  [0] * 3, [0.0] * 3)
        r0 = np.array([5.0, 4.0, 3.0, 2.0, 3.0, 1.5, 9.0, 1.5, 7.0, 8.0, 1.5, 6.0])
        r1 = np.array([np.nan, 0.5, 0.25, 0.75])
        for k0 in range(0, 12, 3):                          # chunks of 3 samples
            ids = np.array([0, 1])
            x = np.zeros((2, 3, 1))
            r = np.full((2, 3), np.nan)
            r[0] = r0[k0:k0 + 3]
            counts = np.array([3, 0])
            if k0 == 0:
                r[1] = r1[:3]
                counts[1] = 3
            if k0 == 3:
                r[1, 0] = r1[3]
                counts[1] = 1
            ts.chunk(ids, k0, counts, x, r)
        ts.verdicts([0, 1, 2], ["diverged"] * 3, np.zeros(3), ["", "", ""], np.zeros(3),
                    np.zeros(3))
        ts.flush()
        g = f["s"]
        assert (g["pieces/traj"][...] == 0).sum() >= 2      # really in several pieces
        r_min, k_min = row_minima(g, [2, 0, 1])
    assert r_min[1] == 1.5 and k_min[1] == 5                # first of three equal minima
    assert r_min[2] == 0.25 and k_min[2] == 2               # NaN counts as +inf
    assert r_min[0] == np.inf and k_min[0] == -1            # no samples


# ---- the delay-free limit: the known answer --------------------------------------------------

def _expected_sampled_minimum(family, p, n_samples, dt=0.05, tau=1.0):
    """min_k r(t_k) with r as the engine samples it (sup over the window's samples and the
    exact sup of phi on the window's part before 0), for the exact solution."""
    k = np.arange(n_samples)
    t = k * dt
    x = np.abs(exact_x(p, t))
    ok = np.isfinite(x)
    L = int(round(tau / dt))
    r = x.copy()                          # |x| increases: the window's sample max is |x(t_k)|
    for j in range(min(L, n_samples)):    # windows that start before 0
        s = t[j] - tau
        th = np.linspace(s, 0.0, 2001)[:-1]
        r[j] = max(r[j], np.max(np.abs(phi_exact(family, p, th))), abs(p))
    return np.min(r[ok])


def test_every_nonconvergent_minimum_is_at_least_one_and_the_best_approach_one(secondary_file):
    path, res = secondary_file
    with h5py.File(path, "r") as f:
        for name in FAMILIES:
            g = f["secondary/families"][name]
            r_min = g["rows/r_min"][...]
            rows = g["rows/row"][...]
            idx = read_index(f["scan"][name])
            assert rows.size == np.isin(idx.verdict, ["diverged", "escaped"]).sum() > 10
            assert np.all(r_min >= 1.0 - 1e-9)
            # the scan brackets |p| = 1 to 1e-3; growth e^{2 t_min} <= e^2 before the minimum
            assert r_min.min() - 1.0 < 1e-3 * np.exp(2.0)
            assert g.attrs["R_hat_T"] == pytest.approx(r_min.min(), abs=1e-6)
            assert g.attrs["R_hat_T"] >= 1.0 - 1e-9
    fams = {fr.name: fr for fr in res.families}
    assert fams["constant"].best.t_min == 0.0               # the primary function itself
    assert fams["ramp"].best.t_min == pytest.approx(1.0)    # x_tau: no initial part left
    assert 0.0 < fams["jump"].best.t_min < 1.0              # the jump is inside the state
    assert res.best().R_hat_T == pytest.approx(1.0, abs=2e-3)


def test_row_minima_match_the_closed_form_solution(secondary_file):
    path, _ = secondary_file
    with h5py.File(path, "r") as f:
        for name in FAMILIES:
            g = f["secondary/families"][name]
            idx = read_index(f["scan"][name])
            ns = f["scan"][name]["traj/n_samples"][...]
            for row, got in zip(g["rows/row"][...], g["rows/r_min"][...]):
                want = _expected_sampled_minimum(name, float(idx.p[row, 0]), int(ns[row]))
                assert got == pytest.approx(want, rel=2e-5), (name, row)


def test_the_jump_familys_segment_carries_the_exact_initial_function_and_its_jump(
        secondary_file):
    path, res = secondary_file
    fr = {f.name: f for f in res.families}["jump"]
    seg = fr.best.segment
    p = fr.best.p[0]
    tm = seg.t_min
    with h5py.File(path, "r") as f:
        g = f["secondary/families/jump/segment"]
        theta, values = g["theta"][...], g["values"][...]
    assert np.array_equal(theta, seg.table.theta)
    # the repeated node at theta = -t_min: phi(0-) = 0.5 p first, x(0) = p second
    j = np.flatnonzero((theta[1:] == theta[:-1]) & np.isclose(theta[1:], -tm))
    assert j.size == 1
    assert values[j[0], 0] == pytest.approx(0.5 * p, rel=1e-12)
    assert values[j[0] + 1, 0] == pytest.approx(p, rel=1e-12)
    assert theta[0] == -1.0 and theta[-1] == 0.0
    # the table against the exact state: phi before the jump, the solution after it
    th = np.linspace(-1.0, 0.0, 997)
    th = th[np.abs(th + tm) > 1e-9]
    got = seg.table.evaluate(th, rows=np.zeros(th.size, dtype=int))[:, 0]
    want = np.where(th < -tm, phi_exact("jump", p, th + tm), exact_x(p, th + tm))
    assert np.max(np.abs(got - want)) < 1e-5
    # the table's norm reproduces the stored r(t_min) up to the stored samples' error, at
    # most rtol |x| / 2 (their quantum, docs/hdf5-layout.md) for this solver's rtol = 1e-6
    bound = 0.5e-6 * seg.r_sampled + 1e-8
    assert abs(seg.sampling_error) <= bound
    assert seg.norm == pytest.approx(fr.best.segment.r_sampled, abs=bound)


# ---- state_segment on synthetic data ---------------------------------------------------------

def _initial(tau):
    """phi(theta) = 2 + theta before 0 and phi(0) = 1: exact as a Hermite table."""
    theta = np.array([-tau, -tau / 2, 0.0, 0.0])
    values = np.array([2 - tau, 2 - tau / 2, 2.0, 1.0])[None, :, None]
    slopes = np.array([1.0, 1.0, 1.0, 0.0])[None, :, None]
    return HistoryTable(theta, values, slopes, np.array([0.0]))


def _trajectory(t, tau, kink):
    return np.cos(t) + (0.3 * np.maximum(t - tau, 0.0) if kink else 0.05 * t)


@pytest.mark.parametrize("tau,k,kink", [
    (1.0, 1, True), (1.0, 5, True), (1.0, 19, True), (1.0, 20, True), (1.0, 30, True),
    (1.0, 40, True),
    (1.03, 5, False), (1.03, 20, False), (1.03, 21, False), (1.03, 40, False),
])
def test_state_segment_rebuilds_the_state_from_samples_and_the_initial_function(tau, k, kink):
    dt = 0.05
    t = np.arange(0, 61) * dt
    x = _trajectory(t, tau, kink)[:, None]
    init = _initial(tau)
    seg = state_segment(t, x, k, init, (tau,), dt)
    tk = k * dt
    assert seg.theta[0] == -tau and seg.theta[-1] == 0.0
    assert np.all(np.diff(seg.theta) >= 0)
    assert seg.theta[1] > seg.theta[0] and seg.theta[-1] > seg.theta[-2]
    assert seg.tau_max == tau
    rep = seg.theta[1:][np.diff(seg.theta) == 0]
    if tk < tau:
        # the junction with the initial function is a repeated node: phi(0-) = 2, x(0) = 1
        j = int(np.flatnonzero(seg.theta == -tk)[0])
        assert seg.values[0, j, 0] == 2.0 and seg.values[0, j + 1, 0] == 1.0
        assert -tk in rep
    if kink and tau < tk < 2 * tau:                         # strictly inside the window
        assert tau - tk in rep or np.isclose(rep, tau - tk).any()   # the kink of x at t = tau
    th = np.linspace(-tau, 0.0, 1231)
    th = th[np.abs(th + tk) > 1e-12]
    s = th + tk
    want = np.where(s < 0, 2.0 + s, _trajectory(s, tau, kink))
    got = seg.evaluate(th, rows=np.zeros(th.size, dtype=int))[:, 0]
    assert np.max(np.abs(got - want)) < 3e-7
    # its exact norm is the sup of the piecewise function
    dense = np.linspace(-tau, 0.0, 200001)
    sd = dense + tk
    sup = np.max(np.abs(np.where(sd < 0, 2.0 + sd, _trajectory(sd, tau, kink))))
    if tk < tau:
        sup = max(sup, 2.0)
    norm = PCNorm(("x",), tau, [0], [])
    assert norm.of_table(seg)[0] == pytest.approx(sup, abs=1e-6)


def test_state_segment_at_t0_is_the_initial_function_and_refuses_bad_input():
    tau, dt = 1.0, 0.05
    t = np.arange(0, 30) * dt
    x = np.cos(t)[:, None]
    init = _initial(tau)
    assert state_segment(t, x, 0, init, (tau,), dt) is init
    with pytest.raises(ValueError, match="not stored"):
        state_segment(t, x, 30, init, (tau,), dt)
    with pytest.raises(ValueError, match="covers"):
        state_segment(t, x, 3, init, (tau,), dt, tau_max=2.0)
