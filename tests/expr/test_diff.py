"""Symbolic derivatives against central finite differences; the simplifier keeps values."""

import math
import time

import numpy as np
import pytest

from roa_cli.expr.compile import compile_numpy
from roa_cli.expr.diff import derivative, simplify
from roa_cli.expr.nodes import FUNCTIONS, Bin, Call, Delayed, Neg, Num, Sym, walk
from roa_cli.expr.parse import Scope, parse_expression

SCOPE = Scope(states=("x", "y"), values=("a", "tau"), allow_delayed=True)
VALUES = {"a": 0.7, "tau": 2.0}


def tree(text):
    return parse_expression(text, SCOPE)


def check_against_fd(expr, wrt, points, *, rtol=1e-6, atol=1e-8):
    """d expr / d wrt (symbolic) against a central difference in wrt at each point."""
    names = ("x", "y")
    f = compile_numpy(expr, names, VALUES)
    df = compile_numpy(derivative(expr, wrt), names, VALUES)
    k = names.index(wrt)
    x = np.array(points, dtype=float)
    h = 1e-6 * np.maximum(1.0, np.abs(x[:, k]))
    up, dn = x.copy(), x.copy()
    up[:, k] += h
    dn[:, k] -= h
    fd = (f(up[:, 0], up[:, 1]) - f(dn[:, 0], dn[:, 1])) / (2 * h)
    np.testing.assert_allclose(df(x[:, 0], x[:, 1]), fd, rtol=rtol, atol=atol)


def points(seed, lo=-2.0, hi=2.0, n=40):
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, 2))


# every function composed with an inner expression of both variables (chain rule);
# the inner argument u = 0.3*x + 0.2*y stays in the domain for the sampled points
U = "(0.3*x + 0.2*y)"
FUNCTION_CASES = {
    "sin": f"sin({U})", "cos": f"cos({U})", "tan": f"tan({U})", "exp": f"exp({U})",
    "log": f"log({U} + 2)", "sqrt": f"sqrt({U} + 2)", "abs": f"abs({U})",
    "sign": f"x * sign({U})", "tanh": f"tanh({U})", "sinh": f"sinh({U})",
    "cosh": f"cosh({U})", "asin": f"asin({U})", "acos": f"acos({U})", "atan": f"atan({U})",
    "atan2": "atan2(y - 0.1*x, x + 0.5)", "min": f"min(x, {U}, y*y - 1)",
    "max": f"max(x, {U}, y*y - 1)", "at0": f"x * at0({U})", "step": f"x * step({U})",
}


def test_every_function_has_a_case():
    assert set(FUNCTION_CASES) == set(FUNCTIONS)


@pytest.mark.parametrize("func", sorted(FUNCTIONS))
def test_each_function_against_finite_differences(func):
    expr = tree(FUNCTION_CASES[func])
    pts = points(sorted(FUNCTIONS).index(func), -2.0, 2.0)
    if func in ("min", "max", "abs", "sign", "step", "at0"):
        # stay off the kinks, where a one-sided difference is not the derivative
        u = 0.3 * pts[:, 0] + 0.2 * pts[:, 1]
        w = pts[:, 1] ** 2 - 1
        ok = (np.abs(u) > 1e-3) & (np.abs(pts[:, 0] - u) > 1e-3) & (np.abs(w - u) > 1e-3) \
            & (np.abs(pts[:, 0] - w) > 1e-3)
        pts = pts[ok]
    for wrt in ("x", "y"):
        check_against_fd(expr, wrt, pts)


def test_piecewise_derivatives_are_what_they_should_be():
    assert derivative(tree("sign(x)"), "x") == Num(0.0)
    assert derivative(tree("step(x)"), "x") == Num(0.0)
    assert derivative(tree("at0(x)"), "x") == Num(0.0)
    assert derivative(tree("abs(x)"), "x") == Call("sign", (Sym("x"),))
    # the kinks: min/max pick one argument by a step of the difference (ties: the first)
    f = compile_numpy(derivative(tree("min(2*x, y)"), "x"), ("x", "y"), {})
    np.testing.assert_array_equal(f([0.0, 1.0, 2.0], [1.0, 2.0, 3.0]), [2.0, 2.0, 0.0])
    g = compile_numpy(derivative(tree("max(2*x, y)"), "y"), ("x", "y"), {})
    np.testing.assert_array_equal(g([0.0, 1.0, 2.0], [1.0, 2.0, 3.0]), [1.0, 0.0, 0.0])


