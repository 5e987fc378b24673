"""The reference backend: expression trees -> numpy functions (closures, never ``eval``).

A tree is lowered once into a straight-line program over numpy ufuncs: every distinct subtree
becomes one step (common subexpressions are computed once per call), subtrees that use no
variable are evaluated at compile time, and parameter/constant values are inlined as numbers.
Calling the result runs the steps in order on the arguments, with numpy broadcasting.

Semantics (shared with the numba backend, :mod:`roa_cli.expr.codegen`): IEEE arithmetic, so
``1/0 = inf``, ``(-8)**(1/3) = nan``, ``log(0) = -inf``; these are data, never warnings or
errors (evaluation runs under ``np.errstate(all="ignore")``); ``**`` is C ``pow`` for every
shape of its operands. ``at0(s)`` is 1 where ``s == 0``
and 0 elsewhere, ``step(s)`` is 1 for ``s >= 0`` and 0 elsewhere (nan gives 0 for both),
``sign`` is ``np.sign``, ``min``/``max`` are ``np.minimum``/``np.maximum`` (nan propagates).
"""

from __future__ import annotations

from typing import Callable, Mapping, Sequence

import numpy as np

from roa_cli.errors import ExpressionError
from roa_cli.expr.nodes import FUNCTIONS, Bin, Call, Delayed, Neg, Node, Num, Sym, to_text


def _at0(s):
    return np.where(s == 0.0, 1.0, 0.0)


def _step(s):
    return np.where(s >= 0.0, 1.0, 0.0)


#: whitelisted function name -> numpy implementation (min/max are applied pairwise)
NUMPY_FUNCTIONS: dict[str, Callable] = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log,
    "sqrt": np.sqrt, "abs": np.abs, "sign": np.sign, "tanh": np.tanh, "sinh": np.sinh,
    "cosh": np.cosh, "asin": np.arcsin, "acos": np.arccos, "atan": np.arctan,
    "atan2": np.arctan2, "min": np.minimum, "max": np.maximum, "at0": _at0, "step": _step,
}

def _power(a, b):
    """C ``pow`` semantics: numpy's fast path for a scalar exponent 0.5 is ``sqrt``, which
    differs from ``pow`` at -inf (nan, not inf) and -0.0 (-0.0, not 0.0); restore ``pow``."""
    r = np.power(a, b)
    if np.ndim(b) == 0 and b == 0.5:
        r = np.where(np.asarray(a) == -np.inf, np.inf, np.abs(r))
    return r


#: binary operator -> numpy implementation
NUMPY_OPERATORS: dict[str, Callable] = {
    "+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide, "**": _power,
}

assert set(NUMPY_FUNCTIONS) == set(FUNCTIONS)


class Program:
    """A lowered tree list: ``slots`` = arguments, then folded constants, then step results.

    ``steps[i] = (func, refs)`` computes slot ``n_args + len(constants) + i`` from the slots
    ``refs``; ``outputs`` are the slots of the compiled trees, in order. Built by
    :func:`lower`; read by both backends so that they fold and share subexpressions alike.
    """

    def __init__(self, n_args: int):
        self.n_args = n_args
        self.constants: list[float] = []
        self.steps: list[tuple[str, tuple[int, ...]]] = []  # op name, provisional refs
        self.outputs: list[int] = []
        self._kinds: list[tuple[str, int]] = []  # provisional id -> ("arg"|"const"|"step", i)

    # provisional ids are renumbered by finish(): args first, then constants, then steps
    def _new(self, kind: str, index: int) -> int:
        self._kinds.append((kind, index))
        return len(self._kinds) - 1

    def finish(self) -> None:
        n_const = len(self.constants)
        final = []
        for kind, i in self._kinds:
            if kind == "arg":
                final.append(i)
            elif kind == "const":
                final.append(self.n_args + i)
            else:
                final.append(self.n_args + n_const + i)
        self.steps = [(op, tuple(final[r] for r in refs)) for op, refs in self.steps]
        self.outputs = [final[o] for o in self.outputs]
        self._kinds = []


def _apply(op: str, args: Sequence):
    """One step: an operator (``+ - * / ** neg``) or a whitelisted function."""
    if op == "neg":
        return np.negative(args[0])
    if op in NUMPY_OPERATORS:
        return NUMPY_OPERATORS[op](args[0], args[1])
    return NUMPY_FUNCTIONS[op](*args)


