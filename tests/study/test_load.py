"""The study loader: the paper's studies, defaults, every error with its file, line and key."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest

from roa_cli.errors import ExpressionError, InputError, StudyError
from roa_cli.expr.nodes import Delayed, Num, Sym
from roa_cli.study.load import (load_study, load_study_text, require, select_families,
                                study_hash, study_to_json)
from roa_cli.study.schema import ScanSpec, SolverSpec

STUDIES = Path(__file__).resolve().parents[2] / "studies"
SWING = (STUDIES / "swing.yaml").read_text()

MINIMAL = """\
format: roa/1
system:
  states: [x, y]
  parameters: {k: 2, tau: 1.5}
  rhs:
    x: -k*x + y(t - tau)
    y: -y
norm:
  space: quotient
"""


def line_of(text: str, fragment: str, nth: int = 0) -> int:
    """1-based line of the nth line containing ``fragment`` (so tests never hard-code lines)."""
    hits = [i + 1 for i, line in enumerate(text.splitlines()) if fragment in line]
    assert len(hits) > nth, f"{fragment!r} not in the text"
    return hits[nth]


def refused(text: str, cls=StudyError, path: str = "bad.yaml") -> InputError:
    with pytest.raises(cls) as info:
        load_study_text(text, path=path)
    err = info.value
    assert err.exit_code == 2
    assert err.file == path
    return err


# --------------------------------------------------------------------------- the paper's studies

def test_swing_study_loads_as_in_the_paper():
    study = load_study(STUDIES / "swing.yaml")
    sy = study.system
    assert sy.states == ("x1", "x2")
    assert sy.parameters == {"a": 0.05, "at": 0.125, "w": 0.5, "tau": 20.0}   # eq:param_swing_eq
    assert [name for name, _ in sy.constants] == ["ye"]
    assert sy.equilibrium == (0.0, 0.0)
    delayed = {d for f in sy.rhs for d in _delayed(f)}
    assert delayed == {Delayed("x2", Sym("tau"))}
    # eq:QNorm_PC: history of x2 only (auto = the delayed states), outer 2-norm
    assert (study.norm.space, study.norm.history, study.norm.history_auto,
            study.norm.outer) == ("quotient", ("x2",), True, 2.0)
    assert [f.name for f in study.families] == ["constant", "jump", "cos", "sin", "constant0"]
    assert all(f.params == ("p1", "p2") for f in study.families[:4])
    c0 = study.family("constant0")
    assert c0.params == ("p",) and c0.phi[0] == Num(0.0) and c0.phi_text == ("0", "-p")
    assert study.family("cos").phi_text[1] == "p2*cos(4*pi/tau*theta)"
    assert study.scan == ScanSpec(scheme="star", rays=72, radius=(0.0, 3.0), step=0.05,
                                  tolerance=1e-3,
                                  grid={"p1": (-1.5, 1.5, 101), "p2": (-1.5, 1.5, 101)})
    assert study.solver == SolverSpec(method="rk45", rtol=1e-6, atol=1e-8, t_end=2000.0,
                                      converged_below=1e-3, diverged_above=(1e3,),
                                      escaped_above=2.0, output_step=0.05)
    b = study.bifurcation
    assert (b.parameter, b.range, b.target, b.intervals, b.degree) == ("tau", (0.0, 25.0), 20.0,
                                                                       40, 4)
    assert b.box == {"x1": (-7.0, 7.0), "x2": (-1.0, 1.0)}
    sw = study.sweep
    assert sw.parameter == "tau" and sw.families == ("constant0",)
    assert len(sw.values) == 49 and sw.values[0] == 1.0 and sw.values[-1] == 25.0
    assert max(abs(v - (1 + 0.5 * k)) for k, v in enumerate(sw.values)) < 1e-13
    assert study.sections == ("system", "norm", "families", "scan", "solver", "bifurcation",
                              "sweep")
    assert study.source_text == SWING
    assert study.source_path == str(STUDIES / "swing.yaml")


def _delayed(node):
    from roa_cli.expr.nodes import delayed_terms
    return delayed_terms(node)


@pytest.mark.parametrize("tau", [1, 5])
def test_scalar_studies_load_as_in_the_paper(tau):
    study = load_study(STUDIES / f"scalar_tau{tau}.yaml")
    assert study.system.states == ("x",)
    assert study.system.parameters == {"tau": float(tau)}
    assert study.norm.space == "pc" and study.norm.history == ("x",)
    assert [f.name for f in study.families] == ["constant", "linear_increasing", "jump",
                                                "linear_decreasing"]
    assert [f.phi_text[0] for f in study.families] == [
        "p", "p*(theta + tau)/tau", "p*at0(theta)", "p*theta/tau"]
    assert study.scan.rays == 2 and study.scan.step == 0.1 and study.scan.radius == (0.0, 3.0)
    assert study.solver.t_end == {1: 100.0, 5: 1000.0}[tau]
    assert study.solver.diverged_above == (1e3,)
    assert study.bifurcation.target == float(tau)          # default: the study's value
    assert study.bifurcation.range == (0.0, 10.0)
    assert study.bifurcation.box == {"x": (-3.0, 3.0)}


def test_study_json_is_plain_and_hash_ignores_formatting():
    study = load_study(STUDIES / "swing.yaml")
    data = study_to_json(study)
    json.dumps(data, allow_nan=False)
    assert data["system"]["rhs"]["x2"] == "-a*x2 - at*x2(t - tau) + w - sin(x1 + ye)"
    assert data["system"]["constants"] == {"ye": "asin(w)"}
    assert data["solver"]["h_max"] is None and data["scan"]["samples"] == 10000
    h = study_hash(study)
    assert len(h) == 64 and h == study_hash(load_study_text(SWING))
    # comments, spacing inside expressions, key order, defaults written out: same study
    same = (SWING.replace("# eq:delayedSwingEq", "")
            .replace("-a*x2 - at*x2(t - tau)", "-a * x2 - at * x2(t - tau)")
            .replace("  tolerance: 1.0e-3", "  tolerance: 0.001\n  samples: 10000\n  seed: 0")
            .replace("name: delayed swing equation", "name: renamed"))
    assert study_hash(load_study_text(same)) == h
    # any change of a number changes it
    assert study_hash(load_study_text(SWING.replace("at: 0.125", "at: 0.126"))) != h
    assert study_hash(load_study_text(SWING.replace("step: 0.05", "step: 0.04"))) != h


def test_inf_in_json():
    study = load_study_text(MINIMAL + "  outer: inf\n")
    assert study.norm.outer == math.inf
    assert study_to_json(study)["norm"]["outer"] == "inf"
    json.dumps(study_to_json(study), allow_nan=False)


# --------------------------------------------------------------------------- defaults

def test_minimal_study_gets_documented_defaults():
    study = load_study_text(MINIMAL)
    assert study.name == "<string>" and study.description == ""
    assert study.sections == ("system", "norm")
    assert study.families == () and study.scan is None and study.bifurcation is None
    assert study.solver == SolverSpec()
    assert study.norm.history == ("y",) and study.norm.history_auto       # y appears delayed
    assert study.norm.outer == 2.0
    assert study.system.constants == () and study.system.equilibrium is None
    assert load_study_text(MINIMAL.replace("  space: quotient\n", "")).norm.space == "quotient"


def test_yaml12_numbers_and_per_state_thresholds():
    study = load_study_text(MINIMAL + "solver:\n  rtol: 1e-7\n  atol: 2E-9\n  t_end: 1e3\n"
                            "  diverged_above: {y: 5, x: .inf}\n")
    assert study.solver.rtol == 1e-7 and study.solver.atol == 2e-9 and study.solver.t_end == 1e3
    assert study.solver.diverged_above == (math.inf, 5.0)          # state order x, y
    study = load_study_text(MINIMAL + "solver:\n  diverged_above: [10, 20]\n")
    assert study.solver.diverged_above == (10.0, 20.0)


def test_history_pc_m2_and_explicit():
    assert load_study_text(MINIMAL.replace("quotient", "pc")).norm.history == ("x", "y")
    assert load_study_text(MINIMAL.replace("quotient", "m2")).norm.history == ("x", "y")
    study = load_study_text(MINIMAL + "  history: [y, x]\n  outer: 1\n")
    assert study.norm.history == ("x", "y") and not study.norm.history_auto
    assert study.norm.outer == 1.0


def test_families_missing_states_are_zero_and_basis_params_generated():
    text = MINIMAL + """\
