"""``roa bifurcate``, part 2: periodic orbits, their norms and R_hat_LC (sec:BifApproach).

Every Hopf point in the range starts a branch of periodic orbits
(:mod:`roa_cli.bifurcation.continuation`). A periodic orbit is an invariant set, so by
prop:invSet_notInDOA each orbit bounds the radius of attraction:

    R_X <= R_hat_LC = min over t in [0, T) of ||x_t^LC - x_e||_X,

x_t^LC(theta) = x^LC(t + theta) on [-tau_max, 0] (wrapped periodically when tau_max > T), the
norm the study's (eq:QNorm_PC for the swing example). :func:`state_norms` evaluates it exactly
for the cubic Hermite interpolant of the orbit on a fine theta grid
(:meth:`roa_cli.norms.Norm.of_table`); the minimum over t is taken on a grid of t and refined
by zooming around the best grid points.

At the target value of the parameter every orbit on every branch is solved for (each crossing
of the target, turning points included), then

- re-solved on refined meshes (2L intervals, degree m + 2): the reported period and minimum
  norm come from the finest mesh, the table shows their convergence;
- its Floquet multipliers (stability, the trivial multiplier's distance from 1);
- a time simulation started next to the orbit with the engine
  (:func:`roa_cli.dde.solve.integrate`): an unstable orbit is left at the rate of its largest
  multiplier, a stable one is returned to; an independent check of the collocation and the
  multipliers;
- when the parameter is the delay itself, the check that a T-periodic orbit at tau is one at
  tau + j T: every orbit with p + j T = target on every branch is matched with the orbits at
  the target (an image that matches none is added to them).

Shapes: profiles (phases, n); state norms (B,) for B times.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from roa_cli.bifurcation import collocation as co
from roa_cli.bifurcation.continuation import (ContinuationSettings, OrbitBranch, OrbitPoint,
                                              continue_from_hopf)
from roa_cli.bifurcation.floquet import FloquetError, Multipliers, multipliers
from roa_cli.dde.initial import sampled_table
from roa_cli.errors import RoaError

log = logging.getLogger(__name__)

#: theta nodes per period of the Hermite tables of the state norms (a multiple of T_GRID)
THETA_PER_PERIOD = 256
#: t grid per period for the minimum over t (then golden-section refinement)
T_GRID = 128
#: periods simulated in the time-domain check
SIM_PERIODS = 8
#: offset of the start of the simulation check, relative to 1 + amplitude
SIM_OFFSET = 1.0e-5


# ----------------------------------------------------------------------------------------------
# norms of the orbit's states


def _theta_nodes(tau_max: float, period: float, per_period: int) -> np.ndarray:
    """0, -h, -2h, ... down to -tau_max (h = T / per_period), ascending, ending at 0."""
    h = period / per_period
    J = int(math.floor(tau_max / h * (1.0 - 1e-12)))
    theta = -h * np.arange(J + 1)[::-1]
    if theta[0] > -tau_max:
        theta = np.concatenate(([-tau_max], theta))
    theta[-1] = 0.0
    return theta


def orbit_table(profile: co.Profile, period: float, x_e: np.ndarray, tau_max: float,
                t: np.ndarray, per_period: int = THETA_PER_PERIOD):
    """The states x_t - x_e of the orbit at times t (B,) as one HistoryTable on [-tau_max, 0]
    (tau_max > 0), nodes every T / per_period from 0 back to -tau_max.

    x(t + theta) = z(((t + theta) / T) mod 1), slopes z' / T: exact values and slopes of the
    collocation polynomial at the nodes, so the Hermite interpolant is O(h^4) close to it."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    theta = _theta_nodes(tau_max, period, per_period)
    s = ((t[:, None] + theta[None, :]) / period).ravel()
    vals = profile(s).reshape(t.size, theta.size, -1) - np.asarray(x_e)[None, None, :]
    slopes = profile.derivative(s).reshape(t.size, theta.size, -1) / period
    return sampled_table(theta, vals, slopes, np.array([0.0]))


def _grid_table(profile: co.Profile, period: float, x_e: np.ndarray, tau_max: float,
                grid: int, per_period: int = THETA_PER_PERIOD):
    """:func:`orbit_table` at t_k = k T / grid (per_period a multiple of grid): every node
    phase is on one grid of per_period phases, so z is evaluated once per phase."""
    step = per_period // grid
    theta = _theta_nodes(tau_max, period, per_period)
    phases = np.arange(per_period) / per_period
    Z = profile(phases) - np.asarray(x_e)[None, :]
    dZ = profile.derivative(phases) / period
    k = np.arange(grid)
    # theta_j = -(J - j) h for the nodes on the grid; node index on the phase grid
    on_grid = np.rint(theta / (period / per_period)).astype(int)
    idx = (k[:, None] * step + on_grid[None, :]) % per_period
    vals, slopes = Z[idx], dZ[idx]
    if theta.size > 1 and abs(theta[0] - on_grid[0] * period / per_period) > 1e-12 * period:
        t = k * period / grid
        vals[:, 0] = profile((t + theta[0]) / period) - np.asarray(x_e)[None, :]
        slopes[:, 0] = profile.derivative((t + theta[0]) / period) / period
    return sampled_table(theta, vals, slopes, np.array([0.0]))


