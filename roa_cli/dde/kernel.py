"""The compiled backend of the engine: :func:`roa_cli.dde.solve._advance` as a numba kernel.

The numpy driver (:mod:`roa_cli.dde.solve`) stays the reference and keeps everything around
the inner loop: initial steps, output chunks, the norm window, verdicts and sinks. This module
replaces only the loop that steps every running row until it passes ``t_chunk``. Each row runs
its own adaptive loop (no lock-step iterations set by the slowest row), rows are spread over
the cores with ``numba.prange``, and a row's arithmetic is the reference's, operation for
operation:

- the tableau's arrays (c, A, b, e, dense) and the controller's formulas
  (:class:`roa_cli.dde.controller.Controller`: scaled RMS error, clipped factor, no growth
  after a rejection, the same underflow test);
- landing on the row's own breakpoints (``propagated_breakpoints`` of its breaks) with the
  same rule, FSAL reuse except after a breakpoint (after a rejection the first stage is kept);
- delayed values one-sided as in :mod:`roa_cli.dde.history`: the initial table by binary
  search over its nodes (a repeated node is a jump), the row's own step records by binary
  search, then by a walk from the last hit (queries advance with t: O(1) per lookup, the
  same record as the search); stages at c = 1 read from the left;
- the divergence and step-limit checks on every accepted state, output samples on the grid
  from the step polynomial.

Step records: the StepHistory layout (B, M, d, n_h) in :class:`KernelHistory`, one row per
trajectory of the batch (indexed by ``b.ids``, so decided rows cost no compaction) and only the
n_h states that appear delayed (System.history_states). When a row's buffer is full, its
records that ended before t - tau_max are
dropped in place; if it is still more than 3/4 full the row pauses and the kernel returns, so
Python can double the buffer and call again (a paused row resumes exactly where it stopped).
Reasons leave the kernel as codes and numbers; :meth:`NumbaAdvance.__call__` formats the same
strings as the numpy path.

Numerical differences to the numpy backend: the step factor err^(-1/(q+1)) is libm's ``pow``
here and numpy's SIMD power there (on AVX-512 machines the two differ in the last bit for a few
per cent of arguments, measured), and the right-hand side's ``math`` functions (and
roa_cli.expr.vmath's sin and cos) may differ from numpy's likewise; fixed-step rk4 has no
controller and agrees bit for bit with a right-hand side whose functions agree (the
lock-step kernel for fixed steps, roa_cli.dde.lockstep, agrees with this one bit for bit).
So states agree to a few ulps per step, amplified only where the dynamics amplify them (near a
basin boundary a verdict can flip: tests/dde/test_kernel.py, docs/benchmarks.md).

Compilation: the right-hand side enters as a first-class function pointer
(``System.numba_rhs()``, compiled from the validated expression tree by roa_cli.expr.codegen),
and so does the row stepper: :func:`build_kernel` closes the row stepper over the tableau's
coefficients and, for systems of at most :data:`SPECIALISE_UP_TO` states, over the state size
n, the number of delays K and the recorded states, which numba compiles as constants (loops of
known length, unrolled, zero weights dropped); larger systems share one generic stepper per
tableau that reads the shape at run time (compile time no longer grows with n). The parallel
driver :func:`_advance_all` calls the stepper through a pointer. All live in numba's disk
cache (cache=True; the stepper keyed by its closure constants): the driver is compiled once
per machine, a stepper once per tableau (and small shape), and later processes load them
quickly. Every system of the same shape, every parameter value and every study shares them
(only the small rhs is compiled per system and parameter values). Inlining the rhs into the stepper as well
would be faster still, but the whole stepper would then compile once per system and parameter
value (seconds at every value of a sweep over tau); the measurements are in bench/notes.md. :data:`COMPILE_LOG` records every compilation or cache load
(seconds), and it is logged at INFO level.
"""

from __future__ import annotations

import logging
import math
import os
import time
import warnings
from typing import NamedTuple

import numpy as np

from roa_cli.dde.history import StepHistory, check_growth
from roa_cli.dde.numba_compat import function_pointer

# OpenMP workers that spin between parallel regions steal the cores from each other on a
# busy machine (a region then costs milliseconds instead of microseconds); the kernel enters
# one region per output chunk, so sleeping workers cost nothing. An explicit setting is
# respected.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

try:  # the backend is optional: solve.py falls back to numpy without it
    import numba
    from numba import types as _nbt

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None
    HAVE_NUMBA = False

log = logging.getLogger(__name__)

#: one entry per kernel compilation (or disk-cache load) in this process: seconds, cache_hit
COMPILE_LOG: list[dict] = []

