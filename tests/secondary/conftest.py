"""The delay-free limit x' = -x + x^3 (+ 0 * x(t - tau), so the DDE machinery runs), scanned.

Its answer is known: x = +-1 are equilibria, the domain of attraction of 0 is |x(0)| < 1 and
a trajectory with |x(0)| > 1 grows monotonically (x^-2 - 1 = (x0^-2 - 1) e^{2t}), so every
non-convergent trajectory has ||x_t||_PC >= |x(t)| >= |x(0)| > 1 for all t, and the minimum
approaches 1 as x(0) approaches the boundary.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from roa_cli.scan.run import run_scan
from roa_cli.study.load import load_study

STUDY = """\
format: roa/1
name: delay-free cubic
description: x' = -x + x^3 with a zero-coefficient delayed term
system:
  states: [x]
  parameters: {tau: 1}
  rhs: {x: -x + x**3 + 0*x(t - tau)}
  equilibrium: [0]
norm: {space: pc}
families:
  - name: constant           # ||phi|| = |p| = |x(0)|: the minimum is at t = 0
    params: [p]
    phi: {x: p}
  - name: ramp               # ||phi|| = 4|p|, x(0) = p: the minimum is at t_min = tau
    params: [p]
    phi: {x: p*(1 - 3*theta)}
  - name: jump               # 0.5 p (1 - 4 theta) before 0, p at 0: t_min < tau, a jump inside
    params: [p]
    phi: {x: 0.5*p*(1 - 4*theta)*(1 - at0(theta)) + p*at0(theta)}
scan: {scheme: star, rays: 2, radius: [0, 3], step: 0.25, tolerance: 1.0e-3}
solver: {t_end: 20, output_step: 0.05}
"""


def exact_x(x0: float, t: np.ndarray) -> np.ndarray:
    """The solution of x' = -x + x^3 from x(0) = x0 (|x0| > 1: until it blows up)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sign(x0) / np.sqrt(1.0 + (x0 ** -2 - 1.0) * np.exp(2.0 * t))


def phi_exact(family: str, p: float, theta: np.ndarray) -> np.ndarray:
    """The families' initial functions (theta < 0; phi(0) = p for all)."""
    theta = np.asarray(theta, dtype=float)
    if family == "constant":
        return np.full(theta.shape, p)
    if family == "ramp":
        return p * (1 - 3 * theta)
    return np.where(theta < 0, 0.5 * p * (1 - 4 * theta), p)


@pytest.fixture(scope="session")
def study_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("delayfree") / "cubic.yaml"
    path.write_text(STUDY)
    return path


@pytest.fixture(scope="session")
def scanned_file(study_path, tmp_path_factory):
    """A scanned run file (read it only; copy it with ``run_copy`` to write)."""
    path = tmp_path_factory.mktemp("delayfree_run") / "run.h5"
    run_scan(load_study(study_path), path, backend="numpy")
    return path


@pytest.fixture
def run_copy(scanned_file, tmp_path):
    """A fresh copy of the scanned run file for one test."""
    dst = tmp_path / "run.h5"
    shutil.copy(scanned_file, dst)
    return dst


@pytest.fixture(scope="session")
def secondary_file(scanned_file, tmp_path_factory):
    """The scanned file after run_secondary (default settings, numpy backend)."""
    from roa_cli.secondary import run_secondary

    dst = tmp_path_factory.mktemp("delayfree_secondary") / "run.h5"
    shutil.copy(scanned_file, dst)
    res = run_secondary(dst, backend="numpy")
    return dst, res
