"""Numbers of a study: parameters, constants in order, and delay values (eq:RFDE_singleDelay).

A small exact evaluator over expression trees with given name values, built on
:func:`roa_cli.expr.parse.constant_value` (which bounds powers before computing them). The
loader uses it to check constants and delays where they are written (file, line, key);
:mod:`roa_cli.system` is the compiled, batched counterpart for everything numerical.
"""

from __future__ import annotations

import math
from typing import Mapping

from roa_cli.expr.nodes import Bin, Call, Delayed, Neg, Node, Num, Sym, to_text, walk
from roa_cli.expr.parse import constant_value


class UnknownName(KeyError):
    """A symbol without a value."""


def substitute(node: Node, values: Mapping[str, float]) -> Node:
    """``node`` with every symbol in ``values`` replaced by its number (delays included)."""
    if isinstance(node, Sym):
        return Num(float(values[node.name])) if node.name in values else node
    if isinstance(node, Num):
        return node
    if isinstance(node, Neg):
        return Neg(substitute(node.arg, values))
    if isinstance(node, Bin):
        return Bin(node.op, substitute(node.left, values), substitute(node.right, values))
    if isinstance(node, Call):
        return Call(node.func, tuple(substitute(a, values) for a in node.args))
    if isinstance(node, Delayed):
        return Delayed(node.state, substitute(node.delay, values))
    raise TypeError(f"not an expression node: {node!r}")


def evaluate(node: Node, values: Mapping[str, float]) -> float:
    """The value of ``node`` with the given name values.

    Raises UnknownName for a symbol without a value, ValueError for undefined results
    (``log(-1)``, ``1/0``, ``asin(2)``, a non-finite value) and OverflowError.
    """
    try:
        value = constant_value(substitute(node, values))
    except ZeroDivisionError:
        raise ValueError("division by zero") from None
    except ValueError:
        raise ValueError("math domain error") from None
    if value is None:
        missing = sorted(n.name for n in _syms(node) if n.name not in values)
        raise UnknownName(missing[0] if missing else to_text(node))
    if not math.isfinite(value):
        raise ValueError("the value is not finite")
    return float(value)


def _syms(node: Node):
    return [n for n in walk(node) if isinstance(n, Sym)]


def system_values(parameters: Mapping[str, float],
                  constants: tuple[tuple[str, Node], ...]) -> dict[str, float]:
    """Parameters, then the constants evaluated in order (each may use the earlier ones)."""
    values = {k: float(v) for k, v in parameters.items()}
    for name, node in constants:
        values[name] = evaluate(node, values)
    return values


def delay_values(rhs: tuple[Node, ...], values: Mapping[str, float]) -> list[tuple[float, Node, str]]:
    """Every delayed term of the rhs as (delay value, delay tree, state), in rhs order."""
    out = []
    seen = set()
    for f in rhs:
        for n in walk(f):
            if isinstance(n, Delayed) and n not in seen:
                seen.add(n)
                out.append((evaluate(n.delay, values), n.delay, n.state))
    return out
