"""R1: is one given initial function attracted? (``roa test``)

The user writes phi per state as an expression of theta in [-tau_max, 0] and the study's
parameters and constants (the same whitelist as a family's ``phi``; states not given are 0).
It becomes a family without parameters (roa_cli.families), so its norm is the exact
||phi||_X of roa_cli.norms and the engine integrates its exact cubic Hermite table, with the
study's solver settings and verdict rules (sec:SimApproach, eq:hat_D_X_numerical). The
best known bound comes from a run file (roa_cli.report.bounds); the figure of ``--plot`` is
roa_cli.report.figures.plot_probe.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from roa_cli.errors import InputError


@dataclass
class ProbeResult:
    """The verdict of one initial function and how its norm compares to the best bound."""

    phi: dict[str, str]
    norm: float
    verdict: str
    t_decided: float
    reason: str
    steps: int
    seconds: float
    trajectory: object                 # roa_cli.dde.solve.Trajectory
    theta: np.ndarray                  # (J,) the initial function on [-tau_max, 0] ...
    phi_values: np.ndarray             # (J, n) ... for plots
    best: Optional[dict] = None        # {"R_hat", "source", "name"} from a run file
    x_e: object = None                 # roa_cli.equilibrium.EquilibriumPoint
    absolute: bool = False             # phi was given as the state, not as x - x_e
    #: phi has values outside system.domain: not an initial condition of the model, so it
    #: bounds nothing (roa_cli.scan.admissible); None without a domain
    outside_domain: Optional[bool] = None

    @property
    def converged(self) -> bool:
        return self.verdict == "converged"

    @property
    def below_best(self) -> Optional[bool]:
        if self.best is None or self.best.get("R_hat") is None:
            return None
        return bool(self.norm < self.best["R_hat"])

    @property
    def new_bound(self) -> bool:
        """Non-convergent with a norm below the best known bound: a smaller upper bound."""
        return bool(self.below_best and self.verdict in ("diverged", "escaped")
                    and not self.outside_domain)

    def to_json(self) -> dict:
        return {"converged": self.converged, "verdict": self.verdict, "norm": self.norm,
                "t_decided": self.t_decided, "reason": self.reason, "phi": self.phi,
                "best_bound": self.best, "below_best_bound": self.below_best,
                "new_bound": self.new_bound, "outside_domain": self.outside_domain,
                "steps": self.steps,
                "x_e": None if self.x_e is None else [float(v) for v in self.x_e.x],
                "phi_is": "state" if self.absolute else "deviation from x_e",
                "x_e_stability": None if self.x_e is None or self.x_e.stability is None
                else self.x_e.stability.to_json(),
                "seconds": round(self.seconds, 3)}


def parse_phi(study, items: Sequence[str], absolute: bool = False):
    """``["x1=EXPR", "x2=EXPR"]`` -> a FamilySpec without parameters (missing states are 0).

    ``absolute``: each given EXPR is the state itself, so its deviation EXPR - x_e is built
    with a placeholder for x_e that :func:`probe` fills in once x_e is known."""
    from roa_cli.expr.nodes import Bin, Num, Sym
    from roa_cli.system import shift_symbol
    from roa_cli.expr.parse import Scope, parse_expression, suggestion
    from roa_cli.study.schema import FamilySpec

    states = study.system.states
    given: dict[str, tuple] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if not sep or not name or not text:
            raise InputError(f"expected STATE=EXPR, got {item!r}", key="--phi")
        if name not in states:
            raise InputError(f"'{name}' is not a state{suggestion(name, list(states))} (the "
                             f"study's states: {', '.join(states)})", key="--phi")
        if name in given:
            raise InputError(f"state '{name}' given twice", key=f"--phi {name}")
        scope = Scope(states=states,
                      values=tuple(study.system.parameters) +
                      tuple(n for n, _ in study.system.constants),
                      variables=("theta",), allow_states=False)
        tree = parse_expression(text, scope, where={"key": f"--phi {name}"})
        if absolute:
            tree = Bin("-", tree, Sym(shift_symbol(name)))
        given[name] = (tree, text)
    if not given:
        raise InputError("give the initial function with --phi STATE=EXPR (one per state)",
                         key="--phi")
    phi = tuple(given[s][0] if s in given else Num(0.0) for s in states)
    text = tuple(given[s][1] if s in given else "0" for s in states)
    return FamilySpec(name="test", params=(), phi=phi, phi_text=text)


def best_bound(run_path: str, study) -> Optional[dict]:
    """The combined R_hat of a run file of the same study (roa_cli.report.bounds)."""
    from roa_cli.errors import StoreMismatchError
    from roa_cli.report.bounds import collect
    from roa_cli.store.runfile import read_run
    from roa_cli.store.runfile import study_conflicts

    with read_run(run_path) as f:
        conflicts = study_conflicts(f, study)
        if conflicts:
            raise StoreMismatchError("the run file holds results of another study "
                                     f"({f.attrs.get('study_name', '?')!s}): "
                                     f"{'; '.join(conflicts)}; its bounds do not apply to "
                                     "this one", file=run_path)
        table = collect(f)
        b = table.best()
        if b is None:
            return _sweep_bound(f, study, run_path)
    return {"R_hat": b.value, "source": b.source, "name": b.name, "file": run_path}


def _sweep_bound(f, study, run_path: str) -> dict:
    """The best bound of a sweep file at the study's own value of the swept parameter: the
    smallest primary R_hat or verified R_hat^T of that value's families (the sweep's bounds
    at other values do not apply to this study); ``note`` says why there is none."""
    from roa_cli.sweep import read_sweep

    none = {"R_hat": None, "source": None, "name": None, "file": run_path}
    sw = read_sweep(f)
    if sw is None:
        return none
    value = float(study.system.parameters.get(sw.parameter, math.nan))
    at = [p for p in sw.points if math.isclose(p.value, value, rel_tol=1e-12, abs_tol=1e-300)]
    if not at:
        return {**none, "note": f"its sweep over {sw.parameter} has no value at the study's "
                                f"{sw.parameter} = {value:g}"}
    best = None
    for fam in at[0].families.values():
        for bound, source in ((fam.R_hat, "sweep primary"),
                              (fam.R_hat_T if fam.verified else None, "sweep secondary")):
            if bound is not None and (best is None or bound < best[0]):
                best = (bound, source, fam.name)
    if best is None:
        return {**none, "note": f"its sweep has no bound at {sw.parameter} = {value:g} "
                                f"({at[0].status})"}
    return {"R_hat": best[0], "source": f"{best[1]} at {sw.parameter} = {value:g}",
            "name": best[2], "file": run_path}


def probe(study, spec, *, solver_overrides: Optional[dict] = None,
          backend: Optional[str] = None, best: Optional[dict] = None,
          absolute: bool = False) -> ProbeResult:
    """Simulate the initial function ``spec`` (:func:`parse_phi`) under the study.

    ``spec`` gives the deviation phi - x_e from the equilibrium (as a family's phi does,
    roa_cli.equilibrium); ``absolute``: its given states are the state itself, so x_e is
    subtracted from them (states not given sit at x_e)."""
    from roa_cli.dde.solve import SolveOptions, integrate
    from roa_cli.families import make_family
    from roa_cli.equilibrium import deviation_system
    from roa_cli.norms import make_norm

    t0 = time.perf_counter()
    system, x_e = deviation_system(study)
    if absolute:
        spec = _absolute(spec, study.system.states, x_e.x)
    norm = make_norm(study.norm, study.system.states, system.tau_max)
    fam = make_family(spec, system, locations={s: {"key": f"--phi {s}"}
                                               for s in study.system.states})
    P = np.zeros((1, 0))
    value = float(fam.norms(P, norm)[0])
    table = fam.table(P)
    from roa_cli.equilibrium import solver_overrides as resolved_overrides
    from roa_cli.scan.admissible import outside_rows, system_domain

    domain = system_domain(system)
    outside = None if domain is None else bool(outside_rows(table, domain)[0])

    overrides = resolved_overrides(study.solver, x_e, system.tau_max, solver_overrides)
    options = SolveOptions.from_spec(study.solver, **overrides)
    kw = {} if backend is None else {"backend": backend}
    traj = integrate(system, table, options, norm, **kw)[0]
    th = np.linspace(-system.tau_max, 0.0, 401)[:-1]
    vals = np.concatenate((fam.phi(th, P)[0], fam.phi(np.zeros(1), P, "left")[0],
                           fam.phi(np.zeros(1), P)[0]))
    return ProbeResult(dict(zip(study.system.states, spec.phi_text)), value, traj.verdict,
                       float(traj.t_decided), traj.reason, int(traj.steps),
                       time.perf_counter() - t0, traj, np.concatenate((th, [0.0, 0.0])), vals,
                       best, x_e, absolute, outside)


def _absolute(spec, states, x_e: np.ndarray):
    """``spec`` with x_e put in for the placeholders of :func:`parse_phi` (absolute=True)."""
    from dataclasses import replace

    from roa_cli.expr.nodes import Num, Sym, substitute
    from roa_cli.system import shift_symbol

    mapping = {Sym(shift_symbol(s)): Num(float(v)) for s, v in zip(states, x_e)}
    return replace(spec, phi=tuple(substitute(node, mapping) for node in spec.phi))
