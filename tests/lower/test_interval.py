"""Interval evaluation encloses the expression's values on the box."""

import numpy as np
import pytest

from roa_cli.expr.compile import compile_numpy
from roa_cli.expr.parse import Scope
from roa_cli.expr.parse import parse_expression as _parse
from roa_cli.lower.interval import NonSmoothError, check_smooth, evaluate

def parse_expression(text):
    return _parse(text, Scope(variables=("x", "y")))


EXPRS = ["x**3 - 2*x*y", "sin(x + 0.5) * cos(3*y)", "exp(-x**2) / (2 + y**2)",
         "tanh(x) * sinh(y) - cosh(x*y)", "atan(x) + x**-2 * y", "sqrt(x**2 + 1) * log(3 + y)",
         "(1 + x)**2.5", "-x*(y - 1)**4"]


@pytest.mark.parametrize("text", EXPRS)
def test_encloses_samples(text):
    node = parse_expression(text)
    f = compile_numpy(node, ["x", "y"], {})
    rng = np.random.default_rng(3)
    c = rng.uniform(0.3, 2.0, size=(50, 2)) * rng.choice([-1, 1], size=(50, 2))
    if "x**-2" in text or "**2.5" in text:
        c = np.abs(c) + 0.2
    w = rng.uniform(0.0, 0.6, size=(50, 2))
    if "**2.5" in text:
        w = np.minimum(w, c - 0.1)
    if "x**-2" in text:
        w[:, 0] = np.minimum(w[:, 0], c[:, 0] - 0.1)
    lo, hi = evaluate(node, {"x": (c[:, 0] - w[:, 0], c[:, 0] + w[:, 0]),
                             "y": (c[:, 1] - w[:, 1], c[:, 1] + w[:, 1])}, {})
    u = rng.uniform(-1, 1, size=(400, 50, 2))
    vals = f(c[:, 0] + u[..., 0] * w[:, 0], c[:, 1] + u[..., 1] * w[:, 1])
    assert np.all(vals >= lo) and np.all(vals <= hi)
    # corners and centre too (extremes of monotone pieces)
    for sx in (-1, 0, 1):
        for sy in (-1, 0, 1):
            v = f(c[:, 0] + sx * w[:, 0], c[:, 1] + sy * w[:, 1])
            assert np.all(v >= lo) and np.all(v <= hi)


def test_sin_range_exact_at_extrema():
    node = parse_expression("sin(x)")
    lo, hi = evaluate(node, {"x": (np.array([0.0, 1.0]), np.array([np.pi, 1.2]))}, {})
    assert hi[0] == pytest.approx(1.0) and lo[0] == pytest.approx(0.0, abs=1e-12)
    assert lo[1] == pytest.approx(np.sin(1.0)) and hi[1] == pytest.approx(np.sin(1.2))


def test_refusals():
    with pytest.raises(NonSmoothError):
        check_smooth(parse_expression("abs(x) + 1"))
    # off the domain: no bound (the whole line) for that box only
    x = {"x": (np.array([-1.0, 0.5]), np.array([1.0, 1.0]))}
    for text in ("log(x)", "1 / x", "sqrt(x)", "asin(x - 0.2)"):
        lo, hi = evaluate(parse_expression(text), x, {})
        assert lo[0] == -np.inf and hi[0] == np.inf, text
        assert np.isfinite(lo[1]) and np.isfinite(hi[1]), text
    lo, hi = evaluate(parse_expression("exp(x)**400 - exp(x)**400"),
                      {"x": (np.array([0.0, 3.0]), np.array([1.0, 4.0]))}, {})
    assert np.isfinite(lo[0]) and lo[1] == -np.inf and hi[1] == np.inf
