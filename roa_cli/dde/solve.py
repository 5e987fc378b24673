"""Integrate a batch of initial functions to their verdicts (sec:SimApproach, eq:hat_D_X_numerical).

The driver owns time: it asks the controller for step sizes, the stepper for attempts, keeps
each trajectory's dense past, samples it on the output grid t_k = k * output_step, computes
r(t_k) = ||x_{t_k}||_X with the study's norm, and decides:

- ``converged`` at the first t_k with r(t_k) < converged_below (the whole last delay-width
  segment is small, not just x(t));
- ``diverged`` as soon as an accepted step has |x_i| > diverged_above[i] or a non-finite value,
  or when no step size gives a finite value (the rhs is not defined there);
- ``failed`` on a step-size underflow with finite stages or the step limit (with the reason),
  never 'converged';
- ``escaped`` where the initial function or a sample leaves ``system.domain``;
- at t_end: ``escaped`` if r(t_end) >= escaped_above, else ``undecided`` (a trajectory that
  shadows an unstable orbit is not evidence of non-convergence).

The system is in deviation coordinates (roa_cli.equilibrium): x here is x - x_e.

Decided trajectories leave the batch at once. Time advances in chunks of output samples; after
each chunk the samples and r of every row are handed to a sink (the HDF5 writer) and then
forgotten, so memory does not grow with t_end. A trajectory's numbers depend only on its own
initial function: rows never share step sizes, and nothing in a row's arithmetic depends on
the batch size (test: tests/dde/test_solve.py::test_batch_invariance).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from roa_cli.dde import reasons as why_text, settled
from roa_cli.dde.controller import Controller, propagated_breakpoints
from roa_cli.dde.history import StepHistory, delayed_values
from roa_cli.dde.initial import HistoryTable
from roa_cli.dde.stepper import delayed_stack, rk_attempt
from roa_cli.dde.tableau import TABLEAUS
from roa_cli.errors import IntegrationError, InputError
from roa_cli.jit import jitted

VERDICTS = ("converged", "diverged", "escaped", "undecided", "failed")
#: verdicts that make a trajectory non-convergent for the bounds (sec:SimApproach)
NON_CONVERGENT = ("diverged", "escaped")


@dataclass(frozen=True)
class SolveOptions:
    """Solver settings (the study's ``solver:`` section, docs/study-format.md)."""

    method: str = "rk45"
    rtol: float = 1e-6
    atol: float = 1e-8
    t_end: float = 2000.0
    converged_below: float = 1e-3
    diverged_above: tuple[float, ...] = (1e3,)
    escaped_above: float = 2.0
    output_step: float = 0.05
    h_fixed: float = 0.05
    h_max: float | None = None
    chunk_time: float = 20.0       # time between verdict checks and sink deliveries
    max_batch: int = 4096          # rows integrated together (larger tables go in slices)
    max_steps: int = 50_000_000

    @classmethod
    def from_spec(cls, spec, **overrides) -> "SolveOptions":
        fields = {k: getattr(spec, k) for k in ("method", "rtol", "atol", "t_end",
                                                  "converged_below", "diverged_above",
                                                  "escaped_above", "output_step", "h_fixed",
                                                  "h_max") if hasattr(spec, k)}
        fields.update(overrides)
        return cls(**fields)

    def samples(self) -> int:
        """Number of output samples, t_0 = 0 .. t_end."""
        n = self.t_end / self.output_step
        if abs(n - round(n)) > 1e-9 * max(1.0, n):
            raise InputError(f"t_end = {self.t_end} is not a multiple of output_step = "
                             f"{self.output_step}", key="solver.t_end")
        return int(round(n)) + 1


@dataclass
class Trajectory:
    """One simulated trajectory: samples on the output grid up to its decision."""

    id: int
    t: np.ndarray            # (N,)
    x: np.ndarray            # (N, n)
    r: np.ndarray            # (N,) ||x_t||_X
    verdict: str
    t_decided: float
    reason: str
    steps: int
    rejected: int

    @property
    def converged(self) -> bool:
        return self.verdict == "converged"


class Sink(Protocol):
    """Receives results as they come (roa_cli.store writes them to HDF5)."""

    def chunk(self, ids: np.ndarray, k0: int, counts: np.ndarray, x: np.ndarray,
              r: np.ndarray) -> None:
        """Samples k0 .. k0 + counts[i] - 1 of trajectories ``ids``: the first counts[i]
        columns of x (R, L', n) and r (R, L), L' >= L (x may be the engine's whole sample
        buffer, wider than the chunk: read only up to counts[i])."""

    def verdicts(self, ids: np.ndarray, verdicts: list[str], t_decided: np.ndarray,
                 reasons: list[str], steps: np.ndarray, rejected: np.ndarray) -> None:
        """Final verdicts of trajectories ``ids``."""


class Collector:
    """A sink that keeps everything in memory and builds :class:`Trajectory` objects."""

    def __init__(self, n: int, dt: float):
        self.n = n
        self.dt = dt
        self.parts: dict[int, list[tuple[int, np.ndarray, np.ndarray]]] = {}
        self.done: dict[int, tuple] = {}

    def chunk(self, ids, k0, counts, x, r):
        for i, tid in enumerate(ids):
            c = int(counts[i])
            if c > 0:
                self.parts.setdefault(int(tid), []).append((k0, x[i, :c].copy(), r[i, :c].copy()))

    def verdicts(self, ids, verdicts, t_decided, reasons, steps, rejected):
        for i, tid in enumerate(ids):
            self.done[int(tid)] = (verdicts[i], float(t_decided[i]), reasons[i], int(steps[i]),
                                   int(rejected[i]))

    def trajectories(self) -> list[Trajectory]:
        out = []
        for tid in sorted(self.done):
            parts = self.parts.get(tid, [])
            x = np.concatenate([p[1] for p in parts]) if parts else np.zeros((0, self.n))
            r = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0)
            k0 = parts[0][0] if parts else 0
            t = (k0 + np.arange(x.shape[0])) * self.dt
            v, td, reason, steps, rej = self.done[tid]
            out.append(Trajectory(tid, t, x, r, v, td, reason, steps, rej))
        return out