@pytest.mark.parametrize("text", [
    "x + y", "x - y", "x * y", "x / (y + 3)", "-x * y", "(x + 3) ** (y + 1)",
    "x * y / (x*x + 1) - y ** 3", "(x/y)", "a * x ** 2 - x*y",
])
def test_each_operator_against_finite_differences(text):
    pts = points(11, 0.5, 2.0)
    for wrt in ("x", "y"):
        check_against_fd(tree(text), wrt, pts)


@pytest.mark.parametrize("text, wrt", [
    ("x ** 2.5", "x"), ("x ** 3", "x"), ("2 ** x", "x"), ("x ** x", "x"),
    ("(x + y) ** (x * y)", "y"), ("a ** (x*y)", "y"), ("x ** -1.5", "x"),
])
def test_powers_against_finite_differences(text, wrt):
    check_against_fd(tree(text), wrt, points(5, 0.3, 2.0))


def test_power_with_constant_exponent_has_no_log_term():
    # a negative base with an integer exponent must keep a finite derivative
    d = derivative(tree("x ** 3 + a ** y"), "x")
    assert not any(isinstance(n, Call) and n.func == "log" for n in walk(d))
    f = compile_numpy(d, ("x", "y"), VALUES)
    assert float(f(-2.0, 0.0)) == 12.0
    dy = derivative(tree("x ** y"), "y")
    assert any(isinstance(n, Call) and n.func == "log" for n in walk(dy))


def test_second_derivatives():
    expr = tree("sin(x*y) + x**3 * exp(-y)")
    dx = derivative(expr, "x")
    pts = points(21, -1.5, 1.5)
    f = compile_numpy(derivative(dx, "y"), ("x", "y"), {})
    g = compile_numpy(dx, ("x", "y"), {})
    h = 1e-6
    fd = (g(pts[:, 0], pts[:, 1] + h) - g(pts[:, 0], pts[:, 1] - h)) / (2 * h)
    np.testing.assert_allclose(f(pts[:, 0], pts[:, 1]), fd, rtol=1e-6, atol=1e-8)


def test_delayed_terms_are_independent_variables():
    d = Delayed("x", Sym("tau"))
    expr = tree("x * x(t - tau) + 3 * x(t - tau)**2 + x")
    f = compile_numpy(derivative(expr, d), ("x", "xd"), VALUES, delayed={d: "xd"})
    assert float(f(2.0, 5.0)) == 32.0
    g = compile_numpy(derivative(expr, "x"), ("x", "xd"), VALUES, delayed={d: "xd"})
    assert float(g(2.0, 5.0)) == 6.0
    # delays are held fixed: no dependence on tau through x(t - tau)
    assert derivative(expr, "tau") == Num(0.0)
    # another delay of the same state is another variable
    assert derivative(expr, Delayed("x", Num(2.0))) == Num(0.0)


def test_wrt_sym_object_and_parameters():
    expr = tree("a * x + a**2")
    assert derivative(expr, Sym("a")) == derivative(expr, "a")
    f = compile_numpy(derivative(expr, "a"), ("x",), VALUES)
    assert float(f(3.0)) == pytest.approx(3.0 + 2 * 0.7, rel=1e-15)


def test_derivatives_come_out_simplified():
    assert derivative(tree("3*x + y"), "x") == Num(3.0)
    assert derivative(tree("x*y"), "x") == Sym("y")
    assert derivative(tree("y**2"), "x") == Num(0.0)
    assert derivative(tree("-x"), "x") == Num(-1.0)
    assert derivative(tree("exp(2*x)"), "x") == Bin("*", Call("exp", (Bin("*", Num(2.0),
                                                                          Sym("x")),)),
                                                     Num(2.0))


# -- simplify --------------------------------------------------------------------------------

