"""Trajectory sets: what the engine delivers in chunks comes back whole from the file."""

import h5py
import pytest
import numpy as np

from roa_cli.store.trajectories import SampleReader, TrajectorySet, read_index


def test_chunks_in_pieces_read_back_whole(tmp_path):
    with h5py.File(tmp_path / "t.h5", "w") as f:
        ts = TrajectorySet(f.create_group("set"), n=2, m=1, output_step=0.5,
                           states=("a", "b"), params=("p",))
        ids = np.array([10, 11])
        ts.expect(ids, [[1.0], [2.0]], [1.0, 2.0], [0, 0], [0, 1], [0, 0], [1.0, 2.0])
        x = np.arange(2 * 3 * 2, dtype=float).reshape(2, 3, 2)
        r = np.arange(6, dtype=float).reshape(2, 3)
        ts.chunk(ids, 0, np.array([3, 3]), x, r)
        ts.verdicts(ids[1:], ["diverged"], np.array([1.2]), ["big"], np.array([5]), np.array([1]))
        ts.chunk(ids[:1], 3, np.array([2]), x[:1, :2] + 100, r[:1, :2] + 100)
        ts.flush()
        ts.verdicts(ids[:1], ["converged"], np.array([2.0]), ["small"], np.array([7]),
                    np.array([0]))
        ts.flush()
    with h5py.File(tmp_path / "t.h5", "r") as f:
        g = f["set"]
        idx = read_index(g)
        assert list(idx.verdict) == ["diverged", "converged"]
        assert list(idx.norm) == [2.0, 1.0]
        rd = SampleReader(g)
        t, xs, rs = rd.samples(1)      # the converged one (row 1), 5 samples in two pieces
        assert np.allclose(t, [0, 0.5, 1.0, 1.5, 2.0])
        assert np.allclose(xs[:3], x[0]) and np.allclose(xs[3:], x[0, :2] + 100)
        assert np.allclose(rs, np.concatenate([r[0], r[0, :2] + 100]))
        t0, x0, _ = rd.samples(0)
        assert np.allclose(x0, x[1]) and t0.size == 3
        assert list(g["traj/n_samples"][...]) == [3, 5]


def test_early_spill_of_long_trajectories(tmp_path, monkeypatch):
    import roa_cli.store.trajectories as T

    monkeypatch.setattr(T, "_FLUSH_SAMPLES", 4)
    monkeypatch.setattr(T, "_PIECE_MAX", 4)          # early spills end on piece boundaries
    with h5py.File(tmp_path / "t.h5", "w") as f:
        ts = TrajectorySet(f.create_group("set"), n=1, m=1, output_step=1.0)
        ids = np.array([0])
        ts.expect(ids, [[0.0]], [0.0], [0], [0], [0], [0.0])
        for k in range(5):
            ts.chunk(ids, 3 * k, np.array([3]), np.full((1, 3, 1), float(k)), np.zeros((1, 3)))
            ts.flush()          # a round boundary before the verdict: pieces without a row yet
        ts.verdicts(ids, ["escaped"], np.array([14.0]), ["r"], np.array([1]), np.array([0]))
        ts.flush()
    with h5py.File(tmp_path / "t.h5", "r") as f:
        t, x, _ = SampleReader(f["set"]).samples(0)
        assert np.allclose(t, np.arange(15))
        assert np.allclose(x[:, 0], np.repeat(np.arange(5.0), 3))
        assert f["set/traj/n_samples"][0] == 15


def _stored_pieces(path, chunks, flush_at, monkeypatch):
    """One trajectory (x = exp(-t / 40) sin t: a relative quantum that changes from piece to
    piece) staged in chunks of the given lengths, spilling early at ``flush_at`` samples,
    pieces of at most 64; returns its pieces' rows and its decoded samples."""
    import roa_cli.store.trajectories as T

    monkeypatch.setattr(T, "_FLUSH_SAMPLES", flush_at)
    monkeypatch.setattr(T, "_PIECE_MAX", 64)
    t = np.arange(sum(chunks)) * 0.1
    x = (np.exp(-t / 40) * np.sin(t) + 2.0)[:, None]
    with h5py.File(path, "w") as f:
        ts = TrajectorySet(f.create_group("set"), n=1, m=1, output_step=0.1, rtol=1e-6,
                           atol=1e-12, breaks=[0.0, 3.05, 7.0])
        ids = np.array([0])
        ts.expect(ids, [[0.0]], [0.0], [0], [0], [0], [0.0])
        k = 0
        for c in chunks:
            ts.chunk(ids, k, np.array([c]), x[None, k:k + c].copy(), np.abs(x[None, k:k + c, 0]))
            ts.flush()
            k += c
        ts.verdicts(ids, ["converged"], np.array([t[-1]]), ["r"], np.array([1]), np.array([0]))
        ts.flush()
    with h5py.File(path, "r") as f:
        pc = f["set/pieces"]
        live = pc["traj"][...] >= 0
        rows = sorted(zip(pc["k0"][live], pc["count"][live], map(tuple, pc["qexp"][live]),
                          map(tuple, pc["order"][live])))
        return rows, SampleReader(f["set"]).samples(0)


