"""The sample codec of trajectory sets (docs/hdf5-layout.md, Samples): lossless on a grid of
the solver's tolerance, small for smooth trajectories.

A piece holds samples k0 .. k0 + c - 1 of one trajectory: the states x (c, n) and log r
(c,) as columns v (c, n + 1) (TrajectorySet). Each column j is quantised, Q = rint(v / q_j)
with q_j a power of two (``quanta``: the largest one <= 2 atol for the states, an error
q / 2 below atol; R_QUANTUM for log r, a relative error of r below 1.3e-4, the resolution
its plots need, its minimum being kept exactly in ``traj/``), so Q * q_j is exact and
|Q q_j - v| <= q_j / 2. The stored residual is the d-th difference Delta^d Q (d = the
piece's ``order``, 0..5, the one with the smallest sum |Delta^d Q|), zig-zag mapped to
unsigned integers (0, -1, 1, -2, ... -> 0, 1, 2, 3, ...); the d heads Delta^j Q[0], j < d,
go to the piece's row. Decoding sums back d times, in integers: bit for bit the quantised
values. A piece with a non-finite value or |v / q| >= 2^50 is stored raw
(``order`` -1: the float64 bits). Smooth samples have small high differences, so the
residuals take a few bits each and gzip packs them: they are stored as uint8 (if all fit) or
uint16, and the few that do not fit (a kink of r(t), the last steps before a divergence) as
the type's largest value, an escape, with the true value in the piece's exceptions (uint64,
in order: :func:`split`, :func:`join`). At order 5 the residuals are largely the rounding
noise (the 5th difference of a uniform rounding error has a standard deviation of 4.6
quanta), which sets the size (docs/hdf5-layout.md, File size).
"""

from __future__ import annotations

import math

import numpy as np

from roa_cli.jit import jitted as _jitted


def jitted(fn):
    """``fn`` compiled without the GIL (roa_cli.jit.jitted), None without numba (the numpy
    forms, the same integers)."""
    return _jitted(fn, nogil=True)


MAX_ORDER = 5
R_QUANTUM = 2.0 ** -12          # of log r (TrajectorySet)
RAW = -1
_LIMIT = float(2 ** 50)
WIDTHS = (np.uint8, np.uint16)


def power_of_two_below(value: float) -> float:
    """The largest power of two <= value (value > 0)."""
    return 2.0 ** math.floor(math.log2(value))


def _encode_loop(x, r, log_r, q, heads, out):
    """The compiled :func:`encode` (the same integers) of the columns x (c, n) and r (c,)
    (its log with ``log_r``): the order with the smallest sum of |Delta^d Q| into ``out``
    (zig-zag, first c - d rows), its heads into ``heads``; returns d, or -1 (raw: nothing
    written) for a non-finite or too large value."""
    c, n = x.shape
    w = n + 1
    D = np.empty((c, w), dtype=np.int64)
    for i in range(c):
        for j in range(w):
            if j < n:
                val = x[i, j]
            elif log_r:
                val = np.log(r[i]) if r[i] > 0 else -np.inf
            else:
                val = r[i]
            s = val / q[j]
            if not (abs(s) < 1125899906842624.0):         # 2^50; NaN fails too
                return -1
            D[i, j] = np.int64(np.rint(s))
    best, best_cost = 0, 0.0
    for i in range(c):
        for j in range(w):
            best_cost += abs(D[i, j])
    W = D.copy()
    top = min(5, c - 1)
    for d in range(1, top + 1):
        cost = 0.0
        for i in range(c - d):
            for j in range(w):
                W[i, j] = W[i + 1, j] - W[i, j]
                cost += abs(W[i, j])
        if cost < best_cost:
            best, best_cost = d, cost
    for d in range(best):                          # heads and Delta^best Q, in place in D
        for j in range(w):
            heads[j, d] = D[0, j]
        for i in range(c - d - 1):
            for j in range(w):
                D[i, j] = D[i + 1, j] - D[i, j]
    for i in range(c - best):
        for j in range(w):
            x = D[i, j]
            out[i, j] = np.uint64((x << 1) ^ (x >> 63))
    return best


def encode(v: np.ndarray, q: np.ndarray):
    """(order, heads (n+1, MAX_ORDER) int64, residual (c - max(order, 0), n+1) uint64)."""
    fn = jitted(_encode_loop)
    if fn is not None and v.shape[0] > 0:
        v = np.ascontiguousarray(v, dtype=np.float64)
        heads = np.zeros((v.shape[1], MAX_ORDER), dtype=np.int64)
        out = np.empty(v.shape, dtype=np.uint64)
        d = fn(v[:, :-1], v[:, -1], False, np.ascontiguousarray(q, dtype=np.float64), heads,
               out)
        if d == RAW:
            return RAW, heads, v.view(np.uint64)
        return d, heads, out[:v.shape[0] - d]
    return _encode_numpy(v, q)


