"""Branches of periodic orbits from Hopf points: pseudo-arclength continuation of eq:BVP.

(Not to be confused with :mod:`roa_cli.bifurcation.branch`, which follows the equilibrium.)

Start (sec:BifApproach: orbits are tracked from their emergence): at a Hopf point (p_H,
omega, v) the constant orbit z = x_e(p_H), T = 2 pi / omega is a solution of eq:BVP, and the
branch of periodic orbits leaves it in the direction z = Re(v exp(2 pi i s)) (the critical
eigenfunction; T and p do not move to first order). The first orbit is corrected from the
predictor x_e + eps Re(v e^{2 pi i s}) with the pseudo-arclength condition along that
direction (so its amplitude is fixed near eps) and the phase condition against the predictor.

Continuation: tangent t_k from J t = 0, <t_{k-1}, t>_W = 1 (so it keeps its orientation and a
turning point in p is followed round, not stopped at); predictor u_k + ds t_k; corrector Newton
with the phase condition against the previous orbit and <t_k, u - u_pred>_W = 0. The inner
product W is int <z, z'> ds + T T' + p p'. Step control: a step is rejected (ds halved) if
Newton fails, the tangent turns by more than ``max_turn`` or the period or the parameter jump
too far; ds grows by 1.5 after easy steps (one factorisation, at most 4 chord steps) and
shrinks after hard ones.
The mesh is adapted every ``adapt_every`` points (:func:`collocation.adapted_mesh`), the
orbit re-corrected on the new mesh at fixed p.

A branch ends when p leaves the range (the last orbit is computed at the range end), the
period exceeds ``max_period`` times the Hopf period or grows by a tenth over a few orbits
while p stands still (an approach to a homoclinic orbit), the amplitude goes through zero (the
branch ends at another Hopf point: the next orbits would be the same ones half a period out of
phase), the point limit is reached, or Newton fails at the smallest step; the reason and the
place are kept.

Along the branch: Floquet multipliers at every orbit (:mod:`roa_cli.bifurcation.floquet`);
special points between neighbours: ``fold`` (dp/ds changes sign), ``period_doubling`` (a
real multiplier through -1), ``torus`` (a complex pair through the unit circle),
``branch_point`` (a real multiplier through +1 without a fold).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from roa_cli import stop
from roa_cli.bifurcation import collocation as co
from roa_cli.bifurcation.floquet import FloquetError, Multipliers, multipliers
from roa_cli.errors import RoaError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ContinuationSettings:
    """Knobs of the orbit continuation (defaults suit state variables of order 1).

    ``intervals``, ``degree``: the collocation mesh (bifurcation.collocation of the study);
    ``amplitude``: the first orbit's distance from the Hopf point (W-norm); ``step``,
    ``step_min``, ``step_max``: the pseudo-arclength step ds; ``max_points`` per branch;
    ``max_period``: end when T exceeds this multiple of the Hopf period; ``max_parameter_step``
    as a fraction of the range; ``max_turn``: largest angle (radians) between successive
    tangents; ``adapt_every``: mesh adaptation interval (0: never); ``newton_maxit``: corrector
    iterations.
    """

    intervals: int = 40
    degree: int = 4
    amplitude: float = 1.0e-2
    step: float = 0.05
    step_min: float = 1.0e-5
    step_max: float = 0.6
    max_points: int = 300
    max_period: float = 12.0
    max_parameter_step: float = 1.0 / 50.0
    max_turn: float = 0.5
    adapt_every: int = 3
    error_tol: float = 1.0e-5
    max_intervals: int = 320
    newton_maxit: int = 8
    floquet: bool = True


@dataclass
class OrbitPoint:
    """One orbit on a branch: u = [Z, T, p] on ``mesh``; ``tangent`` the branch direction
    there (same layout); ``degenerate`` for the Hopf point itself (amplitude 0, no
    multipliers); ``arclength`` from the Hopf point."""

    u: np.ndarray
    mesh: co.Mesh
    n: int
    tangent: Optional[np.ndarray] = None
    multipliers: Optional[Multipliers] = None
    iterations: int = 0
    arclength: float = 0.0
    degenerate: bool = False
    error_estimate: float = 0.0

    @property
    def parameter(self) -> float:
        return float(self.u[-1])

    @property
    def period(self) -> float:
        return float(self.u[-2])

    @property
    def profile(self) -> co.Profile:
        return co.Profile(self.mesh, self.u[:-2].reshape(self.mesh.size, self.n))

    @property
    def amplitude(self) -> float:
        """max over the nodes of ||z - mean z||_2."""
        z = self.profile
        return float(np.max(np.linalg.norm(z.values - z.mean(), axis=1)))

    @property
    def unstable(self) -> Optional[int]:
        return None if self.multipliers is None else self.multipliers.unstable_count()

    @property
    def dp_ds(self) -> float:
        return float(self.tangent[-1]) if self.tangent is not None else math.nan


@dataclass(frozen=True)
class SpecialPoint:
    """A bifurcation of the orbits between points ``index`` and ``index + 1`` of a branch,
    located at ``parameter`` (interpolated), with the multiplier(s) that crossed."""

    kind: str
    index: int
    parameter: float
    period: float
    multiplier: Optional[complex] = None


@dataclass(frozen=True)
class Failure:
    """A failure on a branch: its reason and where (parameter, period of the last good orbit,
    the step size tried, the index of the last good point); ``kind`` "newton" (the corrector)
    or "floquet" (the multipliers of an orbit could not be computed)."""

    reason: str
    parameter: float
    period: float
    step: float
    after: int
    kind: str = "newton"

    def describe(self, name: str) -> str:
        if self.kind == "floquet":
            return (f"no Floquet multipliers for orbit {self.after} ({name} = "
                    f"{self.parameter:.8g}, T = {self.period:.6g}): {self.reason}")
        return (f"Newton failed after orbit {self.after} ({name} = {self.parameter:.8g}, "
                f"T = {self.period:.6g}) with step {self.step:.3g}: {self.reason}")


@dataclass
class OrbitBranch:
    """A branch of periodic orbits from one Hopf point."""

    index: int
    parameter: str
    hopf_value: float
    hopf_omega: float
    hopf_direction: str
    points: list[OrbitPoint] = field(default_factory=list)
    specials: list[SpecialPoint] = field(default_factory=list)
    failures: list[Failure] = field(default_factory=list)
    end: str = ""
    end_kind: str = ""
    #: the index (in the list given) of the Hopf point where the branch ends, if it does
    end_hopf: Optional[int] = None
    rejected: int = 0
    newton_steps: int = 0
    newton_seconds: float = 0.0
    seconds: float = 0.0
    floquet_seconds: float = 0.0

    @property
    def hopf_period(self) -> float:
        return 2.0 * math.pi / self.hopf_omega

    @property
    def orbits(self) -> list[OrbitPoint]:
        """The points with an orbit of positive amplitude."""
        return [pt for pt in self.points if not pt.degenerate]

    @property
    def emerges(self) -> int:
        """+1 if the orbits emerge towards larger parameter values, -1 towards smaller, 0 if
        undecided (the branch never moved in p)."""
        for pt in self.orbits:
            dp = pt.parameter - self.hopf_value
            if abs(dp) > 1e-9 * max(1.0, abs(self.hopf_value)):
                return 1 if dp > 0 else -1
        return 0

    @property
    def criticality(self) -> str:
        """``subcritical``: the orbits exist where the crossing pair is stable (the
        equilibrium, if stable otherwise, is stable there); ``supercritical``: where the pair
        is unstable; from the Hopf direction and the branch's direction."""
        e = self.emerges
        if e == 0:
            return "undetermined"
        pair_stable_above = self.hopf_direction == "stabilizing"
        return "subcritical" if (e > 0) == pair_stable_above else "supercritical"

    def parameters(self) -> np.ndarray:
        return np.array([pt.parameter for pt in self.points])

    def periods(self) -> np.ndarray:
        return np.array([pt.period for pt in self.points])


