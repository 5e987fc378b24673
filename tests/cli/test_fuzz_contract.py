"""Property-based tests of the input contract (issue 20, docs/input-validation.md).

Hypothesis mutates a valid study (keys, types, numbers at the limits, characters, expressions,
raw bytes of the file) and damages a run file (truncated, bytes flipped, datasets and
attributes deleted, retyped or given odd values: tests/cli/_damage.py), and runs the command
on it in a forked child with a time limit and an address-space limit. The contract: exit 0, or
exit 2 with one line on stderr (``Error: ...``, after any ``WARNING`` lines); never a
traceback, a hang or a memory blow-up. The make-test part (``roa validate``, the run-file
commands, deterministic examples) takes about a minute; the longer fuzz, which also runs
``roa scan`` and ``roa test`` on the mutations and more run-file damage, is
``@pytest.mark.reproduce``.
"""

from __future__ import annotations

import copy
import os
import shutil
import sys

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from roa_cli.study import limits
from tests.cli import _damage
from tests.cli._contained import contained
from tests.study.test_input_validation import BASE

DOC = yaml.safe_load(BASE)


# --------------------------------------------------------------------------- the contract

def assert_contract(out: dict, codes=(0, 2)) -> None:
    assert out["escaped"] is None, out
    assert out["code"] in codes, out
    lines = [ln for ln in out["stderr"].splitlines() if ln.strip()]
    assert "Traceback" not in out["stderr"], out["stderr"]
    if out["code"] != 0:
        errors = [ln for ln in lines if not ln.startswith("WARNING ")]
        assert len(errors) == 1 and errors[0].startswith("Error: "), out["stderr"]
        assert lines[-1] == errors[0], out["stderr"]
    else:
        assert all(ln.startswith("WARNING ") for ln in lines), out["stderr"]


# --------------------------------------------------------------------------- the mutations

EDGE_NUMBERS = [0, -0.0, 1, -1, 2, 0.5, 1e-320, 5e-324, -1e-320, 1e308, -1e308,
                1.7976931348623157e308, 2 ** 53 + 1, 2 ** 63, 2 ** 1023, 10 ** 309, -10 ** 400,
                float("inf"), float("-inf"), float("nan"),
                limits.MAX_SWEEP_VALUES + 1, limits.MAX_BASIS_DEGREE + 1, limits.MAX_RAYS + 1,
                limits.MAX_SAMPLES + 1, limits.MAX_GRID_POINTS, limits.MAX_RADIUS * 10,
                limits.MAX_STEPS, limits.MAX_OUTPUT_SAMPLES]
TOKENS = ["x", "p", "a", "tau", "theta", "t", "pi", "e", "1", "0", "1e308", "9" * 40, "0x10",
          "1_000", ".5", "+", "-", "*", "/", "**", "(", ")", ",", " ", "sin(", "log(", "exp(",
          "x(t - tau)", "x(t - 0)", "x(t - p)", "at0(", "min(", "#", "\uff41", "\udcff", "'",
          "[", "]", ".", "__import__(", "lambda", ":", "if", "==", "\\", "\n"]
#: every code point, lone surrogates and control characters included
ALL_CHARS = st.characters(exclude_categories=()) | st.sampled_from("\x00\x07\x1b\x7f\x85\ufffe"
                                                                   "\ud800\udcff#:{}[]&*!|>'\"%@`")

numbers = st.one_of(st.sampled_from(EDGE_NUMBERS), st.integers(), st.floats(),
                    st.integers(min_value=-10 ** 400, max_value=10 ** 400),
                    st.integers(1, 50), st.floats(0.001, 100.0))     # and plausible values
expressions = st.lists(st.sampled_from(TOKENS), min_size=1, max_size=12).map("".join) | \
    st.integers(1, 80).map(lambda n: "sin(" * n + "x" + ")" * n) | \
    st.integers(1, 120).map(lambda n: "(" * n + "x" + ")" * n)
