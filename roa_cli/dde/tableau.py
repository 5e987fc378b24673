"""Explicit Runge-Kutta methods as data: Butcher tableaus that check themselves.

A tableau carries the stages (c, A), the propagated weights b, the error weights e = b - b_hat
(None for a fixed-step method) and a continuous extension ``dense`` (s x d): over a step
[t0, t0 + h], x(t0 + sigma h) = x0 + h * sum_i K_i * sum_j dense[i, j] sigma^(j + 1). The
engine keeps the past as these step polynomials (sec:SimApproach: the delayed value x(t - tau)
comes from the dense output). Construction verifies row sums, the order conditions up to
order 4 (all trees of order <= min(order, 4)), and that the continuous extension reproduces b
at sigma = 1. Methods are looked up in ``TABLEAUS``.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction as F

import numpy as np


@dataclass(frozen=True)
class ButcherTableau:
    name: str
    c: np.ndarray          # (s,)
    A: np.ndarray          # (s, s), strictly lower triangular
    b: np.ndarray          # (s,)
    e: np.ndarray | None   # (s,) b - b_hat, or None for a fixed-step method
    order: int             # order of b
    error_order: int       # order of b_hat (the exponent of the controller is 1/(error_order+1))
    fsal: bool             # the last stage is f(t + h, x_new): reusable as the next first stage
    dense: np.ndarray      # (s, d) continuous extension coefficients
    dense_order: int

    def __post_init__(self):
        s = self.c.size
        check = lambda cond, what: _require(cond, f"tableau {self.name}: {what}")
        check(self.A.shape == (s, s) and self.b.shape == (s,), "inconsistent shapes")
        check(np.allclose(np.triu(self.A), 0.0), "A must be strictly lower triangular (explicit)")
        check(np.allclose(self.A.sum(axis=1), self.c, atol=1e-14), "row sums of A must equal c")
        for cond, value in _order_conditions(self.A, self.b, self.c, min(self.order, 4)):
            check(abs(value) < 1e-13, f"order condition {cond} fails by {value:.3e}")
        if self.e is not None:
            check(self.e.shape == (s,), "e must have one weight per stage")
            bhat = self.b - self.e
            for cond, value in _order_conditions(self.A, bhat, self.c, min(self.error_order, 4)):
                check(abs(value) < 1e-13, f"embedded order condition {cond} fails by {value:.3e}")
        check(self.dense.shape[0] == s, "dense output needs one row per stage")
        check(np.allclose(self.dense.sum(axis=1), self.b, atol=1e-13),
              "dense output must reproduce b at sigma = 1")
        if self.fsal:
            check(np.allclose(self.A[-1], self.b, atol=1e-15) and self.c[-1] == 1.0,
                  "an FSAL method's last stage must be the propagated solution at c = 1")

    @property
    def stages(self) -> int:
        return self.c.size

    @property
    def adaptive(self) -> bool:
        return self.e is not None

    def dense_weights(self, sigma: np.ndarray) -> np.ndarray:
        """Weights w_i(sigma) = sum_j dense[i, j] sigma^(j+1): (..., s)."""
        sigma = np.asarray(sigma, dtype=float)
        powers = sigma[..., None] ** np.arange(1, self.dense.shape[1] + 1)
        return powers @ self.dense.T


def _require(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


def _order_conditions(A, b, c, order):
    """Residuals of the classical order conditions for all rooted trees up to order 4."""
    out = []
    if order >= 1:
        out.append(("sum b = 1", b.sum() - 1.0))
    if order >= 2:
        out.append(("b.c = 1/2", b @ c - 1 / 2))
    if order >= 3:
        out.append(("b.c^2 = 1/3", b @ c ** 2 - 1 / 3))
        out.append(("b.A.c = 1/6", b @ A @ c - 1 / 6))
    if order >= 4:
        out.append(("b.c^3 = 1/4", b @ c ** 3 - 1 / 4))
        out.append(("(b*c).A.c = 1/8", (b * c) @ A @ c - 1 / 8))
        out.append(("b.A.c^2 = 1/12", b @ A @ c ** 2 - 1 / 12))
        out.append(("b.A.A.c = 1/24", b @ A @ A @ c - 1 / 24))
    return out


def _arr(rows) -> np.ndarray:
    return np.array([[float(x) for x in row] for row in rows]) if isinstance(rows[0], list) \
        else np.array([float(x) for x in rows])


# Dormand-Prince 5(4) with Shampine's quartic continuous extension (Math. Comp. 46, 1986).
DP54 = ButcherTableau(
    name="rk45",
    c=_arr([0, F(1, 5), F(3, 10), F(4, 5), F(8, 9), 1, 1]),
    A=_arr([[0] * 7,
            [F(1, 5), 0, 0, 0, 0, 0, 0],
            [F(3, 40), F(9, 40), 0, 0, 0, 0, 0],
            [F(44, 45), F(-56, 15), F(32, 9), 0, 0, 0, 0],
            [F(19372, 6561), F(-25360, 2187), F(64448, 6561), F(-212, 729), 0, 0, 0],
            [F(9017, 3168), F(-355, 33), F(46732, 5247), F(49, 176), F(-5103, 18656), 0, 0],
            [F(35, 384), 0, F(500, 1113), F(125, 192), F(-2187, 6784), F(11, 84), 0]]),
    b=_arr([F(35, 384), 0, F(500, 1113), F(125, 192), F(-2187, 6784), F(11, 84), 0]),
    e=_arr([F(-71, 57600), 0, F(71, 16695), F(-71, 1920), F(17253, 339200), F(-22, 525),
            F(1, 40)]),
    order=5, error_order=4, fsal=True,
    dense=_arr([[1, F(-8048581381, 2820520608), F(8663915743, 2820520608),
                 F(-12715105075, 11282082432)],
                [0, 0, 0, 0],
                [0, F(131558114200, 32700410799), F(-68118460800, 10900136933),
                 F(87487479700, 32700410799)],
                [0, F(-1754552775, 470086768), F(14199869525, 1410260304),
                 F(-10690763975, 1880347072)],
                [0, F(127303824393, 49829197408), F(-318862633887, 49829197408),
                 F(701980252875, 199316789632)],
                [0, F(-282668133, 205662961), F(2019193451, 616988883),
                 F(-1453857185, 822651844)],
                [0, F(40617522, 29380423), F(-110615467, 29380423), F(69997945, 29380423)]]),
    dense_order=4,
)


def _hermite_dense(b: np.ndarray, first: int, last: int) -> np.ndarray:
    """Cubic Hermite continuous extension through x0, x1 with slopes K[first] = f(t0, x0) and
    K[last] = f(t0 + h, x1) (an FSAL stage): the natural interpolant of BS3 as in dde23."""
    s = b.size
    d = np.zeros((s, 3))
    d += np.outer(b, [0.0, 3.0, -2.0])          # (3 s^2 - 2 s^3) (x1 - x0) / h
    d[first] += [1.0, -2.0, 1.0]                 # (s - 2 s^2 + s^3) f0
    d[last] += [0.0, -1.0, 1.0]                  # (s^3 - s^2) f1
    return d


_BS_B = _arr([F(2, 9), F(1, 3), F(4, 9), 0])
# Bogacki-Shampine 3(2), the pair of dde23, FSAL, with its cubic Hermite interpolant.
BS32 = ButcherTableau(
    name="bs23",
    c=_arr([0, F(1, 2), F(3, 4), 1]),
    A=_arr([[0, 0, 0, 0],
            [F(1, 2), 0, 0, 0],
            [0, F(3, 4), 0, 0],
            [F(2, 9), F(1, 3), F(4, 9), 0]]),
    b=_BS_B,
    e=_BS_B - _arr([F(7, 24), F(1, 4), F(1, 3), F(1, 8)]),
    order=3, error_order=2, fsal=True,
    dense=_hermite_dense(_BS_B, 0, 3),
    dense_order=3,
)

# The classical fixed-step RK4 with its cubic continuous extension (order 3).
RK4 = ButcherTableau(
    name="rk4",
    c=_arr([0, F(1, 2), F(1, 2), 1]),
    A=_arr([[0, 0, 0, 0],
            [F(1, 2), 0, 0, 0],
            [0, F(1, 2), 0, 0],
            [0, 0, 1, 0]]),
    b=_arr([F(1, 6), F(1, 3), F(1, 3), F(1, 6)]),
    e=None,
    order=4, error_order=4, fsal=False,
    dense=_arr([[1, F(-3, 2), F(2, 3)],
                [0, 1, F(-2, 3)],
                [0, 1, F(-2, 3)],
                [0, F(-1, 2), F(2, 3)]]),
    dense_order=3,
)

#: method name in the study file -> tableau
TABLEAUS: dict[str, ButcherTableau] = {t.name: t for t in (DP54, BS32, RK4)}
