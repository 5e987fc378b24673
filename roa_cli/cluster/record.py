"""What a worker sends back for one task, and how the client hands it to the run file.

A worker integrates its rows into a :class:`Recorder` (an engine sink, roa_cli.dde.solve.Sink)
that keeps the arguments of every ``chunk`` and ``verdicts`` call, the samples cut to the
widest row's count. The client replays a batch's calls into the batch's real sink (a TrajectorySet):
:func:`merge` joins the records of the contiguous sub-slices a batch was split into, chunk by
chunk (the same k0), into the calls the engine makes for the whole batch in one process
(rows in batch order: the running rows of a slice stay in order, decided ones leave it), so
the sink hears exactly what it hears in-process and writes the same rows in the same order.
This rests on batch invariance (a row's numbers never depend on its batch-mates,
tests/dde/test_solve.py::test_batch_invariance).

When the sink is a trajectory set the samples do not travel: the worker :func:`keep` s its
record (each trajectory's samples together) and the client gathers only its :func:`shape`;
:func:`cut` merges the shapes and cuts the pieces the set would cut (roa_cli.store.pieces),
each task encodes its own (:func:`encode_kept`, on the worker), and :func:`finish` appends
the bytes and hands the set the verdict calls in order.
"""

from __future__ import annotations

import numpy as np


class Recorder:
    """Engine sink that records the calls (see the module docstring)."""

    def __init__(self):
        self.chunks: list[tuple] = []       # (k0, ids, counts, x (R, width, n), r (R, width))
        self.verdict_calls: dict[int, tuple] = {}   # k0 of the chunk they follow -> arguments

    def chunk(self, ids, k0, counts, x, r):
        counts = np.asarray(counts, dtype=np.int64).copy()
        width = int(counts.max()) if counts.size else 0
        # copies of the columns up to the widest row's count (the engine reuses its buffers;
        # rows decided in this chunk have fewer samples, their extra columns are never read)
        self.chunks.append((int(k0), np.asarray(ids, dtype=np.int64).copy(), counts,
                            x[:, :width].copy(), r[:, :width].copy()))

    def verdicts(self, ids, verdicts, t_decided, reasons, steps, rejected):
        k0 = self.chunks[-1][0] if self.chunks else 0
        self.verdict_calls[k0] = (np.asarray(ids, dtype=np.int64).copy(), list(verdicts),
                                  np.asarray(t_decided, dtype=float).copy(), list(reasons),
                                  np.asarray(steps, dtype=np.int64).copy(),
                                  np.asarray(rejected, dtype=np.int64).copy())

    def record(self) -> dict:
        """The picklable result of a task."""
        return {"chunks": self.chunks, "verdicts": self.verdict_calls}


def _joined(parts: list[np.ndarray]) -> np.ndarray:
    """Row blocks (R_i, w_i, ...) stacked into (sum R_i, max w_i, ...); columns beyond a
    block's width are left unset (a sink reads only up to counts[i], roa_cli.dde.solve.Sink)."""
    if len(parts) == 1:
        return parts[0]
    width = max(max(p.shape[1] for p in parts), 1)
    out = np.empty((sum(p.shape[0] for p in parts), width) + parts[0].shape[2:])
    at = 0
    for p in parts:
        out[at:at + p.shape[0], :p.shape[1]] = p
        at += p.shape[0]
    return out


def merge(records: list[dict]) -> list[tuple]:
    """The sink calls of a batch split into contiguous sub-slices (``records`` in slice order):
    a list of ("chunk", args) and ("verdicts", args), in the order the engine makes them
    (records of :func:`shape`: chunk calls with ids, k0 and counts only)."""
    by_k0: dict[int, list] = {}
    for rec in records:
        for item in rec["chunks"]:
            by_k0.setdefault(item[0], []).append(item)
    calls = []
    for k0 in sorted(by_k0):
        parts = by_k0[k0]
        ids = np.concatenate([p[1] for p in parts])
        counts = np.concatenate([p[2] for p in parts])
        if len(parts[0]) > 3:          # with the samples (a Recorder's record)
            x, r = _joined([p[3] for p in parts]), _joined([p[4] for p in parts])
            calls.append(("chunk", (ids, k0, counts, x, r)))
        else:                          # the shape of a kept record only
            calls.append(("chunk", (ids, k0, counts)))
        vs = [rec["verdicts"][k0] for rec in records if k0 in rec["verdicts"]]
        if vs:
            calls.append(("verdicts", (np.concatenate([v[0] for v in vs]),
                                       [s for v in vs for s in v[1]],
                                       np.concatenate([v[2] for v in vs]),
                                       [s for v in vs for s in v[3]],
                                       np.concatenate([v[4] for v in vs]),
                                       np.concatenate([v[5] for v in vs]))))
    return calls


def replay(calls: list[tuple], sink) -> None:
    """Hand the merged calls to ``sink``."""
    for kind, args in calls:
        if kind == "chunk":
            sink.chunk(*args)
        else:
            sink.verdicts(*args)


def decided(record: dict) -> int:
    """Rows a task decided (for the progress bar)."""
    return int(sum(v[0].size for v in record["verdicts"].values()))


def _copy_loop(x, r, counts, dst, X, R):
    """Row i's first counts[i] samples of x (rows, L, n) and r (rows, L) to X, R from
    dst[i]."""
    n = x.shape[2]
    for i in range(counts.shape[0]):
        d = dst[i]
        for k in range(counts[i]):
            for j in range(n):
                X[d + k, j] = x[i, k, j]
            R[d + k] = r[i, k]


