"""The paper's figures, one function per figure, drawn with matplotlib's object API (Agg, no
pyplot, no display): each takes plain data (the dataclasses below, built from a run file by
roa_cli.report.build) and a path, saves one file and returns the Figure (tests inspect it).

| function | paper | file name |
| --- | --- | --- |
| :func:`fig_scalar_example` | fig:scalarExample | ``fig_scalarExample.<fmt>`` |
| :func:`fig_roa_pixel` | fig:ROA_pixel | ``fig_ROA_pixel.<fmt>`` |
| :func:`fig_secondary` | fig:Secondary | ``fig_Secondary.<fmt>`` |
| :func:`fig_p1_p2_plane` | fig:p1_p2_plane | ``fig_p1_p2_plane.<fmt>`` |
| :func:`fig_limit_cycles` | fig:limit_cycles | ``fig_limit_cycles.<fmt>`` |
| :func:`fig_limit_cycles_norms` | fig:limit_cycles_norms | ``fig_limit_cycles_norms.<fmt>`` |
| :func:`plot_probe` | (``roa test --plot``) | the path given |

Symbols as in the paper: x(t; phi), ||x_t||_X, p_1, p_2, R_hat^k_X, R_hat^T_X, R_hat^LC_X.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch

from roa_cli.report.read import OrbitProfile

#: stable file stems
NAMES = {
    "scalarExample": "fig_scalarExample",
    "ROA_pixel": "fig_ROA_pixel",
    "Secondary": "fig_Secondary",
    "p1_p2_plane": "fig_p1_p2_plane",
    "limit_cycles": "fig_limit_cycles",
    "limit_cycles_norms": "fig_limit_cycles_norms",
}

FORMATS = ("png", "pdf", "svg")
NONCONVERGENT = ("diverged", "escaped")
_FAMILY_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink",
                  "tab:olive", "tab:cyan", "tab:gray")


def _space_symbol(space: str) -> str:
    return {"pc": "PC", "quotient": "Q", "m2": "M^2"}.get(space, "X")


def _save(fig: Figure, path: str) -> Figure:
    fig.savefig(path, dpi=130)
    return fig


def _label_state(name: str) -> str:
    """x1 -> x_{1}, p2 -> p_{2}, x -> x (mathtext)."""
    head = name.rstrip("0123456789")
    tail = name[len(head):]
    return f"{head}_{{{tail}}}" if tail and head else name


# --------------------------------------------------------------------------- fig:scalarExample
@dataclass
class Solution:
    """x(t; phi) of one initial function: the function on [-tau, 0] and the samples after."""

    modulus: float            # |p| along the ray
    p: np.ndarray             # (m,)
    norm: float               # ||phi||_X
    verdict: str
    theta: np.ndarray         # (J,) nondecreasing, in [-tau, 0] (a repeated node is a jump)
    phi: np.ndarray           # (J, n)
    t: np.ndarray             # (N,)
    x: np.ndarray             # (N, n)


@dataclass
class ScalarPanel:
    family: str
    phi_text: tuple[str, ...]
    states: tuple[str, ...]
    tau: float
    R_hat: Optional[float]
    solutions: list[Solution]


def fig_scalar_example(panels: Sequence[ScalarPanel], path: str, *, space: str = "pc",
                       t_show: Optional[float] = None) -> Figure:
    """fig:scalarExample: solutions x(t; phi) of each family near its critical p; converged
    ones (phi in D_X) black, the others red; one column per family, one row per state."""
    n = max(len(p.states) for p in panels)
    cols = len(panels)
    fig = Figure(figsize=(3.3 * cols + 0.6, 2.8 * n + 0.7), layout="constrained")
    axes = fig.subplots(n, cols, squeeze=False)
    X = _space_symbol(space)
    for j, pan in enumerate(panels):
        decided = [s.t[-1] for s in pan.solutions if s.t.size]
        t_hi = t_show if t_show is not None else (max(decided) if decided else pan.tau)
        scale = max([np.max(np.abs(s.phi)) for s in pan.solutions if s.phi.size] + [1e-12])
        for i in range(n):
            ax = axes[i, j]
            if i >= len(pan.states):
                ax.set_visible(False)
                continue
            for s in pan.solutions:
                ok = s.verdict == "converged"
                color = "black" if ok else "tab:red"
                tt = np.concatenate((s.theta, s.t))
                xx = np.concatenate((s.phi[:, i], s.x[:, i]))
                keep = tt <= t_hi
                ax.plot(tt[keep], xx[keep], color=color, lw=0.9, alpha=0.9 if ok else 0.8)
            ax.axvline(0.0, color="0.6", lw=0.6, ls=":")
            ax.set_xlim(-pan.tau, t_hi)
            ax.set_ylim(-2.2 * scale, 2.2 * scale)
            ax.set_xlabel("$t$")
            ax.set_ylabel(f"${_label_state(pan.states[i])}(t;\\phi)$")
            if i == 0:
                bound = "none found" if pan.R_hat is None else f"{pan.R_hat:.4g}"
                ax.set_title(f"{pan.family}: $\\phi$ = {', '.join(pan.phi_text)}\n"
                             f"$\\hat R_{{{X}}}$ = {bound}", fontsize=9)
    fig.legend(handles=[Line2D([], [], color="black", label=r"$\phi\in\mathcal{D}_X$ (converged)"),
                        Line2D([], [], color="tab:red", label="not zero-convergent")],
               loc="outside lower center", ncols=2, fontsize=8)
    return _save(fig, path)


# --------------------------------------------------------------------------- fig:ROA_pixel
@dataclass
class PixelMap:
    family: str
    params: tuple[str, str]
    phi_text: tuple[str, ...]
    p1: np.ndarray            # (I,)
    p2: np.ndarray            # (J,)
    verdict: np.ndarray       # (I, J) verdict names ('' not simulated)


_PIXEL = {"converged": 0, "diverged": 1, "escaped": 1, "undecided": 2, "failed": 3, "": 4}
_PIXEL_COLORS = ("black", "white", "0.65", "tab:orange", "tab:blue")


def fig_roa_pixel(maps: Sequence[PixelMap], path: str,
                  marks: Sequence[tuple[str, np.ndarray, str]] = ()) -> Figure:
    """fig:ROA_pixel: Phi^k ∩ D_X on the (p1, p2) grid, black = zero-convergent. ``marks``:
    (family, p, label) points drawn in red (the paper's red point: the source of the secondary
    function of fig:Secondary)."""
    from matplotlib.colors import BoundaryNorm, ListedColormap

    k = len(maps)
    cols = 2 if k > 1 else 1
    rows = int(math.ceil(k / cols))
    fig = Figure(figsize=(4.2 * cols, 3.9 * rows + 0.5), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    cmap = ListedColormap(_PIXEL_COLORS)
    norm = BoundaryNorm(np.arange(-0.5, len(_PIXEL_COLORS)), cmap.N)
    present = set()
    for a, mp in enumerate(maps):
        ax = axes[a // cols, a % cols]
        code = np.vectorize(lambda v: _PIXEL.get(v, 4))(mp.verdict).astype(float)
        present |= set(np.unique(code).astype(int))
        d1 = (mp.p1[1] - mp.p1[0]) / 2 if mp.p1.size > 1 else 0.5
        d2 = (mp.p2[1] - mp.p2[0]) / 2 if mp.p2.size > 1 else 0.5
        ax.imshow(code.T, origin="lower", cmap=cmap, norm=norm, interpolation="nearest",
                  extent=(mp.p1[0] - d1, mp.p1[-1] + d1, mp.p2[0] - d2, mp.p2[-1] + d2),
                  aspect="equal")
        for fam, p, label in marks:
            if fam == mp.family:
                ax.plot([p[0]], [p[1]], "o", color="red", ms=6, mec="white", mew=0.8)
                ax.annotate(label, (p[0], p[1]), textcoords="offset points", xytext=(6, 6),
                            color="red", fontsize=8)
        ax.set_xlabel(f"${_label_state(mp.params[0])}$")
        ax.set_ylabel(f"${_label_state(mp.params[1])}$")
        ax.set_title(f"{mp.family}: $\\phi$ = {', '.join(mp.phi_text)}", fontsize=9)
    for a in range(k, rows * cols):
        axes[a // cols, a % cols].set_visible(False)
    labels = ("zero-convergent", "diverged / escaped", "undecided", "failed", "not simulated")
    fig.legend(handles=[Patch(facecolor=_PIXEL_COLORS[c], edgecolor="0.3", label=labels[c])
                        for c in sorted(present)], loc="outside lower center",
               ncols=min(5, len(present)), fontsize=8)
    return _save(fig, path)


# --------------------------------------------------------------------------- fig:p1_p2_plane
@dataclass
class PlaneFamily:
    family: str
    boundary: np.ndarray       # (K, 2) smallest non-convergent p per ray (every pass)
    R_hat: Optional[float]
    argmin_p: Optional[np.ndarray]
    hull: Optional[np.ndarray] = None   # (R + 1, 2) main pass in angle order, closed, NaN gaps


def _hull_order(points: np.ndarray) -> np.ndarray:
    ang = np.arctan2(points[:, 1], points[:, 0])
    return np.argsort(ang, kind="stable")


def fig_p1_p2_plane(families: Sequence[PlaneFamily], path: str, *, params=("p1", "p2"),
                    circles: Sequence[tuple[float, str, str]] = (),
                    marks: Sequence[tuple[np.ndarray, str]] = (), space: str = "quotient"
                    ) -> Figure:
    """fig:p1_p2_plane: per family the smallest non-convergent (p1, p2) along each ray of the
    star scheme, joined in angle order (the possibly non-convex hull; a gap where a ray stayed
    convergent up to the scan radius); ``circles`` (radius,
    label, line style): R_hat (solid) and R_hat^T (dashed) when ||phi||_X = |p|; ``marks``:
    red points (p, label)."""
    fig = Figure(figsize=(6.4, 5.6), layout="constrained")
    ax = fig.add_subplot()
    reach = 0.0
    for k, fam in enumerate(families):
        c = _FAMILY_COLORS[k % len(_FAMILY_COLORS)]
        P = np.asarray(fam.boundary, dtype=float).reshape(-1, 2)
        loop = fam.hull
        if loop is None and P.shape[0]:
            o = _hull_order(P)
            loop = np.concatenate((P[o], P[o[:1]]))
        if loop is not None and loop.shape[0]:
            ax.plot(loop[:, 0], loop[:, 1], "-", color=c, lw=0.8, alpha=0.6)
        if P.shape[0]:
            ax.plot(P[:, 0], P[:, 1], "o", color=c, ms=3.2, label=fam.family, ls="none")
            reach = max(reach, float(np.max(np.abs(P))))
        if fam.argmin_p is not None:
            ax.plot([fam.argmin_p[0]], [fam.argmin_p[1]], "o", color=c, ms=7, mfc="none", mew=1.4)
    X = _space_symbol(space)
    for radius, label, style in circles:
        ax.add_patch(Circle((0.0, 0.0), radius, fill=False, ls=style, lw=1.2, color="black"))
        ax.plot([], [], ls=style, color="black", label=f"{label} = {radius:.4g}")
        reach = max(reach, radius)
    for p, label in marks:
        ax.plot([p[0]], [p[1]], "o", color="red", ms=6, mec="white", mew=0.8)
        ax.annotate(label, (p[0], p[1]), textcoords="offset points", xytext=(6, 6), color="red",
                    fontsize=8)
        reach = max(reach, float(np.max(np.abs(p))))
    ax.plot([0], [0], "+", color="black", ms=8)
    lim = 1.1 * reach if reach > 0 else 1.0
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel(f"${_label_state(params[0])}$")
    ax.set_ylabel(f"${_label_state(params[1])}$")
    ax.set_title(f"smallest non-convergent $(p_1, p_2)$ per ray (norm in ${X}$)", fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(True, lw=0.3, alpha=0.5)
    return _save(fig, path)


# --------------------------------------------------------------------------- fig:Secondary
@dataclass
class SecondaryCurve:
    """The data of fig:Secondary: t -> ||x_t||_X of the best non-convergent trajectory, its
    minimum R_hat^T at t_min, the minimising segment and the initial function on [-tau, 0]."""

    family: str
    t: np.ndarray                    # (N,)
    r: np.ndarray                    # (N,)
    R_hat_T: float
    t_min: float
    states: tuple[str, ...]
    history: tuple[bool, ...]        # per state: whether its whole history counts in X
    seg_theta: Optional[np.ndarray] = None   # (J,)
    seg_x: Optional[np.ndarray] = None       # (J, n)
    phi_theta: Optional[np.ndarray] = None   # (K,)
    phi_x: Optional[np.ndarray] = None       # (K, n)
    phi_norm: Optional[float] = None
    p: Optional[np.ndarray] = None
    space: str = "quotient"
    verified: Optional[bool] = None


def _function_panel(ax, theta, x, states, history, title):
    for i, s in enumerate(states):
        c = _FAMILY_COLORS[i % len(_FAMILY_COLORS)]
        lab = f"$\\phi_{{{i + 1}}}$" if len(states) > 1 else r"$\phi$"
        if history[i]:
            ax.plot(theta, x[:, i], color=c, lw=1.0, label=lab)
        else:   # only phi_i(0) counts in the quotient space: the point represents the class
            ax.plot(theta, x[:, i], color=c, lw=0.6, alpha=0.3)
            ax.plot([0.0], [x[-1, i]], "o", color=c, ms=4, label=lab + "$(0)$")
    ax.set_title(title, fontsize=7)
    ax.tick_params(labelsize=6)
    ax.set_xlabel(r"$\theta$", fontsize=7, labelpad=0)
    ax.legend(fontsize=6, loc="best", handlelength=1.2)


def fig_secondary(d: SecondaryCurve, path: str) -> Figure:
    """fig:Secondary: t -> ||x_t||_X for a non-convergent solution; the red dashed line is its
    minimum R_hat^T_X (a state x_t, t > 0: the secondary initial function); insets: the
    primary function phi = x_0 (left) and the secondary one (right). The axes show the curve
    until it leaves 1.7 times the larger of ||phi|| and R_hat^T (the divergence after that is
    cut off)."""
    X = _space_symbol(d.space)
    fig = Figure(figsize=(7.6, 5.0), layout="constrained")
    ax = fig.add_subplot()
    scale = max(d.R_hat_T, d.phi_norm or 0.0, float(d.r[0]) if d.r.size else 0.0)
    top = 3.0 * scale                 # the upper part of the axes holds the insets
    t_hi = d.t[-1] if d.t.size else 1.0
    above = np.flatnonzero((d.r > 1.7 * scale) & (d.t > d.t_min))
    if above.size:
        t_hi = min(t_hi, d.t[above[0]] + 0.1 * max(d.t[above[0]], 1.0))
    ax.plot(d.t, d.r, color="black", lw=0.9, label=f"$\\|x_t\\|_{{{X}}}$")
    ver = "" if d.verified is None else (", verified" if d.verified else ", not verified")
    ax.axhline(d.R_hat_T, color="red", ls="--", lw=1.0,
               label=f"$\\hat R^{{\\mathcal{{T}}}}_{{{X}}}$ = {d.R_hat_T:.4g} at "
                     f"t = {d.t_min:.4g}{ver}")
    ax.plot([d.t_min], [d.R_hat_T], "o", color="red", ms=4)
    if d.phi_norm is not None:
        ax.plot([0.0], [d.phi_norm], "s", color="tab:blue", ms=5,
                label=f"$\\|\\phi\\|_{{{X}}}$ = {d.phi_norm:.4g} (primary)")
    ax.set_xlabel("$t$")
    ax.set_ylabel(f"$\\|x_t\\|_{{{X}}}$")
    ax.set_ylim(0.0, top)
    ax.set_xlim(d.t[0] if d.t.size else 0.0, t_hi)
    src = "" if d.p is None else ", p = (" + ", ".join(_g(v) for v in d.p) + ")"
    ax.set_title(f"non-convergent solution of family {d.family}{src}", fontsize=9)
    fig.legend(loc="outside lower center", ncols=3, fontsize=8)
    if d.phi_x is not None:
        ins = ax.inset_axes([0.07, 0.58, 0.26, 0.33])
        _function_panel(ins, d.phi_theta, d.phi_x, d.states, d.history, r"$\phi = x_0$ (primary)")
    if d.seg_x is not None:
        ins = ax.inset_axes([0.45, 0.58, 0.26, 0.33])
        _function_panel(ins, d.seg_theta, d.seg_x, d.states, d.history,
                        f"$x_{{t}}$, t = {d.t_min:.4g} (secondary)")
    return _save(fig, path)


def _g(v: float) -> str:
    """A parameter value for a label (rounding noise shown as 0)."""
    return "0" if abs(v) < 1e-12 else f"{v:.4g}"


# --------------------------------------------------------------------------- fig:limit_cycles
def periodic_solution(o: OrbitProfile, t: np.ndarray) -> np.ndarray:
    """x(t) = z((t / T) mod 1) from the orbit's profile (linear interpolation, periodic)."""
    s = np.mod(np.asarray(t, dtype=float) / o.period, 1.0)
    ss = np.concatenate((o.s, [o.s[0] + 1.0]))
    out = np.empty(s.shape + (o.x.shape[1],))
    for i in range(o.x.shape[1]):
        xx = np.concatenate((o.x[:, i], o.x[:1, i]))
        out[..., i] = np.interp(s, ss, xx)
    return out


