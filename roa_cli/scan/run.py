"""`roa scan`: simulate primary families round by round and keep every trajectory (sec:primary).

One round holds the requests of every family; each family's share is its own engine batch
(its tables on the family's fixed nodes), so a trajectory never depends on which other
families share the round. After each round the trajectories are flushed to RUN.h5, the
per-ray boundaries and the bounds are rewritten, so an interrupted scan keeps every finished
round. Bounds are always recomputed from all stored trajectories of a family (a re-run onto
the same file adds to them).
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass, field

import numpy as np

from roa_cli.cluster import Batch, ClusterError, Recipe, finish_batches, submit_batches
from roa_cli.dde.solve import SolveOptions, integrate
from roa_cli.errors import InputError, StudyError
from roa_cli.scan import admissible
from roa_cli.scan import scheme as schemes
from roa_cli.scan.bounds import FamilyBound, counted_verdicts, family_bound, overall
from roa_cli.store import runfile
from roa_cli.store.runfile import open_run
from roa_cli.store.schema import array_dataset
from roa_cli.store.trajectories import TrajectorySet

log = logging.getLogger(__name__)



@dataclass
class ScanContext:
    """What a scan needs, built once from the study."""

    study: object
    system: object
    norm: object
    families: list            # Family objects (roa_cli.families)
    specs: list               # their FamilySpec
    options: SolveOptions
    nodes_per_unit: list = field(default_factory=list)
    #: x_e (roa_cli.equilibrium.EquilibriumPoint); ``system`` is in deviation coordinates
    x_e: object = None

    @classmethod
    def build(cls, study, family_names=None, solver_overrides=None) -> "ScanContext":
        from roa_cli.equilibrium import deviation_system
        from roa_cli.equilibrium import solver_overrides as resolved_overrides
        from roa_cli.families import make_family
        from roa_cli.norms import make_norm

        if not study.families:
            raise StudyError("the study has no 'families' section; roa scan needs one",
                             file=study.source_path, key="families")
        names = [f.name for f in study.families]
        if family_names:
            unknown = [n for n in family_names if n not in names]
            if unknown:
                from roa_cli.expr.parse import suggestion

                raise InputError(f"unknown family '{unknown[0]}'{suggestion(unknown[0], names)}"
                                 f" (the study has: {', '.join(names)})", key="--families")
            specs = [f for f in study.families if f.name in family_names]
        else:
            specs = list(study.families)
        system, x_e = deviation_system(study)
        norm = make_norm(study.norm, study.system.states, system.tau_max)
        fams = [make_family(spec, system, study) for spec in specs]
        overrides = resolved_overrides(study.solver, x_e, system.tau_max, solver_overrides)
        options = SolveOptions.from_spec(study.solver, **overrides)
        radius = study.scan.radius[1] if study.scan is not None else 1.0
        return cls(study, system, norm, fams, specs, options,
                   [table_density(fam, radius) for fam in fams], x_e)


def table_density(family, radius: float) -> float:
    """Nodes per time unit for a family's tables, fixed once from probe parameters (unit
    directions and a few fixed points at the scan's radius), so a function's table, and so its
    trajectory, never depends on which other parameters share its batch."""
    m = len(family.params)
    if m == 0:
        probe = np.zeros((1, 0))
    else:
        rng = np.random.default_rng(12345)
        probe = np.concatenate([np.eye(m), -np.eye(m), rng.uniform(-1, 1, (4, m))]) * radius
    table = family.table(probe)
    tau = table.tau_max
    if tau <= 0:
        return 1.0
    pieces = max(1, int(np.sum(np.diff(table.theta) > 0)))
    return 1.25 * pieces / tau


@dataclass
class ScanResult:
    bounds: list[FamilyBound]
    best: FamilyBound | None
    rounds: int
    trajectories: int
    wall: float
    refine: dict = field(default_factory=dict)
    scheme: str = "star"
    extra: dict = field(default_factory=dict)
    x_e: object = None                 # roa_cli.equilibrium.EquilibriumPoint
    warnings: list = field(default_factory=list)

    @property
    def unstable(self) -> bool:
        """x_e is not exponentially stable: R_X = 0 whatever was simulated."""
        stab = getattr(self.x_e, "stability", None)
        return stab is not None and not stab.stable

    @property
    def R_hat(self):
        """The scan's answer: 0 where x_e is unstable, else the smallest family bound."""
        if self.unstable:
            return 0.0
        return None if self.best is None else self.best.R_hat

    def to_json(self) -> dict:
        return {
            "R_hat": self.R_hat,
            "R_hat_source": "x_e unstable (linearisation)" if self.unstable else
            (None if self.best is None else "primary"),
            "simulated_R_hat": None if self.best is None else self.best.R_hat,
            "x_e": None if self.x_e is None else self.x_e.to_json(),
            "warnings": list(self.warnings),
            "argmin_family": None if self.best is None else self.best.family,
            "families": {b.family: b.to_json() for b in self.bounds},
            "scheme": self.scheme,
            "rounds": self.rounds,
            "trajectories": self.trajectories,
            "wall_seconds": round(self.wall, 3),
            "refine": self.refine,
            **self.extra,
        }


