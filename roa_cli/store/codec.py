"""The sample codec of trajectory sets (docs/hdf5-layout.md, Samples): lossless on a grid of
the solver's tolerance, small for smooth trajectories.

A piece holds samples k0 .. k0 + c - 1 of one trajectory: the states x (c, n) and log r
(c,) as columns v (c, n + 1) (TrajectorySet). Each column j is quantised, Q = rint(v / q_j)
with q_j a power of two (``quanta``: the largest one <= 2 atol for the states, an error
q / 2 below atol;
R_QUANTUM for log r, a relative error of r below 1.3e-4, the resolution its plots need,
its minimum being kept exactly in ``traj/``), so Q * q_j is exact and |Q q_j - v| <= q_j / 2. The stored residual is the d-th difference
Delta^d Q (d = the piece's ``order``, 0..5, the one with the fewest bits), zig-zag mapped to
unsigned integers (0, -1, 1, -2, ... -> 0, 1, 2, 3, ...); the d heads Delta^j Q[0],
j < d, go to the piece's row. Decoding sums back d times, in integers: bit for bit the
quantised values. A piece with a non-finite value or |v / q| >= 2^50 is stored raw
(``order`` -1: the float64 bits). Smooth samples have small high differences, so the
residuals take a few bits each and gzip packs them: they are stored as uint8 (if all fit) or
uint16, and the few that do not fit (a kink of r(t), the last steps before a divergence) as
the type's largest value, an escape, with the true value in the piece's exceptions (uint64,
in order: :func:`split`, :func:`join`). At atol = 1e-8 and order 5 the residuals are
largely the rounding noise (the 5th difference of a uniform rounding error has a standard
deviation of 4.6 quanta): the quantum 2 atol instead of atol shrinks the swing star scan by
only 0.1 %, its grid scan's long limit-cycle trajectories by 20 %.
"""

from __future__ import annotations

import math

import numpy as np

MAX_ORDER = 5
R_QUANTUM = 2.0 ** -12          # of log r (TrajectorySet)
RAW = -1
_LIMIT = float(2 ** 50)
WIDTHS = (np.uint8, np.uint16)


def power_of_two_below(value: float) -> float:
    """The largest power of two <= value (value > 0)."""
    return 2.0 ** math.floor(math.log2(value))


def encode(v: np.ndarray, q: np.ndarray):
    """(order, heads (n+1, MAX_ORDER) int64, residual (c - max(order, 0), n+1) uint64)."""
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


def split(residual: np.ndarray, order: int):
    """(main (uint8 or uint16), exceptions (uint64)) of a piece's residual: main holds every
    value below the type's largest (the escape), exceptions the escaped ones in order. A raw
    piece is all exceptions (main empty)."""
    if order == RAW:
        return np.zeros((0, residual.shape[1]), dtype=np.uint8), residual.reshape(-1)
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
    return float(np.log2(np.abs(D.astype(np.float64)) + 1.0).sum())


def _zigzag(D: np.ndarray) -> np.ndarray:
    return ((D << 1) ^ (D >> 63)).view(np.uint64)


def _unzigzag(u: np.ndarray) -> np.ndarray:
    return ((u >> np.uint64(1)).view(np.int64)) ^ (-(u & np.uint64(1)).view(np.int64))
