"""``roa check RUN.h5``: a whole file passes and says what it holds; damage is found."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from roa_cli.scan.run import run_scan
from roa_cli.study.load import load_study


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("check") / "run.h5"
    run_scan(load_study("studies/scalar_tau1.yaml"), path, families=["constant", "jump"],
             backend="numpy")
    return path


def test_a_whole_file_passes_and_reports_its_sets(roa, run_file):
    res = roa("check", run_file, "--json")
    assert res.exit_code == 0, res.stderr
    out = res.json
    assert out["ok"] and out["closed_cleanly"] and not out["being_written"]
    assert out["schema"] == "roa-run/4" and out["groups"] == ["scan"]
    with h5py.File(run_file, "r") as f:
        for fam in ("constant", "jump"):
            s = out["trajectory_sets"][f"/scan/{fam}"]
            assert s["trajectories"] == f[f"scan/{fam}/traj/norm"].shape[0]
            assert s["samples"] == s["decoded_samples"] == f[f"scan/{fam}/traj/n_samples"][...].sum()
            assert s["orphan_pieces"] == 0
    text = roa("check", run_file)
    assert text.exit_code == 0 and text.stdout.strip().endswith("ok")


def test_a_damaged_block_and_a_broken_table_are_found(roa, run_file, tmp_path):
    path = tmp_path / "bad.h5"
    path.write_bytes(run_file.read_bytes())
    with h5py.File(path, "r+") as f:
        g = f["scan/constant"]
        g["traj/n_samples"][0] = g["traj/n_samples"][0] + 1     # a table that lies
        blk = g["samples"][sorted(g["samples"])[0]]
        off = blk.id.get_offset() if blk.chunks is None else blk.id.get_chunk_info(0).byte_offset
    raw = bytearray(path.read_bytes())
    raw[off:off + 64] = bytes(64)                                 # a zeroed compressed chunk
    path.write_bytes(bytes(raw))
    res = roa("check", path, "--json")
    assert res.exit_code == 2                     # a damaged file is bad input, as elsewhere
    assert not res.json["ok"]
    probs = " ".join(res.json["problems"])
    assert "other than their n_samples" in probs and "cannot be read" in probs
    assert "damaged" in res.stderr and "Traceback" not in res.stderr
