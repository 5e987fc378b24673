"""`roa secondary RUN.h5`: secondary initial functions from the stored trajectories (4.2).

Three stages, each written to ``/secondary`` as soon as it is done (docs/secondary.md):

1. extraction (Sec:SecondaryInitialFunctions, eq:secondary): for every non-convergent
   trajectory of every ``/scan/<family>`` set, min_t ||x_t||_X and its arg-min from the stored
   r(t_k) (one streaming pass), then the ``candidates`` smallest per family rebuilt as
   tables (the state x_{t_min} on [-tau_max, 0]);
2. verification (on by default): every candidate re-simulated, alone, at the study's and at
   tightened tolerances (roa_cli.secondary.verify); a family's
   R_hat^T is its smallest *verified* candidate; a family without one reports its smallest
   candidate as unverified, and it is not used in the overall R_hat^T;
3. refinement (``refine=True``): per family a scale bisection of s * phi_sec and a fine
   bisection of the source ray (roa_cli.secondary.refine), all families in lockstep, then
   extraction and verification on the new trajectories: R_hat^{T,ref}.

R_hat^T(Phi) = min_k R_hat^T(Phi^k) over the used families (eq:secondary; None when there is
none, never a made-up number); R_hat^{T,ref} = min of R_hat^T and every verified refined value.
"""

from __future__ import annotations

import json
import logging
import os
import time
from typing import Callable, NamedTuple, Optional

import h5py
import numpy as np

from roa_cli.cluster import Recipe
from roa_cli.dde.initial import HistoryTable
from roa_cli.errors import InputError, StoreDamagedError, StoreError, StoreMismatchError
from roa_cli.scan.bounds import counted_verdicts
from roa_cli.secondary import store
from roa_cli.secondary.extract import Segment, row_minima, state_segment
from roa_cli.secondary.refine import Bisection
from roa_cli.secondary.results import (Candidate, FamilyResult, Refinement, SecondaryResult,
                                       choose)
from roa_cli.secondary.verify import Job, Simulator, scaled
from roa_cli.store.runfile import (DEPENDS, open_run, read_run, replace_group,
                                   same_arguments, stored_study)
from roa_cli.study.load import section_hashes
from roa_cli.store.trajectories import SampleReader, TrajectorySet, read_index

log = logging.getLogger(__name__)

GROUP = "secondary"


# ------------------------------------------------------------------------------------------
# opening the run file


