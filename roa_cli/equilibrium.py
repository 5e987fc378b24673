"""The equilibrium of interest x_e, and the system in deviation coordinates y = x - x_e.

One convention for every command (docs/study-format.md, "Coordinates"): a study's families
give the deviation phi - x_e of an initial function from x_e, so p = 0 is the equilibrium;
norms, r(t), thresholds and verdicts measure ||x_t - x_e||; stored trajectories are deviations.
The paper states everything for x_e = 0 (sec:SimApproach); simulating y' = f(y + x_e, ...) is
the shift that makes any study such a system, so a study and the same study shifted by hand
give the same bounds to rounding.

x_e comes from ``system.equilibrium``: exact values (checked: Newton from them must not move
them beyond rounding), ``{guess: ...}`` (Newton refines it), or nothing (Newton from 0). The
values are expressions of parameters and constants, so they are re-evaluated wherever the
parameters change (sweep, bifurcation).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Mapping, Optional

import numpy as np

from roa_cli.errors import StudyError

log = logging.getLogger(__name__)

#: exact values are accepted as given when ||f(x)|| <= GIVEN_RES (1 + max|x|), and refined by
#: Newton when that moves them by at most GIVEN_MOVE (1 + max|x|) (rounding in the study text)
GIVEN_RES = 1.0e-11
GIVEN_MOVE = 1.0e-6


@dataclass(frozen=True)
class EquilibriumPoint:
    """x_e (n,) and how it was obtained.

    ``how``: ``given`` (the study's exact values), ``refined`` (the study's values corrected
    by Newton within rounding), ``guess`` (Newton from the study's guess), ``default`` (Newton
    from 0: no equilibrium in the study). ``start``: the study's values or guess (zeros for
    ``default``); ``residual``: ||f(x_e, ..., x_e)||_2."""

    x: np.ndarray
    how: str
    start: np.ndarray
    residual: float
    states: tuple[str, ...] = ()
    stability: Optional["LocalStability"] = None

    @property
    def is_zero(self) -> bool:
        return not np.any(self.x)

    def text(self) -> str:
        """``x1 = 0, x2 = 1.91501`` with the study's state names."""
        return ", ".join(f"{s} = {v:.10g}" for s, v in zip(self.states, self.x))

    def to_json(self) -> dict:
        return {"x_e": [float(v) for v in self.x], "how": self.how,
                "start": [float(v) for v in self.start], "residual": float(self.residual),
                "coordinates": "deviation from x_e",
                "stability": None if self.stability is None else self.stability.to_json()}


@dataclass(frozen=True)
class LocalStability:
    """The rightmost characteristic roots of the linearisation at x_e (docs/bifurcation.md).

    ``unstable``: roots with Re > 0 (with multiplicity); ``rightmost``: the rightmost root
    (None: none found, e.g. a pure delay equation without roots in the searched region)."""

    unstable: int
    rightmost: Optional[complex]

    @property
    def stable(self) -> bool:
        """Exponentially stable: every root in the open left half-plane."""
        return self.rightmost is None or self.rightmost.real < 0.0

    def root_text(self) -> str:
        lam = self.rightmost
        if lam is None:
            return "no characteristic root found"
        return f"{lam.real:.4g} {'+' if lam.imag >= 0 else '-'} {abs(lam.imag):.4g}i"

    def decide_time(self, start: float, below: float, tau_max: float) -> Optional[float]:
        """About how long a perturbation of size ``start`` takes to fall below ``below``
        at the rate of the rightmost root, plus one delay window (r(t) is a segment norm);
        None where that rate is not a decay."""
        if self.rightmost is None or not self.rightmost.real < 0.0 or not start > below:
            return None
        return float(np.log(start / below) / -self.rightmost.real + tau_max)

    def to_json(self) -> dict:
        lam = self.rightmost
        return {"stable": self.stable, "unstable_roots": self.unstable,
                "rightmost": None if lam is None else [lam.real, lam.imag]}


def local_stability(system, x: np.ndarray) -> Optional[LocalStability]:
    """The stability of the equilibrium x (n,) of the (unshifted) ``system``; None (logged)
    where the linearisation is not finite there (the rhs is not differentiable at x)."""
    from roa_cli.bifurcation.equilibria import linearise
    from roa_cli.bifurcation.roots import RootError, rightmost_roots

    try:
        roots = rightmost_roots(linearise(system, x), 2)
    except RootError as exc:
        log.warning("the stability of x_e is unknown: %s (the rhs is not differentiable "
                    "there)", exc)
        return None
    lam = complex(roots.roots[0]) if roots.roots.size else None
    return LocalStability(int(roots.unstable_count()), lam)


def _start(spec, system) -> np.ndarray:
    """The study's equilibrium values (or guess) at ``system``'s parameter values."""
    if spec.equilibrium is None:
        return np.zeros(system.n)
    if spec.equilibrium_nodes is None or not system.overrides:
        return np.asarray(spec.equilibrium, dtype=float)
    from roa_cli.expr.compile import evaluate_constant

    return np.array([evaluate_constant(node, system.values) for node in spec.equilibrium_nodes])


