"""Branches of periodic orbits from Hopf points, against results known independently:

- Wright's equation y' = -alpha y(t - 1)(1 + y): supercritical Hopf at alpha = pi/2 with
  alpha - pi/2 = (3 pi - 2)/40 eps^2 + O(eps^3) (Chow and Mallet-Paret; Hassard, Kazarinoff and
  Wan), stable orbits, and the orbit at alpha = 1.7 against a long simulation with the engine;
- the Bautin normal form r' = mu r + r^3 - r^5 (with a delayed term of coefficient 0): a
  subcritical Hopf point, the fold of cycles at mu = -1/4 followed round, both cycles at the
  target with their exact radii, multipliers and stability;
- Wright's equation with the delay as the parameter: the orbit of the second branch at the
  target found again on the first branch at target - T (a T-periodic orbit at tau is one at
  tau + T);
- a coefficient that crosses pi/2 twice: the branch ends at the other Hopf point; the whole
  command (analysis, JSON, HDF5);
- failures with reason and place, the point limit;
- (reproduce) the swing example at tau = 20: T = 7.449275, min Q-norm 0.50667 (the paper: 7.4,
  0.507), converged under mesh refinement, every Hopf point in (0, 25] starting a branch.
"""

from __future__ import annotations

import json
import math
import time
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from roa_cli.bifurcation import collocation as co
from roa_cli.bifurcation import continuation as cn
from roa_cli.bifurcation import orbits as ob
from roa_cli.system import compile_system

FAST = cn.ContinuationSettings(intervals=20, degree=4)


def hopf(value, omega, direction, vector):
    return SimpleNamespace(value=value, omega=omega, direction=direction,
                           vector=np.asarray(vector, dtype=complex))


@pytest.fixture(scope="module")
def wright(request):
    from roa_cli.study.load import load_study_text
    from tests.bifurcation.conftest import study_text

    st = load_study_text(study_text(["y"], {"alpha": 1.5}, {"y": "-alpha*y(t - 1)*(1 + y)"}))
    return st, compile_system(st.system)


@pytest.fixture(scope="module")
def bautin():
    from roa_cli.study.load import load_study_text
    from tests.bifurcation.conftest import study_text

    st = load_study_text(study_text(["x", "y"], {"mu": -0.1, "eps": 0.0, "tau": 1.0}, {
        "x": "mu*x - y + (x**2 + y**2)*x - (x**2 + y**2)**2*x + eps*x(t - tau)",
        "y": "x + mu*y + (x**2 + y**2)*y - (x**2 + y**2)**2*y"}))
    system = compile_system(st.system)
    an = ob.OrbitAnalysis(system, "mu", -0.4, 0.1, -0.1, st.norm, lambda p: np.zeros(2),
                          cn.ContinuationSettings(intervals=20, degree=4, step_max=0.4))
    h = hopf(0.0, 1.0, "destabilizing", np.array([1.0, -1.0j]) / math.sqrt(2))
    unstable = lambda value, side: 0 if side < 0 else 2       # stable for mu < 0
    return an.run([h], unstable_beyond=unstable)


# ----------------------------------------------------------------------------------------------
# Wright's equation


def test_wright_hopf_coefficient_and_stability(wright):
    _, system = wright
    bvp = co.PeriodicBVP(system, "alpha")
    h = hopf(math.pi / 2, math.pi / 2, "destabilizing", [1.0])
    br = cn.continue_from_hopf(bvp, h, np.zeros(1), lo=0.0, hi=1.62,
                               settings=cn.ContinuationSettings(intervals=20, degree=4,
                                                                amplitude=1e-3, step=0.01,
                                                                step_max=0.05))
    assert br.end_kind == "range" and br.points[-1].parameter == 1.62
    assert br.emerges == 1 and br.criticality == "supercritical"
    eps, alpha = [], []
    for pt in br.orbits:
        z = pt.profile.samples(256)[:, 0]
        eps.append(2 * abs(np.fft.rfft(z)[1]) / 256)     # first harmonic: y = eps cos + ...
        alpha.append(pt.parameter)
        assert pt.unstable == 0                          # stable orbits
        assert pt.multipliers.trivial_error < 1e-8
    eps, alpha = np.array(eps), np.array(alpha)
    small = eps < 0.1
    assert small.sum() >= 4
    # alpha = alpha_H + c eps^2 + d eps^4 (even: -eps is a phase shift): alpha_H = pi/2 and
    # c = (3 pi - 2)/40
    V = np.stack([np.ones(small.sum()), eps[small] ** 2, eps[small] ** 4], axis=1)
    a0, c, _ = np.linalg.lstsq(V, alpha[small], rcond=None)[0]
    assert a0 == pytest.approx(math.pi / 2, abs=1e-8)      # the discretisation error
    assert c == pytest.approx((3 * math.pi - 2) / 40, rel=1e-5)
    assert br.points[1].period == pytest.approx(4.0, rel=1e-5)


