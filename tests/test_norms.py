"""Tests of the roa_cli.norms package against exact values and independent brute-force computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, optimize

from roa_cli.dde.initial import HistoryTable, constant_table
from roa_cli.errors import StudyError
from roa_cli.norms import NORMS, M2Norm, PCNorm, QuotientNorm, make_norm
from roa_cli.norms import compiled as norms_compiled
from roa_cli.norms import cubic, functions, sliding, tables
from roa_cli.norms.cubic import cubic_norm_max, cubic_norm_sq_integral, hermite_coefficients
from roa_cli.norms.window import InitialWindow, window_geometry
from roa_cli.study.schema import NormSpec

TAU = 20.0
OMEGA = 4 * math.pi / TAU          # the paper's cos/sin families (fig:ROA_pixel)
STATES = ("x1", "x2")


def quotient(outer=2.0, tau=TAU):
    return make_norm(NormSpec("quotient", ("x2",), outer=outer), STATES, tau)


def family(P, comp2, comp1=None):
    """phi(theta) = [p1 * comp1(theta), p2 * comp2(theta)] for parameter rows P (B, 2);
    theta (J,) or (B, J), as Norm.of_function expects."""
    P = np.asarray(P, dtype=float)

    def phi(theta):
        T = np.asarray(theta, dtype=float)
        T = np.broadcast_to(T if T.ndim == 2 else T[None, :], (P.shape[0], T.shape[-1]))
        c1 = np.ones_like(T) if comp1 is None else comp1(T)
        return np.stack((P[:, :1] * c1, P[:, 1:2] * comp2(T)), axis=-1)

    return phi


@pytest.fixture
def P():
    rng = np.random.default_rng(1)
    return np.concatenate((rng.normal(size=(40, 2)) * 2.0, [[0.0, 0.0], [0.0, -1.5], [2.0, 0.0]]))


# ---------------------------------------------------------------------------------------------
# construction


def test_registry_and_parts():
    assert set(NORMS) == {"pc", "quotient", "m2"}
    q = quotient()
    assert isinstance(q, QuotientNorm)
    assert list(q.history_idx) == [1] and list(q.point_idx) == [0]
    pc = make_norm(NormSpec("pc", STATES), STATES, TAU)
    assert isinstance(pc, PCNorm) and list(pc.history_idx) == [0, 1] and pc.point_idx.size == 0
    m2 = make_norm(NormSpec("m2", STATES), STATES, TAU)
    assert isinstance(m2, M2Norm) and m2.outer == 1.0 and list(m2.point_idx) == [0, 1]


@pytest.mark.parametrize("spec, key", [
    (NormSpec("qoutient", ("x2",)), "norm.space"),
    (NormSpec("quotient", ("x2",), outer=3.0), "norm.outer"),
    (NormSpec("quotient", ("x3",)), "norm.history[0]"),
])
def test_make_norm_refuses(spec, key):
    with pytest.raises(StudyError) as err:
        make_norm(spec, STATES, TAU)
    assert err.value.key == key
    if key == "norm.space":
        assert "quotient" in str(err.value)


def test_window_geometry():
    assert window_geometry(20.0, 0.05) == (400, 0.0, 400)
    L, frac, K = window_geometry(1.03, 0.1)
    assert (L, K) == (10, 11) and frac == pytest.approx(0.3)
    assert window_geometry(0.0, 0.1) == (0, 0.0, 0)
    L, frac, K = window_geometry(0.04, 0.1)
    assert (L, K) == (0, 1) and frac == pytest.approx(0.4)


# ---------------------------------------------------------------------------------------------
# of_function


@pytest.mark.parametrize("name", ["constant", "jump", "cos", "sin", "sin_shifted"])
@pytest.mark.parametrize("outer", [1.0, 2.0, math.inf])
def test_paper_families_q_norm_is_parameter_norm(P, name, outer):
    """eq:QNorm_EuclideanNorm: ||phi(.; p)||_Q = ||p|| for the families of ex:swingEq."""
    comps = {
        "constant": lambda T: np.ones_like(T),
        "jump": lambda T: np.where(T == 0.0, 1.0, 0.0),           # eq:Initial_stepFunctions
        "cos": lambda T: np.cos(OMEGA * T),
        "sin": lambda T: np.sin(OMEGA * T),
        "sin_shifted": lambda T: np.sin(OMEGA * T + 0.3),      # maxima off every grid point
    }
    r = quotient(outer).of_function(family(P, comps[name]), np.array([0.0]), P.shape[0])
    expect = np.linalg.norm(P, ord=outer, axis=1)
    np.testing.assert_allclose(r, expect, rtol=1e-12, atol=1e-14)


def test_jump_family_uses_phi_at_zero():
    P = np.array([[0.0, 1.0], [0.5, -2.0]])
    phi = family(P, lambda T: np.where(T == 0.0, 1.0, 0.0))
    np.testing.assert_allclose(quotient().of_function(phi, np.array([0.0]), 2),
                               np.hypot(P[:, 0], P[:, 1]), rtol=1e-15)
    # the history of x2 is 0 before theta = 0, but its point value counts in pc as well
    pc = make_norm(NormSpec("pc", STATES), STATES, TAU)
    np.testing.assert_allclose(pc.of_function(phi, np.array([0.0]), 2),
                               np.hypot(P[:, 0], P[:, 1]), rtol=1e-15)
    # in M^2 the jump has measure zero: ||phi(0)||_2 + sqrt(p1^2 tau)
    m2 = make_norm(NormSpec("m2", STATES), STATES, TAU)
    np.testing.assert_allclose(m2.of_function(phi, np.array([0.0]), 2),
                               np.hypot(P[:, 0], P[:, 1]) + np.abs(P[:, 0]) * math.sqrt(TAU),
                               rtol=1e-13)


@pytest.mark.parametrize("c", [-7.123456789, -0.0011, -19.9973])
def test_sup_between_grid_points(c):
    """A narrow peak (width 1e-2, grid spacing 5e-3) whose top lies between grid points."""
    A = np.array([[1.0], [2.5], [-0.7]])
    w = 1e-2

    def phi(theta):
        T = np.asarray(theta, dtype=float)
        T = T if T.ndim == 2 else T[None, :]
        bump = 1.0 / (1.0 + ((T - c) / w) ** 2)
        # two history components: the norm is |A| * bump
        return np.stack((A * 0.6 * bump, A * 0.8 * bump), axis=-1)

    pc = make_norm(NormSpec("pc", STATES), STATES, TAU)
    r = pc.of_function(phi, np.array([0.0]), 3)
    np.testing.assert_allclose(r, np.abs(A[:, 0]), rtol=1e-10)
    # the grid alone would be visibly off
    grid = np.linspace(-TAU, 0, 4097)
    assert np.max(np.linalg.norm(phi(grid), axis=-1)[0]) < 1 - 1e-3


def test_sup_of_one_sided_limit_at_a_jump():
    """phi(theta) = theta + 10 before -3, 0 from -3 on: the sup 7 is a limit, not attained."""
    P = np.array([[1.0], [-2.0]])

    def phi(theta):
        T = np.asarray(theta, dtype=float)
        T = T if T.ndim == 2 else T[None, :]
        return (P * np.where(T < -3.0, T + 10.0, 0.0))[..., None]

    def one_sided(theta, side):
        v = theta + 10.0 if side == "left" else np.zeros_like(theta)
        v = np.where(theta < -3.0, theta + 10.0, np.where(theta > -3.0, 0.0, v))
        return (P * v[None, :])[..., None]

    norm = make_norm(NormSpec("pc", ("x",)), ("x",), 5.0)
    expect = 7.0 * np.abs(P[:, 0])
    np.testing.assert_allclose(norm.of_function(phi, np.array([-3.0, 0.0]), 2, one_sided=one_sided),
                               expect, rtol=1e-15)
    np.testing.assert_allclose(norm.of_function(phi, np.array([-3.0, 0.0]), 2), expect,
                               rtol=1e-12)


def test_m2_of_cos_family(P):
    m2 = make_norm(NormSpec("m2", STATES), STATES, TAU)
    r = m2.of_function(family(P, lambda T: np.cos(OMEGA * T)), np.array([0.0]), P.shape[0])
    expect = (np.hypot(P[:, 0], P[:, 1])
              + np.sqrt(P[:, 0] ** 2 * TAU + P[:, 1] ** 2 * TAU / 2))
    np.testing.assert_allclose(r, expect, rtol=1e-12, atol=1e-300)


def test_m2_is_not_invariant_under_time_scaling():
    """The remark on time scale transformations: ||phi_hat||_M2[-1,0] differs from
    ||phi||_M2[-tau,0] by the factor sqrt(1/tau) on the integral."""
    p = np.array([[1.0, 0.5]])
    phi = family(p, lambda T: np.cos(OMEGA * T))
    full = make_norm(NormSpec("m2", STATES), STATES, TAU).of_function(phi, [0.0], 1)
    hat = family(p, lambda T: np.cos(OMEGA * TAU * T))
    scaled = make_norm(NormSpec("m2", STATES), STATES, 1.0).of_function(hat, [0.0], 1)
    point = math.hypot(1.0, 0.5)
    assert (scaled - point) == pytest.approx((full - point) / math.sqrt(TAU), rel=1e-12)


@pytest.mark.parametrize("space", ["pc", "quotient", "m2"])
def test_of_constant_matches_of_function(space):
    norm = make_norm(NormSpec(space, ("x2",)), STATES, 3.0)
    X = np.random.default_rng(2).normal(size=(7, 2))
    phi = family(X, lambda T: np.ones_like(T))
    np.testing.assert_allclose(norm.of_constant(X), norm.of_function(phi, [0.0], 7), rtol=1e-13)


# ---------------------------------------------------------------------------------------------
# Hermite cubics and tables


def test_cubic_norm_max_known_cubics():
    # p(u) = u (1 - u): y0 = y1 = 0, slopes h and -h (h = 1)
    a = hermite_coefficients(np.array([[0.0]]), np.array([[1.0]]), np.array([[0.0]]),
                             np.array([[-1.0]]), 1.0)
    assert cubic_norm_max(a, np.array([0.0]), np.array([1.0]))[0] == pytest.approx(0.25, abs=1e-16)
    assert cubic_norm_max(a, np.array([0.6]), np.array([1.0]))[0] == pytest.approx(0.24, abs=1e-16)
    assert cubic_norm_sq_integral(a, np.array([0.0]), np.array([1.0]))[0] == \
        pytest.approx(1 / 30, rel=1e-14)
    # two components (u(1-u), 2u(1-u)): sqrt(5)/4 at u = 1/2 (a quintic derivative)
    a2 = hermite_coefficients(np.array([[0.0, 0.0]]), np.array([[1.0, 2.0]]),
                              np.array([[0.0, 0.0]]), np.array([[-1.0, -2.0]]), 1.0)
    assert cubic_norm_max(a2, np.array([0.0]), np.array([1.0]))[0] == \
        pytest.approx(math.sqrt(5) / 4, rel=1e-14)


def _random_table(rng, B, J, n, jump_at=None):
    theta = np.sort(np.concatenate(([-3.0, 0.0], rng.uniform(-3.0, 0.0, J - 2))))
    if jump_at is not None:
        theta = np.sort(np.concatenate((theta, [theta[jump_at]])))
    values = rng.normal(size=(B, theta.size, n))
    slopes = rng.normal(size=(B, theta.size, n)) * 4.0
    return HistoryTable(theta, values, slopes, np.array([0.0]))


def _dense_reference(table, idx, kind, start=None):
    """Independent: per segment, bounded scalar maximisation from a dense start, or quad
    (over [start, 0], default the whole table)."""
    B = table.batch
    out = np.zeros(B)
    th = table.theta
    for b in range(B):
        rows = np.array([b])
        best, total = 0.0, 0.0
        for j in range(th.size - 1):
            a, c = th[j], th[j + 1]
            if start is not None:
                if c <= start:
                    continue
                a = max(a, start)
            if c == a:
                continue

            def g(s):
                # evaluate inside the segment (from the right of a, left of c)
                s = min(max(s, a), c)
                v = table.evaluate(np.array([s]), rows, from_left=(s == c))[0, idx]
                return float(np.sqrt(np.sum(v * v)))

            if kind == "sup":
                xs = np.linspace(a, c, 401)
                vals = [g(x) for x in xs]
                k = int(np.argmax(vals))
                lo, hi = xs[max(k - 1, 0)], xs[min(k + 1, 400)]
                res = optimize.minimize_scalar(lambda s: -g(s), bounds=(lo, hi), method="bounded",
                                               options={"xatol": 1e-13})
                best = max(best, max(vals), -res.fun)
            else:
                total += integrate.quad(lambda s: g(s) ** 2, a, c, epsabs=1e-14, epsrel=1e-13)[0]
        out[b] = best if kind == "sup" else total
    return out


@pytest.mark.parametrize("n, hist", [(1, (0,)), (3, (0, 2))])
def test_of_table_is_exact_for_the_interpolant(n, hist):
    rng = np.random.default_rng(3 + n)
    table = _random_table(rng, 3, 9, n, jump_at=4)
    states = tuple(f"x{i}" for i in range(n))
    pc = make_norm(NormSpec("quotient", tuple(states[i] for i in hist), outer=math.inf),
                   states, 3.0)
    ref = _dense_reference(table, list(hist), "sup")
    point = np.linalg.norm(table.values[:, -1, [i for i in range(n) if i not in hist]], axis=1)
    np.testing.assert_allclose(pc.of_table(table), np.maximum(ref, point), rtol=1e-11)
    m2 = make_norm(NormSpec("m2", states), states, 3.0)
    ref2 = _dense_reference(table, list(range(n)), "l2")
    np.testing.assert_allclose(m2.of_table(table),
                               np.linalg.norm(table.values[:, -1], axis=1) + np.sqrt(ref2),
                               rtol=1e-11)


def _family_table(P, f, df, tau=TAU, J=2001, jump_at_zero=False):
    theta = np.linspace(-tau, 0.0, J)
    values = np.stack((np.broadcast_to(P[:, :1], (P.shape[0], J)), P[:, 1:2] * f(theta)), -1)
    slopes = np.stack((np.zeros((P.shape[0], J)), P[:, 1:2] * df(theta)), -1)
    if jump_at_zero:
        theta = np.concatenate((theta, [0.0]))
        values = np.concatenate((values, values[:, -1:]), axis=1)
        slopes = np.concatenate((slopes, slopes[:, -1:]), axis=1)
    return HistoryTable(theta, values, slopes, np.array([0.0]))


def test_of_table_paper_families(P):
    q = quotient()
    cos_t = _family_table(P, lambda t: np.cos(OMEGA * t), lambda t: -OMEGA * np.sin(OMEGA * t))
    np.testing.assert_allclose(q.of_table(cos_t), np.hypot(P[:, 0], P[:, 1]), rtol=1e-12)
    sin_t = _family_table(P, lambda t: np.sin(OMEGA * t + 0.3),
                          lambda t: OMEGA * np.cos(OMEGA * t + 0.3))
    # the interpolant of sin is within ~1e-11 of sin: its sup is |p2|
    np.testing.assert_allclose(q.of_table(sin_t), np.hypot(P[:, 0], P[:, 1]), rtol=1e-10)
    # the jump family: x2 is 0 up to the repeated node 0 (left value), p2 at 0 (right value)
    jump = _family_table(P, lambda t: np.zeros_like(t), lambda t: np.zeros_like(t),
                         jump_at_zero=True)
    jump.values[:, -1, 1] = P[:, 1]
    np.testing.assert_allclose(q.of_table(jump), np.hypot(P[:, 0], P[:, 1]), rtol=1e-15)
    np.testing.assert_allclose(q.of_table(constant_table(P, TAU)), np.hypot(P[:, 0], P[:, 1]),
                               rtol=1e-15)


def test_of_table_cuts_a_longer_table():
    rng = np.random.default_rng(5)
    table = _random_table(rng, 2, 12, 1)             # on [-3, 0]
    norm = make_norm(NormSpec("pc", ("x",)), ("x",), 1.5)
    np.testing.assert_allclose(norm.of_table(table), _dense_reference(table, [0], "sup", -1.5),
                               rtol=1e-11)
    m2 = make_norm(NormSpec("m2", ("x",)), ("x",), 1.5)
    np.testing.assert_allclose(m2.of_table(table), np.abs(table.values[:, -1, 0])
                               + np.sqrt(_dense_reference(table, [0], "l2", -1.5)), rtol=1e-11)


# ---------------------------------------------------------------------------------------------
# sliding windows


def _brute_sliding(norm, samples, dt, x0):
    """O(N^2) reference for a constant initial function x0 (B, n)."""
    tau = norm.tau_max
    B, N, n = samples.shape
    t = np.arange(N) * dt
    hv = norm.history_values(samples)
    pv = norm.point_values(samples)
    h0 = norm.history_values(x0)
    out = np.zeros((B, N))
    for k in range(N):
        a = t[k] - tau
        inside = (np.arange(N) >= k - tau / dt - 1e-9) & (np.arange(N) <= k)
        if norm.history_kind == "sup":
            hist = np.max(hv[:, inside], axis=1)
            if a < -1e-9 * dt:
                hist = np.maximum(hist, h0)
        else:
            g = hv ** 2
            if a < 0:
                total = h0 ** 2 * (-a) + np.trapezoid(g[:, : k + 1], t[: k + 1], axis=1)
            else:
                j = np.flatnonzero(inside)
                tt, gg = t[j], g[:, j]
                if tt[0] > a + 1e-12:
                    ga = np.array([np.interp(a, t, g[b]) for b in range(B)])
                    tt = np.concatenate(([a], tt))
                    gg = np.concatenate((ga[:, None], gg), axis=1)
                total = np.trapezoid(gg, tt, axis=1)
            hist = np.sqrt(total)
        out[:, k] = norm.combine(hist, pv[:, k])
    return out


NORM_CASES = [("pc", 2.0), ("quotient", 1.0), ("quotient", 2.0), ("quotient", math.inf),
              ("m2", 2.0)]


@pytest.mark.parametrize("space, outer", NORM_CASES)
@pytest.mark.parametrize("tau, dt", [(1.0, 0.1), (1.03, 0.1), (0.04, 0.1), (0.0, 0.1)])
def test_sliding_equals_brute_force(space, outer, tau, dt):
    rng = np.random.default_rng(7)
    B, N = 4, 47
    states = ("a", "b", "c")
    norm = make_norm(NormSpec(space, ("a", "c"), outer=outer), states, tau)
    x0 = rng.normal(size=(B, 3))
    samples = rng.normal(size=(B, N, 3))
    samples[:, 0] = x0                          # x(0) = phi(0)
    initial = norm.initial_window(constant_table(x0, tau), dt) if tau > 0 else \
        InitialWindow(dt, 0.0, B, np.zeros((B, 0)), np.zeros((B, 0)))
    r = norm.sliding(initial, samples)
    np.testing.assert_allclose(r, _brute_sliding(norm, samples, dt, x0), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("space, outer", NORM_CASES)
@pytest.mark.parametrize("tau", [1.0, 1.03])
def test_sliding_chunked_equals_whole(space, outer, tau):
    rng = np.random.default_rng(11)
    B, N, dt = 3, 120, 0.1
    norm = make_norm(NormSpec(space, ("a",), outer=outer), ("a", "b"), tau)
    table = _random_table(rng, B, 7, 2)
    samples = rng.normal(size=(B, N, 2)) * np.exp(-np.arange(N) / 30.0)[None, :, None]
    samples[:, 0] = table.initial_state()
    initial = norm.initial_window(table, dt)
    whole = norm.sliding(initial, samples)
    state = norm.sliding_state(initial)
    parts, pos = [], 0
    for m in [1, 1, 3, 17, 0, 25, 2, 40, 1, 100]:
        parts.append(state.push(samples[:, pos:pos + m]))
        pos += m
        if pos >= N:
            break
    np.testing.assert_allclose(np.concatenate(parts, axis=1), whole, rtol=1e-13, atol=1e-15)
    # keeping some rows mid-stream gives those rows' values
    state = norm.sliding_state(initial)
    first = state.push(samples[:, :33])
    kept = state.rows(np.array([2, 0]))
    rest = kept.push(samples[[2, 0], 33:])
    np.testing.assert_allclose(np.concatenate((first[[2, 0]], rest), axis=1), whole[[2, 0]],
                               rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("dt", [0.05, 0.07])
def test_initial_part_exact_on_sin_and_cos(dt):
    """The window's initial share: sup over [s, 0] and int over [s, 0] of the paper's
    families, against closed forms (the tables are fine enough for 1e-10)."""
    P = np.array([[0.3, 1.0], [-1.0, -2.0]])
    q = quotient()
    m2 = make_norm(NormSpec("m2", STATES), STATES, TAU)
    L, frac, K = window_geometry(TAU, dt)
    s = np.arange(K) * dt - TAU
    sin_t = _family_table(P, lambda t: np.sin(OMEGA * t), lambda t: OMEGA * np.cos(OMEGA * t))
    cos_t = _family_table(P, lambda t: np.cos(OMEGA * t), lambda t: -OMEGA * np.sin(OMEGA * t))
    S = np.where(OMEGA * np.abs(s) >= math.pi / 2, 1.0, np.abs(np.sin(OMEGA * s)))
    win = q.initial_window(sin_t, dt)
    np.testing.assert_allclose(win.sup, np.abs(P[:, 1:2]) * S[None, :], rtol=1e-10, atol=1e-12)
    win = q.initial_window(cos_t, dt)
    np.testing.assert_allclose(win.sup, np.abs(P[:, 1:2]) * np.ones(K), rtol=1e-12)
    w2 = 2 * OMEGA
    I_sin = -s / 2 + np.sin(w2 * s) / (2 * w2)
    I_cos = -s / 2 - np.sin(w2 * s) / (2 * w2)
    for table, I in ((sin_t, I_sin), (cos_t, I_cos)):
        win = m2.initial_window(table, dt)
        expect = P[:, :1] ** 2 * (-s)[None, :] + P[:, 1:2] ** 2 * I[None, :]
        np.testing.assert_allclose(win.integral, expect, rtol=1e-10, atol=1e-12)
    # r(0) = ||x_0|| = ||phi||: the sliding value at t = 0 is the norm of the initial function
    x0 = sin_t.initial_state()
    r0 = q.sliding(q.initial_window(sin_t, dt), x0[:, None, :])[:, 0]
    np.testing.assert_allclose(r0, q.of_table(sin_t), rtol=1e-14)


def test_cubic_norm_max_constant_shortcut_is_the_general_path():
    """Constant cubics skip the root finding: mixed with others, in one or several
    components, with zeros of either sign, the numbers are the general path's bit for bit."""
    from roa_cli.norms.cubic import _cubic_norm_max_general

    rng = np.random.default_rng(11)
    for c in (1, 2, 3):
        a = rng.normal(size=(4, 40, c))
        const = rng.random(40) < 0.5
        a[1:, const] = 0.0
        a[1:, const & (rng.random(40) < 0.5)] = -0.0
        a[0, :2] = [[0.0] * c, [-0.0] * c]
        lo = rng.uniform(0, 0.5, 40)
        hi = rng.uniform(0.5, 1.0, 40)
        np.testing.assert_array_equal(cubic_norm_max(a, lo, hi),
                                      _cubic_norm_max_general(a, lo, hi))
        np.testing.assert_array_equal(cubic_norm_max(a[:, const], lo[const], hi[const]),
                                      _cubic_norm_max_general(a[:, const], lo[const],
                                                              hi[const]))


