"""Periodic orbits from the run file: x' = -x(t - tau) + x^3 at tau = 1.5 (a subcritical Hopf
point at tau = pi/2 leaves an unstable orbit around the stable equilibrium)."""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest

from roa_cli.report import build, read
from roa_cli.report import figures as F
from roa_cli.report.bounds import collect
from tests.report._runs import build_orbit_run


@pytest.fixture(scope="module")
def orbit_run(tmp_path_factory):
    return build_orbit_run(tmp_path_factory.mktemp("orbits"))


@pytest.fixture
def orb(orbit_run):
    with h5py.File(orbit_run, "r") as f:
        yield f, read.read_orbits(f)


def test_orbits_read(orb):
    f, o = orb
    assert o.parameter == "tau" and o.target == 1.5
    assert len(o.branches) == 1 and abs(o.branches[0].values[0] - math.pi / 2) < 1e-9
    (t,) = o.at_target
    assert t.value == 1.5 and t.unstable_multipliers == 1 and t.shift == 0
    # the period of the orbit near the Hopf point is near 2 pi / omega = 2 pi
    assert abs(t.period - 2 * math.pi) < 0.1
    assert len(o.target_profiles) == 1 and o.target_profile().min_norm == t.min_norm
    assert all(p.stable_equilibrium for p in o.profiles)        # tau < pi/2: stable


def test_min_norm_from_the_stored_profile(orb):
    # independent of the collocation's own minimisation: in PC, ||x_t|| is the largest |x|
    # over the window [t - tau, t]; slide it over the stored profile samples
    _, o = orb
    p = o.target_profile()
    S = p.s.size
    w = int(round(1.5 / p.period * S))
    x = np.abs(np.concatenate((p.x[:, 0], p.x[:, 0])))
    sliding = np.array([x[k:k + w + 1].max() for k in range(S)])
    h = p.period / S
    assert sliding.min() == pytest.approx(p.min_norm, abs=h * np.max(np.abs(p.x)) + 1e-9)


def test_bound_table_and_branch_curve(orb):
    f, o = orb
    table = collect(f)
    lc = [b for b in table.rows if b.source == "limit-cycle"]
    assert len(lc) == 1 and lc[0].verified is (o.at_target[0].check_ok is not False)
    assert lc[0].value == o.at_target[0].min_norm
    assert table.sources()["limit_cycle"] == (lc[0].value if lc[0].verified else None)
    # the branch curve passes through the target orbit's bound (coarser minimisation)
    assert build.lc_bound_at(o, 1.5) == pytest.approx(o.at_target[0].min_norm, abs=2e-3)


def test_limit_cycle_figures(orb, tmp_path):
    f, _ = orb
    out = {x.key: x for x in build.draw_all(f, str(tmp_path))}
    assert out["limit_cycles"].path and out["limit_cycles_norms"].path
    assert out["Secondary"].path is None
    _, o = orb
    fig = F.fig_limit_cycles(o.profiles, str(tmp_path / "lc.png"), parameter="tau",
                             states=("x",), target=o.target_profile(), tau_target=1.5)
    assert len([a for a in fig.axes if a.name == "3d"][0].collections) == len(o.profiles)