def fig_limit_cycles(orbits: Sequence[OrbitProfile], path: str, *, parameter: str = "tau",
                     states=("x1", "x2"), target: Optional[OrbitProfile] = None,
                     tau_target: Optional[float] = None) -> Figure:
    """fig:limit_cycles: (a) the orbit at the target, x(t) on [-tau, 2T] with its initial state
    on [-tau, 0]; (b) limit cycles in the (x1, x2) plane across the parameter, coloured by
    t mod T (only where the equilibrium is attractive, as in the paper)."""
    from matplotlib import colormaps

    cmap = colormaps["twilight"]
    fig = Figure(figsize=(8.0, 8.2 if target is not None else 6.0), layout="constrained")
    if target is not None:
        gs = fig.add_gridspec(2, 1, height_ratios=(1, 2.2))
        ax0 = fig.add_subplot(gs[0])
        tau = tau_target if tau_target is not None else target.value
        t = np.linspace(-tau, 2 * target.period, 1600)
        x = periodic_solution(target, t)
        for i in range(x.shape[1]):
            ax0.plot(t, x[:, i], lw=1.0, color=_FAMILY_COLORS[i],
                     label=f"${_label_state(states[i])}(t)$")
        ax0.axvspan(-tau, 0.0, color="0.9", zorder=0)
        ax0.text(-tau / 2, ax0.get_ylim()[1] * 0.85 if ax0.get_ylim()[1] else 0, r"$\phi = x_0$",
                 ha="center", fontsize=8)
        ax0.set_xlabel("$t$")
        ax0.set_ylabel("$x(t)$")
        ax0.set_title(f"(a) limit cycle at ${_sym(parameter)}$ = {target.value:.4g}, period "
                      f"T = {target.period:.4g}"
                      + ("" if target.min_norm is None else
                         f", min norm {target.min_norm:.4g}"), fontsize=9)
        ax0.legend(fontsize=8, loc="upper right")
    shown = [o for o in orbits if o.stable_equilibrium is not False]
    if not shown:        # no empty 3-D box: say why there is nothing to draw
        ax = fig.add_subplot(gs[1]) if target is not None else fig.add_subplot()
        ax.set_axis_off()
        ax.text(0.5, 0.5, f"no periodic orbit where the equilibrium is attractive\n"
                f"({len(orbits)} orbit(s) stored, all where it is unstable)",
                ha="center", va="center", fontsize=10, transform=ax.transAxes)
        return _save(fig, path)
    if target is None:
        ax = fig.add_subplot(projection="3d")
    else:
        ax = fig.add_subplot(gs[1], projection="3d")
    for o in shown:
        ss = np.concatenate((o.s, o.s[:1] + 1.0))
        xx = np.concatenate((o.x, o.x[:1]))
        ax.scatter(np.full(ss.size, o.value), xx[:, 0], xx[:, 1] if xx.shape[1] > 1 else 0 * ss,
                   c=cmap(np.mod(ss, 1.0)), s=1.5, depthshade=False)
    ax.set_xlabel(f"${_sym(parameter)}$")
    ax.set_ylabel(f"${_label_state(states[0])}$")
    if len(states) > 1:
        ax.set_zlabel(f"${_label_state(states[1])}$")
    ax.set_title(("(b) " if target is not None else "") +
                 "limit cycles where the equilibrium is attractive; colour: t mod T / T",
                 fontsize=9)
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    fig.colorbar(ScalarMappable(Normalize(0, 1), cmap), ax=ax, shrink=0.6,
                 label="$t$ mod $T$ / $T$")
    return _save(fig, path)


