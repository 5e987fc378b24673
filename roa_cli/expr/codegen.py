"""Expression trees -> Python source of numba ``@njit`` kernels, compiled with a disk cache.

The source is derived from the tree only: it is lowered by :func:`roa_cli.expr.compile.lower`
(the same constant folding and subexpression sharing as the numpy backend), every step becomes
one assignment to a temporary ``v<i>``, names become array element accesses with integer
indices (``x[1]``, ``xd[0, 1]``), numbers are printed with ``repr(float)`` (``math.inf``,
``math.nan`` for the non-finite ones), functions map to ``math.*`` and ``sign``, ``at0``,
``step``, ``min``, ``max`` to inline conditional expressions with numpy's semantics (nan
propagates through min/max and sign), ``sin``/``cos`` to :mod:`roa_cli.expr.vmath` (libm to
within 1 ulp, vectorisable). Before it is compiled the source is audited: only the function's
arguments, the temporaries, ``math.<function>``, ``vmath.<function>`` and, in a tile
function, one ``for l in range(<int>)`` lane loop may appear. It is executed by ``exec`` into
a namespace holding nothing but ``math``, ``vmath`` and ``range`` (no builtins), then
``numba.njit`` with ``error_model="numpy"`` (1/0 = inf rather than ZeroDivisionError).

Kernels (per distinct delay index k = 0..K-1, see :class:`roa_cli.system.System`):

- ``rhs(x, xd, out)``: x (n,), xd (K, n) with xd[k, i] = x_i(t - tau_k), out (n,);
- ``jac(x, xd, A0, A)``: A0 (n, n) = df_i/dx_j(t), A (K, n, n) = df_i/dx_j(t - tau_k); every
  entry is written;
- ``rhs_tile(w)``: the rhs on a tile of TILE trajectories in lock step (the fixed-step
  kernel, roa_cli.dde.lockstep), x, xd, out at the offsets of :func:`tile_layout` in one
  array; equal to ``rhs`` lane by lane, bit for bit.

Compiled kernels are cached twice: per process (by a hash of the source, which holds the trees
and the inlined values) and on disk through numba's cache. The source file is written to
``$ROA_CACHE_DIR`` (default ``$XDG_CACHE_HOME/roa`` or ``~/.cache/roa``) under ``numba/``, so
that numba can stamp it; ``ROA_NUMBA_CACHE=0`` disables the disk cache.
"""

from __future__ import annotations

import ast
import hashlib
import logging
import math
import os
import sys
import tempfile
import time
import types
from pathlib import Path
from typing import Callable, Mapping, Sequence

from roa_cli.errors import RoaError
from roa_cli.expr import vmath
from roa_cli.expr.compile import lower
from roa_cli.expr.nodes import FUNCTIONS, Delayed, Node
from roa_cli.dde.numba_compat import VECTOR_BITS, wide_vectors

log = logging.getLogger(__name__)

#: whitelisted function -> math function (the others are inline expressions)
MATH_FUNCTIONS = {
    "sin": "sin", "cos": "cos", "tan": "tan", "exp": "exp", "log": "log", "sqrt": "sqrt",
    "abs": "fabs", "tanh": "tanh", "sinh": "sinh", "cosh": "cosh", "asin": "asin",
    "acos": "acos", "atan": "atan", "atan2": "atan2",
}

#: scalar kernels with at most this many sines and cosines inline them (vmath.CALLED above)
INLINE_TRIG_UP_TO = 8

#: inline forms with numpy's semantics; {a}, {b} are operands (temporaries or literals)
INLINE = {
    "sign": "(1.0 if {a} > 0.0 else (-1.0 if {a} < 0.0 else (0.0 if {a} == 0.0 else {a})))",
    "at0": "(1.0 if {a} == 0.0 else 0.0)",
    "step": "(1.0 if {a} >= 0.0 else 0.0)",
    "min": "({a} if ({a} <= {b} or {a} != {a}) else {b})",
    "max": "({a} if ({a} >= {b} or {a} != {a}) else {b})",
}

OPERATORS = ("+", "-", "*", "/", "**")

assert set(MATH_FUNCTIONS) | set(INLINE) == set(FUNCTIONS)


class CodegenError(RoaError):
    """Generated source failed its audit or could not be compiled (a bug, not bad input)."""


def literal(value: float) -> str:
    """A float as source text that evaluates to exactly that float."""
    value = float(value)
    if math.isnan(value):
        return "math.nan"
    if math.isinf(value):
        return "math.inf" if value > 0 else "(-math.inf)"
    text = repr(value)
    return f"({text})" if text.startswith("-") else text


