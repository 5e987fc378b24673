"""x_e from the study (exact values, expressions, a Newton guess, none) and the system in
deviation coordinates y = x - x_e (roa_cli.equilibrium)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roa_cli.equilibrium import deviation_system, resolve
from roa_cli.errors import StudyError
from roa_cli.study.load import load_study_text, study_hash
from roa_cli.system import compile_system

SWING = """\
format: roa/1
system:
  states: [y, v]
  parameters: {a: 0.05, at: 0.125, w: 0.5, tau: 20}
  constants: {ye: asin(w)}
  rhs:
    y: v
    v: -a*v - at*v(t - tau) + w - sin(y)
  %s
norm: {space: quotient}
"""


def _study(eq: str):
    return load_study_text(SWING % eq, path="s.yaml")


@pytest.mark.parametrize("eq, how", [
    ("equilibrium: [ye, 0]", "given"),                      # an expression of a constant
    ("equilibrium: {y: asin(w), v: 0}", "given"),           # a mapping state -> expression
    ("equilibrium: {guess: [0.5, 0.1]}", "guess"),          # Newton from a start
    ("equilibrium: [0.52359877, 0]", "refined"),            # 8 digits: refined by Newton
    ("", "default"),                                        # Newton from 0
])
def test_forms_of_the_equilibrium(eq, how):
    st = _study(eq)
    point = resolve(st.system, compile_system(st.system))
    assert point.how == how
    assert point.x[0] == pytest.approx(math.asin(0.5), abs=1e-15) and point.x[1] == 0.0
    assert point.residual < 1e-12


def test_not_an_equilibrium_names_key_and_offers_the_guess():
    st = _study("equilibrium: [0.52, 0]")
    with pytest.raises(StudyError) as info:
        resolve(st.system, compile_system(st.system), st.where("system.equilibrium"))
    msg = str(info.value)
    assert msg.startswith("s.yaml:9, key 'system.equilibrium': [0.52, 0] is not an equilibrium")
    assert "y = 0.52359877559829" in msg and "{guess: [0.52, 0]}" in msg


def test_no_equilibrium_from_the_guess_is_an_input_error():
    st = load_study_text(SWING.replace("w - sin(y)", "2 + sin(y)") % "", path="s.yaml")
    with pytest.raises(StudyError) as info:
        resolve(st.system, compile_system(st.system))
    assert "no equilibrium found" in str(info.value) and "guess" in str(info.value)


def test_deviation_system_is_the_shifted_rhs_and_jacobian():
    st = _study("equilibrium: [ye, 0]")
    base = compile_system(st.system)
    dev, point = deviation_system(st)
    assert dev.shift == tuple(point.x) and point.stability.stable
    rng = np.random.default_rng(1)
    y, yd = rng.normal(size=(5, 2)), rng.normal(size=(1, 5, 2))
    xe = point.x
    assert np.array_equal(dev.rhs(y, yd), base.rhs(y + xe, yd + xe))
    A0, A = dev.jac(y, yd)
    B0, B = base.jac(y + xe, yd + xe)
    assert np.allclose(A0, B0, rtol=0, atol=1e-15) and np.allclose(A, B, rtol=0, atol=1e-15)
    assert np.allclose(dev.equilibrium_residual(np.zeros((1, 2))), 0.0, atol=1e-15)
    # the compiled kernel is the same function
    out = np.zeros(2)
    dev.numba_rhs()(y[0].copy(), yd[:, 0].copy(), out)
    assert np.allclose(out, dev.rhs(y[:1], yd[:, :1])[0], rtol=1e-15, atol=1e-15)


def test_zero_equilibrium_compiles_the_study_unchanged():
    st = load_study_text(SWING.replace("sin(y)", "sin(y + ye)") % "equilibrium: [0, 0]")
    dev, point = deviation_system(st)
    assert point.is_zero and dev.shift is None
    assert dev.canonical_rhs == compile_system(st.system).canonical_rhs


def test_expressions_follow_parameter_changes():
    st = _study("equilibrium: [ye, 0]")
    system = compile_system(st.system, {"w": 0.8})
    point = resolve(st.system, system)
    assert point.how == "given" and point.x[0] == pytest.approx(math.asin(0.8), abs=1e-15)


def test_equilibrium_text_is_part_of_the_identity():
    a, b = _study("equilibrium: [ye, 0]"), _study("equilibrium: [ye,  0]")
    assert study_hash(a) == study_hash(b)
    assert study_hash(a) != study_hash(_study("equilibrium: {guess: [ye, 0]}"))


@pytest.mark.parametrize("domain, message", [
    ("{y: [1, 0]}", "lo < hi"),
    ("{z: [0, 1]}", "'z' is not a state"),
    ("{y: [0]}", "expected a list of 2 values"),
])
def test_domain_is_checked(domain, message):
    with pytest.raises(StudyError) as info:
        load_study_text(SWING % f"domain: {domain}", path="s.yaml")
    assert message in str(info.value) and "system.domain" in str(info.value)


def test_domain_with_infinite_ends():
    st = load_study_text(SWING % "domain: {y: [-.inf, 3], v: [-1, inf]}")
    assert st.system.domain == ((-math.inf, 3.0), (-1.0, math.inf))