class _SlidingWindow:
    """The engine's view of a roa_cli.norms.Norm: r(t_k) chunk by chunk, rows dropped as decided."""

    def __init__(self, norm, table: HistoryTable, dt: float):
        self.state = norm.sliding_state(norm.initial_window(table, dt))

    def push(self, samples: np.ndarray, valid: np.ndarray) -> np.ndarray:
        return self.state.push(samples)

    def keep(self, index: np.ndarray) -> None:
        self.state = self.state.rows(index)


def first_below(r: np.ndarray, valid: np.ndarray, delta: float) -> np.ndarray:
    """(R,) the first sample k < valid[i] of each row with r(t_k) < delta (the convergence
    test), -1 where there is none: numpy, for chunk_verdicts without numba (its compiled
    pass does the same test row by row)."""
    below = (r < delta) & (np.arange(r.shape[1])[None, :] < valid[:, None])
    return np.where(below.any(axis=1), below.argmax(axis=1), -1)


#: ChunkVerdicts.code: 0 still running, else 1 + the index of the verdict in VERDICTS
RUNNING = 0
_CONVERGED, _DIVERGED, _ESCAPED, _UNDECIDED, _FAILED = (1 + VERDICTS.index(v) for v in (
    "converged", "diverged", "escaped", "undecided", "failed"))


@dataclass
class ChunkVerdicts:
    """What one chunk decided, row by row (the driver's rules, see the module docstring).

    code:    RUNNING, or 1 + index into VERDICTS
    t_dec:   time of the verdict (nan while running)
    counts:  samples to keep (up to the first converged one)
    r_end:   r(t_end) of the rows decided at t_end (nan elsewhere)
    """

    code: np.ndarray
    t_dec: np.ndarray
    counts: np.ndarray
    r_end: np.ndarray


