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
from roa_cli.store.runfile import TEXT

CODES = {name: i for i, name in enumerate(VERDICTS)}
_CHUNK = 4096
_SAMPLE_CHUNK = 1 << 14           # rows per chunk of the (uncompressed) sample pool
_FLUSH_SAMPLES = 1 << 15          # per trajectory buffer before a piece is written early
_BUDGET_SAMPLES = 1 << 22         # all trajectories' buffers together (about 100 MB for n = 2)
ORPHAN = -(1 << 62)               # pieces/traj of samples whose trajectory was never decided


def _extendable(g: h5py.Group, name: str, shape_tail=(), dtype="f8", unit: str | None = None,
                doc: str | None = None, compress: bool = True, chunk: int = _CHUNK):
    """An extendable dataset (an existing one is returned as it is, whatever its filters).
    ``compress``: gzip level 4 with shuffle (index tables); off for the sample pool, whose
    float samples gzip shrinks by only 17 % at 65 MB/s (docs/hdf5-layout.md, File size)."""
    if name in g:
        return g[name]
    gz = compress and dtype != TEXT
    ds = g.create_dataset(name, shape=(0,) + tuple(shape_tail), maxshape=(None,) + tuple(shape_tail),
                          dtype=dtype, chunks=(chunk,) + tuple(shape_tail),
                          compression="gzip" if gz else None,
                          compression_opts=4 if gz else None, shuffle=gz)
    if unit:
        ds.attrs["unit"] = unit
    if doc:
        ds.attrs["description"] = doc
    return ds


def _append(ds, values) -> int:
    values = np.asarray(values) if ds.dtype != TEXT else values
    n0 = ds.shape[0]
    k = len(values)
    if k:
        ds.resize(n0 + k, axis=0)
        ds[n0:n0 + k] = values
    return n0