texts = st.text(ALL_CHARS, max_size=12)
scalars = st.one_of(numbers, expressions, texts, st.booleans(), st.none())
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) |
                      st.dictionaries(texts | st.sampled_from(["x", "p", "from", "num"]), inner,
                                      max_size=3), max_leaves=8)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


PATHS = [p for p in _paths(DOC) if p]
EXTRA_SECTIONS = {
    "sweep": {"parameter": "a", "values": {"from": 1, "to": 2, "num": 3}},
    "bifurcation": {"parameter": "tau", "range": [0, 2],
                    "collocation": {"intervals": 4, "degree": 2}},
}


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def _set(doc, path, value):
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value


def _delete(doc, path):
    node = doc
    for k in path[:-1]:
        node = node[k]
    del node[path[-1]]


@st.composite
def mutated_studies(draw) -> bytes:
    """A study file (bytes) made from BASE by one to three mutations."""
    doc = copy.deepcopy(DOC)
    for name, section in EXTRA_SECTIONS.items():
        if draw(st.booleans()):
            doc[name] = copy.deepcopy(section)
    paths = [p for p in _paths(doc) if p]
    for _ in range(draw(st.integers(1, 3))):
        leaves = [p for p in paths if not isinstance(_get(doc, p), (dict, list))
                  and p != ("format",)]
        path = draw(st.sampled_from(leaves if draw(st.integers(0, 9)) else paths))
        action = draw(st.sampled_from(["value", "number", "number", "number", "expression",
                                       "expression", "delete", "key"]))
        try:
            if action == "value":
                _set(doc, path, draw(values))
            elif action == "number":
                _set(doc, path, draw(numbers))
            elif action == "expression":
                _set(doc, path, draw(expressions))
            elif action == "delete":
                _delete(doc, path)
            else:
                parent = path[:-1]
                node = doc
                for k in parent:
                    node = node[k]
                if isinstance(node, dict):
                    node[draw(texts | st.sampled_from(["rays", "rtol", "x", "tau"]))] = \
                        draw(values)
        except (KeyError, IndexError, TypeError):
            pass                                   # the path went away in an earlier step
        paths = [p for p in _paths(doc) if p]
    try:
        text = yaml.safe_dump(doc, allow_unicode=draw(st.booleans()), sort_keys=False)
    except (yaml.YAMLError, ValueError, TypeError):
        text = BASE
    if draw(st.integers(0, 7)) == 0:               # raw damage: characters anywhere
        pos = draw(st.integers(0, len(text)))
        text = text[:pos] + draw(texts) + text[pos:]
    return text.encode("utf-8", "surrogatepass")


#: well-formed rhs expressions: the numerical faults (log or sqrt of negative states, exp
#: overflow, division by zero, powers) of studies that validate
rhs_terms = st.recursive(
    st.sampled_from(["x", "x(t - tau)", "a", "1", "0.5", "1e308", "1e-300", "0"]),
    lambda inner: st.one_of(
        st.tuples(inner, st.sampled_from(["+", "-", "*", "/", "**"]), inner)
        .map(lambda t: f"({t[0]} {t[1]} {t[2]})"),
        st.tuples(st.sampled_from(["sin", "log", "exp", "sqrt", "abs", "tanh", "cosh"]), inner)
        .map(lambda t: f"{t[0]}({t[1]})")), max_leaves=6)
NUMERIC_KEYS = [("solver", "rtol"), ("solver", "atol"), ("solver", "t_end"),
                ("solver", "converged_below"), ("solver", "diverged_above"),
                ("solver", "escaped_above"), ("solver", "output_step"), ("solver", "h_max"),
                ("scan", "rays"), ("scan", "step"), ("scan", "tolerance"),
                ("system", "parameters", "a"), ("system", "parameters", "tau")]


