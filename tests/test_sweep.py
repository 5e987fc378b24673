"""roa_cli.sweep: studies at other parameter values, stability per value, the sweep (R5)."""

from __future__ import annotations

import cmath
import dataclasses
import math
import os

import h5py
import numpy as np
import pytest

from roa_cli.errors import InputError, StudyError
from roa_cli.study.load import load_study, load_study_text, study_hash
from roa_cli.study.overrides import study_at, study_text_at
from roa_cli.sweep import read_sweep, run_sweep, stability_at
from tests.report._runs import write_study

STUDIES = os.path.join(os.path.dirname(__file__), os.pardir, "studies")


@pytest.mark.parametrize("name", ["swing", "scalar_tau1", "scalar_tau5"])
def test_study_text_resolves_to_the_same_study(name):
    st = load_study(os.path.join(STUDIES, f"{name}.yaml"))
    back = load_study_text(study_text_at(st, {}))
    assert study_hash(back) == study_hash(dataclasses.replace(st, bifurcation=None, sweep=None))


def test_overrides_and_scan_options():
    st = load_study(os.path.join(STUDIES, "swing.yaml"))
    v = study_at(st, {"tau": 3.5}, odd=True, rays=7, families=("constant0",))
    assert v.system.parameters["tau"] == 3.5 and v.system.parameters["a"] == 0.05
    assert v.scan.odd is True and v.scan.rays == 7
    assert [f.name for f in v.families] == ["constant0"]
    assert v.norm.history == ("x2",) and v.norm.history_auto
    with pytest.raises(InputError):
        study_text_at(st, {"ye": 1.0})           # a constant, not a parameter


def _swing_hopf_values():
    """Hopf delays of lambda^2 + a lambda + at lambda e^(-lambda tau) + cos(ye) = 0 from the
    magnitude/phase conditions (independent of roa's root finder)."""
    a, at, c = 0.05, 0.125, math.cos(math.asin(0.5))
    b = math.sqrt(at ** 2 - a ** 2)
    out = []
    for sgn in (1, -1):
        w = (sgn * b + math.sqrt(b * b + 4 * c)) / 2
        e = (w * w - c - 1j * a * w) / (1j * at * w)        # = exp(-i w tau), |e| = 1
        assert abs(abs(e) - 1) < 1e-12
        out.append((-cmath.phase(e)) % (2 * math.pi) / w)
    return sorted(out)


def test_stability_flips_at_the_first_hopf_point():
    st = load_study(os.path.join(STUDIES, "swing.yaml"))
    tau_h = _swing_hopf_values()[0]
    assert abs(tau_h - 2.00304801517216) < 1e-9
    below, above = stability_at(st, "tau", tau_h - 1e-3), stability_at(st, "tau", tau_h + 1e-3)
    assert below.stable and below.unstable == 0
    assert not above.stable and above.unstable == 2
    assert abs(above.rightmost.real) < 1e-3 and abs(abs(above.rightmost.imag) - 0.98965) < 1e-3


@pytest.fixture(scope="module")
def cubic_sweep(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    study = load_study(write_study(d))
    path = d / "sweep.h5"
    res = run_sweep(study, str(path), backend="numpy", keep_runs=str(d / "runs"))
    return study, path, res, d


def test_sweep_bounds_are_the_exact_radius(cubic_sweep):
    _, path, res, _ = cubic_sweep
    assert res.parameter == "a" and res.families == ("axis",) and res.secondary
    by = {p.value: p for p in res.points}
    assert set(by) == {-1.0, -0.25, 0.5}
    for a in (-1.0, -0.25):
        pt = by[a]
        r = math.sqrt(-a)                             # R_X = sqrt(-a) exactly
        assert pt.status == "bounded" and pt.stable
        assert r < pt.R_hat <= r + 1e-3
        assert r - 1e-9 < pt.R_hat_T <= pt.R_hat + 1e-12
        assert pt.families["axis"].verified is True
        assert abs(pt.rightmost.real - a) < 1e-12     # the ODE root lambda = a
    u = by[0.5]
    assert u.status == "unstable" and u.R_hat is None and u.R_hat_T is None
    assert u.unstable == 1 and "no bound" in u.reason


def test_sweep_file_round_trip_and_per_value_runs(cubic_sweep):
    _, path, res, d = cubic_sweep
    with h5py.File(path, "r") as f:
        back = read_sweep(f)
        assert f["sweep"].attrs["layout"] == "roa-sweep/1"
        assert f["sweep/values"].attrs["description"]
    assert [p.to_json() | {"seconds": 0} for p in back.points] == \
        [p.to_json() | {"seconds": 0} for p in res.points]
    kept = [p.run_file for p in res.points if p.status == "bounded"]
    assert len(kept) == 2 and all(os.path.exists(k) for k in kept)
    with h5py.File(kept[0], "r") as f:                # a run file of the study at that value
        src = f["study/source"][()].decode()
        assert "a: -1.0" in src and f["scan/axis/traj/p"].shape[0] > 0


def test_rerun_keeps_finished_values(cubic_sweep):
    study, path, res, _ = cubic_sweep
    again = run_sweep(study, str(path), backend="numpy", keep_runs=None)
    # same settings (keep_runs is not a setting): nothing is simulated again
    assert [p.R_hat for p in again.points] == [p.R_hat for p in res.points]
    assert again.seconds < 2.0


def test_sweep_needs_its_section(tmp_path):
    text = open(write_study(tmp_path)).read().split("sweep:")[0]
    st = load_study(write_study(tmp_path, text, "nosweep.yaml"))
    with pytest.raises(StudyError, match="sweep"):
        run_sweep(st, str(tmp_path / "s.h5"))
    with pytest.raises(InputError, match="unknown family"):
        run_sweep(load_study(write_study(tmp_path)), str(tmp_path / "s.h5"),
                  families=("nope",))
