"""Trajectory sets: what the engine delivers in chunks comes back whole from the file."""

import h5py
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