def _chunk_verdicts_loop(r, valid, status, t_stop, k0, delta, dt, last, escaped_above, t_end,
                         code, t_dec, counts, r_end):
    """chunk_verdicts in one pass over the rows."""
    m = r.shape[1]
    for i in range(r.shape[0]):
        v = valid[i]
        counts[i] = v
        t_dec[i] = np.nan
        r_end[i] = np.nan
        c = RUNNING
        first = -1
        for k in range(min(v, m)):
            if r[i, k] < delta:
                first = k
                break
        if first >= 0:
            c = _CONVERGED
            t_dec[i] = (k0 + first) * dt
            counts[i] = first + 1
        elif status[i] == 1:
            c = _DIVERGED
            t_dec[i] = t_stop[i]
        elif status[i] == 2:
            c = _FAILED
            t_dec[i] = t_stop[i]
        elif status[i] == 3:
            c = _ESCAPED
            t_dec[i] = t_stop[i]
        elif last:
            re = r[i, max(v - 1, 0)]
            r_end[i] = re
            c = _ESCAPED if re >= escaped_above else _UNDECIDED
            t_dec[i] = t_end
        code[i] = c


def chunk_verdicts(r: np.ndarray, valid: np.ndarray, status: np.ndarray, t_stop: np.ndarray,
                   k0: int, delta: float, dt: float, last: bool, escaped_above: float,
                   t_end: float) -> ChunkVerdicts:
    """The verdicts of a chunk from r (R, width), the samples present per row (``valid``: the
    kernel stops a diverged row early) and the kernel's per-row state: converged at
    the first sample with r < delta (before the kernel's own diverged / failed, which it
    gives at its step), and at the last chunk (``last``) escaped / undecided by r(t_end).
    Compiled where numba is installed (one pass instead of a dozen numpy ones per chunk, which
    for the small batches of a star scan cost more than the test itself), else numpy; the
    same numbers either way (tests/dde/test_solve.py)."""
    R = r.shape[0]
    out = ChunkVerdicts(np.empty(R, dtype=np.int8), np.empty(R), np.empty(R, dtype=np.int64),
                        np.empty(R))
    fn = jitted(_chunk_verdicts_loop)
    if fn is not None and r.dtype == np.float64:
        fn(r, np.ascontiguousarray(valid, dtype=np.int64), np.ascontiguousarray(status),
           np.ascontiguousarray(t_stop, dtype=np.float64), int(k0), float(delta), float(dt),
           bool(last), float(escaped_above), float(t_end), out.code, out.t_dec, out.counts,
           out.r_end)
        return out
    valid = np.asarray(valid, dtype=np.int64)
    first = first_below(r, valid, delta)
    conv = first >= 0
    code = np.zeros(R, dtype=np.int8)
    t_dec = np.full(R, np.nan)
    counts = valid.copy()
    code[conv] = _CONVERGED
    t_dec[conv] = (k0 + first[conv]) * dt
    counts[conv] = first[conv] + 1
    for s, c in ((1, _DIVERGED), (2, _FAILED), (3, _ESCAPED)):
        m = (~conv) & (status == s)
        code[m] = c
        t_dec[m] = t_stop[m]
    r_end = np.full(R, np.nan)
    if last:
        rest = code == RUNNING
        r_end[rest] = r[np.arange(R), np.maximum(valid - 1, 0)][rest]
        esc = rest & (r_end >= escaped_above)
        code[esc] = _ESCAPED
        code[rest & ~esc] = _UNDECIDED
        t_dec[rest] = t_end
    return ChunkVerdicts(code, t_dec, counts, r_end)


def _shift(system) -> np.ndarray:
    shift = getattr(system, "shift", None)
    return np.zeros(system.n) if shift is None else np.asarray(shift, dtype=float)


def domain_bounds(system):
    """(lo, hi) (n,) of ``system.domain`` in the system's (deviation) coordinates, or None."""
    dom = getattr(getattr(system, "spec", None), "domain", None)
    if dom is None:
        return None
    bounds = np.asarray(dom, dtype=float)
    shift = _shift(system)
    return bounds[:, 0] - shift, bounds[:, 1] - shift


def outside_initial(table: HistoryTable, lo: np.ndarray, hi: np.ndarray):
    """(row, state, value) of the first node value of each row's initial function outside
    [lo, hi] (the table's nodes: the Hermite pieces between them are not searched)."""
    v = table.values
    out = (v < lo) | (v > hi)
    for row in np.flatnonzero(out.any(axis=(1, 2))):
        jn, js = np.argwhere(out[row])[0]
        yield int(row), int(js), float(v[row, jn, js])