def _sym(name: str) -> str:
    greek = {"tau": r"\tau", "omega": r"\omega", "alpha": r"\alpha", "beta": r"\beta"}
    return greek.get(name, name)


# --------------------------------------------------------------------------- fig:limit_cycles_norms
@dataclass
class NormCurve:
    """A bound against the parameter: values (M,), bound (M,) (NaN: none there)."""

    label: str
    values: np.ndarray
    bound: np.ndarray
    style: str = "-"          # matplotlib line style; "o"/"x"... for markers only
    color: Optional[str] = None


def fig_limit_cycles_norms(curves: Sequence[NormCurve], path: str, *, parameter: str = "tau",
                           unstable: Sequence[tuple[float, float]] = (),
                           background: Sequence[OrbitProfile] = (),
                           marks: Sequence[tuple[float, float, str]] = (),
                           space: str = "quotient",
                           unstable_values: Sequence[float] = ()) -> Figure:
    """fig:limit_cycles_norms: bounds on R_X against the parameter: R_hat^LC along the
    periodic-orbit branches, R_hat^0 of the primary family and R_hat^{0,T} of its secondary
    functions per sweep value; shaded: where the equilibrium is unstable (no bound); green
    marks: (iii) and (iv) at the target; background: a side view of fig:limit_cycles
    (|x_2| of the orbits); ``unstable_values``: sweep values found unstable (ticks on the axis,
    when no branch gives the intervals)."""
    from matplotlib import colormaps

    X = _space_symbol(space)
    fig = Figure(figsize=(7.6, 4.8), layout="constrained")
    ax = fig.add_subplot()
    cmap = colormaps["twilight"]
    for o in background:
        if o.stable_equilibrium is False or o.x.shape[1] < 2:
            continue
        ax.scatter(np.full(o.s.size, o.value), np.abs(o.x[:, 1]), c=cmap(o.s), s=0.8,
                   alpha=0.25, linewidths=0, zorder=0)
    for lo, hi in unstable:
        ax.axvspan(lo, hi, color="0.88", zorder=0.5, lw=0)
    if len(unstable_values):
        ax.plot(unstable_values, np.zeros(len(unstable_values)), "|", color="0.45", ms=14,
                mew=2, ls="none", clip_on=False, zorder=5,
                label="equilibrium unstable at this value (no bound)")
    for c in curves:
        v, b = np.asarray(c.values, float), np.asarray(c.bound, float)
        if c.style in ("-", "--", ":", "-."):
            ax.plot(v, b, ls=c.style, color=c.color, lw=1.4, label=c.label, zorder=2)
        else:
            ax.plot(v, b, c.style, color=c.color, ms=5, mfc="none" if c.style == "o" else None,
                    label=c.label, ls="none", zorder=3)
    for v, b, label in marks:
        ax.plot([v], [b], "*", color="green", ms=11, mec="darkgreen", zorder=4)
        ax.annotate(label, (v, b), textcoords="offset points", xytext=(6, -10), color="green",
                    fontsize=8)
    if unstable:
        ax.plot([], [], lw=6, color="0.88", label="equilibrium unstable (no bound)")
    ax.set_xlabel(f"${_sym(parameter)}$")
    lower = any("(roa lower)" in c.label for c in curves)
    ax.set_ylabel(f"{'bounds' if lower else 'upper bound'} on $R_{{{X}}}$")
    ax.set_ylim(bottom=0.0)
    fig.legend(fontsize=8, loc="outside lower center", ncols=2)   # 3 long labels overflow
    ax.grid(True, lw=0.3, alpha=0.5)
    return _save(fig, path)