# reason codes written by the kernel (WHY), with their numbers in WVAL
WHY_NONE, WHY_UNDERFLOW, WHY_DIVERGED, WHY_STEP_LIMIT, WHY_NONFINITE = 0, 1, 2, 3, 4

# float parameters (FPAR) and integer parameters (IPAR), by index
F_RTOL, F_ATOL, F_SAFETY, F_MINF, F_MAXF, F_EXPO, F_CAP, F_TAUMAX, F_TCHUNK, F_DT, F_HFIX = \
    range(11)
I_K0, I_MAXSTEPS, I_BLOCKS = range(3)   # (adaptive and FSAL come with the tableau)

#: rows are dealt round-robin to this many blocks per thread (load balance in prange)
BLOCKS_PER_THREAD = 16

_EPS = float(np.finfo(float).eps)


def _identity(f):
    return f


_jit = (lambda **kw: numba.njit(cache=True, error_model="numpy", **kw)) if HAVE_NUMBA \
    else (lambda **kw: _identity)


# ---------------------------------------------------------------------------------------------
# pruning the step records (the delayed-value lookups are written out in _advance_row)


@_jit()
def _compact(ht0, hh, hcoef, count, r, t_cut, hints):
    """Drop row r's records that ended before t_cut (keep the newest), as StepHistory does;
    the search hints move with the records."""
    c = count[r]
    drop = 0
    while drop < c - 1 and ht0[r, drop] + hh[r, drop] < t_cut:
        drop += 1
    if drop == 0:
        return
    keep = c - drop
    d = hcoef.shape[2]
    n = hcoef.shape[3]
    for i in range(keep):
        ht0[r, i] = ht0[r, i + drop]
        hh[r, i] = hh[r, i + drop]
        for j in range(d):
            for m in range(n):
                hcoef[r, i, j, m] = hcoef[r, i + drop, j, m]
    for i in range(keep, c):
        ht0[r, i] = np.inf
        hh[r, i] = 1.0
    count[r] = keep
    for k in range(hints.shape[0]):
        hints[k] = hints[k] - drop if hints[k] >= drop else -1


# ---------------------------------------------------------------------------------------------
# one row, and all rows, for one tableau and one shape


@_jit(inline="always")
def table_weights(theta, sq, left):
    """The initial table's interval and cubic Hermite weights at sq, as HistoryTable.evaluate:
    (j, hs, w0, w1, w2, w3) with x(sq) = w0 v_j + w1 s_j + w2 v_j+1 + w3 s_j+1; sq is clamped
    to theta[0]; at a repeated node (hs = 0) from the right the caller takes the node's value.
    Shared by the row stepper and the lock-step kernel (inlined in both)."""
    J = theta.shape[0]
    if sq < theta[0]:
        sq = theta[0]
    lo = 0
    hi = J
    while lo < hi:
        mid = (lo + hi) >> 1
        if (theta[mid] < sq) if left else (theta[mid] <= sq):
            lo = mid + 1
        else:
            hi = mid
    j = lo - 1
    if j < 0:
        j = 0
    if j > J - 2:
        j = J - 2
    th0 = theta[j]
    hs = theta[j + 1] - th0
    u = (sq - th0) / hs if hs > 0 else 0.0
    u2 = u * u
    u3 = u2 * u
    return (j, hs, 2 * u3 - 3 * u2 + 1, (u3 - 2 * u2 + u) * hs, -2 * u3 + 3 * u2,
            (u3 - u2) * hs)