def function_source(name: str, params: Sequence[str], outputs: Sequence[tuple[str, Node]],
                    access: Mapping[str, str], values: Mapping[str, float], *,
                    delayed: Mapping[Delayed, str] | None = None) -> str:
    """Source of ``def name(*params):`` that stores each output tree into its target.

    ``outputs``: (target text such as ``"out[0]"``, tree). ``access``: variable name -> the
    element access that reads it (``"x[0]"``). Targets and accesses are built by the caller
    from integer indices, never from study text. ``values`` are inlined as literals.
    """
    prog = lower([node for _, node in outputs], tuple(access), values, delayed=delayed)
    body, _ = _body(prog, access, [t for t, _ in outputs], poly=False)
    lines = [f"def {name}({', '.join(params)}):"] + ["    " + ln for ln in body]
    if len(lines) == 1:
        lines.append("    pass")
    return "\n".join(lines) + "\n"


def _body(prog, access: Mapping[str, str], targets: Sequence[str], *,
          poly: bool) -> tuple[list[str], list[str]]:
    """The assignments of a lowered program, and the temporaries that are arguments of sin
    or cos. ``poly``: sin/cos as vmath's branch-free polynomials (a tile's lane loop), else
    vmath's scalar functions; the other functions are ``math.*``."""
    variables = tuple(access)
    n_args, n_const = prog.n_args, len(prog.constants)
    text: dict[int, str] = {}
    lines: list[str] = []
    trig_args: list[str] = []
    used = {r for _, refs in prog.steps for r in refs} | set(prog.outputs)
    # few sines and cosines are inlined (the fastest code); many are calls, so that compile
    # time stays linear in their number (numba's inlining is not)
    called = sum(op in vmath.FUNCTIONS for op, _ in prog.steps) > INLINE_TRIG_UP_TO
    for i, var in enumerate(variables):
        if i in used:
            text[i] = f"v{i}"
            lines.append(f"v{i} = {access[var]}")
    for j, c in enumerate(prog.constants):
        text[n_args + j] = literal(c)
    for s, (op, refs) in enumerate(prog.steps):
        slot = n_args + n_const + s
        ops = [text[r] for r in refs]
        if op == "neg":
            expr = f"-{ops[0]}"
        elif op in OPERATORS:
            expr = f"{ops[0]} {op} {ops[1]}"
        elif op in vmath.FUNCTIONS:
            name = vmath.FUNCTIONS[op][1] if poly else \
                vmath.CALLED[op] if called else vmath.FUNCTIONS[op][0]
            expr = f"vmath.{name}({ops[0]})"
            trig_args.append(ops[0])
        elif op in MATH_FUNCTIONS:
            expr = f"math.{MATH_FUNCTIONS[op]}({', '.join(ops)})"
        else:
            expr = INLINE[op].format(a=ops[0], b=ops[1] if len(ops) > 1 else "")
        text[slot] = f"v{slot}"
        lines.append(f"v{slot} = {expr}")
    for target, slot in zip(targets, prog.outputs):
        lines.append(f"{target} = {text[slot]}")
    return lines, trig_args


def rhs_source(system) -> str:
    """``def rhs(x, xd, out):`` for a :class:`roa_cli.system.System`."""
    outputs = [(f"out[{i}]", node) for i, node in enumerate(system.canonical_rhs)]
    return function_source("rhs", ("x", "xd", "out"), outputs, _access(system), system.values)


#: lanes of a tile (rhs_tile's lane loop): long enough for LLVM's loop vectoriser to run its
#: vector body and to amortise the call through a function pointer (bench/micro.py)
TILE = 64


def tile_layout(n: int, K: int, lanes: int | None = None) -> dict[str, int]:
    """Offsets into rhs_tile's one work array: x (n, L) at "x", xd (K, n, L) at "xd", out
    (n, L) at "out", a flag per lane at "big"; "size" is its length. Default: TILE lanes."""
    L = int(TILE if lanes is None else lanes)
    return {"x": 0, "xd": n * L, "out": (n + K * n) * L, "big": (2 * n + K * n) * L,
            "size": (2 * n + K * n + 1) * L}


