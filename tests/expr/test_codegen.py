"""Generated numba kernels agree with the numpy backend; the source is audited and cached."""

import ast
import math
import os
from pathlib import Path

import numpy as np
import pytest

from roa_cli.expr import codegen
from roa_cli.expr.codegen import (CodegenError, audit, compile_source, function_source,
                                  jac_source, literal, rhs_source)
from roa_cli.expr.nodes import FUNCTIONS, Bin, Call, Num, Sym
from roa_cli.expr.parse import Scope, parse_expression
from roa_cli.study.schema import SystemSpec
from roa_cli.system import compile_system


def make_spec(states, parameters, rhs, constants=()):
    values = tuple(parameters) + tuple(name for name, _ in constants)
    const_nodes = []
    for k, (name, text) in enumerate(constants):
        scope = Scope(values=tuple(parameters) + tuple(n for n, _ in constants[:k]))
        const_nodes.append((name, parse_expression(text, scope)))
    scope = Scope(states=tuple(states), values=values, allow_delayed=True)
    return SystemSpec(states=tuple(states), parameters=dict(parameters),
                      constants=tuple(const_nodes),
                      rhs=tuple(parse_expression(t, scope) for t in rhs), rhs_text=tuple(rhs))


# one system that uses every function and operator, two delays, and hazards on purpose:
# negative bases with non-integer exponents, division by zero, log/sqrt/asin outside their
# domains; both backends must produce the same numbers, nan and inf included
ALL = make_spec(
    ("u", "v", "w", "z"),
    {"a": 0.3, "tau1": 1.0, "tau2": 2.5, "big": 1e300},
    [
        "sin(u) + cos(v) * tan(w) - exp(u(t - tau1)) / (1 + z*z) + u / v",
        "log(u) + sqrt(v) - abs(w) * sign(z) + tanh(u(t - tau2)) + u ** a + v ** w",
        "sinh(w) - cosh(z) + asin(u) + acos(v(t - tau1)) + atan(w) + atan2(z, u) + c2",
        "min(u, v, w(t - tau2)) * max(v, z) + at0(u) + step(v) - u**3 + 1/(z - z) + big*big*w",
    ],
    constants=[("c1", "2*a"), ("c2", "c1 ** 2 - pi")],
)


def test_the_test_system_covers_the_whitelist():
    used = {n.func for tree in ALL.rhs for n in _walk(tree) if isinstance(n, Call)}
    assert used == set(FUNCTIONS)
    ops = {n.op for tree in ALL.rhs for n in _walk(tree) if isinstance(n, Bin)}
    assert ops == {"+", "-", "*", "/", "**"}


def _walk(tree):
    from roa_cli.expr.nodes import walk
    return walk(tree)


@pytest.fixture(scope="module")
def all_system():
    return compile_system(ALL)


def random_inputs(rng, n, K, count):
    x = rng.normal(scale=1.5, size=(count, n))
    xd = rng.normal(scale=1.5, size=(K, count, n))
    x[::7] = 0.0           # exact zeros: sign, at0, step, 1/0, log(0), 0**a
    xd[:, ::5] = 0.0
    x[1::9, 0] = -0.0
    return x, xd


def agree(got, want, atol=1e-300):
    """Equal to 1e-14 relative (or ``atol``), with nan where nan and the same infinities."""
    got, want = np.asarray(got), np.asarray(want)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    finite = np.isfinite(want)
    assert np.array_equal(got[~finite & ~np.isnan(want)], want[~finite & ~np.isnan(want)])
    np.testing.assert_allclose(got[finite], want[finite], rtol=1e-14, atol=atol)


def test_numba_rhs_agrees_with_numpy(all_system):
    s = all_system
    rhs = s.numba_rhs()
    rng = np.random.default_rng(0)
    x, xd = random_inputs(rng, s.n, s.K, 300)
    want = s.rhs(x, xd)
    got = np.empty_like(want)
    out = np.empty(s.n)
    for b in range(x.shape[0]):
        rhs(x[b], np.ascontiguousarray(xd[:, b]), out)
        got[b] = out
    # sin and cos are roa_cli.expr.vmath's (within 1 ulp of libm), numpy's are its own: one
    # ulp of an O(1) term, which a sum that nearly cancels turns into 1e-14 relative
    agree(got, want, atol=1e-14)
    # the hazards really occurred: some nan and some inf in the reference
    assert np.isnan(want).any() and np.isinf(want).any()


