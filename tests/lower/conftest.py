"""Studies for the lower-bound tests, and their R_check computed once per session."""

from __future__ import annotations

import functools
import pathlib

import pytest

from roa_cli.study.load import load_study, load_study_text

STUDIES = pathlib.Path(__file__).resolve().parents[2] / "studies"

SCALAR = """
format: roa/1
name: {name}
system:
  states: [x]
  parameters: {{{params}}}
  rhs:
    x: {rhs}
  equilibrium: [{xe}]
norm: {{space: {space}}}
families:
  - name: constant
    params: [p]
    phi: {{x: {xe} + p}}
  - name: jump
    params: [p]
    phi: {{x: {xe} + p*at0(theta)}}
solver: {{method: rk45, rtol: 1.0e-6, atol: 1.0e-8, t_end: {t_end}, converged_below: 1.0e-3,
         diverged_above: 1.0e+3, escaped_above: 2.0, output_step: 0.05}}
"""


def scalar_study(rhs: str, params: str, *, xe: float = 0.0, space: str = "pc",
                 t_end: float = 200.0, name: str = "scalar"):
    return load_study_text(SCALAR.format(rhs=rhs, params=params, xe=xe, space=space,
                                         t_end=t_end, name=name), path="<test>")


def ode_limit(eps: float):
    """x' = -x + x^3 + eps x(t - 1): R_X -> 1 (the ODE's) as eps -> 0."""
    return scalar_study("-x + x**3 + eps*x(t - tau)", f"eps: {eps}, tau: 1", name="ode limit")


def logistic(space: str = "pc", shifted: bool = True):
    """Hutchinson x' = r x (1 - x(t - tau)) with r tau = 1, about x_e = 1: in the deviation
    u = x - 1 (u' = -r u(t - tau) (1 + u), x_e = 0: the engine measures ||x_t - 0||) or,
    ``shifted=False``, as written with x_e = 1."""
    if shifted:
        return scalar_study("-r*x(t - tau)*(1 + x)", "r: 1, tau: 1", space=space,
                            name="delayed logistic (deviation)")
    return scalar_study("r*x*(1 - x(t - tau))", "r: 1, tau: 1", xe=1.0, space=space,
                        name="delayed logistic")


@functools.lru_cache(maxsize=None)
def _lower(key):
    from roa_cli.lower.run import lower_bound

    kind, arg = key
    st = load_study(STUDIES / arg) if kind == "file" else (
        ode_limit(arg) if kind == "ode" else logistic())
    return st, lower_bound(st)


@pytest.fixture(scope="session")
def lower_of():
    """lower_of(("file", "scalar_tau1.yaml")) / (("ode", 0.01)) / (("logistic", None)):
    (study, LowerResult), cached."""
    return _lower
