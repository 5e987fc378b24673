"""The numpy backend against independent scalar references (Python's math module)."""

import math

import numpy as np
import pytest

from roa_cli.errors import ExpressionError
from roa_cli.expr.compile import (NUMPY_FUNCTIONS, compile_numpy, compile_numpy_many,
                                  evaluate_constant, lower)
from roa_cli.expr.nodes import FUNCTIONS, Bin, Call, Delayed, Neg, Num, Sym
from roa_cli.expr.parse import Scope, parse_expression

X, Y, Z = Sym("x"), Sym("y"), Sym("z")


def _sign(v):
    return 0.0 if v == 0 else math.copysign(1.0, v)


#: independent scalar definitions of every whitelisted function
REFERENCE = {
    "sin": math.sin, "cos": math.cos, "tan": math.tan, "exp": math.exp, "log": math.log,
    "sqrt": math.sqrt, "abs": abs, "sign": _sign, "tanh": math.tanh, "sinh": math.sinh,
    "cosh": math.cosh, "asin": math.asin, "acos": math.acos, "atan": math.atan,
    "atan2": math.atan2, "min": min, "max": max,
    "at0": lambda v: 1.0 if v == 0 else 0.0, "step": lambda v: 1.0 if v >= 0 else 0.0,
}

#: sampling domain per function (inside the real domain)
DOMAIN = {"log": (0.01, 5.0), "sqrt": (0.0, 5.0), "asin": (-0.99, 0.99),
          "acos": (-0.99, 0.99), "tan": (-1.4, 1.4)}


def test_tables_cover_the_whitelist():
    assert set(NUMPY_FUNCTIONS) == set(FUNCTIONS) == set(REFERENCE)


@pytest.mark.parametrize("func", sorted(FUNCTIONS))
def test_each_function_against_math(func):
    rng = np.random.default_rng(sorted(FUNCTIONS).index(func))
    lo, hi = DOMAIN.get(func, (-3.0, 3.0))
    nargs = FUNCTIONS[func][0] + (1 if func in ("min", "max") else 0)  # min/max with 3 args
    cols = [rng.uniform(lo, hi, 200) for _ in range(nargs)]
    if func in ("at0", "step", "sign", "abs"):
        cols[0][:20] = 0.0
        cols[0][20:25] = -0.0
    names = ("x", "y", "z")[:nargs]
    f = compile_numpy(Call(func, tuple(Sym(n) for n in names)), names, {})
    got = f(*cols)
    want = np.array([REFERENCE[func](*(float(c[i]) for c in cols)) for i in range(200)])
    np.testing.assert_allclose(got, want, rtol=4e-15, atol=0)   # a few ulp (SIMD libm)


@pytest.mark.parametrize("op, ref", [
    ("+", lambda a, b: a + b), ("-", lambda a, b: a - b), ("*", lambda a, b: a * b),
    ("/", lambda a, b: a / b), ("**", lambda a, b: math.pow(a, b)),
])
def test_each_operator_against_python(op, ref):
    rng = np.random.default_rng(7)
    a = rng.uniform(0.1, 3.0, 100) * rng.choice([-1.0, 1.0], 100)
    b = rng.uniform(-3.0, 3.0, 100)
    if op == "**":
        a = np.abs(a)
    f = compile_numpy(Bin(op, X, Y), ("x", "y"), {})
    want = [ref(float(u), float(v)) for u, v in zip(a, b)]
    np.testing.assert_allclose(f(a, b), want, rtol=1e-15)
    g = compile_numpy(Neg(X), ("x",), {})
    np.testing.assert_array_equal(g(a), -a)


def test_ieee_semantics_without_warnings():
    # pytest turns RuntimeWarnings into errors: none may escape
    f = compile_numpy(Bin("/", X, Y), ("x", "y"), {})
    np.testing.assert_array_equal(f([1.0, -1.0, 0.0], 0.0), [np.inf, -np.inf, np.nan])
    p = compile_numpy(Bin("**", X, Y), ("x", "y"), {})
    assert np.isnan(p(-8.0, 1.0 / 3.0))
    assert p(-2.0, 3.0) == -8.0
    assert p(0.0, -1.0) == np.inf
    lg = compile_numpy(Call("log", (X,)), ("x",), {})
    np.testing.assert_array_equal(lg([0.0, -1.0]), [-np.inf, np.nan])
    ex = compile_numpy(Call("exp", (X,)), ("x",), {})
    assert ex(1000.0) == np.inf
    assert np.isnan(compile_numpy(Call("asin", (X,)), ("x",), {})(2.0))