# ---------------------------------------------------------------------------------------------
# compiled helpers (numba) against the numpy paths, and the history-only evaluation


@pytest.fixture
def numpy_only(monkeypatch):
    """Switch the compiled loops of roa_cli.norms off (the numpy reference paths)."""
    def off():
        monkeypatch.setattr(norms_compiled, "COMPILED", False)
    return off


def _wavy_family(P, tau):
    """Smooth rows whose sup lies between grid points, with ties between equal peaks
    (|cos| peaks at several theta with the same value), a jump at -tau/3 and a kink."""
    def phi(theta):
        T = np.asarray(theta, dtype=float)
        T = np.broadcast_to(T if T.ndim == 2 else T[None, :], (P.shape[0], T.shape[-1]))
        x2 = (P[:, 1:2] * np.cos(2 * np.pi * 3.3 * T / tau + P[:, :1])
              + 0.2 * np.where(T < -tau / 3, 1.0, 0.0) - 0.1 * np.abs(T + tau / 2))
        x3 = P[:, :1] * np.exp(-((T + 0.37 * tau) / (0.05 * tau)) ** 2)
        return np.stack((P[:, :1] * np.ones_like(T), x2, x3), axis=-1)
    return phi


@pytest.mark.parametrize("space", ["quotient", "pc", "m2"])
def test_history_callable_gives_the_numbers_of_phi(space):
    """of_function with ``history`` (only the history components, as Family.norms passes)
    equals of_function from phi alone, bit for bit, with and without one-sided limits."""
    tau = 4.0
    states = ("a", "b", "c")
    norm = make_norm(NormSpec(space, ("b", "c")), states, tau)
    rng = np.random.default_rng(4)
    P = rng.normal(size=(13, 2))
    phi = _wavy_family(P, tau)
    idx = list(norm.history_idx)
    breaks = np.array([-tau / 3, -tau / 2, 0.0])
    eps = 1e-300

    def one_sided(th, side):
        return phi(np.asarray(th) + (-eps if side == "left" else eps))

    ref = norm.of_function(phi, breaks, P.shape[0], one_sided=one_sided)
    fast = norm.of_function(phi, breaks, P.shape[0], one_sided=one_sided,
                            history=lambda th, side: (phi(th) if side == "point"
                                                      else one_sided(th, side))[..., idx])
    np.testing.assert_array_equal(fast, ref)


