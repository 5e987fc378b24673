"""``roa sweep``: radius bounds as one parameter varies (R5 of the introduction).

For every value v of the study's ``sweep`` parameter:

1. the stability of the equilibrium of interest at v, from its rightmost characteristic roots
   (roa_cli.bifurcation.roots). A value where it is not asymptotically stable (a root with
   Re >= 0) has R_X = 0: it is reported as *unstable* and given no bound;
2. otherwise the primary scan of the chosen families (def:hat_R_X) with the study's scan and
   solver settings, into a run file of the study *at v* (a full study file with the parameter
   set to v, so every command reads it like any other run file);
3. the secondary extraction on that file (eq:secondary), unless it is switched off.

The sweep file (``-o SWEEP.h5``, a run file of the study itself) gets the group ``/sweep``,
rewritten after every value, so an interrupted sweep keeps the finished values and a re-run
with the same settings skips them. The limit-cycle bound along the parameter comes from the
periodic-orbit branches of ``roa bifurcate`` (``/bifurcation`` of the sweep file or of
another run file): that is what fig:limit_cycles_norms draws beside the sweep.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import h5py
import numpy as np

from roa_cli.errors import InputError, StudyError
from roa_cli.store import runfile
from roa_cli.store.runfile import TEXT, open_run, replace_group
from roa_cli.store.layouts import SWEEP_LAYOUT, SWEEP_STATUSES
from roa_cli.store.schema import array_dataset, text_dataset

log = logging.getLogger(__name__)

LAYOUT = SWEEP_LAYOUT
GROUP = "sweep"
STATUSES = SWEEP_STATUSES


# --------------------------------------------------------------------------- stability
@dataclass
class Stability:
    """The equilibrium of interest x_e (n,) at one parameter value and its rightmost roots."""

    value: float
    x_e: np.ndarray
    unstable: int                      # roots with Re > 0 (with multiplicity)
    rightmost: Optional[complex]       # the rightmost root (None: none found)
    moved: bool = False                # x_e is not the study's equilibrium at this value

    @property
    def stable(self) -> bool:
        """Asymptotically stable: every root in the open left half-plane."""
        return self.rightmost is None or self.rightmost.real < 0.0


def stability_at(study, parameter: str, value: float) -> Stability:
    """Newton for x_e at ``parameter = value`` from the study's equilibrium (or 0), then the
    rightmost characteristic roots of the linearisation (docs/bifurcation.md)."""
    from roa_cli.equilibrium import local_stability, resolve
    from roa_cli.system import compile_system

    system = compile_system(study.system, {parameter: value})
    where = study.where("system.equilibrium")
    try:
        point = resolve(study.system, system, where, follow=True)
    except StudyError as exc:
        raise StudyError(f"at {parameter} = {value:g}: {exc.message}", **where) from None
    xe = point.x
    moved = point.how == "guess" and study.system.equilibrium is not None \
        and not study.system.equilibrium_guess
    ls = local_stability(system, xe)
    if ls is None:               # not differentiable at x_e: nothing is known of its stability
        return Stability(float(value), xe, 0, None, moved)
    return Stability(float(value), xe, ls.unstable, ls.rightmost, moved)


# --------------------------------------------------------------------------- results
@dataclass
class FamilyAt:
    """One family at one value: the primary bound and, if extracted, the secondary one."""

    name: str
    R_hat: Optional[float] = None
    argmin_p: Optional[list[float]] = None
    R_hat_T: Optional[float] = None
    t_min: Optional[float] = None
    verified: Optional[bool] = None

    def to_json(self) -> dict:
        return {"R_hat": self.R_hat, "argmin_p": self.argmin_p, "R_hat_T": self.R_hat_T,
                "t_min": self.t_min, "verified": self.verified}


@dataclass
class SweepPoint:
    value: float
    status: str = "pending"
    stable: Optional[bool] = None
    unstable: Optional[int] = None
    rightmost: Optional[complex] = None
    families: dict[str, FamilyAt] = field(default_factory=dict)
    trajectories: int = 0
    seconds: float = 0.0
    run_file: str = ""
    reason: str = ""
    #: the lower bound of ``roa lower`` at this value (``roa sweep --lower``; None: not
    #: computed, or the method does not apply: ``lower_note`` says why)
    R_check: Optional[float] = None
    lower_note: str = ""

    def _min(self, key, verified_only=False):
        best = None
        for f in self.families.values():
            v = getattr(f, key)
            if v is None or (verified_only and f.verified is False):
                continue
            if best is None or v < best[0]:
                best = (v, f.name)
        return best

    @property
    def R_hat(self) -> Optional[float]:
        """min over the families of the primary bound (None: none found, or not bounded)."""
        b = self._min("R_hat")
        return None if b is None else b[0]

    @property
    def R_hat_T(self) -> Optional[float]:
        """min over the families of the verified secondary bound."""
        b = self._min("R_hat_T", verified_only=True)
        return None if b is None else b[0]

    def to_json(self) -> dict:
        pb, sb = self._min("R_hat"), self._min("R_hat_T", verified_only=True)
        return {"value": self.value, "status": self.status, "stable": self.stable,
                "unstable_roots": self.unstable,
                "rightmost": None if self.rightmost is None else [self.rightmost.real,
                                                                  self.rightmost.imag],
                "R_hat": None if pb is None else pb[0],
                "R_hat_family": None if pb is None else pb[1],
                "R_hat_T": None if sb is None else sb[0],
                "R_hat_T_family": None if sb is None else sb[1],
                "families": {k: v.to_json() for k, v in self.families.items()},
                "trajectories": self.trajectories, "seconds": round(self.seconds, 3),
                "run_file": self.run_file or None, "reason": self.reason or None,
                "R_check": self.R_check, "lower_note": self.lower_note or None}


@dataclass
class SweepResult:
    parameter: str
    families: tuple[str, ...]
    points: list[SweepPoint]
    seconds: float = 0.0
    secondary: bool = False
    settings: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def values(self) -> np.ndarray:
        return np.array([p.value for p in self.points])

    def to_json(self) -> dict:
        return {"parameter": self.parameter, "families": list(self.families),
                "values": [p.to_json() for p in self.points],
                "unstable_values": [p.value for p in self.points if p.status == "unstable"],
                "secondary": self.secondary, "settings": self.settings,
                "seconds": round(self.seconds, 3), "notes": list(self.notes)}


# --------------------------------------------------------------------------- storage
def _settings_key(settings: dict) -> str:
    return json.dumps(settings, sort_keys=True)


def _write_group(f: h5py.File, res: SweepResult, params: dict[str, int],
                 seconds: float = math.nan) -> h5py.Group:
    """``/sweep`` with every value of ``res`` (pending ones as such), written whole as a new
    group that replaces the old one, then flushed: the file holds the old group or the new
    one, never half of each (docs/hdf5-layout.md, Durability; the old one's space is not
    reused before the flush, roa_cli.store.runfile._fcpl)."""
    pts = res.points
    V = len(pts)
    g = replace_group(f, GROUP)
    g.attrs["description"] = ("R5: bounds on the radius of attraction at each value of the "
                              "sweep parameter (primary def:hat_R_X, secondary eq:secondary); "
                              "unstable values have no bound")
    g.attrs["parameter"] = res.parameter
    g.attrs.create("families", data=list(res.families), dtype=TEXT)
    g.attrs["settings"] = _settings_key(res.settings)
    g.attrs["seconds"] = seconds

    def ds(parent, name, data, dtype, desc, unit):
        if dtype == TEXT:
            d = text_dataset(parent, name, data)
        else:
            d = array_dataset(parent, name, np.asarray(data, dtype=dtype))
        d.attrs["description"] = desc
        d.attrs["unit"] = unit
        return d

    def nan(v):
        return np.nan if v is None else v

    ds(g, "values", [p.value for p in pts], "f8", f"values of {res.parameter}",
       f"units of {res.parameter}")
    ds(g, "done", [p.status != "pending" for p in pts], "u1", "1 once the value is finished",
       "1")
    ds(g, "status", [p.status for p in pts], TEXT,
       "bounded | no bound found | unstable | failed | pending", "")
    ds(g, "reason", [p.reason for p in pts], TEXT, "why (for unstable or failed values)", "")
    ds(g, "stable", [-1 if p.stable is None else int(p.stable) for p in pts], "i1",
       "1 stable, 0 not, -1 not known", "1")
    ds(g, "unstable_roots", [-1 if p.unstable is None else p.unstable for p in pts], "i4",
       "characteristic roots with Re > 0", "1")
    ds(g, "rightmost", np.array([[np.nan, np.nan] if p.rightmost is None else
                                 [p.rightmost.real, p.rightmost.imag] for p in pts]
                                ).reshape(V, 2), "f8",
       "the rightmost characteristic root [re, im]", "1/time")
    ds(g, "R_hat", [nan(p.R_hat) for p in pts], "f8",
       "min over the families of the primary bound (NaN: none)", "norm")
    ds(g, "R_hat_T", [nan(p.R_hat_T) for p in pts], "f8",
       "min over the families of the verified secondary bound (NaN: none)", "norm")
    ds(g, "trajectories", [p.trajectories for p in pts], "i8",
       "trajectories simulated at this value", "1")
    ds(g, "seconds", [p.seconds if p.status != "pending" else np.nan for p in pts], "f8",
       "wall time of this value", "s")
    ds(g, "run_file", [p.run_file for p in pts], TEXT,
       "the run file of the study at this value (empty: not kept)", "")
    ds(g, "R_check", [nan(p.R_check) for p in pts], "f8", "lower bound R_check of roa lower "
       "(NaN: not computed or not applicable)", "norm")
    ds(g, "lower_note", [p.lower_note for p in pts], TEXT,
       "why there is no R_check (roa sweep --lower)", "")
    fg = g.create_group("families")
    for name in res.families:
        h = fg.create_group(name)
        h.attrs["description"] = f"family {name} at each value"
        fam = [p.families.get(name) for p in pts]
        for key, desc in (("R_hat", "primary bound def:hat_R_X (NaN: none)"),
                          ("R_hat_T", "secondary bound eq:secondary (NaN: none or not run)"),
                          ("t_min", "time of the minimising state of the secondary bound")):
            ds(h, key, [np.nan if fa is None else nan(getattr(fa, key)) for fa in fam], "f8",
               desc, "time" if key == "t_min" else "norm")
        ds(h, "argmin_p", np.array([np.full(params[name], np.nan) if fa is None or
                                    fa.argmin_p is None else fa.argmin_p for fa in fam],
                                   dtype=float).reshape(V, params[name]), "f8",
           "parameters p of the function attaining R_hat (NaN: none)", "")
        ds(h, "verified", [-1 if fa is None or fa.verified is None else int(fa.verified)
                           for fa in fam], "i1",
           "secondary bound confirmed by re-simulation (1), not (0), -1 n/a", "1")
    g.attrs["layout"] = LAYOUT          # last: a half-made group is not a sweep
    runfile.flush(f)
    return g


def _opt(v) -> Optional[float]:
    v = float(v)
    return v if math.isfinite(v) else None


def _str(v) -> str:
    return v.decode("utf-8") if isinstance(v, bytes) else str(v)


_DATASETS = ("values", "done", "status", "reason", "stable", "unstable_roots", "rightmost",
             "R_hat", "R_hat_T", "trajectories", "seconds", "run_file", "families")


def read_sweep(f: h5py.File) -> Optional[SweepResult]:
    """The ``/sweep`` group of a run file (None if there is none, or only a half-made one)."""
    if GROUP not in f:
        return None
    g = f[GROUP]
    if _str(g.attrs.get("layout", "")) != LAYOUT or any(k not in g for k in _DATASETS):
        return None
    fams = tuple(_str(s) for s in g.attrs.get("families", []))
    a = {k: g[k][...] for k in _DATASETS if k != "families"}
    fa = {}
    for name in fams:
        h = g["families"][name]
        fa[name] = {k: h[k][...] for k in ("R_hat", "R_hat_T", "t_min", "verified")}
        fa[name]["argmin_p"] = h["argmin_p"][...] if "argmin_p" in h else \
            np.full((a["values"].size, 1), np.nan)
    pts = []
    for i, v in enumerate(a["values"]):
        st, un, rm = int(a["stable"][i]), int(a["unstable_roots"][i]), a["rightmost"][i]
        pt = SweepPoint(float(v), _str(a["status"][i]) or "pending",
                        None if st < 0 else bool(st), None if un < 0 else un,
                        complex(rm[0], rm[1]) if np.isfinite(rm[0]) else None,
                        trajectories=int(a["trajectories"][i]),
                        seconds=float(np.nan_to_num(a["seconds"][i])),
                        run_file=_str(a["run_file"][i]), reason=_str(a["reason"][i]))
        if "R_check" in g:           # sweeps written before roa sweep --lower have none
            pt.R_check = _opt(g["R_check"][i])
            pt.lower_note = _str(g["lower_note"][i])
        if pt.status in ("bounded", "no bound found"):
            for name in fams:
                h = fa[name]
                ver = int(h["verified"][i])
                p = h["argmin_p"][i]
                pt.families[name] = FamilyAt(name, _opt(h["R_hat"][i]),
                                             [float(v) for v in p] if np.all(np.isfinite(p))
                                             else None,
                                             _opt(h["R_hat_T"][i]), _opt(h["t_min"][i]),
                                             None if ver < 0 else bool(ver))
        pts.append(pt)
    try:
        settings = json.loads(_str(g.attrs.get("settings", "{}")))
    except ValueError:
        settings = {}
    return SweepResult(_str(g.attrs["parameter"]), fams, pts,
                       seconds=float(g.attrs.get("seconds", 0.0)),
                       secondary=bool(settings.get("secondary", False)), settings=settings)


# --------------------------------------------------------------------------- the sweep
@dataclass
class _Sweep:
    """What every value of one sweep shares: the study, the chosen families and the scan,
    solver and output settings (run_sweep's arguments)."""

    study: object
    parameter: str
    names: tuple[str, ...]
    workdir: str
    keep: bool
    rays: Optional[int] = None
    half_rays: bool = False
    solver_overrides: Optional[dict] = None
    secondary: bool = True
    backend: Optional[str] = None
    refine: bool = False
    lower: bool = False
    progress_factory: Optional[Callable[[str], object]] = None
    executor: object = None


def run_sweep(study, path: str, *, families: Optional[tuple[str, ...]] = None,
              values: Optional[tuple[float, ...]] = None, rays: Optional[int] = None,
              half_rays: bool = False, solver_overrides: Optional[dict] = None,
              secondary: Optional[bool] = None, keep_runs: Optional[str] = None,
              backend: Optional[str] = None, refine: bool = False,
              on_value: Optional[Callable[[SweepPoint, int, int], None]] = None,
              progress_factory: Optional[Callable[[str], object]] = None,
              lower: bool = False, executor=None, resume: bool = False) -> SweepResult:
    """Sweep the study's ``sweep`` parameter (see the module docstring) into ``path``.

    ``families``/``values`` override the study's sweep section; ``rays``, ``half_rays``
    (directions with angle in [0, pi) only: p > 0 for one parameter) the scan's;
    ``secondary`` (None: on) the secondary extraction at every value; ``keep_runs`` a
    directory where the per-value run files stay (default: they are deleted after their
    bounds are read). ``on_value(point, i, count)`` is called after each value. ``lower``:
    R_check (roa_cli.lower) at each value where x_e is stable. ``executor``: where the
    simulations run (roa_cli.cluster; None: in this process). ``resume``: continue the
    stopped sweep in ``path`` (the same study, settings and values; InputError otherwise):
    its finished values are kept, the others computed. Without it a sweep also keeps the
    finished values of an earlier sweep with the same settings.
    """
    spec = study.sweep
    if spec is None:
        raise StudyError("this command needs the 'sweep' section, which the study does not have"
                         " (see docs/study-format.md)", file=study.source_path, key="sweep")
    if study.scan is None:
        raise StudyError("roa sweep runs the study's scan at every value: it needs the 'scan' "
                         "section", file=study.source_path, key="scan")
    names = tuple(families) if families else spec.families
    known = [f.name for f in study.families]
    for n in names:
        if n not in known:
            from roa_cli.expr.parse import suggestion

            raise InputError(f"unknown family '{n}'{suggestion(n, known)} (the study has: "
                             f"{', '.join(known)})", key="--families")
    vals = tuple(float(v) for v in (values if values else spec.values))
    use_secondary = True if secondary is None else bool(secondary)
    settings = {"families": list(names), "rays": rays, "half_rays": bool(half_rays),
                "solver": dict(solver_overrides or {}), "secondary": use_secondary,
                "refine": bool(refine), "lower": bool(lower), "scan": json.loads(json.dumps(
                    {k: getattr(study.scan, k) for k in ("scheme", "rays", "radius", "step",
                                                          "tolerance")}))}
    res = SweepResult(spec.parameter, names, [SweepPoint(v) for v in vals],
                      secondary=use_secondary, settings=settings)
    t0 = time.perf_counter()
    if resume:
        from roa_cli.store.runfile import check_resumable

        if os.path.exists(path) and os.path.getsize(path) > 0:
            check_resumable(path, study, GROUP)
    # the run file of the value in progress: next to the sweep file (removed when the sweep
    # ends or stops; a kill -9 leaves it, and the next sweep onto the file removes it)
    workdir = keep_runs or f"{path}.runs"
    os.makedirs(workdir, exist_ok=True)
    run = _Sweep(study, spec.parameter, names, workdir, keep_runs is not None, rays=rays,
                 half_rays=half_rays, solver_overrides=solver_overrides,
                 secondary=use_secondary, backend=backend, refine=refine, lower=lower,
                 progress_factory=progress_factory, executor=executor)
    try:
        with open_run(path, study, replaces=() if resume else (GROUP,)) as f:
            _sweep_into(f, run, res, path, resume=resume, on_value=on_value, t0=t0)
    finally:
        if keep_runs is None:
            shutil.rmtree(workdir, ignore_errors=True)
    res.seconds = time.perf_counter() - t0
    return res


def _sweep_into(f: h5py.File, run: _Sweep, res: SweepResult, path: str, *, resume: bool,
                on_value, t0: float) -> None:
    """The values of the sweep ``res`` one by one, ``/sweep`` of ``f`` rewritten after each:
    the finished values of an earlier sweep with the same settings are kept."""
    params = {fam.name: len(fam.params) for fam in run.study.families if fam.name in run.names}
    old = read_sweep(f)
    if resume:
        _check_resume(old, res, path)
    reuse = {}
    if old is not None and _settings_key(old.settings) == _settings_key(res.settings) and \
            tuple(old.families) == run.names:
        reuse = {p.value: p for p in old.points if p.status != "pending"}
    for i, pt in enumerate(res.points):
        if pt.value in reuse:
            res.points[i] = reuse[pt.value]
            log.info("sweep: %s = %g kept from the earlier run", run.parameter, pt.value)
    _write_group(f, res, params)
    count = len(res.points)
    for i, pt in enumerate(res.points):
        if pt.status != "pending":
            if on_value:
                on_value(pt, i, count)
            continue
        t1 = time.perf_counter()
        _one_value(run, pt)
        pt.seconds = time.perf_counter() - t1
        _write_group(f, res, params)         # this value is durable from here
        if on_value:
            on_value(pt, i, count)
    _write_group(f, res, params, time.perf_counter() - t0)


def _check_resume(old: Optional[SweepResult], res: SweepResult, path: str) -> None:
    """``--resume`` continues a stopped sweep of the same settings and values: InputError
    (exit code 2) for a file without one, or with other settings."""
    if old is None or all(p.status != "pending" for p in old.points):
        raise InputError(f"{path} has no stopped sweep to resume (its last sweep finished, or "
                         f"it has none); run without --resume", key="--resume")
    a, b = dict(old.settings), dict(res.settings)
    a["values"], b["values"] = [p.value for p in old.points], [p.value for p in res.points]
    runfile.same_arguments(_settings_key(a), _settings_key(b), "the stopped sweep")


def _one_value(run: _Sweep, pt: SweepPoint) -> None:
    """The stability, the scan (and the secondary extraction, R_check) at one value."""
    from roa_cli.scan.run import run_scan
    from roa_cli.study.overrides import study_at

    parameter, v = run.parameter, pt.value
    stab = stability_at(run.study, parameter, v)
    pt.stable, pt.unstable, pt.rightmost = stab.stable, stab.unstable, stab.rightmost
    if stab.moved:
        pt.reason = (f"x_e moves to {stab.x_e.tolist()} at {parameter} = {v:g} (Newton from "
                     "the study's equilibrium); bounds are measured from there")
    if not stab.stable:
        pt.status = "unstable"
        lam = stab.rightmost
        pt.reason = (f"x_e is not asymptotically stable: {stab.unstable} root(s) with Re > 0"
                     + ("" if lam is None else f", rightmost {lam.real:.4g} "
                        f"{'+' if lam.imag >= 0 else '-'} {abs(lam.imag):.4g}i")
                     + "; R_X = 0, no bound")
        return
    st_v = study_at(run.study, {parameter: v}, odd=True if run.half_rays else None,
                    rays=run.rays, families=run.names, equilibrium=stab.x_e)
    run_path = os.path.join(run.workdir, f"{parameter}={v:.12g}.h5")
    if os.path.exists(run_path):
        os.remove(run_path)
    bar = run.progress_factory(f"{parameter} = {v:g}") if run.progress_factory else None
    try:
        scan = run_scan(st_v, run_path, families=run.names,
                        solver_overrides=run.solver_overrides, backend=run.backend,
                        refine=run.refine, progress=bar, executor=run.executor)
    finally:
        if bar is not None and hasattr(bar, "close"):
            bar.close()
    pt.trajectories = scan.trajectories
    bounds = {b.family: b for b in scan.bounds}
    for fam in st_v.families:                 # in the study's order
        if fam.name in bounds:
            b = bounds[fam.name]
            pt.families[fam.name] = FamilyAt(fam.name, b.R_hat,
                                             None if b.R_hat is None else b.p)
    if run.secondary:
        for name, sec in _secondary(run_path, run).items():
            if name in pt.families:
                fa = pt.families[name]
                fa.R_hat_T, fa.t_min, fa.verified = sec["R_hat_T"], sec["t_min"], sec["verified"]
    pt.status = "bounded" if pt.R_hat is not None else "no bound found"
    pt.run_file = os.path.abspath(run_path) if run.keep else ""
    if run.lower:
        _lower_at(st_v, pt)


def _secondary(run_path: str, run: _Sweep) -> dict[str, dict]:
    """Run the secondary extraction (with verification) on a per-value run file; per family
    {R_hat_T, t_min, verified}."""
    from roa_cli.secondary import run_secondary

    res = run_secondary(run_path, backend=run.backend, solver_overrides=run.solver_overrides,
                        executor=run.executor)
    out = {}
    data = res.to_json()
    for name, fam in (data.get("families") or {}).items():
        out[name] = {"R_hat_T": fam.get("R_hat_T"), "t_min": fam.get("t_min"),
                     "verified": fam.get("verified")}
    return out


def _lower_at(study_v, pt: SweepPoint) -> None:
    """R_check of the study at one sweep value, or why the method does not apply there."""
    from roa_cli.lower.run import lower_bound

    try:
        pt.R_check = float(lower_bound(study_v).R_check)
    except InputError as exc:          # the method's refusals (docs/lower.md, section 0)
        pt.lower_note = exc.message
