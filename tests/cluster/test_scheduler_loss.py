"""A scheduler killed in the middle of `roa scan --scheduler`: the command ends with one line
and exit code 1, the file keeps every finished round, and `roa scan --resume` in-process
ends with the file of an uninterrupted in-process scan."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

pytest.importorskip("distributed", reason="the cluster tests need dask.distributed "
                    "(pip install -e '.[test]' installs it)")

from tests.cluster.compare import differences, pieces  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SCAN = [str(BIN / "roa"), "scan", str(ROOT / "studies" / "swing.yaml"), "--families",
        "constant", "--rays", "4", "--t-end", "60", "--quiet"]
ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1")


def _rounds(path) -> int:
    try:
        with h5py.File(path, "r", locking=False) as f:
            return int(f["scan"].attrs.get("rounds_completed", 0))
    except (OSError, KeyError):
        return 0


def _address(path: Path, timeout=60.0) -> str:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if path.exists():
            try:
                return json.loads(path.read_text())["address"]
            except (ValueError, KeyError):
                pass
        time.sleep(0.1)
    raise AssertionError("the scheduler did not start")


def test_lost_scheduler_then_resume_in_process(tmp_path):
    ref = tmp_path / "ref.h5"
    subprocess.run(SCAN + ["-o", str(ref)], check=True, env=ENV, capture_output=True)
    sfile = tmp_path / "scheduler.json"
    sched = subprocess.Popen([str(BIN / "dask"), "scheduler", "--scheduler-file", str(sfile),
                              "--port", "0", "--no-dashboard"], env=ENV,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = None
    try:
        addr = _address(sfile)
        workers = subprocess.Popen([str(BIN / "dask"), "worker", addr, "--nworkers", "2",
                                    "--nthreads", "1", "--no-dashboard"], env=ENV,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        run = tmp_path / "run.h5"
        scan = subprocess.Popen(SCAN + ["-o", str(run), "--scheduler", addr], env=ENV,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        t0 = time.monotonic()
        while _rounds(run) < 2 and scan.poll() is None and time.monotonic() - t0 < 300:
            time.sleep(0.05)
        assert scan.poll() is None, scan.communicate()
        sched.send_signal(signal.SIGKILL)
        out, err = scan.communicate(timeout=120)
    finally:
        for p in (sched, workers):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                p.wait(timeout=30)
    assert scan.returncode == 1, err
    lines = [s for s in err.splitlines() if s.strip() and "t_end = 60 may be too short" not in s]
    assert len(lines) == 1 and "lost the dask scheduler" in lines[0], err
    kept = _rounds(run)
    assert kept >= 2
    res = subprocess.run(SCAN + ["-o", str(run), "--resume"], env=ENV, capture_output=True,
                         text=True)
    assert res.returncode == 0, res.stderr
    assert differences(ref, run) == []
    assert pieces(ref) == pieces(run)
