"""The figure functions on synthetic data: the file is written and what is drawn is the data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roa_cli.report import figures as F


def _lines(ax):
    return [ln for ln in ax.get_lines() if np.size(ln.get_xdata())]


def test_p1_p2_plane_draws_the_boundary_points_and_circles(tmp_path):
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    pts = np.stack([np.cos(ang), np.sin(ang)], axis=1) * (0.6 + 0.1 * np.arange(12))[:, None]
    fam = F.PlaneFamily("constant", pts, 0.6, pts[0])
    path = tmp_path / "plane.png"
    fig = F.fig_p1_p2_plane([fam], str(path), circles=[(0.6, "R", "-"), (0.5, "RT", "--")],
                            marks=[(np.array([0.45, 0.78]), "red")])
    assert path.stat().st_size > 1000
    ax = fig.axes[0]
    dots = [ln for ln in _lines(ax) if ln.get_marker() == "o" and ln.get_label() == "constant"]
    assert len(dots) == 1
    assert np.allclose(np.column_stack(dots[0].get_data()), pts)
    radii = sorted(p.get_radius() for p in ax.patches)
    assert radii == [0.5, 0.6]
    red = [ln for ln in _lines(ax) if ln.get_color() == "red"]
    assert np.allclose(np.column_stack(red[0].get_data()), [[0.45, 0.78]])
    assert ax.get_xlabel() == "$p_{1}$" and ax.get_ylabel() == "$p_{2}$"


def test_hull_gaps_where_a_ray_did_not_cross(tmp_path):
    hull = np.array([[1.0, 0.0], [np.nan, np.nan], [-1.0, 0.0], [1.0, 0.0]])
    fam = F.PlaneFamily("f", hull[[0, 2]], 1.0, None, hull)
    fig = F.fig_p1_p2_plane([fam], str(tmp_path / "h.png"))
    line = [ln for ln in _lines(fig.axes[0]) if ln.get_linestyle() == "-"][0]
    assert np.isnan(line.get_xdata()).sum() == 1


def test_roa_pixel_image_codes(tmp_path):
    p1 = np.linspace(-1, 1, 5)
    p2 = np.linspace(-1, 1, 3)
    V = np.where(np.abs(p1)[:, None] < 0.6, "converged", "diverged").astype(object)
    V = np.broadcast_to(V, (5, 3)).copy()
    V[0, 0] = "undecided"
    fig = F.fig_roa_pixel([F.PixelMap("c", ("p1", "p2"), ("p1", "p2"), p1, p2, V)],
                          str(tmp_path / "px.png"), marks=[("c", np.array([0.5, 0.5]), "")])
    img = fig.axes[0].get_images()[0].get_array()
    assert img.shape == (3, 5)                          # (p2, p1): p2 vertical
    assert img[0, 0] == 2 and img[1, 2] == 0 and img[1, 0] == 1
    assert fig.axes[0].get_images()[0].get_extent() == [-1.25, 1.25, -1.5, 1.5]


def test_periodic_solution_of_a_circle():
    s = np.arange(400) / 400
    o = F.OrbitProfile(0, 20.0, 2.0, s, np.stack([np.cos(2 * np.pi * s),
                                                  np.sin(2 * np.pi * s)], axis=1))
    t = np.linspace(-20, 7, 1001)
    x = F.periodic_solution(o, t)
    err = np.max(np.abs(x - np.stack([np.cos(np.pi * t), np.sin(np.pi * t)], axis=1)))
    assert err < (2 * np.pi / 400) ** 2 / 8 * 1.01        # linear interpolation error bound


def test_limit_cycles_shows_only_attractive_values(tmp_path):
    s = np.arange(50) / 50
    circ = np.stack([np.cos(2 * np.pi * s), np.sin(2 * np.pi * s)], axis=1)
    orbits = [F.OrbitProfile(0, v, 7.4, s, r * circ, 0.5, stable)
              for v, r, stable in ((19.5, 0.3, True), (20.0, 0.5, True), (21.5, 0.8, False))]
    fig = F.fig_limit_cycles(orbits, str(tmp_path / "lc.png"), target=orbits[1],
                             tau_target=20.0)
    ax3 = [a for a in fig.axes if a.name == "3d"][0]
    assert len(ax3.collections) == 2                      # the unstable value is left out
    ax0 = fig.axes[0]
    assert ax0.get_xlim()[0] <= -20.0 and len(_lines(ax0)) == 2


def test_limit_cycles_without_an_attractive_value_draws_no_empty_box(tmp_path):
    s = np.arange(50) / 50
    circ = np.stack([np.cos(2 * np.pi * s), np.sin(2 * np.pi * s)], axis=1)
    orbits = [F.OrbitProfile(0, 21.5, 7.4, s, circ, 0.5, False)]
    for target in (None, orbits[0]):
        fig = F.fig_limit_cycles(orbits, str(tmp_path / "lc.png"), target=target,
                                 tau_target=21.5)
        assert not [a for a in fig.axes if a.name == "3d"]
        texts = [t.get_text() for a in fig.axes for t in a.texts]
        assert any("no periodic orbit where the equilibrium is attractive" in t for t in texts)


def test_limit_cycles_norms_curves_spans_and_marks(tmp_path):
    v = np.linspace(1, 25, 9)
    curves = [F.NormCurve("LC", v, 0.02 * v, "-"), F.NormCurve("R0", v, 0.5 + 0 * v, "o"),
              F.NormCurve("R0T", v, np.where(v > 10, 0.4, np.nan), "x")]
    fig = F.fig_limit_cycles_norms(curves, str(tmp_path / "n.png"), unstable=[(2, 4.9)],
                                   marks=[(20, 0.65, "(iii)")], unstable_values=[3.0])
    ax = fig.axes[0]
    lc = [ln for ln in _lines(ax) if ln.get_label() == "LC"][0]
    assert np.allclose(lc.get_ydata(), 0.02 * v)
    assert len([p for p in ax.patches]) == 1              # the shaded unstable interval
    star = [ln for ln in _lines(ax) if ln.get_marker() == "*"][0]
    assert np.allclose(np.column_stack(star.get_data()), [[20, 0.65]])
    assert ax.get_xlabel() == r"$\tau$" and ax.get_ylim()[0] == 0.0


def test_secondary_axes_and_insets(tmp_path):
    t = np.arange(0, 300, 0.5)
    r = 0.5 + 0.2 * np.exp(-t / 5) + 1e-6 * np.exp(t / 12)
    k = int(np.argmin(r))
    th = np.linspace(-20, 0, 41)
    seg = np.stack([np.sin(th), np.cos(th)], axis=1)
    d = F.SecondaryCurve("constant", t, r, float(r[k]), float(t[k]), ("x1", "x2"),
                         (False, True), th, seg, th, np.ones((41, 2)), 0.7,
                         np.array([0.45, 0.78]), "quotient", True)
    fig = F.fig_secondary(d, str(tmp_path / "s.png"))
    ax = fig.axes[0]
    scale = max(r[k], 0.7, r[0])
    assert math.isclose(ax.get_ylim()[1], 3 * scale)
    leave = t[np.flatnonzero((r > 1.7 * scale) & (t > t[k]))[0]]
    assert math.isclose(ax.get_xlim()[1], leave + 0.1 * leave)
    dashed = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"][0]
    assert np.allclose(dashed.get_ydata(), r[k])
    assert len(ax.child_axes) == 2
    assert ax.get_ylabel() == r"$\|x_t\|_{Q}$"


def test_scalar_example_one_line_per_solution_and_state(tmp_path):
    th = np.linspace(-1, 0, 11)
    sols = [F.Solution(m, np.array([m]), m, v, th, np.full((11, 1), m), np.linspace(0, 5, 6),
                       np.full((6, 1), m)) for m, v in ((0.5, "converged"), (1.2, "diverged"))]
    fig = F.fig_scalar_example([F.ScalarPanel("constant", ("p",), ("x",), 1.0, 1.1, sols)],
                               str(tmp_path / "se.png"))
    lines = [ln for ln in _lines(fig.axes[0]) if ln.get_linestyle() == "-"]
    colors = sorted(ln.get_color() for ln in lines)
    assert colors == ["black", "tab:red"]
    assert lines[0].get_xdata()[0] == -1.0          # the initial function is drawn on [-tau, 0]


@pytest.mark.parametrize("name", ["a1", "x12", "p", "tau"])
def test_labels(name):
    assert F._label_state(name) in {"a_{1}", "x_{12}", "p", "tau"}
