"""The largest radius r where dv/dt < 0, and R_check = r sqrt(alpha1 / alpha2).

With a = |x(t)|, b = |x_D(t - h)|, J = (int_{-h}^0 |x_D(t + theta)|^2)^(1/2) and the bounds of
roa_cli.lower.functional and roa_cli.lower.remainder, for every segment with |x(s)| <= r on
[t - h, t] (docs/lower.md, step 4):

    dv/dt <= -[a, b, J] S(r) [a, b, J]^T,
    S = [[w0 - 2 g0 u0, -g1 u0, -g0 mu], [-g1 u0, w1, -g1 mu], [-g0 mu, -g1 mu, w2]],

g0, g1 = gamma0(r), gamma1(r); u0 and mu are taken over the rows where g is not identically
zero (``u0g``, ``mug``: g^T U(0) x only sees those rows). S has non-positive off-diagonal entries, so on the nonnegative
orthant the form is positive exactly when S is positive definite. If it is, a solution from phi
with ||phi|| < R_check keeps alpha1 |x(t)|^2 <= v(x_t) <= v(phi) <= alpha2 ||phi||^2 <
alpha1 r^2, hence stays in the ball of radius r, where v decreases strictly: x_e attracts it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from roa_cli.lower.functional import Constants, alpha2


def s_matrix(c: Constants, g0, g1, with_delay: bool) -> np.ndarray:
    """S for arrays g0, g1 (R,) -> (R, 3, 3) (or (R, 1, 1) without delayed states)."""
    g0 = np.atleast_1d(np.asarray(g0, dtype=float))
    g1 = np.atleast_1d(np.asarray(g1, dtype=float))
    if not with_delay:
        return (c.w0 - 2 * g0 * c.u0g)[:, None, None]
    S = np.empty((g0.size, 3, 3))
    S[:, 0, 0] = c.w0 - 2 * g0 * c.u0g
    S[:, 1, 1] = c.w1
    S[:, 2, 2] = c.w2
    S[:, 0, 1] = S[:, 1, 0] = -g1 * c.u0g
    S[:, 0, 2] = S[:, 2, 0] = -g0 * c.mug
    S[:, 1, 2] = S[:, 2, 1] = -g1 * c.mug
    return S


def margin(c: Constants, g0, g1, with_delay: bool) -> np.ndarray:
    """lambda_min(S) for each radius (positive: dv/dt < 0 there); nan bounds count as -inf."""
    S = s_matrix(c, g0, g1, with_delay)
    bad = ~np.all(np.isfinite(S), axis=(1, 2))
    lam = np.linalg.eigvalsh(np.where(bad[:, None, None], 0.0, S))[:, 0]
    return np.where(bad, -np.inf, lam)


@dataclass
class GammaTable:
    """gamma0, gamma1 on a geometric grid of radii (computed once, used by the search)."""

    r: np.ndarray
    g0: np.ndarray
    g1: np.ndarray

    @classmethod
    def build(cls, remainder, r_min: float = 1e-6, r_max: float = 1e3, ratio: float = 1.02):
        r = np.exp(np.arange(math.log(r_min), math.log(r_max) + 1e-12, math.log(ratio)))
        g0, g1 = remainder.gammas(r)
        return cls(r, g0, g1)


@dataclass
class Estimate:
    """R_check and what it rests on."""

    R_check: float
    r: float
    alpha1: float
    alpha2: float
    gamma0: float
    gamma1: float
    margin: float
    constants: Constants
    weights: object
    notes: list = field(default_factory=list)


def radius_fast(c: Constants, table: GammaTable, with_delay: bool) -> float:
    """The largest grid radius with a positive margin, refined by linear interpolation of the
    margin to the next grid point (an estimate for the search; :func:`radius` decides)."""
    lam = margin(c, table.g0, table.g1, with_delay)
    ok = lam > 0
    if not ok[0]:
        return 0.0
    bad = np.flatnonzero(~ok)
    k = int(bad[0]) - 1 if bad.size else len(ok) - 1
    if k + 1 >= len(ok) or not np.isfinite(lam[k + 1]):
        return float(table.r[k])
    t = lam[k] / (lam[k] - lam[k + 1])
    return float(table.r[k] + t * (table.r[k + 1] - table.r[k]))


def radius(c: Constants, remainder, table: GammaTable, with_delay: bool,
           iterations: int = 40) -> tuple[float, float, float, float]:
    """(r, gamma0(r), gamma1(r), lambda_min S(r)): the largest r, by bisection with the exact
    remainder bound, at which S(r) is positive definite (the grid brackets it)."""
    lam = margin(c, table.g0, table.g1, with_delay)
    ok = lam > 0
    if not ok[0]:
        return 0.0, 0.0, 0.0, float(lam[0])
    bad = np.flatnonzero(~ok)
    k = int(bad[0]) - 1 if bad.size else len(ok) - 1
    lo = float(table.r[k])
    best = (lo, float(table.g0[k]), float(table.g1[k]), float(lam[k]))
    if not bad.size:
        return best
    hi = float(table.r[k + 1])
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        g0, g1 = remainder.gammas(mid)
        m = float(margin(c, g0, g1, with_delay)[0])
        if m > 0:
            lo, best = mid, (mid, float(g0[0]), float(g1[0]), m)
        else:
            hi = mid
        if hi - lo <= 1e-10 * hi:
            break
    return best


def estimate(c: Constants, weights, remainder, table: GammaTable, space: str, outer: float,
             with_delay: bool) -> Estimate:
    """R_check for one choice of the weights."""
    a2 = alpha2(c, space, outer)
    a1 = min(c.alpha1, a2)
    r, g0, g1, lam = radius(c, remainder, table, with_delay)
    R = r * math.sqrt(a1 / a2) if a2 > 0 and r > 0 else 0.0
    return Estimate(R, r, a1, a2, g0, g1, lam, c, weights)
