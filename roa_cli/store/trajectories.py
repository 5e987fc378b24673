"""Trajectory sets in the run file: every simulated initial function, its verdict and samples.

A trajectory set is a group (``/scan/<family>``, ``/secondary/refine``, ``/test``...) with

- ``traj/*``: one row per trajectory, extendable and chunked: ``p`` (N, m) family
  parameters, ``norm`` (N,) ||phi||_X, ``verdict`` (N,) int8 code (names in the attribute
  ``codes``), ``reason`` (N,) text, ``t_decided`` (N,), ``pass`` (N,), ``ray`` (N,),
  ``round`` (N,), ``modulus`` (N,), ``steps`` (N,), ``rejected`` (N,), ``n_samples`` (N,),
  ``r_min`` / ``k_min`` (N,) min_k r(t_k) over the full-precision samples and its first k;
- ``samples/<block>``: blocks of encoded samples (roa_cli.store.codec), each written once;
  ``pieces/{traj, k0, count, block, start, nbytes, order, rice}`` say that bytes start ..
  start + nbytes - 1 of block ``block`` decode (with ``order`` and ``rice``) to samples
  k0..k0+count-1 (t = k * output_step) of trajectory ``traj``.

The writer is an engine sink (roa_cli.dde.solve.Sink): it buffers each trajectory's samples
until its verdict (or until the buffer is large) and writes them in bulk; ``flush`` at the end
of every round makes everything decided so far durable. A trajectory's index row is written
only once it is decided, and a block only once (new blocks, never rewritten), so the file of
the last flush stays whole on disk until the next one (docs/hdf5-layout.md, Durability);
orphan pieces of undecided trajectories are ignored by the reader.
"""

from __future__ import annotations

from dataclasses import dataclass

import h5py
import numpy as np

from roa_cli import stop
from roa_cli.dde.solve import VERDICTS, Trajectory
from roa_cli.errors import StoreWriteError
from roa_cli.jit import jitted
from roa_cli.store import codec, writer
from roa_cli.store import runfile
from roa_cli.store.blocks import new_block
from roa_cli.store.runfile import TEXT

CODES = {name: i for i, name in enumerate(VERDICTS)}
#: the pieces/ columns, in the order of _write_blocks' result
_PIECE_KEYS = ("pt", "pk0", "pcount", "pblock", "pstart", "pnbytes", "porder", "price",
               "pqexp")
_PIECE_MAX = 4096                 # samples per stored piece at most (each its own quanta)
_CHUNK = 4096
_FLUSH_SAMPLES = 1 << 15          # per trajectory buffer before a piece is written early
_BUDGET_SAMPLES = 1 << 22         # all trajectories' buffers together (about 100 MB for n = 2)
_WRITE_SAMPLES = 1 << 18          # pieces collected before one block write (encoded)
_POOL_MIN = 1 << 16               # smallest staging buffer (samples)
ORPHAN = -(1 << 62)               # pieces/traj of samples whose trajectory was never decided
CODEC = "roa-rice/1"              # roa_cli.store.codec
#: (key in a pending row, dataset in traj/)
_ROW_FIELDS = (("norm", "norm"), ("verdict", "verdict"), ("t_decided", "t_decided"),
               ("pass_", "pass"), ("ray", "ray"), ("round", "round"), ("modulus", "modulus"),
               ("steps", "steps"), ("rejected", "rejected"), ("n_samples", "n_samples"),
               ("r_min", "r_min"), ("k_min", "k_min"))


def _extendable(g: h5py.Group, name: str, shape_tail=(), dtype="f8", unit: str | None = None,
                doc: str | None = None, compress: bool = False, chunk: int = _CHUNK):
    """An extendable dataset (an existing one is returned as it is, whatever its filters).
    Index tables are not compressed: an append then rewrites a partial chunk in place (same
    bytes where the file of the last flush has rows, and a Fletcher32 checksum of the same
    size), never moves it (Durability)."""
    if name in g:
        return g[name]
    gz = compress and dtype != TEXT
    ds = g.create_dataset(name, shape=(0,) + tuple(shape_tail), maxshape=(None,) + tuple(shape_tail),
                          dtype=dtype, chunks=(chunk,) + tuple(shape_tail),
                          compression="gzip" if gz else None,
                          compression_opts=4 if gz else None, shuffle=gz,
                          fletcher32=dtype != TEXT)
    if unit:
        ds.attrs["unit"] = unit
    if doc:
        ds.attrs["description"] = doc
    return ds


def _trim(ds: dict, keys) -> None:
    """Cut the datasets ``keys`` to their common length (columns of one table)."""
    n = min(int(ds[k].shape[0]) for k in keys)
    for k in keys:
        if ds[k].shape[0] != n:
            ds[k].resize(n, axis=0)


def _append(ds, values, n0: int | None = None) -> int:
    """Append values to an extendable dataset; ``n0``: its length if the caller knows it (saves
    a query of the dataspace). Returns the old length."""
    values = np.asarray(values) if ds.dtype != TEXT else values
    if n0 is None:
        n0 = ds.shape[0]
    k = len(values)
    if k:
        ds.resize(n0 + k, axis=0)
        ds[n0:n0 + k] = values
    return n0


def _pack_loop(x, r, rows, counts, px, pr, at):
    """Rows' first counts[i] samples of x (R, L, n) and r (R, L), one row after the other,
    into px, pr from ``at``."""
    n = x.shape[2]
    for i in range(rows.shape[0]):
        row = rows[i]
        for k in range(counts[i]):
            for j in range(n):
                px[at, j] = x[row, k, j]
            pr[at] = r[row, k]
            at += 1


