"""Study file (YAML, docs/study-format.md) -> resolved :class:`roa_cli.study.schema.Study`.

Every key of the contract is checked (type, range, enumeration, references between
sections) and every optional key gets its documented default from the schema dataclasses.
Every error is a :class:`roa_cli.errors.StudyError` or :class:`ExpressionError` naming the file,
the 1-based line and the key path (``solver.rtol``, ``families[1].phi.x2``; list indices are
0-based). Opening a study never runs code: YAML is composed safely
(:mod:`roa_cli.study.yamltree`) and expressions are parsed by the whitelist parser
(:func:`roa_cli.expr.parse.parse_expression`).

Scopes of expressions:

- ``system.constants``: parameters and the constants above it;
- ``system.rhs``: states, parameters, constants, and delayed states ``x(t - delay)`` with the
  delay an expression of parameters and constants (eq:RFDE_singleDelay);
- ``families[i].phi``: ``theta``, the family's ``params``, parameters and constants (no states,
  no delays). States missing from ``phi`` are 0.
"""

from __future__ import annotations

import hashlib
import json
import keyword
import logging
import math
import os
import re
from dataclasses import fields, replace
from typing import Iterable, Optional

from roa_cli.errors import InputError, StudyError
from roa_cli.expr.nodes import RESERVED, Node, Num, delayed_terms, to_text
from roa_cli.expr.parse import Scope, parse_expression, suggestion
from roa_cli.study import limits as _limits
from roa_cli.study import values as _values
from roa_cli.study.schema import (FORMAT, BasisSpec, BifurcationSpec, FamilySpec, NormSpec,
                                  ScanSpec, SolverSpec, Study, SweepSpec, SystemSpec)
from roa_cli.study.yamltree import YEntry, YMap, YNode, YScalar, YSeq, kind_name, parse_yaml

log = logging.getLogger(__name__)

#: largest study file read (bytes)
MAX_FILE_SIZE = 1_000_000

SECTIONS = ("system", "norm", "families", "scan", "solver", "bifurcation", "sweep")
TOP_KEYS = ("format", "name", "description") + SECTIONS
SYSTEM_KEYS = ("states", "parameters", "constants", "rhs", "equilibrium", "domain")
NORM_KEYS = ("space", "history", "outer")
FAMILY_KEYS = ("name", "params", "phi", "basis")
BASIS_KEYS = ("kind", "degree", "components")
SCAN_KEYS = ("scheme", "rays", "radius", "step", "tolerance", "grid", "samples", "seed", "odd",
             "batch")
SOLVER_KEYS = ("method", "rtol", "atol", "t_end", "converged_below", "diverged_above",
               "escaped_above", "output_step", "h_fixed", "h_max")
BIFURCATION_KEYS = ("parameter", "range", "target", "equilibria", "collocation")
SWEEP_KEYS = ("parameter", "values", "families")

SPACES = ("pc", "quotient", "m2")
SCHEMES = ("star", "grid", "random")
METHODS = ("rk45", "tsit5", "bs23", "rk4")
BASIS_KINDS = ("legendre", "bernstein", "trigonometric")
OUTER_NORMS = (1.0, 2.0, math.inf)

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_FAMILY_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+^-]*$")
_FLOAT_MAX = 1.7976931348623157e308
_INF_TEXT = {"inf", "+inf", ".inf", "+.inf", "infinity", "+infinity"}


# --------------------------------------------------------------------------- public API