@st.composite
def numeric_studies(draw) -> bytes:
    """BASE with an arbitrary rhs of the state and its delayed value, and numbers at the
    limits for solver, scan and parameter keys: most of them validate, so the fuzz reaches
    the simulation."""
    doc = copy.deepcopy(DOC)
    if draw(st.booleans()):
        doc["system"]["rhs"]["x"] = draw(rhs_terms.filter(lambda e: "x(t - tau)" in e))
    for _ in range(draw(st.integers(0, 3))):
        path = draw(st.sampled_from(NUMERIC_KEYS))
        _set(doc, path, draw(numbers))
    if draw(st.booleans()):
        doc["solver"]["method"] = draw(st.sampled_from(["rk45", "bs23", "rk4", "tsit5"]))
    return yaml.safe_dump(doc, sort_keys=False).encode()


def _write(tmp_path, data: bytes) -> str:
    path = tmp_path / "fuzz.yaml"
    path.write_bytes(data)
    return str(path)


# --------------------------------------------------------------------------- the properties

@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                 HealthCheck.data_too_large])
@given(data=mutated_studies())
def test_validate_keeps_the_contract(tmp_path, data):
    assert_contract(contained(["validate", _write(tmp_path, data)]))


@settings(max_examples=60, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(phi=expressions | texts, t_end=st.none() | st.sampled_from(
    ["nan", "inf", "-1", "0", "1e-320", "1e300", "0.5", "2", "x"]))
def test_command_line_values_keep_the_contract(tmp_path, phi, t_end):
    study = tmp_path / "s.yaml"
    study.write_text(BASE)
    args = ["test", str(study), "--phi", f"x={phi}", "--backend", "numpy"]
    if t_end is not None:
        args += ["--t-end", t_end]
    out = contained(args)
    if out["code"] == 1 and "verdict: failed" in out["stdout"]:
        return          # exit 1 is the verdict 'failed' of a valid function (docs/report.md)
    assert_contract(out)


def test_the_harness_sees_hangs_and_memory_blowups(tmp_path):
    # the child's limits work: a command that allocates without bound or never ends is caught
    path = tmp_path / "x.yaml"
    assert contained(["validate", str(path)], hook="hog")["code"] == 2   # no file: refused
    path.write_text(BASE)
    assert contained(["validate", str(path)])["code"] == 0
    out = contained(["validate", str(path)], memory=200_000_000, hook="hog")
    assert out["escaped"] == "MemoryError"
    assert contained(["validate", str(path)], seconds=1, hook="spin")["escaped"] == "timeout"


# --------------------------------------------------------------------------- damaged run files

@pytest.fixture
def run_file(whole_run):
    """(study, a whole run file with /scan, /secondary and /lower): conftest.whole_run."""
    return whole_run


#: the commands that read a run file, and the exit codes each may end with on a damaged one
RUN_COMMANDS = ("report", "compare", "check", "secondary", "scan -o", "lower", "test --run")
#: make test: the scan onto the file with another t_end (refused after the file's checks, as
#: the stored scan's solver settings differ; the long fuzz scans whole)
QUICK_COMMANDS = tuple(c if c != "scan -o" else "scan -o --t-end 1" for c in RUN_COMMANDS)


def damaged_run_keeps_the_contract(run_file, tmp_path, seed: int, command: str,
                                   damages: int, seconds: int = 60, within: str = "") -> None:
    """Copy the run file, damage it ``damages`` times at random (``seed``; ``within``: in that
    group), run ``command`` on it: exit 0, or exit 2 with one line; never a traceback, a hang
    or a memory blow-up; exit 2 whenever a dataset with a byte flipped in its stored data is
    still in the file (its checksum). (``secondary`` exits 1 for a file without scan
    trajectories: a failed run, one line.) ``seconds``: the time limit; a scan onto a file
    whose damage is not found runs whole (a few CPU seconds), so a loaded machine needs more
    than the default."""
    from tests.cli.test_damaged_runs import commands

    study, good = run_file
    bad = tmp_path / f"bad-{seed}.h5"
    shutil.copy(good, bad)
    what = _damage.damage_at_random(bad, np.random.default_rng(seed), damages, within)
    out = contained(commands(study, bad, good)[command], seconds=seconds,
                    memory=1_500_000_000)
    out["damage"] = what
    codes = (0, 1, 2) if command == "secondary" and "no scan trajectories" in out["stderr"] \
        else (0, 2)
    assert_contract(out, codes=codes)
    if _damage.still_flipped(bad, what):
        assert out["code"] == 2, out
    bad.unlink(missing_ok=True)


@settings(max_examples=40, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2 ** 32 - 1), command=st.sampled_from(QUICK_COMMANDS),
       damages=st.integers(1, 3))
