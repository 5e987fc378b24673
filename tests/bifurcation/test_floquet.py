"""Floquet multipliers from the discretised monodromy operator, against exact values:
the closed-form orbit (linearisation y' = -y(t - pi/2): exp(2 pi lambda_k), lambda_k from
Lambert's W), equilibria seen as periodic orbits (exp(lambda T) of the characteristic roots,
computed independently by roa_cli.bifurcation.roots, with a history of several periods), and
the Bautin normal form (one nontrivial multiplier in closed form)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import lambertw

from roa_cli.bifurcation import collocation as co
from roa_cli.bifurcation import floquet as fl
from roa_cli.bifurcation.equilibria import linearise
from roa_cli.bifurcation.roots import rightmost_roots
from roa_cli.system import compile_system
from tests.bifurcation.conditions import fixed_value

A = 1.3


def lambert_multipliers(count: int = 12) -> np.ndarray:
    """exp(2 pi lambda), lambda = (2/pi) W_k(-pi/2): the roots of lambda = -exp(-lambda pi/2)."""
    lam = [(2 / np.pi) * lambertw(-np.pi / 2, k) for k in range(-count, count + 1)]
    mu = np.exp(2 * np.pi * np.array(lam))
    return mu[np.argsort(-np.abs(mu))]


@pytest.fixture(scope="module")
def closed_orbit():
    from roa_cli.study.load import load_study_text
    from tests.bifurcation.conftest import study_text

    st = load_study_text(study_text(
        ["x"], {"A": A, "sigma": 0.0},
        {"x": "-x(t - pi/2) + ((x**2 + x(t - pi/2)**2 - A**2)**2 + sigma) * x"}))
    bvp = co.PeriodicBVP(compile_system(st.system), "sigma")
    mesh = co.Mesh.uniform(40, 6)
    s = mesh.nodes
    ref = co.Profile(mesh, (A * np.cos(2 * np.pi * s))[:, None])
    u0 = co.pack(co.Profile(mesh, (1.01 * A * np.cos(2 * np.pi * s + 0.01))[:, None]),
                 2 * np.pi, 0.0)
    r = co.newton(bvp, mesh, u0, ref, [fixed_value(mesh, 1, 0, A, 0.0)])
    assert r.ok
    return bvp, mesh, r.u


def test_lambert_reference_values():
    mu = lambert_multipliers()
    assert np.allclose(mu[:2], 1.0, atol=1e-14)
    assert np.abs(mu[2:8:2]) == pytest.approx([1.63e-3, 1.52e-4, 3.48e-5], rel=3e-3)


def test_closed_form_multipliers(closed_orbit):
    bvp, mesh, u = closed_orbit
    M = fl.multipliers(bvp, mesh, u)
    assert M.method == "dense"
    exact = lambert_multipliers()
    # a double multiplier 1 (the trivial one and the amplitude direction)
    assert np.all(np.abs(M.values[:2] - 1.0) < 1e-9)
    assert M.trivial_error < 1e-9
    # then the pairs with moduli 1.63e-3, 1.52e-4, 3.48e-5, to 1e-6 relative
    for target in exact[2:8]:
        j = int(np.argmin(np.abs(M.values - target)))
        assert abs(M.values[j] - target) <= 1e-6 * abs(target), (target, M.values[j])
    assert M.unstable_count() == 0


def test_closed_form_multipliers_converge_with_the_mesh(closed_orbit):
    bvp, _, _ = closed_orbit
    exact = lambert_multipliers()[4]                  # modulus 1.52e-4
    errs = []
    for L in (10, 20):
        mesh = co.Mesh.uniform(L, 4)
        s = mesh.nodes
        prof = co.Profile(mesh, (A * np.cos(2 * np.pi * s))[:, None])
        r = co.newton(bvp, mesh, co.pack(prof, 2 * np.pi, 0.0), prof,
                      [fixed_value(mesh, 1, 0, A, 0.0)])
        M = fl.multipliers(bvp, mesh, r.u)
        errs.append(np.min(np.abs(M.values - exact)) / abs(exact))
    assert errs[1] < errs[0] / 20


@pytest.mark.parametrize("T, dense_max", [(5.0, fl.DENSE_MAX), (5.0, 10 ** 6), (23.0, 0)])
def test_equilibrium_as_a_periodic_orbit(swing, T, dense_max):
    """The constant orbit z = 0 of the swing equation at tau = 20 with any 'period' T: the
    multipliers are exp(lambda T) for the characteristic roots lambda. T = 5 needs a history
    of four periods; the dense and the ARPACK paths must agree."""
    system = compile_system(swing.system)
    bvp = co.PeriodicBVP(system, "tau")
    mesh = co.Mesh.uniform(20 if dense_max > fl.DENSE_MAX else 40, 5)
    u = co.pack(co.Profile(mesh, np.zeros((mesh.size, 2))), T, 20.0)
    M = fl.multipliers(bvp, mesh, u, dense_max=dense_max)
    assert M.method == ("dense" if M.size <= dense_max else "arpack")
    roots = rightmost_roots(linearise(system, np.zeros(2)), 6).rightmost(6)
    expect = np.exp(roots * T)
    for mu in expect:
        j = int(np.argmin(np.abs(M.values - mu)))
        assert abs(M.values[j] - mu) < 1e-6 * max(abs(mu), 1e-3), (mu, M.values[j])
    assert M.values.size >= 6


def test_bautin_cycle_multiplier():
    """r' = mu r + r^3 - r^5 in the plane (a delayed term with coefficient 0 keeps it a DDE):
    the cycle r* has the nontrivial multiplier exp(2 pi (mu + 3 r*^2 - 5 r*^4)); the history
    does not act, so every other multiplier is 0."""
    from roa_cli.study.load import load_study_text
    from tests.bifurcation.conftest import study_text

    st = load_study_text(study_text(["x", "y"], {"mu": -0.1, "eps": 0.0, "tau": 1.0}, {
        "x": "mu*x - y + (x**2 + y**2)*x - (x**2 + y**2)**2*x + eps*x(t - tau)",
        "y": "x + mu*y + (x**2 + y**2)*y - (x**2 + y**2)**2*y"}))
    bvp = co.PeriodicBVP(compile_system(st.system), "mu")
    mu = -0.1
    mesh = co.Mesh.uniform(30, 5)
    th = 2 * np.pi * mesh.nodes
    for r2 in ((1 - math.sqrt(1 + 4 * mu)) / 2, (1 + math.sqrt(1 + 4 * mu)) / 2):
        r = math.sqrt(r2)
        prof = co.Profile(mesh, np.stack([r * np.cos(th), r * np.sin(th)], axis=1))
        u = co.pack(prof, 2 * np.pi, mu)
        res, _ = bvp.evaluate(mesh, u, prof, jacobian=False)
        assert np.max(np.abs(res[:-1])) < 1e-6            # the exact cycle (interpolated)
        M = fl.multipliers(bvp, mesh, u)
        expect = math.exp(2 * np.pi * (mu + 3 * r2 - 5 * r2 ** 2))
        assert M.trivial_error < 1e-7
        other = M.nontrivial()
        assert abs(other[0] - expect) < 1e-6 * max(1.0, expect)
        assert np.all(np.abs(other[1:]) < 1e-10)
        assert M.unstable_count() == (1 if expect > 1 else 0)