def test_wright_orbit_against_a_long_simulation(wright):
    """The stable orbit at alpha = 1.7 attracts: a simulation from a constant initial function
    (the engine, rtol 1e-10) settles on it; period and maximum agree with the collocation."""
    from scipy.interpolate import CubicSpline

    from roa_cli.dde.initial import constant_table
    from roa_cli.dde.solve import SolveOptions, integrate
    from roa_cli.norms import make_norm

    st, system = wright
    an = ob.OrbitAnalysis(system, "alpha", 0.0, 1.75, 1.7, st.norm, lambda p: np.zeros(1),
                          FAST)
    res = an.run([hopf(math.pi / 2, math.pi / 2, "destabilizing", [1.0])])
    (orb,) = res.at_target
    assert orb.unstable == 0 and orb.point.parameter == 1.7
    assert orb.simulation is not None and orb.simulation.verdict == "returns"
    assert orb.simulation.consistent
    sysp = system.with_values(alpha=1.7)
    opts = SolveOptions(rtol=1e-10, atol=1e-12, t_end=400.0, output_step=0.01,
                        converged_below=1e-12, escaped_above=math.inf)
    traj = integrate(sysp, constant_table(np.array([[0.3]]), 1.0), opts,
                     make_norm(st.norm, ("y",), 1.0))[0]
    keep = traj.t > 300.0
    t, y = traj.t[keep], traj.x[keep, 0]
    spl = CubicSpline(t, y)
    up = [r for r in spl.roots(extrapolate=False) if spl(r, 1) > 0]
    period = np.mean(np.diff(up))
    assert np.std(np.diff(up)) < 1e-8
    assert period == pytest.approx(orb.period, rel=1e-7)
    crit = spl.derivative().roots(extrapolate=False)
    ymax = max(spl(crit))
    zmax = np.max(orb.point.profile.samples(20000))
    assert ymax == pytest.approx(zmax, abs=1e-7)
    # the refinement table: T and min norm do not move when L and m grow
    ok = [r for r in orb.refinement if r["ok"]]
    assert len(ok) == 4
    assert max(r["period"] for r in ok) - min(r["period"] for r in ok) < 1e-7
    assert max(r["min_norm"] for r in ok) - min(r["min_norm"] for r in ok) < 1e-7


# ----------------------------------------------------------------------------------------------
# the Bautin normal form: a subcritical Hopf point and a fold of cycles


def test_bautin_branch_turns_at_the_fold(bautin):
    (br,) = bautin.branches
    assert br.criticality == "subcritical" and br.emerges == -1
    assert bautin.emergence[0] == {"criticality": "subcritical", "side": -1,
                                   "hopf_multiplicity": 1,
                                   "orbit_unstable": 1, "equilibrium_unstable": 0,
                                   "expected": 1, "consistent": True}
    folds = [s for s in br.specials if s.kind == "fold"]
    assert len(folds) == 1 and len(br.specials) == 1           # no spurious special points
    assert folds[0].parameter == pytest.approx(-0.25, abs=1e-9)
    assert folds[0].period == pytest.approx(2 * math.pi, rel=1e-9)
    # every orbit is a circle with mu + r^2 - r^4 = 0 and T = 2 pi; stability changes at the fold
    k = folds[0].index
    for i, pt in enumerate(br.orbits, start=1):
        r2 = np.sum(pt.profile.samples(64) ** 2, axis=1)
        assert np.ptp(r2) < 1e-7
        assert pt.parameter + r2[0] - r2[0] ** 2 == pytest.approx(0.0, abs=1e-8)
        assert pt.period == pytest.approx(2 * math.pi, rel=1e-9)
        assert pt.unstable == (1 if i <= k else 0)
    assert br.end_kind == "range" and br.points[-1].parameter == pytest.approx(0.1)