class Scanner:
    """Runs schemes against an open run file."""

    def __init__(self, ctx: ScanContext, f, count_undecided=False, backend=None,
                 progress=None, executor=None, recipe=None):
        self.ctx = ctx
        self.executor = executor        # None: in-process (roa_cli.cluster)
        self.recipe = recipe
        self.f = f
        self.count_undecided = count_undecided
        self.backend = backend
        self.progress = progress
        g = f.require_group("scan")
        g.attrs["description"] = "primary initial functions (sec:primary) and their trajectories"
        self.group = g
        self.sets = [TrajectorySet.for_system(g.require_group(spec.name), ctx.system,
                                              ctx.options, fam.params)
                     for spec, fam in zip(ctx.specs, ctx.families)]
        for spec, s in zip(ctx.specs, self.sets):
            s.g.attrs["phi"] = [str(t) for t in (spec.phi_text or ())]
            s.g.attrs["kind"] = "basis" if spec.basis is not None else "expression"
        self.next_id = 0
        self.replay: dict = {}      # see resume_from
        # system.domain: requests outside it are not simulated (roa_cli.scan.admissible);
        # per family, pass id -> [count, smallest norm], kept in the family's attrs
        self.domain = admissible.system_domain(ctx.system)
        self.outside = [admissible.stored_outside(s.g) for s in self.sets]
        self.last_exits = np.zeros(0)
        self.rounds = 0
        self.started = 0            # rounds started (one ahead of ``rounds`` on a cluster)
        self.simulated = 0

    # -- one batch --------------------------------------------------------------------------
    def _start_round(self, requests: list[schemes.Request], pass_id: int):
        """Register a round's requests with their sets and simulate them (in-process), or
        start them on the executor's cluster (roa_cli.cluster); :meth:`_finish_round` ends it."""
        ctx = self.ctx
        round_ = self.started
        if not requests:
            return (requests, None, None, {}, None, round_, None, None)
        self.started += 1
        fam_idx = np.array([r.family for r in requests])
        ids = self.next_id + np.arange(len(requests))     # batch id of request i
        self.next_id += len(requests)
        kwargs = {} if self.backend is None else {"backend": self.backend}
        exits = np.full(len(requests), np.nan)       # outside the domain: last admissible m
        outside = np.zeros(len(requests), dtype=bool)
        known = {}                  # request index -> verdict stored by the run being resumed
        if self.replay:
            for i, r in enumerate(requests):
                v = self.replay.get(_replay_key(r.family, pass_id, round_, r.p))
                if v is not None:
                    known[i] = v
        # one engine batch per family (and per slice of max_batch rows, as integrate slices
        # a large batch): a trajectory's numbers depend only on its own initial function
        # (tables with the family's fixed nodes, its own breakpoints), never on which other
        # families share the round; a resumed round simulates only what was not stored, in
        # the slices of the run it continues, so its rows come in the same order
        B = max(1, ctx.options.max_batch)
        batches = []
        for k in np.unique(fam_idx):
            fam_pos = np.flatnonzero(fam_idx == k)
            for s0 in range(0, fam_pos.size, B):
                pos = np.array([i for i in fam_pos[s0:s0 + B] if i not in known], dtype=int)
                if pos.size == 0:
                    continue
                P = np.array([requests[i].p for i in pos], dtype=float).reshape(pos.size, -1)
                table = ctx.families[k].table(P, nodes_per_unit=ctx.nodes_per_unit[k])
                norms = ctx.families[k].norms(P, ctx.norm)
                if self.domain is not None:
                    out = admissible.outside_rows(table, self.domain)
                    if out.any():
                        self._note_outside(k, pass_id, pos[out], norms[out], requests, exits)
                        outside[pos[out]] = True
                        keep = np.flatnonzero(~out)
                        pos, table, norms = pos[keep], table.rows(keep), norms[keep]
                        if pos.size == 0:
                            continue
                reqs = [requests[i] for i in pos]
                self.sets[k].expect(ids[pos], [r.p for r in reqs], norms,
                                    np.full(pos.size, pass_id), [r.ray for r in reqs],
                                    np.full(pos.size, round_), [r.modulus for r in reqs])
                if self.executor is None:
                    integrate(ctx.system, table, ctx.options, ctx.norm, sink=self.sets[k],
                              ids=ids[pos], progress=self.progress, **kwargs)
                else:
                    batches.append(Batch(table, ids[pos], self.sets[k]))
                self.simulated += int(pos.size)
        handle = None
        if batches:
            handle = submit_batches(self.executor, ctx.system, ctx.norm, ctx.options, batches,
                                    recipe=self.recipe, backend=self.backend)
        return (requests, fam_idx, ids, known, handle, round_, outside, exits)

    def _finish_round(self, state) -> np.ndarray:
        requests, fam_idx, ids, known, handle, _, outside, exits = state
        if not requests:
            return np.zeros(0, dtype=bool)
        if handle is not None:
            finish_batches(self.executor, handle, self.progress)
        order = np.arange(len(requests))
        counted = counted_verdicts(self.count_undecided)
        flags = np.zeros(len(requests), dtype=bool)
        for j, req_pos in enumerate(order):
            if outside[req_pos]:
                continue
            verdict = known.get(int(req_pos))
            if verdict is None:
                verdict = self.sets[fam_idx[req_pos]].verdict_of.pop(int(ids[j]))
            flags[req_pos] = verdict in counted
        for s in self.sets:         # the samples' write overlaps the next round
            s.flush(durable=False, wait=False)
        self.rounds += 1
        self.group.attrs["rounds_completed"] = self.rounds
        self.last_exits = exits
        return flags

    def _note_outside(self, k, pass_id, pos, norms, requests, exits) -> None:
        """Count requests of family k outside the domain; for those on a ray, the last
        admissible modulus before the ray's first exit (the star scheme probes it)."""
        count, low = self.outside[k].get(pass_id, (0, None))
        low = float(np.min(norms)) if low is None else min(low, float(np.min(norms)))
        self.outside[k][pass_id] = (count + int(pos.size), low)
        ctx = self.ctx
        for i in pos:
            r = requests[i]
            if r.ray >= 0 and np.isfinite(r.modulus) and r.modulus > 0:
                direction = np.asarray(r.p, dtype=float) / r.modulus
                exits[i] = admissible.exit_modulus(ctx.families[k], direction, r.modulus,
                                                   self.domain, ctx.nodes_per_unit[k])

    def run_scheme(self, sch, pass_id: int, label: str) -> None:
        # on a cluster the rounds of a fixed list of points (grid, random) overlap: the next
        # one runs on the workers while this one is written here
        ahead = self.executor is not None and isinstance(sch, schemes.FixedPointsScheme)
        pending = None
        while True:
            reqs = sch.next_round()
            started = self._start_round(reqs, pass_id) if reqs else None
            if pending is not None:
                self._end_round(pending, sch, pass_id, label)
                pending = None
            if started is None:
                break
            if ahead:
                pending = started
            else:
                self._end_round(started, sch, pass_id, label)
        for s in self.sets:             # the pass complete in the file and in index()
            s.flush(durable=False)
        self.write_bounds()

    def _end_round(self, state, sch, pass_id: int, label: str) -> None:
        flags = self._finish_round(state)
        sch.update(state[0], flags, self.last_exits)
        self.write_rays(sch, pass_id, label)
        self.write_bounds()

    # -- results -----------------------------------------------------------------------------
    def write_rays(self, sch, pass_id: int, label: str) -> None:
        rays = sch.boundaries()
        if not rays:
            return
        for k, s in enumerate(self.sets):
            mine = [r for r in rays if r["family"] == k]
            if not mine:
                continue
            g = s.g.require_group("rays")
            name = f"pass{pass_id}"
            if name in g:
                del g[name]
            rg = g.create_group(name)
            rg.attrs["label"] = label
            array_dataset(rg, "direction", np.array([r["direction"] for r in mine]))
            array_dataset(rg, "ray", np.array([r["ray"] for r in mine]))
            lo = array_dataset(rg, "last_convergent", np.array([r["lo"] for r in mine]))
            hi = array_dataset(rg, "first_nonconvergent", np.array([r["hi"] for r in mine]))
            lo.attrs["unit"] = hi.attrs["unit"] = "modulus |p| along the ray"
            hi.attrs["description"] = "NaN: convergent up to radius[1]"
            if self.domain is not None:
                ex = array_dataset(rg, "domain_exit", np.array([r["exit"] for r in mine]))
                ex.attrs["description"] = ("the last modulus inside system.domain before the "
                                           "ray leaves it; NaN: it does not")

    def bounds(self, passes=None) -> list[FamilyBound]:
        out = []
        for k, (spec, s) in enumerate(zip(self.ctx.specs, self.sets)):
            idx = s.index()              # the flushed rows, kept in memory (no re-read)
            mask = None if passes is None else np.isin(idx.pass_, passes)
            b = family_bound(spec.name, idx.p, idx.norm, idx.verdict, self.count_undecided, mask)
            if self.domain is not None:
                b.domain = True
                for pid, (count, low) in sorted(self.outside[k].items()):
                    if passes is None or pid in passes:
                        b.outside += count
                        b.outside_min_norm = low if b.outside_min_norm is None else \
                            min(b.outside_min_norm, low)
            out.append(b)
        return out

    def write_bounds(self) -> list[FamilyBound]:
        bounds = self.bounds()
        for b, s in zip(bounds, self.sets):
            s.g.attrs["R_hat"] = np.nan if b.R_hat is None else b.R_hat
            s.g.attrs["R_hat_argmin_p"] = [] if b.p is None else b.p
            s.g.attrs["R_hat_argmin_trajectory"] = -1 if b.row is None else b.row
        if self.domain is not None:
            for k, s in enumerate(self.sets):
                s.g.attrs["outside_domain"] = json.dumps(
                    {str(pid): [c, low] for pid, (c, low) in sorted(self.outside[k].items())})
        best = overall(bounds)
        self.group.attrs["R_hat"] = np.nan if best is None else best.R_hat
        self.group.attrs["R_hat_family"] = "" if best is None else best.family
        self.group.attrs["count_undecided"] = self.count_undecided
        self.group.attrs["R_hat_description"] = (
            "min norm of simulated non-convergent primary functions (def:hat_R_X); NaN: none "
            "found; verdicts counted: " + ", ".join(counted_verdicts(self.count_undecided)))
        runfile.flush(self.f)   # every finished round is durable (docs/hdf5-layout.md)
        return bounds

    def resume_from(self, passes) -> None:
        """Replay the stored verdicts of passes ``passes`` (a stopped run being resumed): a
        request of the same family, pass, round and parameters is not simulated again."""
        for k, s in enumerate(self.sets):
            for pid in passes:          # the replay counts those passes' outside requests anew
                self.outside[k].pop(int(pid), None)
            idx = s.index()
            for row in np.flatnonzero(np.isin(idx.pass_, list(passes))):
                key = _replay_key(k, int(idx.pass_[row]), int(idx.round[row]), idx.p[row])
                self.replay[key] = str(idx.verdict[row])

    def keep_decided(self) -> None:
        """After an interrupt (at a checkpoint, roa_cli.stop): write every trajectory decided
        so far and the bounds they give."""
        for s in self.sets:
            s.flush(durable=False)
        self.write_bounds()


