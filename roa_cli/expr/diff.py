"""Symbolic derivatives on expression trees, and a safe simplifier.

:func:`derivative` differentiates with respect to a plain name (a current state value, a
parameter, a constant) or one ``state(t - delay)`` term. Delays are held fixed: a delayed term
does not depend on the names in its delay expression. The Jacobians of the linearisation
x'(t) = A0 x(t) + sum_k A_k x(t - tau_k) about an equilibrium (of eq:RFDE_singleDelay; the
characteristic equation of sec:BifApproach) are built from these trees.

:func:`simplify` folds number-only subtrees (never a power that overflows, nor anything that
is not finite or raises) and applies the identities ``x+0, x*1, x*0, x/1, 0/x, x**1, x**0,
1**x, --x``. The zero identities assume finite operands: they are meant for derivative trees,
where ``0 * f`` stands for "does not depend on".
"""

from __future__ import annotations

import math
from typing import Union

from roa_cli.expr.nodes import FUNCTIONS, Bin, Call, Delayed, Neg, Node, Num, Sym, children
from roa_cli.expr.parse import constant_value

ZERO = Num(0.0)
ONE = Num(1.0)
TWO = Num(2.0)

Wrt = Union[str, Delayed]


def _fold(node: Node) -> Node:
    """``node`` as a number if all its operands are numbers and the value is finite."""
    if not all(isinstance(c, Num) for c in children(node)):
        return node
    try:
        value = constant_value(node)
    except (OverflowError, ValueError, ZeroDivisionError):
        return node
    if value is None or not math.isfinite(value):
        return node
    return Num(float(value))


def _is(node: Node, value: float) -> bool:
    return isinstance(node, Num) and node.value == value


def neg(a: Node) -> Node:
    if isinstance(a, Num):
        return Num(-a.value)
    if isinstance(a, Neg):
        return a.arg
    return Neg(a)


def add(a: Node, b: Node) -> Node:
    if _is(a, 0.0):
        return b
    if _is(b, 0.0):
        return a
    if isinstance(b, Neg):
        return sub(a, b.arg)
    return _fold(Bin("+", a, b))


def sub(a: Node, b: Node) -> Node:
    if _is(b, 0.0):
        return a
    if _is(a, 0.0):
        return neg(b)
    if isinstance(b, Neg):
        return add(a, b.arg)
    return _fold(Bin("-", a, b))


def mul(a: Node, b: Node) -> Node:
    if _is(a, 0.0) or _is(b, 0.0):
        return ZERO
    if _is(a, 1.0):
        return b
    if _is(b, 1.0):
        return a
    if _is(a, -1.0):
        return neg(b)
    if _is(b, -1.0):
        return neg(a)
    return _fold(Bin("*", a, b))


def div(a: Node, b: Node) -> Node:
    if _is(a, 0.0) and not _is(b, 0.0):
        return ZERO
    if _is(b, 1.0):
        return a
    return _fold(Bin("/", a, b))


def power(a: Node, b: Node) -> Node:
    if _is(b, 0.0) or _is(a, 1.0):
        return ONE
    if _is(b, 1.0):
        return a
    return _fold(Bin("**", a, b))


def call(func: str, *args: Node) -> Node:
    return _fold(Call(func, tuple(args)))


_BIN = {"+": add, "-": sub, "*": mul, "/": div, "**": power}


def simplify(node: Node) -> Node:
    """The tree rebuilt bottom-up with constant folding and the identities above."""
    memo: dict[Node, Node] = {}

    def s(n: Node) -> Node:
        hit = memo.get(n)
        if hit is not None:
            return hit
        if isinstance(n, (Num, Sym)):
            out = n
        elif isinstance(n, Delayed):
            out = Delayed(n.state, s(n.delay))
        elif isinstance(n, Neg):
            out = neg(s(n.arg))
        elif isinstance(n, Bin):
            out = _BIN[n.op](s(n.left), s(n.right))
        elif isinstance(n, Call):
            out = call(n.func, *(s(a) for a in n.args))
        else:
            raise TypeError(f"not an expression node: {n!r}")
        memo[n] = out
        return out

    return s(node)


def _binary(func: str, args: tuple[Node, ...]) -> Node:
    """Variadic min/max as a left-nested chain of binary calls."""
    out = args[0]
    for a in args[1:]:
        out = Call(func, (out, a))
    return out