class TrajectorySet:
    """Writer and reader of one trajectory-set group."""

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
        self.buffers: dict[int, list] = {}
        self.buffered: dict[int, int] = {}
        self.meta: dict[int, dict] = {}
        self.rows: dict[int, int] = {}       # batch id -> trajectory row (assigned at verdict)
        self._spilled: dict[int, int] = {}   # samples of a trajectory written before its verdict
        self.verdict_of: dict[int, str] = {}  # batch id -> verdict, for the scheme's feedback
        self._provisional: list[tuple[int, int]] = []  # (pieces row, batch id) without a row yet
        self.pending_pieces: list[tuple[int, int, np.ndarray, np.ndarray]] = []
        self.pending_rows: list[dict] = []
        self.count = self.ds["norm"].shape[0]
        pt = self.ds["pt"]
        if pt.shape[0]:
            vals = pt[...]
            stale = (vals < 0) | (vals >= self.count)
            if np.any(stale):            # pieces of trajectories an interrupt left undecided
                vals[stale] = ORPHAN
                pt[...] = vals

    # ---- sink protocol ---------------------------------------------------------------------
    def expect(self, ids, p, norms, passes, rays, rounds, moduli) -> None:
        """Register the trajectories of a batch before it runs (their metadata)."""
        for i, tid in enumerate(ids):
            self.meta[int(tid)] = dict(p=np.asarray(p[i], dtype=float), norm=float(norms[i]),
                                       pass_=int(passes[i]), ray=int(rays[i]),
                                       round=int(rounds[i]), modulus=float(moduli[i]))

    def chunk(self, ids, k0, counts, x, r):
        for i, tid in enumerate(ids):
            c = int(counts[i])
            if c <= 0:
                continue
            tid = int(tid)
            self.buffers.setdefault(tid, []).append((k0, x[i, :c].copy(), r[i, :c].copy()))
            self.buffered[tid] = self.buffered.get(tid, 0) + c
            if self.buffered[tid] >= _FLUSH_SAMPLES:
                self._spill(tid)
        if sum(self.buffered.values()) > _BUDGET_SAMPLES:    # many long rows: spill them all
            for tid in [t for t, k in self.buffered.items() if k > 0]:
                self._spill(tid)

    def verdicts(self, ids, verdicts, t_decided, reasons, steps, rejected):
        for i, tid in enumerate(ids):
            tid = int(tid)
            self.verdict_of[tid] = verdicts[i]
            row = self.count + len(self.pending_rows)
            self.rows[tid] = row
            self._spill(tid, row)
            meta = self.meta.pop(tid)
            meta.update(verdict=CODES[verdicts[i]], reason=reasons[i],
                        t_decided=float(t_decided[i]), steps=int(steps[i]),
                        rejected=int(rejected[i]), n_samples=self._samples_of(tid, row))
            self.pending_rows.append(meta)

    # ---- writing ---------------------------------------------------------------------------
    def _samples_of(self, tid, row) -> int:
        return int(self.buffered.pop(tid, 0)) + self._spilled.pop(tid, 0)

    def _spill(self, tid: int, row: int | None = None) -> None:
        parts = self.buffers.pop(tid, [])
        if not parts:
            return
        k0 = parts[0][0]
        x = np.concatenate([q[1] for q in parts])
        r = np.concatenate([q[2] for q in parts])
        self.pending_pieces.append((tid, k0, x, r))
        if row is None:          # an early spill: remember how many samples already went out
            self._spilled[tid] = self._spilled.get(tid, 0) + x.shape[0]
            self.buffered[tid] = 0
        if sum(p[2].shape[0] for p in self.pending_pieces) > 4 * _FLUSH_SAMPLES:
            self._write_pieces()

    def _write_pieces(self) -> None:
        if not self.pending_pieces:
            return
        xs = np.concatenate([p[2] for p in self.pending_pieces])
        rs = np.concatenate([p[3] for p in self.pending_pieces])
        start = _append(self.ds["x"], xs)
        _append(self.ds["r"], rs)
        counts = np.array([p[2].shape[0] for p in self.pending_pieces])
        starts = start + np.concatenate(([0], np.cumsum(counts)[:-1]))
        # pieces of trajectories not yet decided get their row later: store batch id negated
        # a piece points at its row only once that row is in the file (flush); until then it
        # carries the provisional id -1 - batch id, so an interrupt leaves no piece pointing
        # at a row that a later append would reuse
        trajs = np.array([self.rows[p[0]] if self.rows.get(p[0], self.count) < self.count
                          else -1 - p[0] for p in self.pending_pieces])
        at = _append(self.ds["pt"], trajs)
        for j in np.flatnonzero(trajs < 0):
            self._provisional.append((at + int(j), self.pending_pieces[j][0]))
        _append(self.ds["pk0"], np.array([p[1] for p in self.pending_pieces]))
        _append(self.ds["pstart"], starts)
        _append(self.ds["pcount"], counts)
        self.pending_pieces = []

    def flush(self, durable: bool = True) -> None:
        """Write everything decided so far (call at the end of each round); ``durable``
        also flushes the HDF5 file to disk."""
        self._write_pieces()
        if self.pending_rows:
            rows = self.pending_rows
            _append(self.ds["p"], np.array([r["p"] for r in rows]).reshape(len(rows), self.m))
            for key, name in (("norm", "norm"), ("verdict", "verdict"), ("t_decided", "t_decided"),
                              ("pass_", "pass"), ("ray", "ray"), ("round", "round"),
                              ("modulus", "modulus"), ("steps", "steps"),
                              ("rejected", "rejected"), ("n_samples", "n_samples")):
                _append(self.ds[name], np.array([r[key] for r in rows]))
            _append(self.ds["reason"], [r["reason"] for r in rows])
            self.count += len(rows)
            self.pending_rows = []
        # pieces written early under a provisional (negative) id: point them at their rows
        still = []
        for pos, tid in self._provisional:
            if tid in self.rows and self.rows[tid] < self.count:
                self.ds["pt"][pos] = self.rows[tid]
            else:
                still.append((pos, tid))
        self._provisional = still
        if durable:
            self.g.file.flush()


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
    codes = [str(c) for c in group.attrs["codes"]]
    verdict = np.array([codes[int(v)] for v in t["verdict"][...]], dtype=object)
    reason = np.array([r.decode() if isinstance(r, bytes) else r for r in t["reason"][...]],
                      dtype=object)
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
