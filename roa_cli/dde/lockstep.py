"""The lock-step kernel for fixed-step methods: tiles of trajectories that share every step.

With a fixed step (rk4) and breakpoints shared by the batch, every running row of a batch has
the same t, h, breakpoint index, output index and step-record times: the rows step in lock
step. This kernel exploits that:

- rows are dealt to tiles of ``codegen.TILE`` lanes, and a tile's step records live in one
  array with the lanes innermost (:class:`TileHistory`: (tiles, records, coefficients x
  lanes)), so stage values, delayed values (Horner on the records), the rhs
  (``System.numba_rhs_tile``, with vmath's sin and cos) and the new records are loops over
  contiguous lanes that LLVM vectorises;
- everything scalar is done once per tile instead of once per row: the step size, breakpoint
  landing, the search for the record under t - tau (the record times are the tile's, shared
  by its lanes), the Hermite weights of the initial table;
- a tile's records are a ring of fixed length (enough records to cover tau_max, as a fixed
  step allows), so the kernel never pauses for a larger buffer.

Every lane's arithmetic is the fixed-step row stepper's (:func:`roa_cli.dde.kernel.
build_kernel`) operation for operation, with the same record chosen for every delayed value.
So results equal the row kernel's bit for bit (tests/dde/test_lockstep.py), a lane's numbers
never depend on its tile-mates (batch invariance), and reasons are the same strings.

Decided rows leave their lanes empty (the driver's ``keep``); when fewer than half the lanes
are occupied, :meth:`TileHistory.keep` repacks the live lanes into fewer tiles (a copy of
their records), so the work follows the running rows. Adaptive methods and batches whose rows
have breakpoints of their own use the row kernel (``solve.select_advance``).
"""

from __future__ import annotations

import math
import mmap
import weakref

import numpy as np

from roa_cli.dde.kernel import (F_CAP, F_DT, F_HFIX, F_TAUMAX, F_TCHUNK, I_K0, I_MAXSTEPS,
                                WHY_DIVERGED, WHY_STEP_LIMIT, HAVE_NUMBA, KernelSpec,
                                NumbaAdvance, _c, _compiled, _log_compile, kernel_spec, numba,
                                table_weights)
from roa_cli.dde.numba_compat import function_pointer, wide_vectors
from roa_cli.errors import IntegrationError

try:
    from numba import types as _nbt

    _inline = numba.njit(inline="always", cache=True, error_model="numpy")
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _nbt = None

    def _inline(f):
        return f


@_inline
def _store_lane(T, H, Y, K1, FRESH, BP, NEXTK, STEPS, r, l, t, hr, y, Ks, fresh, bp, nextk,
                steps):
    """Lane l's state goes back to row r of the batch arrays (the row stepper's save)."""
    T[r] = t
    H[r] = hr
    for m in range(Y.shape[1]):
        Y[r, m] = y[m, l]
        K1[r, m] = Ks[0, m, l]
    FRESH[r] = fresh
    BP[r] = bp
    NEXTK[r] = nextk
    STEPS[r] = steps