def _replay_key(family: int, pass_id: int, round_: int, p) -> tuple:
    return (int(family), int(pass_id), int(round_), np.asarray(p, dtype=float).tobytes())


def run_scan(study, path, *, families=None, rays=None, scheme=None, refine=False,
             lookahead=1, count_undecided=False, backend=None,
             solver_overrides=None, progress=None, grid=None, resume=False,
             executor=None) -> ScanResult:
    """Run the study's scan into ``path`` (created or added to). ``resume``: continue the
    stopped scan of the same command in ``path`` (its stored verdicts are replayed, what
    it had not decided is simulated), ending with the rows an unstopped run writes.
    ``executor``: where the simulations run (roa_cli.cluster; None: in this process)."""
    if study.scan is None:
        raise StudyError("the study has no 'scan' section; roa scan needs one",
                         file=study.source_path, key="scan")
    if resume and not os.path.exists(path):      # (refused before a file is created)
        raise InputError(f"{path} does not exist: it has no stopped scan to resume; run "
                         f"without --resume", key="--resume")
    ctx = ScanContext.build(study, families, solver_overrides)
    spec = study.scan
    kind = scheme or spec.scheme
    warnings = decide_time_warnings(ctx.x_e, ctx.options, ctx.system.tau_max)
    for w in warnings:
        log.warning("%s", w)
    t0 = time.perf_counter()
    with open_run(path, study) as f:
        recipe = None if executor is None else Recipe.of(study, families, solver_overrides)
        sc = Scanner(ctx, f, count_undecided, backend, progress, executor, recipe)
        try:
            return _run_scan(sc, path, _Request(kind, rays, refine, lookahead, grid, resume),
                             t0, warnings)
        except (KeyboardInterrupt, ClusterError):
            sc.keep_decided()
            raise


