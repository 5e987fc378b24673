"""Equilibria: solutions of f(x, x, ..., x) = 0 in a box, and the linearisation there.

Every equilibrium other than the one of interest is an invariant set away from it, so by
prop:invSet_notInDOA its norm as a constant function bounds R_X from above (sec:BifApproach).

The search is a multi-start Newton iteration with the symbolic Jacobian
J = A0 + sum_k A_k (:meth:`roa_cli.system.System.jac` at x(t) = x(t - tau_k) = x) from a
deterministic start design: the first 2^m points of the unscrambled Sobol sequence in the box
(m = :data:`SOBOL_LOG2` by default, 1024 points, plus the box centre and any given starts).
Converged points inside the box are merged when they agree to :data:`SAME_TOL` (relative,
max-norm); each equilibrium reports how many starts converged to it.

Shapes: a batch of points is (B, n); one point is (n,).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from roa_cli.bifurcation.roots import LinearDDE
from roa_cli.errors import RoaError

log = logging.getLogger(__name__)

#: log2 of the number of Sobol starts
SOBOL_LOG2 = 10
#: Newton stops when ||f|| <= RES_TOL (1 + ||x||) and the step is below STEP_TOL (1 + ||x||)
RES_TOL = 1.0e-12
STEP_TOL = 1.0e-11
#: Newton iterations per start
MAXIT = 60
#: two converged points are one equilibrium when max|x - y| <= SAME_TOL (1 + max|x|)
SAME_TOL = 1.0e-6
#: a state missing from the box ranges over [x_ref - DEFAULT_HALF_WIDTH, x_ref + DEFAULT_HALF_WIDTH]
DEFAULT_HALF_WIDTH = 10.0


class EquilibriumError(RoaError):
    """No equilibrium where one was asked for (Newton did not converge)."""


@dataclass(frozen=True)
class Equilibrium:
    """An equilibrium x (n,), how many starts converged to it, and its residual ||f(x)||."""

    x: np.ndarray
    starts: int
    residual: float


def linearise(system, x: np.ndarray) -> LinearDDE:
    """The linearisation x' = A0 x + sum_k A_k x(t - tau_k) of ``system`` at the point x (n,)."""
    x = np.asarray(x, dtype=float).reshape(1, system.n)
    A0, A = system.jac(x, np.broadcast_to(x, (system.K, 1, system.n)))
    return LinearDDE(A0[0], A[:, 0], np.asarray(system.delays, dtype=float))


def _jacobian(system, x: np.ndarray) -> np.ndarray:
    A0, A = system.jac(x, np.broadcast_to(x, (system.K,) + x.shape))
    return A0 + A.sum(axis=0)


def newton(system, x0: np.ndarray, *, maxit: int = MAXIT) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray]:
    """Damped Newton on f(x, ..., x) = 0 for a batch of starts x0 (B, n).

    Returns (x (B, n), converged (B,) bool, residual (B,) = ||f(x)||_2). The step solves
    J dx = -f by least squares (a singular J does not stop the batch); it is halved up to 8
    times while ||f|| does not decrease. Non-finite iterates are marked not converged.
    """
    x = np.array(x0, dtype=float, copy=True).reshape(-1, system.n)
    B = x.shape[0]
    active = np.ones(B, dtype=bool)
    done = np.zeros(B, dtype=bool)
    with np.errstate(all="ignore"):
        F = system.equilibrium_residual(x)
        res = np.linalg.norm(F, axis=1)
        for _ in range(maxit):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            xi, Fi, ri = x[idx], F[idx], res[idx]
            finite = np.isfinite(ri) & np.all(np.isfinite(xi), axis=1)
            J = _jacobian(system, np.where(finite[:, None], xi, 0.0))
            J[~np.all(np.isfinite(J), axis=(1, 2))] = np.eye(system.n)
            step = -np.einsum("bij,bj->bi", np.linalg.pinv(J, rcond=1e-13),
                              np.where(finite[:, None], Fi, 0.0))
            alpha = np.ones(idx.size)
            xn = xi + step
            Fn = system.equilibrium_residual(xn)
            rn = np.linalg.norm(Fn, axis=1)
            for _ in range(8):
                worse = ~(rn < ri) & (ri > RES_TOL * (1 + np.abs(xi).max(axis=1)))
                worse &= finite
                if not worse.any():
                    break
                alpha[worse] *= 0.5
                xn[worse] = xi[worse] + alpha[worse, None] * step[worse]
                Fn[worse] = system.equilibrium_residual(xn[worse])
                rn[worse] = np.linalg.norm(Fn[worse], axis=1)
            x[idx], F[idx], res[idx] = xn, Fn, rn
            scale = 1.0 + np.abs(xn).max(axis=1)
            small = (rn <= RES_TOL * scale) & \
                (np.abs(alpha[:, None] * step).max(axis=1) <= STEP_TOL * scale)
            bad = ~np.isfinite(rn) | ~np.all(np.isfinite(xn), axis=1)
            done[idx[small & ~bad]] = True
            active[idx[small | bad]] = False
    done &= np.isfinite(res) & (res <= RES_TOL * (1.0 + np.abs(x).max(axis=1)) * 10)
    return x, done, res