@pytest.mark.parametrize("space", ["quotient", "pc"])
def test_compiled_grid_stage_is_the_numpy_one(monkeypatch, numpy_only, space):
    """The sup of functions with peaks between grid points, equal peaks (ties between
    candidates), NaN and inf values on the grid: the compiled grid stage selects what the
    numpy one does, and both meet closed forms."""
    rng = np.random.default_rng(9)
    vals = rng.uniform(0, 1, (7, 60))
    vals[1] = 0.5                                    # every point a local maximum (ties)
    vals[2, [5, 17, 33, 50]] = 2.0                   # equal peaks, more than the candidates
    vals[3, 10] = np.nan
    vals[4, 20] = np.inf
    vals[5, :] = np.nan
    first = np.zeros(60, bool)
    last = np.zeros(60, bool)
    first[[0, 25]] = True
    last[[24, 59]] = True
    coords = np.linspace(-1, 0, 60)
    fast = functions._grid_candidates(vals, first, last, coords, 4)
    numpy_only()
    ref = functions._grid_candidates(vals, first, last, coords, 4)
    np.testing.assert_array_equal(fast[0], ref[0])
    np.testing.assert_array_equal(fast[3], ref[3])
    for a, b in zip(fast[1:3], ref[1:3]):
        np.testing.assert_array_equal(np.where(ref[3], a, 0), np.where(ref[3], b, 0))
    np.testing.assert_array_equal(coords[[4, 16, 32, 49]], np.sort(fast[1][2]))  # ties: first
    # whole norms, compiled and numpy, against the exact sup of |p2 cos(w theta + p1)|
    monkeypatch.setattr(norms_compiled, "COMPILED", True)
    q = make_norm(NormSpec(space, ("x2",)), STATES, TAU)
    P = np.concatenate((rng.normal(size=(20, 2)), [[0.0, 0.0], [0.3, 0.0]]))
    phi = family(P, lambda T: np.cos(3.7 * T + 0.4))
    a = q.of_function(phi, np.array([0.0]), P.shape[0])
    numpy_only()
    b = q.of_function(phi, np.array([0.0]), P.shape[0])
    np.testing.assert_array_equal(a, b)
    if space == "quotient":
        np.testing.assert_allclose(a, np.hypot(P[:, 0], P[:, 1]), rtol=1e-15, atol=0)


