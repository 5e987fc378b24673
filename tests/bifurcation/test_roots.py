"""Characteristic roots: pseudospectral discretisation, Newton refinement, spurious-root filter.

References: the Lambert W branches of the scalar equation (scipy.special.lambertw), a
triangular system whose only root is -1, an ODE's eigenvalues, and the argument principle
(an independent count of the roots in the right half-plane).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import lambertw

from roa_cli.bifurcation.roots import (LinearDDE, RootError, chebyshev, degree_for,
                                       generator_matrix, interpolation_row, newton_correction,
                                       refine_root, rightmost_roots, roots_in_region)


def lambert_roots(a: float, b: float, tau: float, kmax: int = 600) -> np.ndarray:
    """All roots of lambda = a + b exp(-lambda tau): a + W_k(b tau exp(-a tau)) / tau."""
    k = np.arange(-kmax, kmax + 1)
    return np.array([a + lambertw(b * tau * math.exp(-a * tau), int(j)) / tau for j in k])


# --------------------------------------------------------------------------- Chebyshev


@pytest.mark.parametrize("N", [4, 9, 16])
def test_chebyshev_differentiation_is_exact_for_polynomials(N):
    x, D, w = chebyshev(N)
    assert x[0] == 1.0 and x[-1] == -1.0
    for deg in range(N + 1):
        assert np.allclose(D @ x ** deg, deg * x ** max(deg - 1, 0) if deg else 0 * x,
                           atol=1e-11 * N ** 2)


def test_interpolation_row_reproduces_polynomials_and_nodes():
    N = 12
    x, _, w = chebyshev(N)
    rng = np.random.default_rng(1)
    coef = rng.normal(size=N + 1)
    values = np.polyval(coef, x)
    for t in (-0.73, 0.1, 0.999, -1.0, x[3]):
        assert abs(interpolation_row(x, w, t) @ values - np.polyval(coef, t)) < 1e-12
    assert np.array_equal(interpolation_row(x, w, x[5]), np.eye(N + 1)[5])


def test_generator_matrix_of_a_scalar_delay_equation_acts_as_the_generator():
    # on phi(theta) = exp(mu theta) the generator gives mu phi on theta < 0 and
    # a phi(0) + b phi(-tau) at theta = 0 (exact for polynomial phi of degree <= N)
    a, b, tau, N = -0.3, 0.7, 2.0, 10
    lin = LinearDDE([[a]], [[[b]]], [tau])
    M = generator_matrix(lin, N)
    x, _, _ = chebyshev(N)
    theta = tau * (x - 1.0) / 2.0
    phi = 1.0 + 2 * theta - theta ** 3
    out = M @ phi
    assert abs(out[0] - (a * phi[0] + b * (1 - 2 * tau + tau ** 3))) < 1e-12
    assert np.allclose(out[1:], (2 - 3 * theta ** 2)[1:], atol=1e-10)


# --------------------------------------------------------------------------- Lambert W


@pytest.mark.parametrize("a, b, tau", [(-1.0, -1.0, 1.0), (0.5, -2.0, 1.0), (-1.0, -1.0, 5.0),
                                       (0.2, -0.5, 3.0), (-1.0, 3.0, 2.0), (0.0, -1.0, 10.0),
                                       (-2.0, 1.0, 0.1)])
def test_roots_of_the_scalar_equation_are_the_lambert_w_branches(a, b, tau):
    lin = LinearDDE([[a]], [[[b]]], [tau])
    rs = rightmost_roots(lin, count=8)
    exact = lambert_roots(a, b, tau)
    assert rs.complete and rs.roots.size >= 1
    # every reported root is a Lambert W root to 1e-10 ...
    for lam in rs.roots:
        assert np.min(np.abs(exact - lam)) < 1e-10 * max(1.0, abs(lam))
    # ... and none of the region is missing
    in_region = exact[exact.real >= rs.r_min + 1e-9]
    assert rs.roots.size == in_region.size
    assert np.all(np.diff(rs.roots.real) <= 1e-12)   # sorted, rightmost first
    # the principal branch is the rightmost root for these real arguments
    w0 = a + lambertw(b * tau * math.exp(-a * tau), 0) / tau
    assert abs(rs.roots[0].real - w0.real) < 1e-10


def test_stability_count_of_the_scalar_equation():
    # x' = a x + b x(t - tau) with a = 0.2, b = -0.5: stable for small tau, unstable past
    # tau* = arccos(-a/b) / sqrt(b^2 - a^2) (classical result)
    a, b = -0.2, -0.5
    tau_star = math.acos(-a / b) / math.sqrt(b * b - a * a)
    below = rightmost_roots(LinearDDE([[a]], [[[b]]], [0.9 * tau_star]))
    above = rightmost_roots(LinearDDE([[a]], [[[b]]], [1.1 * tau_star]))
    assert below.unstable_count() == 0 and below.roots[0].real < 0
    assert above.unstable_count() == 2 and above.roots[0].real > 0


# --------------------------------------------------------------------------- spurious roots


@pytest.mark.parametrize("tau", [20.0, 40.0, 50.0])
def test_only_root_minus_one_no_spurious_roots(tau):
    # x' = -x + y(t - tau), y' = -y: det Delta = (lambda + 1)^2, the single root -1
    lin = LinearDDE(-np.eye(2), [[[0.0, 1.0], [0.0, 0.0]]], [tau])
    rs = rightmost_roots(lin)
    assert rs.roots.size == 1
    assert abs(rs.roots[0] + 1.0) < 1e-10
    # the filter at work: the discretisation has many eigenvalues right of -1 ...
    raw = rs.raw[rs.raw.real >= rs.r_min]
    spurious = raw[np.abs(raw + 1.0) > 1e-3]
    assert spurious.size >= 10 and np.max(spurious.real) > -0.5
    # ... all discarded (none converges to a root near where it started)
    assert rs.discarded.size >= spurious.size
    for mu in spurious[:20]:
        lam, err, ok = refine_root(lin, mu, max_move=0.01 * (1 + abs(mu)))
        assert not ok
    # and a naive filter, the backward error of the discretised eigenpair, would keep some
    # for the longer delays: Delta(mu) is numerically singular there (exp(-mu tau) dwarfs the
    # other entries), which is why roots are judged by the Newton step on det Delta instead
    if tau < 40:
        return
    M = generator_matrix(lin, rs.degree)
    vals, vecs = np.linalg.eig(M)
    naive = 0
    for i in np.flatnonzero((vals.real > -0.9) & (vals.real >= rs.r_min)):
        v = vecs[:2, i] / np.linalg.norm(vecs[:2, i])
        if np.linalg.norm(lin.char_matrix(vals[i]) @ v) <= 1e-8 * lin.scale(vals[i]):
            naive += 1
    assert naive > 0


def test_newton_correction_is_scale_free_and_zero_at_roots():
    lin = LinearDDE(-np.eye(2), [[[0.0, 1.0], [0.0, 0.0]]], [40.0])
    # det Delta = (lambda + 1)^2: the Newton step is (lambda + 1) / 2 however big exp(40) is
    for lam in (-0.3 + 0.2j, -0.6, 0.4 - 1j):
        assert abs(newton_correction(lin, lam) - (lam + 1) / 2) < 1e-12
    assert newton_correction(lin, -1.0) == 0


def test_multiplicity_of_a_double_root():
    lin = LinearDDE(-np.eye(2), [[[0.0, 1.0], [0.0, 0.0]]], [1.0])
    rs = roots_in_region(lin, -3.0)
    assert rs.roots.size == 1 and rs.multiplicity[0] == 2


# --------------------------------------------------------------------------- ODE end


def test_zero_delay_is_handled_as_an_ode():
    A0 = np.array([[0.0, 1.0], [-2.0, -0.3]])
    A1 = np.array([[0.0, 0.0], [0.5, -0.2]])
    exact = np.linalg.eigvals(A0 + A1)
    for lin in (LinearDDE(A0, [A1], [0.0]),                        # tau = 0
                LinearDDE(A0 + A1, [np.zeros((2, 2))], [3.0])):     # no delayed coefficient
        rs = rightmost_roots(lin)
        assert rs.degree == 0 and rs.complete
        assert rs.roots.size == 2
        assert np.allclose(np.sort_complex(rs.roots), np.sort_complex(exact), atol=1e-14)
    with pytest.raises(RootError):
        generator_matrix(LinearDDE(A0, [A1], [0.0]), 10)


def test_small_delay_keeps_the_ode_roots_and_sends_the_rest_left():
    A0 = np.array([[0.0, 1.0], [-2.0, -0.3]])
    A1 = np.array([[0.0, 0.0], [0.5, -0.2]])
    ode = np.linalg.eigvals(A0 + A1)
    rs = rightmost_roots(LinearDDE(A0, [A1], [1e-3]), count=2)
    assert rs.roots.size == 2
    assert np.allclose(np.sort_complex(rs.roots), np.sort_complex(ode), atol=2e-3)


def test_bad_linearisations_are_refused():
    with pytest.raises(RootError):
        LinearDDE(np.zeros((2, 3)), np.zeros((0, 2, 3)), [])
    with pytest.raises(RootError):
        LinearDDE(np.eye(2), [np.eye(2)], [-1.0])
    with pytest.raises(RootError):
        LinearDDE(np.eye(2), [np.eye(2)], [1.0, 2.0])


# --------------------------------------------------------------------------- argument principle


def winding_count(lin: LinearDDE, R: float, samples_per_unit: int = 400) -> int:
    """Zeros of det Delta inside the half-disk Re > 0, |lambda| < R (argument principle)."""
    ny = int(samples_per_unit * 2 * R * max(1.0, lin.tau_max))
    y = np.linspace(R, -R, ny)
    t = np.linspace(-math.pi / 2, math.pi / 2, 4000)
    path = np.concatenate([1j * y, R * np.exp(1j * t)[1:]])
    d = np.array([np.linalg.det(lin.char_matrix(z)) for z in path])
    phase = np.unwrap(np.angle(d))
    return int(round((phase[-1] - phase[0]) / (2 * math.pi)))


def test_unstable_count_agrees_with_the_argument_principle():
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(12):
        A0 = rng.normal(scale=0.8, size=(2, 2)) - 0.3 * np.eye(2)
        A1 = rng.normal(scale=0.6, size=(2, 2))
        tau = float(rng.uniform(0.3, 4.0))
        lin = LinearDDE(A0, [A1], [tau])
        rs = roots_in_region(lin, -0.05)
        if rs.roots.size and np.min(np.abs(rs.roots.real)) < 1e-3:
            continue              # a root too close to the contour
        R = lin.modulus_bound(0.0) + 1.0
        assert rs.unstable_count() == winding_count(lin, R)
        checked += 1
    assert checked >= 8


def test_degree_grows_with_the_region_and_the_delay():
    lin = LinearDDE([[-1.0]], [[[0.5]]], [2.0])
    assert degree_for(lin, -0.1) < degree_for(lin, -1.0)
    assert degree_for(lin, -0.1) < degree_for(LinearDDE([[-1.0]], [[[0.5]]], [8.0]), -0.1)
    assert math.isinf(LinearDDE([[-1.0]], [[[0.5]]], [8.0]).modulus_bound(-1000.0))
