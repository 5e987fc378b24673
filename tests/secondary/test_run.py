"""run_secondary end to end: what /secondary holds, re-runs, other sources, bad input."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from roa_cli.errors import InputError, StoreError
from roa_cli.scan.run import run_scan
from roa_cli.secondary import run_secondary
from roa_cli.store.runfile import open_run
from roa_cli.store.trajectories import SampleReader, read_index
from roa_cli.study.load import load_study


def test_secondary_group_holds_bounds_segments_curves_and_rows(secondary_file):
    path, res = secondary_file
    out = res.to_json()
    fams = out["families"]
    assert set(fams) == {"constant", "ramp", "jump"}
    verified = [f["R_hat_T"] for f in fams.values() if f["verified"]]
    assert out["R_hat_T"] == min(verified) and out["verified"] is True
    assert out["R_hat_T"] <= out["R_hat_primary"]
    assert out["R_hat_T_family"] == "constant"
    assert "R_hat_T_ref" not in out                       # no refinement asked for
    with h5py.File(path, "r") as f:
        top = f["secondary"]
        assert top.attrs["R_hat_T"] == out["R_hat_T"]
        assert top.attrs["R_hat_T_family"] == "constant"
        assert top.attrs["R_hat_T_verified"] == True  # noqa: E712
        assert top.attrs["complete"] == True  # noqa: E712
        assert list(top.attrs["counted_verdicts"]) == ["diverged", "escaped"]
        for name, fj in fams.items():
            g = top["families"][name]
            assert g.attrs["R_hat_T"] == fj["R_hat_T"]
            assert g.attrs["t_min"] == fj["t_min"]
            assert g.attrs["verified"] == fj["verified"]
            assert g.attrs["R_hat_primary"] == f["scan"][name].attrs["R_hat"]
            row = int(g.attrs["source_row"])
            assert fj["source"]["row"] == row
            assert g.attrs["source_set"] == f"/scan/{name}"
            # the curve is the source trajectory's r(t) (fig:Secondary)
            t, _, r = SampleReader(f["scan"][name]).samples(row)
            assert np.array_equal(g["curve/t"][...], t)
            assert np.array_equal(g["curve/r"][...], r)
            k = int(round(fj["t_min"] / 0.05))
            q = f["scan"][name].attrs["quanta"][-1]     # stored r: on the codec's grid
            rs = g.attrs["r_sampled"]
            assert r[k] == np.min(r) and abs(r[k] - rs) <= rs * q / 2 * 1.001
            seg = g["segment"]
            assert seg["theta"][0] == -1.0 and seg["theta"][-1] == 0.0
            assert seg["values"].shape == (seg["theta"].shape[0], 1)
            assert seg.attrs["description"]
            assert g["rows/row"].shape == g["rows/r_min"].shape == g["rows/t_min"].shape
            assert g["candidates/norm"].shape[0] == fj["candidates"] == 4
            assert fj["verification"]["verdict"] in ("diverged", "escaped")
            assert fj["verification"]["tightened"]["verdict"] in ("diverged", "escaped")
        assert len(read_index(top["verify"])) == len(read_index(top["verify_tight"])) == 12


def test_a_rerun_replaces_the_group_and_families_can_be_chosen(run_copy):
    a = run_secondary(run_copy, verify=False)
    b = run_secondary(run_copy, verify=False, families=["jump"])
    assert [f.name for f in b.families] == ["jump"]
    assert b.to_json()["families"]["jump"]["R_hat_T"] == \
        a.to_json()["families"]["jump"]["R_hat_T"]
    with h5py.File(run_copy, "r") as f:
        assert list(f["secondary/families"]) == ["jump"]
        assert "verify" not in f["secondary"]
        assert f["secondary"].attrs["verify"] == False  # noqa: E712
        assert "scan" in f and len(read_index(f["scan/jump"])) > 0
    with pytest.raises(InputError, match="no scan of family 'nope'"):
        run_secondary(run_copy, verify=False, families=["nope"])


def test_undecided_trajectories_feed_extraction_only_when_asked(run_copy):
    """x(0) = 1 is the unstable equilibrium: 'undecided' at t_end with r = 1 throughout.
    Counted, it is a candidate of norm 1; its re-simulation is again 'undecided', which
    verification does not accept."""
    plain = run_secondary(run_copy, verify=False, families=["constant"])
    counted = run_secondary(run_copy, families=["constant"], count_undecided=True,
                            backend="numpy", candidates=3)
    fp, fc = plain.families[0], counted.families[0]
    assert fc.nonconvergent > fp.nonconvergent
    und = [c for c in fc.candidates if c.verdict == "undecided"]
    assert und and und[0].norm == pytest.approx(1.0, abs=1e-12)
    assert und[0].outcome.verdict == "undecided" and not und[0].verified
    assert fc.best.verified and fc.best.verdict in ("diverged", "escaped")
    assert counted.to_json()["counted_verdicts"] == ["diverged", "escaped", "undecided"]


def test_grid_scans_are_a_source_too(study_path, tmp_path):
    """Trajectories off any ray (grid scheme): the ray refinement bisects [0, |p|]."""
    text = study_path.read_text().replace(
        "scan: {scheme: star,", "scan: {scheme: grid, grid: {p: [-1.5, 1.5, 7]},")
    grid_study = tmp_path / "grid.yaml"
    grid_study.write_text(text)
    path = tmp_path / "grid.h5"
    run_scan(load_study(grid_study), path, families=["ramp"], backend="numpy")
    res = run_secondary(path, refine=True, candidates=1, ray_tolerance=1e-6, backend="numpy")
    fr = res.families[0]
    assert fr.best.verified and fr.best.p in ([1.5], [-1.5])
    assert fr.refine.ray_info["ray"] == -1 and fr.refine.ray_info["lo"] == 0.0
    assert 1.0 < fr.refine.ray.hi * 1.0 < 1.0 + 2e-6
    assert 1.0 - 1e-9 <= res.to_json()["R_hat_T_ref"] < fr.best.norm


def test_bad_input_and_files_without_a_scan(study_path, tmp_path):
    with pytest.raises(InputError, match="no such run file"):
        run_secondary(tmp_path / "missing.h5")
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    with pytest.raises(InputError, match="not an HDF5 run file"):
        run_secondary(text)
    plain = tmp_path / "plain.h5"
    with h5py.File(plain, "w") as f:
        f["x"] = 1
    with pytest.raises(InputError, match="not a roa run file"):
        run_secondary(plain)
    empty = tmp_path / "empty.h5"
    with open_run(empty, load_study(study_path)):
        pass
    with pytest.raises(StoreError, match="no scan trajectories") as err:
        run_secondary(empty)
    assert not isinstance(err.value, InputError) and err.value.exit_code == 1
