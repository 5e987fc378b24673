"""The ``/bifurcation`` group of a run file (docs/bifurcation.md): write and read.

Written whole by ``roa bifurcate`` (an older group is replaced). Every dataset carries the
attributes ``description`` and ``unit``; roots are stored as (..., 2) float arrays of
(real part, imaginary part), padded with NaN where a point has fewer roots.
"""

from __future__ import annotations

import math

import h5py
import numpy as np

from roa_cli.errors import StoreError
from roa_cli.store.runfile import TEXT, replace_group

GROUP = "bifurcation"
LAYOUT = "roa-bifurcation/1"
#: roots kept per branch point (the rightmost ones)
BRANCH_ROOTS = 8
_DIRECTION = {"destabilizing": 1, "stabilizing": -1}


def _ds(g: h5py.Group, name: str, data, description: str, units: str, **attrs) -> h5py.Dataset:
    d = g.create_dataset(name, data=data)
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
    punits = f"units of the parameter {p}"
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
    h.create_dataset("method", data=[x.method for x in hp], shape=(len(hp),), dtype=TEXT)
    h["method"].attrs["description"] = "newton, or bisection where Newton failed"
    h["method"].attrs["unit"] = ""

    rc = g.create_group("real_crossings")
    rc.attrs["description"] = "a real root through 0 (fold or branch point of equilibria)"
    rx = result.real_crossings
    _ds(rc, "value", np.array([x.value for x in rx], dtype=float), f"value of {p}", punits)
    _ds(rc, "direction", np.array([_DIRECTION[x.direction] for x in rx], dtype=np.int8),
        "+1 destabilizing, -1 stabilizing", "1")
    _ds(rc, "d_lambda_dp", np.array([x.d_lambda_dp for x in rx], dtype=float),
        f"d lambda / d {p}", f"1/time per unit of {p}")

    e = g.create_group("equilibria")
    e.attrs["description"] = (f"every equilibrium found in the box at {p} = {result.target:g} "
                              f"by multi-start Newton ({result.starts} starts)")
    e.attrs["box_lower"] = result.box[0]
    e.attrs["box_upper"] = result.box[1]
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
    _ds(e, "stable", np.array([r.stable for r in eq], dtype=np.uint8),
        "1 if every characteristic root has negative real part", "1")
    _ds(e, "unstable", np.array([r.unstable for r in eq], dtype=np.int32),
        "number of roots with positive real part", "1")
    _ds(e, "of_interest", np.array([r.of_interest for r in eq], dtype=np.uint8),
        "1 for the equilibrium of interest", "1")
    _ds(e, "starts", np.array([r.starts for r in eq], dtype=np.int32),
        "Newton starts that converged to this equilibrium", "1")
    width = max([r.rightmost.size for r in eq] + [1])
    _ds(e, "rightmost", _roots_array([r.rightmost for r in eq], width),
        "rightmost characteristic roots, largest real part first, (equilibria, roots, "
        "[re, im]); NaN padding", "1/time")
    return g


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
        "equilibria": [{"x": x.tolist(), "norm": float(nm), "stable": bool(s),
                        "rightmost": _roots_list(r), "of_interest": bool(oi)}
                       for x, nm, s, r, oi in zip(e["x"][()], e["norm"][()], e["stable"][()],
                                                  e["rightmost"][()], e["of_interest"][()])],
        "R_hat_EQ": r_eq if math.isfinite(r_eq) else None,
        "branch": {"parameter": b["parameter"][()], "unstable": b["unstable"][()]},
    }