def test_bautin_orbits_at_the_target(bautin):
    """mu = -0.1: the unstable cycle r^2 = (1 - sqrt(0.6))/2 and the stable r^2 =
    (1 + sqrt(0.6))/2; in PC the state norm of a circle of radius r is r for every t."""
    orbits = sorted(bautin.at_target, key=lambda o: o.min_norm)
    assert len(orbits) == 2
    r_in, r_out = math.sqrt((1 - math.sqrt(0.6)) / 2), math.sqrt((1 + math.sqrt(0.6)) / 2)
    inner, outer = orbits
    assert inner.min_norm == pytest.approx(r_in, abs=1e-8)
    assert outer.min_norm == pytest.approx(r_out, abs=1e-8)
    assert bautin.R_hat_LC == inner.min_norm
    for o, r in ((inner, r_in), (outer, r_out)):
        mu = math.exp(2 * math.pi * (-0.1 + 3 * r ** 2 - 5 * r ** 4))
        assert o.point.multipliers.nontrivial()[0].real == pytest.approx(mu, rel=1e-6)
        assert o.period == pytest.approx(2 * math.pi, rel=1e-10)
    assert inner.unstable == 1 and outer.unstable == 0
    assert inner.simulation.verdict.startswith(("stays near", "leaves"))
    assert inner.simulation.growth == pytest.approx(inner.simulation.expected, rel=0.05)
    assert outer.simulation.verdict == "returns" and outer.simulation.consistent


# ----------------------------------------------------------------------------------------------
# the delay as the parameter: tau -> tau + T


def test_shift_check_finds_the_orbit_on_the_other_branch(wright):
    from roa_cli.study.load import load_study_text
    from tests.bifurcation.conftest import study_text

    st = load_study_text(study_text(["y"], {"tau": 1.5}, {"y": "-y(t - tau)*(1 + y)"}))
    system = compile_system(st.system)
    hs = [hopf(math.pi / 2 + 2 * math.pi * k, 1.0, "destabilizing", [1.0]) for k in range(2)]
    an = ob.OrbitAnalysis(system, "tau", 0.0, 9.0, 8.5, st.norm, lambda p: np.zeros(1),
                          cn.ContinuationSettings(intervals=30, degree=4, max_points=12),
                          simulate=False)
    res = an.run(hs)
    assert res.shift_applicable
    assert res.branches[0].end_kind == "limit"
    (orb,) = [o for o in res.at_target if o.branch == 1]
    (check,) = orb.shift_checks
    assert check["branch"] == 0 and check["shift"] == 1
    assert check["parameter"] == pytest.approx(8.5 - orb.period, abs=1e-12)
    assert check["period_difference"] < 1e-9 * orb.period
    assert check["profile_difference"] < 1e-8
    assert res.unmatched_images == 0


def test_shift_check_needs_a_pure_delay_parameter(wright):
    _, system = wright
    assert not ob.shift_applicable(co.PeriodicBVP(system, "alpha"))


# ----------------------------------------------------------------------------------------------
# failures and limits


