"""The ``/bifurcation`` group of a run file (docs/bifurcation.md): write and read.

Written whole by ``roa bifurcate`` (an older group is replaced). Every dataset carries the
attributes ``description`` and ``unit``; roots are stored as (..., 2) float arrays of
(real part, imaginary part), padded with NaN where a point has fewer roots.
"""

from __future__ import annotations

import json
import math

import h5py
import numpy as np

from roa_cli.errors import StoreError
from roa_cli.store.runfile import TEXT, replace_group
from roa_cli.store.layouts import (BIFURCATION_LAYOUT, BRANCH_MULTIPLIERS,
                                   BRANCH_PROFILE_SAMPLES, BRANCH_ROOTS, TARGET_MULTIPLIERS,
                                   TARGET_PROFILE_SAMPLES)
from roa_cli.store.schema import CHECKSUM, text_dataset

GROUP = "bifurcation"
LAYOUT = BIFURCATION_LAYOUT
_DIRECTION = {"destabilizing": 1, "stabilizing": -1}


def _ds(g: h5py.Group, name: str, data, description: str, units: str, **attrs) -> h5py.Dataset:
    d = g.create_dataset(name, data=data, **CHECKSUM)
    d.attrs["description"] = description
    d.attrs["unit"] = units
    for k, v in attrs.items():
        d.attrs[k] = v
    return d


def _roots_array(rows: list[np.ndarray], width: int) -> np.ndarray:
    out = np.full((len(rows), width, 2), np.nan)
    for i, r in enumerate(rows):
        r = np.asarray(r, dtype=complex)[:width]
        out[i, :r.size, 0] = r.real
        out[i, :r.size, 1] = r.imag
    return out


def write_bifurcation(f: h5py.File, result) -> h5py.Group:
    """Write a :class:`roa_cli.bifurcation.analysis.BifurcationResult` into ``f/bifurcation``."""
    p = result.parameter
    n = len(result.states)
    g = replace_group(f, GROUP)
    g.attrs["layout"] = LAYOUT
    g.attrs["description"] = ("sec:BifApproach part 1: equilibria at the target, stability of "
                              "the equilibrium of interest along the parameter, Hopf points")
    g.attrs["parameter"] = p
    g.attrs["range"] = np.asarray(result.range, dtype=float)
    g.attrs["target"] = float(result.target)
    g.attrs["start"] = float(result.start)
    g.attrs.create("states", data=list(result.states), dtype=TEXT)
    g.attrs["norm_space"] = result.norm_space
    g.attrs["x_interest"] = np.asarray(result.x_interest, dtype=float)
    g.attrs["R_hat_EQ"] = math.nan if result.R_hat_EQ is None else float(result.R_hat_EQ)
    g.attrs["R_hat_EQ_description"] = ("smallest distance (study norm, constant functions) of "
                                       "another equilibrium to the equilibrium of interest "
                                       "(prop:invSet_notInDOA); NaN if there is none")
    g.attrs["seconds"] = float(result.seconds)
    g.attrs["notes"] = "; ".join(result.notes)

    _write_branch(g, result, n)
    _write_hopf(g, result, n)
    _write_real_crossings(g, result)
    _write_equilibria(g, result, n)
    if getattr(result, "orbits", None) is not None:      # part 2: the periodic orbits
        write_orbits(g, result.orbits, n)
    return g


