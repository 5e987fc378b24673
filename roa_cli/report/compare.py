"""R4: several runs side by side (``roa compare A.h5 B.h5 ...``).

The bound tables of the runs (roa_cli.report.bounds) in one table, and overlays of the
figures whose axes the runs share: the bounds by source (always), the boundary points in the
(p1, p2) plane (runs with two-parameter families of the same parameter names), the curves
t -> ||x_t||_X of the best secondary functions (runs in the same space X), and the bounds
against the bifurcation/sweep parameter (runs with the same parameter).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from matplotlib.figure import Figure

from roa_cli.report import figures as F
from roa_cli.report.build import FigureOutcome, RunData, Skip, norms_data, plane_data
from roa_cli.report.read import read_secondary_curve

NAMES = {"bounds": "compare_bounds", "p1_p2_plane": "compare_p1_p2_plane",
         "Secondary": "compare_Secondary", "limit_cycles_norms": "compare_limit_cycles_norms"}
_MARKERS = ("o", "s", "^", "v", "D", "P", "X", "*")


@dataclass
class Run:
    label: str
    path: str
    data: RunData
    table: object      # roa_cli.report.bounds.BoundTable


def labels_for(paths: Sequence[str]) -> list[str]:
    """File stems, or the paths when stems repeat."""
    stems = [os.path.splitext(os.path.basename(p))[0] for p in paths]
    return stems if len(set(stems)) == len(stems) else list(paths)


def to_json(runs: Sequence[Run]) -> dict:
    out = []
    for r in runs:
        j = r.table.to_json()
        out.append({"label": r.label, "file": r.path, "study": j["study"], "norm": j["norm"],
                    "R_hat": j["R_hat"], "sources": j["sources"], "attained_by": j["attained_by"],
                    "bounds": j["bounds"]})
    best = [r for r in runs if r.table.R_hat is not None]
    return {"runs": out,
            "smallest": None if not best else min(best, key=lambda r: r.table.R_hat).label}


def fig_bounds(runs: Sequence[Run], path: str) -> Figure:
    """Grouped bars: per source kind the smallest verified bound of each run."""
    from roa_cli.report.bounds import CONTRACT_SOURCES

    keys = list(CONTRACT_SOURCES)
    fig = Figure(figsize=(1.8 + 1.5 * len(keys), 4.2), layout="constrained")
    ax = fig.add_subplot()
    w = 0.8 / max(1, len(runs))
    for k, r in enumerate(runs):
        src = r.table.sources()
        vals = [np.nan if src[s] is None else src[s] for s in keys]
        x = np.arange(len(keys)) + (k - (len(runs) - 1) / 2) * w
        ax.bar(x, vals, width=w, label=f"{r.label} ({F._space_symbol(r.table.space)})",
               color=F._FAMILY_COLORS[k % len(F._FAMILY_COLORS)])
        for xi, v in zip(x, vals):
            if np.isnan(v):
                ax.text(xi, 0.0, "none", rotation=90, ha="center", va="bottom", fontsize=7,
                        color="0.4")
        if r.table.R_hat is not None:
            ax.axhline(r.table.R_hat, ls="--", lw=0.8,
                       color=F._FAMILY_COLORS[k % len(F._FAMILY_COLORS)])
    ax.set_xticks(np.arange(len(keys)), [s.replace("_", " ") for s in keys])
    ax.set_xlim(-0.6, len(keys) - 0.4)
    ax.set_ylabel(r"upper bound on $R_X$ (dashed: $\hat R$ of the run)")
    ax.legend(fontsize=8)
    return F._save(fig, path)


def fig_plane(runs: Sequence[Run], path: str) -> Figure:
    """The boundary points of every run's two-parameter families in one (p1, p2) plane."""
    fig = Figure(figsize=(6.4, 5.8), layout="constrained")
    ax = fig.add_subplot()
    reach, params, drawn = 0.0, None, 0
    for k, r in enumerate(runs):
        try:
            fams, circles, _, prm = plane_data(r.data)
        except Skip:
            continue
        if params is not None and prm != params:
            continue
        params = prm
        c = F._FAMILY_COLORS[k % len(F._FAMILY_COLORS)]
        for j, fam in enumerate(fams):
            P = fam.boundary
            if P.shape[0]:
                o = F._hull_order(P)
                loop = np.concatenate((P[o], P[o[:1]]))
                z = 10 - k                           # the first run on top, hollow markers
                ax.plot(loop[:, 0], loop[:, 1], "-", color=c, lw=0.6, alpha=0.5, zorder=z)
                ax.plot(P[:, 0], P[:, 1], _MARKERS[j % len(_MARKERS)], color=c, ms=4,
                        mfc="none", ls="none", label=f"{r.label}: {fam.family}", zorder=z)
                reach = max(reach, float(np.max(np.abs(P))))
        for radius, label, style in circles:
            ax.add_patch(F.Circle((0, 0), radius, fill=False, ls=style, color=c, lw=1.1))
        drawn += 1
    if drawn < 1:
        raise Skip("no run has a star scan of a two-parameter family")
    lim = 1.1 * reach if reach > 0 else 1.0
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel(f"${F._label_state(params[0])}$")
    ax.set_ylabel(f"${F._label_state(params[1])}$")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(True, lw=0.3, alpha=0.5)
    return F._save(fig, path)


