"""The sliding window [t_k - tau_max, t_k] on the output grid t_k = k dt, and the exact share of
the initial function in the windows that start before 0 (docs/norms.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from roa_cli.dde.initial import HistoryTable
from roa_cli.norms.cubic import cubic_norm_max, cubic_norm_sq_integral, window_sup_c1
from roa_cli.norms.tables import check_table, segment_l2, segment_sup, segments


def window_geometry(tau: float, dt: float) -> tuple[int, float, int]:
    """How the window [t_k - tau, t_k] meets the output grid t_j = j dt.

    Returns (L, frac, K): the samples j = k - L .. k lie in the window of sample k (L =
    floor(tau / dt), with tau / dt within 1e-9 of an integer counted as that integer);
    frac = tau / dt - L in [0, 1) is the uncovered fraction of the panel before sample k - L;
    K is the number of window starts s_k = k dt - tau that lie before 0 (k = 0 .. K-1).
    """
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    if tau == 0.0:
        return 0, 0.0, 0
    ratio = tau / dt
    nearest = round(ratio)
    if abs(ratio - nearest) <= 1e-9 * max(1.0, ratio):
        return int(nearest), 0.0, int(nearest)
    L = int(math.floor(ratio))
    return L, ratio - L, L + 1


@dataclass(frozen=True)
class InitialWindow:
    """The initial function's share of the windows [t_k - tau_max, t_k] that start before 0.

    For the window starts s_k = k dt - tau_max < 0, k = 0 .. K-1 (K from
    :func:`window_geometry`):

    sup:       (B, K) exact sup over theta in [s_k, 0] of ||phi^I(theta)||_2 (kind "sup")
    integral:  (B, K) exact int_{s_k}^0 ||phi^I(theta)||_2^2 dtheta (kind "l2")

    Build it with :func:`initial_window` (Norm.initial_window) from the table that the
    integrator receives.
    """

    dt: float
    tau_max: float
    batch: int
    sup: Optional[np.ndarray] = None
    integral: Optional[np.ndarray] = None

    def rows(self, index) -> "InitialWindow":
        """The window restricted to some batch rows."""
        sup = None if self.sup is None else self.sup[index]
        integral = None if self.integral is None else self.integral[index]
        b = (sup if sup is not None else integral)
        batch = b.shape[0] if b is not None else len(np.arange(self.batch)[index])
        return InitialWindow(self.dt, self.tau_max, batch, sup, integral)




def initial_window(norm, table: HistoryTable, dt: float) -> InitialWindow:
    """The exact initial part of every window that starts before 0 (see InitialWindow)."""
    check_table(norm, table)
    L, frac, K = window_geometry(norm.tau_max, dt)
    B = table.batch
    if K == 0 or len(norm.history_idx) == 0:
        zeros = np.zeros((B, K))
        return InitialWindow(float(dt), norm.tau_max, B,
                             zeros if norm.history_kind == "sup" else None,
                             zeros if norm.history_kind == "l2" else None)
    s = np.minimum(np.arange(K) * float(dt) - norm.tau_max, 0.0)
    th = table.theta
    S = th.size - 1
    j = np.clip(np.searchsorted(th, s, side="right") - 1, 0, S - 1)
    h = th[j + 1] - th[j]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(h > 0, (s - th[j]) / np.where(h > 0, h, 1.0), 0.0)
    u = np.clip(u, 0.0, 1.0)
    if norm.history_kind == "sup":
        # the partial maximum of the segment of each window start, and the sup of the
        # segments after it; the compiled path (one history state) does both in one pass
        i = norm.history_idx[0]
        both = (window_sup_c1(table.values[..., i], table.slopes[..., i], th, j, u)
                if len(norm.history_idx) == 1 else None)
        if both is not None:
            seg, part = both
        else:
            seg, points = segment_sup(norm, table, crit=True)          # (B, S)
            a = segments(norm, table)[:, :, j]                          # (4, B, K, c)
            c = a.shape[-1]
            lo = np.broadcast_to(u, (B, K)).reshape(-1)
            crit = points.reshape(B, S, -1)[:, j].reshape(B * K, -1)
            part = cubic_norm_max(a.reshape(4, B * K, c), lo, np.ones(B * K),
                                  crit).reshape(B, K)
        suffix = np.concatenate((np.maximum.accumulate(seg[:, ::-1], axis=1)[:, ::-1],
                                 np.zeros((B, 1))), axis=1)
        sup = np.fmax(part, suffix[:, j + 1])
        return InitialWindow(float(dt), norm.tau_max, B, sup=sup)
    a = segments(norm, table)[:, :, j]                  # (4, B, K, c)
    c = a.shape[-1]
    flat = a.reshape(4, B * K, c)
    lo = np.broadcast_to(u, (B, K)).reshape(-1)
    ones = np.ones(B * K)
    seg = segment_l2(norm, table)
    suffix = np.concatenate((np.cumsum(seg[:, ::-1], axis=1)[:, ::-1], np.zeros((B, 1))),
                            axis=1)
    part = cubic_norm_sq_integral(flat, lo, ones).reshape(B, K) * h[None, :]
    return InitialWindow(float(dt), norm.tau_max, B, integral=part + suffix[:, j + 1])