def _write_branch(g: h5py.Group, result, n: int) -> None:
    """``g/branch``: the equilibrium of interest along the parameter."""
    p = result.parameter
    punits = f"units of the parameter {p}"
    br = result.branch
    b = g.create_group("branch")
    b.attrs["description"] = ("the equilibrium of interest along the parameter, from the "
                              "delay-free end, with step control")
    b.attrs["margin"] = br.margin
    b.attrs["rejected_steps"] = br.rejected
    b.attrs["ended_early"] = br.ended_early or ""
    pts = br.points
    _ds(b, "parameter", np.array([pt.p for pt in pts], dtype=float),
        f"values of {p} at the accepted branch points, ascending", punits)
    _ds(b, "unstable", np.array([pt.unstable for pt in pts], dtype=np.int32),
        "number of characteristic roots with positive real part (with multiplicity)", "1")
    _ds(b, "equilibrium", np.array([pt.x for pt in pts], dtype=float).reshape(len(pts), n),
        "the equilibrium x_e at each point, (points, states)", "state units")
    _ds(b, "rightmost_real", np.array([pt.rightmost_real for pt in pts], dtype=float),
        "largest real part of a characteristic root (-inf: none with Re >= -2 margin)",
        "1/time")
    _ds(b, "roots", _roots_array([pt.roots.roots for pt in pts], BRANCH_ROOTS),
        f"the (up to {BRANCH_ROOTS}) rightmost roots, (points, roots, [re, im]); NaN padding",
        "1/time")
    _ds(b, "degree", np.array([pt.roots.degree for pt in pts], dtype=np.int32),
        "Chebyshev degree N of the generator discretisation (0: an ODE, roots exact)", "1")


def _write_hopf(g: h5py.Group, result, n: int) -> None:
    """``g/hopf``: the Hopf points."""
    p = result.parameter
    punits = f"units of the parameter {p}"
    h = g.create_group("hopf")
    h.attrs["description"] = ("Hopf points: Delta(i omega; p) v = 0 refined by Newton; "
                              "direction +1 destabilizing (d Re lambda/dp > 0), -1 stabilizing")
    hp = result.hopf
    _ds(h, "value", np.array([x.value for x in hp], dtype=float), f"value of {p}", punits)
    _ds(h, "omega", np.array([x.omega for x in hp], dtype=float),
        "frequency omega of the crossing roots +-i omega", "rad/time")
    _ds(h, "direction", np.array([_DIRECTION[x.direction] for x in hp], dtype=np.int8),
        "+1 destabilizing, -1 stabilizing (sign of d Re lambda / dp)", "1")
    _ds(h, "d_re_dp", np.array([x.d_re_dp for x in hp], dtype=float),
        f"d Re(lambda) / d {p} at the Hopf point", f"1/time per unit of {p}")
    _ds(h, "residual", np.array([x.residual for x in hp], dtype=float),
        "||Delta(i omega; p) v||_2 with ||v||_2 = 1", "1/time")
    vec = np.zeros((len(hp), n, 2))
    for i, x in enumerate(hp):
        vec[i, :, 0], vec[i, :, 1] = x.vector.real, x.vector.imag
    _ds(h, "vector", vec, "null vector v of Delta(i omega; p), (points, states, [re, im])", "1")
    _ds(h, "multiplicity", np.array([x.multiplicity for x in hp], dtype=np.int32),
        "pairs of roots crossing at this point (2: a double Hopf point)", "1")
    _text(h, "method", [x.method for x in hp], "newton, or bisection where Newton failed")


def _write_real_crossings(g: h5py.Group, result) -> None:
    """``g/real_crossings``: real roots through 0."""
    p = result.parameter
    punits = f"units of the parameter {p}"
    rc = g.create_group("real_crossings")
    rc.attrs["description"] = "a real root through 0 (fold or branch point of equilibria)"
    rx = result.real_crossings
    _ds(rc, "value", np.array([x.value for x in rx], dtype=float), f"value of {p}", punits)
    _ds(rc, "direction", np.array([_DIRECTION[x.direction] for x in rx], dtype=np.int8),
        "+1 destabilizing, -1 stabilizing", "1")
    _ds(rc, "d_lambda_dp", np.array([x.d_lambda_dp for x in rx], dtype=float),
        f"d lambda / d {p}", f"1/time per unit of {p}")