def test_damaged_run_files_keep_the_contract(run_file, tmp_path, seed, command, damages):
    damaged_run_keeps_the_contract(run_file, tmp_path, seed, command, damages)


#: the groups of the whole run file that random damage is aimed at, one at a time
GROUPS = ("scan", "secondary", "lower", "bifurcation", "sweep", "study")


@settings(max_examples=40, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2 ** 32 - 1), group=st.sampled_from(GROUPS),
       command=st.sampled_from(("report", "compare", "check", "secondary",
                                "scan -o --t-end 1")), damages=st.integers(1, 3))
def test_damaged_groups_keep_the_contract(run_file, tmp_path, seed, group, command, damages):
    """Damage within one group (h5py edits, or a byte flipped in a dataset's stored data): the
    contract, and exit 2 whenever a flipped dataset is still in the file (its checksum)."""
    damaged_run_keeps_the_contract(run_file, tmp_path, seed, command, damages, within=group)


@pytest.mark.reproduce
@settings(max_examples=400, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2 ** 32 - 1), group=st.sampled_from(GROUPS),
       command=st.sampled_from(RUN_COMMANDS + ("scan --resume",)), damages=st.integers(1, 5))
def test_long_fuzz_damaged_groups(run_file, tmp_path, seed, group, command, damages):
    damaged_run_keeps_the_contract(run_file, tmp_path, seed, command, damages, seconds=300,
                                   within=group)


# --------------------------------------------------------------------------- the long fuzz

@pytest.mark.reproduce
@settings(max_examples=600, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2 ** 32 - 1), command=st.sampled_from(RUN_COMMANDS + (
    "scan --resume", "sweep")), damages=st.integers(1, 5))
def test_long_fuzz_damaged_run_files(run_file, tmp_path, seed, command, damages):
    damaged_run_keeps_the_contract(run_file, tmp_path, seed, command, damages, seconds=300)


@pytest.mark.reproduce
@settings(max_examples=2000, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                 HealthCheck.data_too_large])
@given(data=mutated_studies())
def test_long_fuzz_validate(tmp_path, data):
    assert_contract(contained(["validate", _write(tmp_path, data)]))


@pytest.mark.reproduce
@settings(max_examples=150, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                 HealthCheck.data_too_large])
@given(data=mutated_studies() | numeric_studies())
def test_long_fuzz_scan(tmp_path, data):
    """A valid mutation is scanned (small t_end): exit 0, 1 (a failed run, one line) or 2.

    Studies that are valid but ask for long work (many moduli per ray, a fine output step)
    are left out: a long run is not a hang."""
    from roa_cli.errors import InputError
    from roa_cli.study.load import load_study_text

    try:
        study = load_study_text(data.decode("utf-8"))
    except (InputError, UnicodeDecodeError):
        pass                                   # refused: the command must refuse it too
    else:
        scan, solver = study.scan, study.solver
        assume(scan is None or (scan.radius[1] - scan.radius[0]) / scan.step <= 200)
        assume(2.0 / min(solver.output_step, solver.h_fixed) <= 1e5)
    path = _write(tmp_path, data)
    out = contained(["scan", path, "-o", str(tmp_path / "r.h5"), "--quiet", "--t-end", "2",
                     "--rays", "2"], seconds=120)
    if os.path.exists(tmp_path / "r.h5"):
        os.remove(tmp_path / "r.h5")
    assert_contract(out, codes=(0, 1, 2))


if __name__ == "__main__":                          # pragma: no cover
    sys.exit(pytest.main([__file__, "-q", "-m", "reproduce or not reproduce"]))
