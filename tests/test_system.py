"""The compiled System: the paper's examples, delays, Jacobians and parameter derivatives."""

import math

import numpy as np
import pytest

from roa_cli.errors import ExpressionError, InputError
from roa_cli.expr.nodes import Sym
from roa_cli.expr.parse import Scope, parse_expression
from roa_cli.study.schema import SystemSpec
from roa_cli.system import compile_system


def make_spec(states, parameters, rhs, constants=()):
    """A SystemSpec from text (the YAML loader is not needed for these tests)."""
    const_nodes = []
    for k, (name, text) in enumerate(constants):
        scope = Scope(values=tuple(parameters) + tuple(n for n, _ in constants[:k]))
        const_nodes.append((name, parse_expression(text, scope)))
    values = tuple(parameters) + tuple(name for name, _ in constants)
    scope = Scope(states=tuple(states), values=values, allow_delayed=True)
    return SystemSpec(states=tuple(states), parameters=dict(parameters),
                      constants=tuple(const_nodes),
                      rhs=tuple(parse_expression(t, scope) for t in rhs), rhs_text=tuple(rhs))


# eq:delayedSwingEq with eq:param_swing_eq
SWING = make_spec(("x1", "x2"), {"a": 0.05, "at": 0.125, "w": 0.5, "tau": 20},
                  ["x2", "-a*x2 - at*x2(t - tau) + w - sin(x1 + ye)"],
                  constants=[("ye", "asin(w)")])
# the scalar example (eq:scalarExample): x' = -x - x(t - tau) + x^3
SCALAR = make_spec(("x",), {"tau": 1.0}, ["-x - x(t - tau) + x**3"])


def fd_jacobians(system, x, xd, h=1e-6):
    """Central differences of rhs in every current and delayed component."""
    B, n = x.shape
    A0 = np.zeros((B, n, n))
    A = np.zeros((system.K, B, n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        A0[:, :, j] = (system.rhs(x + e, xd) - system.rhs(x - e, xd)) / (2 * h)
        for k in range(system.K):
            up, dn = xd.copy(), xd.copy()
            up[k, :, j] += h
            dn[k, :, j] -= h
            A[k, :, :, j] = (system.rhs(x, up) - system.rhs(x, dn)) / (2 * h)
    return A0, A


# -- the swing equation ----------------------------------------------------------------------

def test_swing_structure():
    s = compile_system(SWING)
    assert s.states == ("x1", "x2") and s.n == 2
    assert list(s.values) == ["a", "at", "w", "tau", "ye"]
    assert s.values["ye"] == math.asin(0.5)
    assert s.values["tau"] == 20.0 and isinstance(s.values["tau"], float)
    assert s.delays == (20.0,) and s.K == 1 and s.tau_max == 20.0
    assert s.delay_nodes == (Sym("tau"),)
    assert s.delayed_states == ((1,),)
    assert s.history_states == (1,)


def test_swing_rhs_vanishes_at_the_equilibrium():
    s = compile_system(SWING)
    zero = np.zeros((1, 2))
    assert np.all(np.abs(s.rhs(zero, np.zeros((1, 1, 2)))) <= 1e-15)
    assert np.all(np.abs(s.equilibrium_residual(zero)) <= 1e-15)
    # the other equilibrium of the pendulum: x1 = pi - 2 ye
    other = np.array([[math.pi - 2 * math.asin(0.5), 0.0]])
    assert np.all(np.abs(s.equilibrium_residual(other)) <= 1e-15)


def test_swing_rhs_against_the_formula():
    s = compile_system(SWING)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 2))
    xd = rng.normal(size=(1, 50, 2))
    out = s.rhs(x, xd)
    assert out.shape == (50, 2)
    ye = math.asin(0.5)
    np.testing.assert_array_equal(out[:, 0], x[:, 1])
    want = -0.05 * x[:, 1] - 0.125 * xd[0, :, 1] + 0.5 - np.sin(x[:, 0] + ye)
    np.testing.assert_allclose(out[:, 1], want, rtol=1e-14, atol=1e-16)
    # the delayed x1 is never read
    xd2 = xd.copy()
    xd2[0, :, 0] = np.nan
    np.testing.assert_array_equal(s.rhs(x, xd2), out)