def _write_equilibria(g: h5py.Group, result, n: int) -> None:
    """``g/equilibria``: every equilibrium found in the box at the target."""
    p = result.parameter
    e = g.create_group("equilibria")
    e.attrs["description"] = (f"every equilibrium found in the box at {p} = {result.target:g} "
                              f"by multi-start Newton ({result.starts} starts), sorted by "
                              f"distance from the equilibrium of interest")
    e.attrs["box_lower"] = result.box[0]
    e.attrs["box_upper"] = result.box[1]
    summ = result.search_summary()
    e.attrs["starts"] = int(summ["starts"])
    e.attrs["found"] = int(summ["found"])
    e.attrs["unseen_share"] = math.nan if summ["unseen_share"] is None else \
        float(summ["unseen_share"])
    e.attrs["unseen_share_description"] = (
        "Good-Turing estimate of the share of further Sobol starts in the box that would find "
        "an equilibrium not listed (equilibria reached by exactly one Sobol start / Sobol "
        "starts)")
    e.attrs["nearest_count"] = int(summ["nearest_count"])
    e.attrs["designs"] = ", ".join(f"{k} {v}" for k, v in summ["designs"].items())
    eq = result.equilibria
    _ds(e, "x", np.array([r.x for r in eq], dtype=float).reshape(len(eq), n),
        "equilibria, (equilibria, states); the first is the equilibrium of interest",
        "state units")
    _ds(e, "norm", np.array([r.norm for r in eq], dtype=float),
        f"norm of the constant function x in the study's space ({result.norm_space})",
        "state units")
    _ds(e, "distance", np.array([r.distance for r in eq], dtype=float),
        "norm of x - x_interest (an upper bound on R_X for every other equilibrium)",
        "state units")
    _ds(e, "stable", np.array([2 if r.stable is None else r.stable for r in eq],
                              dtype=np.uint8),
        "1 if every characteristic root has negative real part, 0 if not, 2 if the roots "
        "were not computed", "1")
    _ds(e, "unstable", np.array([-1 if r.unstable is None else r.unstable for r in eq],
                                dtype=np.int32),
        "number of roots with positive real part (-1: roots not computed)", "1")
    _ds(e, "of_interest", np.array([r.of_interest for r in eq], dtype=np.uint8),
        "1 for the equilibrium of interest", "1")
    _ds(e, "starts", np.array([r.starts for r in eq], dtype=np.int32),
        "Newton starts that converged to this equilibrium", "1")
    width = max([r.rightmost.size for r in eq] + [1])
    _ds(e, "rightmost", _roots_array([r.rightmost for r in eq], width),
        "rightmost characteristic roots, largest real part first, (equilibria, roots, "
        "[re, im]); NaN padding", "1/time")




def _roots_list(a: np.ndarray) -> list[list[float]]:
    return [[float(r[0]), float(r[1])] for r in a if np.isfinite(r[0])]


def read_bifurcation(f: h5py.File) -> dict:
    """The stored group as plain data (the contract's JSON fields and the branch)."""
    if GROUP not in f:
        raise StoreError("the run file has no bifurcation results (run `roa bifurcate`)")
    g = f[GROUP]
    if str(g.attrs.get("layout", "")) != LAYOUT:
        raise StoreError(f"unknown bifurcation layout {g.attrs.get('layout')!s}")
    inv = {v: k for k, v in _DIRECTION.items()}
    h, e, b = g["hopf"], g["equilibria"], g["branch"]
    r_eq = float(g.attrs["R_hat_EQ"])
    return {
        "parameter": str(g.attrs["parameter"]),
        "target": float(g.attrs["target"]),
        "hopf": [{"value": float(v), "omega": float(w), "direction": inv[int(d)]}
                 for v, w, d in zip(h["value"][()], h["omega"][()], h["direction"][()])],
        "equilibria": [{"x": x.tolist(), "norm": float(nm),
                        "stable": None if int(s) == 2 else bool(s),
                        "rightmost": _roots_list(r), "of_interest": bool(oi)}
                       for x, nm, s, r, oi in zip(e["x"][()], e["norm"][()], e["stable"][()],
                                                  e["rightmost"][()], e["of_interest"][()])],
        "R_hat_EQ": r_eq if math.isfinite(r_eq) else None,
        "branch": {"parameter": b["parameter"][()], "unstable": b["unstable"][()]},
    }


# ----------------------------------------------------------------------------------------------
# part 2: periodic orbits (roa_cli.bifurcation.orbits), the group /bifurcation/orbits



def _text(g: h5py.Group, name: str, items, description: str) -> None:
    items = [str(x) for x in items]
    text_dataset(g, name, items).attrs["description"] = description
    g[name].attrs["unit"] = ""