def _domain_exits(cv: "ChunkVerdicts", samples, valid, k0, dt, domain, system, names) -> dict:
    """Rows whose samples leave the domain before their verdict: made 'escaped' at the first
    such sample (in place in ``cv``); returns row -> reason."""
    lo, hi = domain
    width = samples.shape[1]
    present = np.arange(width)[None, :] < valid[:, None]
    out = ((samples < lo) | (samples > hi)).any(axis=2) & present
    rows = np.flatnonzero(out.any(axis=1))
    reasons = {}
    shift = _shift(system)
    for i in rows.tolist():
        k = int(np.argmax(out[i]))
        decided_at = cv.counts[i] - 1 if cv.code[i] == _CONVERGED else width
        if cv.code[i] not in (RUNNING, _CONVERGED, _DIVERGED, _FAILED) or k > decided_at:
            continue
        j = int(np.argmax((samples[i, k] < lo) | (samples[i, k] > hi)))
        cv.code[i] = _ESCAPED
        cv.t_dec[i] = (k0 + k) * dt
        cv.counts[i] = k + 1
        reasons[i] = why_text.outside_domain(names, j, samples[i, k, j] + shift[j],
                                             lo[j] + shift[j], hi[j] + shift[j], cv.t_dec[i])
    return reasons


def row_breakpoints(table: HistoryTable, delays: tuple[float, ...], t_end: float) -> np.ndarray:
    """(B, Q) each row's breakpoints in (0, t_end] (t_end last), +inf padded: a row lands only
    on its own (propagated from its own breaks), never on a batch-mate's."""
    rows = table.breaks_of_rows()
    cache: dict[bytes, np.ndarray] = {}
    per = []
    for b in rows:
        key = np.asarray(b, dtype=float).tobytes()
        if key not in cache:
            cache[key] = propagated_breakpoints(b, delays, t_end)
        per.append(cache[key])
    width = max(p.size for p in per)
    out = np.full((len(per), width), np.inf)
    for i, p in enumerate(per):
        out[i, :p.size] = p
    return out


def norm_window(norm, table: HistoryTable, dt: float):
    """A window object (push/keep) for a norm; objects with their own ``window`` are used as is."""
    if hasattr(norm, "window"):
        return norm.window(table)
    return _SlidingWindow(norm, table, dt)


class _Batch:
    """The active rows' state arrays; ``keep`` compacts them as rows are decided."""

    names = ("ids", "t", "h", "y", "k1", "fresh", "bp", "next_k", "status", "t_stop", "steps",
             "rejected", "reason_idx")

    def keep(self, index):
        for name in self.names:
            setattr(self, name, getattr(self, name)[index])