def build_kernel(c, A, bw, ew, dense, hidx, n: int, K: int, adaptive: bool, fsal: bool):
    """The Python source of the kernel for one tableau (c, A, b, e, dense), one state size n,
    K delays and the recorded states hidx: these are closure constants, so numba compiles
    loops of known length over known coefficients (unrolled, zero weights dropped) instead of
    loads from argument arrays, which halves the time per step (docs/engine.md, Compiled
    kernel). The rhs stays an argument (a function pointer): one compilation serves every
    system of that shape and every parameter value. With n = 0 (:data:`ANY_SIZE`) the
    stepper is generic in the shape: n, K and the recorded states are read from the
    arguments (Y, delays, hsel) at run time, so one compilation per tableau serves every
    size; compile time then no longer grows with n (the unrolled loops do). Returns the
    all-rows function for :func:`prepare_kernel` to compile (numba's disk cache keys it by
    these constants)."""
    c, A, bw, ew, dense = (np.array(a, dtype=np.float64) for a in (c, A, bw, ew, dense))
    GENERIC = int(n) == 0
    HIDX = np.array(hidx if not GENERIC else (0,), dtype=np.int64)
    s = c.shape[0]
    nd = dense.shape[1]
    NH = HIDX.shape[0]      # the states that appear delayed: the only ones recorded
    N_FIX = int(n)
    K_FIX = int(K)
    adaptive = bool(adaptive)
    fsal = bool(fsal)

    def advance_row(rhs, r, delays, div, bps, theta, tv, ts, ids, hsel,
                    T, H, Y, K1, FRESH, BP, NEXTK, STATUS, TSTOP, STEPS, REJ, WHY, WVAL,
                    ht0, hh, hcoef, count, buf, fpar, ipar, Ks, y, yi, y1, coef, xd, kout,
                    hints):
        """Step row r until it passes t_chunk, is decided, or needs a larger record buffer
        (returns 1 then, with the row's state untouched since its last accepted step)."""
        # the shape: compile-time constants (a branch on a constant, folded by LLVM), or
        # (generic) the arguments' at run time. Closure constants only: numba's disk cache
        # keys the stepper by them (a dispatcher among them would defeat the cache)
        n = Y.shape[1] if GENERIC else N_FIX
        K = delays.shape[0] if GENERIC else K_FIX
        nh = hsel.shape[0] if GENERIC else NH
        hidx = hsel if GENERIC else HIDX
        rtol, atol = fpar[F_RTOL], fpar[F_ATOL]
        safety, minf, maxf, expo = fpar[F_SAFETY], fpar[F_MINF], fpar[F_MAXF], fpar[F_EXPO]
        cap, tau_max, t_chunk, dt, h_fixed = (fpar[F_CAP], fpar[F_TAUMAX], fpar[F_TCHUNK],
                                              fpar[F_DT], fpar[F_HFIX])
        k0, max_steps = ipar[I_K0], ipar[I_MAXSTEPS]
        P = bps.shape[1]
        M = ht0.shape[1]
        J = theta.shape[0]
        end_jump = theta[J - 1] == theta[J - 2]   # a jump at theta = 0
        row = ids[r]   # the row of the initial table, step records, breakpoints
        q = row
        brow = row if bps.shape[0] > 1 else 0

        t = T[r]
        hr = H[r]
        for m in range(n):
            y[m] = Y[r, m]
            Ks[0, m] = K1[r, m]
        fresh = FRESH[r]
        bp = BP[r]
        nextk = NEXTK[r]
        steps = STEPS[r]
        rej = REJ[r]
        status = STATUS[r]
        pause = 0
        for k in range(hints.shape[0]):
            hints[k] = -1
        while status == 0 and t < t_chunk:
            if count[q] >= M:
                _compact(ht0, hh, hcoef, count, q, t - tau_max, hints)
                if 4 * count[q] > 3 * M:   # keep a quarter free: few copies per step
                    pause = 1
                    break
            h = hr if hr < cap else cap
            # skip breakpoints already reached (a step can end on one without landing, and
            # near-duplicates like 0.3 and 0.30000000000000004 must not cost a zero step)
            while bp < P and bps[brow, bp] <= t + 1e-12 * (1.0 if t < 1.0 else t):
                bp += 1
            bp_next = bps[brow, bp] if bp < P else math.inf
            land = (t + 1.1 * h >= bp_next) and (bp_next - t <= cap * (1.0 + 1e-12))
            if land:
                h = bp_next - t
            # stages; the first one only when it is not fresh (after a breakpoint,
            # without FSAL)
            cnt = count[q]
            for i in range(0 if not fresh else 1, s):
                for m in range(n):
                    yi[m] = y[m]
                for j in range(i):
                    a = A[i, j]
                    if a != 0.0:
                        ha = h * a
                        for m in range(n):
                            yi[m] += ha * Ks[j, m]
                ci = c[i]
                s_base = t + ci * h
                left = ci == 1.0
                # delayed values, as delayed_values(): the table where s < 0 (s <= 0
                # from the left), else the record with the last t0 < s (left) or
                # t0 <= s (right). Written
                # out here: a helper taking these arrays costs more than the lookup itself.
                for k in range(K):
                    sq = s_base - delays[k]
                    if (sq <= 0.0) if left else (sq < 0.0):
                        # the initial function, as HistoryTable.evaluate: one-sided
                        # at a repeated node (a jump), clamped to [-tau_max, 0]
                        j, hs, w0, w1, w2, w3 = table_weights(theta, sq, left)
                        if (not left) and end_jump and hs == 0:
                            for ci_ in range(nh):
                                m = hidx[ci_]
                                xd[k, m] = tv[row, J - 1, m]
                        else:
                            for ci_ in range(nh):
                                m = hidx[ci_]
                                xd[k, m] = (w0 * tv[row, j, m] + w1 * ts[row, j, m]
                                            + w2 * tv[row, j + 1, m]
                                            + w3 * ts[row, j + 1, m])
                        continue
                    ih = hints[k]
                    if ih < 0:
                        lo = 0
                        hi = cnt
                        while lo < hi:
                            mid = (lo + hi) >> 1
                            if (ht0[q, mid] < sq) if left else (ht0[q, mid] <= sq):
                                lo = mid + 1
                            else:
                                hi = mid
                        ih = lo - 1 if lo > 0 else 0
                    else:
                        if ih > cnt - 1:
                            ih = cnt - 1
                        if left:
                            while ih + 1 < cnt and ht0[q, ih + 1] < sq:
                                ih += 1
                            while ih > 0 and not (ht0[q, ih] < sq):
                                ih -= 1
                        else:
                            while ih + 1 < cnt and ht0[q, ih + 1] <= sq:
                                ih += 1
                            while ih > 0 and not (ht0[q, ih] <= sq):
                                ih -= 1
                    hints[k] = ih
                    sigma = (sq - ht0[q, ih]) / hh[q, ih]
                    for ci_ in range(nh):
                        v = hcoef[q, ih, nd, ci_]
                        for j in range(nd - 1, -1, -1):
                            v = v * sigma + hcoef[q, ih, j, ci_]
                        xd[k, hidx[ci_]] = v
                rhs(yi, xd, kout)
                for m in range(n):
                    Ks[i, m] = kout[m]
            finite = True
            for m in range(n):
                v = y[m]
                for i in range(s):
                    if bw[i] != 0.0:
                        v += (h * bw[i]) * Ks[i, m]
                y1[m] = v
                if not math.isfinite(v):
                    finite = False
            fac = 1.0
            ok = True
            if adaptive:
                acc = 0.0
                for m in range(n):
                    e = 0.0
                    for i in range(s):
                        if ew[i] != 0.0:
                            e += (h * ew[i]) * Ks[i, m]
                    a0 = abs(y[m])
                    a1 = abs(y1[m])
                    scale = atol + rtol * (a0 if a0 >= a1 else a1)
                    z = e / scale
                    acc += z * z
                en = math.sqrt(acc / n)
                ok = (en <= 1.0) and finite
                if not finite:
                    en = np.inf
                if en == 0.0:
                    fac = maxf
                else:
                    fac = safety * en ** expo
                    if not math.isfinite(fac):
                        fac = minf
                if fac < minf:
                    fac = minf
                if fac > maxf:
                    fac = maxf
                if not ok and fac > 1.0:
                    fac = 1.0
            if not ok:   # rejected: shrink, keep the first stage
                rej += 1
                hr = h * fac
                fresh = True
                at = abs(t)
                hmin = 16 * _EPS * (at if at > 1.0 else 1.0)
                if hr < hmin:
                    TSTOP[r] = t
                    WVAL[r, 0] = hr
                    WVAL[r, 1] = t
                    if finite:
                        status = 2
                        WHY[r] = WHY_UNDERFLOW
                    else:   # no step size gives a finite value: non-finite means diverged
                        status = 1
                        WHY[r] = WHY_NONFINITE
                        for m in range(n):
                            if not math.isfinite(y1[m]):
                                WVAL[r, 2] = m
                                break
                continue
            # accepted: the step polynomial becomes a record
            t0 = t
            t1 = bp_next if land else t0 + h
            slot = count[q]
            ht0[q, slot] = t0
            hh[q, slot] = h
            for m in range(n):
                coef[0, m] = y[m]
            for j in range(nd):
                for m in range(n):
                    a = 0.0
                    for i in range(s):
                        w = dense[i, j]
                        if w != 0.0:
                            a += w * Ks[i, m]
                    coef[j + 1, m] = h * a
            for j in range(nd + 1):
                for ci_ in range(nh):
                    hcoef[q, slot, j, ci_] = coef[j, hidx[ci_]]
            count[q] = slot + 1
            t = t1
            for m in range(n):
                y[m] = y1[m]
            steps += 1
            hr = h * fac if adaptive else h_fixed
            if land:
                bp += 1
            if fsal:
                for m in range(n):
                    Ks[0, m] = Ks[s - 1, m]
                fresh = not land
            else:
                fresh = False
            # output samples k dt in (t0, t1]
            k_hi = int(math.floor((t1 + 1e-9 * dt) / dt))
            for kk in range(nextk, k_hi + 1):
                sigma = (kk * dt - t0) / h
                col = kk - k0
                for m in range(n):
                    v = coef[nd, m]
                    for j in range(nd - 1, -1, -1):
                        v = v * sigma + coef[j, m]
                    buf[r, col, m] = v
            if k_hi + 1 > nextk:
                nextk = k_hi + 1
            # divergence and failure checks on the accepted state
            bad = False
            worst = 0
            wval = -1.0
            for m in range(n):
                v = abs(y1[m])
                if not math.isfinite(v) or v > div[m]:
                    bad = True
                z = v / div[m] if math.isfinite(v) else np.inf
                if z > wval:   # the first largest, as np.argmax
                    worst = m
                    wval = z
            if bad:
                status = 1
                TSTOP[r] = t1
                WHY[r] = WHY_DIVERGED
                WVAL[r, 0] = worst
                WVAL[r, 1] = abs(y1[worst])
                WVAL[r, 2] = t1
            if steps >= max_steps:
                status = 2
                TSTOP[r] = t
                WHY[r] = WHY_STEP_LIMIT
                WVAL[r, 0] = t
        T[r] = t
        H[r] = hr
        for m in range(n):
            Y[r, m] = y[m]
            K1[r, m] = Ks[0, m]
        FRESH[r] = fresh
        BP[r] = bp
        NEXTK[r] = nextk
        STEPS[r] = steps
        REJ[r] = rej
        STATUS[r] = status
        return pause

    return advance_row


