"""``roa bifurcate STUDY -o RUN.h5 [--json]``."""

from __future__ import annotations

import math

import h5py


def test_bifurcate_swing_json(roa, studies, tmp_path):
    out = tmp_path / "run.h5"
    result = roa("bifurcate", studies / "swing.yaml", "-o", out, "--json", "--no-orbits")
    assert result.exit_code == 0, result.stderr
    data = result.json
    assert data is not None
    assert data["parameter"] == "tau" and data["orbits"] == [] and data["R_hat_LC"] is None
    assert [h["direction"] for h in data["hopf"]] == \
        ["destabilizing", "stabilizing"] * 3 + ["destabilizing"]
    assert abs(data["hopf"][0]["value"] - 2.00304801517216) < 1e-10
    eq = data["equilibria"]
    assert eq[0]["x"] == [0.0, 0.0] and eq[0]["stable"] is True and eq[0]["norm"] == 0.0
    assert len(eq) == 5
    assert abs(data["R_hat_EQ"] - (math.pi - 2 * math.asin(0.5))) < 1e-12
    with h5py.File(out, "r") as f:
        assert f["bifurcation/hopf/value"].shape == (7,)
        assert f["bifurcation"].attrs["parameter"] == "tau"


def test_bifurcate_text_report(roa, studies, tmp_path):
    out = tmp_path / "run.h5"
    result = roa("bifurcate", studies / "scalar_tau5.yaml", "-o", out)
    assert result.exit_code == 0, result.stderr
    assert "Hopf points: none in the range" in result.stdout
    assert "R_hat_EQ = 1.41421" in result.stdout
    assert "written to" in result.stdout


def test_bifurcate_needs_the_section(roa, tmp_path):
    study = tmp_path / "s.yaml"
    study.write_text("format: roa/1\nname: s\nsystem:\n  states: [x]\n  parameters: {tau: 1}\n"
                     "  rhs: {x: -x(t - tau)}\nnorm: {space: pc}\n")
    result = roa("bifurcate", study, "-o", tmp_path / "run.h5", "--json")
    assert result.exit_code == 2
    assert "bifurcation" in result.stderr and result.stdout == ""


def test_bifurcate_refuses_a_run_file_of_another_study(roa, studies, tmp_path):
    out = tmp_path / "run.h5"
    assert roa("bifurcate", studies / "scalar_tau1.yaml", "-o", out).exit_code == 0
    result = roa("bifurcate", studies / "scalar_tau5.yaml", "-o", out, "--json")
    assert result.exit_code == 2
    assert "another study" in result.stderr