def lower(nodes: Sequence[Node], variables: Sequence[str], values: Mapping[str, float], *,
          delayed: Mapping[Delayed, str] | None = None) -> Program:
    """Lower trees into a :class:`Program` (constant folding and subexpression sharing).

    ``variables``: free names, one argument each, in order. ``values``: numbers for every other
    name (parameters, constants). ``delayed``: the variable name standing for each
    ``state(t - delay)`` term. Raises :class:`ExpressionError` for a name with neither.
    """
    variables = tuple(variables)
    if len(set(variables)) != len(variables):
        raise ValueError(f"variables must be distinct: {variables}")
    prog = Program(len(variables))
    arg_id = {name: prog._new("arg", i) for i, name in enumerate(variables)}
    delayed = dict(delayed or {})
    memo: dict[Node, tuple[int, float | None]] = {}
    const_id: dict[float | str, int] = {}

    def constant(value: float) -> tuple[int, float]:
        value = float(value)
        key = value if value == value else "nan"
        if key == 0.0:
            key = repr(value)  # keep 0.0 and -0.0 apart
        if key not in const_id:
            prog.constants.append(value)
            const_id[key] = prog._new("const", len(prog.constants) - 1)
        return const_id[key], value

    def step(op: str, kids: list[tuple[int, float | None]]) -> tuple[int, float | None]:
        if all(v is not None for _, v in kids):
            with np.errstate(all="ignore"):
                return constant(_apply(op, [np.float64(v) for _, v in kids]))
        prog.steps.append((op, tuple(i for i, _ in kids)))
        return prog._new("step", len(prog.steps) - 1), None

    def visit(node: Node) -> tuple[int, float | None]:
        hit = memo.get(node)
        if hit is not None:
            return hit
        if isinstance(node, Num):
            out = constant(node.value)
        elif isinstance(node, Sym):
            if node.name in arg_id:
                out = (arg_id[node.name], None)
            elif node.name in values:
                out = constant(values[node.name])
            else:
                raise ExpressionError(f"name '{node.name}' has no value",
                                      expression=to_text(current[0]))
        elif isinstance(node, Delayed):
            name = delayed.get(node)
            if name is None or name not in arg_id:
                raise ExpressionError(f"delayed value {to_text(node)} has no binding",
                                      expression=to_text(current[0]))
            out = (arg_id[name], None)
        elif isinstance(node, Neg):
            out = step("neg", [visit(node.arg)])
        elif isinstance(node, Bin):
            out = step(node.op, [visit(node.left), visit(node.right)])
        elif isinstance(node, Call):
            kids = [visit(a) for a in node.args]
            if node.func in ("min", "max"):
                out = kids[0]
                for k in kids[1:]:
                    out = step(node.func, [out, k])
            else:
                out = step(node.func, kids)
        else:
            raise TypeError(f"not an expression node: {node!r}")
        memo[node] = out
        return out

    current: list[Node] = [Num(0.0)]
    for node in nodes:
        current[0] = node
        prog.outputs.append(visit(node)[0])
    prog.finish()
    return prog


def _runner(prog: Program) -> Callable[..., tuple[np.ndarray, ...]]:
    n_args = prog.n_args
    constants = [np.float64(c) for c in prog.constants]
    steps = []
    for op, refs in prog.steps:
        if op == "neg":
            steps.append((np.negative, refs))
        elif op in NUMPY_OPERATORS:
            steps.append((NUMPY_OPERATORS[op], refs))
        else:
            steps.append((NUMPY_FUNCTIONS[op], refs))
    outputs = tuple(prog.outputs)

    def run(*args) -> tuple[np.ndarray, ...]:
        if len(args) != n_args:
            raise TypeError(f"expected {n_args} argument(s), got {len(args)}")
        regs = [np.asarray(a, dtype=float) for a in args]
        shape = np.broadcast_shapes(*(r.shape for r in regs))
        regs.extend(constants)
        get = regs.__getitem__
        with np.errstate(all="ignore"):
            for func, refs in steps:
                regs.append(func(*map(get, refs)))
        result = []
        for o in outputs:
            r = regs[o]
            if o < n_args or not isinstance(r, np.ndarray) or r.shape != shape:
                r = np.array(np.broadcast_to(r, shape), dtype=float)
            result.append(r)
        return tuple(result)

    return run


def compile_numpy_many(nodes: Sequence[Node], variables: Sequence[str],
                       values: Mapping[str, float], *,
                       delayed: Mapping[Delayed, str] | None = None
                       ) -> Callable[..., tuple[np.ndarray, ...]]:
    """Compile several trees into one function ``f(*arrays) -> tuple`` of their values.

    Subexpressions shared between the trees are computed once per call. Each result is a new
    float64 array of the broadcast shape of all arguments. See :func:`lower` for the rest.
    """
    return _runner(lower(nodes, variables, values, delayed=delayed))


def compile_numpy(node: Node, variables: Sequence[str], values: Mapping[str, float], *,
                  delayed: Mapping[Delayed, str] | None = None) -> Callable[..., np.ndarray]:
    """Compile one tree into ``f(*arrays) -> ndarray`` (numpy broadcasting).

    ``variables`` are the free names in positional order (``("theta", "p1", "p2")``, state
    names, or synthetic names bound to delayed terms through ``delayed``); ``values`` gives the
    numbers of every other name and is inlined now. The result has the broadcast shape of all
    arguments (a 0-d array when called with scalars).
    """
    run = _runner(lower([node], variables, values, delayed=delayed))

    def f(*args) -> np.ndarray:
        return run(*args)[0]

    return f


def evaluate_constant(node: Node, values: Mapping[str, float]) -> float:
    """The value of a tree that uses only names in ``values`` (a parameter expression)."""
    return float(compile_numpy(node, (), values)())
