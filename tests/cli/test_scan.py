"""`roa scan` at the command boundary: exit codes, JSON fields, files written."""

import json

import h5py
from click.testing import CliRunner

from roa_cli.cli.main import main

STUDY = "studies/scalar_tau1.yaml"


def run(*args):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def test_scan_json_contract(tmp_path):
    out = tmp_path / "run.h5"
    res = run("scan", STUDY, "-o", str(out), "--families", "constant", "--scheme", "grid",
              "--grid", "p=-2:2:9", "--t-end", "40", "--quiet", "--json")
    assert res.exit_code == 0, res.output
    js = json.loads(res.stdout)
    assert js["R_hat"] == 1.5
    assert js["families"]["constant"]["argmin"]["norm"] == 1.5
    assert js["families"]["constant"]["argmin"]["p"] in ([1.5], [-1.5])
    assert js["trajectories"] == 9
    with h5py.File(out, "r") as f:
        assert f["scan/constant/traj/norm"].shape == (9,)


def test_scan_without_crossing_reports_null(tmp_path):
    res = run("scan", STUDY, "-o", str(tmp_path / "r.h5"), "--families", "constant",
              "--scheme", "grid", "--grid", "p=-1:1:5", "--t-end", "40", "--quiet", "--json")
    assert res.exit_code == 0
    js = json.loads(res.stdout)
    assert js["R_hat"] is None and js["families"]["constant"]["R_hat"] is None


def test_bad_input_exit_2(tmp_path):
    out = str(tmp_path / "r.h5")
    for args in (["--families", "nope"], ["--scheme", "grid", "--grid", "p=1:0:3"],
                 ["--scheme", "grid", "--grid", "zz=0:1:3"]):
        res = run("scan", STUDY, "-o", out, "--quiet", *args)
        assert res.exit_code == 2, (args, res.output)
        assert "Traceback" not in res.output
    res = run("scan", "no/such/study.yaml", "-o", out)
    assert res.exit_code == 2


def test_other_study_onto_the_same_file_is_refused(tmp_path):
    out = str(tmp_path / "r.h5")
    assert run("scan", STUDY, "-o", out, "--families", "constant", "--scheme", "grid",
               "--grid", "p=0:1:2", "--quiet").exit_code == 0
    res = run("scan", "studies/scalar_tau5.yaml", "-o", out, "--families", "constant",
              "--scheme", "grid", "--grid", "p=0:1:2", "--quiet")
    assert res.exit_code == 2
    assert "another study" in res.output