# ----------------------------------------------------------------------------------------------


def hopf_start(bvp: co.PeriodicBVP, mesh: co.Mesh, x_e: np.ndarray, value: float,
               omega: float, vector: np.ndarray, weights: np.ndarray):
    """(u0, t0): the degenerate orbit at the Hopf point and the unit branch direction."""
    s = mesh.nodes
    v = np.asarray(vector, dtype=complex).reshape(-1)
    v = v / np.linalg.norm(v)
    # rotate v so its largest component is real (a fixed, reproducible phase)
    j = int(np.argmax(np.abs(v)))
    v = v * np.exp(-1j * np.angle(v[j]))
    direction = np.real(v[None, :] * np.exp(2j * np.pi * s)[:, None])
    z0 = np.broadcast_to(np.asarray(x_e, dtype=float), (mesh.size, bvp.n))
    u0 = co.pack(co.Profile(mesh, np.array(z0)), 2.0 * math.pi / omega, value)
    t0 = np.concatenate((direction.ravel(), [0.0, 0.0]))
    t0 /= math.sqrt(float(t0 @ (weights * t0)))
    return u0, t0


def _arclength_condition(t: np.ndarray, weights: np.ndarray, u_pred: np.ndarray):
    row = weights * t
    return row, float(row @ u_pred)