@dataclass(frozen=True)
class _Request:
    """What the command asks of run_scan beyond the study (None: the study's value)."""

    kind: str
    rays: object
    refine: bool
    lookahead: int
    grid: object
    resume: bool


def _run_scan(sc: Scanner, path: str, req: _Request, t0: float, warnings: list) -> ScanResult:
    """run_scan's passes on the open file of ``sc``."""
    f, ctx = sc.f, sc.ctx
    study, spec = ctx.study, ctx.study.scan
    kind, rays, refine, lookahead, grid, resume = (req.kind, req.rays, req.refine,
                                                   req.lookahead, req.grid, req.resume)
    _check_solver(f["scan"], ctx.options, path)
    nrays = int(rays or spec.rays)
    record = json.dumps({"scheme": kind, "families": [s.name for s in ctx.specs],
                         "rays": nrays, "refine": bool(refine), "lookahead": int(lookahead),
                         "grid": {k: list(v) for k, v in (grid or spec.grid or {}).items()}
                         if kind == "grid" else None,
                         "count_undecided": bool(sc.count_undecided)}, sort_keys=True)
    if resume:
        stopped = str(f["scan"].attrs.get("stopped", "") or "")
        if not stopped:
            raise InputError(f"{path} has no stopped scan to resume (its last scan finished, or "
                             f"it has none); run without --resume", key="--resume")
        pass_id, old = stopped.split(" ", 1)
        runfile.same_arguments(old, record, "the stopped scan")
        passes = int(pass_id)
        sc.resume_from(range(passes, passes + (2 if kind == "star" and refine else 1)))
    else:
        passes = int(f["scan"].attrs.get("passes", 0))
        # reserve this run's pass ids first: an interrupted run never shares them with the next
        f["scan"].attrs["passes"] = passes + (2 if kind == "star" and refine else 1)
        f["scan"].attrs["stopped"] = f"{passes} {record}"     # cleared when the scan ends
    runfile.flush(f)
    m = [len(fam.params) for fam in ctx.families]
    refine_report = {}
    extra = {}
    if kind == "star":
        sch = schemes.StarScheme(m, nrays, spec.radius, spec.step, spec.tolerance,
                                 odd=spec.odd, lookahead=lookahead, seed=spec.seed)
        sc.run_scheme(sch, passes, "star")
        main_bounds = sc.bounds()
        if refine:
            refine_report = _refine(sc, sch, spec, passes, lookahead, main_bounds)
        passes += 2 if refine else 1
    elif kind == "grid":
        g = grid or spec.grid
        if not g:
            raise StudyError("scheme 'grid' needs scan.grid: {p1: [lo, hi, num], ...}",
                             file=study.source_path, key="scan.grid")
        params = {q for fam in ctx.families for q in fam.params}
        unknown = sorted(set(g) - params)
        if unknown:
            raise InputError(f"grid axis '{unknown[0]}' is not a parameter of the scanned "
                             f"families ({', '.join(sorted(params))})", key="--grid")
        pts = []
        for k, fam in enumerate(ctx.families):
            for p in schemes.grid_points(g, fam.params):
                pts.append((k, p))
        sc.run_scheme(schemes.FixedPointsScheme(pts, spec.batch), passes, "grid")
        passes += 1
    elif kind == "random":
        pts = []
        for k, fam in enumerate(ctx.families):
            P = schemes.ball_points(len(fam.params), spec.samples, spec.radius[1],
                                    spec.seed + k)
            pts.extend((k, p) for p in P)
        sc.run_scheme(schemes.FixedPointsScheme(pts, spec.batch), passes, "random")
        extra["basin_stability"] = _basin_stability(sc, passes, spec.radius[1])
        passes += 1
    else:
        raise InputError(f"unknown scheme '{kind}' (star, grid, random)", key="scan.scheme")
    f["scan"].attrs["passes"] = max(passes, int(f["scan"].attrs.get("passes", 0)))
    f["scan"].attrs["stopped"] = ""
    bounds = sc.write_bounds()
    res = ScanResult(bounds, overall(bounds), sc.rounds, sc.simulated,
                     time.perf_counter() - t0, refine_report, kind, extra, ctx.x_e,
                     warnings)
    res.warnings += _undecided_warnings(bounds)
    for w in res.warnings[len(warnings):]:
        log.warning("%s", w)
    f["scan"].attrs["last_wall_seconds"] = res.wall
    return res


