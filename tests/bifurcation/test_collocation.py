"""Collocation of eq:BVP: the basis, profiles, the analytic Jacobian, Newton, mesh adaptation,
and the closed-form orbit A cos t of x' = -x(t - pi/2) + (x^2 + x(t - pi/2)^2 - A^2)^2 x."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roa_cli.bifurcation import collocation as co
from roa_cli.system import compile_system
from tests.bifurcation.conditions import fixed_value

A = 1.3
#: the closed-form example with an unfolding parameter sigma (0 at the orbit)
CLOSED = {"x": "-x(t - pi/2) + ((x**2 + x(t - pi/2)**2 - A**2)**2 + sigma) * x"}


@pytest.fixture(scope="module")
def closed_bvp():
    from tests.bifurcation.conftest import study_text
    from roa_cli.study.load import load_study_text

    st = load_study_text(study_text(["x"], {"A": A, "sigma": 0.0}, CLOSED))
    return co.PeriodicBVP(compile_system(st.system), "sigma")


def cos_profile(mesh, amp=A, phase=0.0, extra=0.0):
    s = mesh.nodes
    return co.Profile(mesh, (amp * np.cos(2 * np.pi * s + phase)
                             + extra * np.sin(4 * np.pi * s))[:, None])


# ----------------------------------------------------------------------------------------------
# basis and profiles


@pytest.mark.parametrize("m", [1, 2, 4, 7])
def test_basis_is_lagrange_and_exact_on_polynomials(m):
    b = co.basis(m)
    vals, ders = b.evaluate(b.nodes)
    assert np.allclose(vals, np.eye(m + 1), atol=1e-13)
    rng = np.random.default_rng(m)
    c = rng.normal(size=m + 1)                      # a polynomial of degree m
    u = rng.uniform(size=17)
    p = np.polynomial.Polynomial(c)
    v, d = b.evaluate(u)
    assert np.allclose(v @ p(b.nodes), p(u), atol=1e-12)
    assert np.allclose(d @ p(b.nodes), p.deriv()(u), atol=1e-10)
    # Gauss rule exact for degree 2m - 1, integrals of the basis exact
    q = np.polynomial.Polynomial(rng.normal(size=2 * m))
    Q = q.integ()
    assert b.weights @ q(b.gauss) == pytest.approx(Q(1.0) - Q(0.0), abs=1e-13)
    assert b.integrals @ p(b.nodes) == pytest.approx(p.integ()(1.0) - p.integ()(0.0), abs=1e-13)
    # the m-th derivative
    assert b.Dm @ p(b.nodes) == pytest.approx(p.deriv(m)(0.0) if m else p(0.0), rel=1e-9)


@pytest.mark.parametrize("m", [3, 4, 6])
def test_profile_interpolation_converges_with_order_m_plus_1(m):
    def f(s):
        return np.stack([np.sin(2 * np.pi * s) + 0.3 * np.cos(6 * np.pi * s),
                         np.exp(np.cos(2 * np.pi * s))], axis=1)

    s = np.linspace(-0.5, 1.5, 2001)           # outside [0, 1]: periodic
    errs = []
    for L in (8, 16, 32):
        mesh = co.Mesh.uniform(L, m)
        prof = co.Profile(mesh, f(mesh.nodes))
        errs.append(np.max(np.abs(prof(s) - f(s))))
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > m + 1 - 0.6), rates
    # derivative, order m
    mesh = co.Mesh.uniform(32, m)
    prof = co.Profile(mesh, f(mesh.nodes))
    h = 1e-6
    num = (f(s + h) - f(s - h)) / (2 * h)
    assert np.max(np.abs(prof.derivative(s) - num)) < 50 * (1 / 32) ** m * 2 * np.pi ** (m + 1)
    # mean and nodal weights are exact quadrature of the polynomial
    assert prof.mean() == pytest.approx(np.mean(prof(np.arange(20000) / 20000), axis=0),
                                        abs=1e-9)


def test_mesh_rejects_bad_points_and_locates_mod_one():
    with pytest.raises(co.CollocationError):
        co.Mesh([0.0, 0.5, 0.4, 1.0], 3)
    with pytest.raises(co.CollocationError):
        co.Mesh([0.1, 1.0], 3)
    mesh = co.Mesh([0.0, 0.25, 0.7, 1.0], 2)
    i, u = mesh.locate(np.array([-0.1, 0.25, 0.7 + 2.0, 0.9999999]))
    assert i.tolist() == [2, 1, 2, 2]
    assert u[0] == pytest.approx((0.9 - 0.7) / 0.3)
    assert mesh.nodes.size == 6 and mesh.node_index[-1, -1] == 0


@pytest.mark.parametrize("m", [1, 2, 4, 7, 15])
def test_compiled_profile_evaluation_matches_the_numpy_form(m):
    pytest.importorskip("numba")
    rng = np.random.default_rng(m)
    mesh = co.Mesh(np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.0, 1.0, 23)])), m)
    prof = co.Profile(mesh, rng.normal(size=(mesh.size, 3)))
    # any real s (periodic), mesh points (z' one-sided from the right: a wrong interval
    # there is an O(1) error), nodes, the ends, a tiny negative s (mod 1 rounds it to 1)
    s = np.concatenate([rng.uniform(-3.0, 3.0, 4000), mesh.points, mesh.points - 1.0,
                        mesh.nodes, [-0.0, 1.0, -1e-20, 1e6 + 0.25]])
    for derivative in (False, True):
        fast = prof._evaluate(s, derivative)
        ref = prof._evaluate_numpy(s, derivative)
        scale = 1.0 + np.abs(ref).max()
        # the same formulas summed in another order: rounding, growing with m for z'
        assert np.max(np.abs(fast - ref)) <= 1e-13 * scale * m ** 2
    assert np.all(np.isnan(prof(np.array([np.nan, np.inf]))))
    assert prof(np.array([0.3])).shape == (1, 3) and prof(0.3).shape == (1, 3)


def test_profile_evaluation_without_numba_is_the_numpy_form(monkeypatch):
    mesh = co.Mesh.uniform(9, 4)
    prof = cos_profile(mesh, extra=0.3)
    s = np.linspace(-1.0, 2.0, 301)
    monkeypatch.setattr(co, "jitted", lambda fn: None)
    assert np.array_equal(prof(s), prof._evaluate_numpy(s, False))
    assert np.array_equal(prof.derivative(s), prof._evaluate_numpy(s, True))


def test_error_monitor_estimates_the_next_derivative():
    m, L = 4, 64
    mesh = co.Mesh.uniform(L, m)
    k = 2 * np.pi
    prof = co.Profile(mesh, np.sin(k * mesh.nodes)[:, None])
    dens, err = co.error_monitor(prof)
    mid = (mesh.points[:-1] + mesh.points[1:]) / 2
    exact = np.abs(k ** (m + 1) * np.cos(k * mid))      # |d^5 sin(ks)|
    assert np.allclose(dens ** (m + 1), exact, rtol=0.02, atol=2e-3 * k ** (m + 1))
    assert err == pytest.approx(np.max(exact) * (1 / L) ** (m + 1) / math.factorial(m + 1),
                                rel=0.02)


def test_adapted_mesh_equidistributes_and_reduces_the_error():
    """A narrow pulse: the adapted mesh clusters where the pulse is, and the interpolation
    error of the pulse on it is smaller than on the uniform mesh with as many intervals."""
    def f(s):
        return np.exp(-((np.mod(s, 1.0) - 0.3) / 0.03) ** 2)[:, None]

    m, L = 4, 30
    uni = co.Mesh.uniform(L, m)
    mesh = uni
    for _ in range(3):
        mesh = co.adapted_mesh(co.Profile(mesh, f(mesh.nodes)))
    assert mesh.L == L
    assert np.min(mesh.h) < 0.2 / L and np.max(mesh.h) > 2.0 / L
    s = np.linspace(0, 1, 5001)
    e_uni = np.max(np.abs(co.Profile(uni, f(uni.nodes))(s) - f(s)))
    e_ad = np.max(np.abs(co.Profile(mesh, f(mesh.nodes))(s) - f(s)))
    assert e_ad < e_uni / 20
    # equidistribution of the density the mesh was built from (up to the floor)
    rho, _ = co.error_monitor(co.Profile(mesh, f(mesh.nodes)))
    share = rho * mesh.h
    assert np.max(share) / np.median(share) < 4


# ----------------------------------------------------------------------------------------------
# the residual and its Jacobian


def _fd_jacobian(bvp, mesh, u, ref, h=1e-7):
    R0, _ = bvp.evaluate(mesh, u, ref, jacobian=False)
    J = np.zeros((R0.size, u.size))
    for j in range(u.size):
        du = np.zeros_like(u)
        du[j] = h * max(1.0, abs(u[j]))
        Rp, _ = bvp.evaluate(mesh, u + du, ref, jacobian=False)
        Rm, _ = bvp.evaluate(mesh, u - du, ref, jacobian=False)
        J[:, j] = (Rp - Rm) / (2 * du[j])
    return J


def test_jacobian_matches_finite_differences_delay_parameter(swing):
    """Swing equation, parameter tau (the delay itself): the T and p columns include
    z'(s - tau/T) tau / T and the delay's own derivative."""
    bvp = co.PeriodicBVP(compile_system(swing.system), "tau")
    mesh = co.Mesh([0, 0.1, 0.35, 0.5, 0.8, 1.0], 3)
    rng = np.random.default_rng(1)
    s = mesh.nodes
    Z = np.stack([0.5 * np.cos(2 * np.pi * s), -0.4 * np.sin(2 * np.pi * s + 0.3)], axis=1)
    Z += 0.05 * rng.normal(size=Z.shape)
    u = co.pack(co.Profile(mesh, Z), 7.3, 11.7)       # tau / T = 1.6: wraps over a period
    ref = co.Profile(mesh, np.roll(Z, 2, axis=0))
    _, J = bvp.evaluate(mesh, u, ref)
    Jfd = _fd_jacobian(bvp, mesh, u, ref)
    assert J.shape == Jfd.shape
    assert np.max(np.abs(J.toarray() - Jfd)) < 1e-6 * np.max(np.abs(Jfd))


def test_a_delay_only_parameter_reads_the_base_system_with_the_delay_moved(swing, make_study):
    """tau of the swing study is the one delay and enters nowhere else: residual and Jacobian
    at tau = 11.7 from the base system (compiled at tau = 20) with the delay moved are those
    of the system compiled at 11.7, bit for bit; a parameter in the rhs, a delay that is a
    constant depending on the parameter, or a second delay do not qualify."""
    bvp = co.PeriodicBVP(compile_system(swing.system), "tau")
    assert bvp.delay_only
    mesh = co.Mesh([0, 0.1, 0.35, 0.5, 0.8, 1.0], 3)
    s = mesh.nodes
    Z = np.stack([0.5 * np.cos(2 * np.pi * s), -0.4 * np.sin(2 * np.pi * s + 0.3)], axis=1)
    u = co.pack(co.Profile(mesh, Z), 7.3, 11.7)
    ref = co.Profile(mesh, np.roll(Z, 2, axis=0))
    R1, J1 = bvp.evaluate(mesh, u, ref)
    bvp.delay_only = False
    R2, J2 = bvp.evaluate(mesh, u, ref)
    assert np.array_equal(R1, R2) and (J1 != J2).nnz == 0
    assert not co.PeriodicBVP(compile_system(swing.system), "a").delay_only
    st = make_study(["x"], {"b": 0.7, "c": 1.5}, {"x": "-x(t - d)"}, constants={"d": "b*c"})
    assert not co.PeriodicBVP(compile_system(st.system), "b").delay_only
    st = make_study(["x"], {"b": 0.7}, {"x": "-x(t - b) + 0.1*x(t - 2)"})
    assert not co.PeriodicBVP(compile_system(st.system), "b").delay_only
    st = make_study(["x"], {"b": 0.7}, {"x": "-b*x(t - b)"})
    assert not co.PeriodicBVP(compile_system(st.system), "b").delay_only


def test_jacobian_matches_finite_differences_coefficient_parameter(make_study):
    """Two delays, the parameter a coefficient that also sets one delay through a constant."""
    st = make_study(["x", "y"], {"b": 0.7, "c": 1.5},
                    {"x": "-b*x(t - c) + y*sin(x)", "y": "x - y**3 + 0.2*y(t - d)"},
                    constants={"d": "b*c"})
    bvp = co.PeriodicBVP(compile_system(st.system), "b")
    mesh = co.Mesh.uniform(5, 4)
    rng = np.random.default_rng(2)
    Z = rng.normal(size=(mesh.size, 2)) * 0.5
    u = co.pack(co.Profile(mesh, Z), 2.9, 0.7)
    ref = co.Profile(mesh, rng.normal(size=(mesh.size, 2)))
    _, J = bvp.evaluate(mesh, u, ref)
    Jfd = _fd_jacobian(bvp, mesh, u, ref)
    assert np.max(np.abs(J.toarray() - Jfd)) < 1e-6 * np.max(np.abs(Jfd))


# ----------------------------------------------------------------------------------------------
# the closed-form orbit


@pytest.mark.parametrize("L, m", [(40, 4), (20, 6)])
def test_closed_form_orbit_period_and_profile(closed_bvp, L, m):
    """A cos(2 pi s), T = 2 pi: A fixed by the extra condition z(0) = A, sigma the unfolding
    parameter that makes the square system regular; Newton from a perturbed start converges
    quadratically."""
    mesh = co.Mesh.uniform(L, m)
    ref = cos_profile(mesh)
    u0 = co.pack(cos_profile(mesh, 1.03 * A, 0.1, 0.02), 2 * np.pi * 1.02, 0.02)
    r = co.newton(closed_bvp, mesh, u0, ref, [fixed_value(mesh, 1, 0, A, 0.0)])
    assert r.ok, r.reason
    assert r.residual < 1e-10
    h = r.history
    assert h[-1] < 1e-12 and h[-2] < 1e-6 and h[-2] < 10 * h[-3] ** 2   # quadratic
    prof, T, sigma = co.unpack(mesh, r.u, 1)
    s = np.linspace(0, 1, 4001)
    assert abs(T - 2 * np.pi) < 1e-8
    assert np.max(np.abs(prof(s)[:, 0] - A * np.cos(2 * np.pi * s))) < 1e-8
    assert abs(sigma) < 1e-8


def test_the_plain_bvp_is_singular_in_the_amplitude_direction(closed_bvp):
    """At the closed-form orbit with sigma held fixed the Jacobian of [collocation; phase;
    sigma = 0] is singular (the orbit is isolated but not hyperbolic: a second multiplier 1);
    with the amplitude condition and sigma free it is well conditioned."""
    mesh = co.Mesh.uniform(12, 4)
    u = co.pack(cos_profile(mesh), 2 * np.pi, 0.0)
    ref = cos_profile(mesh)
    _, J = closed_bvp.evaluate(mesh, u, ref)
    J = J.toarray()
    plain = np.vstack([J, co.fixed_parameter(u.size, 0.0)[0]])
    fixed = np.vstack([J, fixed_value(mesh, 1, 0, A, 0.0)[0]])
    sv_plain = np.linalg.svd(plain, compute_uv=False)
    sv_fixed = np.linalg.svd(fixed, compute_uv=False)
    assert sv_plain[-1] < 1e-6 * sv_plain[0]                        # discretisation level
    assert sv_fixed[-1] > 1e-3 * sv_fixed[0]
    # Newton on the plain problem: linear convergence at best, never quadratic
    u0 = co.pack(cos_profile(mesh, 1.02 * A, 0.05), 2 * np.pi * 1.01, 0.0)
    r = co.newton(closed_bvp, mesh, u0, ref, [co.fixed_parameter(u.size, 0.0)], maxit=8)
    h = r.history
    assert not (r.ok and len(h) <= 6)
    assert min(h[k + 1] / h[k] for k in range(2, len(h) - 1)) > 0.05


def test_least_squares_with_an_extra_condition(closed_bvp):
    """sigma fixed and the amplitude condition: one equation too many, solved by Gauss-Newton;
    from near the orbit it converges, from far it stalls at a least-squares minimum and says
    so instead of reporting success."""
    mesh = co.Mesh.uniform(20, 4)
    ref = cos_profile(mesh)
    conds = lambda size: [co.fixed_parameter(size, 0.0), fixed_value(mesh, 1, 0, A, 0.0)]
    near = co.pack(cos_profile(mesh, 1.01 * A, 0.01), 2 * np.pi * 1.01, 0.0)
    r = co.newton(closed_bvp, mesh, near, ref, conds(near.size))
    assert r.ok and abs(r.u[-2] - 2 * np.pi) < 1e-9
    far = co.pack(cos_profile(mesh, 1.1 * A, 0.2, 0.05), 2 * np.pi * 1.05, 0.0)
    r = co.newton(closed_bvp, mesh, far, ref, conds(far.size), maxit=30)
    assert not r.ok and "stalled" in r.reason and r.residual > 1e-3


def test_newton_reports_why_it_failed(closed_bvp):
    mesh = co.Mesh.uniform(10, 3)
    ref = cos_profile(mesh)
    u0 = co.pack(cos_profile(mesh), -1.0, 0.0)
    r = co.newton(closed_bvp, mesh, u0, ref, [fixed_value(mesh, 1, 0, A, 0.0)])
    assert not r.ok and "period must be positive" in r.reason
    u0 = co.pack(cos_profile(mesh, 1.2 * A, 0.3), 2 * np.pi, 0.0)
    r = co.newton(closed_bvp, mesh, u0, ref, [fixed_value(mesh, 1, 0, A, 0.0)], maxit=2)
    assert not r.ok and "no convergence in 2 iterations" in r.reason
    with pytest.raises(co.CollocationError):
        co.newton(closed_bvp, mesh, u0, ref, [])