def _stage_loop(x, r, counts, slots, px, pr, at, buffered, flush, starts, full, k0, rmin,
                kmin):
    """TrajectorySet.chunk's staging in one pass, where every row has samples: row i's first
    counts[i] samples of x (R, L', n) and r (R, L) go to px, pr from ``at`` one row after the
    other (starts[i]: where), buffered[slots[i]] grows by counts[i], full[:nfull] lists
    the slots that reached ``flush``, in row order, and rmin, kmin of the slot follow a
    smaller r (the first k, from k0; NaN never counts), as TrajectorySet._track_minima.
    Returns (total, nfull); nfull is -1 (and nothing is done) if a row has no samples, -2 if
    the pool has no room for ``total``. A row of a C-contiguous x is one flat copy (x is the
    engine's whole sample buffer)."""
    R = counts.shape[0]
    n = px.shape[1]
    total = 0
    if x.shape[2] != n:
        return total, -1
    for i in range(R):
        if counts[i] <= 0 or counts[i] > x.shape[1] or counts[i] > r.shape[1]:
            return total, -1
        total += counts[i]
    if at + total > px.shape[0]:
        return total, -2
    fx = px.reshape(px.shape[0] * n)
    nfull = 0
    for i in range(R):
        c = counts[i]
        starts[i] = at
        src = x[i, :c].reshape(c * n)
        dst = fx[at * n:(at + c) * n]
        for q in range(c * n):
            dst[q] = src[q]
        rr = r[i]
        s = slots[i]
        low = rmin[s]
        arg = -1
        for k in range(c):
            v = rr[k]
            pr[at + k] = v
            if v < low:
                low = v
                arg = k
        if arg >= 0:
            rmin[s] = low
            kmin[s] = k0 + arg
        at += c
        buffered[s] += c
        if buffered[s] >= flush:
            full[nfull] = s
            nfull += 1
    return total, nfull


def _gather_loop(px, pr, starts, counts, ox, orr, at):
    """The pool rows starts[i] .. starts[i] + counts[i] - 1, segment after segment, into
    ox, orr from ``at`` (the source and target ranges may overlap only with at <= start)."""
    n = px.shape[1]
    for i in range(starts.shape[0]):
        s = starts[i]
        for k in range(counts[i]):
            for j in range(n):
                ox[at, j] = px[s + k, j]
            orr[at] = pr[s + k]
            at += 1


def _gather(px, pr, starts, counts, ox, orr, at) -> None:
    fn = jitted(_gather_loop)
    if fn is not None:
        fn(px, pr, starts, counts, ox, orr, at)
        return
    idx = _ranges(starts, counts)
    ox[at:at + idx.size] = px[idx]
    orr[at:at + idx.size] = pr[idx]


class _Slots:
    """Dense slots for the batch ids a set has heard of, with vectorised lookup, and the
    per-trajectory sample counters: ``buffered`` (in the staging pool) and ``spilled``
    (already in pieces before the verdict)."""

    def __init__(self):
        self.of: dict[int, int] = {}
        self.tids = np.zeros(0, dtype=np.int64)
        self.buffered = np.zeros(0, dtype=np.int64)
        self.spilled = np.zeros(0, dtype=np.int64)
        self.rmin = np.zeros(0)
        self.kmin = np.zeros(0, dtype=np.int64)
        self._sorted = np.zeros(0, dtype=np.int64)
        self._order = np.zeros(0, dtype=np.int64)
        self._last = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))

    def add(self, ids) -> None:
        new = [int(t) for t in ids if int(t) not in self.of]
        if not new:
            return
        first = self.tids.size
        for j, t in enumerate(dict.fromkeys(new)):
            self.of[t] = first + j
        add = len(self.of) - first
        self.tids = np.concatenate((self.tids, np.fromiter(list(self.of)[first:], np.int64,
                                                           add)))
        self.buffered = np.concatenate((self.buffered, np.zeros(add, dtype=np.int64)))
        self.spilled = np.concatenate((self.spilled, np.zeros(add, dtype=np.int64)))
        self.rmin = np.concatenate((self.rmin, np.full(add, np.inf)))
        self.kmin = np.concatenate((self.kmin, np.full(add, -1, dtype=np.int64)))
        self._order = np.argsort(self.tids, kind="stable")
        self._sorted = self.tids[self._order]

    def lookup(self, ids) -> np.ndarray:
        ids = np.asarray(ids, dtype=np.int64)
        if ids.size == 0:
            return np.zeros(0, dtype=np.int64)
        last_ids, last = self._last
        if last_ids.shape == ids.shape and np.array_equal(last_ids, ids):
            return last.copy()             # the same rows as the last chunk (the usual case)
        out = self._search(ids)
        self._last = (ids.copy(), out.copy())
        return out

    def _search(self, ids: np.ndarray) -> np.ndarray:
        pos = np.minimum(np.searchsorted(self._sorted, ids), max(self._sorted.size - 1, 0))
        if self._sorted.size == 0 or np.any(self._sorted[pos] != ids):
            self.add(ids)
            pos = np.searchsorted(self._sorted, ids)
        return self._order[pos]