def load_study(path: str | os.PathLike) -> Study:
    """Read and resolve the study file at ``path`` (StudyError, exit code 2, if it cannot)."""
    name = os.fspath(path)
    try:
        size = os.path.getsize(name)
        if size > MAX_FILE_SIZE:
            raise StudyError(f"file larger than {MAX_FILE_SIZE} bytes; is this a study file?",
                             file=name)
        with open(name, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise StudyError("no such file", file=name) from None
    except IsADirectoryError:
        raise StudyError("is a directory, not a study file", file=name) from None
    except OSError as exc:
        raise StudyError(f"cannot read the file ({exc.strerror or exc})", file=name) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise StudyError("the file is not UTF-8 text", file=name, line=line) from None
    return load_study_text(text, path=name)


def load_study_text(text: str, path: str = "<string>") -> Study:
    """Resolve a study given as text; ``path`` is used in messages and kept in the Study."""
    root = parse_yaml(text, file=path)
    return _Reader(path).study(root, text)


def require(study: Study, *sections: str) -> None:
    """Raise StudyError unless every named section was given in the study file.

    For commands: ``require(study, "families", "scan", "solver")`` before a scan.
    """
    for section in sections:
        if section not in SECTIONS:
            raise ValueError(f"not a study section: {section!r}")
        if section not in study.sections:
            raise StudyError(f"this command needs the '{section}' section, which the study does "
                             "not have (see docs/study-format.md)",
                             file=study.source_path, key=section)
        if section == "families" and not study.families:
            raise StudyError("this command needs at least one family", file=study.source_path,
                             key="families", line=study.lines.get("families"))


def solver_limits(spec: SolverSpec, system: SystemSpec) -> Optional[tuple[str, str]]:
    """(key, message) if a trajectory of ``spec`` would need more output samples or steps
    than limits.py allows, else None. Steps never exceed the smallest positive delay
    (nor h_max; rk4 takes h_fixed), so t_end / that step is the fewest a trajectory takes."""
    samples = spec.t_end / spec.output_step + 1
    message = _limits.over(samples, _limits.MAX_OUTPUT_SAMPLES,
                           "the number of output samples t_end / output_step + 1",
                           f"{_limits.size_text(samples * 8.0 * len(system.states))} per "
                           "trajectory")
    if message is not None:
        return "output_step", message
    try:
        values = _values.system_values(system.parameters, system.constants)
        positive = [d for d, _, _ in _values.delay_values(system.rhs, values) if d > 0]
    except (ValueError, OverflowError, KeyError):
        positive = []              # reported where the constants and delays are read
    if positive:
        buffered = (_limits.CHUNK_TIME + max(positive)) / spec.output_step
        message = _limits.over(buffered, _limits.MAX_BUFFER_SAMPLES,
                               "the samples one trajectory buffers, (20 + the largest delay) "
                               "/ output_step,",
                               f"{_limits.size_text(buffered * 8.0 * len(system.states))} per "
                               "trajectory (the time-forward engine holds 20 time units of "
                               "samples and the last delay window)")
        if message is not None:
            return "output_step", message
    if spec.method == "rk4":
        h, why = spec.h_fixed, "h_fixed"
    else:
        h, why = math.inf, ""
        if positive:
            h, why = min(positive), "the smallest delay"
        if spec.h_max is not None and spec.h_max < h:
            h, why = spec.h_max, "h_max"
    steps = spec.t_end / h
    if not math.isfinite(steps):
        return "t_end", (f"{why} ({h:g}) is too small for t_end = {spec.t_end:g}: steps never "
                         f"exceed it, so no number of steps reaches t_end")
    message = _limits.over(steps, _limits.MAX_STEPS,
                           f"the fewest steps of one trajectory, t_end / {why} "
                           f"({spec.t_end:g} / {h:g}),",
                           f"at least {_limits.time_text(steps)} per trajectory at "
                           f"{_limits.STEP_RATE:g} steps/s")
    if message is not None:
        return "t_end", message
    return None


def check_t_end(study: Optional[Study], t_end: Optional[float], key: str = "--t-end") -> None:
    """Refuse a command-line t_end that is not finite or that the study's solver settings
    cannot use (the limits of :func:`solver_limits`, output_step <= t_end; without a study
    only the first)."""
    if t_end is None:
        return
    if not (math.isfinite(t_end) and t_end > 0):
        raise InputError(f"t_end must be a finite number > 0, got {t_end}", key=key)
    if study is None:
        return
    spec = replace(study.solver, t_end=float(t_end))
    if spec.output_step > spec.t_end:
        raise InputError(f"t_end = {t_end:g} is shorter than solver.output_step "
                         f"({spec.output_step:g})", key=key)
    message = solver_limits(spec, study.system)
    if message is not None:
        raise InputError(message[1], key=key)


def require_delays(study: Study) -> None:
    """Raise StudyError unless the rhs has a delayed term and every delay is positive at the
    study's parameter values: the simulating commands integrate DDEs (eq:RFDE_singleDelay),
    with steps no longer than the smallest delay. ``roa validate`` and ``roa bifurcate``
    accept both (a delay-free end is where a continuation starts)."""
    sy = study.system
    for state, f in zip(sy.states, sy.rhs):
        terms = sorted(delayed_terms(f), key=to_text)
        if not terms:
            continue
        values = _values.system_values(sy.parameters, sy.constants)
        for term in terms:
            if _values.evaluate(term.delay, values) <= 0:
                key = f"system.rhs.{state}"
                raise StudyError(f"the delay of {term.state}(t - {to_text(term.delay)}) is 0 "
                                 "at the study's parameter values; this command simulates a "
                                 "delay equation and needs every delay > 0", **study.where(key))
    if not any(delayed_terms(f) for f in sy.rhs):
        raise StudyError("the right-hand side has no delayed term x(t - tau); this command "
                         "simulates delay equations (eq:RFDE_singleDelay)",
                         **study.where("system.rhs"))


def select_families(study: Study, names: Optional[Iterable[str]],
                    key: str = "--families") -> tuple[FamilySpec, ...]:
    """The families named (all of them for None), refusing unknown names with a suggestion."""
    if names is None:
        return study.families
    known = [f.name for f in study.families]
    out = []
    for name in names:
        if name not in known:
            raise InputError(f"no family named '{name}'{suggestion(name, known)} "
                             f"(the study has: {', '.join(known) or 'none'})", key=key)
        if name not in [f.name for f in out]:
            out.append(study.family(name))
    return tuple(out)


def study_to_json(study: Study, *, canonical: bool = False) -> dict:
    """The resolved study as plain JSON data, defaults filled in.

    Expressions are their study text (``canonical=True``: the canonical text of the parsed
    tree, :func:`roa_cli.expr.nodes.to_text`, so spacing does not matter). Infinite numbers
    (``outer: inf``) are the string ``"inf"``.
    """
    def expr(node: Node, text: Optional[str]) -> str:
        return to_text(node) if canonical or text is None else text

    sy = study.system
    ctext = sy.constants_text or (None,) * len(sy.constants)
    system = {
        "states": list(sy.states),
        "parameters": {k: float(v) for k, v in sy.parameters.items()},
        "constants": {name: expr(node, t) for (name, node), t in zip(sy.constants, ctext)},
        "rhs": {s: expr(node, t) for s, node, t in zip(sy.states, sy.rhs, sy.rhs_text)},
        "equilibrium": _equilibrium_json(sy, expr),
        "domain": None if sy.domain is None else
        {s: [_jnum(lo), _jnum(hi)] for s, (lo, hi) in zip(sy.states, sy.domain)
         if (lo, hi) != (-math.inf, math.inf)},
    }
    norm = {"space": study.norm.space, "history": list(study.norm.history),
            "history_auto": study.norm.history_auto, "outer": _jnum(study.norm.outer)}
    families = []
    for fam in study.families:
        item = {"name": fam.name, "params": list(fam.params)}
        if fam.basis is not None:
            item["basis"] = {"kind": fam.basis.kind, "degree": fam.basis.degree,
                             "components": list(fam.basis.components)}
        else:
            texts = fam.phi_text or (None,) * len(fam.phi)
            item["phi"] = {s: expr(node, t) for s, node, t in zip(sy.states, fam.phi, texts)}
        families.append(item)
    out = {
        "format": study.format,
        "name": study.name,
        "description": study.description,
        "system": system,
        "norm": norm,
        "families": families,
        "scan": None if study.scan is None else _plain(study.scan),
        "solver": _plain(study.solver),
        "bifurcation": None if study.bifurcation is None else _plain(study.bifurcation),
        "sweep": None if study.sweep is None else _plain(study.sweep),
        "sections": list(study.sections),
    }
    return out


def _equilibrium_json(sy: SystemSpec, expr) -> Optional[dict]:
    """``{"values": [text per state], "guess": bool}`` or None (none given)."""
    if sy.equilibrium is None:
        return None
    nodes = sy.equilibrium_nodes or tuple(Num(float(v)) for v in sy.equilibrium)
    texts = sy.equilibrium_text or (None,) * len(nodes)
    return {"values": [expr(node, t) for node, t in zip(nodes, texts)],
            "guess": bool(sy.equilibrium_guess)}


def equilibrium_yaml(data: Optional[dict]):
    """The ``system.equilibrium`` value of a study file for :func:`study_to_json`'s form."""
    if data is None:
        return None
    return {"guess": list(data["values"])} if data["guess"] else list(data["values"])


def study_hash(study: Study) -> str:
    """sha256 (hex) of the canonical JSON of the resolved study.

    Two files that resolve to the same study (comments, key order, spacing in expressions,
    defaults written out or not, ``name``/``description`` text) have the same hash; any change
    of a number, an expression, a family or a setting changes it.
    """
    data = study_to_json(study, canonical=True)
    for free in ("name", "description", "sections"):
        data.pop(free)
    blob = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def section_hashes(study: Study) -> dict[str, str]:
    """sha256 (hex) per section of the canonical resolved study (as :func:`study_hash`); an
    absent section hashes its null. A run file keeps these so that a change to one section
    leaves the results that do not depend on it (roa_cli.store.runfile)."""
    data = study_to_json(study, canonical=True)
    out = {}
    for section in SECTIONS:
        blob = json.dumps(data.get(section), sort_keys=True, separators=(",", ":"),
                          allow_nan=False)
        out[section] = hashlib.sha256(blob.encode("utf-8")).hexdigest()
    return out


def _jnum(v):
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


def _plain(spec) -> dict:
    out = {}
    for f in fields(spec):
        v = getattr(spec, f.name)
        if isinstance(v, dict):
            v = {k: [_jnum(x) for x in val] if isinstance(val, tuple) else _jnum(val)
                 for k, val in v.items()}
        elif isinstance(v, tuple):
            v = [_jnum(x) for x in v]
        else:
            v = _jnum(v)
        out[f.name] = v
    return out


# --------------------------------------------------------------------------- the reader

def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


class _Reader:
    """Checks a located YAML tree section by section, recording key lines."""

    def __init__(self, file: str):
        self.file = file
        self.lines: dict[str, int] = {}

    # ---- primitives

    def err(self, message: str, line: Optional[int], key: Optional[str]) -> StudyError:
        return StudyError(message, file=self.file, line=line, key=key or None)

    def where(self, node: YNode, key: str) -> dict:
        return {"file": self.file, "line": node.line, "key": key}

    def mapping(self, node: YNode, path: str, known: tuple[str, ...],
                required: tuple[str, ...] = ()) -> dict[str, YEntry]:
        if not isinstance(node, YMap):
            raise self.err(f"expected a mapping (key: value lines), got {kind_name(node)}",
                           node.line, path)
        for key, entry in node.entries.items():
            self.lines[_join(path, key)] = entry.key_line
            if key not in known:
                hint = suggestion(key, list(known))
                raise self.err(f"unknown key '{key}'{hint} (known here: {', '.join(known)})",
                               entry.key_line, _join(path, key))
        for key in required:
            if key not in node.entries:
                raise self.err(f"missing required key '{key}'", self.lines.get(path, node.line),
                               _join(path, key))
        return node.entries

    def free_mapping(self, node: YNode, path: str) -> dict[str, YEntry]:
        """A mapping whose keys are names chosen by the user (parameters, phi components)."""
        if not isinstance(node, YMap):
            raise self.err(f"expected a mapping (name: value lines), got {kind_name(node)}",
                           node.line, path)
        for key, entry in node.entries.items():
            self.lines[_join(path, key)] = entry.key_line
        return node.entries

    def seq(self, node: YNode, path: str, *, length: Optional[int] = None,
            min_len: int = 0) -> tuple[YNode, ...]:
        if not isinstance(node, YSeq):
            want = f"a list of {length}" if length else "a list"
            raise self.err(f"expected {want}, got {kind_name(node)}", node.line, path)
        if length is not None and len(node.items) != length:
            raise self.err(f"expected a list of {length} values, got {len(node.items)}",
                           node.line, path)
        if len(node.items) < min_len:
            raise self.err(f"expected at least {min_len} entr{'y' if min_len == 1 else 'ies'}",
                           node.line, path)
        for i, item in enumerate(node.items):
            self.lines[f"{path}[{i}]"] = item.line
        return node.items

    def number(self, node: YNode, path: str, *, gt: Optional[float] = None,
               ge: Optional[float] = None, allow_inf: bool = False,
               signed_inf: bool = False) -> float:
        value = None
        if isinstance(node, YScalar):
            v = node.value
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                try:
                    value = float(v)
                except OverflowError:     # a whole number beyond the float range
                    raise self.err(f"number out of range (beyond {_FLOAT_MAX:g}): "
                                   f"{_limits.count_text(v)}", node.line, path) from None
            elif allow_inf and isinstance(v, str) and v.strip().lower() in _INF_TEXT:
                value = math.inf
            elif (allow_inf and signed_inf and isinstance(v, str)
                  and v.strip().lower().startswith("-")
                  and v.strip().lower()[1:] in _INF_TEXT):
                value = -math.inf
        if value is None:
            raise self.err(f"expected a number, got {kind_name(node)}", node.line, path)
        if math.isnan(value) or (math.isinf(value) and not allow_inf):
            raise self.err(f"expected a finite number, got {node.text}", node.line, path)
        if gt is not None and not value > gt:
            raise self.err(f"must be > {gt:g}, got {node.text}", node.line, path)
        if ge is not None and not value >= ge:
            raise self.err(f"must be >= {ge:g}, got {node.text}", node.line, path)
        return value

    def integer(self, node: YNode, path: str, *, ge: Optional[int] = None) -> int:
        v = node.value if isinstance(node, YScalar) else None
        if isinstance(v, float) and v.is_integer() and abs(v) < 2 ** 53:
            v = int(v)
        if not isinstance(v, int) or isinstance(v, bool):
            raise self.err(f"expected a whole number, got {kind_name(node)}", node.line, path)
        if ge is not None and v < ge:
            raise self.err(f"must be >= {ge}, got {v}", node.line, path)
        return v

    def boolean(self, node: YNode, path: str) -> bool:
        if not (isinstance(node, YScalar) and isinstance(node.value, bool)):
            raise self.err(f"expected true or false, got {kind_name(node)}", node.line, path)
        return node.value

    def text(self, node: YNode, path: str) -> str:
        if not isinstance(node, YScalar) or node.value is None or isinstance(node.value, bool):
            raise self.err(f"expected text, got {kind_name(node)}", node.line, path)
        return str(node.value) if isinstance(node.value, str) else node.text

    def choice(self, node: YNode, path: str, options: tuple[str, ...]) -> str:
        if not (isinstance(node, YScalar) and isinstance(node.value, str)):
            raise self.err(f"expected one of {', '.join(options)}; got {kind_name(node)}",
                           node.line, path)
        if node.value not in options:
            raise self.err(f"'{node.value}' is not one of {', '.join(options)}"
                           f"{suggestion(node.value, list(options))}", node.line, path)
        return node.value

    def interval(self, node: YNode, path: str, *, ge: Optional[float] = None
                 ) -> tuple[float, float]:
        lo_n, hi_n = self.seq(node, path, length=2)
        lo = self.number(lo_n, f"{path}[0]", ge=ge)
        hi = self.number(hi_n, f"{path}[1]")
        if not lo < hi:
            raise self.err(f"the interval must have {path.rsplit('.', 1)[-1]}[0] < "
                           f"{path.rsplit('.', 1)[-1]}[1], got [{lo_n.text}, {hi_n.text}]",
                           node.line, path)
        return lo, hi

    def name(self, node: YNode, path: str, taken: dict[str, str], what: str) -> str:
        """A new name (state, parameter, constant, family parameter): an identifier, not
        reserved, not used before (``taken``: name -> what it is)."""
        if not (isinstance(node, YScalar) and isinstance(node.value, str)):
            raise self.err(f"expected a {what} name, got {kind_name(node)}", node.line, path)
        return self.check_name(node.value, node.line, path, taken, what)

    def check_name(self, name: str, line: int, path: str, taken: dict[str, str],
                   what: str) -> str:
        if not _NAME.match(name) or keyword.iskeyword(name):
            raise self.err(f"'{name}' is not a valid {what} name (a letter, then letters, "
                           "digits or '_'; no Python keywords)", line, path)
        if name in RESERVED:
            raise self.err(f"'{name}' cannot be a {what} name: it is reserved (functions, pi, "
                           "e, t, theta)", line, path)
        if name in taken:
            raise self.err(f"'{name}' is already a {taken[name]}", line, path)
        taken[name] = what
        return name

    def known_name(self, node: YNode, path: str, known: tuple[str, ...], what: str) -> str:
        """A reference to an existing name (a state, a parameter, a family)."""
        if not (isinstance(node, YScalar) and isinstance(node.value, str)):
            raise self.err(f"expected a {what} name, got {kind_name(node)}", node.line, path)
        return self.check_known(node.value, node.line, path, known, what)

    def check_known(self, name: str, line: int, path: str, known: tuple[str, ...],
                    what: str) -> str:
        if name not in known:
            listed = ", ".join(known) if known else "none"
            plural = {"family": "families"}.get(what, what + "s")
            raise self.err(f"'{name}' is not a {what}{suggestion(name, list(known))} "
                           f"(the {plural} are: {listed})", line, path)
        return name

    def expression(self, node: YNode, path: str, scope: Scope) -> tuple[Node, str]:
        if not isinstance(node, YScalar) or node.value is None:
            raise self.err(f"expected an expression, got {kind_name(node)}", node.line, path)
        if isinstance(node.value, float) and not math.isfinite(node.value):
            raise self.err(f"expected a finite number or an expression, got {node.text}",
                           node.line, path)
        text = node.value.strip() if isinstance(node.value, str) else node.text
        tree = parse_expression(node.value, scope, where=self.where(node, path))
        return tree, text

    # ---- the study

    def study(self, root: Optional[YNode], source_text: str) -> Study:
        if root is None:
            raise self.err("the study file is empty (it starts with `format: roa/1`)", 1, None)
        if not isinstance(root, YMap):
            raise self.err(f"a study file is a mapping of sections, got {kind_name(root)}",
                           root.line, None)
        if "format" in root.entries:      # before anything else: other versions, other keys
            entry = root.entries["format"]
            fmt = entry.value
            if not (isinstance(fmt, YScalar) and fmt.value == FORMAT):
                shown = fmt.text if isinstance(fmt, YScalar) else kind_name(fmt)
                raise self.err(f"unsupported study format '{shown}': this version of roa reads "
                               f"'{FORMAT}' (write `format: {FORMAT}`)", fmt.line, "format")
        top = self.mapping(root, "", TOP_KEYS, required=("format", "system", "norm"))
        name = self.text(top["name"].value, "name") if "name" in top else \
            os.path.splitext(os.path.basename(self.file))[0]
        description = self.text(top["description"].value, "description") \
            if "description" in top else ""

        system, taken = self.system(top["system"].value)
        norm = self.norm(top["norm"].value, system)
        families = self.families(top["families"].value, system, taken) \
            if "families" in top else ()
        family_names = tuple(f.name for f in families)
        scan = self.scan(top["scan"].value, families) if "scan" in top else None
        solver = self.solver(top["solver"].value, system) if "solver" in top else SolverSpec()
        if "solver" not in top and solver_limits(solver, system) is not None:
            key, text = solver_limits(solver, system)
            raise self.err(text + " (with the default solver settings)",
                           top["system"].key_line, f"solver.{key}")
        bifurcation = self.bifurcation(top["bifurcation"].value, system) \
            if "bifurcation" in top else None
        sweep = self.sweep(top["sweep"].value, system, family_names) if "sweep" in top else None
        sections = tuple(k for k in top if k in SECTIONS)
        return Study(name=name, description=description, system=system, norm=norm,
                     families=families, scan=scan, solver=solver, bifurcation=bifurcation,
                     sweep=sweep, source_path=self.file, source_text=source_text,
                     format=FORMAT, sections=sections, lines=dict(self.lines))

    def system(self, node: YNode):
        m = self.mapping(node, "system", SYSTEM_KEYS, required=("states", "rhs"))
        taken: dict[str, str] = {}
        states = tuple(self.name(item, f"system.states[{i}]", taken, "state")
                       for i, item in enumerate(self.seq(m["states"].value, "system.states",
                                                         min_len=1)))
        parameters: dict[str, float] = {}
        if "parameters" in m and not _is_null(m["parameters"].value):
            for key, entry in self.free_mapping(m["parameters"].value,
                                                "system.parameters").items():
                path = f"system.parameters.{key}"
                self.check_name(key, entry.key_line, path, taken, "parameter")
                parameters[key] = self.number(entry.value, path)
        values = dict(parameters)
        constants: list[tuple[str, Node]] = []
        constants_text: list[str] = []
        if "constants" in m and not _is_null(m["constants"].value):
            for key, entry in self.free_mapping(m["constants"].value,
                                                "system.constants").items():
                path = f"system.constants.{key}"
                self.check_name(key, entry.key_line, path, taken, "constant")
                scope = Scope(states=states, values=tuple(values), allow_states=False)
                tree, text = self.expression(entry.value, path, scope)
                values[key] = self.evaluate(tree, values, entry.value, path, f"constant '{key}'")
                constants.append((key, tree))
                constants_text.append(text)
        rhs_map = self.free_mapping(m["rhs"].value, "system.rhs")
        scope = Scope(states=states, values=tuple(values), allow_delayed=True)
        rhs: dict[str, tuple[Node, str]] = {}
        for key, entry in rhs_map.items():
            path = f"system.rhs.{key}"
            self.check_known(key, entry.key_line, path, states, "state")
            rhs[key] = self.expression(entry.value, path, scope)
            for term in sorted(delayed_terms(rhs[key][0]), key=lambda d: to_text(d)):
                delay = self.evaluate(term.delay, values, entry.value, path,
                                      f"the delay of {term.state}(t - {to_text(term.delay)})")
                if delay < 0:
                    raise self.err(f"the delay of {term.state}(t - {to_text(term.delay)}) is "
                                   f"negative ({delay:g}) for the study's parameter values",
                                   entry.value.line, path)
        for s in states:
            if s not in rhs:
                raise self.err(f"missing the right-hand side of state '{s}'",
                               m["rhs"].key_line, f"system.rhs.{s}")
        eq = {}
        if "equilibrium" in m and not _is_null(m["equilibrium"].value):
            eq = self.equilibrium(m["equilibrium"].value, states, values)
        domain = None
        if "domain" in m and not _is_null(m["domain"].value):
            domain = self.domain(m["domain"].value, states)
        spec = SystemSpec(states=states, parameters=parameters, constants=tuple(constants),
                          rhs=tuple(rhs[s][0] for s in states),
                          rhs_text=tuple(rhs[s][1] for s in states),
                          constants_text=tuple(constants_text), domain=domain, **eq)
        return spec, taken

    def equilibrium(self, node: YNode, states: tuple[str, ...], values: dict) -> dict:
        """``system.equilibrium``: exact values (a list in state order or a mapping state ->
        expression of parameters and constants), or ``{guess: ...}``, a start for Newton."""
        path = "system.equilibrium"
        guess = isinstance(node, YMap) and "guess" in node.entries and "guess" not in states
        if guess:
            entries = self.mapping(node, path, ("guess",), required=("guess",))
            node, path = entries["guess"].value, f"{path}.guess"
        scope = Scope(states=states, values=tuple(values), allow_states=False)
        if not isinstance(node, (YMap, YSeq)):
            raise self.err(f"expected a list of {len(states)} values, a mapping state -> "
                           f"value or {{guess: [...]}}, got {kind_name(node)}", node.line, path)
        items = self.state_items(node, path, states)
        trees, texts, numbers = [], [], []
        for item, where in items:
            tree, text = self.expression(item, where, scope)
            numbers.append(self.evaluate(tree, values, item, where, "the equilibrium"))
            trees.append(tree)
            texts.append(text)
            if not math.isfinite(numbers[-1]):
                raise self.err(f"the equilibrium must be finite, got {numbers[-1]}",
                               item.line, where)
        return {"equilibrium": tuple(numbers), "equilibrium_nodes": tuple(trees),
                "equilibrium_text": tuple(texts), "equilibrium_guess": guess}

    def domain(self, node: YNode, states: tuple[str, ...]) -> tuple[tuple[float, float], ...]:
        """``system.domain``: state -> [lo, hi] (either end may be -inf/inf; states not given
        are unbounded), where the right-hand side is defined."""
        entries = self.free_mapping(node, "system.domain")
        bounds = {s: (-math.inf, math.inf) for s in states}
        for key, entry in entries.items():
            path = f"system.domain.{key}"
            self.check_known(key, entry.key_line, path, states, "state")
            lo_n, hi_n = self.seq(entry.value, path, length=2)
            lo = self.number(lo_n, f"{path}[0]", allow_inf=True, signed_inf=True)
            hi = self.number(hi_n, f"{path}[1]", allow_inf=True, signed_inf=True)
            if not lo < hi:
                raise self.err(f"a domain needs lo < hi, got [{lo_n.text}, {hi_n.text}]",
                               entry.value.line, path)
            bounds[key] = (lo, hi)
        return tuple(bounds[s] for s in states)

    def evaluate(self, tree: Node, values: dict, node: YNode, path: str, what: str) -> float:
        try:
            return _values.evaluate(tree, values)
        except (ValueError, OverflowError) as exc:
            raise self.err(f"{what} cannot be evaluated for the study's parameter values "
                           f"({exc})", node.line, path) from None

    def state_items(self, node: YNode, path: str,
                    states: tuple[str, ...]) -> list[tuple[YNode, str]]:
        """(value node, key path) per state, in state order, from a list in state order or a
        mapping state -> value (every state exactly once)."""
        if isinstance(node, YMap):
            entries = self.free_mapping(node, path)
            for key, entry in entries.items():
                self.check_known(key, entry.key_line, f"{path}.{key}", states, "state")
            for s in states:
                if s not in entries:
                    raise self.err(f"missing a value for state '{s}'",
                                   self.lines.get(path, node.line), f"{path}.{s}")
            return [(entries[s].value, f"{path}.{s}") for s in states]
        return [(item, f"{path}[{i}]")
                for i, item in enumerate(self.seq(node, path, length=len(states)))]

    def per_state(self, node: YNode, path: str, states: tuple[str, ...], *,
                  gt: Optional[float] = None, allow_inf: bool = False) -> tuple[float, ...]:
        """One number per state, as a list in state order or a mapping state -> number."""
        return tuple(self.number(item, where, gt=gt, allow_inf=allow_inf)
                     for item, where in self.state_items(node, path, states))

    def norm(self, node: YNode, system: SystemSpec) -> NormSpec:
        m = self.mapping(node, "norm", NORM_KEYS) if not _is_null(node) else {}
        space = self.choice(m["space"].value, "norm.space", SPACES) if "space" in m \
            else NormSpec.space
        delayed = set()
        for f in system.rhs:
            delayed |= {d.state for d in delayed_terms(f)}
        auto = tuple(s for s in system.states if s in delayed)
        history, history_auto = auto, True
        if "history" in m:
            hnode = m["history"].value
            if isinstance(hnode, YScalar) and hnode.value == "auto":
                pass
            elif isinstance(hnode, YSeq):
                seen: list[str] = []
                for i, item in enumerate(self.seq(hnode, "norm.history")):
                    s = self.known_name(item, f"norm.history[{i}]", system.states, "state")
                    if s in seen:
                        raise self.err(f"state '{s}' listed twice", item.line,
                                       f"norm.history[{i}]")
                    seen.append(s)
                history = tuple(s for s in system.states if s in seen)
                history_auto = False
            else:
                raise self.err(f"expected 'auto' or a list of states, got {kind_name(hnode)}",
                               hnode.line, "norm.history")
        outer = NormSpec.outer
        if "outer" in m:
            onode = m["outer"].value
            outer = self.number(onode, "norm.outer", allow_inf=True)
            if outer not in OUTER_NORMS:
                raise self.err(f"outer must be 1, 2 or inf, got {onode.text}", onode.line,
                               "norm.outer")
        if space != "quotient":
            history = system.states       # pc and m2: the whole history of every state counts
            ignored = [k for k in ("outer",) if k in m] + ([] if history_auto else ["history"])
            if ignored:
                log.warning("%s: norm.%s only applies to space 'quotient'; ignored for '%s'",
                            self.file, " and norm.".join(ignored), space)
        return NormSpec(space=space, history=history, history_auto=history_auto, outer=outer)

    def families(self, node: YNode, system: SystemSpec, taken: dict[str, str]
                 ) -> tuple[FamilySpec, ...]:
        if _is_null(node):
            return ()
        out: list[FamilySpec] = []
        names: dict[str, int] = {}
        for i, item in enumerate(self.seq(node, "families")):
            path = f"families[{i}]"
            m = self.mapping(item, path, FAMILY_KEYS, required=("name",))
            fname = self.text(m["name"].value, f"{path}.name")
            if not _FAMILY_NAME.match(fname):
                raise self.err(f"'{fname}' is not a valid family name (letters, digits and "
                               "_ . + - ^; no spaces, commas or slashes)",
                               m["name"].value.line, f"{path}.name")
            if fname in names:
                raise self.err(f"family name '{fname}' used twice (first as families"
                               f"[{names[fname]}])", m["name"].value.line, f"{path}.name")
            names[fname] = i
            if ("phi" in m) == ("basis" in m):
                raise self.err("a family has either 'phi' or 'basis' (not both, not neither)",
                               item.line, path)
            if "basis" in m:
                if "params" in m:
                    raise self.err("a basis family has no 'params': its coefficients are named "
                                   "<state>_<i>", m["params"].key_line, f"{path}.params")
                basis = self.basis(m["basis"].value, f"{path}.basis", system)
                params = basis.param_names()
                local = dict(taken)
                for p in params:
                    self.check_name(p, m["basis"].key_line, f"{path}.basis", local,
                                    "family parameter")
                out.append(FamilySpec(name=fname, params=params, basis=basis))
                continue
            if "params" not in m:
                raise self.err("missing required key 'params' (the family's parameter names)",
                               item.line, f"{path}.params")
            local = dict(taken)
            params = tuple(self.name(p, f"{path}.params[{j}]", local, "family parameter")
                           for j, p in enumerate(self.seq(m["params"].value, f"{path}.params",
                                                          min_len=1)))
            phi_map = self.free_mapping(m["phi"].value, f"{path}.phi")
            scope = Scope(states=system.states,
                          values=tuple(system.parameters) + tuple(n for n, _ in system.constants),
                          variables=("theta",) + params, allow_states=False)
            phis: dict[str, tuple[Node, str]] = {}
            for key, entry in phi_map.items():
                kpath = f"{path}.phi.{key}"
                self.check_known(key, entry.key_line, kpath, system.states, "state")
                phis[key] = self.expression(entry.value, kpath, scope)
            phi = tuple(phis[s][0] if s in phis else Num(0.0) for s in system.states)
            phi_text = tuple(phis[s][1] if s in phis else "0" for s in system.states)
            out.append(FamilySpec(name=fname, params=params, phi=phi, phi_text=phi_text))
        return tuple(out)

    def basis(self, node: YNode, path: str, system: SystemSpec) -> BasisSpec:
        m = self.mapping(node, path, BASIS_KEYS, required=("kind", "degree"))
        kind = self.choice(m["kind"].value, f"{path}.kind", BASIS_KINDS)
        degree = self.integer(m["degree"].value, f"{path}.degree", ge=0)
        self.limit(degree, _limits.MAX_BASIS_DEGREE, f"{path}.degree", m["degree"].value,
                   "each degree adds coefficients to every component, and the star scan's "
                   "directions live in their space")
        components = system.states
        if "components" in m:
            seen: list[str] = []
            for i, item in enumerate(self.seq(m["components"].value, f"{path}.components",
                                              min_len=1)):
                s = self.known_name(item, f"{path}.components[{i}]", system.states, "state")
                if s in seen:
                    raise self.err(f"state '{s}' listed twice", item.line,
                                   f"{path}.components[{i}]")
                seen.append(s)
            components = tuple(seen)
        spec = BasisSpec(kind=kind, degree=degree, components=components)
        self.limit(spec.size() * len(components), _limits.MAX_FAMILY_PARAMS,
                   f"the number of coefficients of {path}", node, "")
        return spec

    def scan(self, node: YNode, families: tuple[FamilySpec, ...]) -> ScanSpec:
        m = self.mapping(node, "scan", SCAN_KEYS) if not _is_null(node) else {}
        d = ScanSpec()
        kw = {}
        if "scheme" in m:
            kw["scheme"] = self.choice(m["scheme"].value, "scan.scheme", SCHEMES)
        if "rays" in m:
            kw["rays"] = self.integer(m["rays"].value, "scan.rays", ge=1)
        if "radius" in m:
            kw["radius"] = self.interval(m["radius"].value, "scan.radius", ge=0.0)
        if "step" in m:
            kw["step"] = self.number(m["step"].value, "scan.step", gt=0.0)
        if "tolerance" in m:
            kw["tolerance"] = self.number(m["tolerance"].value, "scan.tolerance", gt=0.0)
        if "samples" in m:
            kw["samples"] = self.integer(m["samples"].value, "scan.samples", ge=1)
        if "seed" in m:
            kw["seed"] = self.integer(m["seed"].value, "scan.seed", ge=0)
        if "odd" in m:
            kw["odd"] = self.boolean(m["odd"].value, "scan.odd")
        if "batch" in m:
            kw["batch"] = self.integer(m["batch"].value, "scan.batch", ge=1)
        if "grid" in m and not _is_null(m["grid"].value):
            fam_params = tuple(dict.fromkeys(p for f in families for p in f.params))
            grid = {}
            for key, entry in self.free_mapping(m["grid"].value, "scan.grid").items():
                path = f"scan.grid.{key}"
                self.check_known(key, entry.key_line, path, fam_params, "family parameter")
                lo_n, hi_n, num_n = self.seq(entry.value, path, length=3)
                lo = self.number(lo_n, f"{path}[0]")
                hi = self.number(hi_n, f"{path}[1]")
                num = self.integer(num_n, f"{path}[2]", ge=2)
                if not lo < hi:
                    raise self.err(f"a grid axis is [lo, hi, num] with lo < hi, got "
                                   f"[{lo_n.text}, {hi_n.text}, {num_n.text}]", entry.value.line,
                                   path)
                grid[key] = (lo, hi, num)
            kw["grid"] = grid
        scheme = kw.get("scheme", d.scheme)
        if scheme == "grid" and not kw.get("grid"):
            raise self.err("scheme 'grid' needs 'grid: {PARAM: [lo, hi, num], ...}'",
                           node.line, "scan.grid")
        spec = ScanSpec(**kw)
        self.scan_limits(spec, m, node)
        return spec

    def limit(self, value, limit, key: str, node: YNode, cost: str) -> None:
        """Refuse ``value > limit`` for ``key`` (limits.py), saying what it would cost."""
        message = _limits.over(value, limit, key, cost)
        if message is not None:
            raise self.err(message, node.line, key)

    def scan_limits(self, spec: ScanSpec, m: dict, node: YNode) -> None:
        """Counts and scales of a scan, checked before any simulation (limits.py)."""
        def at(key):
            return m[key].value if key in m else node

        lo, hi = spec.radius
        self.limit(spec.rays, _limits.MAX_RAYS, "scan.rays", at("rays"),
                   "every ray is a sequence of simulations")
        self.limit(spec.samples, _limits.MAX_SAMPLES, "scan.samples", at("samples"),
                   f"one simulation each, {_limits.size_text(spec.samples * 8.0 * 1000)} of "
                   "stored trajectories at 1000 samples each")
        self.limit(spec.batch, _limits.MAX_BATCH, "scan.batch", at("batch"),
                   "a batch's trajectories are held in memory together")
        if spec.grid:
            points = math.prod(num for _, _, num in spec.grid.values())
            self.limit(points, _limits.MAX_GRID_POINTS, "the number of scan.grid points",
                       at("grid"), "one simulation per point")
        if hi > _limits.MAX_RADIUS:
            raise self.err(f"radius[1] = {hi:.6g} is above the limit of "
                           f"{_limits.MAX_RADIUS:g} (norms square the values, which would "
                           "overflow)", at("radius").line, "scan.radius")
        moduli = (hi - lo) / spec.step
        self.limit(moduli, _limits.MAX_MODULI, "(radius[1] - radius[0]) / step",
                   at("step"), f"the moduli a star ray may try; {spec.rays} rays would take "
                   f"up to {_limits.count_text(moduli * spec.rays)} simulations")
        floor = _limits.MIN_RELATIVE_TOLERANCE * hi
        if spec.tolerance < floor:
            raise self.err(f"tolerance {spec.tolerance:g} is below {floor:g} "
                           f"({_limits.MIN_RELATIVE_TOLERANCE:g} * radius[1]): a bisection in "
                           "double precision cannot get that fine", at("tolerance").line,
                           "scan.tolerance")

    def solver(self, node: YNode, system: SystemSpec) -> SolverSpec:
        m = self.mapping(node, "solver", SOLVER_KEYS) if not _is_null(node) else {}
        kw = {}
        if "method" in m:
            kw["method"] = self.choice(m["method"].value, "solver.method", METHODS)
        if "t_end" in m and isinstance(m["t_end"].value, YScalar) \
                and m["t_end"].value.value == "auto":
            kw["t_end_auto"] = True
        for key in ("rtol", "atol", "t_end", "converged_below", "escaped_above", "output_step",
                    "h_fixed"):
            if key in m and not (key == "t_end" and kw.get("t_end_auto")):
                kw[key] = self.number(m[key].value, f"solver.{key}", gt=0.0)
        if "h_max" in m and not _is_null(m["h_max"].value):
            kw["h_max"] = self.number(m["h_max"].value, "solver.h_max", gt=0.0)
        if "diverged_above" in m:
            dnode = m["diverged_above"].value
            if isinstance(dnode, YScalar):
                kw["diverged_above"] = (self.number(dnode, "solver.diverged_above", gt=0.0,
                                                    allow_inf=True),)
            else:
                kw["diverged_above"] = self.per_state(dnode, "solver.diverged_above",
                                                      system.states, gt=0.0, allow_inf=True)
        spec = SolverSpec(**kw)
        if not spec.escaped_above > spec.converged_below:
            key = "escaped_above" if "escaped_above" in m else "converged_below"
            raise self.err(f"escaped_above ({spec.escaped_above:g}) must be larger than "
                           f"converged_below ({spec.converged_below:g})",
                           m[key].value.line if key in m else node.line, f"solver.{key}")
        if spec.output_step > spec.t_end:
            key = "output_step" if "output_step" in m else "t_end"
            raise self.err(f"output_step ({spec.output_step:g}) is longer than t_end "
                           f"({spec.t_end:g})", m[key].value.line if key in m else node.line,
                           f"solver.{key}")
        message = solver_limits(spec, system)
        if message is not None:
            key, text = message
            raise self.err(text, m[key].value.line if key in m else node.line, f"solver.{key}")
        return spec

    def check_delays_at(self, system: SystemSpec, parameter: str, value: float,
                        node: YNode, path: str) -> None:
        """Constants and delays stay defined (and delays >= 0) with ``parameter = value``."""
        values = dict(system.parameters)
        values[parameter] = value
        what = f"with {parameter} = {value:g}"
        try:
            vals = _values.system_values(values, system.constants)
            for delay, tree, state in _values.delay_values(system.rhs, vals):
                if delay < 0:
                    raise self.err(f"{what} the delay of {state}(t - {to_text(tree)}) is "
                                   f"negative ({delay:g})", node.line, path)
        except (ValueError, OverflowError) as exc:
            raise self.err(f"{what} the system's constants or delays cannot be evaluated "
                           f"({exc})", node.line, path) from None

    def bifurcation(self, node: YNode, system: SystemSpec) -> BifurcationSpec:
        m = self.mapping(node, "bifurcation", BIFURCATION_KEYS, required=("parameter", "range"))
        params = tuple(system.parameters)
        parameter = self.known_name(m["parameter"].value, "bifurcation.parameter", params,
                                    "parameter")
        lo, hi = self.interval(m["range"].value, "bifurcation.range")
        target = system.parameters[parameter]
        if "target" in m:
            target = self.number(m["target"].value, "bifurcation.target")
        if not lo <= target <= hi:
            tnode = m["target"].value if "target" in m else m["range"].value
            raise self.err(f"target {target:g} lies outside the range [{lo:g}, {hi:g}]"
                           + ("" if "target" in m else " (the default target is the study's "
                              f"value of {parameter})"), tnode.line,
                           "bifurcation.target" if "target" in m else "bifurcation.range")
        for v in (lo, hi):
            self.check_delays_at(system, parameter, v, m["range"].value, "bifurcation.range")
        box = None
        if "equilibria" in m and not _is_null(m["equilibria"].value):
            em = self.mapping(m["equilibria"].value, "bifurcation.equilibria", ("box",))
            if "box" in em and not _is_null(em["box"].value):
                box = {}
                for key, entry in self.free_mapping(em["box"].value,
                                                    "bifurcation.equilibria.box").items():
                    path = f"bifurcation.equilibria.box.{key}"
                    self.check_known(key, entry.key_line, path, system.states, "state")
                    box[key] = self.interval(entry.value, path)
        kw = {}
        if "collocation" in m and not _is_null(m["collocation"].value):
            cm = self.mapping(m["collocation"].value, "bifurcation.collocation",
                              ("intervals", "degree"))
            if "intervals" in cm:
                kw["intervals"] = self.integer(cm["intervals"].value,
                                               "bifurcation.collocation.intervals", ge=1)
            if "degree" in cm:
                kw["degree"] = self.integer(cm["degree"].value,
                                            "bifurcation.collocation.degree", ge=1)
        spec = BifurcationSpec(parameter=parameter, range=(lo, hi), target=target, box=box, **kw)
        if "collocation" in m and not _is_null(m["collocation"].value):
            cnode = m["collocation"].value
            self.limit(spec.intervals, _limits.MAX_COLLOCATION_INTERVALS,
                       "bifurcation.collocation.intervals", cnode, "")
            self.limit(spec.degree, _limits.MAX_COLLOCATION_DEGREE,
                       "bifurcation.collocation.degree", cnode, "")
            unknowns = spec.intervals * spec.degree * len(system.states)
            self.limit(unknowns, _limits.MAX_COLLOCATION_UNKNOWNS,
                       "intervals * degree * states of bifurcation.collocation", cnode,
                       "the unknowns of every Newton step of a periodic orbit")
        return spec

    def sweep(self, node: YNode, system: SystemSpec, family_names: tuple[str, ...]) -> SweepSpec:
        m = self.mapping(node, "sweep", SWEEP_KEYS, required=("parameter", "values"))
        parameter = self.known_name(m["parameter"].value, "sweep.parameter",
                                    tuple(system.parameters), "parameter")
        vnode = m["values"].value
        if isinstance(vnode, YMap):
            vm = self.mapping(vnode, "sweep.values", ("from", "to", "num"),
                              required=("from", "to", "num"))
            a = self.number(vm["from"].value, "sweep.values.from")
            b = self.number(vm["to"].value, "sweep.values.to")
            num = self.integer(vm["num"].value, "sweep.values.num", ge=1)
            self.limit(num, _limits.MAX_SWEEP_VALUES, "sweep.values.num", vm["num"].value,
                       "each value is a whole scan of the sweep's families")
            if num == 1:
                values = (a,)
            else:
                values = tuple(a + (b - a) * k / (num - 1) for k in range(num - 1)) + (b,)
        elif isinstance(vnode, YSeq):
            values = tuple(self.number(item, f"sweep.values[{i}]")
                           for i, item in enumerate(self.seq(vnode, "sweep.values", min_len=1)))
        else:
            raise self.err("expected {from: A, to: B, num: N} or a list of values, got "
                           f"{kind_name(vnode)}", vnode.line, "sweep.values")
        for v in values:
            self.check_delays_at(system, parameter, v, vnode, "sweep.values")
        families = family_names
        if "families" in m:
            chosen: list[str] = []
            for i, item in enumerate(self.seq(m["families"].value, "sweep.families", min_len=1)):
                f = self.known_name(item, f"sweep.families[{i}]", family_names, "family")
                if f not in chosen:
                    chosen.append(f)
            families = tuple(chosen)
        return SweepSpec(parameter=parameter, values=values, families=families)


def _is_null(node: YNode) -> bool:
    return isinstance(node, YScalar) and node.value is None