def test_hazards_give_nan_and_inf_in_both(all_system):
    s = all_system
    rhs = s.numba_rhs()
    x = np.array([[-8.0, -2.0, 0.5, 1.0]])        # (-8)**0.3 and (-2)**0.5 are nan
    xd = np.zeros((s.K, 1, s.n))
    out = np.empty(s.n)
    rhs(x[0], xd[:, 0].copy(), out)
    want = s.rhs(x, xd)[0]
    assert math.isnan(want[1]) and math.isnan(out[1])
    assert want[3] == out[3] or (math.isnan(want[3]) and math.isnan(out[3]))
    agree(out, want)


def test_numba_jac_agrees_with_numpy(all_system):
    s = all_system
    jac = s.numba_jac()
    rng = np.random.default_rng(1)
    x, xd = random_inputs(rng, s.n, s.K, 200)
    A0_ref, A_ref = s.jac(x, xd)
    A0 = np.full((s.n, s.n), 7.0)      # garbage: every entry must be written
    A = np.full((s.K, s.n, s.n), 7.0)
    for b in range(x.shape[0]):
        jac(x[b], np.ascontiguousarray(xd[:, b]), A0, A)
        agree(A0, A0_ref[b])
        agree(A, A_ref[:, b])


def test_swing_kernels_and_their_source():
    spec = make_spec(("x1", "x2"), {"a": 0.05, "at": 0.125, "w": 0.5, "tau": 20.0},
                     ["x2", "-a*x2 - at*x2(t - tau) + w - sin(x1 + ye)"],
                     constants=[("ye", "asin(w)")])
    s = compile_system(spec)
    src = rhs_source(s)
    assert src.startswith("def rhs(x, xd, out):\n")
    assert "xd[0, 1]" in src and repr(math.asin(0.5)) in src
    # study names never reach the source: only arguments, temporaries, math.* and vmath.*
    names = {n.id for n in ast.walk(ast.parse(src)) if isinstance(n, ast.Name)}
    assert names - {"x", "xd", "out", "math", "vmath"} == {
        f"v{i}" for i in (0, 1, 2, 8, 9, 10, 11, 12, 13, 14)}
    assert "vmath.sin(v12)" in src
    for name in ("ye", "tau", "x1", "x2", "asin", "w -"):
        assert name not in src
    jsrc = jac_source(s)
    assert jsrc.startswith("def jac(x, xd, A0, A):\n")
    assert "A[0, 1, 1] = (-0.125)" in jsrc
    rhs, jac = s.numba_rhs(), s.numba_jac()
    out = np.empty(2)
    rhs(np.zeros(2), np.zeros((1, 2)), out)
    assert np.all(np.abs(out) <= 1e-15)
    A0, A = np.empty((2, 2)), np.empty((1, 2, 2))
    jac(np.zeros(2), np.zeros((1, 2)), A0, A)
    np.testing.assert_allclose(A0, [[0.0, 1.0], [-math.cos(math.asin(0.5)), -0.05]],
                               rtol=1e-15)
    np.testing.assert_array_equal(A, [[[0.0, 0.0], [0.0, -0.125]]])


def test_system_without_delays():
    s = compile_system(make_spec(("x",), {"k": 2.0}, ["-k*x + x**3"]))
    rhs, jac = s.numba_rhs(), s.numba_jac()
    out = np.empty(1)
    rhs(np.array([2.0]), np.zeros((0, 1)), out)
    assert out[0] == 4.0
    A0, A = np.empty((1, 1)), np.empty((0, 1, 1))
    jac(np.array([2.0]), np.zeros((0, 1)), A0, A)
    assert A0[0, 0] == 10.0


def test_kernels_are_cached_per_process_and_on_disk(all_system):
    s = all_system
    assert s.numba_rhs() is s.numba_rhs()
    twin = compile_system(ALL)            # same trees, same values: same kernel
    assert twin.numba_rhs() is s.numba_rhs()
    other = s.with_values(a=0.4)          # another value: another source, another kernel
    assert rhs_source(other) != rhs_source(s)
    folder = codegen.cache_dir()
    if folder is not None:
        files = sorted(p.name for p in folder.glob("roa_rhs_*.py"))
        assert files
        # next to the generated source, or under NUMBA_CACHE_DIR where that is set
        numba_dir = os.environ.get("NUMBA_CACHE_DIR")
        where = Path(numba_dir) if numba_dir else folder / "__pycache__"
        index = list(where.rglob("roa_rhs_*.nbi"))
        assert index, f"numba wrote no cache index for the generated source under {where}"