def _remesh(vec: np.ndarray, old: co.Mesh, new: co.Mesh, n: int) -> np.ndarray:
    prof = co.Profile(old, vec[:-2].reshape(old.size, n)).on(new)
    return np.concatenate((prof.values.ravel(), vec[-2:]))


class _Runner:
    """The continuation loop of one branch (see the module docstring)."""

    def __init__(self, bvp, branch: OrbitBranch, settings: ContinuationSettings,
                 lo: float, hi: float, *, progress: Optional[Callable] = None,
                 hopf_points: Sequence = (), save: Optional[Callable] = None):
        #: ``save(branch, state)``: keep the branch so far and the loop's state (a dict),
        #: every SAVE_EVERY seconds; :meth:`resume` continues from them bit for bit
        self.save = save
        self.hopf_points = list(hopf_points)
        self.bvp = bvp
        self.branch = branch
        self.st = settings
        self.lo, self.hi = lo, hi
        self.progress = progress
        self.n = bvp.n

    def newton(self, mesh, u0, ref, conds, maxit=None):
        r = co.newton(self.bvp, mesh, u0, ref, conds, maxit=maxit or self.st.newton_maxit,
                      chord=True)
        self.branch.newton_steps += r.iterations
        self.branch.newton_seconds += r.seconds
        return r

    def floquet(self, pt: OrbitPoint) -> None:
        if not self.st.floquet:
            return
        t0 = time.perf_counter()
        try:
            pt.multipliers = multipliers(self.bvp, pt.mesh, pt.u)
        except FloquetError as exc:
            log.warning("branch %d: no multipliers at %s = %.6g: %s", self.branch.index,
                        self.branch.parameter, pt.parameter, exc)
            self.branch.failures.append(Failure(str(exc), pt.parameter, pt.period, 0.0,
                                                len(self.branch.points), kind="floquet"))
        self.branch.floquet_seconds += time.perf_counter() - t0

    def run(self, x_e: np.ndarray, vector: np.ndarray) -> OrbitBranch:
        st, br, bvp = self.st, self.branch, self.bvp
        t_start = self.t_start = time.perf_counter()
        mesh = co.Mesh.uniform(st.intervals, st.degree)
        W = co.weight_vector(mesh, self.n)
        u0, t0 = hopf_start(bvp, mesh, x_e, br.hopf_value, br.hopf_omega, vector, W)
        br.points.append(OrbitPoint(u=u0, mesh=mesh, n=self.n, tangent=t0, degenerate=True))
        # the first orbit: amplitude fixed along the critical direction
        u_pred = u0 + st.amplitude * t0
        ref = co.unpack(mesh, u_pred, self.n)[0]
        r = self.newton(mesh, u_pred, ref, [_arclength_condition(t0, W, u_pred)],
                        maxit=max(st.newton_maxit, 15))
        if not r.ok:
            br.failures.append(Failure(r.reason, br.hopf_value, br.hopf_period, st.amplitude,
                                       0))
            br.end = "no periodic orbit could be started at the Hopf point: " + r.reason
            br.end_kind = "failure"
            br.seconds = time.perf_counter() - t_start
            return br
        try:
            t1 = co.tangent(bvp, mesh, r.u, co.unpack(mesh, r.u, self.n)[0], t0, W,
                            factor=r.factor)
        except co.CollocationError as exc:
            br.end, br.end_kind = f"singular start: {exc}", "failure"
            br.failures.append(Failure(str(exc), br.hopf_value, br.hopf_period, st.amplitude, 0))
            br.seconds = time.perf_counter() - t_start
            return br
        first = OrbitPoint(u=r.u, mesh=mesh, n=self.n, tangent=t1, iterations=r.iterations,
                           arclength=st.amplitude)
        self.floquet(first)
        br.points.append(first)
        self._loop(W, st.step, 0, br.points[-1].amplitude)
        return self._done(t_start)

    def resume(self, state: dict) -> OrbitBranch:
        """Continue a branch saved by ``save`` (its points and ``state``, the loop's step size,
        steps since the last mesh adaptation and peak amplitude): the weights are those of the
        last point's mesh, as in the loop."""
        t_start = self.t_start = time.perf_counter() - float(state["seconds"])
        W = co.weight_vector(self.branch.points[-1].mesh, self.n)
        self._loop(W, float(state["ds"]), int(state["since_adapt"]), float(state["peak"]))
        return self._done(t_start)

    def _done(self, t_start: float) -> OrbitBranch:
        br = self.branch
        br.seconds = time.perf_counter() - t_start
        log.info("orbit branch %d from %s = %.6g: %d orbits, %s (%.2f s, %d Newton steps)",
                 br.index, br.parameter, br.hopf_value, len(br.points) - 1, br.end,
                 br.seconds, br.newton_steps)
        return br

    def _loop(self, W: np.ndarray, ds: float, since_adapt: int, peak: float) -> None:
        st, br, bvp, n = self.st, self.branch, self.bvp, self.n
        span = self.hi - self.lo
        dp_max = st.max_parameter_step * span if span > 0 else math.inf
        saved, t0 = len(br.points), time.perf_counter()
        while True:
            stop.checkpoint()        # a signal stops here (the points since the last save go)
            if self.save is not None and len(br.points) > saved and \
                    time.perf_counter() - t0 >= SAVE_EVERY:
                t0, saved = time.perf_counter(), len(br.points)
                self.save(br, {"ds": ds, "since_adapt": since_adapt, "peak": peak,
                               "seconds": t0 - self.t_start})
            cur = br.points[-1]
            if len(br.points) - 1 >= st.max_points:
                br.end, br.end_kind = f"point limit ({st.max_points}) reached", "limit"
                return
            mesh, u, t = cur.mesh, cur.u, cur.tangent
            u_pred = u + ds * t
            ref = cur.profile
            at_end = None
            if not (self.lo <= u_pred[-1] <= self.hi):
                at_end = self.hi if u_pred[-1] > self.hi else self.lo
                conds = [co.fixed_parameter(u.size, at_end)]
            else:
                conds = [_arclength_condition(t, W, u_pred)]
            r = self.newton(mesh, u_pred, ref, conds)
            ok = r.ok
            why = r.reason
            if ok:
                dT = abs(r.u[-2] - u[-2]) / u[-2]
                dp = abs(r.u[-1] - u[-1])
                if dT > 0.2:
                    ok, why = False, f"period jumped by {100 * dT:.0f}%"
                elif dp > dp_max * 1.5 and at_end is None:
                    ok, why = False, f"parameter jumped by {dp:.3g}"
            if ok:
                try:
                    t_new = co.tangent(bvp, mesh, r.u, co.unpack(mesh, r.u, n)[0], t, W,
                                       factor=r.factor)
                except co.CollocationError as exc:
                    ok, why = False, str(exc)
            if ok and at_end is None:
                turn = math.acos(max(-1.0, min(1.0, float(t @ (W * t_new)))))
                if turn > st.max_turn and ds > st.step_min * 4:
                    ok, why = False, f"the tangent turned by {turn:.2f} rad"
            if not ok:
                br.rejected += 1
                ds *= 0.5
                if ds < st.step_min:
                    fail = Failure(why, cur.parameter, cur.period, 2 * ds, len(br.points) - 1)
                    br.failures.append(fail)
                    br.end = fail.describe(br.parameter)
                    br.end_kind = "failure"
                    log.warning("orbit branch %d: %s", br.index, br.end)
                    return
                continue
            new = OrbitPoint(u=r.u, mesh=mesh, n=n, tangent=t_new, iterations=r.iterations,
                             arclength=cur.arclength + ds)
            if not cur.degenerate and _through_zero(cur, new):
                self._end_at_hopf(cur, new)
                return
            since_adapt += 1
            if st.adapt_every and since_adapt >= st.adapt_every and at_end is None:
                since_adapt = 0
                new = self._adapt(new) or new
                W = co.weight_vector(new.mesh, n)
            _, new.error_estimate = co.error_monitor(new.profile)
            self.floquet(new)
            br.points.append(new)
            self._specials()
            if self.progress is not None:
                self.progress(br, new)
            taken = ds
            if _easy(r):
                ds = min(st.step_max, 1.5 * ds)
            elif _hard(r):
                ds *= 0.7
            moved = abs(new.parameter - cur.parameter)
            if moved > 0:             # p should move by at most dp_max per step
                ds = min(ds, taken * dp_max / moved)
            ds = max(ds, st.step_min)
            amp = new.amplitude
            peak = max(peak, amp)
            if at_end is not None:
                br.end = f"reached the end of the range, {br.parameter} = {at_end:g}"
                br.end_kind = "range"
                return
            if new.period > st.max_period * br.hopf_period:
                br.end = (f"the period grew beyond {st.max_period:g} times the Hopf period "
                          f"(T = {new.period:.4g} at {br.parameter} = {new.parameter:.6g}): "
                          f"approaching a homoclinic orbit or a rotation")
                br.end_kind = "period"
                return
            last = br.points[-HOMOCLINIC_POINTS:]
            if len(last) == HOMOCLINIC_POINTS and not last[0].degenerate:
                ps = [pt.parameter for pt in last]
                if (last[-1].period > HOMOCLINIC_GROWTH * last[0].period and
                        max(ps) - min(ps) < HOMOCLINIC_DP * max(1.0, span)):
                    br.end = (f"the period grows ({last[0].period:.4g} -> {new.period:.4g}) "
                              f"while {br.parameter} stays at {new.parameter:.8g}: "
                              f"approaching a homoclinic orbit there")
                    br.end_kind = "homoclinic"
                    return
            if peak > 8 * st.amplitude and amp < 0.7 * st.amplitude:
                br.end = (f"the amplitude returned to zero near {br.parameter} = "
                          f"{new.parameter:.8g} (T = {new.period:.6g}): the branch ends at a "
                          f"Hopf point")
                br.end_kind = "hopf"
                return

    def _refine_fold(self, a: OrbitPoint, b: OrbitPoint, tol: float = 1e-10):
        """(p, T) at the turning point between a and b: the orbit at arclength sigma from a
        (corrector on the hyperplane <t_a, u - (u_a + sigma t_a)> = 0) whose tangent has
        dp/ds = 0, by regula falsi (Illinois) on sigma; None if a solve fails."""
        mesh, W, n = a.mesh, co.weight_vector(a.mesh, self.n), self.n
        ref = a.profile

        def at(sigma):
            u_pred = a.u + sigma * a.tangent
            r = self.newton(mesh, u_pred, ref, [_arclength_condition(a.tangent, W, u_pred)])
            if not r.ok:
                return None
            t = co.tangent(self.bvp, mesh, r.u, co.unpack(mesh, r.u, n)[0], a.tangent, W,
                           factor=r.factor)
            return float(t[-1]), r.u

        lo, hi = 0.0, b.arclength - a.arclength
        f_lo, f_hi = a.dp_ds, b.dp_ds
        u_best = None
        side = 0
        try:
            for _ in range(40):
                sigma = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
                got = at(sigma)
                if got is None:
                    return None
                f, u_best = got
                if abs(f) <= tol or hi - lo <= tol * max(1.0, hi):
                    break
                if (f > 0) == (f_lo > 0):
                    lo, f_lo = sigma, f
                    if side == -1:
                        f_hi /= 2.0
                    side = -1
                else:
                    hi, f_hi = sigma, f
                    if side == 1:
                        f_lo /= 2.0
                    side = 1
        except co.CollocationError:
            return None
        return (float(u_best[-1]), float(u_best[-2])) if u_best is not None else None

    def _end_at_hopf(self, a: OrbitPoint, b: OrbitPoint) -> None:
        """The branch went through amplitude 0 between a and b: it ends at a Hopf point (the
        orbit b is a orbit of the branch before it, half a period out of phase)."""
        br = self.branch
        # near a Hopf point p - p_H and T - T_H grow like amplitude^2: extrapolate from the
        # two orbits before the crossing to amplitude 0
        pts = [pt for pt in br.points if not pt.degenerate]
        c = pts[-2] if len(pts) >= 2 else a
        e1, e2 = a.amplitude ** 2, c.amplitude ** 2
        if e2 > e1:
            w = e1 / (e2 - e1)
            p_est = a.parameter - w * (c.parameter - a.parameter)
            T_est = a.period - w * (c.period - a.period)
        else:
            p_est, T_est = 0.5 * (a.parameter + b.parameter), 0.5 * (a.period + b.period)
        sp = abs(a.parameter - p_est) + abs(b.parameter - a.parameter) + \
            1e-9 * max(1.0, abs(p_est))
        sT = abs(a.period - T_est) + abs(b.period - a.period) + 1e-9 * T_est
        best, score = None, math.inf
        for j, h in enumerate(self.hopf_points):
            ep = abs(h.value - p_est) / sp
            eT = abs(2.0 * math.pi / h.omega - T_est) / sT
            if ep <= 1.0 and eT <= 1.0 and ep + eT < score:
                best, score = j, ep + eT
        where = (f"between {br.parameter} = {a.parameter:.8g} and {b.parameter:.8g} "
                 f"(T = {a.period:.6g})")
        if best is None:
            br.end = f"the amplitude went through zero {where}: the branch ends at the equilibrium"
        else:
            h = self.hopf_points[best]
            br.end_hopf = best
            br.end = (f"the branch ends at the Hopf point {br.parameter} = {h.value:.8g} "
                      f"(omega = {h.omega:.6g}): the amplitude went through zero {where}")
        br.end_kind = "hopf"

    def _adapt(self, pt: OrbitPoint) -> Optional[OrbitPoint]:
        """The orbit re-solved at its p on a mesh adapted to it (None: keep the old one)."""
        st = self.st
        L = pt.mesh.L
        _, err = co.error_monitor(pt.profile)
        if err > st.error_tol and 2 * L <= st.max_intervals:
            L *= 2
        elif err < st.error_tol / 50 and L // 2 >= st.intervals:
            L //= 2
        mesh = co.adapted_mesh(pt.profile, intervals=L)
        u = _remesh(pt.u, pt.mesh, mesh, self.n)
        ref = co.unpack(mesh, u, self.n)[0]
        r = self.newton(mesh, u, ref, [co.fixed_parameter(u.size, pt.parameter)])
        if not r.ok:
            log.info("mesh adaptation at %s = %.6g failed (%s); keeping the mesh",
                     self.branch.parameter, pt.parameter, r.reason)
            return None
        W = co.weight_vector(mesh, self.n)
        t_prev = _remesh(pt.tangent, pt.mesh, mesh, self.n)
        try:
            t_new = co.tangent(self.bvp, mesh, r.u, co.unpack(mesh, r.u, self.n)[0], t_prev, W,
                               factor=r.factor)
        except co.CollocationError:
            return None
        return OrbitPoint(u=r.u, mesh=mesh, n=self.n, tangent=t_new,
                          iterations=pt.iterations, arclength=pt.arclength)

    def _specials(self) -> None:
        br = self.branch
        a, b = br.points[-2], br.points[-1]
        k = len(br.points) - 2
        if not a.degenerate and a.dp_ds * b.dp_ds < 0:
            est = _fold_location(a, b)
            noise = FOLD_NOISE * max(1.0, abs(self.hi - self.lo), abs(est))
            # a turning point by less than the noise of p (a branch standing vertical in p,
            # near a homoclinic orbit) is no fold
            if max(abs(est - a.parameter), abs(est - b.parameter)) > noise:
                where = self._refine_fold(a, b)
                if where is None:
                    where = (est, 0.5 * (a.period + b.period))
                br.specials.append(SpecialPoint("fold", k, where[0], where[1]))
        if a.multipliers is None or b.multipliers is None:
            return
        for kind, mu_a, mu_b in _crossings(a.multipliers, b.multipliers):
            if kind == "fold":
                if any(s.kind == "fold" and s.index == k for s in br.specials):
                    continue          # already reported from the parameter
                kind = "branch_point"
            ra, rb = abs(mu_a) - 1.0, abs(mu_b) - 1.0
            w = ra / (ra - rb) if ra != rb else 0.5
            br.specials.append(SpecialPoint(
                kind, k, a.parameter + w * (b.parameter - a.parameter),
                a.period + w * (b.period - a.period), complex(mu_a + w * (mu_b - mu_a))))


