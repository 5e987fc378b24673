"""The norm of initial functions given as a vectorised callable (Norm.of_function).

sup: a grid split at the breaks, then a golden-section refinement of each row's best grid local
maxima (both stages compiled where numba is, the same numbers as their numpy paths); l2:
composite Gauss-Legendre on each piece, panels doubled until two results agree.
"""

from __future__ import annotations

import logging
import math
from typing import Callable, Optional

import numpy as np

from roa_cli.norms.compiled import compile_loop
from roa_cli.norms.pointwise import euclid

log = logging.getLogger(__name__)

#: golden-section iterations of the sup refinement (shrinks a bracket by 0.618**n)
_GOLDEN_ITERS = 80
#: grid local maxima refined per row
_CANDIDATES = 4
#: Gauss-Legendre points per panel of the L2 quadrature
_GL_POINTS = 20

PhiCallable = Callable[[np.ndarray], np.ndarray]
OneSided = Callable[[np.ndarray, str], np.ndarray]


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
                scale: float, depth: int = 4) -> np.ndarray:
    """Elementwise max of f on brackets [lo, hi] by golden-section search (vectorised).

    Returns the largest value f took at any evaluated point (a lower bound of the bracket's
    max that converges to it for a unimodal f). ``scale`` sets the stopping width.

    Where numba is, f is called once per ``depth`` iterations: the points of the next
    ``depth`` iterations on every outcome of their comparisons (2^depth - 1 per bracket) are
    evaluated together, then the iterations are replayed on the values (both steps
    compiled). The points, comparisons and result are those of the one call per iteration
    of the numpy loop, bit for bit, for any f whose value at a point does not depend on the
    other points of the call (tests/test_norms.py pins it).
    """
    r = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo.copy(), hi.copy()
    c = b - r * (b - a)
    d = a + r * (b - a)
    fc, fd = f(c), f(d)
    best = np.fmax(fc, fd)
    stop = 4.0 * np.spacing(max(scale, 1e-300))
    points = compile_loop(_golden_points_loop)
    replay = compile_loop(_golden_replay_loop)
    if points is None or replay is None or a.ndim == 0:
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
    shape = a.shape
    state = [np.array(v, dtype=float).reshape(-1) for v in (a, b, c, d, fc, fd, best)]
    done = 0
    while done < _GOLDEN_ITERS:
        if np.all(state[1] - state[0] <= stop):
            break
        k = min(depth, _GOLDEN_ITERS - done)
        pts = np.empty((state[0].size, 2 ** k - 1))
        points(*state[:6], k, r, pts)
        vals = np.asarray(f(pts.reshape(shape[0], -1)), dtype=float).reshape(pts.shape)
        steps = int(replay(np.ascontiguousarray(vals), *state, k, r, stop))
        done += steps
        if steps < k:
            break
    return state[6].reshape(shape)


def _golden_points_loop(a, b, c, d, fc, fd, k, r, pts):
    """The points of the next k golden-section iterations on every branch, compiled: level
    j has 2^j points (from column 2^j - 1 of pts); its branch q splits into 2q (keep
    [a, d]) and 2q + 1 (keep [c, b]) at level j + 1; level 0 follows fc >= fd. The
    arithmetic of _golden_max's numpy loop."""
    n = a.shape[0]
    m = 1 << max(k - 1, 0)
    sa, sb, sc, sd = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    ta, tb, tc, td = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    for i in range(n):
        sa[0], sb[0], sc[0], sd[0] = a[i], b[i], c[i], d[i]
        nin = 1
        for j in range(k):
            off = (1 << j) - 1
            nout = 0
            for q in range(nin):
                for side in range(1 if j == 0 else 2):
                    left = (fc[i] >= fd[i]) if j == 0 else (side == 0)
                    if left:
                        Bn, An = sd[q], sa[q]
                        new = Bn - r * (Bn - An)
                        Cn, Dn = new, sc[q]
                    else:
                        Bn, An = sb[q], sc[q]
                        new = An + r * (Bn - An)
                        Cn, Dn = sd[q], new
                    o = 0 if j == 0 else 2 * q + side
                    pts[i, off + o] = new
                    ta[o], tb[o], tc[o], td[o] = An, Bn, Cn, Dn
                    nout += 1
            if j + 1 < k:
                for q in range(nout):
                    sa[q], sb[q], sc[q], sd[q] = ta[q], tb[q], tc[q], td[q]
            nin = nout