families:
  - name: onlyx
    params: [p]
    phi: {x: p*theta}
  - name: leg
    basis: {kind: legendre, degree: 2, components: [y]}
  - name: trig
    basis: {kind: trigonometric, degree: 1}
"""
    study = load_study_text(text)
    onlyx = study.family("onlyx")
    assert onlyx.phi[1] == Num(0.0) and onlyx.phi_text == ("p*theta", "0")
    assert onlyx.phi[0] == _bin("*", Sym("p"), Sym("theta"))
    assert study.family("leg").params == ("y_0", "y_1", "y_2")
    assert study.family("trig").params == ("x_0", "x_1", "x_2", "y_0", "y_1", "y_2")
    assert study.family("trig").basis.components == ("x", "y")


def _bin(op, a, b):
    from roa_cli.expr.nodes import Bin
    return Bin(op, a, b)


def test_constants_in_order_and_sweep_list():
    text = MINIMAL.replace("  rhs:", "  constants:\n    c1: 2*k\n    c2: c1 + tau\n  rhs:") + \
        "families:\n  - {name: f, params: [p], phi: {x: p}}\n" + \
        "sweep:\n  parameter: k\n  values: [1, 2, 3.5]\n"
    study = load_study_text(text)
    assert [n for n, _ in study.system.constants] == ["c1", "c2"]
    assert study.system.constants_text == ("2*k", "c1 + tau")
    assert study.sweep.values == (1.0, 2.0, 3.5) and study.sweep.families == ("f",)


def test_require_and_select_families():
    study = load_study(STUDIES / "scalar_tau1.yaml")
    require(study, "families", "scan", "solver", "bifurcation")
    with pytest.raises(StudyError, match="needs the 'sweep' section") as info:
        require(study, "sweep")
    assert info.value.key == "sweep" and info.value.exit_code == 2
    with pytest.raises(StudyError, match="'solver' section"):
        require(load_study_text(MINIMAL), "solver")
    assert [f.name for f in select_families(study, ["jump", "constant"])] == ["jump", "constant"]
    assert select_families(study, None) == study.families
    with pytest.raises(InputError, match="did you mean 'jump'") as info:
        select_families(study, ["jumps"])
    assert info.value.key == "--families"


def test_lines_are_recorded_for_later_errors():
    study = load_study(STUDIES / "swing.yaml")
    assert study.lines["solver.rtol"] == line_of(SWING, "rtol:")
    assert study.lines["families[2]"] == line_of(SWING, "- name: cos")
    where = study.where("families[2].phi.x2")
    assert where["line"] == line_of(SWING, "phi: {x1: p1, x2: p2*cos")
    assert study.where("sweep.values")["line"] == line_of(SWING, "values: {from")


# --------------------------------------------------------------------------- errors

# (replace this, with that, error class, fragment of the line at fault, key, message part)
ERRORS = [
    ("  rtol: 1.0e-6", "  rtoll: 1.0e-6", StudyError, "rtoll:", "solver.rtoll",
     "unknown key 'rtoll'; did you mean 'rtol'?"),
    ("  atol: 1.0e-8", "  atol: 1.0e-8\n  atol: 1.0e-9", StudyError, "atol: 1.0e-9",
     "solver.atol", "duplicate key 'atol'"),
    ("phi: {x1: p1, x2: p2}", "phi: {x1: p1, x2: p2, x2: 0}", StudyError, "x2: 0}",
     "families[0].phi.x2", "duplicate key 'x2'"),
    ("rays: 72", "rays: many", StudyError, "rays: many", "scan.rays", "expected a whole number"),
    ("rays: 72", "rays: 0", StudyError, "rays: 0", "scan.rays", "must be >= 1"),
    ("  rtol: 1.0e-6", "  rtol: -1", StudyError, "rtol: -1", "solver.rtol", "must be > 0"),
    ("t_end: 2000", "t_end: 0", StudyError, "t_end: 0", "solver.t_end", "must be > 0"),
    ("output_step: 0.05", "output_step: 0", StudyError, "output_step: 0", "solver.output_step",
     "must be > 0"),
    ("tolerance: 1.0e-3", "tolerance: 0", StudyError, "tolerance: 0", "scan.tolerance",
     "must be > 0"),
    ("radius: [0, 3]", "radius: [3, 3]", StudyError, "radius: [3, 3]", "scan.radius",
     "radius[0] < radius[1]"),
    ("outer: 2 ", "outer: 3 ", StudyError, "outer: 3", "norm.outer", "1, 2 or inf"),
    ("method: rk45", "method: rk5", StudyError, "method: rk5", "solver.method",
     "not one of rk45, tsit5, bs23, rk4"),
    ("scheme: star", "scheme: stars", StudyError, "scheme: stars", "scan.scheme",
     "did you mean 'star'?"),
    ("space: quotient", "space: sobolev", StudyError, "space: sobolev", "norm.space",
     "not one of pc, quotient, m2"),
    ("parameter: tau\n  range: [0, 25]", "parameter: taux\n  range: [0, 25]", StudyError,
     "parameter: taux", "bifurcation.parameter", "'taux' is not a parameter; did you mean 'tau'"),
    ("  parameter: tau\n  values", "  parameter: x1\n  values", StudyError, "parameter: x1",
     "sweep.parameter", "'x1' is not a parameter"),
    ("families: [constant0]", "families: [nothere]", StudyError, "families: [nothere]",
     "sweep.families[0]", "'nothere' is not a family"),
    ("history: auto", "history: [x3]", StudyError, "history: [x3]", "norm.history[0]",
     "'x3' is not a state"),
    ("params: [p]", "params: [tau]", StudyError, "params: [tau]", "families[4].params[0]",
     "'tau' is already a parameter"),
    ("params: [p]", "params: [x1]", StudyError, "params: [x1]", "families[4].params[0]",
     "'x1' is already a state"),
    ("params: [p]", "params: [ye]", StudyError, "params: [ye]", "families[4].params[0]",
     "'ye' is already a constant"),
    ("params: [p]", "params: [theta]", StudyError, "params: [theta]", "families[4].params[0]",
     "reserved"),
    ("phi: {x1: 0, x2: -p}", "phi: {x1: 0, x3: -p}", StudyError, "x3: -p", "families[4].phi.x3",
     "'x3' is not a state"),
    ("box: {x1: [-7, 7]", "box: {x3: [-7, 7]", StudyError, "box: {x3",
     "bifurcation.equilibria.box.x3", "'x3' is not a state"),
    ("target: 20", "target: 30", StudyError, "target: 30", "bifurcation.target",
     "outside the range"),
    ("  range: [0, 25]", "  range: [-5, 25]", StudyError, "range: [-5, 25]",
     "bifurcation.range", "negative"),
    ("format: roa/1", "format: roa/2", StudyError, "format: roa/2", "format",
     "unsupported study format 'roa/2'"),
    ("norm:  ", "nrm:  ", StudyError, "nrm:", "nrm", "did you mean 'norm'?"),
    ("x2: p2*cos(4*pi/tau*theta)", "x2: p2*coss(4*pi/tau*theta)", ExpressionError,
     "coss(", "families[2].phi.x2", "unknown function 'coss'; did you mean 'cos'?"),
    ("x2: p2*at0(theta)}", "x2: p2*x1}", ExpressionError, "x2: p2*x1}", "families[1].phi.x2",
     "state 'x1' cannot be used here"),
    ("x2: p2*at0(theta)}", "x2: p2*x2(t - tau)}", ExpressionError, "x2: p2*x2(t - tau)}",
     "families[1].phi.x2", "not allowed here"),
    ("x1: x2\n", "x1: x2 + theta\n", ExpressionError, "x1: x2 + theta", "system.rhs.x1",
     "unknown name 'theta'"),
    ("x1: x2\n", "x1: x2(t - x1)\n", ExpressionError, "x1: x2(t - x1)", "system.rhs.x1",
     "delay must be a constant expression"),
    ("x1: x2\n", "x3: x2\n", StudyError, "x3: x2", "system.rhs.x3", "'x3' is not a state"),
    ("ye: asin(w)", "ye: asin(2*w + 1)", StudyError, "ye: asin", "system.constants.ye",
     "cannot be evaluated"),
    ("ye: asin(w)", "ye: asin(w) + ye", ExpressionError, "ye: asin", "system.constants.ye",
     "unknown name 'ye'"),
    ("    w: 0.5", "    w: high", StudyError, "w: high", "system.parameters.w",
     "expected a number, got text 'high'"),
    ("    w: 0.5", "    sin: 0.5", StudyError, "sin: 0.5", "system.parameters.sin", "reserved"),
    ("    w: 0.5", "    x1: 0.5", StudyError, "x1: 0.5", "system.parameters.x1",
     "already a state"),
    ("equilibrium: [0, 0]", "equilibrium: [0, 0, 0]", StudyError, "equilibrium: [0, 0, 0]",
     "system.equilibrium", "list of 2 values"),
    ("diverged_above: 1.0e+3", "diverged_above: {x1: 10}", StudyError, "diverged_above:",
     "solver.diverged_above.x2", "missing a value for state 'x2'"),
    ("escaped_above: 2.0", "escaped_above: 1.0e-4", StudyError, "escaped_above: 1.0e-4",
     "solver.escaped_above", "must be larger than converged_below"),
    ("    phi: {x1: p1, x2: p2}\n", "    phi: {x1: p1, x2: p2\n", StudyError,
     "- name: jump", None, "YAML syntax error"),
    ("  - name: jump ", "  - name: 'my family' ", StudyError, "my family", "families[1].name",
     "not a valid family name"),
    ("  - name: jump ", "  - name: constant ", StudyError, "# phi_2^2",
     "families[1].name", "used twice"),
    ("    params: [p]\n", "", StudyError, "- name: constant0", "families[4].params",
     "missing required key 'params'"),
    ("    phi: {x1: 0, x2: -p}\n", "    phi: {x1: 0, x2: -p}\n    basis: {kind: legendre, "
     "degree: 2}\n", StudyError, "- name: constant0", "families[4]", "either 'phi' or 'basis'"),
    ("values: {from: 1, to: 25, num: 49}", "values: {from: 1, to: 25, nums: 49}", StudyError,
     "values: {from", "sweep.values.nums", "did you mean 'num'?"),
]


@pytest.mark.parametrize("old,new,cls,fragment,key,message", ERRORS,
                         ids=[e[5][:40] for e in ERRORS])
def test_errors_name_file_line_and_key(old, new, cls, fragment, key, message):
    assert old in SWING
    text = SWING.replace(old, new, 1)
    err = refused(text, cls, path="studies/bad.yaml")
    assert message in err.message, err.message
    assert err.key == key
    assert err.line == line_of(text, fragment), (err.line, err.message)
    shown = str(err)
    assert shown.startswith(f"studies/bad.yaml:{err.line}")
    if key:
        assert f"key '{key}'" in shown


def test_missing_required_sections_and_keys():
    err = refused(MINIMAL.replace("norm:\n  space: quotient\n", ""))
    assert err.key == "norm" and "missing required key 'norm'" in err.message
    err = refused(MINIMAL.replace("format: roa/1\n", ""))
    assert err.key == "format"
    err = refused(MINIMAL.replace("    y: -y\n", ""))
    assert err.key == "system.rhs.y" and "missing the right-hand side" in err.message
    assert err.line == line_of(MINIMAL, "  rhs:")
    err = refused(MINIMAL.replace("  states: [x, y]\n", ""))
    assert err.key == "system.states"


def test_format_other_than_roa1_refused_before_other_keys():
    err = refused("format: roa/2\nsomething_new: 1\n")
    assert err.key == "format" and "reads 'roa/1'" in err.message and err.line == 1
    err = refused("format: 1\nsystem: {}\n")
    assert err.key == "format"


@pytest.mark.parametrize("text,part", [
    ("", "empty"),
    ("# only a comment\n", "empty"),
    ("- a\n- b\n", "mapping of sections"),
    ("format: roa/1\nsystem: [x]\nnorm: {}\n", "expected a mapping"),
])
def test_not_a_study(text, part):
    assert part in refused(text).message


def test_yaml_syntax_error_has_its_line():
    text = MINIMAL.replace("    y: -y", "    y: [-y")
    err = refused(text)
    assert "YAML syntax error" in err.message
    assert err.line is not None and err.line >= line_of(text, "y: [-y")


def test_grid_keys_must_be_family_parameters():
    base = MINIMAL + "families:\n  - {name: f, params: [p1, p2], phi: {x: p1, y: p2}}\nscan:\n"
    study = load_study_text(base + "  scheme: grid\n  grid: {p1: [-1, 1, 11], p2: [0, 2, 3]}\n")
    assert study.scan.grid == {"p1": (-1.0, 1.0, 11), "p2": (0.0, 2.0, 3)}
    err = refused(base + "  scheme: grid\n  grid: {p3: [-1, 1, 11]}\n")
    assert err.key == "scan.grid.p3" and "parameters are: p1, p2" in err.message
    err = refused(base + "  scheme: grid\n")
    assert err.key == "scan.grid"


def test_basis_errors():
    base = MINIMAL + "families:\n  - name: b\n"
    err = refused(base + "    basis: {kind: legendre, degree: -1}\n")
    assert err.key == "families[0].basis.degree" and ">= 0" in err.message
    err = refused(base + "    basis: {kind: chebyshev, degree: 2}\n")
    assert err.key == "families[0].basis.kind"
    err = refused(base + "    basis: {kind: legendre, degree: 2, components: [z]}\n")
    assert err.key == "families[0].basis.components[0]"
    err = refused(base + "    params: [q]\n    basis: {kind: legendre, degree: 2}\n")
    assert err.key == "families[0].params"


def test_sweep_and_delay_checks():
    base = MINIMAL + "families:\n  - {name: f, params: [p], phi: {x: p}}\n"
    err = refused(base + "sweep:\n  parameter: tau\n  values: [1, -2]\n")
    assert err.key == "sweep.values" and "negative" in err.message
    err = refused(base + "sweep:\n  parameter: tau\n  values: {from: 1, to: 2}\n")
    assert err.key == "sweep.values.num"
    err = refused(MINIMAL.replace("tau: 1.5", "tau: -1.5"))
    assert err.key == "system.rhs.x" and "negative" in err.message


def test_misc_type_errors():
    assert refused(MINIMAL + "  outer: .nan\n").key == "norm.outer"
    assert refused(MINIMAL + "solver:\n  rtol: .inf\n").key == "solver.rtol"
    assert refused(MINIMAL + "scan:\n  odd: maybe\n").key == "scan.odd"
    assert refused(MINIMAL + "scan:\n  rays: 2.5\n").key == "scan.rays"
    assert refused(MINIMAL + "scan:\n  rays: true\n").key == "scan.rays"
    assert refused(MINIMAL + "scan:\n  radius: [0, 1, 2]\n").key == "scan.radius"
    assert refused(MINIMAL.replace("[x, y]", "[x, x]")).key == "system.states[1]"
    assert refused(MINIMAL.replace("[x, y]", "[x, 'y z']")).key == "system.states[1]"
    assert refused(MINIMAL.replace("[x, y]", "[x, lambda]")).key == "system.states[1]"
    err = refused(MINIMAL.replace("{k: 2,", "{k: 2, k: 3,"))
    assert "duplicate key 'k'" in err.message and err.key == "system.parameters.k"


# --------------------------------------------------------------------------- hostile input

HOSTILE = [
    "__import__('os').system('touch {marker}')",
    "x.__class__",
    "(lambda: 1)()",
    "[x for x in y]",
    "9**9**9",
    "open('{marker}', 'w')",
    "x if x else y",
    "'{marker}'",
]


@pytest.mark.parametrize("expression", HOSTILE)
def test_hostile_expressions_are_refused_without_running_anything(expression, tmp_path,
                                                                    monkeypatch):
    marker = tmp_path / "pwned"
    calls = []
    monkeypatch.setattr(os, "system", lambda *a, **k: calls.append(a) or 0)
    expr = expression.format(marker=marker)
    text = MINIMAL.replace("    x: -k*x + y(t - tau)", f"    x: \"{expr}\"")
    path = tmp_path / "hostile.yaml"
    path.write_text(text)
    with pytest.raises(ExpressionError) as info:
        load_study(path)
    assert info.value.key == "system.rhs.x"
    assert info.value.line == line_of(text, "    x: ")
    assert not marker.exists() and calls == []


@pytest.mark.parametrize("yaml_text", [
    "x: !!python/object/apply:os.system ['touch {marker}']",
    "x: !!python/name:os.system",
    "x: !!binary aGVsbG8=",
    "x: !custom 1",
])
def test_hostile_yaml_tags_refused(yaml_text, tmp_path, monkeypatch):
    marker = tmp_path / "pwned"
    calls = []
    monkeypatch.setattr(os, "system", lambda *a, **k: calls.append(a) or 0)
    text = MINIMAL.replace("    x: -k*x + y(t - tau)", "    " + yaml_text.format(marker=marker))
    err = refused(text)
    assert "tag" in err.message and err.key == "system.rhs.x"
    assert not marker.exists() and calls == []


def test_alias_bomb_and_merge_keys_refused():
    bomb = ["format: roa/1", "a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 9):
        prev = f"*a{i - 1}"
        bomb.append(f"a{i}: &a{i} [{', '.join([prev] * 10)}]")
    err = refused("\n".join(bomb) + "\n")
    assert "too large" in err.message
    err = refused("format: roa/1\nbase: &b {x: 1}\nsystem:\n  <<: *b\n")
    assert "merge keys" in err.message and err.line == 4
    # plain aliases are fine
    text = MINIMAL + "families:\n  - {name: f, params: &ps [p], phi: {x: p}}\n" \
                     "  - {name: g, params: *ps, phi: {y: p}}\n"
    assert load_study_text(text).family("g").params == ("p",)


def test_unreadable_files(tmp_path):
    with pytest.raises(StudyError, match="no such file") as info:
        load_study(tmp_path / "missing.yaml")
    assert info.value.file == str(tmp_path / "missing.yaml")
    with pytest.raises(StudyError, match="directory"):
        load_study(tmp_path)
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes(b"format: roa/1\nname: caf\xe9\n")
    with pytest.raises(StudyError, match="UTF-8") as info:
        load_study(bad)
    assert info.value.line == 2