def _mult_array(rows, width: int) -> np.ndarray:
    return _roots_array([np.zeros(0) if r is None else r for r in rows], width)


def write_orbits(g: h5py.Group, orbits, n: int) -> h5py.Group:
    """Write an :class:`roa_cli.bifurcation.orbits.OrbitsResult` into ``g/orbits``."""
    o = g.create_group("orbits")
    o.attrs["description"] = ("sec:BifApproach part 2: branches of periodic orbits from every "
                              "Hopf point (collocation, eq:BVP), Floquet multipliers, and the "
                              "orbits at the target with min_t ||x_t - x_e||_X")
    o.attrs["parameter"] = orbits.parameter
    o.attrs["target"] = float(orbits.target)
    r = orbits.R_hat_LC
    o.attrs["R_hat_LC"] = math.nan if r is None else float(r)
    o.attrs["R_hat_LC_description"] = ("smallest min over t of ||x_t - x_e||_X over the orbits "
                                       "at the target (prop:invSet_notInDOA); NaN if none")
    o.attrs["norm_space"] = orbits.norm_space
    o.attrs["intervals"] = int(orbits.settings.intervals)
    o.attrs["degree"] = int(orbits.settings.degree)
    o.attrs["seconds"] = float(orbits.seconds)
    o.attrs["shift_applicable"] = bool(orbits.shift_applicable)
    o.attrs["unmatched_images"] = int(orbits.unmatched_images)
    o.attrs["failures"] = "; ".join(orbits.failures)

    bs = o.create_group("branches")
    bs.attrs["description"] = "one group per Hopf point (its index in /bifurcation/hopf)"
    for br, curve, em in zip(orbits.branches, orbits.curves, orbits.emergence):
        _write_orbit_branch(bs, br, curve, em, orbits, n)
    _write_target(o, orbits, n)
    return o