def build_tile(c, A, bw, dense, hidx, n: int, K: int, L: int, fsal: bool):
    """The Python source of the tile stepper for one fixed-step tableau (c, A, b, dense),
    state size n, K delays, recorded states hidx and L lanes: closure constants, as in
    :func:`roa_cli.dde.kernel.build_kernel`. The rhs is an argument, a ``rhs_tile``
    function pointer (codegen.rhs_tile_source) working in one flat array."""
    c, A, bw, dense = (np.array(a, dtype=np.float64) for a in (c, A, bw, dense))
    hidx = np.array(hidx, dtype=np.int64)
    s = c.shape[0]
    nd = dense.shape[1]
    nh = hidx.shape[0]
    n = int(n)
    K = int(K)
    L = int(L)
    fsal = bool(fsal)
    # per stage, the first nonzero coefficient of A's row (-1: none): the stage value starts
    # as y + h a K_j in one pass instead of a copy and an update
    first = np.array([next((j for j in range(i) if A[i, j] != 0.0), -1) for i in range(s)],
                     dtype=np.int64)
    PRE_J = 1024                      # initial tables up to this many nodes are pre-gathered
    OXD = n * L                       # codegen.tile_layout
    OOUT = (n + K * n) * L
    WSIZE = (2 * n + K * n + 1) * L

    def advance_tile(rhs, tile, lane_row, delays, div, bps, theta, tv, ts, ids,
                     T, H, Y, K1, FRESH, BP, NEXTK, STATUS, TSTOP, STEPS, WHY, WVAL,
                     rt0, rh, rcount, rec, buf, fpar, ipar):
        """Step the tile's rows (lane_row[tile, l] >= 0: a position in the batch arrays)
        until they pass t_chunk or are decided."""
        cap, t_chunk, dt, h_fixed = fpar[F_CAP], fpar[F_TCHUNK], fpar[F_DT], fpar[F_HFIX]
        k0, max_steps = ipar[I_K0], ipar[I_MAXSTEPS]
        P = bps.shape[1]
        M = rt0.shape[1]
        MASK = M - 1                            # M is a power of two: slot = index & MASK
        J = theta.shape[0]
        end_jump = theta[J - 1] == theta[J - 2]
        alive = np.zeros(L, dtype=np.bool_)
        rows = np.zeros(L, dtype=np.int64)      # rows of the initial table, per lane
        steps = np.zeros(L, dtype=np.int64)
        y = np.zeros((n, L))
        y1 = np.zeros((n, L))
        Ks = np.zeros((s, n, L))
        coef = np.zeros((nd + 1, n, L))
        w = np.zeros(WSIZE)
        # this call's output samples, lanes innermost (contiguous stores each step); copied
        # into the rows of buf at the end, one row after the other (buf[r, col, m] written
        # lane by lane each step would touch 64 rows' cache lines per step)
        stage = np.empty((buf.shape[1], n, L))
        hints = np.full(K, -1, dtype=np.int64)
        last_sq = np.full(K, np.nan)            # the query whose values are in w's xd part
        last_left = np.zeros(K, dtype=np.bool_)
        r0 = -1
        n_alive = 0
        for l in range(L):
            r = lane_row[tile, l]
            if r >= 0 and STATUS[r] == 0 and T[r] < t_chunk:
                alive[l] = True
                n_alive += 1
                if r0 < 0:
                    r0 = r
        if n_alive == 0:
            return 0
        for l in range(L):
            r = lane_row[tile, l]
            rows[l] = ids[r if alive[l] else r0]
            if alive[l]:
                steps[l] = STEPS[r]
                for m in range(n):
                    y[m, l] = Y[r, m]
                    Ks[0, m, l] = K1[r, m]
        t = T[r0]
        hr = H[r0]
        fresh = FRESH[r0]
        bp = BP[r0]
        nextk = NEXTK[r0]
        col0 = nextk - k0
        started = alive.copy()
        cnt = rcount[tile]
        # while stages can reach into the initial functions, their table values and slopes
        # for the tile's lanes, lanes innermost (contiguous loads instead of a gather per
        # lane and stage; the same numbers)
        pre = t - fpar[F_TAUMAX] < h_fixed + cap and J <= PRE_J
        tab_v = np.empty((J if pre else 1, nh, L))
        tab_s = np.empty((J if pre else 1, nh, L))
        if pre:
            for jj in range(J):
                for ci_ in range(nh):
                    m = hidx[ci_]
                    for l in range(L):
                        tab_v[jj, ci_, l] = tv[rows[l], jj, m]
                        tab_s[jj, ci_, l] = ts[rows[l], jj, m]
        while n_alive > 0 and t < t_chunk:
            h = hr if hr < cap else cap
            while bp < P and bps[0, bp] <= t + 1e-12 * (1.0 if t < 1.0 else t):
                bp += 1
            bp_next = bps[0, bp] if bp < P else math.inf
            land = (t + 1.1 * h >= bp_next) and (bp_next - t <= cap * (1.0 + 1e-12))
            if land:
                h = bp_next - t
            base = cnt - M if cnt > M else 0      # the oldest record still in the ring
            for i in range(0 if not fresh else 1, s):
                j0 = first[i]
                if j0 < 0:
                    for m in range(n):
                        for l in range(L):
                            w[m * L + l] = y[m, l]
                else:
                    ha = h * A[i, j0]
                    for m in range(n):
                        for l in range(L):
                            w[m * L + l] = y[m, l] + ha * Ks[j0, m, l]
                for j in range(j0 + 1, i):
                    a = A[i, j]
                    if a != 0.0:
                        ha = h * a
                        for m in range(n):
                            for l in range(L):
                                w[m * L + l] += ha * Ks[j, m, l]
                ci = c[i]
                s_base = t + ci * h
                left = ci == 1.0
                for k in range(K):
                    sq = s_base - delays[k]
                    if sq == last_sq[k] and left == last_left[k]:
                        continue        # the same query as the last stage's (rk4: c = 1/2)
                    last_sq[k] = sq
                    last_left[k] = left
                    if (sq <= 0.0) if left else (sq < 0.0):
                        # the initial function, as the row stepper (HistoryTable.evaluate)
                        j, hs, w0, w1, w2, w3 = table_weights(theta, sq, left)
                        jump = (not left) and end_jump and hs == 0
                        for ci_ in range(nh):
                            m = hidx[ci_]
                            o = OXD + (k * n + m) * L
                            if jump and pre:
                                for l in range(L):
                                    w[o + l] = tab_v[J - 1, ci_, l]
                            elif jump:
                                for l in range(L):
                                    w[o + l] = tv[rows[l], J - 1, m]
                            elif pre:
                                for l in range(L):
                                    w[o + l] = (w0 * tab_v[j, ci_, l] + w1 * tab_s[j, ci_, l]
                                                + w2 * tab_v[j + 1, ci_, l]
                                                + w3 * tab_s[j + 1, ci_, l])
                            else:
                                for l in range(L):
                                    q = rows[l]
                                    w[o + l] = (w0 * tv[q, j, m] + w1 * ts[q, j, m]
                                                + w2 * tv[q, j + 1, m]
                                                + w3 * ts[q, j + 1, m])
                        continue
                    # the record with the last t0 < sq (left) or t0 <= sq (right), by
                    # logical index (slot = index mod M), as the row stepper's search
                    ih = hints[k]
                    if ih < base:
                        lo = base
                        hi = cnt
                        while lo < hi:
                            mid = (lo + hi) >> 1
                            tm = rt0[tile, mid & MASK]
                            if (tm < sq) if left else (tm <= sq):
                                lo = mid + 1
                            else:
                                hi = mid
                        ih = lo - 1 if lo > base else base
                    else:
                        if ih > cnt - 1:
                            ih = cnt - 1
                        if left:
                            while ih + 1 < cnt and rt0[tile, (ih + 1) & MASK] < sq:
                                ih += 1
                            while ih > base and not (rt0[tile, ih & MASK] < sq):
                                ih -= 1
                        else:
                            while ih + 1 < cnt and rt0[tile, (ih + 1) & MASK] <= sq:
                                ih += 1
                            while ih > base and not (rt0[tile, ih & MASK] <= sq):
                                ih -= 1
                    hints[k] = ih
                    slot = ih & MASK
                    sigma = (sq - rt0[tile, slot]) / rh[tile, slot]
                    for ci_ in range(nh):
                        o = OXD + (k * n + hidx[ci_]) * L
                        for l in range(L):
                            v = rec[tile, slot, (nd * nh + ci_) * L + l]
                            for j in range(nd - 1, -1, -1):
                                v = v * sigma + rec[tile, slot, (j * nh + ci_) * L + l]
                            w[o + l] = v
                rhs(w)
                for m in range(n):
                    for l in range(L):
                        Ks[i, m, l] = w[OOUT + m * L + l]
            # the new state and (fixed step: always accepted) the step polynomial, in one
            # pass over the lanes per state
            for m in range(n):
                for l in range(L):
                    v = y[m, l]
                    coef[0, m, l] = v
                    for i in range(s):
                        if bw[i] != 0.0:
                            v += (h * bw[i]) * Ks[i, m, l]
                    y1[m, l] = v
                    for j in range(nd):
                        a = 0.0
                        for i in range(s):
                            wgt = dense[i, j]
                            if wgt != 0.0:
                                a += wgt * Ks[i, m, l]
                        coef[j + 1, m, l] = h * a
            t0 = t
            t1 = bp_next if land else t0 + h
            slot = cnt & MASK
            rt0[tile, slot] = t0
            rh[tile, slot] = h
            for j in range(nd + 1):
                for ci_ in range(nh):
                    m = hidx[ci_]
                    o = (j * nh + ci_) * L
                    for l in range(L):
                        rec[tile, slot, o + l] = coef[j, m, l]
            cnt += 1
            t = t1
            y, y1 = y1, y
            hr = h_fixed
            if land:
                bp += 1
            if fsal:
                for m in range(n):
                    for l in range(L):
                        Ks[0, m, l] = Ks[s - 1, m, l]
                fresh = not land
            else:
                fresh = False
            k_hi = int(math.floor((t1 + 1e-9 * dt) / dt))
            for kk in range(nextk, k_hi + 1):
                sigma = (kk * dt - t0) / h
                col = kk - k0
                for m in range(n):
                    for l in range(L):
                        v = coef[nd, m, l]
                        for j in range(nd - 1, -1, -1):
                            v = v * sigma + coef[j, m, l]
                        stage[col, m, l] = v
            if k_hi + 1 > nextk:
                nextk = k_hi + 1
            # divergence (as the row stepper: not finite, or above diverged_above) and the
            # step limit, per lane; a decided lane stops here
            flagged = 0
            for l in range(L):     # branch-free (it vectorises); the details only if flagged
                steps[l] += 1
                f = np.int64(steps[l] >= max_steps)
                for m in range(n):
                    v = abs(y[m, l])
                    f |= np.int64(not (v < math.inf)) | np.int64(v > div[m])
                flagged |= f & np.int64(alive[l])
            if flagged == 0:
                continue
            for l in range(L):
                if not alive[l]:
                    continue
                r = lane_row[tile, l]
                bad = False
                worst = 0
                wval = -1.0
                for m in range(n):
                    v = abs(y[m, l])
                    if not math.isfinite(v) or v > div[m]:
                        bad = True
                    z = v / div[m] if math.isfinite(v) else np.inf
                    if z > wval:
                        worst = m
                        wval = z
                status = 0
                if bad:
                    status = 1
                    TSTOP[r] = t1
                    WHY[r] = WHY_DIVERGED
                    WVAL[r, 0] = worst
                    WVAL[r, 1] = abs(y[worst, l])
                    WVAL[r, 2] = t1
                if steps[l] >= max_steps:
                    status = 2
                    TSTOP[r] = t
                    WHY[r] = WHY_STEP_LIMIT
                    WVAL[r, 0] = t
                if status != 0:
                    STATUS[r] = status
                    alive[l] = False
                    n_alive -= 1
                    _store_lane(T, H, Y, K1, FRESH, BP, NEXTK, STEPS, r, l, t, hr, y, Ks,
                                fresh, bp, nextk, steps[l])
        rcount[tile] = cnt
        for l in range(L):
            if alive[l]:
                _store_lane(T, H, Y, K1, FRESH, BP, NEXTK, STEPS, lane_row[tile, l], l, t, hr,
                            y, Ks, fresh, bp, nextk, steps[l])
        # the samples of every lane that ran, up to its own last one (a lane decided in
        # this call stopped writing with the step that decided it, as the row stepper)
        for l in range(L):
            if started[l]:
                r = lane_row[tile, l]
                for col in range(col0, NEXTK[r] - k0):
                    for m in range(n):
                        buf[r, col, m] = stage[col, m, l]
        return 0

    return advance_tile


