"""Study expressions -> expression trees, through Python's ``ast`` in eval mode and a whitelist.

Nothing is evaluated here: the text is parsed by ``ast.parse(text, mode="eval")`` (which runs no
code) and every node of the Python tree is checked against a whitelist before a
:mod:`roa_cli.expr.nodes` tree is built. Accepted: numbers, names from a :class:`Scope`,
``+ - * / **``, unary minus (and plus), calls of the contract's functions, and ``x(t - d)`` on
state names where ``d`` is an expression of parameters and constants (a constant delay).
Refused with a message naming the expression and the offending part: attribute access,
subscripts, lambdas, comprehensions, keywords, strings, comparisons, unknown names or calls,
state- or time-dependent delays, and over-long or over-deep input.

The text is ASCII: Python would fold Unicode look-alikes of letters (``ａ``, U+FF41) into plain
names and read ``#`` as the start of a comment, so both are refused before parsing, as are
number literals other than plain decimals (``0x10``, ``0b101``, ``1_000``).
"""

from __future__ import annotations

import ast
import math
import re
from dataclasses import dataclass, field

from roa_cli.errors import ExpressionError
from roa_cli.expr.nodes import (FUNCTIONS, NAMED_CONSTANTS, Bin, Call, Delayed, Neg, Node, Num,
                                Sym)

#: longest accepted expression text (characters)
MAX_LENGTH = 4000
#: deepest accepted expression tree (operators and calls nested in each other; parentheses
#: that only group do not count)
MAX_DEPTH = 60
#: characters refused before parsing (the rest of ASCII goes to the whitelist of nodes)
_REFUSED = re.compile("[#\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\U0010ffff]")
#: a plain decimal number literal
_DECIMAL = re.compile(r"^(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$")


@dataclass(frozen=True)
class Scope:
    """The names an expression may use.

    ``states`` may appear as current values (``x1``) and, if ``allow_delayed``, as delayed
    values ``x1(t - tau)``. ``values`` are parameters and constants (numbers at compile time).
    ``variables`` are further free names (``theta``, family parameters ``p1``...).
    """

    states: tuple[str, ...] = ()
    values: tuple[str, ...] = ()
    variables: tuple[str, ...] = ()
    allow_delayed: bool = False
    allow_states: bool = True
    functions: frozenset[str] = field(default_factory=lambda: frozenset(FUNCTIONS))

    def known(self) -> list[str]:
        names = list(self.values) + list(self.variables) + list(NAMED_CONSTANTS)
        if self.allow_states:
            names += list(self.states)
        return names


_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}


def parse_expression(text: object, scope: Scope, *, where: dict | None = None) -> Node:
    """Parse one study expression into a tree, or raise :class:`ExpressionError`.

    ``text`` may be a string or a number (YAML gives numbers for ``x1: 0``). ``where``
    (``file``, ``line``, ``key``) is attached to errors.
    """
    where = where or {}
    if isinstance(text, bool):
        raise ExpressionError("a boolean is not an expression", expression=str(text), **where)
    if isinstance(text, int) and abs(text) > 2 ** 63:
        raise ExpressionError("integer literal too large", expression=_clip(str(text)), **where)
    if isinstance(text, float) and not math.isfinite(text):
        raise ExpressionError("number literal is not finite", expression=str(text), **where)
    if isinstance(text, (int, float)):
        return Num(float(text))
    if not isinstance(text, str):
        raise ExpressionError(f"expected an expression (text or number), got {type(text).__name__}",
                              **where)
    src = text.strip()
    if not src:
        raise ExpressionError("empty expression", expression=text, **where)
    if len(src) > MAX_LENGTH:
        raise ExpressionError(f"expression longer than {MAX_LENGTH} characters",
                              expression=src[:60] + "...", **where)
    _check_characters(src, where)
    try:
        tree = ast.parse(src, mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"syntax error ({exc.msg})", expression=src, **where) from None
    except (RecursionError, MemoryError, ValueError):
        raise ExpressionError("expression too complex to parse", expression=src[:60] + "...",
                              **where) from None
    return _Builder(src, scope, where).build(tree.body, 0)