# ---------------------------------------------------------------------------------------------
# all rows


def _advance_all(row, rhs, delays, div, bps, theta, tv, ts, ids, hsel,
                 T, H, Y, K1, FRESH, BP, NEXTK, STATUS, TSTOP, STEPS, REJ, WHY, WVAL,
                 ht0, hh, hcoef, count, buf, fpar, ipar, s, nd):
    """Every running row (status 0, t < t_chunk) in parallel, each by ``row`` (the compiled
    advance_row of :func:`build_kernel`, a function pointer like the rhs: the parallel driver
    is compiled once per machine, the specialised row once per tableau and shape); returns how
    many rows paused for a larger record buffer. Rows are dealt round-robin to blocks; a
    block's scratch is allocated once."""
    R = T.shape[0]
    n = Y.shape[1]
    K = delays.shape[0]
    nblk = ipar[I_BLOCKS]
    if nblk > R:
        nblk = R
    if nblk < 1:
        nblk = 1
    need = np.zeros(nblk, dtype=np.int64)
    t_chunk = fpar[F_TCHUNK]
    for blk in numba.prange(nblk):
        Ks = np.empty((s, n))
        y = np.empty(n)
        yi = np.empty(n)
        y1 = np.empty(n)
        coef = np.empty((nd + 1, n))
        xd = np.zeros((K, n))   # only the history components are written
        kout = np.empty(n)
        hints = np.empty(K, dtype=np.int64)
        for r in range(blk, R, nblk):
            if STATUS[r] != 0 or not (T[r] < t_chunk):
                continue
            need[blk] += row(rhs, r, delays, div, bps, theta, tv, ts, ids, hsel, T, H, Y,
                             K1, FRESH, BP, NEXTK, STATUS, TSTOP, STEPS, REJ, WHY, WVAL, ht0,
                             hh, hcoef, count, buf, fpar, ipar, Ks, y, yi, y1, coef, xd, kout,
                             hints)
    return need.sum()


