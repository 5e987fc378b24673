"""The delay Lyapunov matrix U(theta) of x' = A0 x(t) + A1 x(t - h) (Kharitonov 2013, ch. 2).

U is the n x n matrix function with, for a symmetric W,

- dynamic property   U'(theta) = U(theta) A0 + U(theta - h) A1,   theta >= 0,
- symmetry           U(-theta) = U(theta)^T,
- algebraic property U'(0+) - U'(0-) = -W, i.e. U(0) A0 + U(-h) A1 + A0^T U(0) + A1^T U(h) = -W;

for an exponentially stable system it is U(theta) = int_0^inf K(t)^T W K(t + theta) dt (K the
fundamental matrix), the unique solution. With Y(theta) = U(theta), Z(theta) = U(theta - h) on
[0, h] the three properties become the delay-free boundary value problem of size 2 n^2

    Y' = Y A0 + Z A1,   Z' = -A1^T Y - A0^T Z,   Y(0) = Z(h),
    Y(0) A0 + Z(0) A1 + A0^T Y(0) + A1^T Y(h) = -W,

solved here through the matrix exponential of its 2 n^2 x 2 n^2 generator (docs/lower.md).
An ODE (A1 = 0, h = 0) gives U(0) = P of the algebraic Lyapunov equation A0^T P + P A0 = -W.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from roa_cli.errors import RoaError


class LyapunovError(RoaError):
    """The Lyapunov matrix does not exist or cannot be computed accurately."""


def _vec(X: np.ndarray) -> np.ndarray:
    """Column-stacking vec (vec(A X B) = (B^T kron A) vec X)."""
    return np.asarray(X).T.reshape(-1)


def _unvec(v: np.ndarray, n: int) -> np.ndarray:
    return np.asarray(v).reshape(v.shape[:-1] + (n, n)).swapaxes(-1, -2)


def generator(A0: np.ndarray, A1: np.ndarray) -> np.ndarray:
    """The matrix M of d/dtheta [vec Y; vec Z] = M [vec Y; vec Z]."""
    n = A0.shape[0]
    eye = np.eye(n)
    return np.block([[np.kron(A0.T, eye), np.kron(A1.T, eye)],
                     [-np.kron(eye, A1.T), -np.kron(eye, A0.T)]])


class LyapunovMatrix:
    """U(theta) on [-h, h] for one delay h >= 0 and a symmetric W (n x n).

    ``at(theta)`` evaluates U at any points of [-h, h]; ``grid(N)`` gives theta_k = k h / N,
    k = 0..N, with U(theta_k) and U(theta_k - h). ``residual`` is the relative residual of the
    linear boundary conditions (a large one means the Lyapunov condition nearly fails).
    """

    def __init__(self, A0: np.ndarray, A1: np.ndarray, h: float, W: np.ndarray):
        A0 = np.asarray(A0, dtype=float)
        A1 = np.asarray(A1, dtype=float)
        W = np.asarray(W, dtype=float)
        n = A0.shape[0]
        if h < 0:
            raise LyapunovError(f"negative delay {h}")
        self.A0, self.A1, self.h, self.W, self.n = A0, A1, float(h), W, n
        self.M = generator(A0, A1)
        m = n * n
        E = expm(self.M * self.h)
        E11, E12, E21, E22 = E[:m, :m], E[:m, m:], E[m:, :m], E[m:, m:]
        eye = np.eye(n)
        top = np.hstack([np.eye(m) - E21, -E22])
        bottom = np.hstack([np.kron(A0.T, eye) + np.kron(eye, A0.T) + np.kron(eye, A1.T) @ E11,
                            np.kron(A1.T, eye) + np.kron(eye, A1.T) @ E12])
        L = np.vstack([top, bottom])
        rhs = np.concatenate([np.zeros(m), -_vec(W)])
        cond = np.linalg.cond(L)
        if not np.isfinite(cond) or cond > 1e13:
            raise LyapunovError(f"the Lyapunov matrix is not determined (condition number "
                                f"{cond:.3g} of its boundary value problem): the system is "
                                f"not exponentially stable or too close to a root pair "
                                f"lambda, -lambda")
        sol = np.linalg.solve(L, rhs)
        self.cond = float(cond)
        self.residual = float(np.linalg.norm(L @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300))
        self._y0z0 = sol

    def _yz(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Y(theta), Z(theta) for theta (N,) in [0, h]: (N, n, n) each."""
        theta = np.atleast_1d(np.asarray(theta, dtype=float))
        E = expm(self.M[None, :, :] * theta[:, None, None])
        v = E @ self._y0z0
        m = self.n * self.n
        return _unvec(v[:, :m], self.n), _unvec(v[:, m:], self.n)

    def at(self, theta) -> np.ndarray:
        """U(theta) for theta in [-h, h] (any shape S) -> S + (n, n)."""
        th = np.asarray(theta, dtype=float)
        flat = th.reshape(-1)
        if np.any(np.abs(flat) > self.h * (1 + 1e-12) + 1e-300):
            raise ValueError("theta outside [-h, h]")
        Y, _ = self._yz(np.abs(flat))
        neg = flat < 0
        Y[neg] = Y[neg].swapaxes(-1, -2)
        return Y.reshape(th.shape + (self.n, self.n))

    def grid(self, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(theta (N+1,), U(theta) (N+1, n, n), U(theta - h) (N+1, n, n)), theta = k h / N."""
        theta = np.linspace(0.0, self.h, N + 1)
        step = expm(self.M * (self.h / N))
        v = np.empty((N + 1, self._y0z0.size))
        v[0] = self._y0z0
        for k in range(N):       # v_k = exp(M theta_k) v_0, one product a step
            v[k + 1] = step @ v[k]
        m = self.n * self.n
        return theta, _unvec(v[:, :m], self.n), _unvec(v[:, m:], self.n)

    @property
    def U0(self) -> np.ndarray:
        return _unvec(self._y0z0[: self.n * self.n], self.n)