def _write_orbit_branch(bs: h5py.Group, br, curve: dict, em: dict, orbits, n: int) -> None:
    """``bs/<Hopf index>``: one branch of periodic orbits with its norm curve."""
    p = orbits.parameter
    punits = f"units of the parameter {p}"
    S = BRANCH_PROFILE_SAMPLES
    b = bs.create_group(str(br.index))
    b.attrs["hopf_value"] = br.hopf_value
    b.attrs["hopf_omega"] = br.hopf_omega
    b.attrs["hopf_direction"] = br.hopf_direction
    b.attrs["criticality"] = br.criticality
    b.attrs["emerges"] = int(br.emerges)
    b.attrs["emergence_consistent"] = -1 if em.get("consistent") is None \
        else int(bool(em["consistent"]))
    b.attrs["end"] = br.end
    b.attrs["end_kind"] = br.end_kind
    b.attrs["end_hopf"] = -1 if br.end_hopf is None else int(br.end_hopf)
    b.attrs["rejected_steps"] = int(br.rejected)
    b.attrs["newton_steps"] = int(br.newton_steps)
    b.attrs["seconds"] = float(br.seconds)
    pts = br.points
    P = len(pts)
    _ds(b, "parameter", np.array([pt.parameter for pt in pts], dtype=float),
        f"value of {p} at the branch points, in continuation order (the first is the "
        f"Hopf point)", punits)
    _ds(b, "period", np.array([pt.period for pt in pts], dtype=float), "period T", "time")
    _ds(b, "amplitude", np.array([pt.amplitude for pt in pts], dtype=float),
        "max over the orbit of ||x(t) - mean x||_2", "state units")
    _ds(b, "min_norm", np.asarray(curve["min_norm"], dtype=float),
        f"min over t of ||x_t - x_e|| in the study's norm ({orbits.norm_space}): "
        f"R_hat_LC along the branch (fig:limit_cycles_norms)", "state units")
    _ds(b, "min_norm_pc", np.asarray(curve["min_norm_pc"], dtype=float),
        "the same in PC (uniform norm), sampled windows (figure accuracy); NaN if not "
        "computed", "state units")
    _ds(b, "unstable", np.array([-1 if pt.unstable is None else pt.unstable for pt in pts],
                                dtype=np.int32),
        "Floquet multipliers with |mu| > 1, the trivial one excluded (-1: not computed)",
        "1")
    _ds(b, "trivial_error", np.array([math.nan if pt.multipliers is None else
                                      pt.multipliers.trivial_error for pt in pts]),
        "|mu_trivial - 1|: accuracy of the discretised monodromy operator", "1")
    _ds(b, "multipliers", _mult_array([None if pt.multipliers is None else
                                       pt.multipliers.leading(BRANCH_MULTIPLIERS)
                                       for pt in pts], BRANCH_MULTIPLIERS),
        f"the {BRANCH_MULTIPLIERS} largest nontrivial Floquet multipliers, (points, "
        f"multipliers, [re, im]); NaN padding", "1")
    _ds(b, "arclength", np.array([pt.arclength for pt in pts], dtype=float),
        "pseudo-arclength from the Hopf point (int |z|^2 ds + T^2 + p^2 metric)", "1")
    _ds(b, "degenerate", np.array([pt.degenerate for pt in pts], dtype=np.uint8),
        "1 for the Hopf point itself (amplitude 0)", "1")
    _ds(b, "error_estimate", np.array([pt.error_estimate for pt in pts], dtype=float),
        "estimated largest local collocation error (error monitor)", "state units")
    prof = np.zeros((P, S, n))
    for i, pt in enumerate(pts):
        prof[i] = pt.profile.samples(S)
    _ds(b, "profiles", prof, f"x(s T) at s = k / {S}, (points, phases, states)",
        "state units")
    sp = b.create_group("special_points")
    sp.attrs["description"] = ("folds, period doublings, torus and branch points between "
                               "points index and index + 1")
    spec = br.specials
    _text(sp, "kind", [x.kind for x in spec], "fold | period_doubling | torus | "
          "branch_point")
    _ds(sp, "index", np.array([x.index for x in spec], dtype=np.int32),
        "between branch points index and index + 1", "1")
    _ds(sp, "parameter", np.array([x.parameter for x in spec], dtype=float),
        f"interpolated value of {p}", punits)
    _ds(sp, "period", np.array([x.period for x in spec], dtype=float), "period", "time")
    _ds(sp, "multiplier", _mult_array([np.array([] if x.multiplier is None else
                                                [x.multiplier]) for x in spec], 1)
        .reshape(len(spec), 2), "the multiplier at the crossing (NaN for a fold)", "1")



