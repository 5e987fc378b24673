"""The whitelisted parser: what it builds, what it refuses (and how), and that it runs no code."""

import ast
import builtins
import math
import os
import subprocess
import time

import pytest

from roa_cli.errors import ExpressionError, InputError
from roa_cli.expr.nodes import Bin, Call, Delayed, Neg, Num, Sym, to_text
from roa_cli.expr.parse import MAX_DEPTH, MAX_LENGTH, Scope, parse_expression

RHS = Scope(states=("x1", "x2"), values=("a", "at", "w", "tau", "ye"), allow_delayed=True)
FAMILY = Scope(states=("x1", "x2"), values=("tau",), variables=("theta", "p1", "p2"),
               allow_states=False)


def refused(text, scope=RHS, **where) -> ExpressionError:
    with pytest.raises(ExpressionError) as info:
        parse_expression(text, scope, where=where or None)
    return info.value


# -- what is accepted ----------------------------------------------------------------------

def test_swing_rhs_tree():
    tree = parse_expression("-a*x2 - at*x2(t - tau) + w - sin(x1 + ye)", RHS)
    expected = Bin("-", Bin("+", Bin("-", Bin("*", Neg(Sym("a")), Sym("x2")),
                                     Bin("*", Sym("at"), Delayed("x2", Sym("tau")))),
                            Sym("w")),
                   Call("sin", (Bin("+", Sym("x1"), Sym("ye")),)))
    assert tree == expected


def test_numbers_named_constants_and_unary_plus():
    assert parse_expression(3, RHS) == Num(3.0)
    assert parse_expression(2.5, RHS) == Num(2.5)
    assert parse_expression("pi", RHS) == Num(math.pi)
    assert parse_expression("+e", RHS) == Num(math.e)
    assert parse_expression("  1.5e-3 ", RHS) == Num(1.5e-3)


def test_x_of_t_is_the_current_value_and_delays_may_use_values():
    assert parse_expression("x2(t)", RHS) == Sym("x2")
    tree = parse_expression("x1(t - (2*tau/3 + a))", RHS)
    assert tree == Delayed("x1", Bin("+", Bin("/", Bin("*", Num(2.0), Sym("tau")), Num(3.0)),
                                     Sym("a")))


def test_family_expression_with_theta_and_at0():
    tree = parse_expression("p2 * at0(theta) + cos(4*pi/tau * theta)", FAMILY)
    assert {n for n in ("p2", "theta", "tau") if n in to_text(tree)} == {"p2", "theta", "tau"}


def test_variadic_min_max():
    tree = parse_expression("max(x1, x2, 0)", RHS)
    assert tree == Call("max", (Sym("x1"), Sym("x2"), Num(0.0)))


# -- refusals, one per class -----------------------------------------------------------------

@pytest.mark.parametrize("text, message", [
    ("x1.real", "attribute access not allowed"),
    ("__import__('os').system('ls')", "only calls of plain function names"),
    ("lambda: 1", "lambdas not allowed"),
    ("[x for x in x1]", "comprehensions not allowed"),
    ("max(1, (x for x in x1))", "comprehensions not allowed"),
    ("x1[0]", "subscripts not allowed"),
    ("'abc'", "only numbers are allowed as literals, not str"),
    ("b'x'", "only numbers are allowed as literals, not bytes"),
    ("f'{x1}'", "strings not allowed"),
    ("max(x1, x2, key=1)", "keyword arguments are not allowed"),
    ("x1 < 2", "comparisons not allowed"),
    ("x1 and x2", "boolean operators not allowed"),
    ("x1 if x2 else 1", "conditional expressions not allowed"),
    ("(y := 1)", "assignments not allowed"),
    ("x1 // 2", "operator FloorDiv is not allowed"),
    ("x1 % 2", "operator Mod is not allowed"),
    ("not x1", "operator Not is not allowed"),
    ("True", "not bool"),
    ("1j", "not complex"),
    ("sin(*x1)", "starred arguments"),
    ("sin", "function 'sin' used without a call"),
    ("x1 +", "syntax error"),
    ("", "empty expression"),
    ("1e400", "number literal is not finite"),
    ("99999999999999999999999", "integer literal too large"),
])
def test_refusal_classes(text, message):
    err = refused(text)
    assert message in str(err)
    assert isinstance(err, InputError) and err.exit_code == 2