_KERNELS: dict = {}


def rhs_type():
    """The first-class function type of a generated rhs(x (n,), xd (K, n), out (n,))."""
    sig = _nbt.void(_nbt.float64[::1], _nbt.float64[:, ::1], _nbt.float64[::1])
    return _nbt.FunctionType(sig)


#: n = 0 in a kernel spec: the stepper that reads the shape at run time (build_kernel)
ANY_SIZE = 0

#: systems up to this many states get a stepper specialised to their shape (loops unrolled:
#: faster per step, but compile time grows with n); larger ones share the generic stepper.
#: The environment variable ROA_SPECIALISE_UP_TO overrides it (benchmarks).
SPECIALISE_UP_TO = 2


def specialised(n: int) -> bool:
    """Whether a system of n states gets a stepper compiled for its shape."""
    limit = os.environ.get("ROA_SPECIALISE_UP_TO")
    return int(n) <= (SPECIALISE_UP_TO if limit is None else int(limit))


class KernelSpec(NamedTuple):
    """What a compiled stepper is specialised to (the arguments of :func:`build_kernel`),
    hashable: the tableau's name and coefficients (flattened), the recorded states, n and K
    (for the generic stepper: (), :data:`ANY_SIZE`, 0)."""

    method: str
    stages: int
    degree: int          # columns of the dense-output matrix
    c: tuple
    A: tuple
    b: tuple
    e: tuple
    dense: tuple
    hidx: tuple
    n: int
    K: int
    adaptive: bool
    fsal: bool

    @property
    def shape(self) -> str:
        return f"n = {self.n}, {self.K} delays" if self.n != ANY_SIZE else "any shape"

    def build(self):
        """The Python source of this spec's stepper (:func:`build_kernel`)."""
        s, d = self.stages, self.degree
        return build_kernel(np.array(self.c), np.array(self.A).reshape(s, s),
                            np.array(self.b), np.array(self.e),
                            np.array(self.dense).reshape(s, d),
                            np.array(self.hidx, dtype=np.int64), self.n, self.K,
                            self.adaptive, self.fsal)