def test_piecewise_functions_at_zero_and_nan():
    s = np.array([-1.0, -0.0, 0.0, 1e-300, np.nan])
    at0 = compile_numpy(Call("at0", (X,)), ("x",), {})(s)
    step = compile_numpy(Call("step", (X,)), ("x",), {})(s)
    sign = compile_numpy(Call("sign", (X,)), ("x",), {})(s)
    np.testing.assert_array_equal(at0, [0, 1, 1, 0, 0])
    np.testing.assert_array_equal(step, [0, 1, 1, 1, 0])
    np.testing.assert_array_equal(sign, [-1, 0, 0, 1, np.nan])


def test_variadic_min_max_propagate_nan():
    f = compile_numpy(Call("min", (X, Y, Z)), ("x", "y", "z"), {})
    g = compile_numpy(Call("max", (X, Y, Z)), ("x", "y", "z"), {})
    x = np.array([1.0, 5.0, np.nan, 2.0])
    y = np.array([2.0, 4.0, 1.0, np.nan])
    z = np.array([3.0, 6.0, 0.0, 1.0])
    np.testing.assert_array_equal(f(x, y, z), [1.0, 4.0, np.nan, np.nan])
    np.testing.assert_array_equal(g(x, y, z), [3.0, 6.0, np.nan, np.nan])


def test_broadcasting_family_shapes():
    scope = Scope(values=("tau",), variables=("theta", "p1", "p2"), allow_states=False)
    tree = parse_expression("p2 * cos(4*pi/tau * theta) + p1 * at0(theta)", scope)
    f = compile_numpy(tree, ("theta", "p1", "p2"), {"tau": 20.0})
    theta = np.linspace(-20.0, 0.0, 11)
    p1 = np.array([[1.0], [2.0]])
    p2 = np.array([[0.5], [-1.0]])
    out = f(theta, p1, p2)
    assert out.shape == (2, 11) and out.dtype == np.float64
    want = p2 * np.cos(4 * np.pi / 20.0 * theta) + p1 * (theta == 0)
    np.testing.assert_allclose(out, want, rtol=1e-15)
    # a tree that ignores theta still gives the full shape; scalars give a 0-d array
    g = compile_numpy(Sym("p1"), ("theta", "p1"), {})
    assert g(theta, p1).shape == (2, 11)
    c = compile_numpy(Num(3.0), ("theta",), {})(theta)
    np.testing.assert_array_equal(c, np.full(11, 3.0))
    r = f(0.0, 1.0, 1.0)
    assert isinstance(r, np.ndarray) and r.shape == () and float(r) == 2.0


def test_results_never_alias_the_inputs():
    x = np.array([1.0, 2.0])
    out = compile_numpy(X, ("x",), {})(x)
    out[0] = 99.0
    assert x[0] == 1.0


def test_integer_inputs_are_floats():
    f = compile_numpy(Bin("**", X, Num(-1.0)), ("x",), {})
    np.testing.assert_array_equal(f(np.array([2, 4])), [0.5, 0.25])


def test_values_are_inlined_at_compile_time():
    values = {"a": 2.0}
    f = compile_numpy(Bin("*", Sym("a"), X), ("x",), values)
    values["a"] = 100.0
    assert float(f(3.0)) == 6.0


def test_variables_shadow_values():
    f = compile_numpy(Bin("+", Sym("a"), X), ("x", "a"), {"a": 100.0})
    assert float(f(1.0, 2.0)) == 3.0


def test_missing_names_and_bindings_refused():
    with pytest.raises(ExpressionError, match="name 'q' has no value"):
        compile_numpy(Bin("+", X, Sym("q")), ("x",), {})
    d = Delayed("x", Sym("tau"))
    with pytest.raises(ExpressionError, match=r"delayed value x\(t - tau\) has no binding"):
        compile_numpy(Bin("+", X, d), ("x",), {"tau": 1.0})