def _easy(r: co.NewtonResult) -> bool:
    """A corrector that needed one factorisation and few chord steps (the predictor was
    within the quadratic range of a full Newton that takes at most 3 steps): ds may grow."""
    return r.factorizations <= 1 and r.iterations <= 4


def _hard(r: co.NewtonResult) -> bool:
    """A corrector that needed 3 or more factorisations or 8 steps (as a full Newton with 6
    or more steps): ds shrinks."""
    return r.factorizations >= 3 or r.iterations >= 8


def _through_zero(a: OrbitPoint, b: OrbitPoint, samples: int = 256) -> bool:
    """The oscillation z - mean z changed sign between two phase-aligned orbits (the branch
    crossed the equilibrium branch: a Hopf point)."""
    da = a.profile.samples(samples) - a.profile.mean()
    db = b.profile.samples(samples) - b.profile.mean()
    return float(np.sum(da * db)) < 0.0


def _fold_location(a: OrbitPoint, b: OrbitPoint) -> float:
    """The extremum of p between two points where dp/ds changes sign: the cubic Hermite
    interpolant of p(s) from p and dp/ds (the tangents' p components) at both ends."""
    h = b.arclength - a.arclength
    p0, p1, m0, m1 = a.parameter, b.parameter, a.dp_ds * h, b.dp_ds * h
    # p(u) = h00 p0 + h10 m0 + h01 p1 + h11 m1, u in [0, 1]; p'(u) = c2 u^2 + c1 u + c0
    c2 = 6 * p0 + 3 * m0 - 6 * p1 + 3 * m1
    c1 = -6 * p0 - 4 * m0 + 6 * p1 - 2 * m1
    c0 = m0
    roots = np.roots([c2, c1, c0]) if abs(c2) > 1e-300 else np.array([-c0 / c1])
    roots = [float(r.real) for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and
             -1e-9 <= r.real <= 1 + 1e-9]
    if not roots:
        return float(max(p0, p1) if m0 > 0 else min(p0, p1))
    u = min(roots, key=lambda r: abs(r - 0.5))
    h00, h10 = 2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u
    h01, h11 = -2 * u ** 3 + 3 * u ** 2, u ** 3 - u ** 2
    return float(h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1)


