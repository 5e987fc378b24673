"""``roa sweep STUDY -o SWEEP.h5`` (R5)."""

from __future__ import annotations

import math

import h5py

from tests.report._runs import STUDY, write_study


def test_sweep_json_and_figure(roa, tmp_path):
    study = write_study(tmp_path)
    out = tmp_path / "sweep.h5"
    result = roa("sweep", study, "-o", out, "--values", "-1,0.5", "--no-secondary",
                 "--backend", "numpy", "--plots", tmp_path / "figs", "--json")
    assert result.exit_code == 0, result.stderr
    data = result.json
    assert data["parameter"] == "a" and data["families"] == ["axis"]
    assert data["secondary"] is False and data["unstable_values"] == [0.5]
    a1, a2 = data["values"]
    assert a1["status"] == "bounded" and 1 < a1["R_hat"] <= 1.001 and a1["R_hat_T"] is None
    assert a2["status"] == "unstable" and a2["R_hat"] is None and a2["stable"] is False
    assert data["figure"] == str(tmp_path / "figs" / "fig_limit_cycles_norms.png")
    assert (tmp_path / "figs" / "fig_limit_cycles_norms.png").stat().st_size > 1000
    with h5py.File(out, "r") as f:
        assert list(f["sweep/status"].asstr()[...]) == ["bounded", "unstable"]
        assert math.isclose(f["sweep/R_hat"][0], a1["R_hat"])


def test_sweep_text_and_report(roa, tmp_path):
    study = write_study(tmp_path)
    out = tmp_path / "sweep.h5"
    result = roa("sweep", study, "-o", out, "--values", "-0.25:0.5:2", "--backend", "numpy",
                 "--quiet")
    assert result.exit_code == 0, result.stderr
    lines = result.stdout.splitlines()
    assert "unstable equilibrium (no bound) at a = 0.5" in lines
    row = [ln for ln in lines if ln.split()[:2] == ["-0.25", "bounded"]][0]
    r, rt = (float(v) for v in row.split()[2:4])
    assert 0.5 < r <= 0.501 and 0.5 - 1e-9 < rt <= r          # R_X = sqrt(0.25)
    rep = roa("report", out, "--json")                        # the sweep file is a run file
    assert rep.exit_code == 0 and rep.json["sweep"]["parameter"] == "a"


def test_sweep_bad_input(roa, tmp_path):
    nosweep = write_study(tmp_path, STUDY.split("sweep:")[0], "nosweep.yaml")
    r = roa("sweep", nosweep, "-o", tmp_path / "s.h5", "--json")
    assert r.exit_code == 2 and "sweep" in r.stderr and r.stdout == ""
    study = write_study(tmp_path)
    r = roa("sweep", study, "-o", tmp_path / "s.h5", "--values", "1:2")
    assert r.exit_code == 2 and "--values" in r.stderr
    r = roa("sweep", study, "-o", tmp_path / "s.h5", "--families", "nope")
    assert r.exit_code == 2