def _write_target(o: h5py.Group, orbits, n: int) -> None:
    """``o/target``: the orbits at the target, re-solved on the finest mesh."""
    p = orbits.parameter
    punits = f"units of the parameter {p}"
    t = o.create_group("target")
    t.attrs["description"] = (f"every periodic orbit found at {p} = {orbits.target:g}, "
                              "re-solved on the finest refined mesh")
    at = orbits.at_target
    O = len(at)
    _ds(t, "branch", np.array([x.branch for x in at], dtype=np.int32),
        "the branch (Hopf point index) the orbit was found on", "1")
    _ds(t, "shift", np.array([x.shift for x in at], dtype=np.int32),
        "0, or j: the image of an orbit of the branch at target - j T", "1")
    _ds(t, "parameter", np.array([x.point.parameter for x in at], dtype=float),
        f"value of {p}", punits)
    _ds(t, "period", np.array([x.period for x in at], dtype=float), "period T", "time")
    _ds(t, "min_norm", np.array([x.min_norm for x in at], dtype=float),
        f"min over t of ||x_t - x_e|| ({orbits.norm_space})", "state units")
    _ds(t, "min_norm_pc", np.array([x.min_norm_pc for x in at], dtype=float),
        "min over t of ||x_t - x_e||_PC", "state units")
    _ds(t, "t_min", np.array([x.t_min for x in at], dtype=float),
        "a time in [0, T) where the minimum is attained (t = s T of the profile)", "time")
    _ds(t, "unstable", np.array([-1 if x.unstable is None else x.unstable for x in at],
                                dtype=np.int32), "unstable Floquet multipliers", "1")
    _ds(t, "stable", np.array([x.point.multipliers is not None and x.point.multipliers.stable
                               for x in at], dtype=np.uint8), "1 if orbitally stable", "1")
    _ds(t, "trivial_error", np.array([math.nan if x.point.multipliers is None else
                                      x.point.multipliers.trivial_error for x in at]),
        "|mu_trivial - 1|", "1")
    _ds(t, "amplitude", np.array([x.amplitude for x in at], dtype=float),
        "max over the orbit of ||x(t) - mean x||_2", "state units")
    _ds(t, "multipliers", _mult_array([None if x.point.multipliers is None else
                                       x.point.multipliers.leading(TARGET_MULTIPLIERS)
                                       for x in at], TARGET_MULTIPLIERS),
        "the largest nontrivial multipliers, (orbits, multipliers, [re, im])", "1")
    prof = np.zeros((O, TARGET_PROFILE_SAMPLES, n))
    for i, x in enumerate(at):
        prof[i] = x.point.profile.samples(TARGET_PROFILE_SAMPLES)
    _ds(t, "profiles", prof, f"x(s T) at s = k / {TARGET_PROFILE_SAMPLES}, (orbits, phases, "
        f"states)", "state units")
    R = max([len(x.refinement) for x in at] + [1])
    ref = np.full((O, R, 4), np.nan)
    for i, x in enumerate(at):
        for j, row in enumerate(x.refinement):
            ref[i, j, 0], ref[i, j, 1] = row["intervals"], row["degree"]
            if row.get("ok"):
                ref[i, j, 2], ref[i, j, 3] = row["period"], row["min_norm"]
    _ds(t, "refinement", ref, "convergence table: (orbits, meshes, [intervals, degree, period, "
        "min_norm]); NaN where the solve failed", "mixed")
    sims = [x.simulation for x in at]
    _text(t, "simulation_verdict", ["" if s_ is None else s_.verdict for s_ in sims],
          "time simulation from next to the orbit: stays near / leaves after k periods "
          "(unstable), returns / does not return (stable)")
    _ds(t, "simulation_consistent", np.array([-1 if s_ is None else int(s_.consistent)
                                              for s_ in sims], dtype=np.int8),
        "1 if the simulation agrees with the multipliers, 0 if not, -1 not run", "1")
    _ds(t, "simulation_growth", np.array([math.nan if s_ is None else s_.growth
                                          for s_ in sims], dtype=float),
        "fitted growth of the distance to the orbit per period", "1")
    _ds(t, "simulation_expected", np.array([math.nan if s_ is None else s_.expected
                                            for s_ in sims], dtype=float),
        "largest |mu| of the nontrivial multipliers", "1")
    _ds(t, "shift_matches", np.array([len(x.shift_checks) for x in at], dtype=np.int32),
        "how often the orbit was found again on a branch at target - j T", "1")


def read_orbits(f: h5py.File) -> dict | None:
    """The stored periodic orbits as plain data (None if ``roa bifurcate`` did not compute
    them): {parameter, target, R_hat_LC, norm_space, branches: [{index, hopf_value, ...,
    datasets}], target_orbits: {datasets}}."""
    if GROUP not in f or "orbits" not in f[GROUP]:
        return None
    o = f[GROUP]["orbits"]
    r = float(o.attrs["R_hat_LC"])
    out = {"parameter": str(o.attrs["parameter"]), "target": float(o.attrs["target"]),
           "R_hat_LC": r if math.isfinite(r) else None,
           "norm_space": str(o.attrs["norm_space"]), "branches": [], "target_orbits": {}}
    for name in sorted(o["branches"], key=int):
        b = o["branches"][name]
        item = {"index": int(name)}
        item.update({k: (v.item() if hasattr(v, "item") else v) for k, v in b.attrs.items()})
        for k, d in b.items():
            if isinstance(d, h5py.Dataset):
                item[k] = d[()]
        item["special_points"] = {k: d[()] for k, d in b["special_points"].items()}
        out["branches"].append(item)
    out["target_orbits"] = {k: d[()] for k, d in o["target"].items()}
    return out


