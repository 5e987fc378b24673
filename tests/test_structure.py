"""The package's shape, read from its source (nothing is imported or run): no import cycle
between modules, no function longer than 120 lines and no function with more than 8
positional parameters, except the ones named below (docs/architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "roa_cli"

MAX_LINES = 120
MAX_POSITIONAL = 8

#: functions allowed to break a rule, "module:qualified.name", each with the reason. A name
#: that no longer breaks the rule must leave this list (the test says so).
EXEMPT = {
    # numba-compiled loops: plain positional arrays are what nopython code takes
    "roa_cli.norms.functions:_golden_points_loop": "compiled loop",
    "roa_cli.norms.functions:_golden_replay_loop": "compiled loop",
    "roa_cli.norms.loops:sup_push_loop": "compiled loop",
    "roa_cli.store.codec:_encode_loop": "compiled loop",
    "roa_cli.store.codec:_residuals": "compiled loop",
    "roa_cli.store.trajectories:_stage_loop": "compiled loop",
    "roa_cli.dde.solve:_chunk_verdicts_loop": "compiled loop",
    "roa_cli.dde.lockstep:_store_lane": "compiled loop",
    # the two compiled kernels, their builders and their drivers (issue 24, part 1)
    "roa_cli.dde.kernel:build_kernel": "compiled kernel",
    "roa_cli.dde.kernel:build_kernel.advance_row": "compiled kernel",
    "roa_cli.dde.kernel:_advance_all": "compiled kernel",
    "roa_cli.dde.kernel:NumbaAdvance.__call__": "compiled kernel",
    "roa_cli.dde.lockstep:build_tile": "compiled kernel",
    "roa_cli.dde.lockstep:build_tile.advance_tile": "compiled kernel",
    "roa_cli.dde.lockstep:_advance_tiles": "compiled kernel",
    "roa_cli.dde.lockstep:LockstepAdvance.__call__": "compiled kernel",
    "roa_cli.dde.solve:chunk_verdicts": "compiled kernel's driver",
    "roa_cli.dde.solve:integrate": "compiled kernel's driver",
    "roa_cli.dde.solve:_advance": "compiled kernel's driver",
    "roa_cli.dde.stepper:rk_attempt": "the numpy twin of the kernels' step",
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        parts = path.relative_to(ROOT.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of the package that ``name`` imports anywhere in its text (at the top or
    inside a function): ``from a.b import c`` is a.b.c where that is a module, else a.b."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = name.split(".") if is_package else name.split(".")[:-1]
                pkg = pkg[:len(pkg) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                       for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _functions():
    """(module:qualified.name, lines, positional parameters) of every def in the package."""
    for name, path in _modules().items():
        def walk(node, prefix):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    qual = prefix + child.name
                    params = child.args.posonlyargs + child.args.args
                    positional = [a for a in params if a.arg not in ("self", "cls")]
                    yield (f"{name}:{qual}", child.end_lineno - child.lineno + 1,
                           len(positional))
                    yield from walk(child, qual + ".")
                elif isinstance(child, ast.ClassDef):
                    yield from walk(child, prefix + child.name + ".")
                else:
                    yield from walk(child, prefix)
        yield from walk(ast.parse(path.read_text(), str(path)), "")


def test_the_scan_reads_imports_and_finds_a_cycle():
    modules = _modules()
    assert "roa_cli.norms" in modules and "roa_cli.norms.space" in modules
    face = _imports("roa_cli.norms", modules["roa_cli.norms"], modules)
    assert face == {"roa_cli.norms.space"}
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_between_modules():
    modules = _modules()
    graph = {name: _imports(name, path, modules) for name, path in modules.items()}
    assert _cycles(graph) == []


def test_no_long_function_and_no_long_positional_interface():
    found = {}
    for qual, lines, positional in _functions():
        why = []
        if lines > MAX_LINES:
            why.append(f"{lines} lines")
        if positional > MAX_POSITIONAL:
            why.append(f"{positional} positional parameters")
        if why:
            found[qual] = ", ".join(why)
    new = {q: w for q, w in found.items() if q not in EXEMPT}
    assert not new, f"over {MAX_LINES} lines or {MAX_POSITIONAL} positional parameters: {new}"
    stale = sorted(set(EXEMPT) - set(found))
    assert not stale, f"these keep the rules now: remove them from EXEMPT: {stale}"