def _outer(func: str, u: Node) -> Node:
    """g'(u) for a one-argument function g."""
    if func == "sin":
        return call("cos", u)
    if func == "cos":
        return neg(call("sin", u))
    if func == "tan":
        return div(ONE, power(call("cos", u), TWO))
    if func == "exp":
        return call("exp", u)
    if func == "log":
        return div(ONE, u)
    if func == "sqrt":
        return div(Num(0.5), call("sqrt", u))
    if func == "abs":
        return call("sign", u)
    if func in ("sign", "step", "at0"):
        return ZERO
    if func == "tanh":   # 1/cosh^2 rather than 1 - tanh^2: no cancellation for large |u|
        return div(ONE, power(call("cosh", u), TWO))
    if func == "sinh":
        return call("cosh", u)
    if func == "cosh":
        return call("sinh", u)
    if func == "asin":
        return div(ONE, call("sqrt", sub(ONE, power(u, TWO))))
    if func == "acos":
        return neg(div(ONE, call("sqrt", sub(ONE, power(u, TWO)))))
    if func == "atan":
        return div(ONE, add(ONE, power(u, TWO)))
    raise ValueError(f"no derivative rule for {func!r}")  # pragma: no cover


_ONE_ARG = [f for f, (lo, hi) in FUNCTIONS.items() if lo == hi == 1]
assert set(_ONE_ARG) | {"atan2", "min", "max"} == set(FUNCTIONS)


def derivative(node: Node, wrt: Wrt) -> Node:
    """d node / d wrt, simplified. ``wrt``: a name (``Sym`` name) or a ``Delayed`` term.

    Rules: the chain rule for every whitelisted function; ``abs -> sign``; ``sign``, ``step``
    and ``at0`` have derivative 0 (almost everywhere); ``min(a, b)`` has derivative
    ``step(b - a) a' + (1 - step(b - a)) b'`` (and ``max`` alike); ``atan2(y, x)`` gives
    ``(x y' - y x') / (x**2 + y**2)``; ``u**v`` gives ``v u**(v-1) u'`` plus
    ``u**v log(u) v'`` only when ``v`` depends on ``wrt``.
    """
    if isinstance(wrt, Sym):
        wrt = wrt.name
    memo: dict[Node, Node] = {}

    def d(n: Node) -> Node:
        hit = memo.get(n)
        if hit is not None:
            return hit
        out = _rule(n)
        memo[n] = out
        return out

    def _rule(n: Node) -> Node:
        if isinstance(n, Num):
            return ZERO
        if isinstance(n, Sym):
            return ONE if isinstance(wrt, str) and n.name == wrt else ZERO
        if isinstance(n, Delayed):
            return ONE if n == wrt else ZERO
        if isinstance(n, Neg):
            return neg(d(n.arg))
        if isinstance(n, Bin):
            u, v = n.left, n.right
            du, dv = d(u), d(v)
            if n.op == "+":
                return add(du, dv)
            if n.op == "-":
                return sub(du, dv)
            if n.op == "*":
                return add(mul(du, v), mul(u, dv))
            if n.op == "/":
                return sub(div(du, v), div(mul(u, dv), power(v, TWO)))
            # u ** v
            term = ZERO
            if not _is(du, 0.0):
                term = mul(mul(v, power(u, sub(v, ONE))), du)
            if not _is(dv, 0.0):
                term = add(term, mul(mul(power(u, v), call("log", u)), dv))
            return term
        if isinstance(n, Call):
            if n.func in ("min", "max"):
                if len(n.args) > 2:
                    return d(_binary(n.func, n.args))
                a, b = n.args
                da, db = d(a), d(b)
                if _is(da, 0.0) and _is(db, 0.0):
                    return ZERO
                # s = 1 where the first argument is the one taken (ties: the first)
                s = call("step", sub(b, a) if n.func == "min" else sub(a, b))
                return add(mul(s, da), mul(sub(ONE, s), db))
            if n.func == "atan2":
                y, x = n.args
                dy, dx = d(y), d(x)
                if _is(dy, 0.0) and _is(dx, 0.0):
                    return ZERO
                return div(sub(mul(x, dy), mul(y, dx)), add(power(x, TWO), power(y, TWO)))
            (u,) = n.args
            du = d(u)
            if _is(du, 0.0):
                return ZERO
            return mul(_outer(n.func, u), du)
        raise TypeError(f"not an expression node: {n!r}")

    return d(node)


def gradient(node: Node, wrts: tuple[Wrt, ...]) -> tuple[Node, ...]:
    """The derivatives of ``node`` with respect to each of ``wrts``."""
    return tuple(derivative(node, w) for w in wrts)
