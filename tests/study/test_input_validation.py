"""Issue 20, study files and expressions: every case the fuzz run found, pinned one by one.

Each case is refused with a StudyError/ExpressionError (exit code 2) naming file, line and key,
checked before any work; docs/input-validation.md lists them.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from roa_cli.errors import ExpressionError, InputError, IntegrationError, StudyError
from roa_cli.expr.parse import MAX_DEPTH, Scope, parse_expression
from roa_cli.study import limits
from roa_cli.study.load import check_t_end, load_study_text, require_delays

BASE = """\
format: roa/1
name: small
system:
  states: [x]
  parameters: {a: 1, tau: 1}
  rhs:
    x: -a*x + 0.5*x(t - tau) - x**3
norm:
  space: pc
families:
  - name: constant
    params: [p]
    phi: {x: p}
scan:
  rays: 2
  radius: [0, 3]
  step: 0.5
  tolerance: 0.1
solver:
  t_end: 5
"""


def line_of(text: str, fragment: str) -> int:
    return next(i + 1 for i, line in enumerate(text.splitlines()) if fragment in line)


def refused(text: str, *, match: str, key: str | None = None, fragment: str | None = None,
            cls=InputError) -> InputError:
    """The text is refused (exit code 2) with ``match`` in the message, at ``key`` and at the
    line containing ``fragment``."""
    t0 = time.perf_counter()
    with pytest.raises(cls) as info:
        load_study_text(text, path="bad.yaml")
    assert time.perf_counter() - t0 < 2.0          # checked before any work
    err = info.value
    assert err.exit_code == 2 and err.file == "bad.yaml"
    assert match in err.message, err.message
    if key is not None:
        assert err.key == key
    if fragment is not None:
        assert err.line == line_of(text, fragment)
    assert "\n" not in err.describe()
    return err


def test_base_study_loads():
    study = load_study_text(BASE)
    assert study.scan.rays == 2 and study.solver.t_end == 5


# --------------------------------------------------------------------------- characters

@pytest.mark.parametrize("char", ["\x00", "\x07", "\x0c", "\x1b", "\x7f", "\ufffe", "\x85"])
def test_control_characters_even_in_a_comment(char):
    text = BASE.replace("name: small", f"name: small  # a{char}b")
    err = refused(text, match=f"U+{ord(char):04X} is not allowed", fragment="name: small")
    assert err.key is None


@pytest.mark.parametrize("escape, code", [("\\ud800", "U+D800"), ("a\\udcff", "U+DCFF"),
                                          ("a\\0b", "U+0000"), ("\\x1b[31m", "U+001B")])
def test_escapes_that_make_control_characters_or_surrogates(escape, code):
    # the scan used to die writing the name as an HDF5 attribute; validate's text output
    # died with UnicodeEncodeError
    refused(BASE.replace("name: small", f'name: "{escape}"'), match=code, key="name",
            fragment="name:")


def test_a_surrogate_in_a_key():
    text = BASE.replace("  parameters: {a: 1, tau: 1}", '  parameters: {a: 1, tau: 1, "b\\ud800": 2}')
    refused(text, match="U+D800", key="system.parameters", fragment="parameters:")


def test_tab_newline_and_ordinary_unicode_text_stay_allowed():
    study = load_study_text(BASE.replace("name: small", 'name: "Schwingung \\u00e4\\tneu"'))
    assert study.name == "Schwingung \u00e4\tneu"


# --------------------------------------------------------------------------- numbers

def test_huge_integer_in_an_expression_and_as_a_yaml_value():
    refused(BASE.replace("-a*x", "-" + "9" * 400 + "*x"), match="integer literal too large",
            key="system.rhs.x")
    refused(BASE.replace("phi: {x: p}", "phi: {x: " + "9" * 400 + "}"),
            match="integer literal too large", key="families[0].phi.x", fragment="phi:")


def test_huge_integer_as_sweep_num():
    text = BASE + "sweep:\n  parameter: a\n  values: {from: 1, to: 2, num: " + "9" * 400 + "}\n"
    refused(text, match="above the limit of 10000", key="sweep.values.num", fragment="num:")


def test_large_negative_integer_keeps_its_sign():
    # a 400-digit negative integer used to be read as +inf, so diverged_above accepted it
    text = BASE.replace("t_end: 5", "t_end: 5\n  diverged_above: -1" + "0" * 400)
    refused(text, match="number out of range", key="solver.diverged_above",
            fragment="diverged_above")
    text = BASE.replace("{a: 1, tau: 1}", "{a: -1" + "0" * 400 + ", tau: 1}")
    refused(text, match="number out of range", key="system.parameters.a")


@pytest.mark.parametrize("spelling", ["0x10", "0b101", "0o17", "010", "1_000", "1:30", "+0x1"])
def test_non_decimal_yaml_numbers_are_refused(spelling):
    # YAML 1.1 reads 0x10 as 16, 010 as 8 and 1:30 as 90; 0o17 is text to it
    refused(BASE.replace("rays: 2", f"rays: {spelling}"), match=f"'{spelling}'",
            key="scan.rays", fragment="rays:")


@pytest.mark.parametrize("spelling, value", [("16", 16), ("+16", 16), ("1e3", 1000),
                                             ("2.0", 2)])
def test_decimal_yaml_numbers_stay(spelling, value):
    assert load_study_text(BASE.replace("rays: 2", f"rays: {spelling}")).scan.rays == value


@pytest.mark.parametrize("literal", ["0x10", "0b101", "0o17", "1_000", "1_0.5"])
def test_non_decimal_expression_literals_are_refused(literal):
    refused(BASE.replace("-a*x", f"-{literal}*x"), match="not a plain decimal number",
            key="system.rhs.x", cls=ExpressionError)


def test_literals_that_underflow_to_zero_are_refused():
    # 2e-400 is read as 0.0: a delay of 2e-400 would silently be no delay
    refused(BASE.replace("tau: 1}", "tau: 2e-400}"), match="too small for a double",
            key="system.parameters.tau")
    refused(BASE.replace("-a*x", "-1e-400*x"), match="too small for a double",
            key="system.rhs.x", cls=ExpressionError)
    study = load_study_text(BASE.replace("{a: 1,", "{a: 1e-320,"))
    assert study.system.parameters["a"] == 1e-320            # subnormals are numbers
    assert load_study_text(BASE.replace("tau: 1}", "tau: 0.0e-400}")).system.parameters[
        "tau"] == 0


# --------------------------------------------------------------------------- expressions

def test_hash_inside_a_quoted_expression_is_refused_not_cut():
    text = BASE.replace("x: -a*x + 0.5*x(t - tau) - x**3", 'x: "-a*x #+ 0.5*x(t - tau)"')
    refused(text, match="'#' is not allowed", key="system.rhs.x", cls=ExpressionError)


@pytest.mark.parametrize("lookalike", ["\uff41", "\u0430", "\U0001d41a", "\u00aa"])
def test_unicode_lookalikes_of_letters_are_refused(lookalike):
    # Python folds these (NFKC) into 'a': the study would silently mean -a*x
    refused(BASE.replace("-a*x", f"-{lookalike}*x"), match="expressions are ASCII",
            key="system.rhs.x", cls=ExpressionError)


def test_expression_depth_is_the_documented_60():
    assert MAX_DEPTH == 60
    scope = Scope(states=("x",))
    parse_expression("sin(" * 59 + "x" + ")" * 59, scope)
    parse_expression("-" * 60 + "x", scope)
    for deep in ("sin(" * 61 + "x" + ")" * 61, "-" * 61 + "x", "(" * 61 + "x" + ")" * 61,
                 "(" * 99 + "x" + ")" * 99):
        with pytest.raises(ExpressionError, match="nested deeper than 60"):
            parse_expression(deep, scope)


def test_non_utf8_byte_from_the_command_line():
    # a byte that is not UTF-8 reaches Python as a lone surrogate (surrogateescape)
    with pytest.raises(ExpressionError, match="the byte 0xFF is not allowed .*not UTF-8"):
        parse_expression("1\udcff", Scope(variables=("theta",)))


# --------------------------------------------------------------------------- sizes

SIZES = [
    ("sweep:\n  parameter: a\n  values: {from: 1, to: 2, num: 1000000000}\n",
     "sweep.values.num", "num:", "above the limit of 10000"),
    ("sweep:\n  parameter: a\n  values: {from: 1, to: 2, num: 10001}\n",
     "sweep.values.num", "num:", "above the limit of 10000"),
]


@pytest.mark.parametrize("extra, key, fragment, match", SIZES)
def test_sweep_sizes(extra, key, fragment, match):
    refused(BASE + extra, match=match, key=key, fragment=fragment)
    assert load_study_text(BASE + extra.replace("1000000000", "10000")
                           .replace("10001", "10000")).sweep.values[-1] == 2


def test_basis_degree():
    basis = "  - name: b\n    basis: {kind: legendre, degree: %s}\n"
    text = BASE.replace("scan:", basis % "100000000" + "scan:")
    refused(text, match="above the limit of 200", key="families[1].basis.degree",
            fragment="degree:")
    assert load_study_text(BASE.replace("scan:", basis % "200" + "scan:")).families[1].basis


@pytest.mark.parametrize("old, new, key, match", [
    ("rays: 2", "rays: 100001", "scan.rays", "above the limit of 100000"),
    ("rays: 2", "rays: 2\n  samples: 100000000", "scan.samples", "above the limit"),
    ("rays: 2", "rays: 2\n  batch: 10000000", "scan.batch", "above the limit"),
    ("rays: 2", "rays: 2\n  scheme: grid\n  grid: {p: [0, 1, 100000000]}",
     "the number of scan.grid points", "above the limit"),
    ("step: 0.5", "step: 1e-300", "(radius[1] - radius[0]) / step", "simulations"),
    ("radius: [0, 3]", "radius: [0, 1e308]", "scan.radius", "above the limit of 1e+150"),
    ("tolerance: 0.1", "tolerance: 1e-320", "scan.tolerance", "cannot get that fine"),
    ("t_end: 5", "t_end: 5\n  output_step: 1e-7", "solver.output_step", "MB per trajectory"),
    ("t_end: 5", "t_end: 1e-313\n  output_step: 1e-314", "solver.output_step",
     "the time-forward engine holds 20 time units"),
    ("t_end: 5", "t_end: 1e9\n  output_step: 1000", "solver.t_end", "per trajectory at"),
    ("t_end: 5", "t_end: 5\n  method: rk4\n  h_fixed: 1e-12", "solver.t_end", "h_fixed"),
    ("t_end: 5", "t_end: 5\n  h_max: 1e-300", "solver.t_end", "h_max"),
    ("tau: 1}", "tau: 1e-320}", "solver.t_end", "no number of steps reaches t_end"),
])
def test_scan_and_solver_sizes(old, new, key, match):
    text = BASE.replace(old, new)
    refused(text, match=match, key=key)


def test_tiny_delay_without_a_solver_section():
    text = BASE.replace("tau: 1}", "tau: 1e-320}").split("solver:")[0]
    refused(text, match="no number of steps", key="solver.t_end", fragment="system:")


def test_collocation_sizes():
    bif = ("bifurcation:\n  parameter: tau\n  range: [0, 2]\n"
           "  collocation: {intervals: %s, degree: %s}\n")
    for ints, deg, match in (("100000000", "4", "intervals"), ("40", "1000", "degree")):
        refused(BASE + bif % (ints, deg), match="above the limit", key=None,
                fragment="collocation:")
        assert match in str(pytest.raises(StudyError, load_study_text, BASE + bif % (ints, deg))
                            .value)
    assert load_study_text(BASE + bif % ("40", "4")).bifurcation.intervals == 40


def test_limits_match_the_engine():
    from roa_cli.dde.solve import SolveOptions

    assert limits.CHUNK_TIME == SolveOptions().chunk_time
    assert limits.MAX_STEPS == SolveOptions().max_steps


def test_fine_output_steps_go_in_slices():
    # a batch whose sample buffers would exceed BUFFER_BYTES is integrated in slices (each
    # trajectory's numbers do not depend on its batch)
    from types import SimpleNamespace

    from roa_cli.dde.solve import BUFFER_BYTES, SolveOptions, _rows_that_fit

    system = SimpleNamespace(delays=(1.0,), n=2)
    assert _rows_that_fit(system, SolveOptions()) == 4096
    fine = SolveOptions(output_step=1e-4)
    rows = _rows_that_fit(system, fine)
    assert rows * (21 / 1e-4 + 4) * 2 * 8 <= BUFFER_BYTES < (rows + 1) * (21 / 1e-4 + 4) * 16
    assert _rows_that_fit(system, SolveOptions(output_step=1e-7)) == 1


def test_limit_messages_say_what_it_costs():
    assert limits.size_text(3.2e9) == "3.2 GB" and limits.size_text(640e3) == "640 kB"
    assert limits.time_text(2e7 * 7200) == "2 hours"
    assert limits.count_text(10 ** 400).startswith("a number of 401 digits")
    assert limits.over(5, 5, "x") is None and "above the limit of 5" in limits.over(6, 5, "x")


# --------------------------------------------------------------------------- delays, t_end

@pytest.mark.parametrize("old, new, match, key", [
    ("tau: 1}", "tau: 0}", "is 0 at the study's parameter values", "system.rhs.x"),
    ("x(t - tau)", "x(t - 0)", "is 0 at the study's parameter values", "system.rhs.x"),
    ("0.5*x(t - tau)", "0.5*x", "no delayed term", "system.rhs"),
])
def test_zero_or_missing_delay_is_refused_by_the_simulating_commands(old, new, match, key):
    study = load_study_text(BASE.replace(old, new), path="s.yaml")   # validate accepts it
    with pytest.raises(StudyError) as info:
        require_delays(study)
    err = info.value
    assert match in err.message and err.key == key and err.file == "s.yaml"
    assert err.line == line_of(BASE, "rhs:" if key == "system.rhs" else "x: -a*x")


@pytest.mark.parametrize("value, match", [(float("nan"), "finite"), (float("inf"), "finite"),
                                          (-1.0, "finite number > 0"),
                                          (1e300, "above the limit"),
                                          (0.01, "shorter than solver.output_step")])
def test_command_line_t_end(value, match):
    study = load_study_text(BASE)
    with pytest.raises(InputError, match=match) as info:
        check_t_end(study, value)
    assert info.value.key == "--t-end" and info.value.exit_code == 2
    check_t_end(study, 7.5)
    check_t_end(None, 1e300)                 # without a study: finiteness only
    with pytest.raises(InputError):
        check_t_end(None, value) if value != 1e300 and value != 0.01 else check_t_end(None, -1)


# --------------------------------------------------------------------------- engine guards

def test_bisection_ends_at_double_precision():
    from roa_cli.scan.scheme import StarScheme

    sch = StarScheme([1], 2, (0.0, 3.0), 0.5, 1e-320)
    for _ in range(400):
        reqs = sch.next_round()
        if not reqs:
            break
        sch.update(reqs, np.array([r.modulus > 1.0 / 3.0 for r in reqs]))
    else:
        pytest.fail("the bisection did not end")
    assert sch.next_round() == []


def test_step_history_growth_is_capped():
    from roa_cli.dde.history import MAX_RECORDS_PER_ROW, check_growth

    check_growth(2048, 4096, 5, 2, 20.0)          # the swing study's scale: fine
    with pytest.raises(IntegrationError, match="the steps became tiny") as info:
        check_growth(2, 2 * MAX_RECORDS_PER_ROW, 5, 1, 1.0)
    assert info.value.exit_code == 1 and "\n" not in str(info.value)
    with pytest.raises(IntegrationError, match="GB"):
        check_growth(100000, 4096, 5, 2, 20.0)
