"""The background writer: sample writes off the caller's thread, in order, errors not lost."""

import threading
import time

import h5py
import numpy as np
import pytest

import roa_cli.store.trajectories as T
from roa_cli.errors import StoreWriteError
from roa_cli.store import writer
from roa_cli.store.runfile import open_run
from roa_cli.store.trajectories import SampleReader, TrajectorySet, read_index
from roa_cli.study.load import load_study


def _one_trajectory(ts, tid, k, value):
    ids = np.array([tid])
    ts.expect(ids, [[float(tid)]], [1.0], [0], [0], [0], [1.0])
    ts.chunk(ids, 0, np.array([k]), np.full((1, k, 2), value), np.full((1, k), value))
    ts.verdicts(ids, ["converged"], np.array([1.0]), ["r small"], np.array([1]), np.array([0]))


def test_writes_run_in_the_writer_thread_in_order(monkeypatch):
    seen = []

    def job(i):
        time.sleep(0.01 * (3 - i))      # later jobs are quicker: order is still kept
        seen.append((i, threading.current_thread().name))

    for i in range(3):
        writer.submit(job, i)
    writer.drain()
    assert [i for i, _ in seen] == [0, 1, 2]
    assert all(name.startswith("roa-writer") for _, name in seen)
    assert threading.current_thread().name not in {name for _, name in seen}


def test_many_background_writes_read_back_whole(tmp_path, monkeypatch):
    monkeypatch.setattr(T, "_WRITE_SAMPLES", 5)     # a background write after every verdict
    with h5py.File(tmp_path / "t.h5", "w") as f:
        ts = TrajectorySet(f.create_group("set"), n=2, m=1, output_step=1.0)
        for tid in range(20):
            _one_trajectory(ts, tid, 3 + tid, float(tid))
        ts.flush()
    with h5py.File(tmp_path / "t.h5", "r") as f:
        g = f["set"]
        rd = SampleReader(g)
        assert len(read_index(g)) == 20
        for row in range(20):
            t, x, r = rd.samples(row)
            assert t.size == 3 + row
            q = g.attrs["quanta"][-1]               # log r on its grid: relative error
            assert np.all(x == float(row)) and np.allclose(r, float(row), rtol=q, atol=0)


def test_a_failed_background_write_raises_at_flush_and_indexes_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(T, "_WRITE_SAMPLES", 1)
    calls = []

    def broken(self, x, r, counts, k0s, first):
        calls.append(threading.current_thread().name)
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(TrajectorySet, "_write_blocks", broken)
    with h5py.File(tmp_path / "t.h5", "w") as f:
        ts = TrajectorySet(f.create_group("set"), n=2, m=1, output_step=1.0)
        _one_trajectory(ts, 0, 4, 1.0)       # its write is submitted here, fails in the thread
        with pytest.raises(StoreWriteError, match="disk full"):
            ts.flush()
        assert f["set/pieces/traj"].shape[0] == 0      # no piece points at missing samples
    assert calls and calls[0].startswith("roa-writer")


def test_open_run_waits_for_pending_writes_before_closing(tmp_path):
    study = load_study("studies/scalar_tau1.yaml")
    path = tmp_path / "run.h5"
    done = []
    with open_run(path, study) as f:
        ds = f.create_dataset("slow", shape=(4,), dtype="f8")

        def slow():
            time.sleep(0.2)
            ds[...] = 7.0
            done.append(True)
        writer.submit(slow)
    assert done == [True]
    with h5py.File(path, "r") as f:
        assert np.all(f["slow"][...] == 7.0)