def _window_tables(rng):
    """Tables with random cubic segments, constant segments, a jump inside and one at 0."""
    theta = np.sort(np.concatenate(([-3.0, 0.0], rng.uniform(-3.0, 0.0, 14))))
    theta = np.sort(np.concatenate((theta, [theta[6], 0.0])))
    B = 5
    values = rng.normal(size=(B, theta.size, 3))
    slopes = rng.normal(size=(B, theta.size, 3)) * 4.0
    values[0, 2:5] = values[0, 2]                       # constant segments
    slopes[0, 2:5] = 0.0
    slopes[1, 3] = -0.0
    return HistoryTable(theta, values, slopes, np.array([theta[6], 0.0]))


@pytest.mark.parametrize("hist", [("x1",), ("x0", "x2")])
@pytest.mark.parametrize("dt", [0.1, 0.07])
def test_compiled_initial_window_is_the_numpy_one(numpy_only, hist, dt):
    """initial_window and of_table of sup norms: the compiled pass (one history state) and
    the numpy path (critical points computed once per segment and reused for the windows'
    partial segments) give the numbers of the reference formula bit for bit, and the exact
    sup of the interpolant over [s_k, 0]."""
    rng = np.random.default_rng(21)
    table = _window_tables(rng)
    states = ("x0", "x1", "x2")
    q = make_norm(NormSpec("quotient", hist, outer=2.0), states, 3.0)
    fast = q.initial_window(table, dt).sup
    fast_t = q.of_table(table)
    numpy_only()
    ref = q.initial_window(table, dt).sup
    np.testing.assert_array_equal(fast, ref)
    np.testing.assert_array_equal(fast_t, q.of_table(table))
    # the reference formula: every window start's cubic solved on its own
    L, frac, K = window_geometry(3.0, dt)
    s = np.minimum(np.arange(K) * dt - 3.0, 0.0)
    th = table.theta
    j = np.clip(np.searchsorted(th, s, side="right") - 1, 0, th.size - 2)
    h = th[j + 1] - th[j]
    u = np.clip(np.where(h > 0, (s - th[j]) / np.where(h > 0, h, 1.0), 0.0), 0.0, 1.0)
    a = tables.segments(q, table)[:, :, j]
    B, c = table.batch, a.shape[-1]
    part = cubic.cubic_norm_max(a.reshape(4, B * K, c), np.broadcast_to(u, (B, K)).reshape(-1),
                                np.ones(B * K)).reshape(B, K)
    seg = tables.segment_sup(q, table)
    suffix = np.concatenate((np.maximum.accumulate(seg[:, ::-1], axis=1)[:, ::-1],
                             np.zeros((B, 1))), axis=1)
    np.testing.assert_array_equal(ref, np.fmax(part, suffix[:, j + 1]))
    if dt != 0.1:
        return
    idx = [states.index(x) for x in hist]
    jumps = np.flatnonzero(np.diff(th) == 0)           # the right values at the jumps count
    for k in (K // 3,):
        right = [np.linalg.norm(table.values[:, jj + 1, idx], axis=1) for jj in jumps
                 if th[jj] >= s[k]]
        ref_k = np.maximum(_dense_reference(table, idx, "sup", s[k]), np.max(right, axis=0))
        np.testing.assert_allclose(fast[:, k], ref_k, rtol=1e-11)


@pytest.mark.parametrize("fast_hypot", [True, False])
@pytest.mark.parametrize("outer", [1.0, 2.0, math.inf])
@pytest.mark.parametrize("history", [(1,), (0, 2), (0, 1, 2), ()])
def test_compiled_sup_push_is_the_numpy_one(monkeypatch, outer, history, fast_hypot):
    """SlidingState.push of sup norms (PC and quotient; one, several or no history states;
    every outer p): the parallel compiled pass and the numpy path give the same r bit for bit
    (uneven chunks, rows dropped, NaN, inf and huge values), with the vectorised hypot (where
    its check passes here) and with libm's."""
    from roa_cli.expr import hypot

    if not fast_hypot:
        monkeypatch.setattr(hypot, "_VERDICT", [False])

    rng = np.random.default_rng(8)
    B, n, dt, tau = 7, 3, 0.05, 1.03
    point = [i for i in range(n) if i not in history]
    norm = QuotientNorm(("a", "b", "c"), tau, history, point, outer)
    table = constant_table(rng.normal(size=(B, n)), tau)
    samples = rng.normal(size=(B, 130, n)) * np.exp(rng.normal(size=(B, 130, 1)))
    samples[1, 7, 0] = np.nan
    samples[2, 40, 1] = np.inf
    samples[3, 41:, 2] = 1e300

    def run():
        st = norm.sliding_state(norm.initial_window(table, dt))
        rows, outs = np.arange(B), []
        for j, (a, b) in enumerate(zip([0, 3, 4, 25, 70, 71, 129], [3, 4, 25, 70, 71, 129, 130])):
            if j == 3:
                rows = rows[[0, 1, 3, 5, 6]]
                st = st.rows(np.array([0, 1, 3, 5, 6]))
            with np.errstate(all="ignore"):
                outs.append(st.push(samples[rows, a:b]))
        return outs

    assert sliding._compiled_sup() is not None
    fused = run()
    monkeypatch.setattr(norms_compiled, "COMPILED", False)
    assert sliding._compiled_sup() is None and sliding._compiled_max() is None
    ref = run()
    for a, b in zip(fused, ref):
        np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------------------------------
# the compiled sliding-window max (sliding.trailing_max_loop) against the numpy reference


def _numpy_window(monkeypatch):
    """Make roa_cli.norms.sliding use its numpy _TrailingWindow (the reference semantics)."""
    monkeypatch.setattr(sliding, "_COMPILED_MAX", [None])


def test_compiled_window_max_is_the_numpy_one(monkeypatch):
    """Random chunk lengths (shorter and longer than the window), NaN and inf values, rows
    dropped between pushes: the compiled push gives the numpy push's numbers bit for bit."""
    rng = np.random.default_rng(3)
    B, w = 9, 7
    vals = rng.uniform(0, 2, size=(B, 120))
    vals[2, 5] = np.nan
    vals[4, 30:33] = np.nan
    vals[5, 50] = np.inf
    cuts = [0, 1, 4, 11, 12, 30, 31, 60, 77, 120]
    drops = {4: np.array([0, 1, 2, 4, 5, 6, 8]), 6: np.array([0, 2, 3, 4, 6])}

    def run():
        win = sliding._TrailingWindow(B, w, "max")
        rows = np.arange(B)
        outs = []
        for j, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
            if j in drops:
                win = win.rows(drops[j])
                rows = rows[drops[j]]
            outs.append(win.push(vals[rows, a:b]))
        return outs

    assert sliding._compiled_max() is not None
    fast = run()
    _numpy_window(monkeypatch)
    ref = run()
    for a, b in zip(ref, fast):
        np.testing.assert_array_equal(a, b)
    # and the numpy window is the definition: the max of the last w values
    full = sliding._TrailingWindow(1, w, "max").push(vals[:1])
    brute = [np.max(vals[0, max(0, k - w + 1):k + 1]) for k in range(120)]
    np.testing.assert_array_equal(full[0], brute)


def test_compiled_window_max_without_nan_keeps_numpys_ties(monkeypatch):
    """Rows with no NaN take the compiled window's short path (plain max): with many ties,
    zeros and inf, the numpy push's bits (the values are norms: never -0, whose ties numpy's
    own SIMD and scalar loops resolve differently); a NaN that
    arrives in a later chunk (then held in the current block) switches a row to the NaN rules
    with the same results."""
    rng = np.random.default_rng(11)
    B, w = 6, 5
    vals = rng.integers(0, 3, size=(B, 90)).astype(float)
    vals[1, ::7] = 0.0
    vals[2, 40] = np.inf
    vals[3, 33] = np.nan                   # in the chunk 30..34, inside a block
    cuts = [0, 2, 3, 9, 17, 30, 34, 35, 61, 90]

    def run():
        win = sliding._TrailingWindow(B, w, "max")
        return [win.push(vals[:, a:b]) for a, b in zip(cuts[:-1], cuts[1:])]

    fast = run()
    _numpy_window(monkeypatch)
    ref = run()
    for a, b in zip(ref, fast):
        np.testing.assert_array_equal(a.view(np.int64), b.view(np.int64))


@pytest.mark.parametrize("depth", [1, 2, 3, 4, 7])
def test_speculative_golden_section_is_one_call_per_iteration(monkeypatch, depth):
    """Evaluating the next iterations' points on every branch in one call: the same result
    bit for bit as the numpy loop with one call per iteration (the definition; _golden_max
    with COMPILED off), for smooth peaks off the grid, flat rows, zero-width and wide
    brackets and the iteration limit."""
    def one_call_per_iteration(fun, lo, hi, scale):
        calls = []

        def counted(th):
            calls.append(np.size(th))
            return fun(th)

        with monkeypatch.context() as m:
            m.setattr(norms_compiled, "COMPILED", False)
            out = functions._golden_max(counted, lo, hi, scale)
        assert len(calls) <= functions._GOLDEN_ITERS + 2
        assert all(size == lo.size for size in calls)   # one point per bracket and call
        return out

    rng = np.random.default_rng(12)
    B, C = 9, 4
    centre = rng.uniform(-1, 1, (B, 1))
    width = rng.uniform(0.01, 0.5, (B, 1))

    def f(th):
        th = np.asarray(th)
        return np.abs(np.cos(3.1 * th + centre) * np.exp(-((th - centre) / width) ** 2)) \
            + 0.0 * th

    lo = rng.uniform(-1, 0, (B, C))
    hi = lo + rng.uniform(0, 0.3, (B, C))
    hi[0] = lo[0]                                          # zero-width brackets
    hi[1, :2] = lo[1, :2] + 1.5                            # wide ones
    flat = lambda th: np.ones_like(th)                     # noqa: E731 - every value ties
    assert norms_compiled.compile_loop(functions._golden_points_loop) is not None   # the speculative path runs
    for fun in (f, flat):
        for scale in (1.0, 20.0, 1e-6):
            np.testing.assert_array_equal(functions._golden_max(fun, lo, hi, scale, depth),
                                          one_call_per_iteration(fun, lo, hi, scale))