def test_newton_failures_are_reported_with_reason_and_place(wright):
    _, system = wright
    bvp = co.PeriodicBVP(system, "alpha")
    h = hopf(math.pi / 2, math.pi / 2, "destabilizing", [1.0])
    br = cn.continue_from_hopf(bvp, h, np.zeros(1), lo=0.0, hi=2.0, index=3,
                               settings=cn.ContinuationSettings(intervals=10, newton_maxit=1,
                                                       step_min=0.03))
    assert br.end_kind == "failure"
    (fail,) = br.failures
    assert "no convergence in 1 iterations" in fail.reason
    last = br.points[-1]
    assert fail.parameter == last.parameter and fail.period == last.period
    assert fail.after == len(br.points) - 1
    assert "alpha = " in br.end and "Newton failed after orbit" in br.end
    br = cn.continue_from_hopf(bvp, h, np.zeros(1), lo=0.0, hi=2.0,
                               settings=cn.ContinuationSettings(intervals=10, max_points=4))
    assert br.end_kind == "limit" and len(br.points) == 5 and not br.failures


# ----------------------------------------------------------------------------------------------
# a branch between two Hopf points, through the whole command


TWO_HOPF = """format: roa/1
name: two Hopf points
system:
  states: [y]
  parameters: {p: 0.5, c: 0.2}
  constants:
    alpha: pi/2 + c*p*(1 - p)
  rhs:
    y: -alpha*y(t - 1)*(1 + y)
  equilibrium: [0]
norm:
  space: pc
bifurcation:
  parameter: p
  range: [-0.2, 1.2]
  target: 0.5
  equilibria: {box: {y: [-0.5, 0.5]}}
  collocation: {intervals: 20, degree: 4}
"""


@pytest.fixture(scope="module")
def two_hopf_run(tmp_path_factory):
    from roa_cli.bifurcation.analysis import analyse, to_json
    from roa_cli.study.load import load_study_text
    from roa_cli.store.bifurcation import read_orbits, write_bifurcation

    st = load_study_text(TWO_HOPF)
    result = analyse(st, log2=5)
    path = tmp_path_factory.mktemp("orbits") / "run.h5"
    with h5py.File(path, "w") as f:
        write_bifurcation(f, result)
    with h5py.File(path, "r") as f:
        stored = read_orbits(f)
    return result, json.loads(json.dumps(to_json(result), allow_nan=False)), stored


def test_branch_ends_at_the_other_hopf_point(two_hopf_run):
    result, data, _ = two_hopf_run
    assert [round(h.value, 9) for h in result.hopf] == [0.0, 1.0]
    b0, b1 = result.orbits.branches
    assert b0.end_kind == "hopf" and b0.end_hopf == 1
    assert b1.end_kind == "hopf" and b1.end_hopf == 0
    assert b0.criticality == "supercritical" and b0.emerges == 1
    assert b1.criticality == "supercritical" and b1.emerges == -1
    assert all(e["consistent"] for e in result.orbits.emergence)
    # both branches are the same orbits: at the target, the same period and norm
    o0, o1 = sorted(result.orbits.at_target, key=lambda o: o.branch)
    assert o0.period == pytest.approx(o1.period, rel=1e-10)
    assert o0.min_norm == pytest.approx(o1.min_norm, rel=1e-8)
    assert o0.unstable == 0 and o0.simulation.verdict == "returns"


def test_json_follows_the_contract(two_hopf_run):
    result, data, _ = two_hopf_run
    assert data["orbits_computed"] is True
    assert len(data["orbits"]) == 2
    for o in data["orbits"]:
        assert {"branch", "period", "min_norm", "unstable_multipliers"} <= set(o)
        assert o["unstable_multipliers"] == 0 and o["stable"] is True
        assert o["simulation"]["verdict"] == "returns"
    assert data["R_hat_LC"] == pytest.approx(min(o["min_norm"] for o in data["orbits"]))
    assert data["R_hat_LC"] == result.orbits.R_hat_LC
    br = data["orbit_branches"]
    assert [b["branch"] for b in br] == [0, 1] and br[0]["end_hopf"] == 1
    curve = br[0]["curve"]
    assert len(curve["parameter"]) == len(curve["min_norm"]) == br[0]["points"]
    assert curve["min_norm"][0] == 0.0 and max(curve["min_norm"]) > 0.1
    tm = data["orbit_timing"]
    assert tm["seconds_per_newton_step"] > 0 and tm["seconds_per_continuation_step"] > 0