# ----------------------------------------------------------------------------------------------
# the progress of a running `roa bifurcate`: the group /bifurcation_resume

PROGRESS = "bifurcation_resume"


def _json(obj) -> str:
    return json.dumps(obj, sort_keys=True)        # floats as repr: read back bit for bit


def _cx(z) -> list | None:
    return None if z is None else [float(complex(z).real), float(complex(z).imag)]


def save_branch(g: h5py.Group, br, curve: dict | None, state: dict | None = None) -> None:
    """A branch of periodic orbits (a roa_cli.bifurcation.continuation.OrbitBranch) into
    ``g/<index>``, every number as it is in memory, so :func:`load_branch` gives back the same
    branch bit for bit: a finished one with its curve (OrbitAnalysis.curve), or one in
    progress with the continuation loop's ``state`` (``partial``)."""
    b = replace_group(g, str(br.index))
    if state is not None:
        b.attrs["partial"] = _json(state)
    meta = {k: getattr(br, k) for k in ("index", "parameter", "hopf_value", "hopf_omega",
                                        "hopf_direction", "end", "end_kind", "end_hopf",
                                        "rejected", "newton_steps", "newton_seconds",
                                        "seconds", "floquet_seconds")}
    meta["specials"] = [{"kind": s.kind, "index": s.index, "parameter": s.parameter,
                         "period": s.period, "multiplier": _cx(s.multiplier)}
                        for s in br.specials]
    meta["failures"] = [dict(reason=f.reason, parameter=f.parameter, period=f.period,
                             step=f.step, after=f.after, kind=f.kind) for f in br.failures]
    pts = br.points
    meta["methods"] = [None if pt.multipliers is None else pt.multipliers.method for pt in pts]
    meta["n"] = [int(pt.n) for pt in pts]
    b.attrs["branch"] = _json(meta)

    def cat(arrays, dtype=float):
        return np.concatenate([np.asarray(a, dtype=dtype).ravel() for a in arrays]) \
            if arrays else np.zeros(0, dtype=dtype)

    has_t = [pt.tangent is not None for pt in pts]
    first: dict[int, int] = {}     # points that share one Mesh object (the code tests `is`)
    mesh_id = [first.setdefault(id(pt.mesh), i) for i, pt in enumerate(pts)]
    mult = [pt.multipliers for pt in pts]
    cols = {
        "u": cat([pt.u for pt in pts]), "u_len": [pt.u.size for pt in pts],
        "tangent": cat([pt.tangent for pt in pts if pt.tangent is not None]),
        "has_tangent": has_t,
        "mesh": cat([pt.mesh.points for pt in pts]), "mesh_len": [pt.mesh.points.size
                                                               for pt in pts],
        "degree": [pt.mesh.degree for pt in pts], "mesh_id": mesh_id,
        "mult": cat([m.values for m in mult if m is not None], complex),
        "mult_len": [-1 if m is None else m.values.size for m in mult],
        "mult_trivial": [-1 if m is None else m.trivial for m in mult],
        "mult_size": [-1 if m is None else m.size for m in mult],
        "iterations": [pt.iterations for pt in pts], "arclength": [pt.arclength for pt in pts],
        "degenerate": [pt.degenerate for pt in pts],
        "error_estimate": [pt.error_estimate for pt in pts],
    }
    for k, v in cols.items():
        b.create_dataset(k, data=np.asarray(v), **CHECKSUM)
    for k in ("parameter", "min_norm", "min_norm_pc"):
        if curve is not None:
            b.create_dataset(f"curve_{k}", data=np.asarray(curve[k], dtype=float),
                             **CHECKSUM)


