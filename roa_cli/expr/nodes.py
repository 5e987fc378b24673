"""The expression tree: the only form in which study expressions exist after parsing.

Every backend (numpy closures, generated numba source, symbolic derivatives) works from these
nodes, never from study text. Nodes are immutable and hashable, so trees can be compared and
used as dictionary keys (common subexpressions, derivative caches).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Union


@dataclass(frozen=True)
class Num:
    """A floating point literal."""

    value: float


@dataclass(frozen=True)
class Sym:
    """A name: a state (current value), parameter, constant, family parameter, ``theta``, ``t``."""

    name: str


@dataclass(frozen=True)
class Neg:
    """Unary minus."""

    arg: "Node"


@dataclass(frozen=True)
class Bin:
    """A binary operation; ``op`` is one of ``+ - * / **``."""

    op: str
    left: "Node"
    right: "Node"


@dataclass(frozen=True)
class Call:
    """A call of a whitelisted function (see ``FUNCTIONS``)."""

    func: str
    args: tuple["Node", ...]


@dataclass(frozen=True)
class Delayed:
    """``state(t - delay)``: the value of a state ``delay`` time units ago.

    ``delay`` is an expression of parameters and constants only (a constant discrete delay).
    """

    state: str
    delay: "Node"


Node = Union[Num, Sym, Neg, Bin, Call, Delayed]

BINARY_OPS = ("+", "-", "*", "/", "**")

#: function name -> (minimum, maximum) number of arguments (None: unbounded)
FUNCTIONS: dict[str, tuple[int, int | None]] = {
    "sin": (1, 1), "cos": (1, 1), "tan": (1, 1), "exp": (1, 1), "log": (1, 1),
    "sqrt": (1, 1), "abs": (1, 1), "sign": (1, 1), "tanh": (1, 1), "sinh": (1, 1),
    "cosh": (1, 1), "asin": (1, 1), "acos": (1, 1), "atan": (1, 1), "atan2": (2, 2),
    "min": (2, None), "max": (2, None),
    "at0": (1, 1),   # 1 where the argument is exactly 0, else 0 (the jump family)
    "step": (1, 1),  # Heaviside: 1 for s >= 0, else 0
}

#: named mathematical constants
NAMED_CONSTANTS: dict[str, float] = {"pi": 3.141592653589793, "e": 2.718281828459045}

#: names that can never be used for states, parameters or constants
RESERVED = frozenset(FUNCTIONS) | frozenset(NAMED_CONSTANTS) | {"t", "theta"}


def children(node: Node) -> tuple[Node, ...]:
    """The direct subexpressions of ``node``."""
    if isinstance(node, Neg):
        return (node.arg,)
    if isinstance(node, Bin):
        return (node.left, node.right)
    if isinstance(node, Call):
        return node.args
    if isinstance(node, Delayed):
        return (node.delay,)
    return ()


def walk(node: Node) -> Iterator[Node]:
    """All nodes of the tree, parents before children."""
    stack = [node]
    while stack:
        cur = stack.pop()
        yield cur
        stack.extend(reversed(children(cur)))


def symbols(node: Node) -> set[str]:
    """Names used as plain symbols (current state values, parameters, ...)."""
    return {n.name for n in walk(node) if isinstance(n, Sym)}


def delayed_terms(node: Node) -> set[Delayed]:
    """Every ``state(t - delay)`` term in the tree."""
    return {n for n in walk(node) if isinstance(n, Delayed)}


def to_text(node: Node) -> str:
    """A canonical, fully parenthesised text of the tree (for messages and hashing)."""
    if isinstance(node, Num):
        return repr(float(node.value))
    if isinstance(node, Sym):
        return node.name
    if isinstance(node, Neg):
        return f"(-{to_text(node.arg)})"
    if isinstance(node, Bin):
        return f"({to_text(node.left)} {node.op} {to_text(node.right)})"
    if isinstance(node, Call):
        return f"{node.func}({', '.join(to_text(a) for a in node.args)})"
    if isinstance(node, Delayed):
        return f"{node.state}(t - {to_text(node.delay)})"
    raise TypeError(f"not an expression node: {node!r}")


def substitute(node: Node, mapping: "dict[Node, Node]") -> Node:
    """The tree with every subtree found in ``mapping`` replaced (outermost match wins)."""
    memo: dict[Node, Node] = {}

    def sub(n: Node) -> Node:
        if n in mapping:
            return mapping[n]
        hit = memo.get(n)
        if hit is not None:
            return hit
        if isinstance(n, Neg):
            out: Node = Neg(sub(n.arg))
        elif isinstance(n, Bin):
            out = Bin(n.op, sub(n.left), sub(n.right))
        elif isinstance(n, Call):
            out = Call(n.func, tuple(sub(a) for a in n.args))
        elif isinstance(n, Delayed):
            out = Delayed(n.state, sub(n.delay))
        else:
            out = n
        memo[n] = out
        return out

    return sub(node)