def test_hdf5_round_trip(two_hopf_run):
    result, data, stored = two_hopf_run
    assert stored["parameter"] == "p" and stored["R_hat_LC"] == pytest.approx(data["R_hat_LC"])
    b0 = stored["branches"][0]
    pts = result.orbits.branches[0].points
    assert b0["index"] == 0 and b0["end_hopf"] == 1
    assert np.allclose(b0["parameter"], [pt.parameter for pt in pts])
    assert np.allclose(b0["min_norm"], result.orbits.curves[0]["min_norm"])
    assert b0["profiles"].shape == (len(pts), 128, 1)
    assert np.allclose(b0["profiles"][3], pts[3].profile.samples(128))
    t = stored["target_orbits"]
    assert t["period"].shape == (2,) and np.allclose(t["min_norm"],
                                                     [o.min_norm for o in result.orbits.at_target])
    assert t["profiles"].shape == (2, 512, 1)
    assert t["refinement"].shape[1:] == (4, 4)


def test_without_orbits_part_1_is_unchanged(two_hopf_run):
    from roa_cli.bifurcation.analysis import analyse, to_json
    from roa_cli.study.load import load_study_text

    result = analyse(load_study_text(TWO_HOPF), log2=5, orbits=False)
    data = to_json(result)
    assert result.orbits is None and data["orbits"] == [] and data["R_hat_LC"] is None
    assert data["orbits_computed"] is False


def test_the_command_reports_the_orbits(tmp_path):
    from click.testing import CliRunner

    from roa_cli.cli.main import main

    study = tmp_path / "two.yaml"
    study.write_text(TWO_HOPF)
    out = tmp_path / "run.h5"
    runner = CliRunner()
    res = runner.invoke(main, ["bifurcate", str(study), "-o", str(out)], catch_exceptions=False)
    assert res.exit_code == 0, res.stderr
    text = res.stdout
    assert "branch 0 from p = " in text and "supercritical" in text
    assert "the branch ends at the Hopf point p = 1" in text
    assert "orbits at p = 0.5" in text and "R_hat_LC = " in text and "ms per Newton step" in text
    with h5py.File(out, "r") as f:
        R = f["bifurcation/orbits"].attrs["R_hat_LC"]
        assert R > 0 and f["bifurcation/orbits/branches/1/profiles"].ndim == 3
        assert f["bifurcation/orbits/target/min_norm"].shape == (2,)
    assert f"R_hat_LC = {R:.6g}" in text
    res = runner.invoke(main, ["bifurcate", str(study), "-o", str(out), "--json",
                               "--no-orbits"], catch_exceptions=False)
    data = json.loads(res.stdout)
    assert data["orbits"] == [] and data["R_hat_LC"] is None
    with h5py.File(out, "r") as f:
        assert "orbits" not in f["bifurcation"]


# ----------------------------------------------------------------------------------------------
# the paper's example (make reproduce)