def integrate(system, table: HistoryTable, options: SolveOptions, norm,
              sink: Sink | None = None, ids: np.ndarray | None = None,
              progress=None, backend: str | None = None) -> list[Trajectory] | None:
    """Integrate every initial function of ``table`` under ``system`` to its verdict.

    ``norm`` is a roa_cli.norms.Norm (r(t) by its sliding window; or any object whose
    ``window(table)`` has ``push(samples, valid) -> r`` and ``keep(index)``). ``ids`` name the trajectories for the sink (default
    0..B-1). Without a sink the trajectories are returned; with one, None. ``progress``, if
    given, is called as progress(decided_count, active_count, t_chunk_end). ``backend``:
    "numba" | "numpy" | None (numba where available, see :func:`select_advance`).
    """
    rows = _rows_that_fit(system, options)
    if table.batch > rows >= 1:
        return _integrate_in_slices(system, table, replace(options, max_batch=rows), norm, sink,
                                    ids, progress, backend)
    tab = TABLEAUS.get(options.method)
    if tab is None:
        raise InputError(f"unknown method '{options.method}' (known: {', '.join(TABLEAUS)})",
                         key="solver.method")
    delays = tuple(float(d) for d in system.delays)
    if not delays:
        raise IntegrationError("the system has no delayed term; roa integrates DDEs")
    if min(delays) <= 0 or not all(math.isfinite(d) for d in delays):
        raise IntegrationError(f"every delay must be positive and finite for a simulation, got "
                               f"{delays}")
    tau_min, tau_max = min(delays), max(delays)
    if table.tau_max < tau_max * (1 - 1e-12):
        raise IntegrationError(f"initial functions cover [-{table.tau_max}, 0] but the largest "
                               f"delay is {tau_max}")
    n = system.n
    B = table.batch
    dt = options.output_step
    n_samples = options.samples()
    k_end = n_samples - 1
    div = np.broadcast_to(np.asarray(options.diverged_above, dtype=float), (n,)).copy()
    delta = options.converged_below
    ctrl = Controller(options.rtol, options.atol, tab.error_order)
    cap = tau_min if options.h_max is None else min(tau_min, options.h_max)
    bps = row_breakpoints(table, delays, options.t_end)
    ids_out = np.arange(B) if ids is None else np.asarray(ids)
    collector = None
    if sink is None:
        collector = sink = Collector(n, dt)
    sink = settled.watch(sink, system, norm, k_end=k_end, dt=dt, delta=options.converged_below,
                         shift=_shift(system))
    window = norm_window(norm, table, dt)
    rhs = system.rhs
    advance = select_advance(backend, system, table, tab, bps)
    if advance is not _advance and not getattr(advance, "row_breakpoints", False):
        if np.all(bps == bps[:1]):
            bps = bps[0]
        else:      # this kernel shares breakpoints across rows: keep rows independent instead
            logging.getLogger(__name__).info("rows with different breakpoints: numpy backend")
            advance = _advance
            bps = bps
    reasons: list[str] = [""]

    b = _Batch()
    b.state_names = tuple(getattr(system, "states", ()))
    b.ids = np.arange(B)
    b.t = np.zeros(B)
    b.y = table.initial_state().astype(float).copy()
    b.status = np.zeros(B, dtype=np.int8)   # 0 running, 1 diverged, 2 failed, 3 escaped (domain)
    b.t_stop = np.full(B, np.nan)
    b.reason_idx = np.zeros(B, dtype=np.int64)
    b.steps = np.zeros(B, dtype=np.int64)
    b.rejected = np.zeros(B, dtype=np.int64)
    b.bp = np.zeros(B, dtype=np.int64)          # next breakpoint (all are > 0)
    b.next_k = np.ones(B, dtype=np.int64)
    # the step records; a compiled backend may bring its own layout (see select_advance)
    if hasattr(advance, "make_history"):
        h0 = min(options.h_fixed, cap)
        records = None if tab.adaptive else int(math.ceil(tau_max / h0))
        hist = advance.make_history(B, n, tab.dense.shape[1], records=records, bps=bps, h=h0,
                                    tau_max=tau_max, cap=cap)
    else:
        hist = StepHistory(B, n, tab.dense.shape[1])

    def delayed(rows, s, from_left):
        return delayed_values(hist, table, b.ids, rows, s, from_left)

    all_rows = np.arange(B)
    with np.errstate(all="ignore"):
        b.k1 = rhs(b.y, delayed_stack(delayed, all_rows, b.t, delays, from_left=False))
        b.fresh = np.ones(B, dtype=bool)
        if tab.adaptive:
            def rhs_at(h0):
                y1 = b.y + h0[:, None] * b.k1
                return rhs(y1, delayed_stack(delayed, all_rows, h0, delays, from_left=False))
            b.h = ctrl.initial_step(b.y, b.k1, rhs_at, np.full(B, cap))
        else:
            b.h = np.full(B, min(options.h_fixed, cap))
    # an initial state that is already beyond the thresholds diverges at t = 0
    bad0 = ~np.all(np.isfinite(b.y), axis=1) | np.any(np.abs(b.y) > div, axis=1)
    if np.any(bad0):
        b.status[bad0] = 1
        b.t_stop[bad0] = 0.0
        reasons.append("initial state beyond diverged_above")
        b.reason_idx[bad0] = len(reasons) - 1
    domain = domain_bounds(system)
    if domain is not None:     # an initial function outside the domain escapes at t = 0
        shift = _shift(system)
        for row, j, value in outside_initial(table, *domain):
            if b.status[row] == 0:
                b.status[row] = 3
                b.t_stop[row] = 0.0
                reasons.append(why_text.outside_domain(
                    b.state_names, j, value + shift[j], domain[0][j] + shift[j],
                    domain[1][j] + shift[j], 0.0, initial=True))
                b.reason_idx[row] = len(reasons) - 1

    L = max(1, int(round(options.chunk_time / dt)))
    extra = int(math.ceil(cap / dt)) + 3
    k0 = 0
    buf = np.full((B, L + extra, n), np.nan)
    buf[:, 0] = b.y
    decided_total = 0
    with np.errstate(all="ignore"):
        while b.ids.size:
            k_last = min(k0 + L - 1, k_end)
            t_chunk = k_last * dt if k_last < k_end else options.t_end
            advance(tab, ctrl, rhs, delays, delayed, hist, b, buf, k0, t_chunk, dt, bps,
                     cap, div, tau_max, options, reasons)
            # every running row now has samples up to k_last
            width = k_last - k0 + 1
            samples = buf[:, :width]
            valid = np.minimum(b.next_k - k0, width)          # samples present per row
            r = window.push(samples, valid)
            cv = chunk_verdicts(r, valid, b.status, b.t_stop, k0, delta, dt, k_last == k_end,
                                options.escaped_above, options.t_end)
            left = {} if domain is None else \
                _domain_exits(cv, samples, valid, k0, dt, domain, system, b.state_names)
            # the whole buffer (C-contiguous, so sinks copy a row's samples in one go); only
            # the first counts[i] columns of a row are this chunk's samples
            sink.chunk(ids_out[b.ids], k0, cv.counts, buf, r)
            done = np.flatnonzero(cv.code)
            if done.size:
                verdict = [VERDICTS[c - 1] for c in cv.code[done].tolist()]
                why = []
                for i, v in zip(done.tolist(), verdict):
                    if i in left:
                        why.append(left[i])
                    elif v == "converged":
                        why.append(f"r(t) < converged_below = {delta:g} at t = {cv.t_dec[i]:g}")
                    elif v in ("diverged", "failed") or b.status[i] == 3:
                        why.append(reasons[b.reason_idx[i]])
                    elif v == "escaped":
                        why.append(f"r(t_end) = {cv.r_end[i]:.4g} >= escaped_above = "
                                   f"{options.escaped_above:g}")
                    else:
                        why.append(f"converged_below <= r(t_end) = {cv.r_end[i]:.4g} < "
                                   f"escaped_above = {options.escaped_above:g}")
                sink.verdicts(ids_out[b.ids[done]], verdict, cv.t_dec[done], why,
                              b.steps[done], b.rejected[done])
                decided_total += int(done.size)
                keep = np.flatnonzero(cv.code == RUNNING)
                b.keep(keep)
                hist.keep(keep)
                window.keep(keep)
                buf = buf[keep]
            if progress is not None:
                progress(decided_total, int(b.ids.size), t_chunk)
            if not b.ids.size:
                break
            # carry samples beyond the chunk to the front of the buffer (in place: numpy
            # copies overlapping ranges correctly). The other columns keep this chunk's
            # samples: every running row writes each column up to the next chunk's end before
            # it is read, and a row that stops early is read only up to its own count (valid)
            hi = int(b.next_k.max()) - k0 if b.next_k.size else 0
            hi = min(max(hi, L), L + extra)
            if hi > L:
                buf[:, :hi - L] = buf[:, L:hi]
            k0 += L
    return collector.trajectories() if collector is not None else None