def plot_probe(res, path: str, *, states: Sequence[str], space: str,
               converged_below: float, escaped_above: float) -> None:
    """``roa test --plot`` of a roa_cli.probe.ProbeResult: x(t; phi) with phi on [-tau, 0]
    (top) and t -> ||x_t||_X (bottom, log scale) with the decision thresholds and the best
    known bound."""
    X = _space_symbol(space)
    tr = res.trajectory
    fig = Figure(figsize=(7.2, 5.6), layout="constrained")
    a1, a2 = fig.subplots(2, 1, sharex=True)
    for i, s in enumerate(states):
        a1.plot(np.concatenate((res.theta, tr.t)), np.concatenate((res.phi_values[:, i],
                                                                    tr.x[:, i])),
                lw=0.9, label=f"${_label_state(s)}(t;\\phi)$")
    a1.axvspan(res.theta[0], 0.0, color="0.92", zorder=0)
    shifted = res.x_e is not None and not res.x_e.is_zero
    a1.set_ylabel(r"$x(t;\phi) - x_e$" if shifted else r"$x(t;\phi)$")
    a1.legend(fontsize=8, loc="upper right")
    a1.set_title(f"{', '.join(f'{k} = {v}' for k, v in res.phi.items())}: {res.verdict} at "
                 f"t = {res.t_decided:.6g}, $\\|\\phi\\|_{{{X}}}$ = {res.norm:.6g}", fontsize=9)
    with np.errstate(divide="ignore"):
        r = np.where(tr.r > 0, tr.r, np.nan)
    a2.semilogy(tr.t, r, color="black", lw=0.9, label=f"$\\|x_t\\|_{{{X}}}$")
    a2.axhline(converged_below, color="tab:green", ls=":", lw=1,
               label=f"converged_below = {converged_below:g}")
    a2.axhline(escaped_above, color="tab:red", ls=":", lw=1,
               label=f"escaped_above = {escaped_above:g}")
    if res.best and res.best.get("R_hat") is not None:
        a2.axhline(res.best["R_hat"], color="tab:blue", ls="--", lw=1,
                   label=f"best bound $\\hat R_{{{X}}}$ = {res.best['R_hat']:.4g}")
    a2.set_xlabel("$t$")
    a2.set_ylabel(f"$\\|x_t\\|_{{{X}}}$")
    a2.legend(fontsize=7, loc="best")
    fig.savefig(path, dpi=130)