def _advance_tiles(tile_fn, rhs, lane_row, delays, div, bps, theta, tv, ts, ids,
                   T, H, Y, K1, FRESH, BP, NEXTK, STATUS, TSTOP, STEPS, WHY, WVAL,
                   rt0, rh, rcount, rec, buf, fpar, ipar):
    """Every tile in parallel, handed out one at a time (numba.parallel_chunksize(1) at the
    call); a tile with no running lane returns at once."""
    ntile = lane_row.shape[0]
    for i in numba.prange(ntile):
        tile = np.int64(i)     # prange's index may be unsigned
        tile_fn(rhs, tile, lane_row, delays, div, bps, theta, tv, ts, ids, T, H, Y, K1,
                FRESH, BP, NEXTK, STATUS, TSTOP, STEPS, WHY, WVAL, rt0, rh, rcount, rec,
                buf, fpar, ipar)
    return 0


def rhs_tile_type():
    """The first-class function type of a generated rhs_tile(w)."""
    return _nbt.FunctionType(_nbt.void(_nbt.float64[::1]))


_TILES: dict = {}


def prepare_tiles(spec: KernelSpec, L: int, args: tuple):
    """The lock-step kernel of ``spec`` (kernel.kernel_spec of a fixed-step tableau) for the
    types of ``args`` (rhs_tile, lane_row, delays, ..., ipar): a callable taking ``args``. As
    :func:`roa_cli.dde.kernel.prepare_kernel`: the tile stepper is compiled per tableau,
    shape and lane count, the parallel driver once per machine, both in numba's disk cache,
    each timed in kernel.COMPILE_LOG."""
    s, d = spec.stages, spec.degree
    py = build_tile(np.array(spec.c), np.array(spec.A).reshape(s, s), np.array(spec.b),
                    np.array(spec.dense).reshape(s, d), spec.hidx, spec.n, spec.K, L,
                    spec.fsal)
    if numba.config.DISABLE_JIT:
        return lambda *a: _advance_tiles(py, *a)
    types = tuple(numba.typeof(a) for a in args[1:])
    key = (spec, L, types)
    hit = _TILES.get(key)
    if hit is not None:
        return hit
    tile_sig = _nbt.int64(rhs_tile_type(), _nbt.int64, *types)
    # the lane loops as 512-bit vectors where the CPU has them (roa_cli.jit.wide_vectors)
    fn, seconds, cached = _compiled(py, tile_sig, parallel=False, pipeline_class=wide_vectors())
    _log_compile("tile stepper", spec, seconds, cached)
    dkey = ("tile driver", types)
    driver = _TILES.get(dkey)
    if driver is None:
        drv_sig = _nbt.int64(_nbt.FunctionType(tile_sig), rhs_tile_type(), *types)
        disp, seconds, cached = _compiled(_advance_tiles, drv_sig, parallel=True)
        _log_compile("tile driver", spec, seconds, cached)
        driver = _TILES[dkey] = disp
    fn_ptr = function_pointer(fn, tile_sig)
    rhs_sig = rhs_tile_type().signature
    last = [None, None]

    def kernel(rhs, *a):
        if rhs is not last[0]:
            last[0], last[1] = rhs, function_pointer(rhs, rhs_sig)
        return driver(fn_ptr, last[1], *a)
    _TILES[key] = kernel
    return kernel