def fig_secondary(runs: Sequence[Run], path: str) -> Figure:
    """t -> ||x_t||_X of each run's best secondary function, with its R_hat^T."""
    fig = Figure(figsize=(7.2, 4.4), layout="constrained")
    ax = fig.add_subplot()
    space, drawn, top = None, 0, 0.0
    for k, r in enumerate(runs):
        sec = r.data.secondary
        b = None if sec is None else sec.best()
        if b is None or (space is not None and r.data.space != space):
            continue
        got = read_secondary_curve(r.data.f, b.name)
        if got is None:
            continue
        space = r.data.space
        t, rr, _ = got
        c = F._FAMILY_COLORS[k % len(F._FAMILY_COLORS)]
        ax.plot(t, rr, color=c, lw=0.8, label=f"{r.label}: {b.name}")
        ax.axhline(b.R_hat_T, color=c, ls="--", lw=0.9)
        top = max(top, 3.0 * max(b.R_hat_T, float(rr[0]) if rr.size else 0.0))
        drawn += 1
    if not drawn:
        raise Skip("no run has a verified secondary function (run `roa secondary`)")
    X = F._space_symbol(space)
    ax.set_ylim(0.0, top)
    ax.set_xlabel("$t$")
    ax.set_ylabel(f"$\\|x_t\\|_{{{X}}}$ (dashed: $\\hat R^{{\\mathcal{{T}}}}_{{{X}}}$)")
    ax.legend(fontsize=8)
    return F._save(fig, path)


def fig_norms(runs: Sequence[Run], path: str) -> Figure:
    """The bounds against the parameter of every run that has a sweep or orbit branches."""
    fig = Figure(figsize=(7.6, 4.8), layout="constrained")
    ax = fig.add_subplot()
    parameter, drawn = None, 0
    for k, r in enumerate(runs):
        try:
            nd = norms_data(r.data)
            curves, prm = nd.curves, nd.parameter
        except Skip:
            continue
        if parameter is not None and prm != parameter:
            continue
        parameter = prm
        c = F._FAMILY_COLORS[k % len(F._FAMILY_COLORS)]
        for cv in curves:
            if cv.style in ("-", "--", ":", "-."):
                ax.plot(cv.values, cv.bound, ls=cv.style, color=c, lw=1.2,
                        label=f"{r.label}: {cv.label}")
            else:
                ax.plot(cv.values, cv.bound, cv.style, color=c, ms=4, ls="none",
                        label=f"{r.label}: {cv.label}")
        drawn += 1
    if not drawn:
        raise Skip("no run has a sweep or periodic-orbit branches")
    ax.set_xlabel(f"${F._sym(parameter)}$")
    ax.set_ylabel("upper bound on $R_X$")
    ax.set_ylim(bottom=0.0)
    ax.legend(fontsize=7)
    ax.grid(True, lw=0.3, alpha=0.5)
    return F._save(fig, path)


_DRAW = {"bounds": fig_bounds, "p1_p2_plane": fig_plane, "Secondary": fig_secondary,
         "limit_cycles_norms": fig_norms}


def draw_overlays(runs: Sequence[Run], outdir: str, fmt: str = "png") -> list[FigureOutcome]:
    os.makedirs(outdir, exist_ok=True)
    out = []
    for key, fn in _DRAW.items():
        path = os.path.join(outdir, f"{NAMES[key]}.{fmt}")
        try:
            fn(runs, path)
            out.append(FigureOutcome(key, path, f"{len(runs)} runs", "compare"))
        except Skip as s:
            out.append(FigureOutcome(key, None, f"skipped: {s}", "compare"))
    return out