def test_delayed_terms_bound_to_variables():
    d1 = Delayed("x", Sym("tau"))
    d2 = Delayed("x", Bin("*", Num(2.0), Sym("tau")))
    tree = Bin("-", Bin("*", Num(3.0), d1), d2)
    f = compile_numpy(tree, ("x", "xd1", "xd2"), {"tau": 1.0}, delayed={d1: "xd1", d2: "xd2"})
    assert float(f(0.0, 2.0, 5.0)) == 1.0


def test_constant_subtrees_fold_and_subexpressions_are_shared():
    # sin(a*2) is folded; sin(x) is computed once although it appears twice
    tree = Bin("+", Call("sin", (Bin("*", Sym("a"), Num(2.0)),)),
               Bin("*", Call("sin", (X,)), Call("sin", (X,))))
    prog = lower([tree], ("x",), {"a": 0.25})
    ops = [op for op, _ in prog.steps]
    assert ops == ["sin", "*", "+"]
    assert math.sin(0.5) in prog.constants
    f = compile_numpy(tree, ("x",), {"a": 0.25})
    assert float(f(0.3)) == pytest.approx(math.sin(0.5) + math.sin(0.3) ** 2, rel=1e-15)


def test_fully_constant_tree_costs_no_steps():
    tree = Bin("**", Call("cos", (Num(0.0),)), Call("exp", (Sym("a"),)))
    prog = lower([tree], ("x",), {"a": 1.0})
    assert prog.steps == []
    assert evaluate_constant(tree, {"a": 1.0}) == 1.0


def test_many_outputs_share_work():
    trees = [Call("exp", (X,)), Bin("*", Call("exp", (X,)), Y), Num(2.0), Y]
    prog = lower(trees, ("x", "y"), {})
    assert [op for op, _ in prog.steps] == ["exp", "*"]
    f = compile_numpy_many(trees, ("x", "y"), {})
    a, b, c, d = f(np.array([0.0, 1.0]), np.array([2.0, 3.0]))
    np.testing.assert_allclose(a, [1.0, math.e])
    np.testing.assert_allclose(b, [2.0, 3 * math.e])
    np.testing.assert_array_equal(c, [2.0, 2.0])
    np.testing.assert_array_equal(d, [2.0, 3.0])


def test_argument_count_checked():
    f = compile_numpy(X, ("x",), {})
    with pytest.raises(TypeError, match="expected 1 argument"):
        f(1.0, 2.0)
    with pytest.raises(ValueError, match="distinct"):
        compile_numpy(X, ("x", "x"), {})


def test_swing_rhs_expression():
    scope = Scope(states=("x1", "x2"), values=("a", "at", "w", "tau", "ye"), allow_delayed=True)
    tree = parse_expression("-a*x2 - at*x2(t - tau) + w - sin(x1 + ye)", scope)
    d = Delayed("x2", Sym("tau"))
    values = {"a": 0.05, "at": 0.125, "w": 0.5, "tau": 20.0, "ye": math.asin(0.5)}
    f = compile_numpy(tree, ("x1", "x2", "x2d"), values, delayed={d: "x2d"})
    rng = np.random.default_rng(3)
    x1, x2, x2d = rng.normal(size=(3, 50))
    want = [-0.05 * b - 0.125 * c + 0.5 - math.sin(a + math.asin(0.5))
            for a, b, c in zip(x1, x2, x2d)]
    np.testing.assert_allclose(f(x1, x2, x2d), want, rtol=1e-14, atol=1e-16)
    assert abs(float(f(0.0, 0.0, 0.0))) < 1e-15


def test_power_is_c_pow_for_scalar_and_array_exponents():
    # numpy's sqrt fast path for a scalar exponent 0.5 must not change the semantics
    f = compile_numpy(Bin("**", X, Y), ("x", "y"), {})
    g = compile_numpy(Bin("**", X, Num(0.5)), ("x",), {})
    xs = np.array([-np.inf, -4.0, -0.0, 0.0, 4.0, np.inf, np.nan])
    want = [math.inf, math.nan, 0.0, 0.0, 2.0, math.inf, math.nan]
    for got in (f(xs, 0.5), f(xs, np.full(7, 0.5)), g(xs),
                np.array([float(f(v, 0.5)) for v in xs])):
        np.testing.assert_array_equal(got, want)
        assert not np.signbit(got[2])