def ring_records(tau_max: float, h: float, bps: np.ndarray, cap: float) -> int:
    """Records a tile's ring must hold: every step a stage at t + c h can reach back to
    at t + c h - tau_max. Steps are h long except where they land on a breakpoint (then up
    to 1.1 h, or shorter: one extra record per breakpoint), so a window of tau_max + 2.2 h
    holds at most its length / h + 2 steps plus its breakpoints; rounded up to a power of
    two. ``cap`` bounds h (it is min(h_fixed, cap) already). ``bps`` may hold every row's
    breakpoints (rows, P): a time counts once, however many rows share it (counted per row,
    4096 rows with the same three breakpoints asked for 16384 records instead of 512: a 2 GB
    ring for 64 MB of records)."""
    b = np.asarray(bps, dtype=float).ravel()
    b = np.unique(b[np.isfinite(b)])
    width = tau_max + 2.2 * h
    most = 0
    if b.size:
        b = np.sort(b)
        most = int(np.max(np.searchsorted(b, b + width, side="right") - np.arange(b.size)))
    need = int(math.ceil(width / h)) + 4 + most
    return 1 << (need - 1).bit_length()        # a power of two: slots by a mask


#: record buffers of finished TileHistory objects, for the next batch: a fresh 64 MB array
#: costs some 135 ms of page faults in this project's VM (``python bench/micro.py
#: first-touch``), a reused one nothing. Taken with pop and given back by a finalizer, so two
#: integrations at once (threads) never share one; at most SPARE_MAX are kept (memory).
_SPARE: list[np.ndarray] = []
SPARE_MAX = 2


