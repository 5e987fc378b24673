"""Exact evaluation of study numbers: constants in order, delays, undefined values refused."""

from __future__ import annotations

import math

import pytest

from roa_cli.expr.nodes import Delayed, Sym
from roa_cli.expr.parse import Scope, parse_expression
from roa_cli.study.values import (UnknownName, delay_values, evaluate, substitute,
                                  system_values)


def tree(text, values=("a", "b", "tau"), states=()):
    return parse_expression(text, Scope(states=states, values=values, allow_delayed=True))


@pytest.mark.parametrize("text,expected", [
    ("a*b + 1", 0.3 * -1.7 + 1),
    ("asin(a) + atan2(b, a)", math.asin(0.3) + math.atan2(-1.7, 0.3)),
    ("min(a, b, 2) * max(a, b) - abs(b) ** 0.5", -1.7 * 0.3 - math.sqrt(1.7)),
    ("sign(b) + step(a) + at0(a - 0.3) + exp(-tau) / sqrt(tau)",
     -1 + 1 + 1 + math.exp(-2.5) / math.sqrt(2.5)),
    ("4*pi/tau", 4 * math.pi / 2.5),
])
def test_evaluate_matches_math(text, expected):
    assert evaluate(tree(text), {"a": 0.3, "b": -1.7, "tau": 2.5}) == pytest.approx(
        expected, rel=1e-15, abs=1e-15)


@pytest.mark.parametrize("text", ["log(b)", "a / (b - b)", "asin(b)", "b ** 0.5",
                                  "exp(a * 1000)", "sqrt(b)"])
def test_undefined_values_raise(text):
    with pytest.raises((ValueError, OverflowError)):
        evaluate(tree(text), {"a": 1.0, "b": -1.7, "tau": 1.0})


def test_unknown_name_and_substitute():
    with pytest.raises(UnknownName):
        evaluate(tree("a + b"), {"a": 1.0})
    t = tree("x(t - 2*tau) + a", states=("x",))
    s = substitute(t, {"tau": 3.0, "a": 1.0})
    assert evaluate(s.left.delay, {}) == 6.0 and s.right.value == 1.0


def test_constants_in_order_and_delays():
    c1 = parse_expression("2*k", Scope(values=("k",)))
    c2 = parse_expression("c1 + tau", Scope(values=("k", "tau", "c1")))
    vals = system_values({"k": 1.5, "tau": 4}, (("c1", c1), ("c2", c2)))
    assert vals == {"k": 1.5, "tau": 4.0, "c1": 3.0, "c2": 7.0}
    rhs = (parse_expression("x(t - c1) + y(t - tau/2) + x(t - c1)",
                            Scope(states=("x", "y"), values=tuple(vals), allow_delayed=True)),
           parse_expression("y(t - c2)", Scope(states=("x", "y"), values=tuple(vals),
                                               allow_delayed=True)))
    got = delay_values(rhs, vals)
    assert sorted((d, s) for d, _, s in got) == [(2.0, "y"), (3.0, "x"), (7.0, "y")]
    assert any(isinstance(n, Sym) and n.name == "c1" for _, n, _ in got)
    assert all(not isinstance(n, Delayed) for _, n, _ in got)
