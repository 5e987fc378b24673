"""`roa scan` end to end on the scalar example (ex:scalarExample), small and fast."""

import dataclasses

import h5py
import numpy as np
import pytest

from roa_cli.errors import StoreDamagedError, StoreMismatchError
from roa_cli.scan.run import run_scan
from roa_cli.store.trajectories import SampleReader, read_index
from roa_cli.study.load import load_study


@pytest.fixture(scope="module")
def scalar():
    st = load_study("studies/scalar_tau1.yaml")
    scan = dataclasses.replace(st.scan, step=0.1, tolerance=2e-3)
    solver = dataclasses.replace(st.solver, t_end=40.0)
    return dataclasses.replace(st, scan=scan, solver=solver)


@pytest.fixture(scope="module")
def scanned(scalar, tmp_path_factory):
    path = tmp_path_factory.mktemp("scan") / "run.h5"
    res = run_scan(scalar, path, families=["constant", "jump"])
    return path, res


def test_constant_family_crosses_at_the_equilibrium_sqrt2(scanned):
    """Constant phi = p: x = sqrt(2) is an equilibrium, so the crossing is at |p| = sqrt(2)."""
    _, res = scanned
    b = {x.family: x for x in res.bounds}["constant"]
    assert np.sqrt(2) <= b.R_hat <= np.sqrt(2) + 2e-3
    assert res.best.family == "jump"
    assert res.best.R_hat < b.R_hat


def test_every_trajectory_is_stored_with_its_verdict(scanned):
    path, res = scanned
    with h5py.File(path, "r") as f:
        total = 0
        for fam in ("constant", "jump"):
            g = f["scan"][fam]
            idx = read_index(g)
            total += len(idx)
            assert set(idx.verdict) <= {"converged", "diverged"}
            nc = np.isin(idx.verdict, ["diverged", "escaped"])
            assert g.attrs["R_hat"] == pytest.approx(idx.norm[nc].min())
            # the norm is the norm module's, for these families |p|
            assert np.allclose(idx.norm, np.abs(idx.p[:, 0]))
            rd = SampleReader(g)
            for row in (0, len(idx) - 1):
                t, x, r = rd.samples(row)
                assert t[0] == 0.0 and x.shape == (t.size, 1)
                assert t[-1] <= idx.t_decided[row] + 1e-12
                q = g.attrs["quanta"][-1]        # log r is stored on a grid of quanta[-1]
                assert abs(r[0] - idx.norm[row]) <= idx.norm[row] * q / 2 * 1.001
            assert "first_nonconvergent" in g["rays/pass0"]
        assert total == res.trajectories
        assert f["scan"].attrs["rounds_completed"] == res.rounds
        assert f.attrs["schema"] == "roa-run/4"
        assert "x(t - tau)" in f["study/source"][()].decode()


def test_rerun_adds_and_another_study_is_refused(scalar, tmp_path):
    path = tmp_path / "run.h5"
    small = dataclasses.replace(scalar, scan=dataclasses.replace(scalar.scan, step=0.5,
                                                                 tolerance=0.1))
    a = run_scan(small, path, families=["constant"])
    b = run_scan(small, path, families=["constant"])
    with h5py.File(path, "r") as f:
        assert len(read_index(f["scan/constant"])) == a.trajectories + b.trajectories
    other = load_study("studies/scalar_tau5.yaml")
    with pytest.raises(StoreMismatchError, match="another study"):
        run_scan(other, path, families=["constant"])


def test_interrupt_keeps_finished_rounds(scalar, tmp_path):
    path = tmp_path / "run.h5"
    calls = {"n": 0}

    def progress(decided, active, t):
        calls["n"] += 1
        if calls["n"] > 12:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_scan(scalar, path, families=["constant", "jump"], progress=progress)
    with h5py.File(path, "r") as f:
        done = f["scan"].attrs["rounds_completed"]
        assert done >= 1
        for fam in ("constant", "jump"):
            idx = read_index(f["scan"][fam])
            assert len(idx) >= 1
            assert np.all(idx.round <= done)    # the stopped round: what it decided


def test_grid_scheme(scalar, tmp_path):
    st = dataclasses.replace(scalar, scan=dataclasses.replace(
        scalar.scan, scheme="grid", grid={"p": (-2.0, 2.0, 21)}, batch=16))
    res = run_scan(st, tmp_path / "g.h5", families=["constant"])
    assert res.trajectories == 21 and res.rounds == 2
    b = res.bounds[0]
    assert b.R_hat == pytest.approx(1.6)        # grid points beyond sqrt(2): 1.6, 2.0


def test_random_scheme_basin_stability(scalar, tmp_path):
    st = dataclasses.replace(scalar, scan=dataclasses.replace(
        scalar.scan, scheme="random", samples=60, radius=(0.0, 2.0), batch=64))
    res = run_scan(st, tmp_path / "r.h5", families=["constant"])
    bs = res.extra["basin_stability"]["constant"]
    assert bs["samples"] == 60
    with h5py.File(tmp_path / "r.h5", "r") as f:
        idx = read_index(f["scan/constant"])
    p = np.abs(idx.p[:, 0])
    assert np.all(np.abs(p) <= 2.0)
    # constant p converges iff |p| < sqrt(2) (slowly near it: undecided at t_end = 40)
    clear = np.abs(p - np.sqrt(2)) > 0.1
    assert np.all((idx.verdict[clear] == "converged") == (p[clear] < np.sqrt(2)))
    k = int(np.sum(idx.verdict == "converged"))
    assert bs["fraction"] == pytest.approx(k / 60)
    assert bs["ci95"][0] < k / 60 < bs["ci95"][1]


def test_append_with_other_solver_settings_is_refused(scalar, tmp_path):
    path = tmp_path / "run.h5"
    small = dataclasses.replace(scalar, scan=dataclasses.replace(scalar.scan, step=0.5,
                                                                 tolerance=0.1))
    run_scan(small, path, families=["constant"])
    with pytest.raises(StoreMismatchError, match="t_end 40.0 -> 10.0"):
        run_scan(small, path, families=["constant"], solver_overrides={"t_end": 10.0})


def test_a_foreign_hdf5_file_is_not_taken_over(scalar, tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["data"] = [1, 2, 3]
    with pytest.raises(StoreDamagedError, match="not a roa run file") as info:
        run_scan(scalar, path, families=["constant"])
    assert info.value.exit_code == 2                # bad input, as every damaged file
    with h5py.File(path, "r") as f:
        assert list(f) == ["data"] and not f.attrs   # untouched