def test_pieces_do_not_depend_on_when_buffers_spill(tmp_path, monkeypatch):
    """Early spills end on the boundaries of the pieces a run without them stores: the same
    pieces, quanta and decoded samples whatever the chunks and the spill threshold (a
    resumed run fills its buffers otherwise)."""
    ref, (t0, x0, r0) = _stored_pieces(tmp_path / "a.h5", [700], 10 ** 6, monkeypatch)
    assert len({q for _, _, q, _ in ref}) > 1          # the quanta differ between pieces
    for chunks, flush_at in (([37] * 18 + [34], 50), ([100] * 7, 130), ([1] * 90 + [610], 5)):
        got, (t, x, r) = _stored_pieces(tmp_path / "b.h5", chunks, flush_at, monkeypatch)
        assert got == ref
        assert np.array_equal(x, x0) and np.array_equal(r, r0) and np.array_equal(t, t0)


def test_interrupted_round_leaves_no_pieces_for_reused_rows(tmp_path, monkeypatch):
    """Pieces written mid-round for a decided but unflushed trajectory must not attach to the
    row a later append gives to another trajectory."""
    import roa_cli.store.trajectories as T

    monkeypatch.setattr(T, "_FLUSH_SAMPLES", 2)
    path = tmp_path / "t.h5"
    with h5py.File(path, "w") as f:
        ts = TrajectorySet(f.create_group("set"), n=1, m=1, output_step=1.0)
        ids = np.arange(3)
        ts.expect(ids, [[0.0]] * 3, [0.0] * 3, [0] * 3, [0] * 3, [0] * 3, [0.0] * 3)
        ts.chunk(ids, 0, np.array([4, 4, 4]), np.full((3, 4, 1), 7.0), np.zeros((3, 4)))
        ts.verdicts(ids[:1], ["diverged"], np.array([3.0]), ["x"], np.array([1]), np.array([0]))
        ts._write_pieces()          # pieces reach the file, the index row does not: interrupt
    with h5py.File(path, "a") as f:
        ts = TrajectorySet(f["set"], n=1, m=1, output_step=1.0)
        assert ts.count == 0
        ids = np.array([0])
        ts.expect(ids, [[1.0]], [1.0], [0], [0], [0], [0.0])
        ts.chunk(ids, 0, np.array([2]), np.full((1, 2, 1), 1.0), np.zeros((1, 2)))
        ts.verdicts(ids, ["converged"], np.array([1.0]), ["y"], np.array([1]), np.array([0]))
        ts.flush()
    with h5py.File(path, "r") as f:
        t, x, _ = SampleReader(f["set"]).samples(0)
        assert np.allclose(x[:, 0], [1.0, 1.0]) and t.size == 2
        assert f["set/traj/n_samples"][0] == 2


def _drive(path, monkeypatch, flush_samples, budget, write_samples, compiled=True, seed=0):
    """Random batches delivered as the engine does (ragged chunks, verdicts in any order,
    flushes between and inside batches) to a TrajectorySet and to the engine's in-memory
    Collector; returns the collector's trajectories by batch id and the rows by batch id."""
    import roa_cli.store.trajectories as T
    from roa_cli.dde.solve import Collector

    monkeypatch.setattr(T, "_FLUSH_SAMPLES", flush_samples)
    monkeypatch.setattr(T, "_BUDGET_SAMPLES", budget)
    monkeypatch.setattr(T, "_WRITE_SAMPLES", write_samples)
    monkeypatch.setattr(T, "_POOL_MIN", min(write_samples, 1 << 16))   # small: compactions
    if not compiled:
        monkeypatch.setattr(T, "jitted", lambda fn: None)     # the numpy copies
    rng = np.random.default_rng(seed)
    n, L = 2, 7
    col = Collector(n, 0.5)
    rows = {}
    with h5py.File(path, "w") as f:
        ts = TrajectorySet(f.create_group("set"), n=n, m=1, output_step=0.5)
        next_id = 100
        for batch in range(4):
            B = int(rng.integers(1, 9))
            ids = next_id + np.arange(B)
            next_id += B + 3
            ts.expect(ids, ids[:, None] * 1.0, ids * 0.5, [batch] * B, [-1] * B, [batch] * B,
                      [1.0] * B)
            live = ids.copy()
            k0 = 0
            while live.size:
                done = rng.random(live.size) < 0.25
                if k0 > 60:
                    done[:] = True
                # running rows deliver the whole chunk, decided ones up to their verdict
                counts = np.where(done, rng.integers(0, L + 1, live.size), L)
                x = rng.normal(size=(live.size, L + 2, n))
                r = rng.normal(size=(live.size, L + 2))
                ts.chunk(live, k0, counts, x, r)
                col.chunk(live, k0, counts, x, r)
                if done.any():
                    d = live[done]
                    v = [["converged", "diverged", "escaped"][int(i) % 3] for i in d]
                    args = (d, v, d * 0.25, [f"why {i}" for i in d], d * 2, d % 5)
                    ts.verdicts(*args)
                    col.verdicts(*args)
                    live = live[~done]
                if rng.random() < 0.3:
                    ts.flush()
                k0 += L
            ts.flush()
            rows.update({int(t): ts.rows[int(t)] for t in ids})
            assert ts.index().norm.size == ts.count
    return {tr.id: tr for tr in col.trajectories()}, rows


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("limits", [(1 << 15, 1 << 22, 1 << 20), (5, 40, 3), (9, 25, 64),
                                    (50, 200, 8)])