def keep(record: dict) -> dict:
    """A Recorder's record as a worker keeps it until its pieces are encoded: every
    trajectory's samples contiguous (``x`` (S, n), ``r`` (S,), trajectory ``tids[i]`` (sorted)
    from row ``start[i]``, its first sample index ``kfirst[i]``) and the :func:`shape`."""
    from roa_cli.jit import jitted

    chunks = record["chunks"]
    decided = [v[0] for v in record["verdicts"].values()]
    row_ids = [c[1] for c in chunks]
    tids = np.unique(np.concatenate(row_ids + decided + [np.zeros(0, dtype=np.int64)]))
    sizes = [c[1].size for c in chunks]
    tix = np.searchsorted(tids, np.concatenate(row_ids)) if chunks else np.zeros(0, int)
    counts = np.concatenate([c[2] for c in chunks]) if chunks else np.zeros(0, np.int64)
    k0 = np.repeat(np.array([c[0] for c in chunks], dtype=np.int64), sizes)
    has = counts > 0
    total = np.bincount(tix[has], weights=counts[has], minlength=tids.size).astype(np.int64)
    kfirst = np.full(tids.size, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(kfirst, tix[has], k0[has])
    kend = np.zeros(tids.size, dtype=np.int64)
    np.maximum.at(kend, tix[has], k0[has] + counts[has])
    kfirst[total == 0] = -1
    if np.any((total > 0) & (kend - kfirst != total)):
        raise ValueError("internal: a trajectory's chunks are not contiguous")
    start = np.cumsum(total) - total
    dst = start[tix] + (k0 - kfirst[tix])
    n = chunks[0][3].shape[2] if chunks else 0
    x, r = np.empty((int(total.sum()), n)), np.empty(int(total.sum()))
    copy = jitted(_copy_loop) or _copy_loop
    at = 0
    for (_, _, c, cx, cr), size in zip(chunks, sizes):
        rows = slice(at, at + size)
        copy(np.ascontiguousarray(cx), np.ascontiguousarray(cr), np.maximum(c, 0), dst[rows],
             x, r)
        at += size
    return {"x": x, "r": r, "tids": tids, "start": start, "kfirst": kfirst,
            "shape": {"chunks": [c[:3] for c in chunks], "verdicts": record["verdicts"],
                      "tally": (tids, total) + _minima(r, start, total, kfirst)}}


def _minima(r, start, total, kfirst):
    """min_k r(t_k) of every trajectory and its first k, NaN never counting (inf and -1 for
    none), as TrajectorySet tracks them."""
    r_min = np.full(total.size, np.inf)
    k_min = np.full(total.size, -1, dtype=np.int64)
    for i in np.flatnonzero(total > 0):
        seg = r[start[i]:start[i] + total[i]]
        seg = np.where(np.isnan(seg), np.inf, seg)
        a = int(np.argmin(seg))
        if seg[a] < np.inf:
            r_min[i], k_min[i] = seg[a], kfirst[i] + a
    return r_min, k_min


def shape(kept: dict) -> dict:
    """What the client needs of a kept record to cut its pieces: the chunk calls' (k0, ids,
    counts), the verdict calls, and per trajectory (ids, samples, r_min, k_min)."""
    return kept["shape"]


def encode_kept(kept: dict, tids, k0, counts, quanta, rel, breaks, dt):
    """The pieces (tids, k0, counts) of a kept record, encoded (roa_cli.store.pieces)."""
    from roa_cli.store import pieces

    tids = np.asarray(tids, dtype=np.int64)
    idx = np.searchsorted(kept["tids"], tids)
    starts = kept["start"][idx] + (np.asarray(k0, dtype=np.int64) - kept["kfirst"][idx])
    return pieces.encode(kept["x"], kept["r"], starts, tids, k0, counts, quanta=quanta, rel=rel,
                         breaks=breaks, dt=dt)


def cut(shapes: list[dict], piece_starts):
    """The merged sink calls of a batch's tasks (their :func:`shape` in slice order) and the
    pieces (tids, k0, counts) the trajectory set cuts (its stretch starts ``piece_starts``),
    split by the task that holds their samples: (calls, [pieces of task 0, ...])."""
    from roa_cli.store.pieces import Planner

    calls = merge(shapes)
    owned = [s["tally"][0] for s in shapes]
    tids = np.concatenate(owned) if owned else np.zeros(0, dtype=np.int64)
    task = np.repeat(np.arange(len(owned)), [t.size for t in owned])
    planner = Planner(tids, piece_starts)
    for kind, args in calls:
        if kind == "chunk":
            planner.chunk(args[0], args[1], args[2])
        else:
            planner.verdicts(args[0])
    p_tids, p_k0, p_count = planner.pieces()
    order = np.argsort(tids, kind="stable")
    of = task[order[np.searchsorted(tids[order], p_tids)]] if p_tids.size else p_tids
    return calls, [(p_tids[of == i], p_k0[of == i], p_count[of == i])
                   for i in range(len(owned))]


def finish(sink, shapes: list[dict], encoded: list, calls: list[tuple]) -> None:
    """Append the tasks' encoded pieces to ``sink``'s trajectory set, then hand ``sink`` the
    verdict calls in the engine's order (each trajectory's row is assigned there)."""
    from roa_cli.store import pieces

    ts = pieces.target(sink)
    for s, enc in zip(shapes, encoded):
        pieces.append(ts, enc, *s["tally"])
    for kind, args in calls:
        if kind == "verdicts":
            sink.verdicts(*args)