#: bytes the output-sample buffers of one batch may take (a chunk of samples per row, plus the
#: samples one step up to the smallest delay can add); larger batches go in slices
BUFFER_BYTES = 256_000_000


def _rows_that_fit(system, options: SolveOptions) -> int:
    """options.max_batch, or fewer rows when their sample buffers would exceed BUFFER_BYTES
    (a fine output_step): slicing changes no trajectory (batch invariance)."""
    positive = [float(d) for d in system.delays if float(d) > 0]
    cap = min(positive) if positive else 0.0
    if options.h_max is not None:
        cap = min(cap, options.h_max)
    samples = options.chunk_time / options.output_step + cap / options.output_step + 4
    per_row = samples * max(1, system.n) * 8.0
    return max(1, min(options.max_batch, int(BUFFER_BYTES // per_row)))


def _integrate_in_slices(system, table, options, norm, sink, ids, progress, backend):
    """integrate() over consecutive slices of ``options.max_batch`` rows: memory (step records,
    sample buffers, norm windows, a sink's open trajectories) is bounded by the slice, and each
    trajectory's numbers are those it has in any batch (batch invariance); only the order in
    which the sink hears of trajectories changes. Returned trajectories are sorted by id."""
    B = table.batch
    ids_all = np.arange(B) if ids is None else np.asarray(ids)
    out: list[Trajectory] = []
    for start in range(0, B, options.max_batch):
        stop = min(B, start + options.max_batch)
        rows = np.arange(start, stop)
        prog = None
        if progress is not None:
            def prog(decided, active, t, _done=start, _waiting=B - stop):
                progress(_done + decided, active + _waiting, t)
        part = integrate(system, table.rows(rows), options, norm, sink=sink, ids=ids_all[rows],
                         progress=prog, backend=backend)
        if part is not None:
            out.extend(part)
    if sink is not None:
        return None
    return sorted(out, key=lambda tr: tr.id)


BACKENDS = ("numba", "numpy")


_FALLBACK_WARNED: set = set()


def _warn_numpy_fallback(why: str) -> None:
    """Say once per process and reason, loudly, that the reference backend runs instead."""
    if why not in _FALLBACK_WARNED:
        _FALLBACK_WARNED.add(why)
        logging.getLogger(__name__).warning(
            "the compiled backend is not used (%s): integrating with the numpy reference "
            "backend, the same numbers many times slower", why)


def select_advance(backend: str | None, system, table: HistoryTable, tab, bps=None):
    """The inner loop for a backend: ``_advance`` (numpy, the reference) or the numba kernel
    (roa_cli.dde.kernel, same call signature; for fixed-step methods its lock-step form,
    roa_cli.dde.lockstep). None: numba when it is importable and the system has
    ``numba_rhs``, else numpy (a WARNING says why). ``bps``: the batch's breakpoints
    (row_breakpoints); the lock-step kernel needs them shared by every row."""
    if backend is not None and backend not in BACKENDS:
        raise InputError(f"unknown backend '{backend}' (known: {', '.join(BACKENDS)})",
                         key="solver.backend")
    if backend == "numpy":
        return _advance
    why = None
    try:
        from roa_cli.dde.kernel import HAVE_NUMBA, NumbaAdvance
    except ImportError as exc:
        HAVE_NUMBA, why = False, f"the compiled kernel cannot be imported ({exc})"
    if HAVE_NUMBA and not hasattr(system, "numba_rhs"):
        why = "the system has no compiled right-hand side"
    elif not HAVE_NUMBA and why is None:
        why = "numba is not installed"
    if why is not None:
        if backend == "numba":
            raise IntegrationError(f"the numba backend is not available: {why}")
        _warn_numpy_fallback(why)
        return _advance
    from roa_cli.dde.kernel import specialised

    if bps is not None and hasattr(system, "numba_rhs_tile") and specialised(system.n):
        # fixed step: rows in lock step share every scalar decision (roa_cli.dde.lockstep);
        # the tile is compiled for its shape, so larger systems take the generic row kernel
        from roa_cli.dde.lockstep import LockstepAdvance, lockstep_usable

        if lockstep_usable(tab, bps):
            return LockstepAdvance(system, table, tab)
    return NumbaAdvance(system, table, tab)


def _advance(tab, ctrl, rhs, delays, delayed, hist, b, buf, k0, t_chunk, dt, bps, cap, div,
             tau_max, options, reasons):
    """Step every running row until it has passed t_chunk (or is decided)."""
    eps = np.finfo(float).eps
    while True:
        run = np.flatnonzero((b.status == 0) & (b.t < t_chunk))
        if run.size == 0:
            return
        t = b.t[run]
        y = b.y[run]
        h = np.minimum(b.h[run], cap)
        # skip breakpoints already reached (a step can end on one without landing, and
        # near-duplicates like 0.3 and 0.30000000000000004 must not cost a zero step)
        Q = bps.shape[1]
        while True:
            idx = b.bp[run]
            bp_next = np.where(idx < Q, bps[b.ids[run], np.minimum(idx, Q - 1)], np.inf)
            passed = bp_next <= t + 1e-12 * np.maximum(1.0, t)
            if not np.any(passed):
                break
            b.bp[run[passed]] += 1
        land = (t + 1.1 * h >= bp_next) & (bp_next - t <= cap * (1.0 + 1e-12))
        h = np.where(land, bp_next - t, h)
        # a fresh first stage after a breakpoint (FSAL is not valid across a jump)
        k1 = b.k1[run]
        stale = ~b.fresh[run]
        if np.any(stale):
            rows = run[stale]
            k1[stale] = rhs(y[stale], delayed_stack(delayed, rows, t[stale], delays,
                                                    from_left=False))
        att = rk_attempt(tab, rhs, delays, delayed, run, t, h, y, k1)
        finite = np.all(np.isfinite(att.y1), axis=1)
        if tab.adaptive:
            en = ctrl.error_norm(att.err, y, att.y1)
            ok = (en <= 1.0) & finite
            fac = ctrl.factor(np.where(finite, en, np.inf), ok)
        else:
            ok = np.ones(run.size, dtype=bool)
            fac = np.ones(run.size)
        # --- rejected rows
        rej = ~ok
        if np.any(rej):
            rr = run[rej]
            b.rejected[rr] += 1
            newh = h[rej] * fac[rej]
            b.h[rr] = newh
            b.k1[rr] = k1[rej]
            b.fresh[rr] = True
            hmin = 16 * eps * np.maximum(np.abs(t[rej]), 1.0)
            under = newh < hmin
            fin = finite[rej]
            for pos in np.flatnonzero(under):
                if fin[pos]:
                    reasons.append(why_text.underflow(newh[pos], t[rej][pos]))
                    b.status[rr[pos]] = 2
                else:     # no step size gives a finite value: non-finite means diverged
                    j = int(np.argmin(np.isfinite(att.y1[rej][pos])))
                    reasons.append(why_text.non_finite(b.state_names, j, t[rej][pos], newh[pos]))
                    b.status[rr[pos]] = 1
                b.reason_idx[rr[pos]] = len(reasons) - 1
                b.t_stop[rr[pos]] = t[rej][pos]
        if not np.any(ok):
            continue
        # --- accepted rows
        acc = np.flatnonzero(ok)
        ra = run[acc]
        t0 = t[acc]
        ha = h[acc]
        t1 = np.where(land[acc], bp_next[acc], t0 + ha)
        y1 = att.y1[acc]
        coef = att.coef[acc]
        hist.append(ra, t0, ha, coef, b.t, tau_max)
        b.t[ra] = t1
        b.y[ra] = y1
        b.steps[ra] += 1
        b.h[ra] = ha * fac[acc] if tab.adaptive else np.full(acc.size, options.h_fixed)
        landed = land[acc]
        b.bp[ra] += landed.astype(np.int64)
        if tab.fsal:
            b.k1[ra] = att.K[-1][acc]
            b.fresh[ra] = ~landed
        else:
            b.fresh[ra] = False
        # output samples k dt in (t0, t1]
        k_hi = np.floor((t1 + 1e-9 * dt) / dt).astype(np.int64)
        nk = np.maximum(k_hi - b.next_k[ra] + 1, 0)
        if np.any(nk):
            rep = np.repeat(np.arange(acc.size), nk)
            offs = np.arange(nk.sum()) - np.repeat(np.cumsum(nk) - nk, nk)
            kk = b.next_k[ra][rep] + offs
            sigma = (kk * dt - t0[rep]) / ha[rep]
            c = coef[rep]
            val = c[:, -1, :].copy()
            for j in range(c.shape[1] - 2, -1, -1):
                val *= sigma[:, None]
                val += c[:, j, :]
            col = kk - k0
            buf[ra[rep], col] = val
            b.next_k[ra] = k_hi + 1
        # divergence and failure checks on the accepted state
        bad = (~np.all(np.isfinite(y1), axis=1)) | np.any(np.abs(y1) > div, axis=1)
        if np.any(bad):
            for i in np.flatnonzero(bad):
                j = int(np.argmax(np.where(np.isfinite(y1[i]), np.abs(y1[i]) / div, np.inf)))
                reasons.append(why_text.diverged(b.state_names, j, abs(y1[i, j]), div, t1[i]))
                b.reason_idx[ra[i]] = len(reasons) - 1
            b.status[ra[bad]] = 1
            b.t_stop[ra[bad]] = t1[bad]
        over = b.steps[ra] >= options.max_steps
        if np.any(over):
            for row in ra[over]:
                reasons.append(why_text.step_limit(options.max_steps, b.t[row]))
                b.reason_idx[row] = len(reasons) - 1
            b.status[ra[over]] = 2
            b.t_stop[ra[over]] = b.t[ra[over]]