def test_cache_can_be_switched_off(monkeypatch, tmp_path):
    monkeypatch.setenv("ROA_NUMBA_CACHE", "0")
    assert codegen.cache_dir() is None
    monkeypatch.setenv("ROA_NUMBA_CACHE", "1")
    monkeypatch.setenv("ROA_CACHE_DIR", str(tmp_path))
    assert codegen.cache_dir() == tmp_path / "numba"


def test_uncached_compile_works(monkeypatch):
    monkeypatch.setenv("ROA_NUMBA_CACHE", "0")
    src = function_source("rhs", ("x", "xd", "out"),
                          [("out[0]", Bin("*", Sym("q"), Num(3.0)))], {"q": "x[0]"}, {})
    kernel = compile_source(src, "rhs", ("x", "xd", "out"))
    out = np.empty(1)
    kernel(np.array([2.0]), np.zeros((0, 1)), out)
    assert out[0] == 6.0


def test_inline_functions_match_numpy_on_special_values():
    from roa_cli.expr.compile import compile_numpy_many
    a, b = Sym("a"), Sym("b")
    trees = [Call("min", (a, b)), Call("max", (a, b)), Call("min", (b, a)),
             Call("max", (b, a)), Call("sign", (a,)), Call("at0", (a,)), Call("step", (a,)),
             Call("abs", (a,)), Bin("/", a, b), Bin("**", a, b)]
    src = function_source("f", ("x", "out"), [(f"out[{i}]", t) for i, t in enumerate(trees)],
                          {"a": "x[0]", "b": "x[1]"}, {})
    kernel = compile_source(src, "f", ("x", "out"))
    f = compile_numpy_many(trees, ("a", "b"), {})
    special = [0.0, -0.0, 1.0, -1.0, 0.5, -2.5, np.inf, -np.inf, np.nan, 1e-310]
    out = np.empty(len(trees))
    for u in special:
        for v in special:
            kernel(np.array([u, v]), out)
            agree(out, np.array([float(r) for r in f(u, v)]))


@pytest.mark.parametrize("value", [0.0, -0.0, 1.5, -1.5, 1e-300, -2.5e300, 5e-324,
                                   math.pi, 1 / 3, 123456789.123, np.nextafter(1.0, 2.0)])
def test_literals_round_trip_exactly(value):
    text = literal(value)
    back = ast.literal_eval(text)
    assert back == value and math.copysign(1.0, back) == math.copysign(1.0, value)


def test_non_finite_literals():
    assert literal(float("inf")) == "math.inf"
    assert literal(float("-inf")) == "(-math.inf)"
    assert literal(float("nan")) == "math.nan"


def test_non_finite_constants_reach_the_kernel():
    src = function_source("f", ("x", "out"),
                          [("out[0]", Bin("/", Num(1.0), Num(0.0))),
                           ("out[1]", Call("log", (Num(-1.0),))),
                           ("out[2]", Bin("-", Sym("s"), Call("log", (Num(0.0),))))],
                          {"s": "x[0]"}, {})
    assert "math.inf" in src and "math.nan" in src
    kernel = compile_source(src, "f", ("x", "out"))
    out = np.empty(3)
    kernel(np.array([1.0]), out)
    assert out[0] == np.inf and np.isnan(out[1]) and out[2] == np.inf


@pytest.mark.parametrize("source", [
    "import os\n",
    "def f(x, out):\n    import os\n",
    "def f(x, out):\n    out[0] = open('x')\n",
    "def f(x, out):\n    out[0] = x.__class__\n",
    "def f(x, out):\n    out[0] = math.__dict__\n",
    "def f(x, out):\n    out[0] = 'a'\n",
    "def f(x, out):\n    out[0] = y\n",
    "def f(x, out):\n    out[0] = (lambda: 1)()\n",
    "@numba.njit\ndef f(x, out):\n    out[0] = 1.0\n",
    "def f(x, out, extra):\n    out[0] = 1.0\n",
    "def f(x, out):\n    out[0] = 1.0\ndef g():\n    pass\n",
    "def f(x, out):\n    for i in x:\n        out[0] = i\n",
])
def test_audit_refuses_anything_not_generated(source):
    with pytest.raises(CodegenError):
        audit(source, ("x", "out"))


def test_audit_accepts_generated_sources(all_system):
    audit(rhs_source(all_system), ("x", "xd", "out"))
    audit(jac_source(all_system), ("x", "xd", "A0", "A"))


