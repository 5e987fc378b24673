"""r(t_k) = ||x_{t_k}|| along trajectories delivered in chunks (Norm.sliding_state).

The history part of each window is a trailing max (sup kinds) or a trailing sum of trapezoid
panels (l2) over the samples in the window, joined with the initial function's share
(roa_cli.norms.window.InitialWindow). Sup kinds take one compiled pass over the rows
(roa_cli.norms.loops) where numba is; the numpy path below is the reference.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from roa_cli.expr.hypot import fast_hypot_matches_numpy
from roa_cli.norms.compiled import compile_loop, enabled
from roa_cli.norms.loops import HELPERS, sup_push_loop, trailing_max_loop
from roa_cli.norms.pointwise import OUTER_P
from roa_cli.norms.window import InitialWindow, window_geometry


_COMPILED_MAX: list = []


def _compiled_max():
    """The compiled trailing_max_loop (None with COMPILED off or without numba; the tests
    set _COMPILED_MAX to [None] for the numpy window)."""
    if not enabled():
        return None
    if not _COMPILED_MAX:
        _COMPILED_MAX.append(compile_loop(trailing_max_loop, helpers=HELPERS))
    return _COMPILED_MAX[0]


def _compiled_sup():
    """The compiled, parallel sup_push_loop; off (None) together with the compiled window
    max, and then SlidingState.push takes the numpy path."""
    if _compiled_max() is None:
        return None
    return compile_loop(sup_push_loop, parallel=True, helpers=HELPERS)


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
            # the same operations in one compiled pass (trailing_max_loop)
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

    def __init__(self, norm, initial: InitialWindow):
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
        """push for sup kinds in one compiled pass over the rows in parallel (sup_push_loop):
        the numpy path's operations (tests/test_norms.py pins the equality)."""
        B, m, _ = samples.shape
        win = self._max
        init = self.initial.sup
        if init is None or init.shape[1] == 0:
            init, K = np.zeros((B, 1)), 0
        else:
            K = min(self.K, init.shape[1])
        out = np.empty((B, m))
        outer = {1.0: 1, 2.0: 2}.get(self.norm.outer, 3)
        hidx = self.norm.history_idx.astype(np.int64)
        pidx = self.norm.point_idx.astype(np.int64)
        samples = np.asarray(samples, dtype=float)
        init = np.ascontiguousarray(init, dtype=float)
        _compiled_sup()(samples, hidx, pidx, outer, init, K, self.k, win.prev_suffix, win.cur,
                        win.cur_len, win.running, fast_hypot_matches_numpy(), out)
        win.cur_len = (win.cur_len + m) % win.w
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