def _check_characters(src: str, where: dict) -> None:
    """Refuse characters outside the expression alphabet (naming the first one) and
    parentheses nested deeper than MAX_DEPTH."""
    bad = _REFUSED.search(src)
    if bad is not None:
        ch = bad.group()
        code = f"U+{ord(ch):04X}"
        if 0xDC80 <= ord(ch) <= 0xDCFF:
            what, why = f"the byte 0x{ord(ch) - 0xDC00:02X}", " (it is not UTF-8 text)"
        elif ch == "#":
            what, why = "'#'", " (Python would read the rest as a comment)"
        elif ord(ch) > 127:
            what, why = f"the character {code} {ch!r}", (" (expressions are ASCII: Python "
                                                        "would read look-alikes such as "
                                                        "U+FF41 as plain letters)")
        else:
            what, why = f"the character {ch!r}", ""
        raise ExpressionError(f"{what} is not allowed in an expression{why}",
                              expression=_clip(src), **where)
    depth = deepest = 0
    for ch in src:
        if ch == "(":
            depth += 1
            deepest = max(deepest, depth)
        elif ch == ")":
            depth -= 1
    if deepest > MAX_DEPTH:
        raise ExpressionError(f"expression nested deeper than {MAX_DEPTH} (parentheses)",
                              expression=_clip(src), **where)


class _Builder:
    def __init__(self, src: str, scope: Scope, where: dict):
        self.src = src
        self.scope = scope
        self.where = where

    def fail(self, message: str, node: ast.AST | None = None) -> ExpressionError:
        part = None
        if node is not None:
            try:
                part = ast.get_source_segment(self.src, node)
            except Exception:  # pragma: no cover - positions missing on synthetic nodes
                part = None
        return ExpressionError(message, expression=_clip(self.src), part=_clip(part),
                               **self.where)

    def build(self, node: ast.AST, depth: int) -> Node:
        if depth > MAX_DEPTH:
            raise self.fail(f"expression nested deeper than {MAX_DEPTH}", node)
        if isinstance(node, ast.Constant):
            value = node.value
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.fail(f"only numbers are allowed as literals, not {type(value).__name__}",
                                node)
            literal = ast.get_source_segment(self.src, node)
            if literal is not None and not _DECIMAL.match(literal):
                raise self.fail(f"'{literal}' is not a plain decimal number (write 16, not "
                                "0x10; 1000, not 1_000)", node)
            if isinstance(value, int) and abs(value) > 2 ** 63:
                raise self.fail("integer literal too large", node)
            if isinstance(value, float) and not math.isfinite(value):
                raise self.fail("number literal is not finite", node)
            if value == 0 and literal is not None and re.match(r"^[0-9.]*[1-9]", literal):
                raise self.fail(f"{literal} is too small for a double (it would be read as 0)",
                                node)
            return Num(float(value))
        if isinstance(node, ast.Name):
            return self.name(node)
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                return Neg(self.build(node.operand, depth + 1))
            if isinstance(node.op, ast.UAdd):
                return self.build(node.operand, depth + 1)
            raise self.fail(f"operator {type(node.op).__name__} is not allowed", node)
        if isinstance(node, ast.BinOp):
            op = _BINOPS.get(type(node.op))
            if op is None:
                raise self.fail(f"operator {type(node.op).__name__} is not allowed "
                                "(only + - * / **)", node)
            out = Bin(op, self.build(node.left, depth + 1), self.build(node.right, depth + 1))
            self.check_constant(out, node)
            return out
        if isinstance(node, ast.Call):
            return self.call(node, depth)
        kind = type(node).__name__
        hints = {"Attribute": "attribute access", "Subscript": "subscripts",
                 "Lambda": "lambdas", "ListComp": "comprehensions",
                 "GeneratorExp": "comprehensions", "SetComp": "comprehensions",
                 "DictComp": "comprehensions", "Compare": "comparisons",
                 "BoolOp": "boolean operators", "IfExp": "conditional expressions",
                 "NamedExpr": "assignments", "JoinedStr": "strings"}
        raise self.fail(f"{hints.get(kind, kind)} not allowed in an expression", node)

    def check_constant(self, out: Node, node: ast.AST) -> None:
        """Refuse number-only subexpressions that overflow (``9**9**9``) without computing them
        in full: powers are bounded through logarithms before anything is raised."""
        try:
            value = constant_value(out)
        except (OverflowError, ValueError, ZeroDivisionError):
            raise self.fail("constant subexpression overflows or is undefined", node) from None
        if value is not None and not math.isfinite(value):
            raise self.fail("constant subexpression is not finite", node)

    def name(self, node: ast.Name) -> Node:
        ident = node.id
        scope = self.scope
        if ident in scope.values or ident in scope.variables:
            return Sym(ident)
        if ident in scope.states:
            if not scope.allow_states:
                raise self.fail(f"state '{ident}' cannot be used here", node)
            return Sym(ident)
        if ident in NAMED_CONSTANTS:
            return Num(NAMED_CONSTANTS[ident])
        if ident in FUNCTIONS:
            raise self.fail(f"function '{ident}' used without a call", node)
        known = list(scope.known())
        listed = ", ".join(known) if known else "none"
        raise self.fail(f"unknown name '{ident}'{suggestion(ident, known)} (the names known "
                        f"here: {listed})", node)

    def call(self, node: ast.Call, depth: int) -> Node:
        if not isinstance(node.func, ast.Name):
            raise self.fail("only calls of plain function names are allowed", node)
        if node.keywords:
            raise self.fail("keyword arguments are not allowed", node)
        if any(isinstance(a, ast.Starred) for a in node.args):
            raise self.fail("starred arguments are not allowed", node)
        fname = node.func.id
        if fname in self.scope.states:
            return self.delayed(node, fname, depth)
        if fname not in FUNCTIONS or fname not in self.scope.functions:
            known = sorted(self.scope.functions)
            hint = suggestion(fname, known)
            if self.scope.allow_delayed and self.scope.states:
                near = suggestion(fname, list(self.scope.states))
                if near and not hint:      # a delayed value of a misspelt state
                    hint = near + " (a state: delayed values are written state(t - d))"
            raise self.fail(f"unknown function '{fname}'{hint}", node)
        lo, hi = FUNCTIONS[fname]
        nargs = len(node.args)
        if nargs < lo or (hi is not None and nargs > hi):
            want = f"{lo}" if lo == hi else f"at least {lo}"
            raise self.fail(f"function '{fname}' takes {want} argument(s), got {nargs}", node)
        out = Call(fname, tuple(self.build(a, depth + 1) for a in node.args))
        self.check_constant(out, node)
        return out

    def delayed(self, node: ast.Call, state: str, depth: int) -> Node:
        if not self.scope.allow_delayed:
            raise self.fail(f"delayed values like '{state}(t - ...)' are not allowed here", node)
        if len(node.args) != 1:
            raise self.fail(f"a delayed value is written {state}(t - delay)", node)
        arg = node.args[0]
        if isinstance(arg, ast.Name) and arg.id == "t":
            return Sym(state)  # x(t) is the current value
        if not (isinstance(arg, ast.BinOp) and isinstance(arg.op, ast.Sub)
                and isinstance(arg.left, ast.Name) and arg.left.id == "t"):
            raise self.fail(f"a delayed value is written {state}(t - delay) with a constant delay",
                            arg)
        delay_scope = Scope(values=self.scope.values, allow_states=False,
                            functions=self.scope.functions - {"at0", "step"})
        try:
            delay = _Builder(self.src, delay_scope, self.where).build(arg.right, depth + 1)
        except ExpressionError:
            raise self.fail("the delay must be a constant expression of parameters and constants "
                            "(no states, t or theta)", arg.right) from None
        return Delayed(state, delay)