def kernel_spec(tab, hidx, n: int, K: int, generic: bool | None = None) -> KernelSpec:
    """The spec of tableau ``tab`` for a system of n states, K delays and recorded states
    hidx; ``generic`` (default: n above :data:`SPECIALISE_UP_TO`): the stepper for any
    shape."""
    if generic is None:
        generic = not specialised(n)
    if generic:
        hidx, n, K = (), ANY_SIZE, 0
    e = tab.e if tab.e is not None else np.zeros(tab.stages)
    as_tuple = lambda a: tuple(np.asarray(a, dtype=float).ravel().tolist())
    return KernelSpec(tab.name, tab.stages, tab.dense.shape[1], as_tuple(tab.c),
                      as_tuple(tab.A), as_tuple(tab.b), as_tuple(e), as_tuple(tab.dense),
                      tuple(int(i) for i in hidx), int(n), int(K), bool(tab.adaptive),
                      bool(tab.fsal))


def _scratch_types():
    """Types of a block's scratch arrays (Ks, y, yi, y1, coef, xd, kout, hints)."""
    v, m = _nbt.float64[::1], _nbt.float64[:, ::1]
    return (m, v, v, v, m, m, v, _nbt.int64[::1])


def _compiled(py, sig, parallel: bool, pipeline_class=None):
    """njit(sig) with the disk cache (falls back to a per-process compile where there is no
    writable cache location); returns (dispatcher, seconds, cache_hit). ``pipeline_class``:
    numba's compiler class (roa_cli.dde.numba_compat.wide_vectors for lane loops), default numba's."""
    t0 = time.perf_counter()
    kw = {} if pipeline_class is None else {"pipeline_class": pipeline_class}
    with warnings.catch_warnings():   # "first-class function type is experimental"
        warnings.simplefilter("ignore", numba.NumbaExperimentalFeatureWarning)
        try:
            disp = numba.njit(sig, parallel=parallel, cache=True, error_model="numpy",
                              **kw)(py)
        except RuntimeError:
            disp = numba.njit(sig, parallel=parallel, error_model="numpy", **kw)(py)
    stats = getattr(disp, "stats", None)
    hit = bool(stats is not None and sum(stats.cache_hits.values()))
    return disp, time.perf_counter() - t0, hit


def prepare_kernel(spec: KernelSpec, args: tuple):
    """The kernel of ``spec`` (:func:`kernel_spec`) for the types of ``args`` (rhs, delays,
    div, bps, theta, ..., fpar, ipar: the arguments of ``advance_row`` up to ipar): a callable
    taking ``args``. Two compiled parts, both in numba's disk cache: the row stepper of
    :func:`build_kernel`, specialised to the spec (keyed by its closure constants; 6 to 10 s
    per tableau and shape the first time on this machine), and the parallel driver
    :func:`_advance_all`, which takes the row stepper and the rhs as function pointers and so
    is compiled once per machine. Each compilation or cache load is timed in COMPILE_LOG.
    Under NUMBA_DISABLE_JIT=1 the Python source itself runs (debugging)."""
    s, d = spec.stages, spec.degree
    if numba.config.DISABLE_JIT:
        row = spec.build()
        return lambda *a: _advance_all(row, *a, s, d)
    types = tuple(numba.typeof(a) for a in args[1:])
    key = (spec, types)
    hit = _KERNELS.get(key)
    if hit is not None:
        return hit
    row_sig = _nbt.int64(rhs_type(), _nbt.int64, *types, *_scratch_types())
    row, seconds, cached = _compiled(spec.build(), row_sig, parallel=False)
    _log_compile("row stepper", spec, seconds, cached)
    dkey = ("driver", types)
    driver = _KERNELS.get(dkey)
    if driver is None:
        drv_sig = _nbt.int64(_nbt.FunctionType(row_sig), rhs_type(), *types,
                             _nbt.int64, _nbt.int64)
        disp, seconds, cached = _compiled(_advance_all, drv_sig, parallel=True)
        _log_compile("parallel driver", spec, seconds, cached)
        driver = _KERNELS[dkey] = disp

    row_ptr = function_pointer(row, row_sig)
    rhs_sig = rhs_type().signature
    last = [None, None]   # the last rhs and its pointer (hashing signatures costs ~50 us)

    def kernel(rhs, *a):
        if rhs is not last[0]:
            last[0], last[1] = rhs, function_pointer(rhs, rhs_sig)
        return driver(row_ptr, last[1], *a, s, d)
    _KERNELS[key] = kernel
    return kernel


