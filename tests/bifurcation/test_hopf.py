"""Hopf points and real crossings, against characteristic equations solved independently."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import brentq

from roa_cli.bifurcation.branch import ParameterFamily, continue_branch
from roa_cli.bifurcation.hopf import refine_crossings, root_speed
from roa_cli.bifurcation.roots import refine_root
from roa_cli.system import compile_system

A, AT, W = 0.05, 0.125, 0.5
C = math.cos(math.asin(W))            # cos(y_e)


def swing_hopf_points(tau_max: float) -> list[tuple[float, float, str]]:
    """(tau, omega, direction) of lambda^2 + a lambda + at lambda e^{-lambda tau} + cos ye = 0.

    Magnitude: |(omega^2 - c) - i a omega| = at omega gives omega^2 -+ s omega - c = 0,
    s = sqrt(at^2 - a^2); phase: e^{-i omega tau} = (omega^2 - c - i a omega) / (i at omega).
    Direction (Cooke and Grossman): sign d Re lambda / d tau = sign F'(omega) with
    F(omega) = |P(i omega)|^2 - |Q(i omega)|^2, P = l^2 + a l + c, Q = at l.
    """
    s = math.sqrt(AT ** 2 - A ** 2)
    out = []
    for sg in (1.0, -1.0):
        om = (sg * s + math.sqrt(s * s + 4 * C)) / 2
        z = (om ** 2 - C - 1j * A * om) / (1j * AT * om)
        assert abs(abs(z) - 1.0) < 1e-14
        theta = (-np.angle(z)) % (2 * math.pi)
        dF = -4 * om * (C - om ** 2) + 2 * om * (A ** 2 - AT ** 2)
        direction = "destabilizing" if dF > 0 else "stabilizing"
        k = 0
        while (theta + 2 * math.pi * k) / om <= tau_max:
            tau = (theta + 2 * math.pi * k) / om
            if tau > 0:
                out.append((tau, om, direction))
            k += 1
    return sorted(out)


@pytest.fixture(scope="module")
def swing_result(swing):
    system = compile_system(swing.system)
    family = ParameterFamily(system, "tau", np.zeros(2))
    branch = continue_branch(family, 0.0, 25.0)
    hopf, real = refine_crossings(family, branch)
    return family, branch, hopf, real


def test_swing_hopf_points_match_the_characteristic_equation(swing_result):
    _, branch, hopf, real = swing_result
    expect = swing_hopf_points(25.0)
    assert len(expect) == 7
    assert len(hopf) == len(expect) and real == []
    for h, (tau, om, direction) in zip(hopf, expect):
        assert abs(h.value - tau) < 1e-10
        assert abs(h.omega - om) < 1e-10
        assert h.direction == direction
        assert h.residual < 1e-12
        assert h.method == "newton"


def test_swing_is_alternately_stable_and_stable_at_20(swing_result):
    _, branch, hopf, _ = swing_result
    directions = [h.direction for h in hopf]
    assert directions == ["destabilizing", "stabilizing"] * 3 + ["destabilizing"]
    p, u = branch.values, branch.unstable
    assert u[0] == 0 and set(u) == {0, 2}
    at20 = u[np.argmin(np.abs(p - 20.0))]
    assert at20 == 0
    # between consecutive Hopf points the unstable count is constant and flips at each one
    cuts = [0.0] + [h.value for h in hopf] + [25.0 + 1e-9]
    for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
        inside = u[(p > a + 1e-9) & (p < b - 1e-9)]
        assert inside.size and np.all(inside == (0 if i % 2 == 0 else 2))


def test_direction_agrees_with_the_moving_root(swing_result):
    family, _, hopf, _ = swing_result
    for h in hopf[:3]:
        d = 1e-4
        lam_hi, _, ok1 = refine_root(family.linear_at(h.value + d), 1j * h.omega)
        lam_lo, _, ok2 = refine_root(family.linear_at(h.value - d), 1j * h.omega)
        assert ok1 and ok2
        fd = (lam_hi.real - lam_lo.real) / (2 * d)
        assert abs(fd - h.d_re_dp) < 1e-6 * max(1.0, abs(fd))
        speed = root_speed(family, 1j * h.omega, h.value)
        assert abs(speed.real - h.d_re_dp) < 1e-9


def swing_hopf_in_at(tau: float, at_max: float) -> list[float]:
    """Values of at in (0, at_max] with a root i omega at delay tau, solved independently."""
    def at_of(om):
        return math.sqrt(((om * om - C) / om) ** 2 + A * A)

    def phase(om):   # Im of e^{-i om tau} conj(z(om)), zero with positive real part at roots
        z = (om * om - C - 1j * A * om) / (1j * at_of(om) * om)
        return (np.exp(-1j * om * tau) * np.conj(z)).imag

    grid = np.linspace(0.5, 1.5, 20001)
    grid = grid[[at_of(g) <= at_max for g in grid]]
    out = []
    for a, b in zip(grid[:-1], grid[1:]):
        if phase(a) * phase(b) < 0:
            om = brentq(phase, a, b, xtol=1e-15)
            z = (om * om - C - 1j * A * om) / (1j * at_of(om) * om)
            if (np.exp(-1j * om * tau) * np.conj(z)).real > 0:
                out.append(at_of(om))
    return sorted(out)


def test_continuation_in_the_delayed_coefficient(swing):
    # from the delay-free end at = 0 (no delayed term) to at = 0.3, tau = 20
    system = compile_system(swing.system)
    family = ParameterFamily(system, "at", np.zeros(2))
    branch = continue_branch(family, 0.0, 0.3)
    assert branch.start == 0.0 and branch.points[0].roots.degree == 0     # the ODE end
    hopf, _ = refine_crossings(family, branch)
    expect = swing_hopf_in_at(20.0, 0.3)
    assert len(expect) == 2
    assert len(hopf) == len(expect)
    for h, at in zip(hopf, expect):
        assert abs(h.value - at) < 1e-10
        assert h.direction == "destabilizing"
    # the study's at = 0.125 lies in the stable window (the paper's tau = 20 case); each
    # Hopf point adds a pair
    p, u = branch.values, branch.unstable
    assert u[np.argmin(np.abs(p - 0.125))] == 0
    assert u[0] == 0 and u[-1] == 4


def test_real_root_through_zero(make_study):
    # x' = p x - x(t - 1)/2 - x^3: Delta(0; p) = 0.5 - p, so a real root crosses at p = 1/2
    # with d lambda / dp = 1 / (1 - b tau) = 2 (b = 1/2, tau = 1); no Hopf point (|omega|
    # = |sin omega| / 2 has only omega = 0)
    st = make_study(["x"], {"p": 0.0, "tau": 1.0}, {"x": "p*x - 0.5*x(t - tau) - x**3"})
    family = ParameterFamily(compile_system(st.system), "p", np.zeros(1))
    branch = continue_branch(family, 0.0, 1.0)
    hopf, real = refine_crossings(family, branch)
    assert hopf == [] and len(real) == 1
    assert abs(real[0].value - 0.5) < 1e-10
    assert real[0].direction == "destabilizing"
    assert abs(real[0].d_lambda_dp - 2.0) < 1e-6
    assert branch.unstable[0] == 0 and branch.unstable[-1] == 1


def test_downward_continuation_from_the_delay_free_end(make_study):
    # x' = -x + c x(t - 1), c in [-3, 0]: delay-free at c = 0, so the walk goes down.
    # Hopf where 1 + i omega = c e^{-i omega}: omega + atan(omega) = pi, c = -sqrt(1 + omega^2)
    st = make_study(["x"], {"c": -1.0, "tau": 1.0}, {"x": "-x + c*x(t - tau)"})
    family = ParameterFamily(compile_system(st.system), "c", np.zeros(1))
    branch = continue_branch(family, -3.0, 0.0)
    assert branch.start == 0.0
    assert np.all(np.diff(branch.values) > 0)
    hopf, real = refine_crossings(family, branch)
    om = brentq(lambda w: w + math.atan(w) - math.pi, 0.5, 3.0, xtol=1e-15)
    assert len(hopf) == 1 and real == []
    assert abs(hopf[0].value + math.sqrt(1 + om * om)) < 1e-10
    assert abs(hopf[0].omega - om) < 1e-10
    assert hopf[0].direction == "stabilizing"      # increasing c moves the pair to the left
    assert branch.unstable[0] == 2 and branch.unstable[-1] == 0


def test_scalar_example_has_no_hopf_points(scalar1):
    # x' = -x - x(t - tau) + x^3 at 0: lambda = -1 - e^{-lambda tau}, |b| <= -a, stable for
    # every tau; on the axis |1 + i omega| = 1 forces omega = 0, where lambda = 0 fails
    system = compile_system(scalar1.system)
    family = ParameterFamily(system, "tau", np.zeros(1))
    branch = continue_branch(family, 0.0, 10.0)
    hopf, real = refine_crossings(family, branch)
    assert hopf == [] and real == []
    assert np.all(branch.unstable == 0)
    assert all(pt.rightmost_real < 0 for pt in branch.points)