_FOLD = {"sin": math.sin, "cos": math.cos, "tan": math.tan, "exp": math.exp, "log": math.log,
         "sqrt": math.sqrt, "abs": abs, "tanh": math.tanh, "sinh": math.sinh, "cosh": math.cosh,
         "asin": math.asin, "acos": math.acos, "atan": math.atan, "atan2": math.atan2,
         "min": min, "max": max, "sign": lambda v: math.copysign(1.0, v) if v else 0.0,
         "at0": lambda v: 1.0 if v == 0 else 0.0, "step": lambda v: 1.0 if v >= 0 else 0.0}


def constant_value(node: Node) -> float | None:
    """The value of a number-only tree, or None if it uses any name.

    Raises OverflowError for results beyond float range; a power is checked through
    ``|exponent| * log|base|`` before it is evaluated, so ``9**9**9`` costs nothing.
    """
    if isinstance(node, Num):
        return node.value
    if isinstance(node, (Sym, Delayed)):
        return None
    if isinstance(node, Neg):
        v = constant_value(node.arg)
        return None if v is None else -v
    if isinstance(node, Bin):
        a = constant_value(node.left)
        b = constant_value(node.right)
        if a is None or b is None:
            return None
        if node.op == "+":
            return a + b
        if node.op == "-":
            return a - b
        if node.op == "*":
            return a * b
        if node.op == "/":
            return a / b
        if a != 0 and b * math.log(abs(a)) > 709:   # (tiny results underflow harmlessly)
            raise OverflowError("power overflows")
        return math.pow(a, b)
    if isinstance(node, Call):
        args = [constant_value(a) for a in node.args]
        if any(v is None for v in args):
            return None
        return float(_FOLD[node.func](*args))
    return None


#: longest expression (or part) quoted in a message
MAX_QUOTE = 120


def _clip(text: str | None) -> str | None:
    if text is None or len(text) <= MAX_QUOTE:
        return text
    return text[:MAX_QUOTE] + "..."


def suggestion(word: str, candidates: list[str] | tuple[str, ...]) -> str:
    """``"; did you mean 'x'?"`` for the nearest candidate, or ``""``."""
    import difflib

    close = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    return f"; did you mean '{close[0]}'?" if close else ""