def rhs_tile_source(system, lanes: int | None = None) -> str:
    """``def rhs_tile(w):`` the rhs on ``lanes`` trajectories at once, all in one flat work
    array w (:func:`tile_layout`: one array argument, because every array passed through a
    function pointer costs some 10 ns). The lane loop has no call LLVM cannot vectorise (sin
    and cos are vmath's polynomials); a lane whose sin/cos argument is not below vmath.SMALL
    (or is nan) is then recomputed by the scalar form, so every lane's result is ``rhs``'s
    bit for bit (tests/expr/test_codegen.py). Default: TILE lanes."""
    L = int(TILE if lanes is None else lanes)
    n, K = system.n, system.K
    off = tile_layout(n, K, L)
    access = {name: f"w[{i * L} + l]" for i, name in enumerate(system.states)}
    for k, states in enumerate(system.delayed_states):
        for i in states:
            access[system.delayed_symbol(k, i)] = f"w[{off['xd'] + (k * n + i) * L} + l]"
    outputs = [(f"w[{off['out'] + i * L} + l]", node)
               for i, node in enumerate(system.canonical_rhs)]
    prog = lower([node for _, node in outputs], tuple(access), system.values)
    targets = [t for t, _ in outputs]
    fast, trig = _body(prog, access, targets, poly=True)
    lines = ["def rhs_tile(w):"]
    if trig:
        lines.append("    nbig = 0")
    lines.append(f"    for l in range({L}):")
    lines += ["        " + ln for ln in fast]
    if trig:
        # the lane loop only flags large arguments; the scalar pass runs when one is flagged
        # (a pass over every lane costs as much as the vector loop, measured)
        small = literal(vmath.SMALL)
        flag = " + ".join(f"(0.0 if math.fabs({a}) < {small} else 1.0)" for a in trig)
        count = " + ".join(f"(0 if math.fabs({a}) < {small} else 1)" for a in trig)
        lines.append(f"        w[{off['big']} + l] = {flag}")
        lines.append(f"        nbig = nbig + {count}")   # an integer sum: it vectorises
        slow, _ = _body(prog, access, targets, poly=False)
        lines += ["    if nbig != 0:", f"        for l in range({L}):",
                  f"            if w[{off['big']} + l] != 0.0:"]
        lines += ["                " + ln for ln in slow]
    elif len(lines) == 2:
        lines.append("        pass")
    return "\n".join(lines) + "\n"


def jac_source(system) -> str:
    """``def jac(x, xd, A0, A):`` for a :class:`roa_cli.system.System` (all entries)."""
    a0, ad = system.jacobian_trees()
    n = system.n
    outputs = [(f"A0[{i}, {j}]", a0[i][j]) for i in range(n) for j in range(n)]
    outputs += [(f"A[{k}, {i}, {j}]", ad[k][i][j])
                for k in range(len(ad)) for i in range(n) for j in range(n)]
    return function_source("jac", ("x", "xd", "A0", "A"), outputs, _access(system),
                           system.values)


def _access(system) -> dict[str, str]:
    access = {name: f"x[{i}]" for i, name in enumerate(system.states)}
    for k, states in enumerate(system.delayed_states):
        for i in states:
            access[system.delayed_symbol(k, i)] = f"xd[{k}, {i}]"
    return access


_ALLOWED_NODES = (ast.Module, ast.FunctionDef, ast.arguments, ast.arg, ast.Assign, ast.Name,
                  ast.Load, ast.Store, ast.Subscript, ast.Tuple, ast.Constant, ast.BinOp,
                  ast.UnaryOp, ast.USub, ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow,
                  ast.Call, ast.Attribute, ast.IfExp, ast.Compare, ast.Gt, ast.Lt, ast.GtE,
                  ast.LtE, ast.Eq, ast.NotEq, ast.BoolOp, ast.Or, ast.Pass, ast.For, ast.If)
_MATH_NAMES = set(MATH_FUNCTIONS.values()) | {"inf", "nan"}
_VMATH_NAMES = {name for pair in vmath.FUNCTIONS.values() for name in pair} | \
    set(vmath.CALLED.values())
#: the one loop variable of a tile function
_LANE = "l"


def audit(source: str, params: Sequence[str]) -> None:
    """Refuse source that is not of the generated form (defence in depth before ``exec``)."""
    tree = ast.parse(source, mode="exec")
    if len(tree.body) != 1 or not isinstance(tree.body[0], ast.FunctionDef):
        raise CodegenError("generated source must hold exactly one function")
    fn = tree.body[0]
    if fn.decorator_list or [a.arg for a in fn.args.args] != list(params):
        raise CodegenError("generated function has an unexpected signature")
    lane_loops = {id(node.iter) for node in ast.walk(tree) if isinstance(node, ast.For)}
    for node in ast.walk(tree):
        if not isinstance(node, _ALLOWED_NODES):
            raise CodegenError(f"generated source holds a {type(node).__name__}")
        if isinstance(node, ast.Constant) and (isinstance(node.value, bool)
                                               or not isinstance(node.value, (int, float))):
            raise CodegenError("generated source holds a non-numeric literal")
        if isinstance(node, ast.Attribute):
            ok = isinstance(node.value, ast.Name) and (
                (node.value.id == "math" and node.attr in _MATH_NAMES)
                or (node.value.id == "vmath" and node.attr in _VMATH_NAMES))
            if not ok:
                raise CodegenError(f"generated source reads attribute {node.attr!r}")
        if isinstance(node, ast.For):
            it = node.iter
            ok = (isinstance(node.target, ast.Name) and node.target.id == _LANE
                  and not node.orelse and isinstance(it, ast.Call)
                  and isinstance(it.func, ast.Name) and it.func.id == "range"
                  and not it.keywords and len(it.args) == 1
                  and isinstance(it.args[0], ast.Constant) and type(it.args[0].value) is int
                  and 0 < it.args[0].value <= 64)
            if not ok:
                raise CodegenError("generated source holds a loop other than over lanes")
        if isinstance(node, ast.Call):
            if not (isinstance(node.func, ast.Attribute) or id(node) in lane_loops):
                raise CodegenError("generated source calls something other than math.*")
        if isinstance(node, ast.Name):
            ok = (node.id in params or node.id in ("math", "vmath", "range", _LANE, "nbig")
                  or (node.id.startswith("v") and node.id[1:].isdigit()))
            if not ok:
                raise CodegenError(f"generated source uses the name {node.id!r}")