def decide_time_warnings(x_e, options: SolveOptions, tau_max: float) -> list[str]:
    """Warnings, before any simulation, that R_X = 0 (x_e unstable) or that t_end is too
    short for a trajectory to be decided (the rightmost characteristic root's decay rate)."""
    stab = getattr(x_e, "stability", None)
    if stab is None:
        return []
    if not stab.stable:
        return [f"x_e is not exponentially stable at the study's parameters: rightmost "
                f"characteristic root {stab.root_text()} ({stab.unstable} with Re > 0), so "
                f"R_X = 0; the simulated bounds below do not bound a domain of attraction"]
    need = stab.decide_time(options.escaped_above, options.converged_below, tau_max)
    if need is not None and options.t_end < need:
        return [f"t_end = {options.t_end:g} may be too short: the slowest characteristic root "
                f"at x_e is {stab.root_text()}, so a deviation of size escaped_above = "
                f"{options.escaped_above:g} needs about {need:.4g} time units to fall below "
                f"converged_below = {options.converged_below:g}; expect 'undecided' verdicts "
                f"(raise solver.t_end or pass --t-end)"]
    return []


def _undecided_warnings(bounds) -> list[str]:
    """A warning per family where most trajectories ended undecided or failed."""
    out = []
    for b in bounds:
        loose = b.counts.get("undecided", 0) + b.counts.get("failed", 0)
        if b.simulated and loose > b.simulated / 2:
            out.append(f"{b.family}: {loose} of {b.simulated} trajectories ended undecided or "
                       f"failed; the scan could not decide most of them (see the verdict "
                       f"reasons; a longer t_end may decide them)")
    return out


