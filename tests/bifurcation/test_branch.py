"""The equilibrium branch: where it starts, its step control, the equilibrium it follows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roa_cli.bifurcation.branch import (ContinuationError, ParameterFamily, compare,
                                        continue_branch, delay_free_end, watch_margin)
from roa_cli.bifurcation.roots import LinearDDE, roots_in_region
from roa_cli.system import compile_system


@pytest.fixture(scope="module")
def swing_branch(swing):
    family = ParameterFamily(compile_system(swing.system), "tau", np.zeros(2))
    return family, continue_branch(family, 0.0, 25.0)


def test_starts_at_the_delay_free_end(swing_branch, make_study):
    family, branch = swing_branch
    assert delay_free_end(family, 0.0, 25.0) == (0.0, 25.0)
    assert branch.start == 0.0 and branch.points[0].p == 0.0
    # tau = 0: the ODE x1' = x2, x2' = -cos(ye) x1 - (a + at) x2, two roots, exact
    assert branch.points[0].roots.degree == 0
    first = roots_in_region(family.linear_at(0.0), -1.0)
    assert first.degree == 0 and first.roots.size == 2
    ode = np.linalg.eigvals([[0.0, 1.0], [-math.cos(math.asin(0.5)), -0.175]])
    assert np.allclose(np.sort_complex(first.roots), np.sort_complex(ode), atol=1e-15)
    # (Re = -0.0875, left of the branch's region Re >= -2 m = -0.08: stable, nothing watched)
    assert branch.points[0].roots.roots.size == 0 and branch.points[0].unstable == 0
    # a range without a delay-free end starts at its lower end
    st = make_study(["x"], {"tau": 2.0}, {"x": "-x - 0.5*x(t - tau)"})
    fam = ParameterFamily(compile_system(st.system), "tau", np.zeros(1))
    assert delay_free_end(fam, 1.0, 3.0) == (1.0, 3.0)


def test_step_control_keeps_watched_roots_matched(swing_branch):
    family, branch = swing_branch
    p = branch.values
    assert p[0] == 0.0 and p[-1] == 25.0 and np.all(np.diff(p) > 0)
    assert np.max(np.diff(p)) <= 25.0 / 20 + 1e-12
    m = branch.margin
    assert m == pytest.approx(1 / 25)
    for a, b in zip(branch.points[:-1], branch.points[1:]):
        ok, move, _ = compare(a.roots, b.roots, m)
        assert ok and move <= m / 2
    # more points than the 20 of the largest step: the steps adapt to the roots' motion
    assert len(branch.points) > 40


def test_compare_rejects_jumps_and_unseen_crossings():
    lin_a = LinearDDE([[-0.02]], np.zeros((0, 1, 1)), [])
    lin_b = LinearDDE([[0.03]], np.zeros((0, 1, 1)), [])
    ra, rb = roots_in_region(lin_a, -0.2), roots_in_region(lin_b, -0.2)
    ok, move, crossings = compare(ra, rb, 0.2)
    assert ok and crossings == [(-0.02 + 0j, 0.03 + 0j)] and move == pytest.approx(0.05)
    ok, _, _ = compare(ra, rb, 0.04)       # moved 0.05 > margin / 2
    assert not ok


def test_equilibrium_followed_along_a_coefficient(make_study):
    # x' = p - x + 0.3 x(t - 1): x_e = p / 0.7 moves with p
    st = make_study(["x"], {"p": 0.0, "tau": 1.0}, {"x": "p - x + 0.3*x(t - tau)"})
    family = ParameterFamily(compile_system(st.system), "p", np.zeros(1))
    branch = continue_branch(family, -1.0, 2.0)
    for pt in branch.points:
        assert abs(pt.x[0] - pt.p / 0.7) < 1e-12
    assert np.all(branch.unstable == 0)


def test_watch_margin_follows_the_largest_delay(swing_branch):
    family, _ = swing_branch
    assert watch_margin(family, 0.0, 25.0) == pytest.approx(0.04)
    assert watch_margin(family, 0.0, 5.0) == pytest.approx(0.1)


def test_bad_requests(swing):
    system = compile_system(swing.system)
    with pytest.raises(ContinuationError):
        ParameterFamily(system, "ye", np.zeros(2))          # a constant, not a parameter
    family = ParameterFamily(system, "tau", np.zeros(2))
    with pytest.raises(ContinuationError):
        continue_branch(family, 3.0, 3.0)