def test_every_trajectory_reads_back_as_delivered(tmp_path, monkeypatch, limits, compiled):
    """Ragged chunks, early pieces of long trajectories (small per-trajectory and global
    buffers), writes of every size, flushes mid-batch: each stored trajectory is exactly what
    the engine delivered (samples bit for bit, t = k * output_step), its index row its
    metadata, its pieces contiguous and pointing at it; no piece is left provisional."""
    path = tmp_path / "t.h5"
    ref, rows = _drive(path, monkeypatch, *limits, compiled=compiled)
    with h5py.File(path, "r") as f:
        g = f["set"]
        idx = read_index(g)
        rd = SampleReader(g)
        assert len(idx) == len(ref) and np.all(rd.traj >= 0)
        for tid, tr in ref.items():
            row = rows[tid]
            t, x, r = rd.samples(row)
            q = g.attrs["quanta"]           # the codec's grid: error at most half a quantum
            assert np.all(np.abs(x - tr.x) <= q[:-1] / 2)
            ok = np.isnan(tr.r) | (np.abs(r - tr.r) <= np.abs(tr.r) * q[-1] / 2 * 1.001)
            assert np.all(ok)                # r: log r on the grid, relative error
            np.testing.assert_array_equal(t, tr.t)
            assert (idx.verdict[row], idx.reason[row], idx.t_decided[row], idx.steps[row],
                    idx.rejected[row]) == (tr.verdict, tr.reason, tr.t_decided, tr.steps,
                                           tr.rejected)
            assert idx.norm[row] == tid * 0.5 and idx.p[row, 0] == tid
            assert g["traj/n_samples"][row] == tr.x.shape[0]
            mine = np.flatnonzero(rd.traj == row)
            k0, count = rd.k0[mine], rd.count[mine]
            order = np.argsort(k0)
            assert np.all(k0[order][1:] == (k0 + count)[order][:-1])    # no gaps, no overlap


def test_in_memory_index_is_the_file_index(tmp_path):
    """TrajectorySet.index(): the rows already in the file (a re-run onto it) and every row
    flushed since, with the dtypes and values read_index gives."""
    path = tmp_path / "t.h5"
    for run in range(2):
        with h5py.File(path, "a") as f:
            g = f.require_group("set")
            ts = TrajectorySet(g, n=1, m=2, output_step=1.0)
            for b in range(3):
                ids = np.arange(4) + 10 * b
                ts.expect(ids, np.arange(8.0).reshape(4, 2) + b, ids * 0.1, [run] * 4,
                          [3, -1, 2, 7], [b] * 4, ids * 0.3)
                ts.chunk(ids, 0, np.array([2, 0, 1, 2]), np.ones((4, 2, 1)), np.ones((4, 2)))
                ts.verdicts(ids, ["converged", "escaped", "diverged", "undecided"],
                            ids * 1.0, ["a", "b", "c", "d"], ids, ids)
                ts.flush(durable=False)
                mem, disk = ts.index(), read_index(g)
                for name in ("p", "norm", "verdict", "reason", "t_decided", "pass_", "ray",
                             "round", "modulus", "steps", "rejected", "r_min", "k_min"):
                    a, b_ = getattr(mem, name), getattr(disk, name)
                    assert a.dtype == b_.dtype
                    np.testing.assert_array_equal(a, b_)
            assert len(ts.index()) == 12 * (run + 1)
