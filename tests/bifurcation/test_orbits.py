"""The norms of an orbit's states, min over t of ||x_t - x_e||_X (R_hat_LC), against closed
forms and brute force; phase-free comparison of profiles; the distance to an orbit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from roa_cli.bifurcation import collocation as co
from roa_cli.bifurcation import orbits as ob
from roa_cli.norms import make_norm
from roa_cli.study.schema import NormSpec

T = 7.0


@pytest.fixture(scope="module")
def profile():
    """x1 = 0.3 + 0.5 cos(2 pi s), x2 = 0.8 sin(2 pi s) + 0.2 sin(4 pi s)."""
    mesh = co.Mesh.uniform(80, 6)
    s = mesh.nodes
    Z = np.stack([0.3 + 0.5 * np.cos(2 * np.pi * s),
                  0.8 * np.sin(2 * np.pi * s) + 0.2 * np.sin(4 * np.pi * s)], axis=1)
    return co.Profile(mesh, Z)


def exact(s):
    s = np.asarray(s)
    return np.stack([0.3 + 0.5 * np.cos(2 * np.pi * s),
                     0.8 * np.sin(2 * np.pi * s) + 0.2 * np.sin(4 * np.pi * s)], axis=-1)


def quotient(tau):
    return make_norm(NormSpec(space="quotient", history=("x2",), history_auto=False, outer=2.0),
                     ("x1", "x2"), tau)


def brute_state_norm(norm_kind, tau, t, x_e=np.zeros(2), m=20001):
    theta = np.linspace(-tau, 0.0, m)
    X = exact((t + theta) / T) - x_e
    if norm_kind == "quotient":
        return math.hypot(X[-1, 0], np.max(np.abs(X[:, 1])))
    return float(np.max(np.linalg.norm(X, axis=1)))


@pytest.mark.parametrize("tau", [2.0, 5.5, 20.0])
def test_state_norms_are_exact(profile, tau):
    t = np.array([0.0, 1.3, 4.4, 6.9])
    for kind, norm in (("quotient", quotient(tau)),
                       ("pc", make_norm(NormSpec(space="pc", history=("x1", "x2")),
                                        ("x1", "x2"), tau))):
        got = ob.state_norms(profile, T, np.zeros(2), norm, t)
        want = [brute_state_norm(kind, tau, tt) for tt in t]
        assert np.allclose(got, want, atol=2e-8), (kind, got, want)


def test_min_norm_when_the_window_holds_a_period(profile):
    """tau > T: the sup over the window is the max over the whole orbit, so
    min_t ||x_t||_Q = sqrt(min_t x1(t)^2 + max |x2|^2)."""
    norm = quotient(20.0)
    val, t_min = ob.min_state_norm(profile, T, np.zeros(2), norm)
    s = np.linspace(0, 1, 200001)
    X = exact(s)
    want = math.hypot(np.min(np.abs(X[:, 0])), np.max(np.abs(X[:, 1])))
    assert val == pytest.approx(want, abs=1e-9)
    assert abs(exact(t_min / T)[0]) < 1e-6                  # where x1 crosses 0
    assert ob.sampled_min_state_norm(profile, T, np.zeros(2), norm) == pytest.approx(want,
                                                                                   abs=1e-6)


@pytest.mark.parametrize("tau", [1.5, 4.0])
def test_min_norm_with_a_short_window(profile, tau):
    """tau < T: brute force over t and theta, independent of the tables."""
    for kind, norm in (("quotient", quotient(tau)),
                       ("pc", make_norm(NormSpec(space="pc", history=("x1", "x2")),
                                        ("x1", "x2"), tau))):
        x_e = np.array([0.05, -0.02])
        val, t_min = ob.min_state_norm(profile, T, x_e, norm)
        ts = np.linspace(0, T, 1401)
        coarse = np.array([brute_state_norm(kind, tau, t, x_e, 4001) for t in ts])
        k = int(np.argmin(coarse))
        best = minimize_scalar(lambda t: brute_state_norm(kind, tau, t, x_e, 40001),
                               bounds=(ts[max(k - 1, 0)], ts[min(k + 1, ts.size - 1)]),
                               method="bounded", options={"xatol": 1e-11})
        want = best.fun
        assert val == pytest.approx(want, abs=3e-8), kind
        sampled = ob.sampled_min_state_norm(profile, T, x_e, norm)
        assert sampled == pytest.approx(val, abs=2e-6)


def test_best_phase_difference(profile):
    mesh = profile.mesh
    shifted = co.Profile(mesh, exact(mesh.nodes + 0.3137))
    diff, c = ob.best_phase_difference(profile, shifted)
    off = (c - (1 - 0.3137)) % 1.0
    assert diff < 1e-9 and min(off, 1 - off) < 1e-8
    other = co.Profile(mesh, 1.01 * exact(mesh.nodes))
    assert ob.best_phase_difference(profile, other)[0] == pytest.approx(0.01 * 1.0, rel=0.2)


def test_distance_to_orbit(profile):
    s = np.array([0.1, 0.55, 0.9])
    X = exact(s)
    # points on the orbit are at distance 0; a small normal offset is the distance
    assert np.all(ob.distance_to_orbit(X, profile) < 1e-9)
    d = exact(s + 1e-6) - exact(s - 1e-6)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    n /= np.linalg.norm(n, axis=1)[:, None]
    assert np.allclose(ob.distance_to_orbit(X + 1e-3 * n, profile), 1e-3, rtol=1e-3)


@pytest.mark.parametrize("tau", [1.5, 4.0, 6.9])
def test_sampled_min_norm_keeps_only_offsets_that_can_hold_the_max(profile, tau, monkeypatch):
    """The window offsets kept by _window_candidates give the same number, bit for bit, as
    all of them (the maximum over the window samples is attained among those kept)."""
    x_e = np.array([0.05, -0.02])
    for norm in (quotient(tau), make_norm(NormSpec(space="pc", history=("x1", "x2")),
                                          ("x1", "x2"), tau)):
        pruned = ob.sampled_min_state_norm(profile, T, x_e, norm)
        kept = []
        real = ob._window_candidates
        monkeypatch.setattr(ob, "_window_candidates",
                            lambda h, r, w: kept.append(real(h, r, w).size) or
                            np.arange(w + 1, dtype=float))
        full = ob.sampled_min_state_norm(profile, T, x_e, norm)
        monkeypatch.undo()
        assert pruned == full
        w = int(math.floor(tau / T * 2048))
        assert kept[0] < 0.2 * (w + 1)
