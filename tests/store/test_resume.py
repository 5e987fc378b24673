"""kill -9 at random moments, then `roa check` and `--resume`: the resumed file equals that
of a run never stopped (tests/runfiles.py compares them); `roa check --repair` reclaims the
space nothing points to and keeps every result (docs/hdf5-layout.md, Durability)."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest

from tests.runfiles import differences, kill_check_resume, run_roa
from tests.store.test_durability import ROOT, SCAN

SWING = ROOT / "studies" / "swing.yaml"
SWEEP = ["sweep", SWING, "--values", "18,20,21", "--rays", "3", "--half-rays", "--t-end",
         "200", "--quiet"]


def _timed(args):
    t0 = time.monotonic()
    res = run_roa(args)
    assert res.returncode == 0, res.stderr
    return time.monotonic() - t0


@pytest.fixture(scope="module")
def scan_ref(tmp_path_factory):
    path = tmp_path_factory.mktemp("scan") / "ref.h5"
    return path, _timed([*SCAN, "-o", path])


def test_kill_9_then_resume_secondary(tmp_path, scan_ref):
    scan, _ = scan_ref
    ref = tmp_path / "ref.h5"
    shutil.copy(scan, ref)
    wall = _timed(["secondary", ref, "--quiet"])
    out = tmp_path / "k.h5"
    shutil.copy(scan, out)
    info = kill_check_resume(["secondary", out, "--quiet"], out, ref,
                             np.random.default_rng(191).uniform(0.5, 0.9) * wall)
    assert info["outcome"] != "finished"


def test_kill_9_during_the_tight_verification_then_resume(tmp_path, scan_ref):
    """Killed as soon as /secondary/verify_tight (simulations at rtol, atol / 10) holds a
    row: the resumed set's samples are those of a run never stopped (its quanta follow
    the tightened tolerances in both)."""
    import os
    import signal
    import subprocess

    import h5py

    from roa_cli.store.check import check_file
    from tests.runfiles import ROA

    scan, _ = scan_ref
    ref = tmp_path / "ref.h5"
    shutil.copy(scan, ref)
    _timed(["secondary", ref, "--quiet"])
    out = tmp_path / "k.h5"
    shutil.copy(scan, out)
    p = subprocess.Popen([ROA, "secondary", str(out), "--quiet"], stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL,
                         env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    rows = 0
    while p.poll() is None and rows == 0:
        time.sleep(0.05)
        try:
            with h5py.File(out, "r", locking=False) as f:
                ds = f.get("secondary/verify_tight/traj/norm")
                rows = 0 if ds is None else ds.shape[0]
        except (OSError, KeyError):       # (read between two flushes)
            pass
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert rows > 0 and p.returncode == -signal.SIGKILL    # killed in the tight verification
    assert check_file(str(out))["ok"]
    res = run_roa(["secondary", out, "--quiet", "--resume"])
    assert res.returncode == 0, res.stderr
    assert not differences(out, ref)


def test_kill_9_then_resume_a_sweep_and_repair(tmp_path):
    ref = tmp_path / "ref.h5"
    wall = _timed([*SWEEP, "-o", ref])
    for i, d in enumerate(np.random.default_rng(192).uniform(0.2, 0.9, 2) * wall):
        out = tmp_path / f"w{i}.h5"
        info = kill_check_resume([*SWEEP, "-o", out], out, ref, d)
        assert not (tmp_path / f"w{i}.h5.runs").exists()    # the value in progress: removed
    # the space the rewritten /sweep groups gave up is reclaimed, every result kept
    res = run_roa(["check", out, "--repair", "--json"])
    assert res.returncode == 0, res.stderr
    import json

    rep = json.loads(res.stdout)["repaired"]
    assert rep["bytes_after"] < rep["bytes_before"] == info["resumed_bytes"]
    assert not differences(out, ref)


def test_resume_refuses_another_study_or_nothing_to_resume(tmp_path, scan_ref):
    import h5py

    from roa_cli.store.schema import array_crc, text_crc

    scan, _ = scan_ref
    out = tmp_path / "w.h5"
    r = run_roa([*SWEEP, "-o", out, "--resume"])
    assert r.returncode == 2 and "no stopped sweep to resume" in r.stderr
    r = run_roa(["secondary", scan, "--resume"])
    assert r.returncode == 2 and "no stopped secondary run to resume" in r.stderr
    missing = tmp_path / "none.h5"                 # refused, and no file is left behind
    r = run_roa([*SCAN, "-o", missing, "--resume"])
    assert r.returncode == 2 and "no stopped scan to resume" in r.stderr
    assert not missing.exists()
    # a stopped sweep resumed with another study (another damping 'a'): refused, naming the
    # section that differs
    one = [*SWEEP[:3], "20", *SWEEP[4:]]
    assert run_roa([*one, "-o", out]).returncode == 0
    with h5py.File(out, "a") as f:
        f["sweep/done"][...] = 0
        f["sweep/done"].attrs["crc32"] = array_crc(f["sweep/done"][()])
        f["sweep/status"][...] = ["pending"] * f["sweep/status"].shape[0]
        f["sweep/status"].attrs["crc32"] = text_crc(["pending"] * f["sweep/status"].shape[0])
    other = tmp_path / "other.yaml"
    other.write_text(SWING.read_text().replace("a: 0.05 ", "a: 0.06 "))
    r = run_roa(["sweep", other, *one[2:], "-o", out, "--resume"])
    assert r.returncode == 2 and "--resume continues the stopped run" in r.stderr, r.stderr
    assert "system section" in r.stderr and "Traceback" not in r.stderr
    r = run_roa([*SWEEP[:3], "18,20", *SWEEP[4:], "-o", out, "--resume"])
    assert r.returncode == 2 and "values" in r.stderr, r.stderr


def test_repair_reclaims_orphan_pieces(tmp_path, scan_ref):
    """A stopped run's pieces of trajectories never decided (written here as a kill leaves
    them: samples in a block, pieces/ rows with a provisional id) and the blocks that hold
    them: `roa check --repair` gives their bytes back; every row reads as before."""
    import json

    import h5py

    from roa_cli.store.check import check_file
    from roa_cli.store.blocks import orphan_bytes
    from roa_cli.store.trajectories import TrajectorySet

    scan, _ = scan_ref
    out = tmp_path / "o.h5"
    shutil.copy(scan, out)
    with h5py.File(out, "a") as f:
        g = f["scan/cos"]
        ts = TrajectorySet(g, n=2, m=len(g.attrs["params"]), output_step=g.attrs["output_step"])
        ids = np.array([10 ** 6, 10 ** 6 + 1])
        ts.expect(ids, np.zeros((2, ts.m)), [1.0, 1.0], [9, 9], [0, 0], [0, 0], [1.0, 1.0])
        t = np.arange(900) * 0.05
        x = np.stack([np.column_stack((np.sin(t), np.cos(t)))] * 2)
        ts.chunk(ids, 0, np.array([900, 900]), x, np.ones((2, 900)))
        ts._spill(np.arange(ts._slots.tids.size), final=True)     # gathered, no verdict
        ts.flush()
        assert orphan_bytes(g) > 0
    before = check_file(str(out))
    assert before["ok"]
    assert before["trajectory_sets"]["/scan/cos"]["orphan_pieces"] > 0
    res = run_roa(["check", out, "--repair", "--json"])
    assert res.returncode == 0, res.stderr
    rep = json.loads(res.stdout)
    assert rep["repaired"]["bytes_after"] < rep["repaired"]["bytes_before"]
    after = check_file(str(out))
    assert after["ok"]
    for summary in after["trajectory_sets"].values():
        assert summary["orphan_pieces"] == summary["unreferenced_block_bytes"] == 0
    with h5py.File(out, "r") as f:
        assert orphan_bytes(f["scan/cos"]) == 0
    assert not differences(out, scan)
