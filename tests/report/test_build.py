"""From run files to figures: which figures a file's data allows, and the helpers."""

from __future__ import annotations

import os

import h5py
import numpy as np
import pytest

from roa_cli.errors import InputError
from roa_cli.report import build
from roa_cli.report.read import Branch, OrbitBranchData, Orbits


def test_draw_all_on_the_cubic_run(cubic, tmp_path):
    out = {o.key: o for o in build.draw_all(cubic, str(tmp_path), "png")}
    assert list(out) == list(build.ORDER)
    for key in ("scalarExample", "ROA_pixel", "p1_p2_plane", "Secondary"):
        assert out[key].path == str(tmp_path / f"fig_{key}.png"), out[key].note
        assert os.path.getsize(out[key].path) > 1000
    for key in ("limit_cycles", "limit_cycles_norms"):
        assert out[key].path is None and out[key].note.startswith("skipped: ")
        assert "roa bifurcate" in out[key].note
    assert sorted(os.listdir(tmp_path)) == sorted(f"fig_{k}.png" for k in
                                                  ("scalarExample", "ROA_pixel",
                                                   "p1_p2_plane", "Secondary"))


def test_only_and_formats(cubic, tmp_path):
    out = build.draw_all(cubic, str(tmp_path), "svg", only={"ROA_pixel"})
    assert [o.key for o in out] == ["ROA_pixel"]
    assert (tmp_path / "fig_ROA_pixel.svg").read_text().lstrip().startswith("<?xml")
    with pytest.raises(InputError):
        build.draw_all(cubic, str(tmp_path), "jpg")


def test_scan_only_skips_with_the_command_to_run(scan_only, tmp_path):
    with h5py.File(scan_only, "r") as f:
        out = {o.key: o for o in build.draw_all(f, str(tmp_path))}
    assert out["Secondary"].path is None and "roa secondary" in out["Secondary"].note
    assert out["p1_p2_plane"].path is not None


def test_plane_data_circles_and_red_point(cubic):
    rd = build.RunData(cubic)
    fams, circles, marks, params = build.plane_data(rd)
    assert [f.family for f in fams] == ["plane"] and params == ("p1", "p2")
    assert [c[2] for c in circles] == ["-", "--"]        # R_hat and R_hat^T: ||phi|| = |p|
    assert 1.0 < circles[0][0] <= 1.001
    mark = rd.secondary_source_mark()
    assert mark[0] in ("axis", "plane") and abs(abs(mark[1][0]) - circles[1][0]) < 1e-12


def test_initial_function_carries_the_jump_at_zero(cubic):
    rd = build.RunData(cubic)
    th, vals = rd.initial_function("plane", [0.3, -0.2])
    assert th[0] == -1.0 and th[-1] == th[-2] == 0.0
    assert np.allclose(vals, [0.3, -0.2])


def test_lc_bound_at_follows_every_pass_of_a_folded_branch():
    br = OrbitBranchData(0, np.array([1.0, 2.0, 3.0, 2.5]), np.ones(4),
                         np.array([0.1, 0.2, 0.3, 0.4]))
    orb = Orbits("tau", 20.0, [br], [])
    assert build.lc_bound_at(orb, 1.5) == pytest.approx(0.15)
    assert build.lc_bound_at(orb, 2.75) == pytest.approx(0.275)   # not 0.35 of the fold
    assert build.lc_bound_at(orb, 3.0) == pytest.approx(0.3)
    assert build.lc_bound_at(orb, 0.5) is None


def test_unstable_intervals_cut_at_the_hopf_points():
    b = Branch("tau", np.array([0.0, 1, 2, 3, 4, 5]), np.array([0, 0, 2, 2, 0, 2]),
               np.array([1.5, 3.2, 4.5]), np.array([1, -1, 1]))
    assert build.unstable_intervals(b) == [(1.5, 3.2), (4.5, 5.0)]
    b2 = Branch("tau", np.array([0.0, 1, 2]), np.array([2, 0, 0]), np.zeros(0), np.zeros(0))
    assert build.unstable_intervals(b2) == [(0.0, 0.5)]          # no Hopf point: midway