def refine_equilibrium(system, x0: np.ndarray) -> np.ndarray:
    """Newton from one start x0 (n,); raises :class:`EquilibriumError` if it fails."""
    x, ok, res = newton(system, np.asarray(x0, dtype=float).reshape(1, -1))
    if not ok[0]:
        raise EquilibriumError(f"no equilibrium found near {np.asarray(x0).tolist()} "
                               f"(Newton ended at residual {res[0]:.3g})")
    return x[0]


def box_bounds(system, box: dict | None, x_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (n,) of the search box; missing states get x_ref +- 10."""
    lo = np.asarray(x_ref, dtype=float) - DEFAULT_HALF_WIDTH
    hi = np.asarray(x_ref, dtype=float) + DEFAULT_HALF_WIDTH
    for name, (a, b) in (box or {}).items():
        i = system.states.index(name)
        lo[i], hi[i] = float(a), float(b)
    return lo, hi


def start_design(lo: np.ndarray, hi: np.ndarray, log2: int = SOBOL_LOG2) -> np.ndarray:
    """2^log2 unscrambled Sobol points scaled to the box [lo, hi], then its centre: (B, n)."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    unit = qmc.Sobol(d=lo.size, scramble=False).random_base2(log2)
    pts = lo + unit * (hi - lo)
    return np.vstack([pts, (lo + hi)[None, :] / 2.0])


def find_equilibria(system, box: dict | None = None, *, x_ref: np.ndarray | None = None,
                    extra_starts: np.ndarray | None = None,
                    log2: int = SOBOL_LOG2) -> list[Equilibrium]:
    """Every equilibrium found in the box (see the module docstring), sorted by norm ||x||_2.

    ``x_ref`` (default 0) centres the default ranges of states missing from ``box``;
    ``extra_starts`` (S, n) are added to the design.
    """
    n = system.n
    x_ref = np.zeros(n) if x_ref is None else np.asarray(x_ref, dtype=float)
    lo, hi = box_bounds(system, box, x_ref)
    starts = start_design(lo, hi, log2)
    if extra_starts is not None:
        starts = np.vstack([starts, np.asarray(extra_starts, dtype=float).reshape(-1, n)])
    x, ok, res = newton(system, starts)
    slack = 1e-9 * (1.0 + np.abs(hi - lo))
    inside = ok & np.all((x >= lo - slack) & (x <= hi + slack), axis=1)
    found: list[list] = []     # [x, count, residual]
    for xi, ri in zip(x[inside], res[inside]):
        for item in found:
            if np.max(np.abs(item[0] - xi)) <= SAME_TOL * (1.0 + np.max(np.abs(xi))):
                item[1] += 1
                if ri < item[2]:
                    item[0], item[2] = xi, ri
                break
        else:
            found.append([xi, 1, ri])
    log.info("equilibria: %d of %d starts converged inside the box, %d distinct",
             int(inside.sum()), starts.shape[0], len(found))
    out = [Equilibrium(x=np.where(np.abs(f[0]) < 1e-14, 0.0, f[0]), starts=int(f[1]),
                       residual=float(f[2])) for f in found]
    out.sort(key=lambda e: (float(np.linalg.norm(e.x)), tuple(e.x)))
    return out