def _check_solver(group, options: SolveOptions, path) -> None:
    """All trajectories of one file share the solver settings that decide their verdicts: an
    append with other settings (``--t-end``) is refused rather than mixed into the bounds."""
    import dataclasses
    import json

    settings = dataclasses.asdict(options)
    settings.pop("chunk_time")          # when verdicts are checked, not what they are
    mine = json.dumps(settings, sort_keys=True)
    stored = group.attrs.get("solver")
    if stored is None:
        group.attrs["solver"] = mine
        return
    if str(stored) != mine:
        from roa_cli.errors import StoreMismatchError

        old, new = json.loads(str(stored)), json.loads(mine)
        diff = ", ".join(f"{k} {old.get(k)} -> {new.get(k)}" for k in sorted(new)
                         if old.get(k) != new.get(k))
        raise StoreMismatchError(f"{path} holds scan trajectories simulated with other solver "
                                 f"settings ({diff}); use another -o file", file=str(path))


def _refine(sc: Scanner, main, spec, pass_id, lookahead, before) -> dict:
    """The refinement pass (the swing basin is far from star-shaped): a finer modulus step
    below each ray's crossing, and finer rays around each family's best rays."""
    fine_step = spec.step / 5.0
    rays = main.boundaries()
    dirs, tops = [], []
    nfam = len(sc.ctx.families)
    for k in range(nfam):
        mine = [r for r in rays if r["family"] == k]
        d = np.array([r["direction"] for r in mine])
        hi = np.array([r["hi"] for r in mine])
        lo = np.array([r["lo"] for r in mine])
        ends = np.isfinite(hi) | np.isfinite([r["exit"] for r in mine])
        # new rays around the three best rays of the family
        finite = np.flatnonzero(np.isfinite(hi))
        best = finite[np.argsort(hi[finite])[:3]] if finite.size else []
        extra = (schemes.refinement_rays(d, best, odd=spec.odd) if d.size
                 else np.zeros((0, d.shape[1])))
        dirs.append(np.concatenate([d, extra]) if extra.size else d)
        # the old rays march finely up to their last convergent modulus (below a crossing or
        # the domain's boundary); new ones all the way
        tops.append(np.concatenate([np.where(ends, lo, spec.radius[1]),
                                    np.full(len(extra), spec.radius[1])]))
    fine = schemes.StarScheme([len(f.params) for f in sc.ctx.families], 0, spec.radius,
                              fine_step, spec.tolerance, odd=spec.odd, lookahead=lookahead,
                              seed=spec.seed, ray_directions=dirs, ray_tops=tops)
    sc.run_scheme(fine, pass_id + 1, "refine")
    after = sc.bounds()
    out = {}
    for b0, b1 in zip(before, after):
        low = None
        if b0.R_hat is not None and b1.R_hat is not None:
            low = b0.R_hat - b1.R_hat
        out[b0.family] = {"before": b0.R_hat, "after": b1.R_hat, "lowered_by": low,
                          "fine_step": fine_step}
    return out


def _basin_stability(sc: Scanner, pass_id: int, radius: float) -> dict:
    from scipy.stats import binomtest

    out = {}
    for spec, s in zip(sc.ctx.specs, sc.sets):
        idx = s.index()
        sel = idx.pass_ == pass_id
        n = int(sel.sum())
        k = int(np.sum(idx.verdict[sel] == "converged"))
        if n == 0:
            continue
        ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
        out[spec.name] = {"samples": n, "converged": k, "fraction": k / n,
                          "ci95": [ci.low, ci.high], "radius": radius}
    return out