def test_refusal_names_the_expression_and_the_part():
    err = refused("a * x1 + x1.real")
    assert err.expression == "a * x1 + x1.real"
    assert err.part == "x1.real"
    assert "'x1.real'" in str(err)


def test_location_is_attached():
    err = refused("sni(x1)", file="study.yaml", line=12, key="system.rhs.x1")
    assert (err.file, err.line, err.key) == ("study.yaml", 12, "system.rhs.x1")
    assert str(err).startswith("study.yaml:12, key 'system.rhs.x1': ")


def test_unknown_names_with_suggestions():
    err = refused("a*x1 + tua")
    assert "unknown name 'tua'; did you mean 'tau'?" in str(err)
    err = refused("sni(x1)")
    assert "unknown function 'sni'; did you mean 'sin'?" in str(err)
    err = refused("print(x1)")
    assert "unknown function 'print'" in str(err) and "did you mean" not in str(err)
    err = refused("zzz")
    assert str(err).startswith("unknown name 'zzz' (the names known here: a, at, w, tau, ye, "
                               "pi, e, x1, x2) in expression")
    err = refused("xx1(t - tau)")         # a delayed value of a misspelt state
    assert "unknown function 'xx1'; did you mean 'x1'? (a state" in str(err)


@pytest.mark.parametrize("text, message", [
    ("atan2(x1)", "function 'atan2' takes 2 argument(s), got 1"),
    ("sin(x1, x2)", "function 'sin' takes 1 argument(s), got 2"),
    ("min(x1)", "function 'min' takes at least 2 argument(s), got 1"),
    ("at0()", "function 'at0' takes 1 argument(s), got 0"),
])
def test_wrong_arity(text, message):
    assert message in str(refused(text))


@pytest.mark.parametrize("text, part", [
    ("x2(t - x1)", "x1"),          # state-dependent delay
    ("x2(t - t)", "t"),            # time-dependent delay
    ("x2(t - theta)", "theta"),
    ("x2(t - step(tau))", "step(tau)"),
])
def test_non_constant_delays(text, part):
    err = refused(text)
    assert "the delay must be a constant expression of parameters and constants" in str(err)
    assert err.part == part


@pytest.mark.parametrize("text", ["x2(t + tau)", "x2(1)", "x2(tau - t)"])
def test_delayed_value_form(text):
    assert "a delayed value is written x2(t - delay)" in str(refused(text))


def test_delayed_values_only_where_allowed():
    no_delay = Scope(states=("x1", "x2"), values=("tau",))
    assert "delayed values like 'x2(t - ...)' are not allowed here" in str(
        refused("x2(t - tau)", no_delay))
    assert "state 'x1' cannot be used here" in str(refused("p1 + x1", FAMILY))


def test_overflowing_constants_refused_quickly():
    t0 = time.perf_counter()
    err = refused("9**9**9")
    assert time.perf_counter() - t0 < 0.1
    assert "constant subexpression overflows" in str(err)
    t0 = time.perf_counter()
    for text in ("x1 + 10**400", "2**(2**(2**(2**(2**2))))", "exp(1000)", "1e308*10"):
        assert "constant subexpression" in str(refused(text))
    assert time.perf_counter() - t0 < 0.1
    for text in ("1/0", "log(0)", "(-8)**(1/3)", "asin(2)"):
        assert "constant subexpression overflows or is undefined" in str(refused(text))


