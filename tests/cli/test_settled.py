"""Trajectories that settle at another equilibrium (roa_cli.dde.settled), on the Suarez-Schopf
delayed oscillator T' = T - T^3 - alpha T(t - delta) (ENSO): bistable, with x_e = sqrt(1 - alpha),
the stable cold state -sqrt(1 - alpha) and the unstable T = 0. Checked against Lambert W roots
and an independent method-of-steps integration (scipy DOP853)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import lambertw

from roa_cli.dde.settled import SettledSink
from roa_cli.norms import make_norm
from roa_cli.study.load import load_study_text

ENSO = """\
format: roa/1
name: Suarez-Schopf delayed oscillator
system:
  states: [T]
  parameters: {alpha: 0.75, delta: 1.0}
  rhs:
    T: T - T**3 - alpha*T(t - delta)
  equilibrium: [sqrt(1 - alpha)]
norm: {space: %s}
families:
  - name: cos
    params: [p]
    phi: {T: p*cos(pi*theta/delta)}
scan: {scheme: star, rays: 2, radius: [0, 0.6], step: 0.05, tolerance: 1.0e-4}
solver: {method: rk45, rtol: 1.0e-7, atol: 1.0e-9, t_end: 200, converged_below: 1.0e-4}
"""


def lambert_rightmost(a: float, b: float, tau: float) -> complex:
    """The rightmost root of lambda = a + b exp(-lambda tau) (the principal branch)."""
    return complex(a + lambertw(b * tau * math.exp(-a * tau), 0) / tau)


def method_of_steps(phi, t_end: float, alpha: float = 0.75, delta: float = 1.0) -> float:
    """T(t_end) by DOP853 over one delay at a time, the past from the dense outputs."""
    segs = []

    def past(t):
        if t <= 0:
            return phi(t)
        for t0, t1, s in segs:
            if t0 <= t <= t1:
                return s(t)[0]
        raise AssertionError(t)

    x0, t0 = phi(0.0), 0.0
    while t0 < t_end - 1e-12:
        sol = solve_ivp(lambda t, x: [x[0] - x[0] ** 3 - alpha * past(t - delta)],
                        (t0, t0 + delta), [x0], method="DOP853", rtol=1e-11, atol=1e-13,
                        dense_output=True)
        segs.append((t0, t0 + delta, sol.sol))
        x0, t0 = sol.y[0, -1], t0 + delta
    return x0


def study_file(tmp_path, space="pc"):
    path = tmp_path / "enso.yaml"
    path.write_text(ENSO % space)
    return path


def test_settling_at_the_cold_state_is_escaped_with_its_root(roa, tmp_path):
    path = study_file(tmp_path)
    out = roa("test", path, "--phi", "T=-0.6", "--json")
    assert out.exit_code == 0, out.stderr
    assert method_of_steps(lambda t: 0.5 - 0.6, 200.0) == pytest.approx(-0.5, abs=1e-9)
    assert out.json["verdict"] == "escaped"
    why = out.json["reason"]
    assert "settled at the equilibrium T = -0.5 " in why
    # at T = -0.5 the linearisation is y' = (1 - 3/4) y - 3/4 y(t - 1), as at x_e
    lam = lambert_rightmost(0.25, -0.75, 1.0)
    assert f"{lam.real:.4g} + {abs(lam.imag):.4g}i" in why


def test_the_unstable_state_stays_undecided_and_is_named(roa, tmp_path):
    path = study_file(tmp_path)
    out = roa("test", path, "--phi", "T=-0.5", "--json")      # T = 0 exactly: invariant
    assert out.json["verdict"] == "undecided"
    lam = lambert_rightmost(1.0, -0.75, 1.0)                   # y' = y - 3/4 y(t - 1)
    assert lam.imag == 0 and lam.real > 0
    assert f"unstable equilibrium T = 0 (rightmost root {lam.real:.4g} + 0i)" in \
        out.json["reason"]


def test_slow_convergence_to_x_e_is_not_reclassified(roa, tmp_path):
    path = study_file(tmp_path)
    # decided at t_end = 8 long before r < 1e-4: Newton from x(8) finds x_e, not another state
    out = roa("test", path, "--phi", "T=-0.4", "--t-end", "8", "--json")
    assert out.json["verdict"] == "undecided"
    assert "equilibrium" not in out.json["reason"]


def test_star_scan_bound_is_the_basin_edge(roa, tmp_path):
    path = study_file(tmp_path)
    out = roa("scan", path, "-o", tmp_path / "enso.h5", "--quiet", "--json")
    assert out.exit_code == 0, out.stderr
    fam = out.json["families"]["cos"]
    assert fam["verdicts"].get("undecided", 0) == 0
    R = fam["R_hat"]
    # independent: the cos family's basin edge lies between 0.1940 and 0.1946 (p < 0)
    cos = lambda p: (lambda t: 0.5 + p * math.cos(math.pi * t))
    assert method_of_steps(cos(-0.1940), 60.0) == pytest.approx(0.5, abs=1e-6)
    assert method_of_steps(cos(-0.1946), 60.0) == pytest.approx(-0.5, abs=1e-6)
    assert 0.1940 <= R <= 0.1946 + 1e-4


@pytest.mark.parametrize("space", ["pc", "m2"])
def test_segment_norm_of_a_constant_window_is_the_constant_norm(tmp_path, space):
    study = load_study_text((ENSO % space), str(tmp_path / "x.yaml"))
    norm = make_norm(study.norm, ("T",), 1.0)
    sink = SettledSink(None, None, norm, k_end=20, dt=0.05, delta=1e-4, shift=np.zeros(1))
    w = np.full((21, 1), -0.3)
    assert sink._segment_norm(w) == pytest.approx(float(norm.of_constant(w[:1])[0]),
                                                  rel=1e-14)


def test_roa_test_takes_the_bound_of_a_sweep_at_the_studys_value(roa, tmp_path):
    """A sweep file's bound at the study's own delta (the cos family's basin edge, between
    0.1940 and 0.1946 by the method of steps above); a sweep without that value says so
    instead of "none"."""
    base = ENSO % "pc" + "sweep: {parameter: delta, values: [%s]}\n"
    path = tmp_path / "enso.yaml"
    path.write_text(base % "0.5, 1.0")
    sweep = roa("sweep", path, "-o", tmp_path / "sw.h5", "--no-secondary", "--quiet", "--json")
    assert sweep.exit_code == 0, sweep.stderr
    at_1 = [v for v in sweep.json["values"] if v["value"] == 1.0][0]
    out = roa("test", path, "--phi", "T=-0.3", "--run", tmp_path / "sw.h5", "--json")
    assert out.json["best_bound"]["R_hat"] == pytest.approx(
        min(f["R_hat"] for f in at_1["families"].values()), rel=0, abs=0)
    assert 0.1940 <= out.json["best_bound"]["R_hat"] <= 0.1946 + 1e-4
    assert "delta = 1" in out.json["best_bound"]["source"]
    path.write_text(base % "0.5, 0.8")
    roa("sweep", path, "-o", tmp_path / "sw2.h5", "--no-secondary", "--quiet")
    text = roa("test", path, "--phi", "T=-0.3", "--run", tmp_path / "sw2.h5")
    assert "best known bound: none in" in text.stdout
    assert "its sweep over delta has no value at the study's delta = 1" in text.stdout
