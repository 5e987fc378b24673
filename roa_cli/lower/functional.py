"""The Lyapunov-Krasovskii functional of complete type and its two-sided bounds.

For x' = A0 x + A1 x(t - h) and weights W0, W1, W2 (W1, W2 nonzero only on the delayed
states D), with U the Lyapunov matrix of W = W0 + W1 + h W2 (Kharitonov 2013, sec. 2.9):

    v(phi) = phi(0)^T U(0) phi(0) + 2 phi(0)^T int_{-h}^0 U(-h - theta) A1 phi(theta) dtheta
             + int int phi(t1)^T A1^T U(t1 - t2) A1 phi(t2) dt1 dt2
             + int_{-h}^0 phi(theta)^T (W1 + (h + theta) W2) phi(theta) dtheta,

    dv/dt = -x^T W0 x - x(t-h)^T W1 x(t-h) - int_{-h}^0 x(t+theta)^T W2 x(t+theta) dtheta
            + 2 g^T (U(0) x + int_{-h}^0 U(-h - theta) A1 x(t + theta) dtheta)

along x' = A0 x + A1 x(t-h) + g. The constants this module computes (docs/lower.md, step 2):

- ``u0 = ||U(0)||``, ``mu^2 = int_0^h ||U(-s) A1_D||^2 ds``, ``m1 = int_0^h ||U(-s) A1_D|| ds``,
  ``m2 = int int ||A1_D^T U(t1 - t2) A1_D||``, ``hs^2`` its Hilbert-Schmidt analogue, each
  an upper sum on the grid plus a Lipschitz term for the variation inside a cell;
- ``alpha1``: the largest alpha with [[W0 + h w2 I_D + alpha (A0 + A0^T), alpha A1_D],
  [alpha A1_D^T, W1_DD]] >= 0 (w2 = lambda_min W2); then v(phi) - alpha |phi(0)|^2 -
  w2 int (h + theta) |phi_D|^2 does not increase along the linear system and tends to 0, so
  v(phi) >= alpha1 |phi(0)|^2 (or the Schur bound, if larger);
- ``alpha2`` with v(phi) <= alpha2 ||phi||^2 in the study's norm (:func:`alpha2`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import eigh

from roa_cli.lower.lyapunov import LyapunovMatrix

#: grid cells on [0, h] for the integrals of U
CELLS = 1024


@dataclass(frozen=True)
class Weights:
    """W0 (n, n) positive definite; W1, W2 (|D|, |D|) positive definite on the delayed states."""

    W0: np.ndarray
    W1: np.ndarray
    W2: np.ndarray

    def to_json(self) -> dict:
        return {k: np.asarray(getattr(self, k)).tolist() for k in ("W0", "W1", "W2")}


@dataclass
class Constants:
    """What the bounds of v and of dv/dt rest on (see the module docstring)."""

    u0: float
    mu: float
    u0g: float       # ||U(0)|| and mu with only the rows where g is not identically 0
    mug: float
    beta: np.ndarray  # (n,) ||U(0)[G, j]||: |g^T U(0) x| <= |g| sum_j beta_j |x_j|
    d0: np.ndarray    # (n,) diagonal of W0 (lambda_min(W0) each if W0 is not diagonal)
    d1: np.ndarray    # (|D|,) the same for W1
    m1: float
    m2: float
    hs: float
    w0: float        # lambda_min(W0)
    w1: float        # lambda_min(W1) (0 without delayed states)
    w2: float
    nW1: float       # ||W1||
    nW2: float
    h: float
    alpha1: float
    U0: np.ndarray
    residual: float


def embed(Wd: np.ndarray, D: tuple[int, ...], n: int) -> np.ndarray:
    """The n x n matrix that is Wd on the rows and columns D and 0 elsewhere."""
    out = np.zeros((n, n))
    if D:
        idx = np.asarray(D)
        out[np.ix_(idx, idx)] = Wd
    return out


def _diag(W: np.ndarray) -> np.ndarray:
    """x^T W x >= sum_j d_j x_j^2: the diagonal of a diagonal W, else lambda_min(W) each."""
    W = np.asarray(W, dtype=float)
    if W.size == 0:
        return np.zeros(0)
    if np.count_nonzero(W - np.diag(np.diag(W))) == 0:
        return np.diag(W).copy()
    return np.full(W.shape[0], float(np.linalg.eigvalsh(W).min()))


def _cell_max(f: np.ndarray, lip: float, dt: float) -> np.ndarray:
    """Upper bounds of a function with Lipschitz constant ``lip`` on each grid cell."""
    return np.maximum(f[:-1], f[1:]) + 0.5 * lip * dt


def alpha1(A0: np.ndarray, A1D: np.ndarray, W0: np.ndarray, W1: np.ndarray) -> float:
    """The largest alpha >= 0 with [[W0 + alpha (A0 + A0^T), alpha A1D], [alpha A1D^T, W1]]
    positive semidefinite (a generalised eigenvalue problem; inf if every alpha is)."""
    d = A1D.shape[1]
    P = np.block([[W0, np.zeros((W0.shape[0], d))], [np.zeros((d, W0.shape[0])), W1]])
    B = np.block([[A0 + A0.T, A1D], [A1D.T, np.zeros((d, d))]])
    lam = eigh(-B, P, eigvals_only=True)
    top = float(lam.max())
    return math.inf if top <= 0 else 1.0 / top


def constants(A0: np.ndarray, A1: np.ndarray, h: float, D: tuple[int, ...],
              weights: Weights, cells: int = CELLS, active=None) -> Constants:
    """The functional's constants for the weights (one Lyapunov matrix, one grid).

    ``active``: the components where the nonlinearity g may be nonzero (default all): the
    term 2 g^T (U(0) x + ...) of dv/dt only sees those rows (``u0g``, ``mug``)."""
    n = A0.shape[0]
    lam = lambda M: float(np.linalg.eigvalsh(M).min()) if M.size else 0.0  # noqa: E731
    nrm = lambda M: float(np.linalg.norm(M, 2)) if M.size else 0.0        # noqa: E731
    W1 = embed(weights.W1, D, n)
    W2 = embed(weights.W2, D, n)
    U = LyapunovMatrix(A0, A1, h, weights.W0 + W1 + h * W2)
    A1D = A1[:, list(D)] if D else np.zeros((n, 0))
    U0 = U.U0
    G = list(range(n)) if active is None else list(active)
    u0 = float(np.linalg.norm(U0, 2))
    u0g = float(np.linalg.norm(U0[G, :], 2)) if G else 0.0
    beta = np.linalg.norm(U0[G, :], axis=0) * (1 + 1e-12) if G else np.zeros(n)
    mu = m1 = m2 = hs = mug = 0.0
    w1, w2 = lam(weights.W1), lam(weights.W2)
    schur = 0.0
    if D and h > 0 and np.any(A1D):
        theta, Y, Z = U.grid(cells)
        dt = h / cells
        nY = np.linalg.norm(Y, 2, axis=(1, 2))
        nZ = np.linalg.norm(Z, 2, axis=(1, 2))
        a0, a1 = np.linalg.norm(A0, 2), np.linalg.norm(A1D, 2)
        # ||U'|| <= ||U|| ||A0|| + ||U(. - h)|| ||A1|| on (0, h); the grid maxima, widened
        # by one cell's worth of that growth, bound ||U|| between the nodes
        dU = (nY.max() * a0 + nZ.max() * a1) * (1 + 2 * dt * (a0 + a1))
        f1 = np.linalg.norm(np.swapaxes(Y, 1, 2) @ A1D, 2, axis=(1, 2))   # U(-s) = U(s)^T
        f1g = np.linalg.norm((np.swapaxes(Y, 1, 2) @ A1D)[:, G, :], 2, axis=(1, 2)) if G \
            else np.zeros_like(f1)
        f2 = np.linalg.norm(np.swapaxes(A1D, 0, 1)[None] @ Y @ A1D, 2, axis=(1, 2))
        c1 = _cell_max(f1, dU * a1, dt)
        c2 = _cell_max(f2, dU * a1 * a1, dt)
        weight = 2.0 * (h - theta[:-1])          # int int over the square: 2 (h - s) ds
        m1 = float(c1.sum() * dt)
        mu = math.sqrt(float((c1 ** 2).sum() * dt))
        mug = math.sqrt(float((_cell_max(f1g, dU * a1, dt) ** 2).sum() * dt)) if G else 0.0
        m2 = float((weight * c2).sum() * dt)
        hs = math.sqrt(float((weight * c2 ** 2).sum() * dt))
        # int_0^h ||U(-s) A1_D||^2 / lambda_min(W1 + s W2) ds, upper sum
        schur = float((c1 ** 2 / (w1 + theta[:-1] * w2)).sum() * dt) if w1 > 0 else math.inf
    # Kharitonov's bound, with w = v - alpha |x|^2 - w2 int (h + theta) |x_D|^2: its
    # derivative gains -h w2 |x_D(t)|^2 and keeps int x^T (W2 - w2 I) x >= 0 (docs/lower.md)
    a1 = alpha1(A0, A1D, weights.W0 + h * w2 * embed(np.eye(len(D)), D, n), weights.W1) \
        if D else alpha1(A0, np.zeros((n, 0)), weights.W0, np.zeros((0, 0)))
    # second lower bound: minimise v over phi(theta < 0) with the double integral (>= 0)
    # dropped: v >= phi(0)^T (U(0) - int k1 W(theta)^-1 k1^T) phi(0) (docs/lower.md)
    a1 = max(a1, float(np.linalg.eigvalsh(U0).min()) - schur)
    return Constants(
        u0=u0, mu=mu, u0g=u0g, mug=mug, beta=beta, d0=_diag(weights.W0),
        d1=_diag(weights.W1), m1=m1, m2=m2, hs=hs, w0=lam(weights.W0), w1=w1, w2=w2,
        nW1=nrm(weights.W1), nW2=nrm(weights.W2), h=float(h), alpha1=a1,
        U0=U0, residual=U.residual)


def alpha2(c: Constants, space: str, outer: float = 2.0) -> float:
    """v(phi) <= alpha2 ||phi||^2 in the norm ``space`` (pc, quotient with the delayed states
    in its history, m2); see docs/lower.md for each case."""
    sW = c.h * c.nW1 + 0.5 * c.h * c.h * c.nW2
    if space in ("pc", "quotient"):
        # |phi(0)| <= a ||phi||, |phi_D(theta)| <= ||phi||
        a = math.sqrt(2.0) if (space == "quotient" and math.isinf(outer)) else 1.0
        return c.u0 * a * a + 2.0 * c.m1 * a + c.m2 + sW
    if space == "m2":
        # v <= u0 |phi(0)|^2 + 2 mu |phi(0)| J + (hs + ||W1|| + h ||W2||) J^2, J = ||phi_D||_L2
        q = np.array([[c.u0, c.mu], [c.mu, c.hs + c.nW1 + c.h * c.nW2]])
        return float(np.linalg.eigvalsh(q).max())
    raise ValueError(f"no alpha2 for the norm {space!r}")
