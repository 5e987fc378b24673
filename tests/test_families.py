"""Tests of roa_cli.families: expression families, their breaks, one-sided values, tables and
exact norms."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from roa_cli.errors import ExpressionError
from roa_cli.expr.parse import Scope, parse_expression
from roa_cli.families import ExprFamily, make_family
from roa_cli.norms import make_norm
from roa_cli.study.schema import FamilySpec, NormSpec

TAU = 20.0
SWING = SimpleNamespace(states=("x1", "x2"), tau_max=TAU,
                        values={"a": 0.05, "at": 0.125, "w": 0.5, "tau": TAU})


def family(system, params, name="f", **phi) -> ExprFamily:
    scope = Scope(states=system.states, values=tuple(system.values),
                  variables=("theta",) + tuple(params), allow_states=False)
    texts = tuple(str(phi.get(s, "0")) for s in system.states)
    trees = tuple(parse_expression(t, scope) for t in texts)
    return make_family(FamilySpec(name, tuple(params), trees, texts), system)


PAPER = {                                               # ex:swingEq, (ii)
    "constant": "p2",
    "jump": "p2 * at0(theta)",                          # eq:Initial_stepFunctions
    "cos": "p2 * cos(4*pi/tau * theta)",
    "sin": "p2 * sin(4*pi/tau * theta)",
}


@pytest.fixture(scope="module")
def P():
    rng = np.random.default_rng(0)
    return np.concatenate((rng.normal(size=(30, 2)) * 1.5, [[0.0, 0.0], [0.45, 0.78]]))


@pytest.mark.parametrize("name", list(PAPER))
def test_paper_families_q_norm(P, name):
    """eq:QNorm_EuclideanNorm: ||phi(.; [p1, p2])||_Q = ||[p1, p2]||_2 (eq:QNorm_PC)."""
    fam = family(SWING, ("p1", "p2"), x1="p1", x2=PAPER[name])
    q = make_norm(NormSpec("quotient", ("x2",)), SWING.states, TAU)
    np.testing.assert_allclose(fam.norms(P, q), np.hypot(P[:, 0], P[:, 1]), rtol=1e-12,
                               atol=1e-300)
    # the table the integrator receives has the same norm, exactly for its interpolant
    np.testing.assert_allclose(q.of_table(fam.table(P)), np.hypot(P[:, 0], P[:, 1]),
                               rtol=1e-10, atol=1e-300)


def test_jump_family_values_and_table(P):
    fam = family(SWING, ("p1", "p2"), x1="p1", x2=PAPER["jump"])
    np.testing.assert_array_equal(fam.breaks(P), [0.0])
    th = np.array([-TAU, -3.0, 0.0])
    np.testing.assert_array_equal(fam.phi(th, P)[:, :, 1], np.outer(P[:, 1], [0, 0, 1]))
    np.testing.assert_array_equal(fam.phi(th, P, "left")[:, :, 1], 0.0 * P[:, 1:2] * th)
    np.testing.assert_array_equal(fam.phi(th, P, "right")[:, :, 1], np.outer(P[:, 1], [0, 0, 1]))
    table = fam.table(P)
    assert table.theta[-1] == table.theta[-2] == 0.0          # the jump: a repeated node
    np.testing.assert_array_equal(table.values[:, -2, 1], 0.0)  # left value first
    np.testing.assert_array_equal(table.initial_state(), P)     # phi(0) = [p1, p2]
    # on (-tau, 0) the delayed value of x2 is the left value 0
    s = np.full(P.shape[0], -1e-3)
    np.testing.assert_array_equal(table.evaluate(s)[:, 1], 0.0)
    np.testing.assert_array_equal(table.evaluate(np.zeros(P.shape[0]), from_left=True)[:, 1], 0.0)
    # M^2: the point value at 0 counts once, the history of x2 not at all
    m2 = make_norm(NormSpec("m2", SWING.states), SWING.states, TAU)
    np.testing.assert_allclose(fam.norms(P, m2),
                               np.hypot(P[:, 0], P[:, 1]) + np.abs(P[:, 0]) * math.sqrt(TAU),
                               rtol=1e-13)


def test_row_dependent_step_and_kink():
    """x = p * step(theta + 5 + p) + abs(theta + 3): a jump at -5 - p per row, a kink at -3."""
    sysm = SimpleNamespace(states=("x",), tau_max=10.0, values={})
    fam = family(sysm, ("p",), x="p*step(theta + 5 + p) + abs(theta + 3)")
    P = np.array([[0.5], [1.0], [-2.0], [7.0]])          # the last jump is outside [-10, 0]
    np.testing.assert_array_equal(fam.breaks(P), [-6.0, -5.5, -3.0, 0.0])
    th = np.array([-6.0, -5.5, -3.0])
    left = fam.phi(th, P, "left")[..., 0]
    right = fam.phi(th, P, "right")[..., 0]
    point = fam.phi(th, P)[..., 0]
    np.testing.assert_array_equal(left[0], [3.0, 2.5, 0.5])
    np.testing.assert_array_equal(right[0], [3.0, 3.0, 0.5])
    np.testing.assert_array_equal(point[0], right[0])        # step(0) = 1: right-continuous
    np.testing.assert_array_equal(left[2], [3.0, 2.5, 0.0])
    np.testing.assert_array_equal(right[2], [3.0, 2.5, -2.0])
    np.testing.assert_array_equal(left[3], right[3])
    # one-sided slopes at the kink (and the jump has derivative 0 on both sides)
    np.testing.assert_array_equal(fam.dphi(th, P, "left")[0, :, 0], [-1, -1, -1])
    np.testing.assert_array_equal(fam.dphi(th, P, "right")[0, :, 0], [-1, -1, 1])
    # the table repeats every break node with left values first
    table = fam.table(P)
    for b in (-6.0, -5.5, -3.0):
        j = np.flatnonzero(table.theta == b)
        assert j.size == 2
        np.testing.assert_array_equal(table.values[:, j[0], 0], fam.phi([b], P, "left")[:, 0, 0])
        np.testing.assert_array_equal(table.values[:, j[1], 0], fam.phi([b], P, "right")[:, 0, 0])
        np.testing.assert_array_equal(table.slopes[:, j[1], 0], fam.dphi([b], P, "right")[:, 0, 0])
    # piecewise linear: the table is exact everywhere
    s = np.random.default_rng(1).uniform(-10, 0, 200)
    for b in range(P.shape[0]):
        np.testing.assert_allclose(table.evaluate(s, np.full(s.size, b))[:, 0],
                                   fam.phi(s, P[b:b + 1])[0, :, 0], atol=1e-13)
    # pc norm: sup |phi| = max over the pieces, here at theta = -10
    pc = make_norm(NormSpec("pc", ("x",)), ("x",), 10.0)
    dense = np.linspace(-10, 0, 100001)
    np.testing.assert_allclose(fam.norms(P, pc), np.max(np.abs(fam.phi(dense, P)[..., 0]), axis=1),
                               rtol=1e-12)


def test_sup_as_a_one_sided_limit():
    """phi = p (theta + 10) (1 - step(theta + 3)): sup 7|p| approached from the left of -3."""
    sysm = SimpleNamespace(states=("x",), tau_max=5.0, values={})
    fam = family(sysm, ("p",), x="p*(theta + 10)*(1 - step(theta + 3))")
    P = np.array([[1.0], [-0.25]])
    pc = make_norm(NormSpec("pc", ("x",)), ("x",), 5.0)
    np.testing.assert_allclose(fam.norms(P, pc), 7.0 * np.abs(P[:, 0]), rtol=1e-15)


def test_interior_point_value_counts_in_pc():
    """at0 off 0: phi = p at0(theta + 1) has sup |p| (the point value) in PC."""
    sysm = SimpleNamespace(states=("x",), tau_max=2.0, values={})
    fam = family(sysm, ("p",), x="p*at0(theta + 1)")
    P = np.array([[2.0], [-3.0]])
    np.testing.assert_array_equal(fam.breaks(P), [-1.0, 0.0])
    pc = make_norm(NormSpec("pc", ("x",)), ("x",), 2.0)
    np.testing.assert_allclose(fam.norms(P, pc), [2.0, 3.0], rtol=0)
    np.testing.assert_array_equal(fam.phi([-1.0], P, "left"), 0.0)


def test_roots_of_a_transcendental_argument():
    """step(sin(3 theta) - 0.5): the roots theta with 3 theta = pi/6 + 2 k pi or 5pi/6 + ..."""
    sysm = SimpleNamespace(states=("x",), tau_max=4.0, values={})
    fam = family(sysm, ("p",), x="p*step(sin(3*theta) - 0.5)")
    k = np.arange(-3, 1)
    cand = np.concatenate(((math.pi / 6 + 2 * math.pi * k) / 3,
                           (5 * math.pi / 6 + 2 * math.pi * k) / 3))
    cand = np.sort(cand[(cand >= -4) & (cand <= 0)])
    brk = fam.breaks(np.array([[1.0]]))
    np.testing.assert_allclose(brk[:-1], cand, rtol=0, atol=4e-15)
    assert brk[-1] == 0.0


def test_smooth_family_table_accuracy():
    fam = family(SWING, ("p1", "p2"), x1="p1*exp(theta/7)", x2="p2*cos(4*pi/tau*theta + 0.3)")
    P = np.array([[1.0, -2.0], [0.3, 5.0], [0.0, 1e-3]])
    table = fam.table(P)
    s = np.random.default_rng(2).uniform(-TAU, 0, 3000)
    for b in range(P.shape[0]):
        exact = fam.phi(s, P[b:b + 1])[0]
        got = table.evaluate(s, np.full(s.size, b))
        scale = np.max(np.abs(table.values[b]))
        assert np.max(np.abs(got - exact)) <= 1e-10 * scale
    # slopes are the symbolic derivative
    th = table.theta
    np.testing.assert_allclose(table.slopes[:, :, 1],
                               -P[:, 1:2] * 4 * math.pi / TAU
                               * np.sin(4 * math.pi / TAU * th + 0.3)[None, :], rtol=1e-13,
                               atol=1e-15)
    # a fixed density is honoured
    fixed = fam.table(P, nodes_per_unit=2.0)
    assert fixed.theta.size == 41


def test_dphi_matches_finite_differences():
    fam = family(SWING, ("p1", "p2"), x1="p1*theta**2/tau", x2="p2*tanh(theta + 4)*sin(theta)")
    P = np.array([[1.0, -2.0], [0.7, 0.4]])
    th = np.linspace(-19.5, -0.5, 39)
    h = 1e-6
    fd = (fam.phi(th + h, P) - fam.phi(th - h, P)) / (2 * h)
    np.testing.assert_allclose(fam.dphi(th, P), fd, rtol=1e-7, atol=1e-8)


def test_per_row_thetas_and_parameters():
    fam = family(SWING, ("p1", "p2"), x1="p1", x2="p2*cos(theta)")
    P = np.array([[1.0, 2.0], [3.0, 4.0]])
    T = np.array([[0.0, -1.0], [-2.0, -3.0]])
    out = fam.phi(T, P)
    np.testing.assert_allclose(out[:, :, 1], P[:, 1:2] * np.cos(T))
    np.testing.assert_allclose(out[:, :, 0], np.repeat(P[:, :1], 2, axis=1))
    with pytest.raises(ValueError):
        fam.phi([0.0], np.ones((2, 3)))


def test_nested_switches_are_refused():
    with pytest.raises(ExpressionError, match="inside the argument"):
        family(SWING, ("p",), x2="p*step(at0(theta) - 0.5)")


def test_a_family_that_is_not_finite_is_refused():
    from roa_cli.errors import StudyError
    fam = family(SWING, ("p",), x2="sqrt(theta + p)")
    with pytest.raises(StudyError, match="not finite|nan"):
        fam.table(np.array([[5.0]]))
    # an infinite slope (sqrt at its root) is replaced by a secant; the table stays finite
    ok = family(SWING, ("p",), x2="sqrt(-theta)*p")
    table = ok.table(np.array([[1.0]]), nodes_per_unit=4)
    assert np.all(np.isfinite(table.slopes))


@pytest.mark.parametrize("space", ["quotient", "pc", "m2"])
def test_states_of_and_norms_from_the_history_states_only(P, space):
    """states_of evaluates only the asked trees: the numbers of phi's columns bit for bit (at
    points, one-sided, per-row thetas), for switches with row-dependent roots, kinks and a
    parameter-free state; Family.norms (which passes them to Norm.of_function as
    ``history``) equals the norm of phi alone bit for bit."""
    sysm = SimpleNamespace(states=("x1", "x2", "x3"), tau_max=TAU, values=SWING.values)
    fam = family(sysm, ("p1", "p2"), x1="p1", x2="p2*step(theta + 5 + p1) + abs(theta + 3)",
                 x3="cos(4*pi/tau*theta) * at0(theta)")
    theta = np.concatenate((np.linspace(-TAU, 0, 57), fam.breaks(P)))
    per_row = np.random.default_rng(2).uniform(-TAU, 0, (P.shape[0], 9))
    for side in ("point", "left", "right"):
        for th in (theta, per_row):
            full = fam.phi(th, P, side)
            for states in ((1,), (2,), (1, 2), (0, 2)):
                np.testing.assert_array_equal(fam.states_of(th, P, side, states),
                                              full[..., list(states)])
    norm = make_norm(NormSpec(space, ("x2", "x3")), sysm.states, TAU)
    ref = norm.of_function(lambda th: fam.phi(th, P), fam.breaks(P), P.shape[0],
                           one_sided=lambda th, side: fam.phi(th, P, side))
    np.testing.assert_array_equal(fam.norms(P, norm), ref)


@pytest.mark.parametrize("space", ["quotient", "pc", "m2"])
def test_norms_of_families_constant_in_theta(monkeypatch, P, space):
    """A family whose history components do not depend on theta takes the shortcut (sup =
    the value at 0) and gets the generic grid-and-refinement result bit for bit; theta or a
    jump anywhere in a history component disables the shortcut."""
    sysm = SimpleNamespace(states=("x1", "x2", "x3"), tau_max=TAU, values=SWING.values)
    fam = family(sysm, ("p1", "p2"), x1="p1*cos(theta)", x2="p2", x3="p1*p2 - 3*w")
    norm = make_norm(NormSpec(space, ("x2", "x3")), sysm.states, TAU)
    assert fam.constant_in_theta((1, 2)) and not fam.constant_in_theta((0, 1))
    finite = np.concatenate((P, [[0.0, -0.0], [-1e300, 1e300]]))
    with_nan = np.concatenate((finite, [[np.nan, 1.0]]))     # nan: the general rules
    for Q in (finite, with_nan):
        generic = norm.of_function(lambda th: fam.phi(th, Q), fam.breaks(Q), Q.shape[0],
                                   one_sided=lambda th, side: fam.phi(th, Q, side))
        np.testing.assert_array_equal(fam.norms(Q, norm), generic)
    if space == "quotient":      # the shortcut is taken: no grid search
        def no_grid(*a, **k):
            raise AssertionError("grid search for a function constant in theta")
        from roa_cli.norms import functions

        monkeypatch.setattr(functions, "_sup_of_function", no_grid)
        fam.norms(finite, norm)
        with pytest.raises(AssertionError, match="grid search"):
            fam.norms(with_nan, norm)
    for x3 in ("p1*theta", "p2*at0(theta)", "p2*step(p1)"):
        other = family(sysm, ("p1", "p2"), x1="p1", x2="p2", x3=x3)
        assert not other.constant_in_theta((1, 2))
        assert other.constant_in_theta((0, 1))


def test_a_bad_phi_value_names_the_study_file_line_and_key(tmp_path):
    # issue 20: errors in phi values carry the study's file, line and key, like the loader's
    from roa_cli.errors import StudyError
    from roa_cli.families import make_family
    from roa_cli.study.load import load_study_text
    from roa_cli.system import compile_system

    text = ("format: roa/1\nname: s\nsystem:\n  states: [x]\n  parameters: {tau: 1}\n"
            "  rhs:\n    x: -x(t - tau)\nnorm:\n  space: pc\nfamilies:\n"
            "  - name: fine\n    params: [p]\n    phi: {x: p}\n"
            "  - name: wild\n    params: [p]\n    phi:\n      x: exp(-1000*p*theta)\n")
    study = load_study_text(text, path="s.yaml")
    system = compile_system(study.system)
    fam = make_family(study.families[1], system, study)
    with pytest.raises(StudyError) as info:
        fam.table(np.array([[3.0]]))
    err = info.value
    assert (err.file, err.line, err.key) == ("s.yaml", 17, "families[1].phi.x")
    assert "family 'wild': phi of x is not finite" in err.message
    fam = make_family(study.families[1], system, locations={"x": {"key": "--phi x"}})
    with pytest.raises(StudyError) as info:
        fam.table(np.array([[3.0]]))
    assert info.value.key == "--phi x" and info.value.file is None
