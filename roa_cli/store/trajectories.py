"""Trajectory sets in the run file: every simulated initial function, its verdict and samples.

A trajectory set is a group (``/scan/<family>``, ``/secondary/refine``, ``/test``...) with

- ``traj/*``: one row per trajectory, extendable, chunked and compressed: ``p`` (N, m)
  family parameters, ``norm`` (N,) ||phi||_X, ``verdict`` (N,) int8 code (names in the
  attribute ``codes``), ``reason`` (N,) text, ``t_decided`` (N,), ``pass`` (N,), ``ray`` (N,),
  ``round`` (N,), ``modulus`` (N,), ``steps`` (N,), ``rejected`` (N,), ``n_samples`` (N,);
- ``samples/x`` (S, n) states and ``samples/r`` (S,) r(t) = ||x_t||_X: a pool of samples
  written as pieces; ``pieces/{traj, k0, start, count}`` say that pool rows start..start+count
  are samples k0..k0+count-1 (t = k * output_step) of trajectory ``traj``.

The writer is an engine sink (roa_cli.dde.solve.Sink): it buffers each trajectory's samples
until its verdict (or until the buffer is large) and appends in bulk; ``flush`` at the end of
every round makes everything decided so far durable. A trajectory's index row is written only
once it is decided, so an interrupted round leaves a consistent file (orphan pieces of
undecided trajectories are ignored by the reader).
"""

from __future__ import annotations

from dataclasses import dataclass

import h5py
import numpy as np

from roa_cli.dde.solve import VERDICTS, Trajectory
from roa_cli.jit import jitted
from roa_cli.store import writer
from roa_cli.store.runfile import TEXT

CODES = {name: i for i, name in enumerate(VERDICTS)}
_CHUNK = 4096
_SAMPLE_CHUNK = 1 << 14           # rows per chunk of the (uncompressed) sample pool
_FLUSH_SAMPLES = 1 << 15          # per trajectory buffer before a piece is written early
_BUDGET_SAMPLES = 1 << 22         # all trajectories' buffers together (about 100 MB for n = 2)
_WRITE_SAMPLES = 1 << 18          # pieces collected before one write of samples/x and samples/r
_POOL_MIN = 1 << 16               # smallest staging buffer (samples)
ORPHAN = -(1 << 62)               # pieces/traj of samples whose trajectory was never decided
#: (key in a pending row, dataset in traj/)
_ROW_FIELDS = (("norm", "norm"), ("verdict", "verdict"), ("t_decided", "t_decided"),
               ("pass_", "pass"), ("ray", "ray"), ("round", "round"), ("modulus", "modulus"),
               ("steps", "steps"), ("rejected", "rejected"), ("n_samples", "n_samples"))


def _extendable(g: h5py.Group, name: str, shape_tail=(), dtype="f8", unit: str | None = None,
                doc: str | None = None, compress: bool = True, chunk: int = _CHUNK):
    """An extendable dataset (an existing one is returned as it is, whatever its filters).
    ``compress``: gzip level 4 with shuffle (index tables); off for the sample pool, whose
    float samples gzip shrinks by only 17 % at 65 MB/s (docs/hdf5-layout.md, File size)."""
    if name in g:
        return g[name] if compress else _without_chunk_cache(g, name)
    gz = compress and dtype != TEXT
    ds = g.create_dataset(name, shape=(0,) + tuple(shape_tail), maxshape=(None,) + tuple(shape_tail),
                          dtype=dtype, chunks=(chunk,) + tuple(shape_tail),
                          compression="gzip" if gz else None,
                          compression_opts=4 if gz else None, shuffle=gz)
    if unit:
        ds.attrs["unit"] = unit
    if doc:
        ds.attrs["description"] = doc
    if compress:
        return ds
    del ds                               # closed, so that the next open sets the cache
    return _without_chunk_cache(g, name)


def _without_chunk_cache(g: h5py.Group, name: str) -> h5py.Dataset:
    """The dataset opened with no chunk cache: the uncompressed sample pool is written in
    large blocks of whole chunks, and a cached chunk costs one more copy of every sample (20 -
    50 % of the write time)."""
    dapl = h5py.h5p.create(h5py.h5p.DATASET_ACCESS)
    dapl.set_chunk_cache(0, 0, 1.0)
    return h5py.Dataset(h5py.h5d.open(g.id, name.encode(), dapl=dapl))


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


