"""The exact norm of cubic Hermite tables (Norm.of_table) and their per-segment parts.

The history part of a table is taken segment by segment on the interpolant's cubics
(roa_cli.norms.cubic); one history component takes the compiled pass where numba is.
"""

from __future__ import annotations

import numpy as np

from roa_cli.dde.initial import HistoryTable
from roa_cli.norms.cubic import (window_sup_c1, critical_points, cubic_norm_max,
                                 cubic_norm_sq_integral, hermite_coefficients)

def segments(norm, table: HistoryTable) -> np.ndarray:
    """Hermite coefficients of the history components: (4, B, J-1, c)."""
    idx = norm.history_idx
    v, s = table.values[..., idx], table.slopes[..., idx]
    h = np.diff(table.theta)[None, :, None]
    return hermite_coefficients(v[:, :-1], s[:, :-1], v[:, 1:], s[:, 1:], h)


def segment_sup(norm, table: HistoryTable, crit: bool = False):
    """(B, J-1): max of ||phi^I|| of each segment's cubic; a zero-length segment (a jump)
    holds the norm of its right value. ``crit``: also return the cubics' critical points
    (B * (J-1), D) for further maxima on the same segments (None from the compiled path)."""
    if len(norm.history_idx) == 1:
        i = norm.history_idx[0]
        out = window_sup_c1(table.values[..., i], table.slopes[..., i], table.theta,
                             np.zeros(0, dtype=np.int64), np.zeros(0))
        if out is not None:
            return (out[0], None) if crit else out[0]
    a = segments(norm, table)
    _, B, S, c = a.shape
    flat = a.reshape(4, B * S, c)
    ones = np.ones(B * S)
    points = critical_points(flat)
    out = cubic_norm_max(flat, 0.0 * ones, ones, points).reshape(B, S)
    zero = np.diff(table.theta) == 0
    if zero.any():
        out[:, zero] = norm.history_values(table.values[:, 1:][:, zero])
    return (out, points) if crit else out


def segment_l2(norm, table: HistoryTable) -> np.ndarray:
    """(B, J-1): int of ||phi^I||^2 over each segment of the interpolant."""
    a = segments(norm, table)
    _, B, S, c = a.shape
    ones = np.ones(B * S)
    unit = cubic_norm_sq_integral(a.reshape(4, B * S, c), 0.0 * ones, ones).reshape(B, S)
    return unit * np.diff(table.theta)[None, :]


def check_table(norm, table: HistoryTable) -> None:
    """ValueError unless the table has the norm's states and covers [-tau_max, 0]."""
    if table.values.shape[2] != norm.n:
        raise ValueError(f"table has {table.values.shape[2]} states, the norm {norm.n}")
    if table.tau_max < norm.tau_max * (1.0 - 1e-12):
        raise ValueError(f"table covers [-{table.tau_max}, 0], the norm needs "
                         f"[-{norm.tau_max}, 0]")


def table_norm(norm, table: HistoryTable) -> np.ndarray:
    """The norm of the cubic Hermite interpolants of a table -> (B,), exact up to rounding.

    sup: the per-segment maximum of the cubic from the roots of its derivative; l2: exact
    Gauss quadrature of the degree-6 integrand. The table must start at -tau_max (a longer
    table is cut at -tau_max)."""
    check_table(norm, table)
    table = _restrict(norm, table)
    point = norm.point_values(table.initial_state())
    B = table.batch
    if len(norm.history_idx) == 0:
        hist = np.zeros(B)
    elif norm.history_kind == "sup":
        hist = np.max(segment_sup(norm, table), axis=1)
    else:
        hist = np.sqrt(np.sum(segment_l2(norm, table), axis=1))
    return norm.combine(hist, point)


def _restrict(norm, table: HistoryTable) -> HistoryTable:
    """The table cut to [-tau_max, 0] (unchanged if it starts there)."""
    th = table.theta
    if th[0] >= -norm.tau_max:
        return table
    s = np.array([-norm.tau_max])
    B = table.batch
    j = int(np.searchsorted(th, s[0], side="right") - 1)
    j = min(j, th.size - 2)
    left = table.evaluate(np.full(B, s[0]))
    # slope at the cut from the segment's cubic
    h = th[j + 1] - th[j]
    a = hermite_coefficients(table.values[:, j], table.slopes[:, j], table.values[:, j + 1],
                             table.slopes[:, j + 1], h)
    u = (s[0] - th[j]) / h
    slope = (a[1] + 2 * a[2] * u + 3 * a[3] * u * u) / h
    theta = np.concatenate((s, th[j + 1:]))
    values = np.concatenate((left[:, None], table.values[:, j + 1:]), axis=1)
    slopes = np.concatenate((slope[:, None], table.slopes[:, j + 1:]), axis=1)
    breaks = table.breaks[table.breaks >= s[0]]
    return HistoryTable(theta, values, slopes, breaks)