class TrajectorySet:
    """Writer and reader of one trajectory-set group.

    Samples are staged in one pool per set (float64, chunk after chunk) with a table of
    segments (slot, k0, pool start, count); a trajectory's segments are gathered into one
    piece at its verdict (or early, see ``_FLUSH_SAMPLES`` and ``_BUDGET_SAMPLES``), pieces are
    collected and written to ``samples/`` in writes of about ``_WRITE_SAMPLES`` samples, and
    their ``pieces/`` rows are appended at ``flush`` together with the trajectories' rows. All
    of it is numpy on whole chunks, never a Python loop over samples."""

    def __init__(self, group: h5py.Group, n: int, m: int, output_step: float, states=(),
                 params=(), *, atol: float = 1e-8, converged_below: float = 1e-3,
                 breaks=(), rtol: float = 0.0):
        self.g = group
        self.n, self.m = n, m
        self.dt = output_step
        if "traj" not in group:
            group.attrs["output_step"] = output_step
            group.attrs["time_unit"] = "time units of the study (t = k * output_step)"
            group.attrs["states"] = list(states)
            group.attrs["params"] = list(params)
            group.attrs["codes"] = list(VERDICTS)
            group.attrs["codec"] = CODEC
            group.attrs["quanta"] = np.array([codec.power_of_two_below(2 * atol)] * n
                                             + [codec.R_QUANTUM])
            group.attrs["breaks"] = np.asarray(breaks, dtype=float)
            group.attrs["rtol"] = float(rtol)
        self.quanta = np.asarray(group.attrs["quanta"], dtype=float)
        self.rel = np.array([float(group.attrs.get("rtol", 0.0))] * n + [0.0])
        self.breaks = np.asarray(group.attrs.get("breaks", []), dtype=float)
        self.breaks = self.breaks[self.breaks > 0]
        self._piece_starts = _stretch_starts(self.breaks, self.dt)
        t = group.require_group("traj")
        self.samples = group.require_group("samples")
        pc = group.require_group("pieces")
        self.ds = {
            "p": _extendable(t, "p", (m,), doc="family parameters of the initial function"),
            "norm": _extendable(t, "norm", doc="||phi||_X of the initial function", unit="norm"),
            "verdict": _extendable(t, "verdict", dtype="i1", doc="index into the codes attribute"),
            "reason": _extendable(t, "reason", dtype=TEXT, doc="why the verdict was given"),
            "t_decided": _extendable(t, "t_decided", unit="time", doc="time of the verdict"),
            "pass": _extendable(t, "pass", dtype="i2", doc="scan pass (0 main, >0 refinement)"),
            "ray": _extendable(t, "ray", dtype="i4", doc="ray index (-1: not on a ray)"),
            "round": _extendable(t, "round", dtype="i4", doc="round of the scheme"),
            "modulus": _extendable(t, "modulus", doc="modulus |p| along the ray"),
            "steps": _extendable(t, "steps", dtype="i8", doc="accepted integration steps"),
            "rejected": _extendable(t, "rejected", dtype="i8", doc="rejected integration steps"),
            "n_samples": _extendable(t, "n_samples", dtype="i8", doc="stored samples"),
            "r_min": _extendable(t, "r_min", unit="norm",
                                 doc="min_k r(t_k) of the full-precision samples (inf: none)"),
            "k_min": _extendable(t, "k_min", dtype="i8", doc="first k attaining r_min (-1: none)"),
            "pt": _extendable(pc, "traj", dtype="i8", doc="trajectory row"),
            "pk0": _extendable(pc, "k0", dtype="i8", doc="first sample index (t = k0 * dt)"),
            "pcount": _extendable(pc, "count", dtype="i8", doc="number of samples"),
            "pblock": _extendable(pc, "block", dtype="i8", doc="block in samples/ (its name)"),
            "pstart": _extendable(pc, "start", dtype="i8", doc="first byte in the block"),
            "pnbytes": _extendable(pc, "nbytes", dtype="i8", doc="bytes of the piece"),
            "porder": _extendable(pc, "order", (n + 1,), dtype="i1", chunk=1024,
                                  doc="difference order d per column (-1: raw float64)"),
            "price": _extendable(pc, "rice", (n + 1,), dtype="i1", chunk=1024,
                                 doc="Rice parameter k per column"),
            "pqexp": _extendable(pc, "qexp", (n + 1,), dtype="i1", chunk=1024,
                                 doc="log2 of the quantum per column"),
        }
        _trim(self.ds, ("p", "norm", "verdict", "reason", "t_decided", "pass", "ray", "round",
                        "modulus", "steps", "rejected", "n_samples", "r_min", "k_min"))
        _trim(self.ds, _PIECE_KEYS)
        self._len = {key: int(ds.shape[0]) for key, ds in self.ds.items()}
        self._next_block = 1 + max((int(k) for k in self.samples if k.isdigit()), default=-1)
        self.meta: dict[int, dict] = {}
        self.rows: dict[int, int] = {}       # batch id -> trajectory row (assigned at verdict)
        self.verdict_of: dict[int, str] = {}  # batch id -> verdict, for the scheme's feedback
        self.pending_rows: list[dict] = []
        self._held: list[dict] = []          # decided rows whose samples are being written
        self._slots = _Slots()
        # the staging pool of buffered samples and its segments (pool order = arrival order)
        self._pool_x = np.empty((0, n))
        self._pool_r = np.empty(0)
        self._pool_len = 0
        self._live = 0                       # buffered samples (all segments' counts)
        self._seg = [np.zeros(0, dtype=np.int64) for _ in range(4)]   # slot, k0, start, count
        self._seg_new: list[tuple] = []
        # pieces gathered and waiting for the write: their samples (in write order) and rows
        self._out_x = np.empty((0, n))
        self._out_r = np.empty(0)
        self._out_len = 0
        self._out_pieces: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # tid, k0, count
        # the block write in the background writer (roa_cli.store.writer)
        self._write_job = None
        # pieces written to samples/ whose pieces/ rows wait for the next flush
        self._unindexed: list[tuple] = []
        self._provisional: list[tuple[int, int]] = []  # (pieces row, batch id) without a row yet
        self._index: StoredIndex | None = None        # the traj/ table in memory, see index()
        self.count = self._len["norm"]
        pt = self.ds["pt"]
        if pt.shape[0]:
            vals = pt[...]
            stale = (vals < 0) | (vals >= self.count)
            if np.any(stale):            # pieces of trajectories an interrupt left undecided
                vals[stale] = ORPHAN
                pt[...] = vals

    @classmethod
    def for_system(cls, group: h5py.Group, system, options, params=()) -> "TrajectorySet":
        """The set of trajectories of ``system`` under solver ``options`` (SolveOptions): its
        quanta from atol, its breakpoints t = 0 and those propagated by
        the delays (roa_cli.dde.controller.propagated_breakpoints)."""
        from roa_cli.dde.controller import propagated_breakpoints

        delays = tuple(float(d) for d in system.delays)
        breaks = np.concatenate(([0.0], propagated_breakpoints(np.zeros(1), delays,
                                                               options.t_end)))
        return cls(group, system.n, len(params), options.output_step, system.states, params,
                   atol=options.atol, converged_below=options.converged_below,
                   breaks=breaks[:-1], rtol=options.rtol)

    def index(self) -> "StoredIndex":
        """The per-trajectory table of every row flushed so far (read_index of the group, read
        once and then kept up to date in memory by flush)."""
        if self._index is None:
            self._index = read_index(self.g)
        return self._index

    # ---- sink protocol ---------------------------------------------------------------------
    def expect(self, ids, p, norms, passes, rays, rounds, moduli) -> None:
        """Register the trajectories of a batch before it runs (their metadata)."""
        ids = [int(t) for t in ids]
        for i, tid in enumerate(ids):
            self.meta[tid] = dict(p=np.asarray(p[i], dtype=float), norm=float(norms[i]),
                                  pass_=int(passes[i]), ray=int(rays[i]),
                                  round=int(rounds[i]), modulus=float(moduli[i]))
        self._slots.add(ids)

    def chunk(self, ids, k0, counts, x, r):
        """Stage samples k0 .. k0 + counts[i] - 1 of trajectories ``ids`` (x (R, L', n) and
        r (R, L), L' >= L: only the first counts[i] columns are read)."""
        stop.checkpoint()        # a signal stops here, with every buffer whole
        counts = np.asarray(counts, dtype=np.int64)
        stage = jitted(_stage_loop)
        if (stage is not None and x.dtype == np.float64 and r.dtype == np.float64
                and x.flags.c_contiguous and r.flags.c_contiguous and counts.size
                and counts.min() > 0):
            # the usual case, every row with samples: one compiled pass (_stage_loop)
            ids = np.asarray(ids)
            slots = self._slots.lookup(ids)
            starts = np.empty(counts.size, dtype=np.int64)
            full = np.empty(counts.size, dtype=np.int64)
            args = [x, r, counts, slots, self._pool_x, self._pool_r, self._pool_len,
                    self._slots.buffered, _FLUSH_SAMPLES, starts, full, int(k0),
                    self._slots.rmin, self._slots.kmin]
            total, nfull = stage(*args)
            if nfull == -2:
                args[6] = self._reserve(total)
                args[4], args[5] = self._pool_x, self._pool_r
                total, nfull = stage(*args)
            if nfull >= 0:
                self._pool_len = args[6] + total
                self._seg_new.append((slots, np.full(counts.size, int(k0), dtype=np.int64),
                                      starts, counts.copy()))
                self._live += total
                self._after_staging(slots[:0] if nfull == 0 else full[:nfull])
                return
        self._track_minima(ids, k0, counts, r)
        rows = np.flatnonzero(counts > 0)
        if rows.size == 0:
            return
        c = counts[rows]
        total = int(c.sum())
        at = self._reserve(total)
        pack = jitted(_pack_loop)
        if pack is not None and x.dtype == np.float64 and r.dtype == np.float64:
            pack(x, r, rows, c, self._pool_x, self._pool_r, at)
        else:
            self._pool_x[at:at + total] = x[rows][np.arange(x.shape[1])[None, :] < c[:, None]]
            self._pool_r[at:at + total] = r[rows][np.arange(r.shape[1])[None, :] < c[:, None]]
        self._pool_len = at + total
        slots = self._slots.lookup(np.asarray(ids)[rows])
        starts = at + np.cumsum(c) - c
        self._seg_new.append((slots, np.full(rows.size, int(k0), dtype=np.int64), starts, c))
        self._live += total
        buf = self._slots.buffered
        buf[slots] += c
        self._after_staging(slots[buf[slots] >= _FLUSH_SAMPLES])

    def _track_minima(self, ids, k0: int, counts: np.ndarray, r: np.ndarray) -> None:
        """min_k r(t_k) and its first k per trajectory, at full precision (NaN as +inf), for
        the secondary functions (roa_cli.secondary.extract.row_minima)."""
        if counts.size == 0:
            return
        L = r.shape[1]
        vals = np.where(np.arange(L)[None, :] < counts[:, None], r, np.inf)
        vals = np.where(np.isnan(vals), np.inf, vals)
        arg = np.argmin(vals, axis=1)
        low = vals[np.arange(counts.size), arg]
        slots = self._slots.lookup(np.asarray(ids))
        better = low < self._slots.rmin[slots]
        self._slots.rmin[slots[better]] = low[better]
        self._slots.kmin[slots[better]] = k0 + arg[better]

    def _after_staging(self, full: np.ndarray) -> None:
        """The spill rules after a chunk: trajectories with _FLUSH_SAMPLES buffered samples
        (``full``), then all of them if the pool holds more than _BUDGET_SAMPLES."""
        if full.size:
            self._spill(full)
        if self._live > _BUDGET_SAMPLES:    # many long rows: spill them all
            self._spill(np.flatnonzero(self._slots.buffered > 0))
            if self._live > 2 * _BUDGET_SAMPLES:   # so many that what they hold back counts
                self._spill(np.flatnonzero(self._slots.buffered > 0), whole=True)

    def verdicts(self, ids, verdicts, t_decided, reasons, steps, rejected):
        ids = [int(t) for t in ids]
        if not ids:
            return
        slots = self._slots.lookup(ids)
        n_samples = self._slots.buffered[slots] + self._slots.spilled[slots]
        self._slots.spilled[slots] = 0
        r_min, k_min = self._slots.rmin[slots].copy(), self._slots.kmin[slots].copy()
        self._slots.rmin[slots] = np.inf
        self._slots.kmin[slots] = -1
        first = self.count + len(self._held) + len(self.pending_rows)
        for i, tid in enumerate(ids):
            self.verdict_of[tid] = verdicts[i]
            self.rows[tid] = first + i
            meta = self.meta.pop(tid)
            meta.update(verdict=CODES[verdicts[i]], reason=reasons[i],
                        t_decided=float(t_decided[i]), steps=int(steps[i]),
                        rejected=int(rejected[i]), n_samples=int(n_samples[i]),
                        r_min=float(r_min[i]), k_min=int(k_min[i]))
            self.pending_rows.append(meta)
        self._spill(slots, final=True)

    # ---- staging ---------------------------------------------------------------------------
    def _segments(self) -> list[np.ndarray]:
        if self._seg_new:
            self._seg = [np.concatenate([self._seg[j]] + [s[j] for s in self._seg_new])
                         for j in range(4)]
            self._seg_new = []
        return self._seg

    def _reserve(self, need: int) -> int:
        """Room for ``need`` more samples at the end of the pool; returns where they go (the
        buffered segments are moved to the front first when the pool is full)."""
        at = self._pool_len
        if at + need <= self._pool_x.shape[0]:
            return at
        slot, k0, start, count = self._segments()
        live = int(count.sum())
        if live < at:                        # compact: gather the live segments to the front
            order = np.argsort(start, kind="stable")          # (in pool order: no overlap)
            new_start = np.empty_like(start)
            new_start[order] = np.cumsum(count[order]) - count[order]
            _gather(self._pool_x, self._pool_r, start[order], count[order], self._pool_x,
                    self._pool_r, 0)
            self._seg[2] = new_start
            at = live
        if at + need > self._pool_x.shape[0]:
            cap = max((3 * (at + need)) // 2, _POOL_MIN)
            px, pr = np.empty((cap, self.n)), np.empty(cap)
            px[:at], pr[:at] = self._pool_x[:at], self._pool_r[:at]
            self._pool_x, self._pool_r = px, pr
        self._pool_len = at
        return at

    def _spill(self, slots: np.ndarray, final: bool = False, whole: bool = False) -> None:
        """One piece per trajectory of ``slots`` (in that order) from its buffered segments;
        ``final``: at the verdict (else an early spill, counted in ``spilled``). An early
        spill ends at the last piece boundary (_piece_floor) its samples reach and keeps
        the rest buffered: pieces are cut where they would be in a run that never spilled
        early, so a piece's quanta (which depend on its samples) do not depend on when the
        buffers filled (a resumed run's ones fill otherwise). ``whole``: every buffered
        sample all the same (memory first: thousands of rows holding back at once)."""
        slots = np.asarray(slots, dtype=np.int64)
        seg_slot, seg_k0, seg_start, seg_count = self._segments()
        if slots.size == 0 or seg_slot.size == 0:
            return
        rank = np.full(self._slots.tids.size, -1, dtype=np.int64)
        rank[slots] = np.arange(slots.size)
        seg_rank = rank[seg_slot]
        picked = np.flatnonzero(seg_rank >= 0)
        if picked.size == 0:
            return
        picked = picked[np.argsort(seg_rank[picked], kind="stable")]
        take = seg_count[picked]
        if not (final or whole):
            r = seg_rank[picked]
            lasts = np.append(np.flatnonzero(r[1:] != r[:-1]), r.size - 1)
            ends = _piece_floor(seg_k0[picked[lasts]] + take[lasts], self._piece_starts)
            ends = np.repeat(ends, np.diff(np.concatenate(([0], lasts + 1))))
            take = np.clip(ends - seg_k0[picked], 0, take)
            picked, take = picked[take > 0], take[take > 0]
            if picked.size == 0:
                return
        total = int(take.sum())
        self._grow_out(total)
        a = self._out_len
        _gather(self._pool_x, self._pool_r, seg_start[picked], take, self._out_x, self._out_r,
                a)
        self._out_len = a + total
        r = seg_rank[picked]
        firsts = np.concatenate(([0], np.flatnonzero(r[1:] != r[:-1]) + 1))
        pslots = seg_slot[picked[firsts]]
        pcount = np.add.reduceat(take, firsts)
        self._out_pieces.append((self._slots.tids[pslots], seg_k0[picked[firsts]], pcount))
        rest = seg_count.copy()                 # what stays buffered of each segment
        rest[picked] -= take
        moved = np.zeros(seg_count.size, dtype=np.int64)
        moved[picked] = take
        keep = rest > 0
        self._seg = [seg_slot[keep], (seg_k0 + moved)[keep], (seg_start + moved)[keep],
                     rest[keep]]
        self._live -= total
        self._slots.buffered[pslots] -= pcount
        if not final:            # an early spill: remember how many samples already went out
            self._slots.spilled[pslots] += pcount
        if self._live == 0:
            self._pool_len = 0
        if self._out_len >= _WRITE_SAMPLES:
            self._write_pieces()

    def _grow_out(self, need: int) -> None:
        have = self._out_x.shape[0]
        if self._out_len + need <= have:
            return
        # room for a whole write at once: growing by steps copied
        # what was gathered so far every time (0.5 s in W2); untouched room costs nothing
        cap = max((5 * (self._out_len + need)) // 4, _WRITE_SAMPLES + need, _POOL_MIN)
        ox, orr = np.empty((cap, self.n)), np.empty(cap)
        ox[:self._out_len] = self._out_x[:self._out_len]
        orr[:self._out_len] = self._out_r[:self._out_len]
        self._out_x, self._out_r = ox, orr

    # ---- writing ---------------------------------------------------------------------------
    def _write_pieces(self) -> bool:
        """Encode and write the gathered pieces as new blocks, in the background writer; their
        pieces/ rows follow at the next flush (which waits for the write first)."""
        if not self._out_pieces:
            return False
        k = self._out_len
        self._wait_write()                  # one write at a time
        # the writer encodes from the gathered buffers themselves (nothing is copied; they
        # are freed when it is done); the next pieces go into new ones
        x, r = self._out_x[:k], self._out_r[:k]
        self._out_x, self._out_r = np.empty((0, self.n)), np.empty(0)
        tids, k0, counts = (np.concatenate(v) for v in zip(*self._out_pieces))
        first = self._next_block
        self._next_block += 1
        self._write_job = writer.submit(self._write_blocks, x, r, counts.copy(), k0.copy(),
                                        first)
        self._unindexed.append((tids, k0, counts, self._write_job))
        self._out_pieces = []
        self._out_len = 0
        return True

    def _write_blocks(self, x: np.ndarray, r: np.ndarray, counts: np.ndarray, k0s: np.ndarray,
                      block: int):
        """(In the writer thread.) Encode the pieces (roa_cli.store.codec), each cut after
        the samples on or just before a breakpoint (a kink in x makes its differences
        large), in one compiled call, and write them as the new block ``block`` (bytes).
        Returns the stored pieces' columns (parent, k0, count, block, start, nbytes, order,
        rice, qexp); ``parent`` the index of the gathered piece each comes from."""
        parent, sub_k0, sub_count, rows = _cut(counts, k0s, self.breaks, self.dt)
        data, orders, rices, qexp, nbytes = codec.encode(x, r, rows, sub_count, self.quanta,
                                                         self.rel)
        write_block(self.samples, self.g.file, block, data)
        starts = np.cumsum(nbytes) - nbytes
        return (parent, sub_k0, sub_count, np.full(parent.size, block, dtype=np.int64), starts,
                nbytes, orders, rices, qexp)

    def add_encoded(self, ids, n_samples, r_min, k_min, pieces=None) -> None:
        """Hook for samples encoded elsewhere (roa_cli.store.pieces): trajectories ``ids``
        (nothing staged for them) get their sample counts and r minima before their
        verdicts; ``pieces`` (tids, k0, counts, write): ``write(block)``, run in the
        background writer, writes block ``block`` and returns what _write_blocks does."""
        slots = self._slots.lookup(ids)
        self._slots.spilled[slots] = n_samples
        self._slots.rmin[slots] = r_min
        self._slots.kmin[slots] = k_min
        if pieces is not None:
            tids, k0, counts, write = pieces
            self._wait_write()                  # one write at a time
            block = self._next_block
            self._next_block += 1
            self._write_job = writer.submit(write, block)
            self._unindexed.append((tids, k0, counts, self._write_job))

    def _wait_write(self) -> None:
        """Wait for this set's write in the background writer; its error is raised here."""
        job, self._write_job = self._write_job, None
        if job is not None:
            try:
                job.result()
            except OSError as exc:
                raise StoreWriteError(f"cannot write samples to {self.g.file.filename}: {exc}; "
                                      f"the file keeps what was flushed before") from None

    def _append_ds(self, key: str, values) -> int:
        n0 = _append(self.ds[key], values, self._len[key])
        self._len[key] = n0 + len(values)
        return n0

    def flush(self, durable: bool = True, wait: bool = True) -> None:
        """Write everything decided so far (call at the end of each round); ``durable``
        also flushes the HDF5 file to disk. ``wait=False``: do not wait for the samples
        just submitted to the writer; the rows whose samples they are follow at the next
        flush (so the write overlaps the next round's integration). A failed write (a full
        disk) is a StoreWriteError."""
        try:
            self._flush(durable, wait)
        except OSError as exc:
            raise StoreWriteError(f"cannot write {self.g.file.filename}: {exc}; the file "
                                  f"keeps what was flushed before") from None

    def _flush(self, durable: bool, wait: bool = True) -> None:
        submitted = self._write_pieces()    # (after the previous write has finished)
        if wait or self._write_job is None or self._write_job.done():
            self._wait_write()  # pieces/ rows only for samples that are in the file
            rows, self._held = self._held + self.pending_rows, []
        elif submitted:         # the held rows' samples are written: the new rows wait
            rows, self._held = self._held, self.pending_rows
        else:                   # still in flight: every row waits
            rows, self._held = [], self._held + self.pending_rows
        self.pending_rows = []
        if rows:
            self._append_ds("p", np.array([r["p"] for r in rows]).reshape(len(rows), self.m))
            for key, name in _ROW_FIELDS:
                self._append_ds(name, np.array([r[key] for r in rows]))
            self._append_ds("reason", [r["reason"] for r in rows])
            if self._index is not None:
                self._index = _extend_index(self._index, rows)
            self.count += len(rows)
        ready = [u[3].done() for u in self._unindexed]     # once: a write may end meanwhile
        finished = [u for u, d in zip(self._unindexed, ready) if d]
        self._unindexed = [u for u, d in zip(self._unindexed, ready) if not d]
        if finished:
            # a piece points at its row only once that row is in the file; pieces of
            # trajectories not yet decided carry the provisional id -1 - batch id until then,
            # so an interrupt leaves no piece pointing at a row that a later append would reuse
            done = []
            for t, _, _, job in finished:
                parent, *rest = job.result()
                done.append((t[parent], *rest))
            tids, k0, *cols = (np.concatenate(v) for v in zip(*done))
            trajs = np.array([self.rows.get(int(t), self.count) for t in tids], dtype=np.int64)
            late = trajs >= self.count
            trajs[late] = -1 - tids[late]
            at = self._append_ds("pt", trajs)
            self._append_ds("pk0", k0)
            for key, col in zip(_PIECE_KEYS[2:], cols):
                self._append_ds(key, col)
            self._provisional.extend(zip((at + np.flatnonzero(late)).tolist(),
                                         tids[late].tolist()))
        # pieces written early under a provisional (negative) id: point them at their rows
        if self._provisional:
            done = [(pos, self.rows[tid]) for pos, tid in self._provisional
                    if self.rows.get(tid, self.count) < self.count]
            if done:
                pos = np.array([d[0] for d in done])
                lo, hi = int(pos.min()), int(pos.max()) + 1
                span = self.ds["pt"][lo:hi]
                span[pos - lo] = [d[1] for d in done]
                self.ds["pt"][lo:hi] = span
                fixed = set(pos.tolist())
                self._provisional = [q for q in self._provisional if q[0] not in fixed]
        if durable:
            runfile.flush(self.g.file)


def write_block(samples: h5py.Group, file, block: int, data: np.ndarray) -> None:
    """Block ``block`` of encoded bytes in ``samples`` (none for no bytes), room for it
    reserved in ``file`` first (runfile.reserve)."""
    runfile.reserve(file, 65536 + data.nbytes)
    if data.size:
        new_block(samples, block, data)


def _extend_index(idx: "StoredIndex", rows: list[dict]) -> "StoredIndex":
    """idx with the pending rows appended (the values flush writes to traj/)."""
    names = np.array(VERDICTS, dtype=object)
    new = dict(p=np.array([r["p"] for r in rows]).reshape(len(rows), idx.p.shape[1]),
               verdict=names[[r["verdict"] for r in rows]],
               reason=np.array([r["reason"] for r in rows], dtype=object))
    for key, _ in _ROW_FIELDS:
        if key in ("verdict", "n_samples"):
            continue
        new[key] = np.array([r[key] for r in rows]).astype(getattr(idx, key).dtype)
    return StoredIndex(**{k: np.concatenate((getattr(idx, k), v)) for k, v in new.items()})


def _break_samples(breaks: np.ndarray, dt: float) -> np.ndarray:
    """The samples on or just before each breakpoint (sorted): pieces end after them."""
    return np.unique(np.floor(np.asarray(breaks, dtype=float) / dt + 1e-9).astype(np.int64))


def _stretch_starts(breaks: np.ndarray, dt: float) -> np.ndarray:
    """The first samples of the smooth stretches: 0 and the one after each break sample."""
    return np.unique(np.concatenate(([0], _break_samples(breaks, dt) + 1)))


def _piece_floor(k: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """The last piece boundary <= k of a trajectory's samples as _cut cuts them from 0: the
    stretch starts (_stretch_starts) and every _PIECE_MAX samples after each."""
    k = np.asarray(k, dtype=np.int64)
    most = _PIECE_MAX
    a = starts[np.searchsorted(starts, k, side="right") - 1]
    return a + (k - a) // most * most


def _cut(counts: np.ndarray, k0s: np.ndarray, breaks: np.ndarray, dt: float):
    """The pieces of ``counts`` samples from k0s (consecutive rows of one array) cut after
    the sample on or just before each breakpoint: (parent, k0, count, first row) of the
    parts, in order."""
    counts = np.asarray(counts, dtype=np.int64)
    k0s = np.asarray(k0s, dtype=np.int64)
    rows = np.cumsum(counts) - counts
    cut = _break_samples(breaks, dt)
    if cut.size == 0 or counts.size == 0:
        return _bounded(np.arange(counts.size), k0s, counts, rows)
    lo = np.searchsorted(cut, k0s, side="left")               # first cut >= k0
    ncut = np.searchsorted(cut, k0s + counts - 1, side="left") - lo   # cuts < k0 + c - 1
    parent = np.repeat(np.arange(counts.size), ncut + 1)
    j = np.arange(parent.size) - (np.cumsum(ncut + 1) - (ncut + 1))[parent]
    top = cut.size - 1
    a = np.where(j == 0, 0, cut[np.clip(lo[parent] + j - 1, 0, top)] + 1 - k0s[parent])
    b = np.where(j == ncut[parent], counts[parent],
                 cut[np.clip(lo[parent] + j, 0, top)] + 1 - k0s[parent])
    return _bounded(parent, k0s[parent] + a, b - a, rows[parent] + a)


def _bounded(parent, k0, count, rows):
    """The parts (parent, k0, count, first row) cut into parts of at most _PIECE_MAX."""
    most = _PIECE_MAX
    parts = np.maximum(-(-count // most), 1)
    if np.all(parts == 1):
        return parent, k0, count, rows
    idx = np.repeat(np.arange(count.size), parts)
    j = np.arange(idx.size) - (np.cumsum(parts) - parts)[idx]
    off = j * most
    return parent[idx], k0[idx] + off, np.minimum(count[idx] - off, most), rows[idx] + off


def _ranges(start: np.ndarray, count: np.ndarray) -> np.ndarray:
    """The concatenated ranges start[i] .. start[i] + count[i] - 1."""
    total = int(count.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.cumsum(count) - count
    return np.repeat(start - offsets, count) + np.arange(total)


@dataclass
class StoredIndex:
    """The per-trajectory table of a set, read whole (it is small)."""

    p: np.ndarray
    norm: np.ndarray
    verdict: np.ndarray        # names
    reason: np.ndarray
    t_decided: np.ndarray
    pass_: np.ndarray
    ray: np.ndarray
    round: np.ndarray
    modulus: np.ndarray
    steps: np.ndarray
    rejected: np.ndarray
    r_min: np.ndarray
    k_min: np.ndarray

    def __len__(self) -> int:
        return self.norm.size


def read_index(group: h5py.Group) -> StoredIndex:
    t = group["traj"]
    codes = np.array([str(c) for c in group.attrs["codes"]], dtype=object)
    verdict = codes[t["verdict"][...].astype(np.intp)]
    reason = np.empty(t["reason"].shape[0], dtype=object)
    reason[:] = list(t["reason"].asstr()[...])
    return StoredIndex(p=t["p"][...], norm=t["norm"][...], verdict=verdict, reason=reason,
                       t_decided=t["t_decided"][...], pass_=t["pass"][...], ray=t["ray"][...],
                       round=t["round"][...], modulus=t["modulus"][...], steps=t["steps"][...],
                       rejected=t["rejected"][...], r_min=t["r_min"][...],
                       k_min=t["k_min"][...])


class SampleReader:
    """Reads (decodes) the samples of single trajectories without loading the pool, and
    evaluates a stored trajectory at any t (:meth:`at`)."""

    def __init__(self, group: h5py.Group):
        self.g = group
        pc = group["pieces"]
        self.traj = pc["traj"][...]
        self.k0 = pc["k0"][...]
        self.count = pc["count"][...]
        self.block = pc["block"][...]
        self.start = pc["start"][...]
        self.nbytes = pc["nbytes"][...]
        self.order = pc["order"][...]
        self.rice = pc["rice"][...]
        self.qexp = pc["qexp"][...]
        self.dt = float(group.attrs["output_step"])
        self.quanta = np.asarray(group.attrs["quanta"], dtype=float)
        self.breaks = np.asarray(group.attrs.get("breaks", []), dtype=float)
        self.n = self.quanta.size - 1
        order = np.lexsort((self.k0, self.traj))
        self.sorted_order = order
        self.sorted_traj = self.traj[order]

    def columns(self, j: int) -> np.ndarray:
        """The decoded columns (count, n + 1) of piece ``j``: x then r."""
        a, nb = int(self.start[j]), int(self.nbytes[j])
        buf = (self.g["samples"][f"{int(self.block[j]):06d}"][a:a + nb] if nb
               else np.zeros(0, dtype=np.uint8))
        return decode_piece(buf, int(self.count[j]), self.order[j], self.rice[j],
                            np.ldexp(1.0, self.qexp[j].astype(int)))

    def samples(self, row: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t (N,), x (N, n), r (N,)) of trajectory ``row``."""
        lo = np.searchsorted(self.sorted_traj, row, side="left")
        hi = np.searchsorted(self.sorted_traj, row, side="right")
        idx = self.sorted_order[lo:hi]
        if idx.size == 0:
            return np.zeros(0), np.zeros((0, self.n)), np.zeros(0)
        v = np.concatenate([self.columns(int(j)) for j in idx])
        k = np.concatenate([int(self.k0[j]) + np.arange(int(self.count[j])) for j in idx])
        return k * self.dt, v[:, :self.n], v[:, self.n]

    def at(self, row: int, t) -> np.ndarray:
        """x(t) (len(t), n) of trajectory ``row`` at any times in its stored range: the
        degree-5 polynomial through the 6 nearest samples that lie between the same two
        breakpoints (``breaks``: where x loses smoothness, e.g. t = 0, tau, 2 tau, ...), so
        the interpolation error is that of a smooth function, O(output_step^6)."""
        ts, x, _ = self.samples(row)
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if ts.size == 0:
            raise ValueError(f"trajectory {row} has no stored samples")
        if np.any((t < ts[0] - 1e-12) | (t > ts[-1] + 1e-12)):
            raise ValueError(f"t outside the stored range [{ts[0]}, {ts[-1]}] of trajectory "
                             f"{row}")
        return evaluate(ts, x, t, self.breaks)

    def trajectory(self, index: StoredIndex, row: int) -> Trajectory:
        t, x, r = self.samples(row)
        return Trajectory(row, t, x, r, str(index.verdict[row]), float(index.t_decided[row]),
                          str(index.reason[row]), int(index.steps[row]),
                          int(index.rejected[row]))


def decode_piece(buf: np.ndarray, count: int, order: np.ndarray, rice: np.ndarray,
                 quanta: np.ndarray) -> np.ndarray:
    """The columns (count, n + 1) of one piece, x then r, from its bytes and its row
    (``quanta``: 2^qexp; docs/hdf5-layout.md gives the same steps in plain numpy)."""
    v = codec.decode(buf, count, order, rice, quanta)
    if order[0] != codec.RAW:
        v[:, -1] = np.exp(v[:, -1])        # the stored column is log r
    return v


def evaluate(ts: np.ndarray, x: np.ndarray, t: np.ndarray, breaks=(), points: int = 6):
    """x at times t from samples (ts, x) on a uniform grid: Lagrange interpolation through
    ``points`` consecutive samples inside the smooth stretch (between breakpoints) of each t."""
    N = ts.size
    h = (ts[-1] - ts[0]) / (N - 1) if N > 1 else 1.0
    cuts = np.unique(np.concatenate(([ts[0]], np.asarray(breaks, dtype=float), [ts[-1]])))
    cuts = cuts[(cuts >= ts[0]) & (cuts <= ts[-1])]
    out = np.empty((t.size, x.shape[1]))
    for i, ti in enumerate(t):
        s = min(max(np.searchsorted(cuts, ti, side="right") - 1, 0), max(cuts.size - 2, 0))
        lo_t, hi_t = cuts[s], cuts[min(s + 1, cuts.size - 1)]
        lo = int(np.ceil((lo_t - ts[0]) / h - 1e-9))
        hi = int(np.floor((hi_t - ts[0]) / h + 1e-9))
        if hi - lo + 1 < points:           # a short stretch: use what it has
            lo, hi = max(0, lo), min(N - 1, hi)
        p = min(points, hi - lo + 1)
        k = int(np.floor((ti - ts[0]) / h + 1e-12))          # ti in [ts[k], ts[k + 1]]
        c = int(np.clip(k - (p // 2 - 1), lo, hi - p + 1))
        nodes = ts[c:c + p]
        w = np.ones(p)
        for a in range(p):
            for b in range(p):
                if a != b:
                    w[a] *= (ti - nodes[b]) / (nodes[a] - nodes[b])
        out[i] = w @ x[c:c + p]
    return out
