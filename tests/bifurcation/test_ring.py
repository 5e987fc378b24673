"""A ring of N delayed swing machines (tests/systems.py): the equilibrium search against an
independent multi-start solver, and the double Hopf points against their closed form."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import root

from roa_cli.bifurcation.analysis import analyse
from roa_cli.bifurcation.equilibria import search_equilibria
from roa_cli.study.load import load_study_text
from roa_cli.system import compile_system
from tests.systems import ring_hopf_points, ring_jacobian, ring_residual, swing_ring

K = 0.2


def independent_equilibria(N: int, half: float = 7.0) -> list[np.ndarray]:
    """Angle equilibria (v = 0) by scipy.optimize.root (MINPACK hybrj) on the equations
    written out in tests/systems.py: from every machine's angle alone on a grid over the box,
    and from 200 random points."""
    rng = np.random.default_rng(1)
    starts = []
    for i in range(N):
        for s in np.linspace(-half, half, 29):
            e = np.zeros(N)
            e[i] = s
            starts.append(e)
    starts += list(rng.uniform(-3.0, 3.0, (200, N)))
    sols: list[np.ndarray] = []
    for x0 in starts:
        r = root(ring_residual, x0, args=(K,), jac=lambda x, k: ring_jacobian(x, k),
                 method="hybr", tol=1e-13)
        if r.success and np.max(np.abs(r.x)) <= half and \
                np.linalg.norm(ring_residual(r.x, K)) < 1e-10:
            if not any(np.max(np.abs(r.x - s)) < 1e-6 for s in sols):
                sols.append(r.x)
    return sols


@pytest.fixture(scope="module", params=[4, 8])
def ring(request):
    """(N, the bifurcation result on tau in [0, 2.2], no orbits)."""
    N = request.param
    study = load_study_text(swing_ring(N, K=K, tau=2.2, range_=(0.0, 2.2)))
    return N, analyse(study, orbits=False)


def test_the_nearest_equilibrium_is_the_independent_solvers(ring):
    N, result = ring
    got = result.equilibria
    assert got[0].of_interest and np.linalg.norm(got[0].x) == 0.0
    assert all(np.all(e.x[N:] == 0.0) for e in got)
    # quotient norm with history [v0..]: an equilibrium (v = 0) is at distance ||d||_2
    assert all(e.distance == pytest.approx(np.linalg.norm(e.x[:N]), rel=1e-12) for e in got)
    d_roa = result.R_hat_EQ
    ind = independent_equilibria(N)
    dist = sorted(np.linalg.norm(s) for s in ind if np.linalg.norm(s) > 1e-9)
    assert d_roa == pytest.approx(dist[0], rel=1e-10)
    assert d_roa == pytest.approx(2.435635217583 if N == 4 else 2.433378823246, rel=1e-10)
    # the nearest equilibria: one machine slips (N symmetric copies), the same points
    near_roa = [e.x[:N] for e in result.nearest()]
    near_ind = [s for s in ind if 1e-9 < np.linalg.norm(s) <= dist[0] * (1 + 1e-9)]
    assert len(near_roa) == len(near_ind) == N
    for s in near_ind:
        assert min(np.max(np.abs(s - x)) for x in near_roa) < 1e-9
    # every equilibrium the independent solver found up to 1.35 R_hat_EQ is in roa's list
    # (two neighbours slipping, 3.24 / 3.25); farther ones are not all found by either
    for s in ind:
        if np.linalg.norm(s) < 1.35 * d_roa:
            assert min(np.max(np.abs(s - e.x[:N])) for e in got) < 1e-8
    summ = result.search_summary()
    assert summ["found"] == len(got) and summ["nearest_count"] == N
    assert summ["starts"] == sum(summ["designs"].values())
    assert summ["nearest_starts"]["rays"] > 0


def test_box_starts_alone_miss_the_nearest_saddle_of_eight_machines():
    """Why the rays: 1024 Sobol starts in the 16-dimensional box end far from x_e."""
    study = load_study_text(swing_ring(8, K=K))
    system = compile_system(study.system)
    plain = search_equilibria(system, study.bifurcation.box, ray_log2=-1, deflation=False)
    d = sorted(np.linalg.norm(e.x) for e in plain.equilibria)
    assert d[1] > 5.0                     # the nearest found: 6.04, not 2.4334
    assert plain.unseen > 0.3             # and the search says it is far from complete


def test_double_hopf_points_are_reported_with_their_multiplicity(ring):
    N, result = ring
    exact = ring_hopf_points(N, K, 2.2)
    assert [h.multiplicity for h in result.hopf] == [m for _, _, m in exact]
    assert np.allclose([h.value for h in result.hopf], [t for t, _, _ in exact], atol=1e-9)
    assert np.allclose([h.omega for h in result.hopf], [w for _, w, _ in exact], atol=1e-9)
    # the unstable count steps by 2 per pair at each crossing, and no step was forced
    iv = result.stability_intervals()
    steps = np.cumsum([0] + [2 * m for _, _, m in exact])
    assert [i["unstable"] for i in iv] == list(steps)
    assert result.branch.ended_early is None


def test_ring_of_inhibitory_neurons_crossing_at_zero_delay():
    """u_i' = -u_i - 2 tanh(u_{i-1}(t - tau)), 6 neurons: at tau = 0 the modes k = 2, 4 sit on
    the axis (lambda = -1 - 2 exp(2 pi i k / 6) = -+ i sqrt 3), and Hopf points follow at
    omega tau = pi j / 3, omega = sqrt 3. Equilibria: 0 and the two alternating ones
    +-(a, -a, ...), a = 2 tanh a; the Hopf Newton at tau ~ 0 must not step to tau < 0."""
    N = 6
    rhs = {f"u{i}": f"-u{i} - b*tanh(u{(i - 1) % N}(t - tau))" for i in range(N)}
    box = ", ".join(f"u{i}: [-3, 3]" for i in range(N))
    text = "\n".join([
        "format: roa/1", "name: ring of inhibitory neurons", "system:",
        f"  states: [{', '.join(rhs)}]", "  parameters: {b: 2.0, tau: 1.0}", "  rhs:",
        *[f"    {k}: {v}" for k, v in rhs.items()],
        "norm:", "  space: pc", "bifurcation:", "  parameter: tau", "  range: [0, 1.3]",
        "  target: 1", f"  equilibria: {{box: {{{box}}}}}"]) + "\n"
    result = analyse(load_study_text(text), orbits=False)
    om = np.sqrt(3.0)
    assert np.allclose([h.omega for h in result.hopf], om, atol=1e-10)
    assert np.allclose([h.value for h in result.hopf], [0.0, np.pi / (3 * om),
                                                        2 * np.pi / (3 * om)], atol=1e-9)
    assert [i["unstable"] for i in result.stability_intervals()] == [1, 3, 5, 7]
    a = root(lambda x: x - 2 * np.tanh(x), 2.0).x[0]
    assert len(result.equilibria) == 3 and result.search_summary()["unseen_share"] == 0.0
    assert result.R_hat_EQ == pytest.approx(a * np.sqrt(N), rel=1e-12)


@pytest.mark.reproduce
def test_sixteen_machines_nearest_equilibrium_and_hopf_points():
    """32 states: R_hat_EQ = 2.4333765662 (16 copies) as the independent solver, and the 18
    Hopf points on tau in [0, 5] with their multiplicities."""
    N = 16
    study = load_study_text(swing_ring(N, K=K, tau=3.0, range_=(0.0, 5.0)))
    result = analyse(study, orbits=False)
    ind = independent_equilibria(N)
    dist = sorted(np.linalg.norm(s) for s in ind if np.linalg.norm(s) > 1e-9)
    assert result.R_hat_EQ == pytest.approx(dist[0], rel=1e-10)
    assert len(result.nearest()) == N
    exact = ring_hopf_points(N, K, 5.0)
    assert [h.multiplicity for h in result.hopf] == [m for _, _, m in exact]
    assert np.allclose([h.value for h in result.hopf], [t for t, _, _ in exact], atol=1e-9)


@pytest.mark.reproduce
def test_four_machines_orbit_branches_and_the_check_at_the_double_hopf_point():
    """Orbits from the 3 Hopf points on tau in [0, 2.2]; the emergence check holds at the
    simple ones and does not apply at the double one (tau = 1.674)."""
    study = load_study_text(swing_ring(4, K=K, tau=2.2, range_=(0.0, 2.2)))
    result = analyse(study)
    em = result.orbits.emergence
    assert [e["hopf_multiplicity"] for e in em] == [1, 2, 1]
    assert [e["consistent"] for e in em] == [True, None, True]
    assert result.orbits.R_hat_LC is not None
