"""The norm of a constant function (private helper of the bifurcation package)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roa_cli.bifurcation._norm import constant_function_norm, outer_norm
from roa_cli.errors import RoaError

STATES = ("x1", "x2", "x3")
X = np.array([3.0, -4.0, 12.0])


def test_pc_is_the_euclidean_norm():
    assert constant_function_norm(X, "pc", STATES) == pytest.approx(13.0, rel=1e-15)


def test_m2_adds_the_l2_norm_over_the_interval():
    # ||phi(0)|| + (int_{-tau}^0 ||x||^2)^(1/2) = 13 + 13 sqrt(4)
    assert constant_function_norm(X, "m2", STATES, tau_max=4.0) == pytest.approx(39.0)
    assert constant_function_norm(X, "m2", STATES, tau_max=0.0) == pytest.approx(13.0)


@pytest.mark.parametrize("outer, expect", [(2.0, math.hypot(5.0, 12.0)), (1.0, 17.0),
                                           (math.inf, 12.0)])
def test_quotient_is_the_outer_norm_of_the_two_parts(outer, expect):
    # H = {x1, x2}: ||(3, -4)|| = 5; the rest: |12|
    got = constant_function_norm(X, "quotient", STATES, history=("x1", "x2"), outer=outer)
    assert got == pytest.approx(expect, rel=1e-15)


def test_quotient_of_the_swing_equilibria_is_the_angle():
    # history = [x2]; an equilibrium (x1, 0) has Q-norm |x1| (eq:QNorm_PC)
    x = np.array([2 * math.pi / 3, 0.0])
    assert constant_function_norm(x, "quotient", ("x1", "x2"), ("x2",), 2.0) == \
        pytest.approx(2 * math.pi / 3, rel=1e-15)


def test_bad_input_is_refused():
    with pytest.raises(RoaError):
        constant_function_norm(X, "sobolev", STATES)
    with pytest.raises(RoaError):
        constant_function_norm(X[:2], "pc", STATES)
    with pytest.raises(RoaError):
        outer_norm([1.0, 2.0], 3.0)
