"""The norms of the state space X (sec:SelectionOfTheBanachSpace): ``pc``, ``quotient``, ``m2``.

Every norm here is built from two parts of a function phi on [-tau_max, 0] (an initial function
or a state x_t, x_t(theta) = x(t + theta)):

- the *history part* of the components whose whole history counts (index ``history_idx``):
  ``sup_theta ||phi^I(theta)||_2`` (kind ``"sup"``) or ``(int ||phi^I(theta)||_2^2 dtheta)^(1/2)``
  (kind ``"l2"``);
- the *point part* ``||phi^P(0)||_2`` of the components that count only by their value at 0
  (index ``point_idx``);

joined by an outer p-norm, p in {1, 2, inf}:

=========  ==========================  ==================  ==================  =========
space      norm                        history part        point part          outer
=========  ==========================  ==================  ==================  =========
pc         sup ||phi(theta)||_2        sup, all states     none                (any)
quotient   eq:QNorm, eq:QNorm_PC       sup, ``history``    the other states    ``outer``
m2         ||phi(0)||_2 + ||phi||_L2   l2, all states      all states          1 (a sum)
=========  ==========================  ==================  ==================  =========

The registry :data:`NORMS` maps a ``norm.space`` name to its class; :func:`make_norm` builds one
from a :class:`~roa_cli.study.schema.NormSpec`. Each norm is evaluated

- of a batch of initial functions given as a callable (:meth:`Norm.of_function`),
- of a batch of Hermite tables, exactly for the interpolant (:meth:`Norm.of_table`),
- of constants (:meth:`Norm.of_constant`),
- along trajectories: r(t_k) = ||x_{t_k}|| on a uniform output grid, whole or streamed in
  chunks (:meth:`Norm.sliding`, :meth:`Norm.sliding_state`, :class:`SlidingState`).

Shapes: batches first, (B, J, n) for functions at J times, (B, N, n) for trajectory samples.
See docs/norms.md for the precise definitions and the accuracy of each evaluation.
"""

from __future__ import annotations

import abc
import logging
import math
from dataclasses import dataclass
from typing import Callable, ClassVar, Optional, Sequence

import numpy as np

from roa_cli.dde.initial import HistoryTable
from roa_cli.errors import StudyError
from roa_cli.expr.parse import suggestion

log = logging.getLogger(__name__)

#: the accepted p of the outer norm
OUTER_P = (1.0, 2.0, math.inf)

#: golden-section iterations of the sup refinement (shrinks a bracket by 0.618**n)
_GOLDEN_ITERS = 80
#: grid local maxima refined per row
_CANDIDATES = 4
#: Gauss-Legendre points per panel of the L2 quadrature
_GL_POINTS = 20

PhiCallable = Callable[[np.ndarray], np.ndarray]
OneSided = Callable[[np.ndarray, str], np.ndarray]


# ----------------------------------------------------------------------------------------------
# small helpers