def _golden_replay_loop(vals, a, b, c, d, fc, fd, best, k, r, stop):
    """Replay k golden-section iterations on the values of their points (vals from
    _golden_points_loop), in place, as _golden_max's one-call-per-iteration loop: the
    comparisons fc >= fd, np.where, np.fmax; stops before an iteration when every bracket
    is narrower than ``stop``. Returns the iterations done."""
    n = a.shape[0]
    branch = np.zeros(n, dtype=np.int64)
    for j in range(k):
        if j:
            narrow = True
            for i in range(n):
                if not (b[i] - a[i] <= stop):
                    narrow = False
                    break
            if narrow:
                return j
        off = (1 << j) - 1
        for i in range(n):
            left = fc[i] >= fd[i]
            if j:
                branch[i] = 2 * branch[i] + (0 if left else 1)
            if left:
                b[i] = d[i]
                new = b[i] - r * (b[i] - a[i])
            else:
                a[i] = c[i]
                new = a[i] + r * (b[i] - a[i])
            fnew = vals[i, off + branch[i]]
            if left:
                c[i], d[i] = new, c[i]
                fc[i], fd[i] = fnew, fc[i]
            else:
                c[i], d[i] = d[i], new
                fc[i], fd[i] = fd[i], fnew
            if not (best[i] >= fnew or fnew != fnew):      # np.fmax(best, fnew)
                best[i] = fnew
    return k


def _grid_candidates_loop(vals, first, last, coords, best, lo, hi, ok):
    """The compiled _grid_candidates: one pass per row (same selection as the numpy path)."""
    B, G = vals.shape
    C = lo.shape[1]
    topv = np.empty(C)
    topk = np.empty(C, dtype=np.int64)
    for b in range(B):
        for i in range(C):
            topv[i] = -np.inf
            topk[i] = 0
        m = -np.inf
        nan = False
        for g in range(G):
            v = vals[b, g]
            if v != v:
                nan = True
                continue
            if v > m:
                m = v
            if not first[g] and not v >= vals[b, g - 1]:
                continue
            if not last[g] and not v >= vals[b, g + 1]:
                continue
            if v > topv[C - 1]:                 # strictly: equal values keep the smaller g
                j = C - 1
                while j > 0 and v > topv[j - 1]:
                    topv[j] = topv[j - 1]
                    topk[j] = topk[j - 1]
                    j -= 1
                topv[j] = v
                topk[j] = g
        best[b] = np.nan if nan else m
        for i in range(C):
            k = topk[i]
            good = topv[i] > -np.inf and topv[i] < np.inf
            ok[b, i] = good
            if not good:
                lo[b, i] = coords[k]
                hi[b, i] = coords[k]
                continue
            lo[b, i] = coords[k] if first[k] else coords[max(k - 1, 0)]
            hi[b, i] = coords[k] if last[k] else coords[min(k + 1, G - 1)]


def _grid_candidates(vals: np.ndarray, first: np.ndarray, last: np.ndarray,
                     coords: np.ndarray, C: int):
    """Grid stage of the sup of a function: vals (B, G) on the grid coords (G,) cut into
    pieces (``first``/``last`` mark each piece's ends) -> best (B,) the grid maximum (NaN if
    a value is NaN, as np.max), and per row the C largest local maxima inside their pieces
    (ties to the smaller index) as brackets lo, hi (B, C) of the neighbouring grid points,
    ``ok`` (B, C) False where a row has fewer finite local maxima (lo = hi there)."""
    B, G = vals.shape
    lo, hi = np.empty((B, C)), np.empty((B, C))
    ok = np.empty((B, C), dtype=bool)
    fn = compile_loop(_grid_candidates_loop)
    if fn is not None:
        best = np.empty(B)
        fn(np.ascontiguousarray(vals), first, last, coords, best, lo, hi, ok)
        return best, lo, hi, ok
    best = np.max(vals, axis=1)
    neg = -np.inf
    with np.errstate(invalid="ignore"):
        prev = np.where(first[None, :], neg, np.roll(vals, 1, axis=1))
        nxt = np.where(last[None, :], neg, np.roll(vals, -1, axis=1))
        cand = np.where((vals >= prev) & (vals >= nxt), vals, neg)
    k = np.argsort(-cand, axis=1, kind="stable")[:, :C]
    ok = np.isfinite(np.take_along_axis(cand, k, axis=1))
    lo = np.where(first[k], coords[k], coords[np.maximum(k - 1, 0)])
    hi = np.where(last[k], coords[k], coords[np.minimum(k + 1, G - 1)])
    lo = np.where(ok, lo, coords[k])
    hi = np.where(ok, hi, coords[k])
    return best, lo, hi, ok