def test_compile_time_is_reported(all_system, monkeypatch, tmp_path):
    # a fresh cache directory forces a real compilation; the time is logged and measured
    monkeypatch.setenv("ROA_CACHE_DIR", str(tmp_path))
    src = rhs_source(all_system).replace("def rhs(", "def rhs2(")
    kernel = compile_source(src, "rhs2", ("x", "xd", "out"))
    seconds = codegen.warm(kernel, np.zeros(4), np.zeros((2, 4)), np.zeros(4))
    assert 0.0 < seconds < 60.0
    assert os.path.exists(tmp_path / "numba")


@pytest.mark.parametrize("source", [
    "def f(x, out):\n    for l in range(x):\n        out[l] = 1.0\n",
    "def f(x, out):\n    for l in range(1000):\n        out[l] = 1.0\n",
    "def f(x, out):\n    for v1 in range(8):\n        out[0] = 1.0\n",
    "def f(x, out):\n    for l in range(8):\n        out[l] = 1.0\n    else:\n        pass\n",
    "def f(x, out):\n    out[0] = range(3)\n",
    "def f(x, out):\n    out[0] = vmath.source_digest()\n",
    "def f(x, out):\n    for l in range(8):\n        for l in range(2.0):\n            pass\n",
])
def test_audit_refuses_other_loops_and_calls(source):
    with pytest.raises(CodegenError):
        audit(source, ("x", "out"))


def _tile_inputs(s, rng, lanes):
    x, xd = random_inputs(rng, s.n, s.K, lanes)
    x[3, 0] = 3.0e6            # sin/cos arguments beyond vmath.SMALL: the scalar pass
    x[5, 1] = -1e9
    x[6, 0] = np.nan
    x[8, 2] = np.inf
    return x, xd


def test_rhs_tile_equals_rhs_bit_for_bit(all_system):
    s = all_system
    L = codegen.TILE
    off = codegen.tile_layout(s.n, s.K)
    audit(codegen.rhs_tile_source(s), ("w",))
    tile, rhs = s.numba_rhs_tile(), s.numba_rhs()
    rng = np.random.default_rng(4)
    for _ in range(3):
        x, xd = _tile_inputs(s, rng, L)
        w = np.zeros(off["size"])
        w[:s.n * L] = x.T.ravel()
        w[off["xd"]:off["out"]] = xd.transpose(0, 2, 1).ravel()   # (K, n, L)
        tile(w)
        got = w[off["out"]:off["out"] + s.n * L].reshape(s.n, L).T
        out = np.empty(s.n)
        for b in range(L):
            rhs(x[b], np.ascontiguousarray(xd[:, b]), out)
            np.testing.assert_array_equal(got[b], out)


def test_rhs_tile_without_trigonometry_has_one_loop():
    spec = make_spec(("x",), {"tau": 1.0}, ["-x(t - tau) + x**3"])
    src = codegen.rhs_tile_source(compile_system(spec))
    assert src.count("for l in range") == 1 and "vmath" not in src


def test_many_sines_are_called_with_the_same_values(monkeypatch):
    """A scalar kernel with more than INLINE_TRIG_UP_TO sines calls vmath.sin_call (compile
    time linear in their number) and computes what the inlined form computes, bit for bit."""
    import numba

    from roa_cli.study.load import load_study_text
    from tests.systems import swing_ring

    system = compile_system(load_study_text(swing_ring(3)).system)   # 9 sines
    called = rhs_source(system)
    assert "vmath.sin_call(" in called and "vmath.sin(" not in called
    monkeypatch.setattr(codegen, "INLINE_TRIG_UP_TO", 100)
    inlined = rhs_source(system)
    assert "vmath.sin(" in inlined and "vmath.sin_call(" not in inlined
    fns = [compile_source(src, "rhs", ("x", "xd", "out"), disk_cache=False)
           for src in (called, inlined)]

    @numba.njit
    def run(f, X, XD, out):
        for i in range(X.shape[0]):
            f(X[i], XD[i], out[i])

    rng = np.random.default_rng(3)
    for scale in (1.0, 30.0, 1e7):
        X = rng.normal(size=(4000, system.n)) * scale
        XD = rng.normal(size=(4000, system.K, system.n)) * scale
        outs = [np.zeros_like(X), np.zeros_like(X)]
        for f, out in zip(fns, outs):
            run(f, X, XD, out)
        np.testing.assert_array_equal(outs[0].view(np.int64), outs[1].view(np.int64))