def _give_spare(flat: np.ndarray) -> None:
    if len(_SPARE) < SPARE_MAX:
        _SPARE.append(flat)


def _record_buffer(shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """An uninitialised float64 array of ``shape`` (the ring is written before it is read)
    and the flat buffer it lives in, from a spare buffer where one is large enough, else a
    fresh one without transparent huge pages (:func:`_fresh_buffer`)."""
    size = int(np.prod(shape))
    for i, spare in enumerate(_SPARE):
        if spare.size >= size:
            try:
                flat = _SPARE.pop(i)
            except IndexError:      # taken meanwhile by another thread
                break
            return flat[:size].reshape(shape), flat
    flat = _fresh_buffer(size)
    return flat.reshape(shape), flat


#: fresh rings from this size on (bytes) get their own mapping with MADV_NOHUGEPAGE
NO_HUGE_PAGES_FROM = 4 << 20


def _fresh_buffer(size: int) -> np.ndarray:
    """A new float64 buffer of ``size`` values for a step-record ring. numpy asks for
    transparent huge pages on arrays of 4 MB and more; the kernel first touches a ring bit
    by bit over its first steps, inside the compiled loop, and where the operating system
    has to compact memory to find a huge page such a touch stalls: on this project's VM one
    call of 100 steps on 4096 rows took 305 ms instead of 35 (`python bench/micro.py
    kernel-calls`), and the first run of the rk4 throughput workload 1.33 - 1.38 s in the
    kernel against 0.90 - 0.97 s with NUMPY_MADVISE_HUGEPAGE=0. A ring is used sequentially,
    so ordinary pages cost it nothing once touched (the second runs: 0.68 - 0.82 s either
    way). Where anonymous mmap or MADV_NOHUGEPAGE is not available this is np.empty."""
    nbytes = int(size) * 8
    advice = getattr(mmap, "MADV_NOHUGEPAGE", None)
    if nbytes < NO_HUGE_PAGES_FROM or advice is None:
        return np.empty(size)
    try:
        region = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE)   # anonymous, not shared
        region.madvise(advice)
    except (OSError, ValueError, AttributeError):
        return np.empty(size)
    return np.frombuffer(region, dtype=np.float64, count=size)  # keeps the mapping alive