def _stage_loop(x, r, counts, slots, px, pr, at, buffered, flush, starts, full):
    """TrajectorySet.chunk's staging in one pass, where every row has samples: row i's first
    counts[i] samples of x (R, L', n) and r (R, L) go to px, pr from ``at`` one row after the
    other (starts[i]: where), buffered[slots[i]] grows by counts[i], and full[:nfull] lists
    the slots that reached ``flush``, in row order. Returns (total, nfull); nfull is -1 (and
    nothing is done) if a row has no samples, -2 if the pool has no room for ``total``. A row
    of a C-contiguous x is one flat copy (x is the engine's whole sample buffer)."""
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
        for k in range(c):
            pr[at + k] = rr[k]
        at += c
        s = slots[i]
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

    def __init__(self, group: h5py.Group, n: int, m: int, output_step: float,
                 float32: bool = False, states=(), params=()):
        self.g = group
        self.n, self.m = n, m
        self.dt = output_step
        if "traj" not in group:
            group.attrs["output_step"] = output_step
            group.attrs["time_unit"] = "time units of the study (t = k * output_step)"
            group.attrs["states"] = list(states)
            group.attrs["params"] = list(params)
            group.attrs["codes"] = list(VERDICTS)
        t = group.require_group("traj")
        s = group.require_group("samples")
        pc = group.require_group("pieces")
        sdt = "f4" if float32 else "f8"
        if "x" in s:
            sdt = s["x"].dtype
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
            "x": _extendable(s, "x", (n,), dtype=sdt, doc="states x(t_k)", compress=False,
                             chunk=_SAMPLE_CHUNK),
            "r": _extendable(s, "r", dtype=sdt, unit="norm", doc="r(t_k) = ||x_{t_k}||_X",
                             compress=False, chunk=_SAMPLE_CHUNK),
            "pt": _extendable(pc, "traj", dtype="i8", doc="trajectory row"),
            "pk0": _extendable(pc, "k0", dtype="i8", doc="first sample index (t = k0 * dt)"),
            "pstart": _extendable(pc, "start", dtype="i8", doc="first row in samples/"),
            "pcount": _extendable(pc, "count", dtype="i8", doc="number of samples"),
        }
        self._len = {key: int(ds.shape[0]) for key, ds in self.ds.items()}
        self.meta: dict[int, dict] = {}
        self.rows: dict[int, int] = {}       # batch id -> trajectory row (assigned at verdict)
        self.verdict_of: dict[int, str] = {}  # batch id -> verdict, for the scheme's feedback
        self.pending_rows: list[dict] = []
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
        # the samples/ write in the background writer (roa_cli.store.writer) and the buffers
        # of the previous one, free again once it has finished
        self._write_job = None
        self._spare_out = (np.empty((0, n)), np.empty(0))
        # pieces written to samples/ whose pieces/ rows wait for the next flush
        self._unindexed: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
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
                    self._slots.buffered, _FLUSH_SAMPLES, starts, full]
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

    def _after_staging(self, full: np.ndarray) -> None:
        """The spill rules after a chunk: trajectories with _FLUSH_SAMPLES buffered samples
        (``full``), then all of them if the pool holds more than _BUDGET_SAMPLES."""
        if full.size:
            self._spill(full)
        if self._live > _BUDGET_SAMPLES:    # many long rows: spill them all
            self._spill(np.flatnonzero(self._slots.buffered > 0))

    def verdicts(self, ids, verdicts, t_decided, reasons, steps, rejected):
        ids = [int(t) for t in ids]
        if not ids:
            return
        slots = self._slots.lookup(ids)
        n_samples = self._slots.buffered[slots] + self._slots.spilled[slots]
        self._slots.spilled[slots] = 0
        first = self.count + len(self.pending_rows)
        for i, tid in enumerate(ids):
            self.verdict_of[tid] = verdicts[i]
            self.rows[tid] = first + i
            meta = self.meta.pop(tid)
            meta.update(verdict=CODES[verdicts[i]], reason=reasons[i],
                        t_decided=float(t_decided[i]), steps=int(steps[i]),
                        rejected=int(rejected[i]), n_samples=int(n_samples[i]))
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

    def _spill(self, slots: np.ndarray, final: bool = False) -> None:
        """One piece per trajectory of ``slots`` (in that order) from its buffered segments;
        ``final``: at the verdict (else an early spill, counted in ``spilled``)."""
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
        cnt = seg_count[picked]
        total = int(cnt.sum())
        self._grow_out(total)
        a = self._out_len
        _gather(self._pool_x, self._pool_r, seg_start[picked], cnt, self._out_x, self._out_r, a)
        self._out_len = a + total
        r = seg_rank[picked]
        firsts = np.concatenate(([0], np.flatnonzero(r[1:] != r[:-1]) + 1))
        pslots = seg_slot[picked[firsts]]
        pcount = np.add.reduceat(cnt, firsts)
        self._out_pieces.append((self._slots.tids[pslots], seg_k0[picked[firsts]], pcount))
        keep = seg_rank < 0
        self._seg = [a_[keep] for a_ in (seg_slot, seg_k0, seg_start, seg_count)]
        self._live -= total
        self._slots.buffered[pslots] = 0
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
        # room for a whole write at once (kept for the next ones): growing by steps copied
        # what was gathered so far every time (0.5 s in W2); untouched room costs nothing
        cap = max((5 * (self._out_len + need)) // 4, _WRITE_SAMPLES + need, _POOL_MIN)
        ox, orr = np.empty((cap, self.n)), np.empty(cap)
        ox[:self._out_len] = self._out_x[:self._out_len]
        orr[:self._out_len] = self._out_r[:self._out_len]
        self._out_x, self._out_r = ox, orr

    # ---- writing ---------------------------------------------------------------------------
    def _write_pieces(self) -> None:
        """Write the gathered pieces' samples, in the background writer; their pieces/ rows
        follow at the next flush (which waits for the write first)."""
        if not self._out_pieces:
            return
        k = self._out_len
        start = self._len["x"]
        self._wait_write()                  # one write at a time; its buffers are free again
        x, r = self._out_x, self._out_r
        self._write_job = writer.submit(self._write_samples, x[:k], r[:k], start)
        self._out_x, self._out_r = self._spare_out
        self._spare_out = (x, r)
        self._len["x"] = self._len["r"] = start + k
        tids, k0, counts = (np.concatenate(v) for v in zip(*self._out_pieces))
        starts = start + np.cumsum(counts) - counts
        self._unindexed.append((tids, k0, starts, counts))
        self._out_pieces = []
        self._out_len = 0

    def _write_samples(self, x: np.ndarray, r: np.ndarray, start: int) -> None:
        """(In the writer thread.) samples/x and samples/r from row ``start``."""
        _append(self.ds["x"], x, start)
        _append(self.ds["r"], r, start)

    def _wait_write(self) -> None:
        """Wait for this set's write in the background writer; its error is raised here."""
        job, self._write_job = self._write_job, None
        if job is not None:
            job.result()

    def _append_ds(self, key: str, values) -> int:
        n0 = _append(self.ds[key], values, self._len[key])
        self._len[key] = n0 + len(values)
        return n0

    def flush(self, durable: bool = True) -> None:
        """Write everything decided so far (call at the end of each round); ``durable``
        also flushes the HDF5 file to disk."""
        self._write_pieces()
        self._wait_write()      # pieces/ rows only for samples that are in the file
        if self.pending_rows:
            rows = self.pending_rows
            self._append_ds("p", np.array([r["p"] for r in rows]).reshape(len(rows), self.m))
            for key, name in _ROW_FIELDS:
                self._append_ds(name, np.array([r[key] for r in rows]))
            self._append_ds("reason", [r["reason"] for r in rows])
            if self._index is not None:
                self._index = _extend_index(self._index, rows)
            self.count += len(rows)
            self.pending_rows = []
        if self._unindexed:
            # a piece points at its row only once that row is in the file; pieces of
            # trajectories not yet decided carry the provisional id -1 - batch id until then,
            # so an interrupt leaves no piece pointing at a row that a later append would reuse
            tids, k0, starts, counts = (np.concatenate(v) for v in zip(*self._unindexed))
            self._unindexed = []
            trajs = np.array([self.rows.get(int(t), self.count) for t in tids], dtype=np.int64)
            late = trajs >= self.count
            trajs[late] = -1 - tids[late]
            at = self._append_ds("pt", trajs)
            self._append_ds("pk0", k0)
            self._append_ds("pstart", starts)
            self._append_ds("pcount", counts)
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
            self.g.file.flush()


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
                       rejected=t["rejected"][...])


