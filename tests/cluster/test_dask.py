"""Scans, sweeps and secondary runs on a local dask cluster of 2 worker processes give the
run files of the in-process runs (issue 21): star, grid and random schemes, a worker killed
in the middle of a task. The lost scheduler is in test_scheduler_loss.py."""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed", reason="the cluster tests need dask.distributed "
                    "(pip install -e '.[test]' installs it)")

from roa_cli.cluster.dask import DaskExecutor  # noqa: E402
from roa_cli.scan.run import run_scan  # noqa: E402
from roa_cli.secondary import run_secondary  # noqa: E402
from roa_cli.study.load import load_study  # noqa: E402
from roa_cli.sweep import run_sweep  # noqa: E402
from tests.cluster.compare import differences, pieces  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SHORT = {"t_end": 60.0}


@pytest.fixture(scope="module")
def cluster():
    ex = DaskExecutor(workers=2, task_rows=16)
    yield ex
    ex.close()


@pytest.fixture(scope="module")
def swing():
    return load_study(str(ROOT / "studies" / "swing.yaml"))


def _scan_both(tmp_path, cluster, study, **kw):
    a, b = tmp_path / "inprocess.h5", tmp_path / "cluster.h5"
    ra = run_scan(study, a, solver_overrides=SHORT, **kw)
    rb = run_scan(study, b, solver_overrides=SHORT, executor=cluster, **kw)
    assert differences(a, b) == []
    assert pieces(a) == pieces(b)           # encoded on the workers: the same bytes
    assert ra.to_json()["families"] == rb.to_json()["families"]
    return a, ra


def test_star_scan_is_the_in_process_scan(tmp_path, cluster, swing):
    _, res = _scan_both(tmp_path, cluster, swing, families=["constant", "cos"], rays=6)
    assert res.rounds > 3 and res.R_hat is not None


def test_grid_scan_in_several_rounds(tmp_path, cluster, swing):
    study = dataclasses.replace(swing, scan=dataclasses.replace(swing.scan, batch=30))
    _, res = _scan_both(tmp_path, cluster, study, families=["constant"], scheme="grid",
                        grid={"p1": (-1.5, 1.5, 9), "p2": (-1.5, 1.5, 9)})
    assert res.rounds == 3 and res.trajectories == 81


def test_random_scan_and_its_basin_stability(tmp_path, cluster, swing):
    study = dataclasses.replace(swing, scan=dataclasses.replace(swing.scan, samples=50,
                                                                batch=20))
    _, res = _scan_both(tmp_path, cluster, study, families=["constant", "sin"],
                        scheme="random")
    assert res.rounds == 5 and "basin_stability" in res.extra


def test_secondary_is_the_in_process_secondary(tmp_path, cluster, swing):
    src = tmp_path / "scan.h5"
    run_scan(swing, src, families=["constant"], rays=4, solver_overrides=SHORT)
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    shutil.copy(src, a)
    shutil.copy(src, b)
    ra = run_secondary(a, refine=True, max_rounds=3)
    rb = run_secondary(b, refine=True, max_rounds=3, executor=cluster)
    assert ra.simulated == rb.simulated > 4
    assert differences(a, b) == []
    assert pieces(a) == pieces(b)


def test_sweep_is_the_in_process_sweep(tmp_path, cluster, swing):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    kw = dict(values=(8.0, 20.0), rays=3, half_rays=True, solver_overrides=SHORT,
              secondary=True)
    ra = run_sweep(swing, str(a), **kw)
    rb = run_sweep(swing, str(b), executor=cluster, **kw)
    assert [p.R_hat for p in ra.points] == [p.R_hat for p in rb.points]
    assert any(p.R_hat is not None for p in ra.points)
    assert differences(a, b) == []
    assert pieces(a) == pieces(b)


def test_a_worker_killed_mid_task_changes_nothing(tmp_path, cluster, swing):
    """SIGKILL to a worker process while it runs a task: the scheduler runs the task again
    elsewhere, the client replays it once; the file is the in-process one."""
    client = cluster.client
    killed = []

    def killer():
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120 and not killed:
            busy = {w: keys for w, keys in client.processing().items() if keys}
            if busy:
                addr = sorted(busy)[0]
                try:
                    pid = client.run(os.getpid, workers=[addr])[addr]
                except (OSError, KeyError):        # gone in between: try again
                    continue
                os.kill(pid, signal.SIGKILL)
                killed.append((addr, pid))
                return
            time.sleep(0.05)

    a, b = tmp_path / "inprocess.h5", tmp_path / "cluster.h5"
    kw = dict(families=["constant", "cos"], rays=6, solver_overrides=SHORT)
    run_scan(swing, a, **kw)
    th = threading.Thread(target=killer)
    th.start()
    run_scan(swing, b, executor=cluster, **kw)
    th.join()
    assert killed, "no task was seen running"
    assert differences(a, b) == [], killed
    assert pieces(a) == pieces(b)
    # the nanny starts a new worker; the cluster goes on with both
    t0 = time.monotonic()
    while len(client.scheduler_info()["workers"]) < 2 and time.monotonic() - t0 < 180:
        time.sleep(0.2)
    assert len(client.scheduler_info()["workers"]) == 2, client.scheduler_info()["workers"]