def test_swing_jacobians():
    s = compile_system(SWING)
    rng = np.random.default_rng(1)
    x = rng.normal(size=(20, 2))
    xd = rng.normal(size=(1, 20, 2))
    A0, A = s.jac(x, xd)
    assert A0.shape == (20, 2, 2) and A.shape == (1, 20, 2, 2)
    F0, F = fd_jacobians(s, x, xd)
    np.testing.assert_allclose(A0, F0, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(A, F, rtol=1e-7, atol=1e-9)
    # exactly: the linearisation of eq:delayedSwingEq
    ye = math.asin(0.5)
    np.testing.assert_allclose(A0[:, 1, 0], -np.cos(x[:, 0] + ye), rtol=1e-15)
    np.testing.assert_array_equal(A0[:, 0], [[0.0, 1.0]] * 20)
    np.testing.assert_array_equal(A0[:, 1, 1], -0.05)
    np.testing.assert_array_equal(A[0], [[[0.0, 0.0], [0.0, -0.125]]] * 20)


def test_swing_parameter_derivatives_by_the_chain_rule():
    s = compile_system(SWING)
    rng = np.random.default_rng(2)
    x = rng.normal(size=(10, 2))
    xd = rng.normal(size=(1, 10, 2))
    h = 1e-6
    for name in ("a", "at", "w"):
        p = s.values[name]
        fd = (s.with_values(**{name: p + h}).rhs(x, xd)
              - s.with_values(**{name: p - h}).rhs(x, xd)) / (2 * h)
        np.testing.assert_allclose(s.dparam(x, xd, name), fd, rtol=1e-7, atol=1e-9)
    # w enters directly and through ye = asin(w): 1 - cos(x1 + ye) / sqrt(1 - w^2)
    ye = math.asin(0.5)
    want = 1 - np.cos(x[:, 0] + ye) / math.sqrt(1 - 0.25)
    np.testing.assert_allclose(s.dparam(x, xd, "w")[:, 1], want, rtol=1e-14)
    # delays are held fixed; their own derivative is separate
    np.testing.assert_array_equal(s.dparam(x, xd, "tau"), 0.0)
    np.testing.assert_array_equal(s.ddelay("tau"), [1.0])
    np.testing.assert_array_equal(s.ddelay("w"), [0.0])
    with pytest.raises(InputError, match="'ye' is not a parameter"):
        s.dparam(x, xd, "ye")
    with pytest.raises(InputError, match="did you mean 'tau'"):
        s.ddelay("tua")


def test_with_values_changes_delays_and_constants():
    s = compile_system(SWING)
    t = s.with_values(tau=5)
    assert t.delays == (5.0,) and t.tau_max == 5.0
    assert s.delays == (20.0,)        # the original is unchanged
    u = t.with_values(w=0.25)          # overrides accumulate
    assert u.delays == (5.0,) and u.values["ye"] == math.asin(0.25)
    assert u.overrides == {"tau": 5, "w": 0.25}
    x = np.array([[0.3, -0.2]])
    xd = np.array([[[0.0, 0.4]]])
    assert u.rhs(x, xd)[0, 1] == pytest.approx(
        -0.05 * -0.2 - 0.125 * 0.4 + 0.25 - math.sin(0.3 + math.asin(0.25)), rel=1e-15)


def test_overrides_must_be_parameters():
    with pytest.raises(InputError, match="cannot set 'ye': it is a constant"):
        compile_system(SWING, {"ye": 1.0})
    with pytest.raises(InputError, match="did you mean 'tau'"):
        compile_system(SWING, {"tua": 1.0})


def test_numba_kernels_match_numpy_and_are_built_once():
    s = compile_system(SWING)
    rhs = s.numba_rhs()
    assert s.numba_rhs() is rhs
    rng = np.random.default_rng(3)
    x = rng.normal(size=(5, 2))
    xd = rng.normal(size=(1, 5, 2))
    want = s.rhs(x, xd)
    A0_ref, A_ref = s.jac(x, xd)
    jac = s.numba_jac()
    out, A0, A = np.empty(2), np.empty((2, 2)), np.empty((1, 2, 2))
    for b in range(5):
        rhs(x[b], xd[:, b].copy(), out)
        np.testing.assert_allclose(out, want[b], rtol=1e-14, atol=1e-16)
        jac(x[b], xd[:, b].copy(), A0, A)
        np.testing.assert_allclose(A0, A0_ref[b], rtol=1e-14)
        np.testing.assert_array_equal(A, A_ref[:, b])


# -- the scalar example ----------------------------------------------------------------------

def test_scalar_example():
    s = compile_system(SCALAR)
    assert s.delays == (1.0,) and s.delayed_states == ((0,),) and s.history_states == (0,)
    eq = np.array([[0.0], [math.sqrt(2.0)], [-math.sqrt(2.0)]])
    assert np.all(np.abs(s.equilibrium_residual(eq)) <= 1e-15)
    A0, A = s.jac(eq, np.broadcast_to(eq, (1, 3, 1)).copy())
    np.testing.assert_allclose(A0[:, 0, 0], [-1.0, 5.0, 5.0], rtol=1e-15)
    np.testing.assert_array_equal(A[0, :, 0, 0], [-1.0, -1.0, -1.0])
    rng = np.random.default_rng(4)
    x = rng.normal(size=(30, 1))
    xd = rng.normal(size=(1, 30, 1))
    np.testing.assert_allclose(s.rhs(x, xd)[:, 0], -x[:, 0] - xd[0, :, 0] + x[:, 0] ** 3,
                               rtol=1e-14, atol=1e-15)
    F0, F = fd_jacobians(s, x, xd)
    A0, A = s.jac(x, xd)
    np.testing.assert_allclose(A0, F0, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(A, F, rtol=1e-7, atol=1e-8)


# -- delays ------------------------------------------------------------------------------------

def test_two_distinct_delays_sorted_ascending():
    spec = make_spec(("x", "y"), {"tau1": 3.0, "tau2": 0.5, "k": 2.0},
                     ["-x(t - tau1) + y(t - tau2)", "x(t - tau2) - k*y + y(t - tau2)"])
    s = compile_system(spec)
    assert s.delays == (0.5, 3.0)
    assert s.delay_nodes == (Sym("tau2"), Sym("tau1"))
    assert s.delayed_states == ((0, 1), (0,))
    assert s.history_states == (0, 1)
    assert s.tau_max == 3.0
    rng = np.random.default_rng(5)
    x = rng.normal(size=(8, 2))
    xd = rng.normal(size=(2, 8, 2))
    out = s.rhs(x, xd)
    np.testing.assert_allclose(out[:, 0], -xd[1, :, 0] + xd[0, :, 1], rtol=1e-15)
    np.testing.assert_allclose(out[:, 1], xd[0, :, 0] - 2 * x[:, 1] + xd[0, :, 1],
                               rtol=1e-15)
    A0, A = s.jac(x, xd)
    np.testing.assert_array_equal(A0[0], [[0.0, 0.0], [0.0, -2.0]])
    np.testing.assert_array_equal(A[0, 0], [[0.0, 1.0], [1.0, 1.0]])
    np.testing.assert_array_equal(A[1, 0], [[-1.0, 0.0], [0.0, 0.0]])
    assert s.with_values(tau2=7.0).delays == (3.0, 7.0)
    np.testing.assert_array_equal(s.ddelay("tau1"), [0.0, 1.0])


def test_equal_delays_written_differently_merge():
    # tau*0.1*10 is not bitwise tau for tau = 1.7: merged by value, to rounding
    assert 1.7 * 0.1 * 10 != 1.7
    spec = make_spec(("x", "y"), {"tau": 1.7, "a": 0.0},
                     ["x(t - tau) + y(t - 2*tau/2)", "x(t - (tau + a)) - y(t - tau*0.1*10)"],
                     constants=[("T", "tau * 1")])
    s = compile_system(spec)
    assert s.K == 1 and s.delays == (1.7,)
    assert s.delayed_states == ((0, 1),)
    x = np.zeros((1, 2))
    xd = np.array([[[2.0, 5.0]]])
    np.testing.assert_allclose(s.rhs(x, xd), [[7.0, -3.0]])
    # delays that differ are kept apart: a = 0.1 splits them
    t = s.with_values(a=0.1)
    assert t.delays == (1.7, 1.8) and t.delayed_states == ((0, 1), (0,))


def test_equal_delays_from_different_parameters_merge_by_value():
    spec = make_spec(("x",), {"t1": 2.0, "t2": 2.0}, ["-x(t - t1) - x(t - t2)"])
    s = compile_system(spec)
    assert s.delays == (2.0,)
    A0, A = s.jac(np.zeros((1, 1)), np.zeros((1, 1, 1)))
    assert A[0, 0, 0, 0] == -2.0
    assert s.with_values(t2=3.0).delays == (2.0, 3.0)


def test_negative_delay_refused_naming_it():
    spec = make_spec(("x1", "x2"), {"tau": 20.0},
                     ["x2", "-x2(t - (tau - 30))"])
    with pytest.raises(ExpressionError) as info:
        compile_system(spec)
    msg = str(info.value)
    assert "the delay of x2 in the rhs of x2 is negative (-10.0)" in msg
    assert "(tau - 30.0)" in msg
    assert info.value.key == "system.rhs.x2"
    ok = compile_system(make_spec(("x",), {"tau": 20.0}, ["-x(t - tau)"]))
    with pytest.raises(ExpressionError, match=r"negative \(-1.0\) in expression 'tau'"):
        ok.with_values(tau=-1)


def test_non_finite_delay_refused():
    spec = make_spec(("x",), {"tau": 20.0}, ["-x(t - sqrt(tau - 30))"])
    with pytest.raises(ExpressionError, match="is not finite"):
        compile_system(spec)
    spec = make_spec(("x",), {"tau": 20.0}, ["-x(t - tau/0.0)"])
    with pytest.raises(ExpressionError, match="is not finite"):
        compile_system(spec)


def test_zero_delay_is_allowed():
    s = compile_system(make_spec(("x",), {"tau": 0.0}, ["-x(t - tau)"]))
    assert s.delays == (0.0,) and s.tau_max == 0.0
    np.testing.assert_array_equal(s.equilibrium_residual(np.array([[2.0]])), [[-2.0]])


def test_constants_in_order_and_non_finite_constants_refused():
    spec = make_spec(("x",), {"a": 2.0}, ["c2 * x"],
                     constants=[("c1", "a**2"), ("c2", "c1 + 1")])
    s = compile_system(spec)
    assert s.values == {"a": 2.0, "c1": 4.0, "c2": 5.0}
    assert s.with_values(a=3).values["c2"] == 10.0
    np.testing.assert_allclose(s.dparam(np.ones((1, 1)), None, "a"), [[4.0]])  # 2a * x
    bad = make_spec(("x",), {"w": 2.0}, ["x"], constants=[("ye", "asin(w)")])
    with pytest.raises(ExpressionError, match="constant 'ye' evaluates to nan") as info:
        compile_system(bad)
    assert info.value.key == "system.constants.ye"


def test_system_without_delays():
    s = compile_system(make_spec(("x", "y"), {"k": 1.0}, ["y", "-k*x"]))
    assert s.K == 0 and s.delays == () and s.tau_max == 0.0 and s.history_states == ()
    x = np.array([[1.0, 2.0]])
    np.testing.assert_array_equal(s.rhs(x, np.zeros((0, 1, 2))), [[2.0, -1.0]])
    np.testing.assert_array_equal(s.rhs(x, None), [[2.0, -1.0]])
    A0, A = s.jac(x, None)
    assert A.shape == (0, 1, 2, 2)
    np.testing.assert_array_equal(A0, [[[0.0, 1.0], [-1.0, 0.0]]])


def test_constant_rhs_broadcasts_over_the_batch():
    s = compile_system(make_spec(("x", "y"), {"k": 3.0}, ["k", "0"]))
    out = s.rhs(np.zeros((4, 2)), None)
    np.testing.assert_array_equal(out, [[3.0, 0.0]] * 4)


def test_shapes_are_checked():
    s = compile_system(SWING)
    with pytest.raises(ValueError, match=r"x must have shape \(B, 2\)"):
        s.rhs(np.zeros(2), np.zeros((1, 1, 2)))
    with pytest.raises(ValueError, match=r"xd must have shape \(1, B, 2\)"):
        s.rhs(np.zeros((3, 2)), np.zeros((3, 2)))


def test_unreadable_disk_cache_falls_back_to_compiling(monkeypatch, tmp_path, caplog):
    import os
    import sys

    if os.environ.get("NUMBA_CACHE_DIR"):
        pytest.skip("NUMBA_CACHE_DIR moves numba's cache files away from ROA_CACHE_DIR")

    from roa_cli.expr import codegen
    monkeypatch.setenv("ROA_CACHE_DIR", str(tmp_path))
    spec = make_spec(("x",), {"tau": 1.25}, ["-x - x(t - tau) + 2*x**3"])
    compile_system(spec).numba_rhs()
    # a later process: nothing in memory, and the cached machine code is damaged
    for key in [k for k in codegen._COMPILED]:
        monkeypatch.delitem(codegen._COMPILED, key)
    for name in [m for m in sys.modules if m.startswith("roa_cli._generated.")]:
        monkeypatch.delitem(sys.modules, name)
    damaged = list((tmp_path / "numba" / "__pycache__").glob("*.nbc"))
    assert damaged
    for path in damaged:
        path.write_bytes(b"garbage")
    rhs = compile_system(spec).numba_rhs()
    out = np.empty(1)
    rhs(np.array([2.0]), np.array([[1.0]]), out)
    assert out[0] == -2.0 - 1.0 + 16.0
    assert "unusable" in caplog.text
