"""``roa secondary RUN.h5``: exit codes, the JSON contract, the text report."""

from __future__ import annotations

import shutil

import h5py
import pytest

from roa_cli.scan.run import run_scan
from roa_cli.store.runfile import open_run
from roa_cli.study.load import load_study
from tests.secondary.conftest import STUDY


@pytest.fixture(scope="module")
def scanned(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_secondary")
    study = d / "cubic.yaml"
    study.write_text(STUDY)
    path = d / "run.h5"
    run_scan(load_study(study), path, families=["constant", "jump"], backend="numpy")
    return study, path


@pytest.fixture
def run_file(scanned, tmp_path):
    dst = tmp_path / "run.h5"
    shutil.copy(scanned[1], dst)
    return dst


def test_json_follows_the_contract(roa, run_file):
    res = roa("secondary", run_file, "--json", "--backend", "numpy", "--candidates", "1")
    assert res.exit_code == 0, res.stderr
    out = res.json
    assert out is not None                                   # stdout is one JSON object
    assert set(out["families"]) == {"constant", "jump"}
    for fam in out["families"].values():
        assert {"R_hat_T", "t_min", "verified"} <= set(fam)
        assert isinstance(fam["verified"], bool) and fam["verified"]
        assert fam["R_hat_T"] >= 1.0 - 1e-9
    assert out["R_hat_T"] == min(f["R_hat_T"] for f in out["families"].values())
    assert out["verified"] is True and out["verify"] is True
    assert out["families"]["jump"]["t_min"] > 0
    with h5py.File(run_file, "r") as f:
        assert f["secondary"].attrs["R_hat_T"] == out["R_hat_T"]


def test_text_report_and_refine(roa, run_file):
    res = roa("secondary", run_file, "--no-verify", "--quiet")
    assert res.exit_code == 0, res.stderr
    assert "R_hat_T(Phi) = 1.00" in res.stdout and "not run" in res.stdout
    res = roa("secondary", run_file, "--json", "--no-verify", "--refine", "--families",
              "jump", "--scale-tolerance", "1e-3", "--ray-tolerance", "1e-4", "--backend",
              "numpy", "--quiet")
    assert res.exit_code == 0, res.stderr
    out = res.json
    assert list(out["families"]) == ["jump"] and out["refine"] is True
    assert 1.0 - 1e-9 <= out["R_hat_T_ref"] <= out["R_hat_T"]
    assert out["families"]["jump"]["refine"]["scale"]["stopped"] == "tolerance"


def test_missing_and_foreign_files_are_bad_input(roa, tmp_path):
    res = roa("secondary", tmp_path / "nope.h5")
    assert res.exit_code == 2
    assert "nope.h5" in res.stderr and "no such run file" in res.stderr
    other = tmp_path / "notes.txt"
    other.write_text("hello")
    res = roa("secondary", other, "--json")
    assert res.exit_code == 2 and res.stdout == ""
    assert "not an HDF5 run file" in res.stderr
    res = roa("secondary", tmp_path / "nope.h5", "--families", "constant")
    assert res.exit_code == 2


def test_a_run_file_without_a_scan_is_a_failed_run(roa, scanned, tmp_path):
    path = tmp_path / "empty.h5"
    with open_run(path, load_study(scanned[0])):
        pass
    res = roa("secondary", path, "--json")
    assert res.exit_code == 1
    assert "no scan trajectories" in res.stderr and res.stdout == ""


def test_an_unknown_family_is_bad_input(roa, run_file):
    res = roa("secondary", run_file, "--families", "ramp", "--no-verify")
    assert res.exit_code == 2 and "no scan of family 'ramp'" in res.stderr
