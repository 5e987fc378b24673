"""Cubic Hermite segments: their power coefficients, the exact sup of ||p(u)||_2 and the exact
integral of ||p(u)||_2^2 over a part of the segment (the norms of tables, docs/norms.md).

A cubic is held as its coefficients a (4, M, c) in u = (theta - theta_j) / h in [0, 1], for M
segments of c components. The sup comes from the roots of the derivative of ||p||^2 (exact up
to rounding), the integral from 4-point Gauss (exact for its degree 6).
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from roa_cli.norms.compiled import compile_loop
from roa_cli.norms.pointwise import euclid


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


def cubic_norm_max(a: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   crit: Optional[np.ndarray] = None) -> np.ndarray:
    """max over u in [lo, hi] of ||p(u)||_2 for cubics p with coefficients a (4, M, c).

    Exact up to rounding: the candidates are lo, hi and the critical points of ||p||^2 in
    [lo, hi], from the derivative's roots (a quadratic for c = 1, a quintic otherwise).
    ``crit`` (M, D): those roots if already known (:func:`critical_points` of the same
    cubics; they do not depend on lo and hi).
    """
    _, M, c = a.shape
    if M == 0:
        return np.zeros(0)
    # constant cubics (a_1 = a_2 = a_3 = 0, as from constant pieces): every candidate
    # evaluates to a_0 (up to the sign of a zero), so the max is ||a_0||, bit for bit
    # (tests/test_norms.py pins it against the general path)
    const = np.all(a[1:] == 0.0, axis=(0, 2))
    if not const.any():
        return _cubic_norm_max_general(a, lo, hi, crit)
    out = euclid(a[0], np.arange(c))
    if not const.all():
        rest = np.flatnonzero(~const)
        lo, hi = np.broadcast_to(lo, (M,)), np.broadcast_to(hi, (M,))
        out[rest] = _cubic_norm_max_general(a[:, rest], lo[rest], hi[rest],
                                            None if crit is None else crit[rest])
    return out


def critical_points(a: np.ndarray) -> np.ndarray:
    """Real parts of the critical points of ||p(u)||_2^2 for cubics a (4, M, c) -> (M, D),
    nan-padded (D = 2 for c = 1, 5 otherwise)."""
    _, M, c = a.shape
    if c == 1:
        s = a[:, :, 0]
        return _quadratic_roots(3.0 * s[3], 2.0 * s[2], s[1])
    q = np.zeros((M, 7))
    for i in range(4):
        for j in range(4):
            q[:, i + j] += np.sum(a[i] * a[j], axis=-1)
    dq = q[:, 1:] * np.arange(1, 7)
    return _poly_roots_real_part(dq)


def _cubic_norm_max_general(a: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                            crit: Optional[np.ndarray] = None) -> np.ndarray:
    """cubic_norm_max from the candidates of every cubic (no constant shortcut)."""
    _, M, c = a.shape
    if crit is None:
        crit = critical_points(a)
    crit = np.where(np.isfinite(crit), crit, lo[:, None])
    u = np.concatenate((lo[:, None], hi[:, None], np.clip(crit, lo[:, None], hi[:, None])),
                       axis=1)
    vals = euclid(_cubic_eval(a, u), np.arange(c))
    return np.max(vals, axis=1)


def _window_sup_c1_loop(v, sl, theta, jk, uk, seg, part):
    """segment_sup (roa_cli.norms.tables) and the partial-segment maxima of initial_window
    (roa_cli.norms.window) for one history component, compiled: v, sl (B, J) its table values and slopes on the nodes theta
    (J,), window starts in segment jk (K,) at fraction uk (K,) -> seg (B, J - 1) the max of
    |p| on each segment's cubic, part (B, K) on [uk, 1] of segment jk. Operation for
    operation the numpy path: hermite_coefficients, the constant shortcut of cubic_norm_max,
    the roots of _quadratic_roots, the candidates lo, hi and the roots (non-finite ones -> lo)
    clipped to [lo, hi], |Horner|, the max propagating NaN as np.max."""
    B, J = v.shape
    S = J - 1
    K = jk.shape[0]
    for b in range(B):
        for t in range(S + K):
            if t < S:
                j, lo = t, 0.0
            else:
                j, lo = jk[t - S], uk[t - S]
            h = theta[j + 1] - theta[j]
            if t < S and h == 0.0:                 # a jump: the norm of its right value
                seg[b, j] = abs(v[b, j + 1])
                continue
            y0, y1 = v[b, j], v[b, j + 1]
            a1, hf1 = h * sl[b, j], h * sl[b, j + 1]
            a2 = -3.0 * y0 - 2.0 * a1 + 3.0 * y1 - hf1
            a3 = 2.0 * y0 + a1 - 2.0 * y1 + hf1
            if a1 == 0.0 and a2 == 0.0 and a3 == 0.0:
                best = abs(y0)
            else:
                A = 3.0 * a3
                Bq = 2.0 * a2
                scale = abs(A) + abs(Bq) + abs(a1)
                disc = Bq * Bq - 4.0 * A * a1
                d0 = disc if (disc >= 0.0 or disc != disc) else 0.0   # np.maximum(disc, 0)
                sq = math.sqrt(d0) if d0 == d0 else d0
                q = -0.5 * (Bq + (sq if Bq >= 0 else -sq))
                if abs(A) > 1e-14 * scale:
                    if disc >= 0:
                        r1 = q / A
                        r2 = a1 / q
                    else:
                        r1 = -Bq / (2.0 * A)
                        r2 = r1
                else:
                    r1 = -a1 / Bq
                    r2 = np.nan
                best = 0.0
                for i in range(4):
                    if i == 0:
                        u = lo
                    elif i == 1:
                        u = 1.0
                    else:
                        u = r1 if i == 2 else r2
                        if not (u - u == 0.0):          # not finite: lo
                            u = lo
                        u = u if u >= lo else lo        # np.clip(u, lo, hi)
                        u = u if u <= 1.0 else 1.0
                    val = abs(y0 + u * (a1 + u * (a2 + u * a3)))
                    if val != val:
                        best = val
                        break
                    if i == 0 or val > best:
                        best = val
            if t < S:
                seg[b, j] = best
            else:
                part[b, t - S] = best


def window_sup_c1(v, sl, theta, jk, uk):
    """(seg, part) of _window_sup_c1_loop, or None without the compiled helper."""
    fn = compile_loop(_window_sup_c1_loop)
    if fn is None:
        return None
    B, J = v.shape
    seg, part = np.empty((B, J - 1)), np.empty((B, jk.size))
    fn(np.ascontiguousarray(v, dtype=float), np.ascontiguousarray(sl, dtype=float),
       np.ascontiguousarray(theta, dtype=float), np.ascontiguousarray(jk, dtype=np.int64),
       np.ascontiguousarray(uk, dtype=float), seg, part)
    return seg, part


_GL4_X, _GL4_W = np.polynomial.legendre.leggauss(4)


def cubic_norm_sq_integral(a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """int_lo^hi ||p(u)||_2^2 du for cubics a (4, M, c): exact (4-point Gauss, degree 6)."""
    u = lo[:, None] + (hi - lo)[:, None] * (_GL4_X[None, :] + 1.0) / 2.0
    p = _cubic_eval(a, u)
    with np.errstate(over="ignore", invalid="ignore"):
        g = np.sum(p * p, axis=-1)
        return (hi - lo) / 2.0 * (g @ _GL4_W)