def check_run_file(path) -> None:
    """A missing file, a file that is not a roa run file and a damaged one are bad input
    (exit code 2; read_run checks the layout)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError("no such run file", file=path)
    if os.path.isdir(path) or not h5py.is_hdf5(path):
        raise InputError("not an HDF5 run file (write one with roa scan STUDY -o RUN.h5)",
                         file=path)
    with read_run(path):
        pass


def _scan_families(f: h5py.File, path: str, wanted) -> list[str]:
    if "scan" not in f or not any("traj" in f["scan"][k] for k in f["scan"]
                                  if isinstance(f["scan"][k], h5py.Group)):
        raise StoreError(f"{path} holds no scan trajectories (run roa scan STUDY -o {path} "
                         "first)")
    names = [k for k in f["scan"] if isinstance(f["scan"][k], h5py.Group)
             and "traj" in f["scan"][k]]
    if wanted:
        unknown = [n for n in wanted if n not in names]
        if unknown:
            raise InputError(f"no scan of family '{unknown[0]}' in the run file (it has: "
                             f"{', '.join(names)})", file=path, key="--families")
        names = [n for n in names if n in wanted]
    return names


# ------------------------------------------------------------------------------------------
# extraction


class _Context:
    """The stored study compiled once: system, norm, families, solver options."""

    def __init__(self, study, names, solver_overrides):
        from roa_cli.scan.run import ScanContext

        self.sc = ScanContext.build(study, names, solver_overrides)
        self.system = self.sc.system
        self.norm = self.sc.norm
        self.options = self.sc.options
        self.family = {spec.name: fam for spec, fam in zip(self.sc.specs, self.sc.families)}
        self.delays = tuple(float(d) for d in self.system.delays)
        self.tau = float(self.system.tau_max)


def extract(ctx: _Context, group: h5py.Group, family: str, source: str,
            initial_of: Callable[[int], HistoryTable], counted, count: int):
    """Row minima of every counted trajectory of a set and its ``count`` best candidates.

    Returns (rows, r_min, k_min, candidates): rows (N,) the counted rows, their min_k r(t_k)
    and first arg-min, and the candidates (rebuilt segments of the smallest minima).
    """
    idx = read_index(group)
    rows = np.flatnonzero(np.isin(idx.verdict, counted))
    r_min, k_min = row_minima(group, rows)
    order = np.argsort(r_min, kind="stable")
    order = order[np.isfinite(r_min[order])][:max(0, int(count))]
    reader = SampleReader(group)
    dt = float(group.attrs["output_step"])
    cands = []
    for i in order:
        row, k = int(rows[i]), int(k_min[i])
        t, x, _ = reader.samples(row)
        table = state_segment(t, x, k, initial_of(row), ctx.delays, dt, ctx.tau)
        seg = Segment(table, k * dt, k, float(r_min[i]), float(ctx.norm.of_table(table)[0]))
        cands.append(Candidate(family, source, group.name, row, [float(v) for v in idx.p[row]],
                               float(idx.norm[row]), str(idx.verdict[row]), seg))
    return rows, r_min, k_min, cands


def _verify(sim: Simulator, parent: h5py.Group, ctx, cands: list[Candidate], fam_index,
            tighten: float, doc: str) -> None:
    """Re-simulate every candidate (each alone) into ``parent/verify`` and, with tighten > 1,
    again at rtol, atol / tighten into ``parent/verify_tight``; the outcomes go onto the
    candidates."""
    if not cands:
        return
    runs = [("verify", sim, "outcome", "")]
    if tighten and tighten > 1:
        runs.append(("verify_tight", sim.tightened(tighten), "outcome_tight",
                     f" at rtol, atol / {tighten:g}"))
    names = sorted(fam_index, key=fam_index.get)
    for gname, s, attr, how in runs:
        tset = _tset(parent.require_group(gname), ctx, ("family", "candidate"),
                     doc + how + " (p: family index in the 'families' attribute, candidate "
                     "index)", names, options=s.options)
        if s is not sim:
            tset.g.attrs["rtol"], tset.g.attrs["atol"] = s.options.rtol, s.options.atol
        seen: dict[str, int] = {}
        jobs = []
        for c in cands:              # p: family index, the candidate's index in its family
            j = seen.get(c.family, 0)
            seen[c.family] = j + 1
            jobs.append(Job(tset, c.segment.table, np.array([[fam_index[c.family], j]])))
        for c, out in zip(cands, s.run(jobs)):
            setattr(c, attr, out[0])
        if s is not sim:
            sim.simulated += s.simulated
            sim.replayed += s.replayed


# ------------------------------------------------------------------------------------------
# the command


def run_secondary(path, *, verify: bool = True, refine: bool = False,
                  count_undecided: bool = False, candidates: int = 4, families=None,
                  scale_tolerance: float = 1e-6, ray_tolerance: float = 1e-10,
                  per_round: int = 4, max_rounds: int = 60, tighten: float = 10.0,
                  backend: Optional[str] = None,
                  solver_overrides: Optional[dict] = None, progress=None,
                  executor=None, resume: bool = False) -> SecondaryResult:
    """Secondary initial functions of the run file ``path`` into its ``/secondary`` group
    (``executor``: where the simulations run, roa_cli.cluster; None: in this process).

    ``resume``: continue the stopped run in ``/secondary`` (``complete`` False) with the same
    arguments and the same scan: every job of simulations it stored is replayed from its
    rows (roa_cli.secondary.verify.Simulator), the rest simulated, so the group ends as that
    of a run never stopped."""
    t0 = time.perf_counter()
    path = os.fspath(path)
    check_run_file(path)
    with read_run(path) as f:
        study = stored_study(f)
        names = _scan_families(f, path, families)
    known = {fam.name for fam in study.families}
    missing = [n for n in names if n not in known]
    if missing:
        raise StoreDamagedError("the stored study has no family of that name", file=path,
                                where=f"/scan/{missing[0]}")
    ctx = _Context(study, names, solver_overrides)
    counted = counted_verdicts(count_undecided)
    sim = Simulator(ctx.system, ctx.norm, ctx.options, backend, progress, executor,
                    None if executor is None else Recipe.of(study, names, solver_overrides),
                    resume=resume)
    fam_index = {n: i for i, n in enumerate(names)}
    record = json.dumps({"verify": bool(verify), "refine": bool(refine),
                         "count_undecided": bool(count_undecided), "candidates": int(candidates),
                         "families": list(names), "scale_tolerance": float(scale_tolerance),
                         "ray_tolerance": float(ray_tolerance), "per_round": int(per_round),
                         "max_rounds": int(max_rounds), "tighten": float(tighten),
                         "solver": dict(solver_overrides or {})}, sort_keys=True)
    with open_run(path, study) as f:
        R_primary = f["scan"].attrs.get("R_hat", np.nan)
        res = SecondaryResult([], verify, refine, counted,
                              None if not np.isfinite(R_primary) else float(R_primary))
        scan_rows = json.dumps({n: int(f["scan"][n]["traj/norm"].shape[0]) for n in names},
                               sort_keys=True)
        sections = json.dumps({k: v for k, v in section_hashes(study).items()
                               if k in DEPENDS[GROUP]}, sort_keys=True)
        if resume:
            top = _resumable(f, path, record, scan_rows, sections)
        else:
            top = replace_group(f, GROUP)
            top.attrs["arguments"] = record
            top.attrs["scan_rows"] = scan_rows
            top.attrs["study_sections"] = sections
        top.attrs["description"] = ("secondary initial functions (Sec:SecondaryInitialFunctions)"
                                    ": minimising states of stored non-convergent trajectories")
        store.write_summary(top, res, complete=False)
        fgroup = top.require_group("families")
        per_family = {}
        all_cands = []
        for name in names:
            g = f["scan"][name]
            fam = ctx.family[name]
            idx_p = read_index(g).p

            def initial_of(row, fam=fam, P=idx_p):
                return fam.table(P[row][None, :])

            rows, r_min, k_min, cands = extract(ctx, g, name, "scan", initial_of, counted,
                                                candidates)
            per_family[name] = (g, rows, r_min, k_min, cands)
            all_cands.extend(cands)
        if verify:
            _verify(sim, top, ctx, all_cands, fam_index, tighten,
                    "re-simulations of the candidates")
        for name in names:
            g, rows, r_min, k_min, cands = per_family[name]
            best, rejected = choose(cands, verify)
            curve = None
            if best is not None:
                t, _, r = SampleReader(g).samples(best.row)
                curve = (t, r)
            idx = read_index(g)
            R = g.attrs.get("R_hat", np.nan)
            fr = FamilyResult(name, None if not np.isfinite(R) else float(R), len(idx),
                              int(rows.size), cands, best, rejected, curve)
            res.families.append(fr)
            store.write_family(fgroup, fr, rows, r_min, k_min, float(g.attrs["output_step"]))
        res.simulated, res.replayed = sim.simulated, sim.replayed
        res.wall = time.perf_counter() - t0
        store.write_summary(top, res, complete=not refine)
        if refine:
            how = _RefineSettings(counted, candidates, verify, scale_tolerance, ray_tolerance,
                                  per_round, max_rounds, tighten)
            _refine(ctx, sim, f, top, res, how, fam_index)
            res.simulated, res.replayed = sim.simulated, sim.replayed
            res.wall = time.perf_counter() - t0
            store.write_summary(top, res, complete=True)
    return res


def _resumable(f: h5py.File, path: str, record: str, scan_rows: str,
               sections: str) -> h5py.Group:
    """The stopped ``/secondary`` group that ``--resume`` continues, or InputError: none, a
    finished one, other arguments, or a scan that changed since it was started."""
    top = f.get(GROUP)
    if top is None or bool(top.attrs.get("complete", True)) or "arguments" not in top.attrs:
        raise InputError(f"{path} has no stopped secondary run to resume (its last one "
                         f"finished, or it has none); run without --resume", key="--resume")
    same_arguments(str(top.attrs["arguments"]), record, "the stopped secondary run")
    old = json.loads(str(top.attrs.get("study_sections", "{}")))
    changed = [k for k, v in json.loads(sections).items() if old.get(k) != v]
    if changed:
        raise StoreMismatchError(f"--resume: the study's {', '.join(changed)} section"
                                 f"{'s' if len(changed) > 1 else ''} changed since the stopped "
                                 f"secondary run of {path} started; run without --resume",
                                 file=path)
    if str(top.attrs.get("scan_rows", "")) != scan_rows:
        raise InputError(f"--resume: the scan trajectories of {path} changed since the stopped "
                         f"secondary run started (rows {top.attrs.get('scan_rows')!s}, now "
                         f"{scan_rows}); run without --resume", key="--resume")
    return top


def _tset(g: h5py.Group, ctx: _Context, params, doc: str, families=None,
          options=None) -> TrajectorySet:
    """The trajectory set of ``g`` for simulations under ``options`` (the study's solver
    by default): its quanta follow their tolerances from its first row on."""
    ts = TrajectorySet.for_system(g, ctx.system, options or ctx.options, params)
    g.attrs["description"] = doc
    if families is not None:
        g.attrs["families"] = list(families)
    return ts


# ------------------------------------------------------------------------------------------
# refinement


def _ray_bracket(idx, row: int, fam) -> tuple[Optional[dict], str]:
    """The line through the source trajectory's p and a bracket on it: the largest converged
    modulus on the same ray and pass below it (0 if none: phi(.; 0) must be the zero
    function)."""
    p = np.asarray(idx.p[row], dtype=float)
    ray = int(idx.ray[row])
    mod = float(idx.modulus[row]) if ray >= 0 and np.isfinite(idx.modulus[row]) else \
        float(np.linalg.norm(p))
    if not mod > 0:
        return None, "the source function has p = 0"
    d = p / mod
    lo = 0.0
    if ray >= 0:
        same = ((idx.ray == ray) & (idx.pass_ == idx.pass_[row]) & (idx.verdict == "converged")
                & (idx.modulus < mod))
        if same.any():
            lo = float(np.max(idx.modulus[same]))
    if lo == 0.0:
        zero = fam.table(np.zeros((1, p.size)))
        if np.any(zero.values != 0):
            return None, "no converged point on the ray and phi(.; 0) is not the zero function"
    return {"direction": d.tolist(), "lo": lo, "hi": mod, "ray": ray,
            "pass": int(idx.pass_[row]), "source_row": row}, ""


class _RefineSettings(NamedTuple):
    """run_secondary's arguments that the refinement follows."""

    counted: tuple
    candidates: int
    verify: bool
    scale_tol: float
    ray_tol: float
    per_round: int
    max_rounds: int
    tighten: float


