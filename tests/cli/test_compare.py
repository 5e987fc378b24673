"""``roa compare A.h5 B.h5 [...] [--plots DIR]`` (R4)."""

from __future__ import annotations

import os

import h5py
import pytest

from tests.report._runs import cached_run


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    full = cached_run(tmp_path_factory)
    d = tmp_path_factory.mktemp("cmp")
    part = d / "scan_only.h5"
    with h5py.File(full, "r") as src, h5py.File(part, "w") as dst:
        for k, v in src.attrs.items():
            dst.attrs[k] = v
        src.copy("study", dst)
        src.copy("scan", dst)
    return full, part


def test_compare_json(roa, runs, tmp_path):
    full, part = runs
    result = roa("compare", full, part, "--labels", "full,scan", "--plots", tmp_path,
                 "--json")
    assert result.exit_code == 0, result.stderr
    data = result.json
    assert [r["label"] for r in data["runs"]] == ["full", "scan"]
    assert abs(data["runs"][0]["R_hat"] - 1) < 1e-12 and 1 < data["runs"][1]["R_hat"] <= 1.001
    assert data["smallest"] == "full"
    assert set(data["runs"][1]["sources"]) == {"primary", "secondary", "limit_cycle",
                                               "equilibria"}
    assert "compare_bounds.png" in os.listdir(tmp_path)
    assert {f["figure"] for f in data["figures"]} == {
        "compare:bounds", "compare:p1_p2_plane", "compare:Secondary",
        "compare:limit_cycles_norms"}


def test_compare_text(roa, runs):
    full, part = runs
    result = roa("compare", full, part)
    assert result.exit_code == 0, result.stderr
    assert result.stdout.splitlines()[-1] == "smallest R_hat: run"


def test_compare_bad_input(roa, runs, tmp_path):
    full, _ = runs
    assert roa("compare", full).exit_code == 2
    r = roa("compare", full, full, "--labels", "a", "--json")
    assert r.exit_code == 2 and r.stdout == ""
    r = roa("compare", full, tmp_path / "missing.h5")
    assert r.exit_code == 2 and "no such run file" in r.stderr