def encode_samples(x: np.ndarray, r: np.ndarray, q: np.ndarray):
    """:func:`encode` of the columns (x, log r); a raw piece keeps r itself (r = 0, NaN)."""
    fn = jitted(_encode_loop)
    if fn is not None and x.shape[0] > 0:
        x = np.ascontiguousarray(x, dtype=np.float64)
        r = np.ascontiguousarray(r, dtype=np.float64)
        heads = np.zeros((x.shape[1] + 1, MAX_ORDER), dtype=np.int64)
        out = np.empty((x.shape[0], x.shape[1] + 1), dtype=np.uint64)
        d = fn(x, r, True, np.ascontiguousarray(q, dtype=np.float64), heads, out)
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            d, heads, out = _encode_numpy(np.column_stack((x, np.log(r))), q)
    if d == RAW:
        return RAW, heads, np.ascontiguousarray(np.column_stack((x, r))).view(np.uint64)
    return d, heads, out[:x.shape[0] - d] if d >= 0 else out


def _encode_numpy(v: np.ndarray, q: np.ndarray):
    """:func:`encode` in numpy (without numba)."""
    c = v.shape[0]
    heads = np.zeros((v.shape[1], MAX_ORDER), dtype=np.int64)
    with np.errstate(all="ignore"):
        s = v / q
    if c == 0:
        return 0, heads, np.zeros((0, v.shape[1]), dtype=np.uint64)
    if not np.all(np.isfinite(s)) or np.max(np.abs(s)) >= _LIMIT:
        return RAW, heads, np.ascontiguousarray(v, dtype=np.float64).view(np.uint64)
    D = np.rint(s).astype(np.int64)
    best_d, best_cost, best = 0, _bits(D), D
    firsts = []
    for d in range(1, min(MAX_ORDER, c - 1) + 1):
        firsts.append(D[0].copy())
        D = np.diff(D, axis=0)
        cost = _bits(D)
        if cost < best_cost:
            best_d, best_cost, best = d, cost, D
    for j in range(best_d):
        heads[:, j] = firsts[j]
    return best_d, heads, _zigzag(best)


def decode(order: int, heads: np.ndarray, residual: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The columns v (c, n+1) of a piece (exactly the quantised values Q * q)."""
    residual = np.asarray(residual)
    if order == RAW:
        return np.ascontiguousarray(residual.astype(np.uint64)).view(np.float64)
    D = _unzigzag(residual.astype(np.uint64))
    for j in range(order - 1, -1, -1):
        D = np.concatenate((heads[None, :, j], heads[None, :, j] + np.cumsum(D, axis=0)))
    return D * q


def _split_loop(res, main, exc):
    """The compiled :func:`split` into main (uint16) and exc; returns (exceptions, max of
    the values kept)."""
    k = 0
    top = 0
    for i in range(res.shape[0]):
        for j in range(res.shape[1]):
            u = res[i, j]
            if u >= 65535:
                main[i, j] = 65535
                exc[k] = u
                k += 1
            else:
                main[i, j] = np.uint16(u)
                if u > top:
                    top = u
    return k, top


def split(residual: np.ndarray, order: int):
    """(main (uint8 or uint16), exceptions (uint64)) of a piece's residual: main holds every
    value below the type's largest (the escape), exceptions the escaped ones in order. A raw
    piece is all exceptions (main empty)."""
    if order == RAW:
        return np.zeros((0, residual.shape[1]), dtype=np.uint8), residual.reshape(-1)
    fn = jitted(_split_loop)
    if fn is not None and residual.size:
        main = np.empty(residual.shape, dtype=np.uint16)
        exc = np.empty(residual.size, dtype=np.uint64)
        k, top = fn(np.ascontiguousarray(residual), main, exc)
        if k == 0 and top < np.iinfo(np.uint8).max:
            return main.astype(np.uint8), exc[:0]
        return main, exc[:k]
    top = int(residual.max()) if residual.size else 0
    w = np.uint8 if top < np.iinfo(np.uint8).max else np.uint16
    esc = np.iinfo(w).max
    big = residual >= esc
    main = np.where(big, esc, residual).astype(w)
    return main, residual[big]


def join(main: np.ndarray, exceptions: np.ndarray) -> np.ndarray:
    """The residual (uint64) from :func:`split`'s parts."""
    esc = np.iinfo(main.dtype).max
    out = main.astype(np.uint64)
    out[main == esc] = exceptions
    return out


def _bits(D: np.ndarray) -> float:
    """The cost of a residual: its L1 norm (for a Laplace-like residual the entropy grows
    with the log of the mean |D|, so the order with the smallest sum has the fewest bits;
    a third of the time of a sum of log2)."""
    return float(np.abs(D).sum())


def _zigzag(D: np.ndarray) -> np.ndarray:
    return ((D << 1) ^ (D >> 63)).view(np.uint64)


def _unzigzag(u: np.ndarray) -> np.ndarray:
    return ((u >> np.uint64(1)).view(np.int64)) ^ (-(u & np.uint64(1)).view(np.int64))