def _log_compile(part: str, spec: KernelSpec, seconds: float, hit: bool) -> None:
    COMPILE_LOG.append({"part": part, "seconds": seconds, "cache_hit": hit,
                        "method": spec.method, "n": spec.n, "delays": spec.K})
    log.info("numba %s (%s, %s) ready in %.2f s (%s)", part, spec.method, spec.shape, seconds,
             "loaded from the disk cache" if hit else "compiled")


# ---------------------------------------------------------------------------------------------
# the driver's view


def _c(a, dtype):
    return np.ascontiguousarray(a, dtype=dtype)


class NumbaAdvance:
    """A drop-in for ``solve._advance`` (same call signature) backed by the numba kernel.

    ``bps`` may be shared (Q,) or per row (B, Q), +inf padded (``row_breakpoints``): each
    row lands on its own breakpoints only.

    Built once per ``integrate`` call: it holds the compiled rhs (``system.numba_rhs()``), the
    initial-function table as contiguous arrays and the tableau's coefficient arrays.
    """

    def __init__(self, system, table, tab):
        if not HAVE_NUMBA:
            raise ImportError("numba is not installed")
        self.rhs = system.numba_rhs()
        self.threads = numba.get_num_threads()
        hist = tuple(getattr(system, "history_states", ()) or range(system.n))
        #: states read with a delay (System.history_states): only these are recorded
        self.hidx = np.array(sorted(hist), dtype=np.int64)
        self.theta = _c(table.theta, np.float64)
        self.tv = _c(table.values, np.float64)
        self.ts = _c(table.slopes, np.float64)
        self.tab = tab
        self.calls = 0
        self._kernel = None

    #: the kernel takes per-row breakpoints (B, Q), see solve.row_breakpoints
    row_breakpoints = True

    def make_history(self, rows: int, n: int, degree: int, records: int | None = None,
                     **_batch) -> "KernelHistory":
        """The step records the kernel writes (indexed by trajectory, see KernelHistory).
        ``records``: how many records a row needs to cover tau_max, where known (fixed step):
        the buffer is sized once for it (the kernel compacts at full and pauses above 3/4),
        instead of growing by doubling copies of every row's records."""
        capacity = 128
        if records is not None:
            capacity = max(capacity, (4 * (int(records) + 2)) // 3 + 8)
        return KernelHistory(rows, n, degree, stored=self.hidx.size, capacity=capacity)

    def __call__(self, tab, ctrl, rhs, delays, delayed, hist, b, buf, k0, t_chunk, dt, bps,
                 cap, div, tau_max, options, reasons):
        R = b.t.shape[0]
        if R == 0:
            return
        self._contiguous(b, hist, buf)
        fpar, ipar = self._parameters(ctrl, cap, tau_max, t_chunk, dt, options, k0)
        why = np.zeros(R, dtype=np.int64)
        wval = np.zeros((R, 3))
        delays_a = np.array(delays, dtype=np.float64)
        div_a = _c(div, np.float64)
        bps_a = _c(np.atleast_2d(bps), np.float64)   # (B, Q) per row, or (1, Q) shared
        while True:
            args = (self.rhs, delays_a, div_a, bps_a, self.theta, self.tv, self.ts, b.ids,
                    self.hidx, b.t,
                    b.h, b.y, b.k1, b.fresh, b.bp, b.next_k, b.status, b.t_stop, b.steps,
                    b.rejected, why, wval, hist.t0, hist.h, hist.coef, hist.count, buf, fpar,
                    ipar)
            if self._kernel is None:
                spec = kernel_spec(self.tab, self.hidx, b.y.shape[1], delays_a.size)
                self._kernel = prepare_kernel(spec, args)
            # blocks are handed out one at a time: a thread that the OS deschedules on a
            # shared machine does not hold back a fixed half of the rows
            with numba.parallel_chunksize(1):
                paused = int(self._kernel(*args))
            self.calls += 1
            if paused == 0:
                break
            check_growth(hist.t0.shape[0], 2 * hist.capacity, *hist.coef.shape[2:], tau_max)
            grow_history(hist)
        self._reasons(why, wval, div, options, b, reasons)

    @staticmethod
    def _contiguous_batch(b, buf) -> None:
        """Give the kernel batch arrays of exactly its compiled types (C-contiguous, fixed
        dtypes), and check the sample buffer."""
        for name, dtype in (("ids", np.int64), ("t", np.float64), ("h", np.float64),
                            ("y", np.float64), ("k1", np.float64), ("fresh", np.bool_),
                            ("bp", np.int64), ("next_k", np.int64), ("status", np.int8),
                            ("t_stop", np.float64), ("steps", np.int64),
                            ("rejected", np.int64)):
            arr = getattr(b, name)
            if arr.dtype != dtype or not arr.flags.c_contiguous:
                setattr(b, name, _c(arr, dtype))
        if not buf.flags.c_contiguous or buf.dtype != np.float64:
            raise ValueError("the sample buffer must be a C-contiguous float64 array")

    @classmethod
    def _contiguous(cls, b, hist, buf) -> None:
        """The batch arrays, and the step records (KernelHistory), as the kernel takes them."""
        cls._contiguous_batch(b, buf)
        for name in ("t0", "h", "coef"):
            arr = getattr(hist, name)
            if not arr.flags.c_contiguous:
                setattr(hist, name, _c(arr, np.float64))
        hist.count = _c(hist.count, np.int64)

    def _parameters(self, ctrl, cap, tau_max, t_chunk, dt, options, k0):
        """The kernel's float and integer parameters (FPAR, IPAR)."""
        fpar = np.array([ctrl.rtol, ctrl.atol, ctrl.safety, ctrl.min_factor, ctrl.max_factor,
                         -1.0 / (ctrl.q + 1), cap, tau_max, t_chunk, dt, options.h_fixed])
        ipar = np.array([k0, options.max_steps, BLOCKS_PER_THREAD * self.threads],
                        dtype=np.int64)
        return fpar, ipar

    @staticmethod
    def _reasons(why, wval, div, options, b, reasons) -> None:
        """The reason codes the kernel wrote, as the numpy path's strings."""
        from roa_cli.dde import reasons as why_text

        names = getattr(b, "state_names", ())
        for r in np.flatnonzero(why):
            code = why[r]
            if code == WHY_UNDERFLOW:
                reasons.append(why_text.underflow(wval[r, 0], wval[r, 1]))
            elif code == WHY_NONFINITE:
                reasons.append(why_text.non_finite(names, int(wval[r, 2]), wval[r, 1],
                                                   wval[r, 0]))
            elif code == WHY_DIVERGED:
                reasons.append(why_text.diverged(names, int(wval[r, 0]), wval[r, 1],
                                                 div, wval[r, 2]))
            else:
                reasons.append(why_text.step_limit(options.max_steps, wval[r, 0]))
            b.reason_idx[r] = len(reasons) - 1


class KernelHistory(StepHistory):
    """Step records of the numba backend: one row per trajectory of the *original* batch
    (the kernel indexes them by ``b.ids``), so rows need no compaction when others are
    decided (``keep`` is free); records still drop out after tau_max. Only the ``stored``
    components (the states read with a delay) are kept: coef is (B, M, d, stored), while
    ``n`` stays the system's dimension (the driver's delayed_values at t = 0 uses it)."""

    def __init__(self, rows: int, n: int, degree: int, stored: int | None = None,
                 capacity: int = 64):
        super().__init__(rows, n if stored is None else stored, degree, capacity)
        self.n = n

    def keep(self, index: np.ndarray) -> None:
        pass


def grow_history(hist) -> None:
    """Double the record capacity of a StepHistory (unused slots: t0 = inf, h = 1)."""
    R, M = hist.t0.shape
    t0 = np.full((R, 2 * M), np.inf)
    h = np.ones((R, 2 * M))
    coef = np.zeros((R, 2 * M) + hist.coef.shape[2:])
    t0[:, :M] = hist.t0
    h[:, :M] = hist.h
    coef[:, :M] = hist.coef
    hist.t0, hist.h, hist.coef = t0, h, coef