class SampleReader:
    """Reads the samples of single trajectories without loading the pool."""

    def __init__(self, group: h5py.Group):
        self.g = group
        pc = group["pieces"]
        self.traj = pc["traj"][...]
        self.k0 = pc["k0"][...]
        self.start = pc["start"][...]
        self.count = pc["count"][...]
        self.dt = float(group.attrs["output_step"])
        order = np.lexsort((self.k0, self.traj))
        self.order = order
        self.sorted_traj = self.traj[order]

    def samples(self, row: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t (N,), x (N, n), r (N,)) of trajectory ``row``."""
        lo = np.searchsorted(self.sorted_traj, row, side="left")
        hi = np.searchsorted(self.sorted_traj, row, side="right")
        idx = self.order[lo:hi]
        xs, rs, ks = [], [], []
        for j in idx:
            a, c = int(self.start[j]), int(self.count[j])
            xs.append(self.g["samples/x"][a:a + c])
            rs.append(self.g["samples/r"][a:a + c])
            ks.append(int(self.k0[j]) + np.arange(c))
        if not xs:
            n = self.g["samples/x"].shape[1]
            return np.zeros(0), np.zeros((0, n)), np.zeros(0)
        k = np.concatenate(ks)
        return k * self.dt, np.concatenate(xs).astype(float), np.concatenate(rs).astype(float)

    def trajectory(self, index: StoredIndex, row: int) -> Trajectory:
        t, x, r = self.samples(row)
        return Trajectory(row, t, x, r, str(index.verdict[row]), float(index.t_decided[row]),
                          str(index.reason[row]), int(index.steps[row]),
                          int(index.rejected[row]))
