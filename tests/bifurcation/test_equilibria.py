"""Equilibria by multi-start Newton, against the closed-form equilibria of the paper's examples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roa_cli.bifurcation.equilibria import (EquilibriumError, box_bounds, find_equilibria,
                                            linearise, newton, refine_equilibrium,
                                            start_design)
from roa_cli.system import compile_system


def swing_equilibria_in_box(lo, hi):
    """x1 = 2 pi k and x1 = pi - 2 ye + 2 pi k (sin(x1 + ye) = w = sin ye), x2 = 0."""
    ye = math.asin(0.5)
    out = []
    for k in range(-5, 6):
        for x1 in (2 * math.pi * k, math.pi - 2 * ye + 2 * math.pi * k):
            if lo <= x1 <= hi:
                out.append(x1)
    return sorted(out)


def test_swing_equilibria_in_the_contract_box(swing):
    system = compile_system(swing.system)
    found = find_equilibria(system, swing.bifurcation.box)
    expect = swing_equilibria_in_box(-7.0, 7.0)
    assert len(expect) == 5
    got = sorted(e.x[0] for e in found)
    assert np.allclose(got, expect, atol=1e-12)
    assert all(abs(e.x[1]) < 1e-14 for e in found)
    assert all(e.residual < 1e-12 for e in found)
    # every equilibrium is reached from many starts; the counts add up to at most the design
    assert all(e.starts >= 10 for e in found)
    assert sum(e.designs["sobol"] for e in found) <= 1024 + 1
    assert all(e.starts == sum(e.designs.values()) for e in found)
    # sorted by norm, the origin first
    assert np.all(np.diff([np.linalg.norm(e.x) for e in found]) >= 0)
    assert np.linalg.norm(found[0].x) == 0.0


def test_a_smaller_box_keeps_only_its_equilibria(swing):
    system = compile_system(swing.system)
    found = find_equilibria(system, {"x1": (-1.0, 3.0), "x2": (-1.0, 1.0)}, log2=8)
    assert np.allclose(sorted(e.x[0] for e in found), [0.0, 2 * math.pi / 3], atol=1e-12)


def test_scalar_equilibria(scalar1):
    system = compile_system(scalar1.system)
    found = find_equilibria(system, scalar1.bifurcation.box)
    assert np.allclose(sorted(e.x[0] for e in found), [-math.sqrt(2), 0.0, math.sqrt(2)],
                       atol=1e-14)


def test_start_design_is_deterministic_and_inside_the_box():
    lo, hi = np.array([-7.0, -1.0]), np.array([7.0, 1.0])
    a, b = start_design(lo, hi, 6), start_design(lo, hi, 6)
    assert a.shape == (65, 2) and np.array_equal(a, b)
    assert np.all(a >= lo) and np.all(a <= hi)
    assert np.array_equal(a[-1], [0.0, 0.0])               # the centre
    # a (0, 6, 2)-net: every elementary box of volume 1/64 of this shape holds one point
    u = (a[:64] - lo) / (hi - lo)
    cells = np.floor(u * [8, 8]).astype(int)
    assert len({tuple(c) for c in cells}) == 64


def test_box_defaults_around_the_reference(make_study):
    st = make_study(["x", "y"], {"c": 1.0}, {"x": "-x + c", "y": "-y"})
    system = compile_system(st.system)
    lo, hi = box_bounds(system, {"y": (-2.0, 2.0)}, np.array([1.0, 0.0]))
    assert np.array_equal(lo, [-9.0, -2.0]) and np.array_equal(hi, [11.0, 2.0])


def test_linearisation_matches_the_hand_jacobian(swing):
    system = compile_system(swing.system)
    x = np.array([2 * math.pi / 3, 0.0])
    lin = linearise(system, x)
    ye = math.asin(0.5)
    assert np.allclose(lin.A0, [[0.0, 1.0], [-math.cos(x[0] + ye), -0.05]], atol=1e-15)
    assert np.allclose(lin.A, [[[0.0, 0.0], [0.0, -0.125]]]) and list(lin.taus) == [20.0]


def test_newton_survives_singular_jacobians_and_overflow(make_study):
    # x' = x^2 (double root at 0, singular J there); starts far out overflow harmlessly
    st = make_study(["x"], {"tau": 1.0}, {"x": "x**2 - 0*x(t - tau)"})
    system = compile_system(st.system)
    x, ok, res = newton(system, np.array([[0.5], [1e200], [-3.0]]))
    assert ok[0] and abs(x[0, 0]) < 1e-5
    assert not ok[1]
    with pytest.raises(EquilibriumError):
        refine_equilibrium(compile_system(make_study(["x"], {"c": 1.0},
                                                     {"x": "x**2 + c"}).system), [0.3])


def test_equilibria_depending_on_a_parameter(make_study):
    # x' = p - x^3 (t - tau) ... the equilibrium is p^(1/3)
    st = make_study(["x"], {"p": 8.0, "tau": 0.5}, {"x": "p - x(t - tau)**3"})
    system = compile_system(st.system)
    for p in (8.0, 27.0, 0.125):
        x = refine_equilibrium(system.with_values(p=p), [1.0])
        assert abs(x[0] - p ** (1 / 3)) < 1e-12


def test_ray_starts_lie_on_rays_from_the_reference_inside_the_box():
    from roa_cli.bifurcation.equilibria import ray_starts

    lo, hi, x_ref = np.array([-7.0, -1.0, 0.0]), np.array([7.0, 1.0, 4.0]), np.array([1.0, 0, 1])
    pts, D = ray_starts(lo, hi, x_ref, log2=3, radii=4)
    assert pts.shape == (4 * D, 3) and D == 6 + 8 - 1    # axes + Sobol (one Sobol point is x_ref)
    assert np.all(pts >= lo - 1e-12) and np.all(pts <= hi + 1e-12)
    rays = pts.reshape(4, D, 3) - x_ref
    for j in range(4):                                   # radius j+1 of 4 along every ray
        assert np.allclose(rays[j], (j + 1) / 4 * rays[3])
    outer = pts.reshape(4, D, 3)[3]                      # the last point is on the boundary
    assert np.any(np.isclose(outer, lo) | np.isclose(outer, hi), axis=1).all()


def test_deflated_newton_does_not_return_to_a_deflated_root(swing):
    system = compile_system(swing.system)
    start = np.array([[0.3, 0.0], [-0.3, 0.0]])
    x, ok, _ = newton(system, start)
    assert ok.all() and np.allclose(x, 0.0, atol=1e-12)          # plain Newton: back to 0
    x, ok, res = newton(system, start, deflate=np.zeros((1, 2)), scale=np.array([7.0, 1.0]))
    assert ok.all() and np.all(res < 1e-12)
    assert np.all(np.abs(x[:, 0]) > 1.0)                         # another equilibrium
    assert np.allclose(np.sin(x[:, 0] + math.asin(0.5)), 0.5, atol=1e-12)