#: a turning point that moves p by less than this (relative to the range) is noise
FOLD_NOISE = 1.0e-7
#: homoclinic approach: over HOMOCLINIC_POINTS orbits the period grows by HOMOCLINIC_GROWTH
#: while p moves by less than HOMOCLINIC_DP (relative to the range)
HOMOCLINIC_POINTS = 6
#: seconds between two saves of a branch in progress (``continue_from_hopf(save=...)``)
SAVE_EVERY = 10.0
HOMOCLINIC_GROWTH = 1.1
HOMOCLINIC_DP = 1.0e-6

#: a crossing multiplier within this angle (radians) of the real axis is real
REAL_ANGLE = 0.02


def _classify(mu: complex) -> str:
    angle = abs(math.atan2(mu.imag, mu.real))
    if angle <= REAL_ANGLE:
        return "fold"
    if angle >= math.pi - REAL_ANGLE:
        return "period_doubling"
    return "torus"


def _crossings(a: Multipliers, b: Multipliers) -> list[tuple[str, complex, complex]]:
    """The multipliers that crossed the unit circle between two orbits: (kind, before,
    after), one entry per real multiplier or complex pair.

    The change of the unstable count says how many crossed; they are the unstable ones closest
    to the circle on the side that has more, each paired with the nearest multiplier on the
    other side. A real pair of multipliers that meet and split (a numerically complex pair
    next to the real axis) counts as real."""
    na, nb = a.unstable_count(), b.unstable_count()
    if na == nb:
        return []
    more, less = (a, b) if na > nb else (b, a)
    mu_m = more.nontrivial()
    mu_l = less.nontrivial()
    cand = mu_m[np.abs(mu_m) > 1.0 + 1e-6]
    cand = cand[np.argsort(np.abs(cand))][:abs(na - nb)]
    out = []
    used = set()
    for mu in cand:
        if mu.imag < 0 and _classify(mu) == "torus":
            continue                  # the conjugate of a pair reported once
        j = int(np.argmin(np.abs(mu_l - mu))) if mu_l.size else -1
        other = complex(mu_l[j]) if j >= 0 else complex(mu / abs(mu))
        if j in used:
            continue
        used.add(j)
        before, after = (mu, other) if more is a else (other, mu)
        out.append((_classify(complex(mu)), complex(before), complex(after)))
    return out


