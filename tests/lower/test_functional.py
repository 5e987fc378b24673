"""The functional of complete type: its formula against the linear flow, and its bounds."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from roa_cli.lower.functional import Weights, alpha2, constants, embed
from roa_cli.lower.lyapunov import LyapunovMatrix

CASES = [
    (np.array([[-1.0]]), np.array([[-1.0]]), 1.0, (0,)),
    (np.array([[0.0]]), np.array([[-1.0]]), 1.0, (0,)),          # delayed logistic, r tau = 1
    (np.array([[-1.0, 0.3], [0.2, -1.5]]), np.array([[0.2, -0.4], [0.1, 0.3]]), 0.7, (0, 1)),
    (np.array([[0.0, 1.0], [-0.9, -0.5]]), np.array([[0.0, 0.0], [0.0, -0.3]]), 2.0, (1,)),
]

def nodes(a, b, panels=16, per=12):
    """Composite Gauss-Legendre nodes and weights on [a, b]."""
    x, w = np.polynomial.legendre.leggauss(per)
    edges = np.linspace(a, b, panels + 1)
    mid, half = 0.5 * (edges[1:] + edges[:-1]), 0.5 * (edges[1:] - edges[:-1])
    return ((mid[:, None] + half[:, None] * x).ravel(), (half[:, None] * w).ravel())


def v_direct(U: LyapunovMatrix, A1, h, phi, phi0, W1=None, W2=None):
    """v(phi) by quadrature of its defining formula (module docstring of functional.py)."""
    t, w = nodes(-h, 0.0)
    p = phi(t)                                   # (N, n)
    x0 = phi0
    v = x0 @ U.at(0.0) @ x0
    v += 2 * x0 @ np.einsum("k,kij,jl,kl->i", w, U.at(-h - t), A1, p)
    q = p @ A1.T                                 # A1 phi(t_k)
    if getattr(U, "_test_K", None) is None:
        U._test_K = U.at(t[:, None] - t[None, :])            # (N, N, n, n), phi-independent
    K = U._test_K
    v += np.einsum("a,b,ai,abij,bj->", w, w, q, K, q)
    if W1 is not None:
        M = W1[None] + (h + t)[:, None, None] * W2[None]
        v += np.einsum("k,ki,kij,kj->", w, p, M, p)
    return float(v)


def flow_energy(A0, A1, h, phi, W, T=60.0):
    """int_0^T x^T W x dt along x' = A0 x + A1 x(t - h), x_0 = phi (method of steps)."""
    n = A0.shape[0]
    pieces = []

    def past(t):
        if t <= 0:
            return phi(np.array([t]))[0]
        k = min(int(t // h), len(pieces) - 1)
        return pieces[k](t)[:n]

    y0 = np.concatenate([phi(np.array([0.0]))[0], [0.0]])
    total = 0.0
    for k in range(int(np.ceil(T / h))):
        def f(t, y):
            x = y[:n]
            return np.concatenate([A0 @ x + A1 @ past(t - h), [x @ W @ x]])
        s = solve_ivp(f, (k * h, (k + 1) * h), y0, rtol=1e-11, atol=1e-13, dense_output=True,
                      method="DOP853")
        pieces.append(s.sol)
        y0 = s.y[:, -1]
    return float(y0[n])


@pytest.mark.parametrize("A0,A1,h,D", CASES[:3])
def test_v0_is_the_energy_of_the_linear_flow(A0, A1, h, D):
    n = A0.shape[0]
    W = np.eye(n) + 0.3 * np.ones((n, n))
    U = LyapunovMatrix(A0, A1, h, W)
    c = np.linspace(0.5, 1.0, n)
    phi = lambda th: c[None, :] * (1 + np.cos(2 * th[:, None])) + 0.2 * th[:, None]  # noqa
    v = v_direct(U, A1, h, phi, phi(np.array([0.0]))[0])
    T = 60.0 if abs(A0[0, 0]) > 0 or n > 1 else 200.0
    assert v == pytest.approx(flow_energy(A0, A1, h, phi, W, T), rel=1e-5)


@pytest.mark.parametrize("A0,A1,h,D", CASES)
def test_bounds_hold_for_random_functions(A0, A1, h, D):
    n, d = A0.shape[0], len(D)
    w = Weights(np.eye(n), 0.5 * np.eye(d), 0.2 * np.eye(d))
    c = constants(A0, A1, h, D, w)
    W1, W2 = embed(w.W1, D, n), embed(w.W2, D, n)
    U = LyapunovMatrix(A0, A1, h, w.W0 + W1 + h * W2)
    a2 = alpha2(c, "pc")
    a2_m2 = alpha2(c, "m2")
    a2_inf = alpha2(c, "quotient", float("inf"))
    rng = np.random.default_rng(7)
    worst_lo, worst_hi, worst_m2, worst_inf = np.inf, 0.0, 0.0, 0.0
    for _ in range(6):
        coef = rng.standard_normal((3, n))
        phi = lambda th, coef=coef: (coef[0] + coef[1] * np.sin(3 * th[:, None])  # noqa
                                     + coef[2] * th[:, None] / h)
        # a jump at 0: phi(0) is free (PC)
        p0 = rng.standard_normal(n) * rng.choice([0.1, 1.0, 3.0])
        v = v_direct(U, A1, h, phi, p0, W1, W2)
        th = np.linspace(-h, 0, 2001)
        sup = max(np.linalg.norm(phi(th), axis=1).max(), np.linalg.norm(p0))
        worst_lo = min(worst_lo, v / (p0 @ p0))
        worst_hi = max(worst_hi, v / sup ** 2)
        t, w = nodes(-h, 0.0)
        l2 = np.sqrt(w @ (phi(t) ** 2).sum(axis=1))
        worst_m2 = max(worst_m2, v / (np.linalg.norm(p0) + l2) ** 2)
        # quotient, outer inf, history = D: max(|phi_P(0)|, sup |phi_D|)
        P = [j for j in range(n) if j not in D]
        q = max(np.linalg.norm(p0[P]) if P else 0.0,
                max(np.linalg.norm(phi(th)[:, list(D)], axis=1).max(),
                    np.linalg.norm(p0[list(D)])))
        worst_inf = max(worst_inf, v / q ** 2)
    assert c.alpha1 <= worst_lo
    assert worst_hi <= a2
    assert worst_m2 <= a2_m2
    assert worst_inf <= a2_inf
    assert c.alpha1 > 0


def test_alpha2_is_attained_in_the_scalar_case():
    """x' = -x - x(t - 1): the kernels have one sign, so phi(0) = 1, phi(theta < 0) = -1
    attains the bound alpha2 (up to the grid's upper sums)."""
    A0, A1, h = np.array([[-1.0]]), np.array([[-1.0]]), 1.0
    w = Weights(np.eye(1), 0.5 * np.eye(1), 0.2 * np.eye(1))
    c = constants(A0, A1, h, (0,), w)
    U = LyapunovMatrix(A0, A1, h, w.W0 + w.W1 + h * w.W2)
    v = v_direct(U, A1, h, lambda th: -np.ones((th.size, 1)), np.ones(1), w.W1, w.W2)
    assert v <= alpha2(c, "pc") <= v * (1 + 5e-3)