class TileHistory:
    """The lock-step kernel's step records: tiles of L lanes, each tile a ring of M records
    (rt0, rh: the record times, shared by the tile's lanes; rcount: records written so far;
    rec (tiles, M, (d + 1) nh L): coefficient j of recorded state ci of lane l at
    (j nh + ci) L + l). ``lane_row[tile, l]`` is the lane's position in the driver's batch
    arrays (-1: empty). ``keep`` follows the driver's compaction and repacks the live lanes
    when fewer than half are occupied."""

    def __init__(self, rows: int, n: int, degree: int, stored: int, lanes: int, records: int):
        self.n = n                     # the driver's delayed_values at t = 0 reads n
        self.L = int(lanes)
        self.M = int(records)
        self.Q = (degree + 1) * stored
        tiles = max(1, -(-rows // self.L))
        self.lane_row = np.full(tiles * self.L, -1, dtype=np.int64)
        self.lane_row[:rows] = np.arange(rows)
        self.lane_row = self.lane_row.reshape(tiles, self.L)
        self.rt0 = np.full((tiles, self.M), np.inf)
        self.rh = np.ones((tiles, self.M))
        self.rcount = np.zeros(tiles, dtype=np.int64)
        self.rec, flat = _record_buffer((tiles, self.M, self.Q * self.L))
        # a live lane writes every record before it reads one; the empty lanes of the last
        # tile never do, so they read zeros (not stale bits that may be subnormal)
        if rows % self.L:
            self.rec.reshape(tiles, self.M, self.Q, self.L)[-1, :, :, rows % self.L:] = 0.0
        self._give_back(flat)
        self.repacks = 0

    def _give_back(self, flat: np.ndarray) -> None:
        weakref.finalize(self, _give_spare, flat)

    @property
    def tiles(self) -> int:
        return self.lane_row.shape[0]

    def keep(self, index: np.ndarray) -> None:
        """The driver kept rows ``index`` (positions, in order) of its batch arrays."""
        index = np.asarray(index, dtype=np.int64)
        size = int(self.lane_row.max()) + 1 if self.lane_row.size else 0
        new_pos = np.full(max(size, 1), -1, dtype=np.int64)
        new_pos[index] = np.arange(index.size)
        occupied = self.lane_row >= 0
        self.lane_row = np.where(occupied, new_pos[np.maximum(self.lane_row, 0)], -1)
        live = int(np.count_nonzero(self.lane_row >= 0))
        if self.tiles > 1 and 0 < 2 * live < self.lane_row.size:   # (none left: the end)
            self._repack()

    def _repack(self) -> None:
        tile_idx, lane_idx = np.nonzero(self.lane_row >= 0)
        order = np.argsort(self.lane_row[tile_idx, lane_idx], kind="stable")
        tile_idx, lane_idx = tile_idx[order], lane_idx[order]
        live = tile_idx.size
        L, M, Q = self.L, self.M, self.Q
        tiles = max(1, -(-live // L))
        # every tile with a live lane has the same record times (lock step)
        src = tile_idx[0] if live else 0
        rec4 = self.rec.reshape(self.tiles, M, Q, L)
        moved = np.zeros((tiles * L, M, Q))
        moved[:live] = rec4[tile_idx, :, :, lane_idx]
        rec, flat = _record_buffer((tiles, M, Q * L))
        rec.reshape(tiles, M, Q, L)[...] = moved.reshape(tiles, L, M, Q).transpose(0, 2, 3, 1)
        self.rec = rec
        self._give_back(flat)
        self.rt0 = np.repeat(self.rt0[src][None], tiles, axis=0)
        self.rh = np.repeat(self.rh[src][None], tiles, axis=0)
        self.rcount = np.full(tiles, self.rcount[src], dtype=np.int64)
        lane_row = np.full(tiles * L, -1, dtype=np.int64)
        lane_row[:live] = self.lane_row[tile_idx, lane_idx]
        self.lane_row = lane_row.reshape(tiles, L)
        self.repacks += 1


class LockstepAdvance(NumbaAdvance):
    """A drop-in for ``solve._advance`` for fixed-step methods whose batch shares its
    breakpoints: the lock-step tile kernel on a :class:`TileHistory`."""

    def __init__(self, system, table, tab):
        if tab.adaptive:
            raise ValueError("the lock-step kernel is for fixed-step methods")
        super().__init__(system, table, tab)
        from roa_cli.expr import codegen

        self.lanes = codegen.TILE
        self.rhs_tile = system.numba_rhs_tile()
        self._tiles = None
        self._bps = None

    row_breakpoints = True

    def make_history(self, rows: int, n: int, degree: int, records: int | None = None,
                     bps=None, h: float | None = None, tau_max: float | None = None,
                     cap: float | None = None) -> TileHistory:
        """The tile records for ``rows`` rows; the ring covers tau_max at step h with the
        batch's breakpoints ``bps`` (:func:`ring_records`; ``records``, the row kernel's
        estimate, is not needed)."""
        M = ring_records(tau_max, h, bps, cap)
        return TileHistory(rows, n, degree, stored=self.hidx.size, lanes=self.lanes,
                           records=M)

    def __call__(self, tab, ctrl, rhs, delays, delayed, hist, b, buf, k0, t_chunk, dt, bps,
                 cap, div, tau_max, options, reasons):
        R = b.t.shape[0]
        if R == 0:
            return
        self._contiguous_batch(b, buf)
        running = np.flatnonzero((b.status == 0) & (b.t < t_chunk))
        if running.size == 0:
            return
        for name in ("t", "h", "bp", "next_k", "fresh"):
            v = getattr(b, name)[running]
            if not np.all(v == v[0]):
                raise IntegrationError(f"internal error: rows out of lock step ({name} "
                                       "differs); please report this")
        fpar, ipar = self._parameters(ctrl, cap, tau_max, t_chunk, dt, options, k0)
        why = np.zeros(R, dtype=np.int64)
        wval = np.zeros((R, 3))
        if self._bps is None:
            self._bps = _c(np.atleast_2d(bps)[:1], np.float64)   # shared by every row
        args = (self.rhs_tile, hist.lane_row, np.array(delays, dtype=np.float64),
                _c(div, np.float64), self._bps, self.theta, self.tv, self.ts, b.ids, b.t,
                b.h, b.y, b.k1, b.fresh, b.bp, b.next_k, b.status, b.t_stop, b.steps, why,
                wval, hist.rt0, hist.rh, hist.rcount, hist.rec, buf, fpar, ipar)
        if self._tiles is None:
            spec = kernel_spec(self.tab, self.hidx, b.y.shape[1], len(delays), generic=False)
            self._tiles = prepare_tiles(spec, self.lanes, args)
        with numba.parallel_chunksize(1):
            self._tiles(*args)
        self.calls += 1
        self._reasons(why, wval, div, options, b, reasons)


def lockstep_usable(tab, bps) -> bool:
    """Whether a batch can run in lock step: a fixed-step method and breakpoints shared by
    every row."""
    b = np.atleast_2d(bps)
    return (not tab.adaptive) and (b.shape[0] == 1 or bool(np.all(b == b[:1])))


__all__ = ["LockstepAdvance", "TileHistory", "build_tile", "prepare_tiles", "ring_records",
           "lockstep_usable", "HAVE_NUMBA"]
