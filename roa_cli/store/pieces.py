"""Samples encoded where they were simulated (a dask worker, roa_cli.cluster), appended to a
trajectory set by the one process that writes the run file.

A trajectory set cuts each trajectory's samples into pieces by its staging rules
(TrajectorySet.chunk, _after_staging, _spill, verdicts): a piece at the verdict, one early when
a trajectory has buffered ``_FLUSH_SAMPLES``, and one of every buffered trajectory when the set
holds more than ``_BUDGET_SAMPLES``; an early piece ends at the last piece boundary its
samples reach (the rest stays buffered), except past twice the budget, where everything
buffered goes. The last rule depends on the batch-mates, so a worker
holding a few rows of a batch cannot apply it. The cut needs only the sink calls' ids and
counts, though: :class:`Planner` replays them (the client has them from every task of the
batch) and gives the pieces (trajectory, k0, count) the set would make. A worker then encodes
its rows' pieces (:func:`encode`, the codec's bytes, cut at breakpoints as _write_blocks
does) and the client appends the bytes as a block (:func:`append`, through
TrajectorySet.add_encoded). Each piece's bytes depend on its own samples only
(roa_cli.store.codec), so the file holds the pieces of the in-process run, byte for byte;
only their grouping into blocks differs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roa_cli.store import codec
from roa_cli.store import trajectories as tr


def target(sink):
    """The TrajectorySet ``sink`` writes into (the sink itself, or the ``tset`` of a wrapper
    that passes chunks on unchanged), or None."""
    for s in (sink, getattr(sink, "tset", None)):
        if isinstance(s, tr.TrajectorySet):
            return s
    return None


class Planner:
    """The pieces a fresh trajectory set's staging cuts from a batch (every trajectory of it
    decided in the end, as ``integrate`` does), from the ids and counts of the sink calls."""

    def __init__(self, ids, piece_starts):
        """``piece_starts``: the set's stretch starts (TrajectorySet._piece_starts), from
        which early pieces end on the boundaries an unspilled run cuts."""
        self.starts = np.asarray(piece_starts, dtype=np.int64)
        self.ids = np.unique(np.asarray(ids, dtype=np.int64))
        size = self.ids.size
        self.buffered = np.zeros(size, dtype=np.int64)
        self.first = np.zeros(size, dtype=np.int64)      # k0 of the first buffered sample
        self.live = 0
        self._out: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def _slots(self, ids) -> np.ndarray:
        ids = np.asarray(ids, dtype=np.int64)
        s = np.searchsorted(self.ids, ids)
        if ids.size and (s.max() >= self.ids.size or np.any(self.ids[s] != ids)):
            raise ValueError("internal: a sink call names a trajectory outside the batch")
        return s

    def chunk(self, ids, k0: int, counts) -> None:
        counts = np.asarray(counts, dtype=np.int64)
        rows = np.flatnonzero(counts > 0)
        if rows.size == 0:
            return
        s, c = self._slots(np.asarray(ids)[rows]), counts[rows]
        fresh = s[self.buffered[s] == 0]
        self.first[fresh] = int(k0)
        self.buffered[s] += c
        self.live += int(c.sum())
        full = s[self.buffered[s] >= tr._FLUSH_SAMPLES]
        if full.size:
            self._spill(full)
        if self.live > tr._BUDGET_SAMPLES:
            self._spill(np.flatnonzero(self.buffered > 0))
            if self.live > 2 * tr._BUDGET_SAMPLES:
                self._spill(np.flatnonzero(self.buffered > 0), whole=True)

    def verdicts(self, ids) -> None:
        self._spill(self._slots(ids), whole=True)

    def _spill(self, s: np.ndarray, whole: bool = False) -> None:
        s = s[self.buffered[s] > 0]
        take = self.buffered[s].copy()
        if not whole:        # an early piece ends at the last boundary its samples reach
            ends = tr._piece_floor(self.first[s] + take, self.starts)
            take = np.clip(ends - self.first[s], 0, take)
            s, take = s[take > 0], take[take > 0]
        if s.size:
            self._out.append((self.ids[s], self.first[s].copy(), take))
            self.live -= int(take.sum())
            self.buffered[s] -= take
            self.first[s] += take

    def pieces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(trajectory id, k0, count) of every piece cut so far, in the order cut."""
        if not self._out:
            return tuple(np.zeros(0, dtype=np.int64) for _ in range(3))
        return tuple(np.concatenate(v) for v in zip(*self._out))


@dataclass
class Encoded:
    """Pieces encoded by :func:`encode`: the planned pieces (``tids``, ``k0``, ``count``) and
    the stored ones they were cut into (``parent`` the planned piece of each, then the
    pieces/ columns), their bytes one after the other in ``data``."""

    tids: np.ndarray
    k0: np.ndarray
    count: np.ndarray
    parent: np.ndarray
    sub_k0: np.ndarray
    sub_count: np.ndarray
    nbytes: np.ndarray
    orders: np.ndarray
    rices: np.ndarray
    qexp: np.ndarray
    data: np.ndarray


def encode(x, r, starts, tids, k0, counts, *, quanta, rel, breaks, dt) -> Encoded:
    """Encode the planned pieces (trajectory ``tids[p]``'s samples k0[p] .. k0[p] + counts[p]
    - 1, rows starts[p] .. of the states x (S, n) and r (S,)) as the set with ``quanta``,
    ``rel``, ``breaks`` and output step ``dt`` encodes them (TrajectorySet._write_blocks)."""
    starts, k0, counts = (np.asarray(v, dtype=np.int64) for v in (starts, k0, counts))
    parent, sub_k0, sub_count, _ = tr._cut(counts, k0, breaks, dt)
    rows = starts[parent] + (sub_k0 - k0[parent])
    data, orders, rices, qexp, nbytes = codec.encode(x, r, rows, sub_count, quanta, rel)
    return Encoded(np.asarray(tids, dtype=np.int64), k0, counts, parent, sub_k0, sub_count,
                   nbytes, orders, rices, qexp, data)


def append(ts, enc: Encoded, ids, n_samples, r_min, k_min) -> None:
    """Give ``ts`` the trajectories ``ids``' sample counts and r minima (before their
    verdicts reach it) and the pieces ``enc`` as a new block, written by the background
    writer; their pieces/ rows follow at the set's next flush, as its own pieces' do."""
    file, samples = ts.g.file, ts.samples

    def write(block: int):
        tr.write_block(samples, file, block, enc.data)
        starts = np.cumsum(enc.nbytes) - enc.nbytes
        return (enc.parent, enc.sub_k0, enc.sub_count,
                np.full(enc.parent.size, block, dtype=np.int64), starts, enc.nbytes,
                enc.orders, enc.rices, enc.qexp)

    ts.add_encoded(ids, n_samples, r_min, k_min,
                   (enc.tids, enc.k0, enc.count, write) if enc.tids.size else None)