def load_branch(g: h5py.Group, index: int, partial: bool = False):
    """(OrbitBranch, curve) of a finished branch stored by :func:`save_branch` (``partial``:
    (OrbitBranch, state) of one in progress), or None if there is none."""
    from roa_cli.bifurcation import collocation as co
    from roa_cli.bifurcation.continuation import Failure, OrbitBranch, OrbitPoint, SpecialPoint
    from roa_cli.bifurcation.floquet import Multipliers

    b = g.get(str(index))
    if b is None or ("partial" in b.attrs) != partial:
        return None
    meta = json.loads(str(b.attrs["branch"]))
    d = {k: b[k][()] for k in b}
    br = OrbitBranch(**{k: meta[k] for k in ("index", "parameter", "hopf_value", "hopf_omega",
                                               "hopf_direction", "end", "end_kind", "end_hopf",
                                               "rejected", "newton_steps", "newton_seconds",
                                               "seconds", "floquet_seconds")})
    br.specials = [SpecialPoint(s["kind"], s["index"], s["parameter"], s["period"],
                                None if s["multiplier"] is None else complex(*s["multiplier"]))
                   for s in meta["specials"]]
    br.failures = [Failure(**f) for f in meta["failures"]]
    at = {"u": 0, "tangent": 0, "mesh": 0, "mult": 0}
    meshes: dict[int, co.Mesh] = {}
    for i in range(d["u_len"].size):
        def take(key, size):
            v = d[key][at[key]:at[key] + size]
            at[key] += size
            return v.copy()
        u = take("u", int(d["u_len"][i]))
        tangent = take("tangent", u.size) if d["has_tangent"][i] else None
        mesh = co.Mesh(take("mesh", int(d["mesh_len"][i])), int(d["degree"][i]))
        mesh = meshes.setdefault(int(d["mesh_id"][i]), mesh)
        m = None
        if d["mult_len"][i] >= 0:
            m = Multipliers(values=take("mult", int(d["mult_len"][i])),
                            trivial=int(d["mult_trivial"][i]), size=int(d["mult_size"][i]),
                            method=meta["methods"][i])
        br.points.append(OrbitPoint(u=u, mesh=mesh, n=meta["n"][i], tangent=tangent,
                                    multipliers=m, iterations=int(d["iterations"][i]),
                                    arclength=float(d["arclength"][i]),
                                    degenerate=bool(d["degenerate"][i]),
                                    error_estimate=float(d["error_estimate"][i])))
    if partial:
        return br, json.loads(str(b.attrs["partial"]))
    curve = {k: d[f"curve_{k}"] for k in ("parameter", "min_norm", "min_norm_pc")}
    return br, curve


class Progress:
    """The durable progress of ``roa bifurcate`` in ``/bifurcation_resume``: every finished
    branch of periodic orbits and, every few seconds, the one in progress
    (:func:`save_branch`), flushed at once, so a stop keeps them and ``--resume`` continues
    from them; removed when the run ends (its results are then all in
    ``/bifurcation``). ``record``: the run's arguments (JSON), which a resume must repeat."""

    def __init__(self, f: h5py.File, record: str, resume: bool, path: str):
        from roa_cli.errors import InputError
        from roa_cli.store import runfile

        self.f = f
        if resume:
            g = f.get(PROGRESS)
            if g is None:
                raise InputError(f"{path} has no stopped bifurcate run to resume (its last one "
                                 f"finished, or it has none); run without --resume",
                                 key="--resume")
            runfile.same_arguments(str(g.attrs.get("arguments", "{}")), record,
                                   "the stopped bifurcate run")
        else:
            g = replace_group(f, PROGRESS)
            g.attrs["description"] = ("finished branches of a roa bifurcate run that has not "
                                      "ended (continued by roa bifurcate --resume)")
            g.attrs["arguments"] = record
        self.g = g.require_group("branches")
        self.kept = 0
        runfile.flush(f)

    def load(self, index: int):
        out = load_branch(self.g, index)
        self.kept += out is not None
        return out

    def partial(self, index: int):
        """(branch, loop state) of branch ``index`` saved while in progress, or None."""
        return load_branch(self.g, index, partial=True)

    def save(self, br, curve: dict | None, state: dict | None = None) -> None:
        """Keep a finished branch and its curve, or (``state``) one in progress."""
        from roa_cli.store import runfile

        save_branch(self.g, br, curve, state)
        runfile.flush(self.f)

    def finish(self) -> None:
        """The run ended: its results are in /bifurcation (written before, same flush)."""
        if PROGRESS in self.f:
            del self.f[PROGRESS]