@pytest.mark.reproduce
def test_swing_limit_cycle_at_tau_20(swing):
    """ex:swingEq part (v): at tau = 20 the unstable orbit of period 7.4 with minimum Q-norm
    0.507 on the branch from the Hopf point near 19.27 (subcritical); all branches from 0 to 25
    in under 5 minutes."""
    from roa_cli.bifurcation.analysis import analyse, to_json

    t0 = time.perf_counter()
    result = analyse(swing)
    seconds = time.perf_counter() - t0
    assert seconds < 300
    orb = result.orbits
    assert len(orb.branches) == len(result.hopf) == 7       # every Hopf point in (0, 25]
    hopf = {i: h for i, h in enumerate(result.hopf)}
    (lc,) = [o for o in orb.at_target if abs(hopf[o.branch].value - 19.275) < 0.01]
    br = orb.branches[lc.branch]
    assert br.criticality == "subcritical" and br.hopf_direction == "stabilizing"
    assert lc.period == pytest.approx(7.449275, abs=1e-5)
    assert lc.min_norm == pytest.approx(0.50667, abs=1e-5)
    assert round(lc.min_norm, 3) == 0.507 and round(lc.period, 1) == 7.4    # the paper
    assert lc.unstable == 1 and lc.point.multipliers.trivial_error < 1e-9
    ok = [r for r in lc.refinement if r["ok"]]
    assert len(ok) == 4
    assert max(r["period"] for r in ok) - min(r["period"] for r in ok) < 1e-6
    assert max(r["min_norm"] for r in ok) - min(r["min_norm"] for r in ok) < 1e-6
    assert lc.simulation.verdict == "stays near" and lc.simulation.consistent
    # every orbit at tau = 20, each found again at tau - j T on other branches
    assert len(orb.at_target) == 4 and orb.unmatched_images == 0
    assert orb.R_hat_LC == lc.min_norm
    assert all(o.shift_checks for o in orb.at_target)
    for o in orb.at_target:
        for c in o.shift_checks:
            assert c["period_difference"] < 1e-9 and c["profile_difference"] < 1e-8
    # regain of stability: subcritical; loss: supercritical (the paper, part (v))
    for br in orb.branches:
        expect = "subcritical" if br.hopf_direction == "stabilizing" else "supercritical"
        assert br.criticality == expect
    assert all(e["consistent"] for e in orb.emergence)
    data = json.loads(json.dumps(to_json(result), allow_nan=False))
    assert data["R_hat_LC"] == pytest.approx(0.50667, abs=1e-5)
    print(f"\nswing: T = {lc.period:.7f}, min Q-norm = {lc.min_norm:.7f}, "
          f"{seconds:.1f} s; timing {orb.timing()}")


def test_a_stopped_branch_resumes_bit_for_bit(wright, tmp_path, monkeypatch):
    """roa bifurcate --resume (roa_cli.store.bifurcation.Progress): a branch saved while in
    progress, read back from the file and continued, ends with the orbits, and the orbits at
    the target, of a run never stopped, bit for bit."""
    from roa_cli.store.bifurcation import Progress

    st, system = wright
    settings = cn.ContinuationSettings(intervals=12, degree=4, amplitude=1e-3, step=0.02,
                                       step_max=0.05)
    h = hopf(math.pi / 2, math.pi / 2, "destabilizing", [1.0])

    def analysis():
        return ob.OrbitAnalysis(system, "alpha", 0.0, 1.7, 1.65, st.norm, lambda p: np.zeros(1),
                                settings, simulate=False)

    ref = analysis().run([h])

    class Stopping(Progress):
        saves = 0

        def save(self, br, curve, state=None):
            super().save(br, curve, state)
            Stopping.saves += state is not None
            if Stopping.saves == 4:
                raise KeyboardInterrupt

    monkeypatch.setattr(cn, "SAVE_EVERY", 0.0)
    path = tmp_path / "b.h5"
    with h5py.File(path, "w") as f:
        with pytest.raises(KeyboardInterrupt):
            analysis().run([h], checkpoint=Stopping(f, "{}", False, str(path)))
    with h5py.File(path, "a") as f:
        prog = Progress(f, "{}", True, str(path))
        kept, state = prog.partial(0)
        assert 3 < len(kept.points) < len(ref.branches[0].points) and state["ds"] > 0
        res = analysis().run([h], checkpoint=prog)
    a, b = ref.branches[0], res.branches[0]
    assert len(a.points) == len(b.points) and a.end == b.end and a.rejected == b.rejected
    for p, q in zip(a.points, b.points):
        assert np.array_equal(p.u, q.u) and np.array_equal(p.mesh.points, q.mesh.points)
        assert (p.multipliers is None) == (q.multipliers is None)
        if p.multipliers is not None:
            assert np.array_equal(p.multipliers.values, q.multipliers.values)
    assert [s.parameter for s in a.specials] == [s.parameter for s in b.specials]
    assert np.array_equal(ref.curves[0]["min_norm"], res.curves[0]["min_norm"])
    assert len(ref.at_target) == len(res.at_target) > 0
    for o, r in zip(ref.at_target, res.at_target):
        assert o.period == r.period and o.min_norm == r.min_norm
        assert np.array_equal(o.point.u, r.point.u)