def test_large_but_finite_constants_fold_check_passes():
    assert parse_expression("10**300 * x1", RHS) == Bin("*", Bin("**", Num(10.0), Num(300.0)),
                                                        Sym("x1"))
    parse_expression("2**-2000", RHS)   # underflows to 0: finite
    parse_expression("0.5**2000", RHS)
    assert "overflows" in str(refused("0.5**-2000"))


def test_huge_and_deep_input_refused_quickly():
    cases = {
        "x1+" * (MAX_LENGTH // 3 + 10) + "x1": f"longer than {MAX_LENGTH} characters",
        "(" * 250 + "1" + ")" * 250: f"nested deeper than {MAX_DEPTH}",
        "-" * 1000 + "1": f"nested deeper than {MAX_DEPTH}",
        "1+" * 1999 + "1": f"nested deeper than {MAX_DEPTH}",
        "sin(" * 150 + "x1" + ")" * 150: f"nested deeper than {MAX_DEPTH}",
    }
    for text, message in cases.items():
        t0 = time.perf_counter()
        err = refused(text)
        assert time.perf_counter() - t0 < 0.1
        assert message in str(err)
        assert len(str(err)) < 300   # the message quotes only the start of the text


def test_depth_just_below_the_limit_is_fine():
    text = "sin(" * (MAX_DEPTH - 2) + "x1" + ")" * (MAX_DEPTH - 2)
    tree = parse_expression(text, RHS)
    assert to_text(tree).count("sin(") == MAX_DEPTH - 2


def test_non_text_input():
    assert "a boolean is not an expression" in str(refused(True))
    assert "expected an expression (text or number), got list" in str(refused([1]))
    assert "expected an expression" in str(refused(None))


# -- parsing runs no code ----------------------------------------------------------------------

def test_parsing_runs_no_code(monkeypatch):
    """Hostile text must not import, call, compile to bytecode or evaluate anything."""
    def forbidden(*args, **kwargs):
        raise AssertionError(f"code was run: {args!r}")

    real_import = builtins.__import__
    real_compile = builtins.compile
    imported = []

    def guarded_import(name, *args, **kwargs):
        imported.append(name)
        if name.split(".")[0] in ("os", "subprocess", "sys", "shutil", "socket", "ctypes"):
            raise AssertionError(f"import of {name}")
        return real_import(name, *args, **kwargs)

    def ast_only_compile(source, filename, mode, flags=0, *args, **kwargs):
        # ast.parse calls compile() with PyCF_ONLY_AST: a tree, never a code object
        if not flags & ast.PyCF_ONLY_AST:
            raise AssertionError("compile() to bytecode")
        return real_compile(source, filename, mode, flags, *args, **kwargs)

    monkeypatch.setattr(os, "system", forbidden)
    monkeypatch.setattr(os, "popen", forbidden)
    monkeypatch.setattr(subprocess, "Popen", forbidden)
    monkeypatch.setattr(builtins, "eval", forbidden)
    monkeypatch.setattr(builtins, "exec", forbidden)
    monkeypatch.setattr(builtins, "open", forbidden)
    monkeypatch.setattr(builtins, "__import__", guarded_import)
    monkeypatch.setattr(builtins, "compile", ast_only_compile)
    hostile = [
        "__import__('os').system('touch /tmp/roa-pwned')",
        "os.system('ls')",
        "eval('1')",
        "exec('import os')",
        "open('/etc/passwd')",
        "(lambda: __import__('os'))()",
        "[c for c in ().__class__.__base__.__subclasses__()]",
        "x1.__class__",
        "globals()",
        "breakpoint()",
    ]
    for text in hostile:
        with pytest.raises(ExpressionError):
            parse_expression(text, RHS)
    # and a valid expression still parses under the same guards
    assert parse_expression("sin(x1) + x2(t - tau)", RHS) == Bin(
        "+", Call("sin", (Sym("x1"),)), Delayed("x2", Sym("tau")))
    assert not os.path.exists("/tmp/roa-pwned")
    assert "os" not in imported