def continue_from_hopf(bvp: co.PeriodicBVP, hopf, x_e: np.ndarray, *, lo: float, hi: float,
                       index: int = 0,
                       settings: ContinuationSettings = ContinuationSettings(),
                       progress: Optional[Callable] = None, hopf_points: Sequence = (),
                       save: Optional[Callable] = None, partial=None) -> OrbitBranch:
    """The branch of periodic orbits from ``hopf`` (a :class:`roa_cli.bifurcation.hopf.HopfPoint`,
    or any object with value, omega, vector, direction) followed within [lo, hi].

    ``x_e``: the equilibrium at the Hopf point; ``index``: the branch's number (the Hopf
    point's in the list); ``hopf_points``: all Hopf points (to name the one where the branch
    ends, if it does); ``progress(branch, point)`` after each orbit; ``save(branch, state)``
    keeps the branch so far now and then (_Runner), and ``partial``, such a (branch, state),
    is continued instead of starting at the Hopf point."""
    branch = OrbitBranch(index=index, parameter=bvp.parameter, hopf_value=float(hopf.value),
                         hopf_omega=float(hopf.omega), hopf_direction=str(hopf.direction))
    if partial is not None:
        branch = partial[0]
    try:
        runner = _Runner(bvp, branch, settings, lo, hi, progress=progress,
                         hopf_points=hopf_points, save=save)
        if partial is not None:
            return runner.resume(partial[1])
        return runner.run(x_e, hopf.vector)
    except RoaError as exc:         # anything the system raises on the way is reported
        branch.end = f"stopped: {exc}"
        branch.end_kind = "failure"
        cur = branch.points[-1] if branch.points else None
        branch.failures.append(Failure(str(exc), cur.parameter if cur else branch.hopf_value,
                                       cur.period if cur else branch.hopf_period, 0.0,
                                       len(branch.points) - 1))
        return branch