def state_norms(profile: co.Profile, period: float, x_e: np.ndarray, norm,
                t: np.ndarray, per_period: int = THETA_PER_PERIOD) -> np.ndarray:
    """||x_t - x_e||_X at the times t (B,) -> (B,) (a constant function when tau_max = 0)."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if norm.tau_max <= 0.0:
        return norm.of_constant(profile(t / period) - np.asarray(x_e)[None, :])
    return norm.of_table(orbit_table(profile, period, x_e, norm.tau_max, t, per_period))


def _zoom_min(evaluate: Callable[[np.ndarray], np.ndarray], t: np.ndarray, r: np.ndarray,
              period: float, zooms: int) -> tuple[float, float]:
    """Refine the minimum of r(t) from a uniform grid: around the two best grid points,
    ``zooms`` rounds of 9 points in a bracket that shrinks by 4 each round (kinks of a sup
    are no problem)."""
    order = np.argsort(r)[:2]
    centres = t[order].astype(float)
    vals = r[order].astype(float)
    half = period / t.size
    offsets = np.linspace(-1.0, 1.0, 9)
    rows = np.arange(centres.size)
    for _ in range(zooms):
        pts = (centres[:, None] + half * offsets[None, :])
        rv = evaluate(pts.ravel()).reshape(centres.size, -1)
        j = np.argmin(rv, axis=1)
        better = rv[rows, j] < vals
        centres = np.where(better, pts[rows, j], centres)
        vals = np.minimum(vals, rv[rows, j])
        half /= 4.0
    i = int(np.argmin(vals))
    return float(vals[i]), float(centres[i] % period)


def min_state_norm(profile: co.Profile, period: float, x_e: np.ndarray, norm,
                   grid: int = T_GRID, zooms: int = 14,
                   per_period: int = THETA_PER_PERIOD) -> tuple[float, float]:
    """(min over t in [0, T) of ||x_t - x_e||_X, the t where it is attained): exact norms
    (:meth:`Norm.of_table`) on a grid of ``grid`` times, then :func:`_zoom_min`."""
    t = np.arange(grid) * period / grid
    if norm.tau_max <= 0.0:
        r = state_norms(profile, period, x_e, norm, t)
    else:
        r = norm.of_table(_grid_table(profile, period, x_e, norm.tau_max, grid, per_period))
    return _zoom_min(lambda tt: state_norms(profile, period, x_e, norm, tt, per_period),
                     t, r, period, zooms)


def sampled_min_state_norm(profile: co.Profile, period: float, x_e: np.ndarray, norm,
                           samples: int = 2048, zooms: int = 8) -> float:
    """min_t ||x_t - x_e|| for a sup-kind norm with the window sup taken over samples: on the
    grid t_j = j T / samples a sliding maximum of the history part g, then :func:`_zoom_min`
    with the window [t - tau, t] sampled at the same spacing (both ends included). Low by at
    most max|g''| h^2 / 8, h = T / samples, where the sup lies inside the window: figure
    accuracy at a fraction of the exact evaluation's cost (the PC curves along branches)."""
    from scipy.ndimage import maximum_filter1d

    x_e = np.asarray(x_e)[None, :]
    ratio = norm.tau_max / period
    phases = np.arange(samples) / samples
    X = profile(phases) - x_e
    hist = norm.history_values(X)
    point = norm.point_values(X)
    w = int(math.floor(ratio * samples))
    if ratio <= 0.0:
        return float(np.min(norm.combine(hist, point)))
    if w >= samples:          # the window holds a whole period: its sup does not depend on t
        top = float(np.max(hist))
        g = (math.sqrt(5.0) - 1.0) / 2.0
        j = int(np.argmax(hist))
        a, b = (j - 1.0) / samples, (j + 1.0) / samples
        for _ in range(60):   # the maximum between the samples (golden section)
            c, d = b - g * (b - a), a + g * (b - a)
            fc, fd = norm.history_values(profile(np.array([c, d])) - x_e)
            if fc >= fd:
                b = d
            else:
                a = c
            top = max(top, float(fc), float(fd))

        def evaluate(tt):
            Xt = profile(tt / period) - x_e
            return norm.combine(np.full(tt.size, top), norm.point_values(Xt))

        r = norm.combine(np.full(samples, top), point)
        return _zoom_min(evaluate, phases * period, r, period, zooms)[0]
    size = w + 1
    window = maximum_filter1d(hist, size=size, mode="wrap", origin=(size - 1) // 2)
    window = np.maximum(window, norm.history_values(profile(phases - ratio) - x_e))
    r = norm.combine(window, point)
    offsets = np.concatenate((-_window_candidates(hist, r, w) / samples, [-ratio]))

    def evaluate(tt):
        s = tt[:, None] / period + offsets[None, :]
        H = norm.history_values(profile(s.ravel()) - x_e).reshape(s.shape)
        return norm.combine(H.max(axis=1), norm.point_values(profile(tt / period) - x_e))

    return _zoom_min(evaluate, phases * period, r, period, zooms)[0]


def _window_candidates(hist: np.ndarray, r: np.ndarray, w: int) -> np.ndarray:
    """The window offsets k (samples back, 0..w) that can hold the window's maximum at a time
    :func:`_zoom_min` looks at, for :func:`sampled_min_state_norm`.

    _zoom_min evaluates r(t) within 4/3 grid steps of its two best grid times j, so every
    window sample moves by at most 4/3 h from a grid sample and its value by at most about
    4/3 of the largest change between neighbouring grid samples, d. A sample more than 4 d
    below the window's grid maximum (at j and its two neighbours on either side) cannot be
    the maximum: the maximum over the offsets kept is the maximum over all w + 1, the same
    number, for a fraction of the profile evaluations."""
    samples = hist.size
    d = float(np.max(np.abs(np.diff(np.concatenate((hist, hist[:1]))))))
    k = np.arange(w + 1)
    keep = np.zeros(w + 1, dtype=bool)
    for j0 in np.argsort(r)[:2]:
        for j in range(int(j0) - 2, int(j0) + 3):
            vals = hist[(j - k) % samples]
            keep |= vals >= vals.max() - 4.0 * d
    if not np.all(np.isfinite(hist)):
        keep[:] = True
    return k[keep].astype(float)


# ----------------------------------------------------------------------------------------------
# orbits at a given parameter value


def solve_at(bvp: co.PeriodicBVP, a: OrbitPoint, b: OrbitPoint, condition,
             weight: float) -> co.NewtonResult:
    """Newton from the interpolation between two branch points (fraction ``weight`` from a to
    b) with one linear ``condition(size) -> (row, value)`` closing the system; on b's mesh."""
    n = bvp.n
    ua = a.u if a.mesh is b.mesh else co.pack(a.profile.on(b.mesh), a.period, a.parameter)
    u0 = (1.0 - weight) * ua + weight * b.u
    ref = co.unpack(b.mesh, u0, n)[0]
    return co.newton(bvp, b.mesh, u0, ref, [condition(u0.size)], maxit=20, chord=True)


def refine_orbit(bvp: co.PeriodicBVP, mesh: co.Mesh, u: np.ndarray, condition,
                 intervals: int, degree: int) -> tuple[co.Mesh, co.NewtonResult]:
    """The orbit u re-solved on an adapted mesh of ``intervals`` intervals and ``degree``."""
    n = bvp.n
    prof = co.unpack(mesh, u, n)[0]
    new = co.adapted_mesh(prof, intervals=intervals, degree=degree)
    u0 = co.pack(prof.on(new), u[-2], u[-1])
    return new, co.newton(bvp, new, u0, co.unpack(new, u0, n)[0], [condition(u0.size)],
                          maxit=20, chord=True)


def best_phase_difference(p: co.Profile, q: co.Profile, samples: int = 1024) -> tuple[float, float]:
    """(min over shifts c of max_s |p(s) - q(s + c)|, the c): two profiles up to phase."""
    s = np.arange(samples) / samples
    P = p(s)
    Q = q(s)
    # circular cross-correlation for the best grid shift, then golden-section on the L2 error
    corr = np.real(np.fft.ifft(np.sum(np.conj(np.fft.fft(P, axis=0)) * np.fft.fft(Q, axis=0),
                                      axis=1)))
    c0 = int(np.argmax(corr)) / samples

    def l2(c):
        return float(np.sum((P - q(s + c)) ** 2))

    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = c0 - 1.0 / samples, c0 + 1.0 / samples
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = l2(c), l2(d)
    for _ in range(60):
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = l2(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = l2(d)
    shift = (a + b) / 2.0
    return float(np.max(np.abs(P - q(s + shift)))), float(shift % 1.0)


# ----------------------------------------------------------------------------------------------
# the time-simulation check


@dataclass
class SimulationCheck:
    """A time simulation started next to the orbit: its state at t = 0 plus a constant offset
    ``initial`` in every state.

    ``deviation`` (P,): per period, the largest distance of x(t) from the orbit as a set
    (phase-free: min over the orbit's points); ``growth``: its factor per period, fitted over
    the periods after the first while the deviation stays small, to compare with the largest
    nontrivial multiplier's modulus ``expected`` (the offset grows or decays like it);
    ``periods_near``: periods before the deviation exceeds 1e-2 (1 + amplitude); ``verdict``:
    ``stays near`` / ``leaves`` (unstable orbits), ``returns`` / ``does not return`` (stable
    ones), or ``failed: ...``; ``consistent``: the growth agrees with the multipliers (and a
    stable orbit is returned to)."""

    periods: int
    initial: float
    deviation: list[float]
    growth: float
    expected: float
    periods_near: int
    verdict: str
    consistent: bool
    engine_verdict: str
    seconds: float = 0.0

    def to_json(self) -> dict:
        return {"periods": self.periods, "initial_offset": self.initial,
                "deviation_per_period": list(self.deviation), "growth_per_period": self.growth,
                "largest_multiplier": self.expected, "periods_near": self.periods_near,
                "verdict": self.verdict, "consistent": self.consistent,
                "engine_verdict": self.engine_verdict, "seconds": self.seconds}


def distance_to_orbit(x: np.ndarray, profile, samples: int = 2048) -> np.ndarray:
    """min over s of ||x_i - c(s)||_2 for points x (N, d) -> (N,), c a closed curve given as a
    callable of the phase s (a Profile, or the delay embedding of one): nearest of
    ``samples`` points, then golden-section search between its neighbours (exact up to
    rounding for a smooth curve)."""
    curve = profile(np.arange(samples) / samples)
    j = np.empty(x.shape[0], dtype=int)
    for i in range(0, x.shape[0], 256):
        d = x[i:i + 256, None, :] - curve[None, :, :]
        j[i:i + 256] = np.argmin(np.sum(d * d, axis=2), axis=1)
    a = (j - 1.0) / samples
    b = (j + 1.0) / samples
    g = (math.sqrt(5.0) - 1.0) / 2.0

    def f(s):
        return np.sum((profile(s) - x) ** 2, axis=1)

    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(50):
        left = fc <= fd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        new = np.where(left, b - g * (b - a), a + g * (b - a))
        fn = f(new)
        c, d = np.where(left, new, d), np.where(left, c, new)
        fc, fd = np.where(left, fn, fd), np.where(left, fc, fn)
    return np.sqrt(np.minimum(fc, fd))


def simulation_check(system, profile: co.Profile, period: float, mult: Optional[Multipliers],
                     norm, *, periods: int = SIM_PERIODS, offset: float = SIM_OFFSET,
                     rtol: float = 1e-10, atol: float = 1e-12) -> SimulationCheck:
    """Integrate from next to the orbit with the engine (see :class:`SimulationCheck`)."""
    from scipy.interpolate import CubicSpline

    from roa_cli.dde.solve import SolveOptions, integrate

    t0 = time.perf_counter()
    tau = system.tau_max
    steps = 200
    dt = period / steps
    theta = np.linspace(-tau, 0.0, max(8, int(math.ceil(tau / period * 400))) + 1)
    s = theta / period
    amp = float(np.max(np.linalg.norm(profile.values - profile.mean(), axis=1)))
    delta = offset * (1.0 + amp)
    vals = profile(s) + delta
    slopes = profile.derivative(s) / period
    table = sampled_table(theta, vals[None], slopes[None], np.array([0.0]))
    big = 1e3 * (1.0 + float(np.max(np.abs(profile.values))))
    opts = SolveOptions(method="rk45", rtol=rtol, atol=atol, t_end=periods * steps * dt,
                        converged_below=1e-300, diverged_above=(big,), escaped_above=math.inf,
                        output_step=dt, chunk_time=period)
    expected = float(np.max(np.abs(mult.nontrivial()))) if mult is not None else math.nan
    stable = mult is not None and mult.stable
    try:
        traj = integrate(system, table, opts, norm)[0]
    except RoaError as exc:
        return SimulationCheck(periods, delta, [], math.nan, expected, 0, f"failed: {exc}",
                               False, "failed", time.perf_counter() - t0)
    # phase-free distance in the lag embedding (x(t), x(t - T/4)): the orbit is a closed
    # curve there even when n = 1 (in R^1 it would only be an interval)
    lag = period / 4.0

    def embedded_orbit(ph):
        return np.concatenate([profile(ph), profile(ph - 0.25)], axis=1)

    def past(tq):
        """x(t) of the simulation for any t <= its end: the initial function before 0."""
        out = np.empty((tq.size, profile.n))
        before = tq < 0
        out[before] = profile(tq[before] / period) + delta
        if np.any(~before):
            out[~before] = CubicSpline(traj.t, traj.x, axis=0)(tq[~before])
        return out

    X = np.concatenate([traj.x, past(traj.t - lag)], axis=1)
    dist = distance_to_orbit(X, embedded_orbit)
    P = min(periods, max(1, (dist.size - 1) // steps))
    dev = [float(np.max(dist[j * steps:(j + 1) * steps + 1])) for j in range(P)]
    near_tol = 1e-2 * (1.0 + amp)
    periods_near = 0
    for d in dev:
        if d > near_tol:
            break
        periods_near += 1
    # the growth from the periods after the first, above the integration's noise floor
    floor = 1e3 * rtol * (1.0 + amp)
    use = [(j, d) for j, d in enumerate(dev[:periods_near]) if j >= 1 and d > floor]
    growth = math.nan
    if len(use) >= 2:
        jj = np.array([u[0] for u in use], dtype=float)
        ll = np.log([u[1] for u in use])
        growth = float(math.exp(np.polyfit(jj, ll, 1)[0]))
    agree = (math.isfinite(growth) and math.isfinite(expected) and expected > 0 and
             abs(math.log(growth) - math.log(expected)) <= 0.25 * abs(math.log(expected)) + 0.05)
    if traj.verdict == "failed":
        verdict, consistent = f"failed: {traj.reason}", False
    elif stable:
        ok = bool(dev) and dev[-1] < dev[0]
        verdict = "returns" if ok else "does not return"
        consistent = ok and (agree or not math.isfinite(growth))
    else:
        verdict = "stays near" if periods_near == P else f"leaves after {periods_near} periods"
        if math.isfinite(expected) and expected > 1.0:
            predicted = math.log(near_tol / delta) / math.log(expected)
        else:
            predicted = math.inf
        consistent = (periods_near >= min(P, math.floor(predicted) - 1)
                      if math.isfinite(predicted) else periods_near == P)
        consistent = bool(consistent and (agree or len(use) < 2))
    return SimulationCheck(P, delta, dev, growth, expected, periods_near, verdict,
                           bool(consistent), traj.verdict, time.perf_counter() - t0)


# ----------------------------------------------------------------------------------------------
# results


@dataclass
class TargetOrbit:
    """An orbit at the target value, from branch ``branch`` (between its points ``index`` and
    ``index + 1``), or, if ``shift`` is not 0, the image at the target of an orbit of that
    branch at target - shift T (found by the tau -> tau + j T check, not by the branch itself).
    ``point``: the orbit on the finest mesh; ``refinement``: rows (intervals, degree, period,
    min_norm) of the convergence table; ``shift_checks``: the same orbit found on other
    branches at target - j T."""

    branch: int
    index: int
    point: OrbitPoint
    min_norm: float
    t_min: float
    min_norm_pc: float
    refinement: list[dict]
    simulation: Optional[SimulationCheck] = None
    shift_checks: list[dict] = field(default_factory=list)
    shift: int = 0

    @property
    def period(self) -> float:
        return self.point.period

    @property
    def unstable(self) -> Optional[int]:
        return self.point.unstable

    @property
    def amplitude(self) -> float:
        return self.point.amplitude


@dataclass
class OrbitsResult:
    parameter: str
    target: float
    branches: list[OrbitBranch]
    at_target: list[TargetOrbit]
    failures: list[str]
    settings: ContinuationSettings
    norm_space: str
    #: per branch: {parameter, min_norm, min_norm_pc} (P,) along its points
    #: (fig:limit_cycles_norms; min_norm_pc on a coarser grid, see OrbitAnalysis.curve)
    curves: list[dict]
    seconds: float = 0.0
    shift_applicable: bool = False
    #: images at the target (tau -> tau + j T) that match no orbit found on the branches
    unmatched_images: int = 0
    #: per branch, the emergence check (see OrbitAnalysis.emergence)
    emergence: list[dict] = field(default_factory=list)

    @property
    def R_hat_LC(self) -> Optional[float]:
        """min over the orbits at the target of min_t ||x_t - x_e||_X; None without orbits."""
        vals = [o.min_norm for o in self.at_target if math.isfinite(o.min_norm)]
        return min(vals) if vals else None

    def timing(self) -> dict:
        steps = sum(b.newton_steps for b in self.branches)
        sec = sum(b.newton_seconds for b in self.branches)
        pts = sum(len(b.points) - 1 for b in self.branches)
        cont = sum(b.seconds for b in self.branches)
        return {"newton_steps": steps,
                "seconds_per_newton_step": sec / steps if steps else None,
                "continuation_steps": pts,
                "rejected_steps": sum(b.rejected for b in self.branches),
                "seconds_per_continuation_step": cont / pts if pts else None,
                "floquet_seconds": sum(b.floquet_seconds for b in self.branches),
                "continuation_seconds": cont, "seconds": self.seconds}


def _pc_norm(norm):
    from roa_cli.norms import PCNorm
    return PCNorm(norm.states, norm.tau_max, range(len(norm.states)), (), 2.0)


def shift_applicable(bvp: co.PeriodicBVP) -> bool:
    """The parameter is the delay (every delay moves with it at rate 1) and enters nowhere
    else: then a T-periodic orbit at p is one at p + j T."""
    sys0 = bvp.base
    if sys0.K == 0 or not np.allclose(sys0.ddelay(bvp.parameter), 1.0):
        return False
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4, sys0.n))
    xd = rng.normal(size=(sys0.K, 4, sys0.n))
    with np.errstate(all="ignore"):
        d = sys0.dparam(x, xd, bvp.parameter)
    return bool(np.all(d == 0.0))


def _crossing_shifts(a: OrbitPoint, b: OrbitPoint, target: float) -> list[int]:
    """The j != 0 for which p + j T - target changes sign between two branch points."""
    ja = (target - a.parameter) / a.period
    jb = (target - b.parameter) / b.period
    lo, hi = min(ja, jb), max(ja, jb)
    return [j for j in range(int(math.floor(lo)) + 1, int(math.floor(hi)) + 1) if j != 0]


class OrbitAnalysis:
    """Part 2 of ``roa bifurcate`` for one study (see the module docstring).

    ``system``: the compiled system; ``parameter``, ``lo``, ``hi``, ``target``; ``norm_spec``
    the study's NormSpec; ``equilibrium_at(p)`` the equilibrium of interest at p."""

    #: the refinements of an orbit at the target: (interval factor, degree increment)
    REFINEMENTS = ((1, 0), (2, 0), (1, 2), (2, 2))

    def __init__(self, system, parameter: str, lo: float, hi: float, target: float, norm_spec,
                 equilibrium_at: Callable[[float], np.ndarray],
                 settings: ContinuationSettings = ContinuationSettings(), *,
                 simulate: bool = True, pc_curves: bool = True):
        self.bvp = co.PeriodicBVP(system, parameter)
        self.parameter = parameter
        self.lo, self.hi, self.target = float(lo), float(hi), float(target)
        self.norm_spec = norm_spec
        self.equilibrium_at = equilibrium_at
        self.settings = settings
        self.simulate = simulate
        self.pc_curves = pc_curves
        self._norms: dict[float, object] = {}

    def norm_at(self, p: float):
        from roa_cli.norms import make_norm
        hit = self._norms.get(p)
        if hit is None:
            sysp = self.bvp.system_at(p)
            hit = make_norm(self.norm_spec, sysp.states, sysp.tau_max)
            if len(self._norms) > 64:
                self._norms.clear()
            self._norms[p] = hit
        return hit

    # -- the whole step --------------------------------------------------------------------
    def run(self, hopf: Sequence, progress: Optional[Callable] = None,
            unstable_beyond: Optional[Callable[[float, int], Optional[int]]] = None,
            checkpoint=None) -> OrbitsResult:
        """Branches from every Hopf point, the orbits at the target and the checks.

        ``unstable_beyond(value, side)``: the equilibrium's number of unstable roots just
        beyond ``value`` on ``side`` (+1 / -1), for the emergence check of each branch.
        ``checkpoint`` (roa_cli.store.bifurcation.Progress): each finished branch and its
        curve is saved there (and a branch in progress now and then), and what it holds (a
        resumed run) is taken from it or continued."""
        from roa_cli import stop

        t0 = time.perf_counter()
        branches, curves = [], []
        for k, h in enumerate(hopf):
            stop.checkpoint()
            kept = None if checkpoint is None else checkpoint.load(k)
            if kept is not None:
                br, curve = kept
            else:
                x_e = self.equilibrium_at(h.value)
                save = None if checkpoint is None else \
                    (lambda b, state: checkpoint.save(b, None, state))
                br = continue_from_hopf(self.bvp, h, x_e, lo=self.lo, hi=self.hi, index=k,
                                        settings=self.settings, hopf_points=hopf, save=save,
                                        partial=None if checkpoint is None
                                        else checkpoint.partial(k))
                curve = self.curve(br)
                if checkpoint is not None:
                    checkpoint.save(br, curve)
            branches.append(br)
            curves.append(curve)
            if progress is not None:
                progress((k + 1) / max(1, len(hopf)))
        emergence = [self.emergence(br, unstable_beyond, getattr(h, "multiplicity", 1))
                     for br, h in zip(branches, hopf)]
        failures = [f.describe(self.parameter) + f" (branch {br.index})"
                    for br in branches for f in br.failures]
        at_target: list[TargetOrbit] = []
        for br in branches:
            stop.checkpoint()
            at_target += self.orbits_at_target(br, failures)
        applicable = shift_applicable(self.bvp)
        unmatched = 0
        if applicable:
            unmatched = self.shift_check(at_target, branches, failures)
        result = OrbitsResult(parameter=self.parameter, target=self.target, branches=branches,
                              at_target=at_target, failures=failures, settings=self.settings,
                              norm_space=self.norm_spec.space, curves=curves,
                              shift_applicable=applicable, unmatched_images=unmatched,
                              emergence=emergence)
        result.seconds = time.perf_counter() - t0
        log.info("orbits: %d branches, %d orbits at %s = %g, R_hat_LC = %s (%.1f s)",
                 len(branches), len(at_target), self.parameter, self.target,
                 result.R_hat_LC, result.seconds)
        return result

    @staticmethod
    def emergence(br: OrbitBranch, unstable_beyond=None, multiplicity: int = 1) -> dict:
        """Sub- or supercriticality and its check against stability.

        Near the Hopf point the orbit's multipliers are exp(lambda T) of the equilibrium's
        other roots, the trivial 1 and one near 1 that is outside the unit circle iff the
        orbit is subcritical. With U the equilibrium's unstable roots on the side where the
        orbits are, the first orbit has U + 1 unstable multipliers if subcritical (the
        crossing pair is stable there) and U - 2 if supercritical. At a multiple Hopf point
        (``multiplicity`` > 1 pairs at the same omega) the other pairs give multipliers at 1
        as well, so the count does not decide: ``consistent`` is None."""
        out = {"criticality": br.criticality, "side": br.emerges,
               "hopf_multiplicity": int(multiplicity)}
        first = br.orbits[0] if br.orbits else None
        u = first.unstable if first is not None else None
        out["orbit_unstable"] = u
        U = unstable_beyond(br.hopf_value, br.emerges) if (unstable_beyond is not None and
                                                          br.emerges != 0) else None
        out["equilibrium_unstable"] = U
        if U is None or u is None or multiplicity > 1:
            out["expected"] = None
            out["consistent"] = None
        else:
            out["expected"] = U + 1 if br.criticality == "subcritical" else U - 2
            out["consistent"] = bool(u == out["expected"])
        return out

    def curve(self, br: OrbitBranch) -> dict:
        """fig:limit_cycles_norms: min_t ||x_t - x_e|| along the branch against the parameter,
        in the study's norm and in PC. Sup-kind norms from sampled windows
        (:func:`sampled_min_state_norm`, figure accuracy, far cheaper than the exact
        evaluation for several history components), the l2 kind exactly; the orbits at the
        target are always evaluated exactly."""
        p, r, rpc = [], [], []
        for pt in br.points:
            x_e = self.equilibrium_at(pt.parameter)
            val = valpc = 0.0
            if not pt.degenerate:
                norm = self.norm_at(pt.parameter)
                if norm.history_kind == "sup":
                    val = sampled_min_state_norm(pt.profile, pt.period, x_e, norm)
                else:
                    val, _ = min_state_norm(pt.profile, pt.period, x_e, norm, grid=64,
                                            zooms=7)
                if self.pc_curves:
                    valpc = sampled_min_state_norm(pt.profile, pt.period, x_e, _pc_norm(norm))
            p.append(pt.parameter)
            r.append(val)
            rpc.append(valpc if self.pc_curves else math.nan)
        return {"parameter": np.array(p), "min_norm": np.array(r), "min_norm_pc": np.array(rpc)}

    # -- the target ------------------------------------------------------------------------
    def orbits_at_target(self, br: OrbitBranch, failures: list[str]) -> list[TargetOrbit]:
        """Every crossing of the target by the branch, solved at the target and finished."""
        out = []
        pts = br.points
        tgt = self.target
        for k in range(len(pts) - 1):
            a, b = pts[k], pts[k + 1]
            ga, gb = a.parameter - tgt, b.parameter - tgt
            if b.degenerate or not (ga < 0 <= gb or gb < 0 <= ga):
                continue
            w = ga / (ga - gb) if ga != gb else 1.0
            cond = (lambda size: co.fixed_parameter(size, tgt))
            r = solve_at(self.bvp, a, b, cond, w)
            if not r.ok:
                failures.append(f"branch {br.index}: the orbit at {self.parameter} = {tgt:g} "
                                f"between points {k} and {k + 1} could not be solved: {r.reason}")
                continue
            orb = self.finish(br.index, k, b.mesh, r.u, cond, failures)
            if orb is not None:
                out.append(orb)
        return out

    def finish(self, branch: int, k: int, mesh: co.Mesh, u: np.ndarray, condition,
               failures: list[str], shift: int = 0) -> Optional[TargetOrbit]:
        """Refine an orbit at the target; its multipliers, norms and simulation check."""
        L, m = mesh.L, mesh.degree
        x_e = self.equilibrium_at(self.target)
        norm = self.norm_at(self.target)
        rows = []
        best = None
        for fl, dm in self.REFINEMENTS:
            LL, mm = fl * L, m + dm
            new, r = refine_orbit(self.bvp, mesh, u, condition, LL, mm)
            if not r.ok:
                rows.append({"intervals": LL, "degree": mm, "ok": False, "reason": r.reason})
                continue
            prof, T, _ = co.unpack(new, r.u, self.bvp.n)
            val, _ = min_state_norm(prof, T, x_e, norm)
            rows.append({"intervals": LL, "degree": mm, "ok": True, "period": T,
                         "min_norm": val, "error_estimate": co.error_monitor(prof)[1]})
            best = (new, r.u)
        if best is None:
            failures.append(f"branch {branch}: the orbit at the target could not be re-solved "
                            f"on any refined mesh")
            return None
        mesh_f, u_f = best
        pt = OrbitPoint(u=u_f, mesh=mesh_f, n=self.bvp.n)
        try:
            pt.multipliers = multipliers(self.bvp, mesh_f, u_f)
        except FloquetError as exc:
            failures.append(f"branch {branch}: no multipliers for the orbit at the target: {exc}")
        _, pt.error_estimate = co.error_monitor(pt.profile)
        val, t_min = min_state_norm(pt.profile, pt.period, x_e, norm)
        valpc, _ = min_state_norm(pt.profile, pt.period, x_e, _pc_norm(norm))
        orb = TargetOrbit(branch=branch, index=k, point=pt, min_norm=val, t_min=t_min,
                          min_norm_pc=valpc, refinement=rows, shift=shift)
        sysp = self.bvp.system_at(self.target)
        if self.simulate and sysp.K and min(sysp.delays) > 0:
            orb.simulation = simulation_check(sysp, pt.profile, pt.period, pt.multipliers, norm)
        return orb

    # -- tau -> tau + j T --------------------------------------------------------------------
    def shift_check(self, at_target: list[TargetOrbit], branches: list[OrbitBranch],
                    failures: list[str]) -> int:
        """A T-periodic orbit at p' is one at p' + j T: every orbit on every branch with
        p' + j T' = target (j != 0) is an orbit at the target. Each is matched (period to
        1e-6, profile up to phase to 1e-5) with the orbits found at the target and recorded in
        their ``shift_checks``; one that matches none is added to ``at_target`` (with
        ``shift`` = j). Returns the number of those."""
        tgt = self.target
        n = self.bvp.n
        found = list(at_target)
        added = 0
        fl, dm = self.REFINEMENTS[-1]
        for br in branches:
            pts = br.points
            for k in range(len(pts) - 1):
                a, b = pts[k], pts[k + 1]
                if a.degenerate or b.degenerate:
                    continue
                for j in _crossing_shifts(a, b, tgt):
                    ga = a.parameter + j * a.period - tgt
                    gb = b.parameter + j * b.period - tgt
                    w = ga / (ga - gb) if ga != gb else 1.0
                    cond = (lambda size, j=j: co.fixed_shifted_parameter(size, j, tgt))
                    r = solve_at(self.bvp, a, b, cond, w)
                    if r.ok:
                        new, rr = refine_orbit(self.bvp, b.mesh, r.u, cond, fl * b.mesh.L,
                                               b.mesh.degree + dm)
                        if rr.ok:
                            r = rr
                    if not r.ok:
                        failures.append(f"branch {br.index}: the orbit with {self.parameter} "
                                        f"+ {j} T = {tgt:g} could not be solved: {r.reason}")
                        continue
                    mesh = new if rr.ok else b.mesh
                    prof, Tq, pq = co.unpack(mesh, r.u, n)
                    entry = {"branch": br.index, "shift": j, "parameter": pq, "period": Tq}
                    match = None
                    for orb in found:
                        if orb.branch == br.index and orb.shift == -j:
                            continue          # an image of itself
                        dT = abs(Tq - orb.period)
                        if dT > 1e-6 * orb.period:
                            continue
                        diff, _ = best_phase_difference(orb.point.profile, prof)
                        if diff <= 1e-5 * (1.0 + float(np.max(np.abs(prof.values)))):
                            match = orb
                            entry.update(period_difference=dT, profile_difference=diff)
                            break
                    if match is not None:
                        match.shift_checks.append(entry)
                        continue
                    # an orbit at the target that no branch reached there: add it
                    u0 = co.pack(prof, Tq, tgt)
                    cond_t = (lambda size: co.fixed_parameter(size, tgt))
                    rt = co.newton(self.bvp, mesh, u0, prof, [cond_t(u0.size)], maxit=20,
                                   chord=True)
                    if not rt.ok:
                        failures.append(f"branch {br.index}: the image at the target of the "
                                        f"orbit at {self.parameter} = {pq:.8g} did not solve: "
                                        f"{rt.reason}")
                        continue
                    base = co.Mesh(mesh.points, b.mesh.degree) if mesh.degree != b.mesh.degree \
                        else mesh
                    u_base = co.pack(co.unpack(mesh, rt.u, n)[0].on(base), rt.u[-2], rt.u[-1])
                    orb = self.finish(br.index, k, base, u_base, cond_t, failures, shift=j)
                    if orb is not None:
                        orb.shift_checks.append(dict(entry, period_difference=0.0,
                                                     profile_difference=0.0, source=True))
                        at_target.append(orb)
                        found.append(orb)
                        added += 1
        return added


# ----------------------------------------------------------------------------------------------
# JSON


def _cplx(values) -> list[list[float]]:
    return [[float(np.real(v)), float(np.imag(v))] for v in values]


def _num(x):
    return None if x is None or not math.isfinite(float(x)) else float(x)


def orbit_json(o: TargetOrbit) -> dict:
    """One orbit at the target: the contract's fields, then the extras."""
    pt = o.point
    mu = pt.multipliers
    return {
        "branch": o.branch, "period": o.period, "min_norm": o.min_norm,
        "unstable_multipliers": o.unstable,
        "parameter": pt.parameter, "stable": None if mu is None else mu.stable,
        "t_min": o.t_min, "min_norm_pc": o.min_norm_pc, "amplitude": o.amplitude,
        "multipliers": [] if mu is None else _cplx(mu.leading(8)),
        "trivial_multiplier_error": None if mu is None else mu.trivial_error,
        "collocation": {"intervals": pt.mesh.L, "degree": pt.mesh.degree,
                        "error_estimate": pt.error_estimate},
        "refinement": o.refinement,
        "simulation": None if o.simulation is None else o.simulation.to_json(),
        "shift": o.shift,
        "shift_checks": o.shift_checks,
    }


def branch_json(br: OrbitBranch, curve: dict, emergence: dict) -> dict:
    pts = br.points
    return {
        "branch": br.index, "hopf": br.hopf_value, "omega": br.hopf_omega,
        "direction": br.hopf_direction, "criticality": br.criticality,
        "emerges": {1: "increasing", -1: "decreasing", 0: None}[br.emerges],
        "emergence_check": emergence,
        "points": len(pts), "end": br.end, "end_kind": br.end_kind,
        "end_hopf": br.end_hopf,
        "special_points": [{"kind": sp.kind, "parameter": sp.parameter, "period": sp.period,
                            "index": sp.index,
                            "multiplier": None if sp.multiplier is None else
                            [sp.multiplier.real, sp.multiplier.imag]} for sp in br.specials],
        "failures": [{"kind": f.kind, "reason": f.reason, "parameter": f.parameter,
                      "period": f.period, "step": f.step, "after": f.after}
                     for f in br.failures],
        "rejected_steps": br.rejected, "newton_steps": br.newton_steps,
        "seconds": br.seconds,
        "curve": {"parameter": [float(p) for p in curve["parameter"]],
                  "min_norm": [float(v) for v in curve["min_norm"]],
                  "min_norm_pc": [_num(v) for v in curve["min_norm_pc"]],
                  "period": [pt.period for pt in pts],
                  "amplitude": [pt.amplitude for pt in pts],
                  "unstable": [pt.unstable for pt in pts]},
    }


def _clean(obj):
    """Plain JSON data: numpy scalars to Python numbers, non-finite floats to None (null)."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    return obj


def to_json(result: OrbitsResult) -> dict:
    """The contract's ``orbits`` and ``R_hat_LC`` and the extras of docs/bifurcation.md
    (non-finite numbers as null)."""
    st = result.settings
    return _clean({
        "orbits": [orbit_json(o) for o in result.at_target],
        "R_hat_LC": result.R_hat_LC,
        "orbit_branches": [branch_json(b, c, e) for b, c, e in
                           zip(result.branches, result.curves, result.emergence)],
        "orbit_failures": list(result.failures),
        "orbit_checks": {"shift_applicable": result.shift_applicable,
                         "unmatched_images": result.unmatched_images},
        "orbit_settings": {"intervals": st.intervals, "degree": st.degree,
                           "amplitude": st.amplitude, "step_max": st.step_max,
                           "max_points": st.max_points, "max_period": st.max_period},
        "orbit_timing": result.timing(),
    })