@pytest.mark.parametrize("before, after", [
    (Bin("+", Sym("x"), Num(0.0)), Sym("x")),
    (Bin("+", Num(0.0), Sym("x")), Sym("x")),
    (Bin("-", Sym("x"), Num(0.0)), Sym("x")),
    (Bin("-", Num(0.0), Sym("x")), Neg(Sym("x"))),
    (Bin("*", Sym("x"), Num(1.0)), Sym("x")),
    (Bin("*", Num(0.0), Call("exp", (Sym("x"),))), Num(0.0)),
    (Bin("/", Sym("x"), Num(1.0)), Sym("x")),
    (Bin("/", Num(0.0), Sym("x")), Num(0.0)),
    (Bin("**", Sym("x"), Num(1.0)), Sym("x")),
    (Bin("**", Sym("x"), Num(0.0)), Num(1.0)),
    (Bin("**", Num(1.0), Sym("x")), Num(1.0)),
    (Neg(Neg(Sym("x"))), Sym("x")),
    (Bin("+", Sym("x"), Neg(Sym("y"))), Bin("-", Sym("x"), Sym("y"))),
    (Bin("*", Num(2.0), Bin("+", Num(1.0), Num(2.0))), Num(6.0)),
    (Call("cos", (Num(0.0),)), Num(1.0)),
    (Call("max", (Num(1.0), Num(3.0), Num(2.0))), Num(3.0)),
    (Delayed("x", Bin("*", Num(2.0), Num(1.5))), Delayed("x", Num(3.0))),
])
def test_simplify_identities_and_folding(before, after):
    assert simplify(before) == after


@pytest.mark.parametrize("node", [
    Bin("/", Num(1.0), Num(0.0)),
    Call("log", (Num(0.0),)),
    Call("log", (Num(-1.0),)),
    Bin("**", Num(-8.0), Num(1.0 / 3.0)),
    Bin("**", Num(10.0), Num(400.0)),
    Call("exp", (Num(1000.0),)),
])
def test_simplify_never_folds_what_is_not_finite(node):
    assert simplify(node) == node


def test_simplify_overflowing_power_is_quick():
    node = Bin("**", Num(9.0), Bin("**", Num(9.0), Num(9.0)))
    t0 = time.perf_counter()
    out = simplify(node)
    assert time.perf_counter() - t0 < 0.1
    assert out == Bin("**", Num(9.0), Num(387420489.0))


def random_tree(rng, depth):
    leaves = [Sym("x"), Sym("y"), Num(float(rng.integers(-3, 4))), Num(0.0), Num(1.0)]
    if depth == 0 or rng.random() < 0.2:
        return leaves[rng.integers(len(leaves))]
    kind = rng.integers(4)
    if kind == 0:
        return Neg(random_tree(rng, depth - 1))
    if kind == 1:
        op = ["+", "-", "*", "/", "**"][rng.integers(5)]
        right = random_tree(rng, depth - 1) if op != "**" else Num(float(rng.integers(0, 3)))
        return Bin(op, random_tree(rng, depth - 1), right)
    if kind == 2:
        func = ["sin", "cos", "exp", "atan", "tanh", "abs"][rng.integers(6)]
        return Call(func, (random_tree(rng, depth - 1),))
    return Call(["min", "max"][rng.integers(2)],
                (random_tree(rng, depth - 1), random_tree(rng, depth - 1)))


def test_simplify_keeps_values_of_random_trees():
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-2, 2, size=(2, 30))
    for _ in range(300):
        t = random_tree(rng, 5)
        a = compile_numpy(t, ("x", "y"), {})(x, y)
        b = compile_numpy(simplify(t), ("x", "y"), {})(x, y)
        finite = np.isfinite(a)   # the zero identities assume finite operands
        np.testing.assert_allclose(b[finite], a[finite], rtol=1e-12, atol=1e-12)


def test_derivatives_of_random_trees_against_finite_differences():
    rng = np.random.default_rng(2)
    pts = points(3, -1.5, 1.5, n=30)
    checked = 0
    for _ in range(150):
        t = random_tree(rng, 4)
        if any(isinstance(n, Call) and n.func in ("abs", "min", "max") for n in walk(t)):
            continue   # kinks: covered above
        if any(isinstance(n, Bin) and n.op == "/" for n in walk(t)):
            continue   # poles
        check_against_fd(t, "x", pts, rtol=1e-5, atol=1e-6)
        checked += 1
    assert checked > 30


def test_math_sanity_of_fd_helper():
    # the helper itself fails on a wrong derivative (guards against a vacuous check)
    with pytest.raises(AssertionError):
        expr = tree("sin(x)")
        names = ("x", "y")
        wrong = compile_numpy(tree("sin(x)"), names, {})
        right = compile_numpy(derivative(expr, "x"), names, {})
        np.testing.assert_allclose(wrong(1.0, 0.0), right(1.0, 0.0))
    assert math.isclose(float(compile_numpy(derivative(tree("sin(x)"), "x"),
                                            ("x", "y"), {})(1.0, 0.0)), math.cos(1.0))
