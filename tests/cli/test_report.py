"""``roa report RUN.h5 [--plots DIR] [--format] [--json]``."""

from __future__ import annotations

import os

import pytest

from tests.report._runs import cached_run


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return cached_run(tmp_path_factory)


def test_report_json_contract(roa, run):
    result = roa("report", run, "--json")
    assert result.exit_code == 0, result.stderr
    data = result.json
    assert set(data["sources"]) == {"primary", "secondary", "limit_cycle", "equilibria"}
    assert abs(data["R_hat"] - 1.0) < 1e-12            # R_X = 1 of the cubic, exactly
    assert data["attained_by"]["source"] == "equilibria"
    assert data["sources"]["limit_cycle"] is None
    assert 1.0 < data["sources"]["primary"] <= 1.001
    assert data["figures"] == [] and data["sweep"] is None
    for b in data["bounds"]:
        assert set(b) == {"source", "name", "value", "verified", "status", "attained_by"}


def test_report_plots_stable_names(roa, run, tmp_path):
    out = tmp_path / "figs"
    result = roa("report", run, "--plots", out, "--json")
    assert result.exit_code == 0, result.stderr
    figs = {f["figure"]: f for f in result.json["figures"]}
    assert list(figs) == ["fig:scalarExample", "fig:ROA_pixel", "fig:p1_p2_plane",
                          "fig:Secondary", "fig:limit_cycles", "fig:limit_cycles_norms"]
    drawn = sorted(os.listdir(out))
    assert drawn == ["fig_ROA_pixel.png", "fig_Secondary.png", "fig_p1_p2_plane.png",
                     "fig_scalarExample.png"]
    assert figs["fig:limit_cycles"]["file"] is None
    assert figs["fig:limit_cycles"]["note"].startswith("skipped")


def test_report_text_and_pdf(roa, run, tmp_path):
    result = roa("report", run, "--plots", tmp_path, "--format", "pdf",
                 "--figure", "p1_p2_plane")
    assert result.exit_code == 0, result.stderr
    assert "R_hat = 1: the smallest verified bound, from equilibria" in result.stdout
    assert "absent: limit-cycle" in result.stdout
    assert (tmp_path / "fig_p1_p2_plane.pdf").read_bytes()[:4] == b"%PDF"
    assert os.listdir(tmp_path) == ["fig_p1_p2_plane.pdf"]


def test_report_bad_input(roa, tmp_path):
    result = roa("report", tmp_path / "missing.h5", "--json")
    assert result.exit_code == 2 and "no such run file" in result.stderr
    assert result.stdout == ""
    text = tmp_path / "not.h5"
    text.write_text("hello")
    result = roa("report", text)
    assert result.exit_code == 2 and "not an HDF5 run file" in result.stderr
    result = roa("report", text, "--format", "gif")
    assert result.exit_code == 2