def euclid(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """||x[..., idx]||_2 over the last axis (...,); zeros for an empty index. Overflow -> inf."""
    x = np.asarray(x, dtype=float)
    if len(idx) == 0:
        return np.zeros(x.shape[:-1])
    sub = x[..., idx]
    if sub.shape[-1] == 1:
        return np.abs(sub[..., 0])
    with np.errstate(over="ignore", invalid="ignore"):
        return np.hypot.reduce(sub, axis=-1)


def outer_norm(a: np.ndarray, b: np.ndarray, p: float) -> np.ndarray:
    """||(a, b)||_p for a, b >= 0 (elementwise), p in {1, 2, inf}."""
    with np.errstate(over="ignore", invalid="ignore"):
        if p == 1.0:
            return a + b
        if p == 2.0:
            return np.hypot(a, b)
        return np.maximum(a, b)


def window_geometry(tau: float, dt: float) -> tuple[int, float, int]:
    """How the window [t_k - tau, t_k] meets the output grid t_j = j dt.

    Returns (L, frac, K): the samples j = k - L .. k lie in the window of sample k (L =
    floor(tau / dt), with tau / dt within 1e-9 of an integer counted as that integer);
    frac = tau / dt - L in [0, 1) is the uncovered fraction of the panel before sample k - L;
    K is the number of window starts s_k = k dt - tau that lie before 0 (k = 0 .. K-1).
    """
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    if tau == 0.0:
        return 0, 0.0, 0
    ratio = tau / dt
    nearest = round(ratio)
    if abs(ratio - nearest) <= 1e-9 * max(1.0, ratio):
        return int(nearest), 0.0, int(nearest)
    L = int(math.floor(ratio))
    return L, ratio - L, L + 1


def _call(phi: PhiCallable, theta: np.ndarray, batch: int, n: int) -> np.ndarray:
    out = np.asarray(phi(theta), dtype=float)
    want = (batch, theta.shape[-1], n)
    if out.shape != want:
        try:
            out = np.broadcast_to(out, want)
        except ValueError:
            raise ValueError(f"phi returned shape {out.shape}, expected {want}") from None
    return out


def _golden_max(f: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray,
                scale: float) -> np.ndarray:
    """Elementwise max of f on brackets [lo, hi] by golden-section search (vectorised).

    Returns the largest value f took at any evaluated point (a lower bound of the bracket's
    max that converges to it for a unimodal f). ``scale`` sets the stopping width.
    """
    r = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo.copy(), hi.copy()
    c = b - r * (b - a)
    d = a + r * (b - a)
    fc, fd = f(c), f(d)
    best = np.fmax(fc, fd)
    stop = 4.0 * np.spacing(max(scale, 1e-300))
    for _ in range(_GOLDEN_ITERS):
        if np.all(b - a <= stop):
            break
        left = fc >= fd                      # keep [a, d]; else keep [c, b]
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        new = np.where(left, b - r * (b - a), a + r * (b - a))
        fnew = f(new)
        c, d = np.where(left, new, d), np.where(left, c, new)
        fc, fd = np.where(left, fnew, fd), np.where(left, fc, fnew)
        best = np.fmax(best, fnew)
    return best


# ----------------------------------------------------------------------------------------------
# cubic Hermite segments: exact sup and exact integral of the interpolant


def hermite_coefficients(y0, f0, y1, f1, h) -> np.ndarray:
    """Power coefficients a_0..a_3 (in u = (theta - theta_j) / h) of the cubic Hermite
    interpolant: y0, f0, y1, f1 (..., c), h broadcastable to (..., 1) -> (4, ..., c)."""
    hf0, hf1 = h * f0, h * f1
    return np.stack((y0, hf0, -3.0 * y0 - 2.0 * hf0 + 3.0 * y1 - hf1,
                     2.0 * y0 + hf0 - 2.0 * y1 + hf1))


def _cubic_eval(a: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The cubic with coefficients a (4, M, c) at u (M, K) -> (M, K, c) (Horner)."""
    uu = u[:, :, None]
    with np.errstate(over="ignore", invalid="ignore"):
        return a[0][:, None] + uu * (a[1][:, None] + uu * (a[2][:, None] + uu * a[3][:, None]))


def _quadratic_roots(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Real parts of the roots of A u^2 + B u + C (M,) -> (M, 2); nan where there is none.

    Degenerate leading coefficients fall back to the linear root; complex pairs give their
    common real part (a harmless extra candidate)."""
    scale = np.abs(A) + np.abs(B) + np.abs(C)
    quad = np.abs(A) > 1e-14 * scale
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        disc = B * B - 4.0 * A * C
        sq = np.sqrt(np.maximum(disc, 0.0))
        q = -0.5 * (B + np.where(B >= 0, sq, -sq))
        r1 = np.where(disc >= 0, q / A, -B / (2.0 * A))
        r2 = np.where(disc >= 0, C / q, -B / (2.0 * A))
        lin = -C / B
    r1 = np.where(quad, r1, lin)
    r2 = np.where(quad, r2, np.nan)
    return np.stack((r1, r2), axis=-1)


def _poly_roots_real_part(coef: np.ndarray) -> np.ndarray:
    """Real parts of all roots of sum_k coef[:, k] u^k (M, D+1) -> (M, D), nan-padded.

    Leading coefficients below 1e-13 of the largest are dropped (the degree falls); rows are
    grouped by degree and solved by batched companion-matrix eigenvalues."""
    M, D1 = coef.shape
    D = D1 - 1
    out = np.full((M, D), np.nan)
    big = np.max(np.abs(coef), axis=1)
    keep = np.abs(coef) > 1e-13 * big[:, None]
    deg = np.where(keep.any(axis=1), D - np.argmax(keep[:, ::-1], axis=1), 0)
    for d in range(1, D + 1):
        rows = np.flatnonzero(deg == d)
        if rows.size == 0:
            continue
        c = coef[rows, : d + 1]
        with np.errstate(over="ignore", invalid="ignore"):
            monic = c[:, :d] / c[:, d:d + 1]
        comp = np.zeros((rows.size, d, d))
        if d > 1:
            comp[:, np.arange(1, d), np.arange(d - 1)] = 1.0
        comp[:, :, -1] = -monic
        good = np.all(np.isfinite(comp), axis=(1, 2))
        roots = np.full((rows.size, d), np.nan)
        if good.any():
            roots[good] = np.linalg.eigvals(comp[good]).real
        out[rows, :d] = roots
    return out


def cubic_norm_max(a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """max over u in [lo, hi] of ||p(u)||_2 for cubics p with coefficients a (4, M, c).

    Exact up to rounding: the candidates are lo, hi and the critical points of ||p||^2 in
    [lo, hi], from the derivative's roots (a quadratic for c = 1, a quintic otherwise).
    """
    _, M, c = a.shape
    if M == 0:
        return np.zeros(0)
    # constant cubics (a_1 = a_2 = a_3 = 0, as from constant pieces): every candidate
    # evaluates to a_0 (up to the sign of a zero), so the max is ||a_0||, bit for bit
    # (tests/test_norms.py pins it against the general path)
    const = np.all(a[1:] == 0.0, axis=(0, 2))
    if not const.any():
        return _cubic_norm_max_general(a, lo, hi)
    out = euclid(a[0], np.arange(c))
    if not const.all():
        rest = np.flatnonzero(~const)
        lo, hi = np.broadcast_to(lo, (M,)), np.broadcast_to(hi, (M,))
        out[rest] = _cubic_norm_max_general(a[:, rest], lo[rest], hi[rest])
    return out


def _cubic_norm_max_general(a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """cubic_norm_max from the candidates of every cubic (no constant shortcut)."""
    _, M, c = a.shape
    if c == 1:
        s = a[:, :, 0]
        crit = _quadratic_roots(3.0 * s[3], 2.0 * s[2], s[1])
    else:
        q = np.zeros((M, 7))
        for i in range(4):
            for j in range(4):
                q[:, i + j] += np.sum(a[i] * a[j], axis=-1)
        dq = q[:, 1:] * np.arange(1, 7)
        crit = _poly_roots_real_part(dq)
    crit = np.where(np.isfinite(crit), crit, lo[:, None])
    u = np.concatenate((lo[:, None], hi[:, None], np.clip(crit, lo[:, None], hi[:, None])),
                       axis=1)
    vals = euclid(_cubic_eval(a, u), np.arange(c))
    return np.max(vals, axis=1)


_GL4_X, _GL4_W = np.polynomial.legendre.leggauss(4)


def cubic_norm_sq_integral(a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """int_lo^hi ||p(u)||_2^2 du for cubics a (4, M, c): exact (4-point Gauss, degree 6)."""
    u = lo[:, None] + (hi - lo)[:, None] * (_GL4_X[None, :] + 1.0) / 2.0
    p = _cubic_eval(a, u)
    with np.errstate(over="ignore", invalid="ignore"):
        g = np.sum(p * p, axis=-1)
        return (hi - lo) / 2.0 * (g @ _GL4_W)


# ----------------------------------------------------------------------------------------------
# the initial function as seen by a sliding window


@dataclass(frozen=True)
class InitialWindow:
    """The initial function's share of the windows [t_k - tau_max, t_k] that start before 0.

    For the window starts s_k = k dt - tau_max < 0, k = 0 .. K-1 (K from
    :func:`window_geometry`):

    sup:       (B, K) exact sup over theta in [s_k, 0] of ||phi^I(theta)||_2 (kind "sup")
    integral:  (B, K) exact int_{s_k}^0 ||phi^I(theta)||_2^2 dtheta (kind "l2")

    Build it with :meth:`Norm.initial_window` from the table the integrator receives.
    """

    dt: float
    tau_max: float
    batch: int
    sup: Optional[np.ndarray] = None
    integral: Optional[np.ndarray] = None

    @property
    def geometry(self) -> tuple[int, float, int]:
        return window_geometry(self.tau_max, self.dt)

    def rows(self, index) -> "InitialWindow":
        """The window restricted to some batch rows."""
        sup = None if self.sup is None else self.sup[index]
        integral = None if self.integral is None else self.integral[index]
        b = (sup if sup is not None else integral)
        batch = b.shape[0] if b is not None else len(np.arange(self.batch)[index])
        return InitialWindow(self.dt, self.tau_max, batch, sup, integral)


# ----------------------------------------------------------------------------------------------
# the norms


class Norm(abc.ABC):
    """A norm of the state space (see the module docstring for the parts it is made of).

    Contract of a norm class: the class attributes ``name`` and ``history_kind`` ("sup" or
    "l2"), a classmethod ``from_spec(spec, states, tau_max)``; everything else is shared.
    Attributes: ``states``, ``tau_max``, ``history_idx``, ``point_idx`` (int arrays), ``outer``.
    """

    name: ClassVar[str] = ""
    history_kind: ClassVar[str] = "sup"

    def __init__(self, states: Sequence[str], tau_max: float, history_idx: Sequence[int],
                 point_idx: Sequence[int], outer: float = 2.0):
        tau_max = float(tau_max)
        if not (math.isfinite(tau_max) and tau_max >= 0.0):
            raise ValueError(f"tau_max must be finite and >= 0, got {tau_max}")
        self.states = tuple(states)
        self.n = len(self.states)
        self.tau_max = tau_max
        self.history_idx = np.asarray(sorted(set(int(i) for i in history_idx)), dtype=int)
        self.point_idx = np.asarray(sorted(set(int(i) for i in point_idx)), dtype=int)
        self.outer = float(outer)

    @classmethod
    @abc.abstractmethod
    def from_spec(cls, spec, states: tuple[str, ...], tau_max: float) -> "Norm":
        """Provided by each subclass (see the class docstring)."""

    def __repr__(self) -> str:
        hist = [self.states[i] for i in self.history_idx]
        point = [self.states[i] for i in self.point_idx]
        return (f"{type(self).__name__}(history={hist}, point={point}, outer={self.outer}, "
                f"tau_max={self.tau_max})")

    @property
    def history_states(self) -> tuple[str, ...]:
        return tuple(self.states[i] for i in self.history_idx)

    # -- the two parts ---------------------------------------------------------------------
    def history_values(self, x: np.ndarray) -> np.ndarray:
        """||x^I||_2 of points x (..., n) -> (...)."""
        return euclid(x, self.history_idx)

    def point_values(self, x: np.ndarray) -> np.ndarray:
        """||x^P||_2 of points x (..., n) -> (...)."""
        return euclid(x, self.point_idx)

    def combine(self, history: np.ndarray, point: np.ndarray) -> np.ndarray:
        """The outer norm of (history part, point part)."""
        return outer_norm(history, point, self.outer)

    def instantaneous(self, x: np.ndarray) -> np.ndarray:
        """A lower bound of ||x_t|| from x(t) alone: x (..., n) -> (...).

        ``combine(||x^I(t)||, ||x^P(t)||)`` for sup norms (x(t) = x_t(0) is in the sup),
        ``||x(t)||_2`` for m2. Rows with a lower bound above a threshold need no exact r."""
        point = self.point_values(x)
        hist = self.history_values(x) if self.history_kind == "sup" else np.zeros_like(point)
        return self.combine(hist, point)

    # -- constants -------------------------------------------------------------------------
    def of_constant(self, x: np.ndarray) -> np.ndarray:
        """The norm of the constant functions phi(theta) = x: x (B, n) -> (B,)."""
        x = np.asarray(x, dtype=float)
        h = self.history_values(x)
        if self.history_kind == "l2":
            h = h * math.sqrt(self.tau_max)
        return self.combine(h, self.point_values(x))

    # -- callables -------------------------------------------------------------------------
    def of_function(self, phi: PhiCallable, breaks: np.ndarray, batch: int, *,
                    one_sided: Optional[OneSided] = None, grid: int = 4096) -> np.ndarray:
        """The norm of B initial functions given as a vectorised callable -> (B,).

        ``phi(theta)``: theta (J,) shared by all rows or (B, J) one row of times per function
        -> (B, J, n), the point values of phi. ``breaks``: the theta where phi may jump (0 may
        be among them). ``one_sided(theta (J,), side)`` with side "left"/"right", if given,
        returns the one-sided limits phi(theta-) / phi(theta+); otherwise they are taken at
        theta -/+ eps, eps = 64 ulp(max(tau_max, 1)).

        sup: the maximum of ||phi^I|| over a grid of about ``grid`` points split at the breaks
        (with the one-sided limits at both ends of each piece and the point values at the
        breaks and at 0), then a golden-section refinement of the best grid local maxima of
        each row. l2: composite 20-point Gauss-Legendre on each piece between breaks, panels
        doubled until two successive results agree to 1e-13.
        """
        B, n = int(batch), self.n
        phi0 = _call(phi, np.zeros(1), B, n)[:, 0, :]
        point = self.point_values(phi0)
        if len(self.history_idx) == 0:
            hist = np.zeros(B)
        elif self.tau_max == 0.0:
            hist = self.history_values(phi0) if self.history_kind == "sup" else np.zeros(B)
        elif self.history_kind == "sup":
            hist = self._sup_of_function(phi, breaks, B, one_sided, grid)
        else:
            hist = np.sqrt(self._l2_of_function(phi, breaks, B))
        return self.combine(hist, point)

    def _knots(self, breaks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tau = self.tau_max
        b = np.asarray(breaks, dtype=float).ravel()
        interior = np.unique(b[(b > -tau) & (b < 0.0)])
        knots = np.concatenate(([-tau], interior, [0.0]))
        is_break = np.concatenate(([np.any(b == -tau)], np.ones(interior.size, dtype=bool),
                                   [np.any(b == 0.0)]))
        return knots, is_break

    def _sup_of_function(self, phi, breaks, B, one_sided, grid) -> np.ndarray:
        n, tau = self.n, self.tau_max
        knots, is_break = self._knots(breaks)
        eps = 64.0 * np.spacing(max(tau, 1.0))
        hv = self.history_values

        thetas, piece_of = [], []
        for i in range(knots.size - 1):
            a, b = knots[i], knots[i + 1]
            m = max(16, int(math.ceil(grid * (b - a) / tau)))
            if b - a <= 4 * eps * m:
                m = 1
            t = np.linspace(a, b, m + 1)
            thetas.append(t)
            piece_of.append(np.full(t.size, i))
        theta = np.concatenate(thetas)
        piece = np.concatenate(piece_of)
        first = np.r_[True, piece[1:] != piece[:-1]]
        last = np.r_[piece[1:] != piece[:-1], True]
        # piece ends at breaks take the one-sided limit from inside the piece
        right_lim = first & is_break[piece]            # the piece starts at a break: phi(a+)
        left_lim = last & is_break[piece + 1]          # the piece ends at a break: phi(b-)
        plain = ~(right_lim | left_lim)
        vals = np.empty((B, theta.size))
        vals[:, plain] = hv(_call(phi, theta[plain], B, n))
        coords = theta.copy()
        for mask, side, shift in ((right_lim, "right", eps), (left_lim, "left", -eps)):
            if not mask.any():
                continue
            if one_sided is not None:
                vals[:, mask] = hv(_call(lambda th: one_sided(th, side), theta[mask], B, n))
            else:
                shifted = theta[mask] + shift
                coords[mask] = shifted
                vals[:, mask] = hv(_call(phi, shifted, B, n))
        best = np.max(vals, axis=1)
        # point values at the breaks and at 0
        pts = np.unique(np.concatenate((knots[is_break], [0.0])))
        best = np.fmax(best, np.max(hv(_call(phi, pts, B, n)), axis=1))

        # refine the best grid local maxima of each row inside their pieces
        G = theta.size
        neg = -np.inf
        prev = np.where(first[None, :], neg, np.roll(vals, 1, axis=1))
        nxt = np.where(last[None, :], neg, np.roll(vals, -1, axis=1))
        cand = np.where((vals >= prev) & (vals >= nxt), vals, neg)
        C = min(_CANDIDATES, G)
        k = np.argpartition(-cand, C - 1, axis=1)[:, :C] if G > C else \
            np.broadcast_to(np.arange(G), (B, G)).copy()
        ok = np.isfinite(np.take_along_axis(cand, k, axis=1))
        lo = np.where(first[k], coords[k], coords[np.maximum(k - 1, 0)])
        hi = np.where(last[k], coords[k], coords[np.minimum(k + 1, G - 1)])
        lo = np.where(ok, lo, coords[k])
        hi = np.where(ok, hi, coords[k])

        def f(th):
            return hv(_call(phi, th, B, n))

        refined = _golden_max(f, lo, hi, tau)
        refined = np.where(ok, refined, neg)
        return np.fmax(best, np.max(refined, axis=1))

    def _l2_of_function(self, phi, breaks, B, rtol: float = 1e-13,
                        max_panels: int = 1024) -> np.ndarray:
        n = self.n
        knots, _ = self._knots(breaks)
        xg, wg = np.polynomial.legendre.leggauss(_GL_POINTS)
        panels = 4
        prev = None
        while True:
            th, w = [], []
            for i in range(knots.size - 1):
                edges = np.linspace(knots[i], knots[i + 1], panels + 1)
                mid = (edges[1:] + edges[:-1]) / 2.0
                half = (edges[1:] - edges[:-1]) / 2.0
                th.append((mid[:, None] + half[:, None] * xg[None, :]).ravel())
                w.append((half[:, None] * wg[None, :]).ravel())
            theta, weights = np.concatenate(th), np.concatenate(w)
            h = self.history_values(_call(phi, theta, B, n))
            with np.errstate(over="ignore", invalid="ignore"):
                total = (h * h) @ weights
                if prev is not None and np.all(np.abs(total - prev) <= rtol * np.abs(total)
                                               + 1e-300):
                    return total
            if panels >= max_panels:
                log.warning("L2 quadrature of initial functions not converged to %g "
                            "with %d panels per piece", rtol, panels)
                return total
            prev = total
            panels *= 2

    # -- tables ----------------------------------------------------------------------------
    def _segments(self, table: HistoryTable) -> np.ndarray:
        """Hermite coefficients of the history components: (4, B, J-1, c)."""
        idx = self.history_idx
        v, s = table.values[..., idx], table.slopes[..., idx]
        h = np.diff(table.theta)[None, :, None]
        return hermite_coefficients(v[:, :-1], s[:, :-1], v[:, 1:], s[:, 1:], h)

    def _segment_sup(self, table: HistoryTable) -> np.ndarray:
        """(B, J-1): max of ||phi^I|| of each segment's cubic; a zero-length segment (a jump)
        holds the norm of its right value."""
        a = self._segments(table)
        _, B, S, c = a.shape
        flat = a.reshape(4, B * S, c)
        ones = np.ones(B * S)
        out = cubic_norm_max(flat, 0.0 * ones, ones).reshape(B, S)
        zero = np.diff(table.theta) == 0
        if zero.any():
            out[:, zero] = self.history_values(table.values[:, 1:][:, zero])
        return out

    def _segment_l2(self, table: HistoryTable) -> np.ndarray:
        """(B, J-1): int of ||phi^I||^2 over each segment of the interpolant."""
        a = self._segments(table)
        _, B, S, c = a.shape
        ones = np.ones(B * S)
        unit = cubic_norm_sq_integral(a.reshape(4, B * S, c), 0.0 * ones, ones).reshape(B, S)
        return unit * np.diff(table.theta)[None, :]

    def _check_table(self, table: HistoryTable) -> None:
        if table.values.shape[2] != self.n:
            raise ValueError(f"table has {table.values.shape[2]} states, the norm {self.n}")
        if table.tau_max < self.tau_max * (1.0 - 1e-12):
            raise ValueError(f"table covers [-{table.tau_max}, 0], the norm needs "
                             f"[-{self.tau_max}, 0]")

    def of_table(self, table: HistoryTable) -> np.ndarray:
        """The norm of the cubic Hermite interpolants of a table -> (B,), exact up to rounding.

        sup: the per-segment maximum of the cubic from the roots of its derivative; l2: exact
        Gauss quadrature of the degree-6 integrand. The table must start at -tau_max (a longer
        table is cut at -tau_max)."""
        self._check_table(table)
        table = self._restrict(table)
        point = self.point_values(table.initial_state())
        B = table.batch
        if len(self.history_idx) == 0:
            hist = np.zeros(B)
        elif self.history_kind == "sup":
            hist = np.max(self._segment_sup(table), axis=1)
        else:
            hist = np.sqrt(np.sum(self._segment_l2(table), axis=1))
        return self.combine(hist, point)

    def _restrict(self, table: HistoryTable) -> HistoryTable:
        """The table cut to [-tau_max, 0] (unchanged if it starts there)."""
        th = table.theta
        if th[0] >= -self.tau_max:
            return table
        s = np.array([-self.tau_max])
        B = table.batch
        j = int(np.searchsorted(th, s[0], side="right") - 1)
        j = min(j, th.size - 2)
        left = table.evaluate(np.full(B, s[0]))
        # slope at the cut from the segment's cubic
        h = th[j + 1] - th[j]
        a = hermite_coefficients(table.values[:, j], table.slopes[:, j], table.values[:, j + 1],
                                 table.slopes[:, j + 1], h)
        u = (s[0] - th[j]) / h
        slope = (a[1] + 2 * a[2] * u + 3 * a[3] * u * u) / h
        theta = np.concatenate((s, th[j + 1:]))
        values = np.concatenate((left[:, None], table.values[:, j + 1:]), axis=1)
        slopes = np.concatenate((slope[:, None], table.slopes[:, j + 1:]), axis=1)
        breaks = table.breaks[table.breaks >= s[0]]
        return HistoryTable(theta, values, slopes, breaks)

    # -- sliding windows -------------------------------------------------------------------
    def initial_window(self, table: HistoryTable, dt: float) -> InitialWindow:
        """The exact initial part of every window that starts before 0 (see InitialWindow)."""
        self._check_table(table)
        L, frac, K = window_geometry(self.tau_max, dt)
        B = table.batch
        if K == 0 or len(self.history_idx) == 0:
            zeros = np.zeros((B, K))
            return InitialWindow(float(dt), self.tau_max, B,
                                 zeros if self.history_kind == "sup" else None,
                                 zeros if self.history_kind == "l2" else None)
        s = np.minimum(np.arange(K) * float(dt) - self.tau_max, 0.0)
        th = table.theta
        S = th.size - 1
        j = np.clip(np.searchsorted(th, s, side="right") - 1, 0, S - 1)
        h = th[j + 1] - th[j]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(h > 0, (s - th[j]) / np.where(h > 0, h, 1.0), 0.0)
        u = np.clip(u, 0.0, 1.0)
        a = self._segments(table)[:, :, j]                  # (4, B, K, c)
        c = a.shape[-1]
        flat = a.reshape(4, B * K, c)
        lo = np.broadcast_to(u, (B, K)).reshape(-1)
        ones = np.ones(B * K)
        if self.history_kind == "sup":
            seg = self._segment_sup(table)                  # (B, S)
            suffix = np.concatenate((np.maximum.accumulate(seg[:, ::-1], axis=1)[:, ::-1],
                                     np.zeros((B, 1))), axis=1)
            part = cubic_norm_max(flat, lo, ones).reshape(B, K)
            sup = np.fmax(part, suffix[:, j + 1])
            return InitialWindow(float(dt), self.tau_max, B, sup=sup)
        seg = self._segment_l2(table)
        suffix = np.concatenate((np.cumsum(seg[:, ::-1], axis=1)[:, ::-1], np.zeros((B, 1))),
                                axis=1)
        part = cubic_norm_sq_integral(flat, lo, ones).reshape(B, K) * h[None, :]
        return InitialWindow(float(dt), self.tau_max, B, integral=part + suffix[:, j + 1])

    def sliding_state(self, initial: InitialWindow) -> "SlidingState":
        """A streaming evaluator of r(t_k) = ||x_{t_k}||; feed it samples with ``push``."""
        return SlidingState(self, initial)

    def sliding(self, initial: InitialWindow, samples: np.ndarray) -> np.ndarray:
        """r(t_k) = ||x_{t_k}|| for samples (B, N, n) at t_k = k dt (sample 0 is x(0)) -> (B, N).

        sup kinds: max(S(t_k - tau), max of ||x^I(t_j)|| over the samples in the window),
        joined with ||x^P(t_k)||; l2: ||x(t_k)||_2 + sqrt(exact initial part + trapezoid on the
        samples' ||x^I||^2, the window's first partial panel linearly interpolated)."""
        return self.sliding_state(initial).push(samples)


class PCNorm(Norm):
    """PC([-tau, 0], R^n) with the uniform norm sup_theta ||phi(theta)||_2
    (sec:consequecesSpace)."""

    name = "pc"
    history_kind = "sup"

    @classmethod
    def from_spec(cls, spec, states, tau_max):
        return cls(states, tau_max, range(len(states)), (), spec.outer)


class QuotientNorm(Norm):
    """The quotient space Q (eq:QuotientSpace) with ||phi||_Q of eq:QNorm over PC:
    ||( sup ||phi^I(theta)||_2 , ||phi^II(0)||_2 )||_outer; eq:QNorm_PC is outer = 2."""

    name = "quotient"
    history_kind = "sup"

    @classmethod
    def from_spec(cls, spec, states, tau_max):
        hist = []
        for k, s in enumerate(spec.history):
            if s not in states:
                raise StudyError(f"unknown state '{s}' in norm.history"
                                 f"{suggestion(s, states)}", key=f"norm.history[{k}]")
            hist.append(states.index(s))
        point = [i for i in range(len(states)) if i not in hist]
        return cls(states, tau_max, hist, point, spec.outer)


class M2Norm(Norm):
    """M^2 = R^n x L^2: ||phi||_M2 = ||phi(0)||_2 + (int_{-tau}^0 ||phi(theta)||_2^2
    dtheta)^(1/2) (the remark on time scale transformations)."""

    name = "m2"
    history_kind = "l2"

    @classmethod
    def from_spec(cls, spec, states, tau_max):
        everything = range(len(states))
        return cls(states, tau_max, everything, everything, 1.0)


#: norm.space -> norm class
NORMS: dict[str, type[Norm]] = {cls.name: cls for cls in (PCNorm, QuotientNorm, M2Norm)}


def make_norm(spec, states: Sequence[str], tau_max: float) -> Norm:
    """The norm of a :class:`~roa_cli.study.schema.NormSpec` on the given states and delay."""
    states = tuple(states)
    cls = NORMS.get(spec.space)
    if cls is None:
        raise StudyError(f"unknown norm space '{spec.space}'{suggestion(spec.space, list(NORMS))}"
                         f" (expected one of {', '.join(NORMS)})", key="norm.space")
    if float(spec.outer) not in OUTER_P:
        raise StudyError(f"outer must be 1, 2 or inf, got {spec.outer}", key="norm.outer")
    return cls.from_spec(spec, states, float(tau_max))


# ----------------------------------------------------------------------------------------------
# streaming windows


_COMPILED_MAX: list = []


def _compiled_max():
    """roa_cli.dde.kernel.trailing_max_push where numba is installed (else None)."""
    if not _COMPILED_MAX:
        try:
            from roa_cli.dde.kernel import trailing_max_push
        except ImportError:   # pragma: no cover - numba missing
            trailing_max_push = None
        _COMPILED_MAX.append(trailing_max_push)
    return _COMPILED_MAX[0]


def _compiled_sup():
    """roa_cli.dde.kernel.sup_norm_push where numba is installed (else None); off together
    with the compiled window max."""
    if _compiled_max() is None:
        return None
    from roa_cli.dde.kernel import sup_norm_push
    return sup_norm_push


class _TrailingWindow:
    """Max or sum of the last ``width`` values of a stream, per row, in amortised O(1).

    Van Herk / Gil-Werman blocks: the stream is cut into blocks of ``width`` values; the
    window of the value at block position q is the suffix of the previous block from q + 1
    joined with the prefix of the current block up to q. Sums are of nonnegative terms and
    restart every block, so nothing cancels.
    """

    def __init__(self, batch: int, width: int, op: str):
        if width < 1:
            raise ValueError("window width must be >= 1")
        self.w = width
        self.op = op
        self.ident = -np.inf if op == "max" else 0.0
        self.prev_suffix = np.full((batch, width + 1), self.ident)
        self.cur = np.full((batch, width), self.ident)
        self.cur_len = 0
        self.running = np.full(batch, self.ident)

    def _acc(self, x: np.ndarray) -> np.ndarray:
        if self.op == "max":
            return np.maximum.accumulate(x, axis=1)
        with np.errstate(over="ignore", invalid="ignore"):
            return np.cumsum(x, axis=1)

    def _join(self, a, b):
        if self.op == "max":
            return np.fmax(a, b)
        with np.errstate(over="ignore", invalid="ignore"):
            return a + b

    def push(self, vals: np.ndarray) -> np.ndarray:
        B, m = vals.shape
        out = np.empty((B, m))
        if self.op == "max" and m and _compiled_max() is not None:
            # the same operations in one compiled pass (roa_cli.dde.kernel.trailing_max_push)
            self.cur_len = int(_compiled_max()(np.ascontiguousarray(vals, dtype=float),
                                               self.prev_suffix, self.cur, self.cur_len,
                                               self.running, out))
            return out
        pos = 0
        w = self.w
        while pos < m:
            take = min(m - pos, w - self.cur_len)
            seg = vals[:, pos:pos + take]
            pref = self._join(self.running[:, None], self._acc(seg))
            q = self.cur_len + np.arange(take)
            out[:, pos:pos + take] = self._join(pref, self.prev_suffix[:, q + 1])
            self.cur[:, self.cur_len:self.cur_len + take] = seg
            self.running = pref[:, -1]
            self.cur_len += take
            pos += take
            if self.cur_len == w:
                self.prev_suffix[:, :w] = self._acc(self.cur[:, ::-1])[:, ::-1]
                self.cur_len = 0
                self.running = np.full(B, self.ident)
        return out

    def rows(self, index) -> "_TrailingWindow":
        new = object.__new__(_TrailingWindow)
        new.w, new.op, new.ident, new.cur_len = self.w, self.op, self.ident, self.cur_len
        new.prev_suffix = self.prev_suffix[index].copy()
        new.cur = self.cur[index].copy()
        new.running = self.running[index].copy()
        return new


class _Lagged:
    """The last ``size`` values of a stream (a ring), to read values a fixed lag back."""

    def __init__(self, batch: int, size: int):
        self.size = size
        self.buf = np.zeros((batch, size))
        self.count = 0

    def lagged(self, vals: np.ndarray, lag: int) -> np.ndarray:
        """For the chunk ``vals`` (not yet stored): the value ``lag`` positions before each
        entry (0 before the start of the stream)."""
        B, m = vals.shape
        g = self.count + np.arange(m) - lag
        out = np.zeros((B, m))
        inside = g >= self.count
        out[:, inside] = vals[:, g[inside] - self.count]
        past = (g >= 0) & ~inside
        if past.any():
            out[:, past] = self.buf[:, g[past] % self.size]
        return out

    def store(self, vals: np.ndarray) -> None:
        m = vals.shape[1]
        k = min(m, self.size)
        pos = (self.count + np.arange(m - k, m)) % self.size
        self.buf[:, pos] = vals[:, m - k:]
        self.count += m

    def rows(self, index) -> "_Lagged":
        new = object.__new__(_Lagged)
        new.size, new.count = self.size, self.count
        new.buf = self.buf[index].copy()
        return new


class SlidingState:
    """r(t_k) = ||x_{t_k}|| along B trajectories delivered in chunks of samples.

    ``push(samples (B, m, n)) -> (B, m)`` continues where the last push ended (the first
    sample ever pushed is x(0) = phi(0) at t = 0); the result does not depend on how the
    trajectory is cut into chunks. Each push costs O(m) per row (amortised). ``rows(index)``
    keeps some rows (when the integrator drops decided trajectories).
    """

    def __init__(self, norm: Norm, initial: InitialWindow):
        if abs(initial.tau_max - norm.tau_max) > 1e-12 * max(1.0, norm.tau_max):
            raise ValueError("the initial window was built for another tau_max")
        self.norm = norm
        self.initial = initial
        self.dt = initial.dt
        self.L, self.frac, self.K = window_geometry(norm.tau_max, initial.dt)
        self.k = 0
        B = initial.batch
        self.batch = B
        if norm.history_kind == "sup":
            self._max = _TrailingWindow(B, self.L + 1, "max")
        else:
            self._sum = _TrailingWindow(B, self.L, "sum") if self.L >= 1 else None
            self._lag = _Lagged(B, self.L + 2)

    def rows(self, index) -> "SlidingState":
        new = object.__new__(SlidingState)
        new.__dict__.update(self.__dict__)
        new.initial = self.initial.rows(index)
        new.batch = new.initial.batch
        if self.norm.history_kind == "sup":
            new._max = self._max.rows(index)
        else:
            new._sum = None if self._sum is None else self._sum.rows(index)
            new._lag = self._lag.rows(index)
        return new

    def _push_compiled(self, samples: np.ndarray) -> np.ndarray:
        """push for sup kinds by roa_cli.dde.kernel.sup_norm_push: the numpy path's operations
        in one compiled pass (tests/dde/test_kernel.py pins the equality)."""
        B, m, _ = samples.shape
        win = self._max
        init = self.initial.sup
        if init is None or init.shape[1] == 0:
            init, K = np.zeros((B, 1)), 0
        else:
            K = min(self.K, init.shape[1])
        out = np.empty((B, m))
        outer = {1.0: 1, 2.0: 2}.get(self.norm.outer, 3)
        win.cur_len = int(_compiled_sup()(
            np.asarray(samples, dtype=float), self.norm.history_idx.astype(np.int64),
            self.norm.point_idx.astype(np.int64), outer, np.ascontiguousarray(init, dtype=float),
            K, self.k, win.prev_suffix, win.cur, win.cur_len, win.running, np.empty((B, m)),
            out))
        self.k += m
        return out

    def _initial_part(self, arr: Optional[np.ndarray], k: np.ndarray) -> np.ndarray:
        out = np.zeros((self.batch, k.size))
        inside = k < self.K
        if arr is not None and inside.any():
            out[:, inside] = arr[:, k[inside]]
        return out

    def push(self, samples: np.ndarray) -> np.ndarray:
        samples = np.asarray(samples, dtype=float)
        if samples.ndim != 3 or samples.shape[0] != self.batch or samples.shape[2] != self.norm.n:
            raise ValueError(f"samples must have shape ({self.batch}, m, {self.norm.n}), "
                             f"got {samples.shape}")
        m = samples.shape[1]
        if m == 0:
            return np.zeros((self.batch, 0))
        norm = self.norm
        if norm.history_kind == "sup" and _compiled_sup() is not None and norm.outer in OUTER_P:
            return self._push_compiled(samples)
        k = self.k + np.arange(m)
        hv = norm.history_values(samples)
        point = norm.point_values(samples)
        if norm.history_kind == "sup":
            hist = np.fmax(self._max.push(hv), self._initial_part(self.initial.sup, k))
        else:
            with np.errstate(over="ignore", invalid="ignore"):
                g = hv * hv
                g1 = self._lag.lagged(g, 1)
                panel = np.where(k >= 1, 0.5 * self.dt * (g1 + g), 0.0)
                total = self._initial_part(self.initial.integral, k)
                if self._sum is not None:
                    total = total + self._sum.push(panel)
                if self.frac > 0.0:
                    gL = self._lag.lagged(g, self.L)
                    gL1 = self._lag.lagged(g, self.L + 1)
                    ga = gL - self.frac * (gL - gL1)
                    part = 0.5 * self.frac * self.dt * (ga + gL)
                    total = total + np.where(k - self.L >= 1, part, 0.0)
                hist = np.sqrt(total)
            self._lag.store(g)
        self.k += m
        return norm.combine(hist, point)