def function_norm(norm, phi: PhiCallable, breaks: np.ndarray, batch: int, *,
                  one_sided: Optional[OneSided] = None, grid: int = 4096,
                  history: Optional[OneSided] = None,
                  constant_history: bool = False) -> np.ndarray:
    """Norm.of_function of ``norm`` (the arguments are described there) -> (B,).

    sup: the maximum of ||phi^I|| over a grid of about ``grid`` points split at the breaks
    (with the one-sided limits at both ends of each piece and the point values at the
    breaks and at 0), then a golden-section refinement of the best grid local maxima of
    each row (the ``_CANDIDATES`` largest, ties to the smaller theta). l2: composite
    20-point Gauss-Legendre on each piece between breaks, panels doubled until two
    successive results agree to 1e-13.
    """
    B, n = int(batch), norm.n
    phi0 = _call(phi, np.zeros(1), B, n)[:, 0, :]
    point = norm.point_values(phi0)
    if len(norm.history_idx) == 0:
        hist = np.zeros(B)
    elif norm.tau_max == 0.0:
        hist = norm.history_values(phi0) if norm.history_kind == "sup" else np.zeros(B)
    elif constant_history and norm.history_kind == "sup" and \
            not np.isnan(hist0 := norm.history_values(phi0)).any():
        hist = hist0                  # (a nan function: the general rules below)
    else:
        hv = _history_of(norm, phi, one_sided, history, B)
        if norm.history_kind == "sup":
            hist = _sup_of_function(norm.tau_max, hv, breaks, B, grid)
        else:
            hist = np.sqrt(_l2_of_function(norm.tau_max, hv, breaks, B))
    return norm.combine(hist, point)


def _history_of(norm, phi, one_sided, history, B):
    """hv(theta, side) -> (B, J) ||phi^I|| at theta (side "point", or the one-sided limits
    "left"/"right"; None for those when neither one_sided nor history is given)."""
    n = norm.n
    if history is not None:
        c = len(norm.history_idx)
        sub = np.arange(c)

        def hv(theta, side="point"):
            return euclid(_call(lambda th: history(th, side), theta, B, c), sub)
        return hv

    def hv(theta, side="point"):
        if side == "point":
            return norm.history_values(_call(phi, theta, B, n))
        if one_sided is None:
            return None
        return norm.history_values(_call(lambda th: one_sided(th, side), theta, B, n))
    return hv


def _knots(tau: float, breaks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pieces of [-tau, 0] between the breaks: their ends (knots) and which are breaks."""
    b = np.asarray(breaks, dtype=float).ravel()
    interior = np.unique(b[(b > -tau) & (b < 0.0)])
    knots = np.concatenate(([-tau], interior, [0.0]))
    is_break = np.concatenate(([np.any(b == -tau)], np.ones(interior.size, dtype=bool),
                               [np.any(b == 0.0)]))
    return knots, is_break


def _sup_of_function(tau: float, hv, breaks, B, grid) -> np.ndarray:
    """The sup part of function_norm: hv (see _history_of) -> (B,)."""
    knots, is_break = _knots(tau, breaks)
    eps = 64.0 * np.spacing(max(tau, 1.0))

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
    vals[:, plain] = hv(theta[plain])
    coords = theta.copy()
    for mask, side, shift in ((right_lim, "right", eps), (left_lim, "left", -eps)):
        if not mask.any():
            continue
        lim = hv(theta[mask], side)
        if lim is None:
            shifted = theta[mask] + shift
            coords[mask] = shifted
            lim = hv(shifted)
        vals[:, mask] = lim
    # the grid maximum and the best grid local maxima of each row, with their brackets
    C = min(_CANDIDATES, theta.size)
    best, lo, hi, ok = _grid_candidates(vals, first, last, coords, C)
    # point values at the breaks and at 0
    pts = np.unique(np.concatenate((knots[is_break], [0.0])))
    best = np.fmax(best, np.max(hv(pts), axis=1))
    # refine the candidates inside their pieces
    refined = _golden_max(hv, lo, hi, tau)
    refined = np.where(ok, refined, -np.inf)
    return np.fmax(best, np.max(refined, axis=1))


def _l2_of_function(tau: float, hv, breaks, B, rtol: float = 1e-13,
                    max_panels: int = 1024) -> np.ndarray:
    """int ||phi^I||^2 of function_norm's l2 kind: hv (see _history_of) -> (B,)."""
    knots, _ = _knots(tau, breaks)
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
        h = hv(theta)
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