def _refine(ctx, sim, f, top, res, how: _RefineSettings, fam_index) -> None:
    """The refinement beyond the paper (``--refine``) into ``/secondary/refine``."""
    counted, candidates, verify, scale_tol, ray_tol, per_round, max_rounds, tighten = how
    rg = top.require_group("refine")
    rg.attrs["description"] = ("refinement beyond the paper: scale bisection of s * phi_sec and "
                               "a fine bisection of each family's best ray (edge tracking)")
    work = []       # (family result, kind, Bisection, tset, make_job(points) -> Job)
    for fr in res.families:
        fr.refine = Refinement()
        best = fr.best
        if best is None or (verify and not best.verified):
            fr.refine.notes.append("no verified secondary function to refine" if verify
                                   else "no secondary function to refine")
            continue
        fg = rg.require_group(fr.name)
        base = best.segment.table
        store.write_table(replace_group(fg, "base"), base,
                          "phi_sec: the scale bisection's s = 1")
        scale_set = _tset(fg.require_group("scale"), ctx, ("s",),
                          "s * phi_sec (phi_sec: ../base) along the scale bisection")
        bis = Bisection(0.0, 1.0, scale_tol, per_round, max_rounds)
        fr.refine.scale = bis

        fr.refine.base_norm = best.norm

        def scale_job(pts, ts=scale_set, base=base, nrm=best.norm):
            return Job(ts, scaled(base, pts), pts[:, None], norms=pts * nrm, moduli=pts)

        work.append((fr, "scale", bis, scale_set, scale_job))
        fam = ctx.family[fr.name]
        g = f["scan"][fr.name]
        idx = read_index(g)
        info, why = _ray_bracket(idx, best.row, fam)
        if info is None:
            fr.refine.notes.append(f"ray bisection skipped: {why}")
            continue
        fr.refine.ray_info = info
        ray_set = _tset(fg.require_group("ray"), ctx, fam.params,
                        "the family's best ray p = m * direction, bisected finely")
        ray_set.g.attrs["direction"] = np.asarray(info["direction"])
        rb = Bisection(info["lo"], info["hi"], ray_tol, per_round, max_rounds)
        fr.refine.ray = rb

        def ray_job(pts, ts=ray_set, fam=fam, d=np.asarray(info["direction"]), ray=info["ray"]):
            P = pts[:, None] * d[None, :]
            return Job(ts, fam.table(P), P, norms=fam.norms(P, ctx.norm),
                       rays=np.full(pts.size, ray), moduli=pts)

        work.append((fr, "ray", rb, ray_set, ray_job))
    rounds = 0
    while True:
        jobs, owners = [], []
        for item in work:
            pts = item[2].points()
            if pts.size:
                job = item[4](pts)
                job.round_id = rounds
                jobs.append(job)
                owners.append(item[2])
        if not jobs:
            break
        outs = sim.run(jobs)
        for b, out in zip(owners, outs):
            b.update([o.admissible and o.verdict in counted for o in out])
        rounds += 1
        log.info("refinement round %d: %d simulations", rounds, sum(j.table.batch for j in jobs))
    # extraction and verification on the new trajectories
    new = []
    for fr, kind, bis, ts, _ in work:
        if kind == "scale":
            base = fr.best.segment.table
            P = read_index(ts.g).p

            def initial_of(row, base=base, P=P):
                return scaled(base, [P[row, 0]])
        else:
            fam = ctx.family[fr.name]
            P = read_index(ts.g).p

            def initial_of(row, fam=fam, P=P):
                return fam.table(P[row][None, :])
        _, _, _, cands = extract(ctx, ts.g, fr.name, kind, initial_of, counted, candidates)
        fr.refine.candidates.extend(cands)
        new.extend(cands)
    if verify and new:
        _verify(sim, rg, ctx, new, fam_index, tighten, "re-simulations of the refined candidates")
    for fr in res.families:
        r = fr.refine
        if r is None or not r.candidates:
            continue
        r.best, r.rejected = choose(r.candidates, verify)
        fg = rg[fr.name]
        bg = replace_group(fg, "best")
        curve = None
        if r.best is not None:
            t, _, rr = SampleReader(f[r.best.group]).samples(r.best.row)
            curve = (t, rr)
        store.write_best(bg, r.best, curve)
        store.write_candidates(fg, r.candidates)
        for kind, b in (("scale", r.scale), ("ray", r.ray)):
            if b is not None:
                fg[kind].attrs["bisection"] = json.dumps(b.summary())
                fg[kind].attrs["lo"], fg[kind].attrs["hi"] = b.lo, b.hi