def cache_dir() -> Path | None:
    """Where generated sources and numba's cache live, or None if disk caching is off."""
    if os.environ.get("ROA_NUMBA_CACHE", "1") in ("0", "false", "no", "off"):
        return None
    base = os.environ.get("ROA_CACHE_DIR")
    if not base:
        xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"),
                                                               ".cache")
        base = os.path.join(xdg, "roa")
    path = Path(base) / "numba"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return path if os.access(path, os.W_OK) else None


def _source_file(source: str, name: str, digest: str) -> str | None:
    """Write the source where numba's cache locator can stamp it; None if impossible."""
    folder = cache_dir()
    if folder is None:
        return None
    path = folder / f"roa_{name}_{digest[:24]}.py"
    try:
        if not (path.exists() and path.read_text() == source):
            fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
            with os.fdopen(fd, "w") as fh:
                fh.write(source)
            os.replace(tmp, path)
    except OSError:
        return None
    return str(path)


#: part of every cache key: bump when the generated code's conventions change, so that
#: kernels cached on disk by an older roa are never loaded
CODEGEN_VERSION = 4

#: LLVM fast-math flags of every generated kernel: only contraction into fused multiply-adds
#: (no reassociation, no assumptions about nan or inf: their semantics stay IEEE's)
FASTMATH = {"contract"}

_COMPILED: dict[tuple[str, bool], Callable] = {}


def compile_source(source: str, name: str, params: Sequence[str], *,
                   disk_cache: bool = True, wide: bool = False) -> Callable:
    """The numba dispatcher of a generated function (per-process and, unless ``disk_cache``
    is false or :func:`cache_dir` is None, disk cached). ``wide``: compiled with
    roa_cli.dde.numba_compat.wide_vectors (512-bit vectors for lane loops, where the CPU has them)."""
    pipeline = wide_vectors() if wide else None
    digest = hashlib.sha256(f"roa codegen {CODEGEN_VERSION} vmath {vmath.source_digest()}"
                            f" wide {VECTOR_BITS if wide else 0}\n"
                            f"{source}".encode()).hexdigest()
    hit = _COMPILED.get((digest, disk_cache))
    if hit is not None:
        return hit
    audit(source, params)
    import numba

    filename = _source_file(source, name, digest) if disk_cache else None
    code = compile(source, filename or f"<roa-generated {name}>", "exec")
    # a module of its own, registered so that numba can find the function's globals again
    # when it loads the kernel from its disk cache in a later process
    modname = f"roa_cli._generated.{name}_{digest[:24]}"
    module = types.ModuleType(modname)
    module.__dict__.update({"math": math, "vmath": vmath, "range": range, "__builtins__": {}})
    if filename:
        module.__file__ = filename
    exec(code, module.__dict__)  # the audited generated source: one function definition
    sys.modules[modname] = module
    func = module.__dict__[name]
    # contract: a * b + c may become one fused multiply-add (one rounding instead of two):
    # vmath's sin 6.5 ns instead of 9.4 here (`python bench/micro.py sin`), as accurate
    # (tests/expr/test_vmath.py tests both forms);
    # the scalar and the tile forms of a kernel are contracted alike (tested bit for bit)
    kw = {} if pipeline is None else {"pipeline_class": pipeline}
    dispatcher = numba.njit(cache=filename is not None, error_model="numpy",
                            fastmath=FASTMATH, **kw)(func)
    _COMPILED[(digest, disk_cache)] = dispatcher
    return dispatcher


def warm(dispatcher: Callable, *args) -> float:
    """Call once to trigger compilation for these argument types; returns seconds taken."""
    t0 = time.perf_counter()
    dispatcher(*args)
    return time.perf_counter() - t0