def resolve(spec, system, where: Optional[Mapping] = None,
            start: Optional[np.ndarray] = None, follow: bool = False) -> EquilibriumPoint:
    """x_e of the SystemSpec ``spec`` for the compiled (unshifted) ``system``.

    ``start`` replaces the study's values as Newton's start; ``follow``: exact values that
    are not an equilibrium at ``system``'s parameters (a sweep value) start Newton instead of
    being refused. ``where`` (file/line/key) goes into the StudyError raised when there is no
    equilibrium there or exact values are not one."""
    from roa_cli.bifurcation.equilibria import newton

    where = dict(where or {"key": "system.equilibrium"})
    states = system.states
    names = ", ".join(states)
    x0 = _start(spec, system) if start is None else np.asarray(start, dtype=float)
    with np.errstate(all="ignore"):
        res0 = float(np.linalg.norm(system.equilibrium_residual(x0[None, :])[0]))
    exact = spec.equilibrium is not None and not spec.equilibrium_guess and start is None
    scale = 1.0 + float(np.max(np.abs(x0)))
    if exact and res0 <= GIVEN_RES * scale:
        return EquilibriumPoint(x0.copy(), "given", x0, res0, states)
    x, ok, res = newton(system, x0[None, :])
    if not ok[0]:
        what = ("the study's equilibrium" if exact else
                "Newton from the guess" if spec.equilibrium_guess else
                "Newton from the start" if start is not None else
                f"Newton from {names} = 0 (the study gives no equilibrium)")
        raise StudyError(f"no equilibrium found: {what} [{_vec(x0)}] ended at residual "
                         f"{res[0]:.3g} with {_named(states, x[0])}; give a nearby start as "
                         f"`equilibrium: {{guess: [...]}}`", **where) from None
    x = np.where(np.abs(x[0]) < 1e-15 * scale, 0.0, x[0])
    if exact:
        moved = float(np.max(np.abs(x - x0)))
        if follow and moved > GIVEN_MOVE * scale:
            return EquilibriumPoint(x, "guess", x0, float(res[0]), states)
        if moved > GIVEN_MOVE * scale:
            raise StudyError(
                f"[{_vec(x0)}] is not an equilibrium (||f|| = {res0:.3g}); Newton from it "
                f"converges to {_named(states, x)} (moved by {moved:.3g}). Write those values, "
                f"or `equilibrium: {{guess: [{_vec(x0)}]}}` to start Newton there", **where)
        return EquilibriumPoint(x, "refined", x0, float(res[0]), states)
    how = "guess" if spec.equilibrium_guess or start is not None else "default"
    return EquilibriumPoint(x, how, x0, float(res[0]), states)


def deviation_system(study_or_spec, overrides: Optional[Mapping[str, float]] = None, *,
                     where: Optional[Mapping] = None, start: Optional[np.ndarray] = None):
    """(system in deviation coordinates, EquilibriumPoint with its stability) for a Study or
    a SystemSpec at the given parameter overrides: the compiled y' = f(y + x_e, y(t - tau) +
    x_e, ...), which is the study's own system (no shift at all) when x_e = 0."""
    from roa_cli.system import compile_system

    spec = getattr(study_or_spec, "system", study_or_spec)
    if where is None and hasattr(study_or_spec, "where"):
        where = study_or_spec.where("system.equilibrium")
    base = compile_system(spec, overrides)
    point = resolve(spec, base, where, start)
    point = replace(point, stability=local_stability(base, point.x))
    if point.is_zero:
        return base, point
    return compile_system(spec, overrides, shift=point.x), point


def _vec(x) -> str:
    return ", ".join(f"{v:.10g}" for v in np.asarray(x, dtype=float))


def _named(states, x) -> str:
    return ", ".join(f"{s} = {float(v)!r}" for s, v in zip(states, x))


#: ``t_end: auto`` allows this many times the estimated time to decide, and at most T_AUTO_MAX
T_AUTO_FACTOR = 2.0
T_AUTO_MAX = 1.0e6


def solver_overrides(solver, x_e: EquilibriumPoint, tau_max: float,
                     overrides: Optional[Mapping] = None) -> dict:
    """``overrides`` with t_end resolved for ``solver.t_end_auto`` (unless given): twice the
    time the rightmost root at x_e needs to take a deviation of size escaped_above below
    converged_below (LocalStability.decide_time), a multiple of output_step, at least
    20 tau_max; the study's fallback t_end where x_e has no decay rate."""
    out = dict(overrides or {})
    if not getattr(solver, "t_end_auto", False) or out.get("t_end"):
        return out
    stab = x_e.stability
    need = None if stab is None else stab.decide_time(solver.escaped_above,
                                                      solver.converged_below, tau_max)
    if need is None:
        return out
    dt = solver.output_step
    t = min(max(T_AUTO_FACTOR * need, 20.0 * tau_max, dt), T_AUTO_MAX)
    out["t_end"] = float(f"{np.ceil(t / dt - 1e-9) * dt:.12g}")
    return out
