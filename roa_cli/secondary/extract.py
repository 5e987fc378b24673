"""Extraction of secondary initial functions (Sec:SecondaryInitialFunctions, eq:secondary).

Along a stored trajectory the engine already wrote r(t_k) = ||x_{t_k}||_X at every output
sample (with the exact initial function in the windows that start before 0). So

- :func:`row_minima` gives min_k r(t_k) and its first arg-min k of trajectories of a
  trajectory set (kept by the set while the scan ran, at full precision);
- :func:`state_segment` rebuilds the minimising state x_{t_min} on [-tau_max, 0] as a cubic
  Hermite table (roa_cli.dde.initial.HistoryTable) that the engine can integrate: the output
  samples in [t_min - tau_max, t_min] with not-a-knot spline slopes, split at the first-order
  breakpoints that fall on samples, and, where t_min - tau_max < 0, the exact initial function
  (its own table nodes and slopes) on the part before 0. The junction theta = -t_min is a
  repeated node: the initial function's left value phi(0-) first, x(0) = phi(0) second, so a
  jump of phi at 0 (the jump family eq:Initial_stepFunctions) is carried over exactly.

The norm of the rebuilt segment (Norm.of_table, exact for the interpolant) differs from the
stored r(t_min) only by the sampling error of the sup/integral between output samples
(docs/norms.md, section 3); :class:`Segment` carries both.
"""

from __future__ import annotations

from dataclasses import dataclass

import h5py
import numpy as np

from roa_cli.dde.controller import propagated_breakpoints
from roa_cli.dde.initial import HistoryTable, hermite, hermite_slope
from roa_cli.norms.window import window_geometry

#: samples beyond the window used to fit the spline slopes at the window's ends
EXTRA = 3


def row_minima(group: h5py.Group, rows) -> tuple[np.ndarray, np.ndarray]:
    """min over k of r(t_k) of every trajectory row in ``rows``, and the first k attaining
    it: two arrays (len(rows),), r_min (inf for a row without samples) and k_min (-1 then).

    The trajectory set computed both while the scan ran, from the engine's full-precision
    r(t_k) (NaN counted as +inf), and keeps them in ``traj/r_min`` and ``traj/k_min``.
    """
    rows = np.asarray(rows, dtype=np.int64)
    if rows.size == 0:
        return np.full(0, np.inf), np.full(0, -1, dtype=np.int64)
    t = group["traj"]
    return t["r_min"][...][rows], t["k_min"][...][rows]


@dataclass
class Segment:
    """A rebuilt state x_{t_min} (a secondary initial function) and how it was made.

    table: the HistoryTable (batch 1) on [-tau_max, 0]
    t_min: t_k of the state; k: its sample index
    r_sampled: the stored r(t_k) (the engine's sliding norm)
    norm: ||table||_X (exact for the interpolant)
    """

    table: HistoryTable
    t_min: float
    k: int
    r_sampled: float
    norm: float

    @property
    def sampling_error(self) -> float:
        """norm - r_sampled: the sup (or integral) between output samples."""
        return self.norm - self.r_sampled


def _first_order_breaks(initial: HistoryTable, delays, t_hi: float) -> np.ndarray:
    """theta_j + tau_k in (0, t_hi]: where x' may jump (phi jumps, or phi' vs x' at 0)."""
    out = [b + d for b in np.asarray(initial.breaks, dtype=float) for d in delays]
    out = np.array([t for t in out if 0.0 < t <= t_hi])
    return np.unique(out)


def _spline_pieces(tk: np.ndarray, xk: np.ndarray, cuts: list[int]):
    """Per piece between cut indices: (lo, hi) index range (inclusive) and a callable
    (times, nu) -> values of the interpolating spline (nu-th derivative)."""
    from scipy.interpolate import CubicSpline

    bounds = [0] + sorted(c for c in cuts if 0 < c < tk.size - 1) + [tk.size - 1]
    pieces = []
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        t, x = tk[lo:hi + 1], xk[lo:hi + 1]
        if t.size >= 4:
            sp = CubicSpline(t, x, axis=0)
            pieces.append((lo, hi, lambda s, nu, sp=sp: sp(s, nu)))
        elif t.size >= 2:
            deg = t.size - 1
            coef = np.polynomial.polynomial.polyfit(t - t[0], x, deg)

            def f(s, nu, coef=coef, t0=t[0]):
                c = coef
                for _ in range(nu):
                    c = np.polynomial.polynomial.polyder(c)
                return np.polynomial.polynomial.polyval(np.asarray(s) - t0, c).T
            pieces.append((lo, hi, f))
        else:
            raise ValueError("a spline piece needs at least 2 samples")
    return pieces


def _initial_part(initial: HistoryTable, start: float):
    """Nodes of the initial table on [start, 0] (start < 0): theta, values (J, n), slopes;
    the first node is ``start`` (from the right), the last the left value at 0."""
    th = initial.theta
    v, s = initial.values[0], initial.slopes[0]
    zero = int(np.searchsorted(th, 0.0, side="left"))     # the first node at 0 (left value)
    # th[i] <= start < th[i + 1]; start on a jump's repeated node: i is its right value
    i = int(np.clip(np.searchsorted(th, start, side="right") - 1, 0, th.size - 2))
    if th[i] == start:
        v0, s0 = v[i], s[i]
    else:
        h = np.array([th[i + 1] - th[i]])
        ds = np.array([start - th[i]])
        args = (v[i][None], s[i][None], v[i + 1][None], s[i + 1][None], h, ds)
        v0, s0 = hermite(*args)[0], hermite_slope(*args)[0]
    keep = np.arange(i + 1, zero + 1)
    keep = keep[th[keep] > start]
    theta = np.concatenate(([start], th[keep]))
    return theta, np.concatenate((v0[None], v[keep])), np.concatenate((s0[None], s[keep]))


def state_segment(t: np.ndarray, x: np.ndarray, k: int, initial: HistoryTable, delays,
                  dt: float, tau_max: float | None = None) -> HistoryTable:
    """The state x_{t_k} (t_k = k dt) of a stored trajectory as a table on [-tau_max, 0].

    t (N,), x (N, n): the trajectory's samples, t = j dt from j = 0; ``initial``: the
    exact initial function as the engine integrated it (batch 1); ``delays``: the system's.
    k = 0 returns the initial function itself.
    """
    tau = float(initial.tau_max if tau_max is None else tau_max)
    if initial.batch != 1:
        raise ValueError("state_segment takes the table of one initial function")
    if not 0 <= k < t.size:
        raise ValueError(f"sample {k} is not stored (0..{t.size - 1})")
    if abs(initial.tau_max - tau) > 1e-12 * max(1.0, tau):
        raise ValueError(f"the initial function covers [-{initial.tau_max}, 0], the state "
                         f"space [-{tau}, 0]")
    if k == 0:
        return initial
    tk = k * dt
    L, frac, K = window_geometry(tau, dt)
    with_initial = k < K
    # sample range of the window, the first sample inside it, and a margin for the spline
    j0 = 0 if with_initial else k - L
    lo = max(0, (j0 - 1 if frac > 0 else j0) - EXTRA)
    hi = min(t.size - 1, k + EXTRA)
    bps = _first_order_breaks(initial, delays, t[hi])
    cuts = []
    for b in bps:
        j = int(round(b / dt))
        if abs(b - j * dt) <= 1e-9 * max(dt, abs(b)) and lo < j < hi:
            cuts.append(j - lo)
    tj = np.arange(lo, hi + 1) * dt
    pieces = _spline_pieces(tj, x[lo:hi + 1], cuts)
    n = x.shape[1]
    thetas, vals, slps = [], [], []
    if with_initial:
        th0, v0, s0 = _initial_part(initial, tk - tau)
        shifted = th0 - tk
        shifted[0] = -tau
        ok = np.ones(shifted.size, dtype=bool)
        ok[1:] = shifted[1:] > -tau
        thetas.append(shifted[ok])
        vals.append(v0[ok])
        slps.append(s0[ok])
    elif frac > 0:
        # the window starts between samples j0 - 1 and j0: a node from the spline there
        a = tk - tau
        for plo, phi_, f in pieces:
            if tj[plo] <= a <= tj[phi_]:
                thetas.append(np.array([-tau]))
                vals.append(np.asarray(f(np.array([a]), 0)).reshape(1, n))
                slps.append(np.asarray(f(np.array([a]), 1)).reshape(1, n))
                break
    # the samples j0..k, one node per piece that contains them (cut samples twice)
    for plo, phi_, f in pieces:
        a = max(plo, j0 - lo)
        b = min(phi_, k - lo)
        if a > b:
            continue
        idx = np.arange(a, b + 1)
        th = (idx + lo - k) * dt
        thetas.append(th)
        vals.append(np.asarray(f(tj[idx], 0)).reshape(idx.size, n))
        slps.append(np.asarray(f(tj[idx], 1)).reshape(idx.size, n))
    theta = np.concatenate(thetas)
    values = np.concatenate(vals)
    slopes = np.concatenate(slps)
    # a cut on the window's first or last sample needs no repeated node there: keep the
    # piece inside the window (same sample value, the one-sided slope that belongs to it)
    keep = np.ones(theta.size, dtype=bool)
    if theta.size > 2 and theta[0] == theta[1]:
        keep[0] = False
    if theta.size > 2 and theta[-1] == theta[-2]:
        keep[-1] = False
    theta, values, slopes = theta[keep], values[keep], slopes[keep]
    if not with_initial and frac == 0:
        theta[0] = -tau                 # (j0 - k) dt = -L dt is tau up to rounding
    theta[-1] = 0.0
    # breaks: repeated nodes, the initial function's breaks and the trajectory's breakpoints
    rep = theta[1:][np.diff(theta) == 0]
    prop = propagated_breakpoints(initial.breaks, tuple(delays), tk + dt)
    prop = prop[prop <= tk] - tk
    own = np.asarray(initial.breaks, dtype=float) - tk
    cand = np.concatenate((rep, prop, own, [0.0]))
    breaks = np.unique(cand[(cand >= -tau) & (cand <= 0.0)])
    if np.any(np.diff(theta) < 0):
        raise ValueError("segment nodes are not ordered (inconsistent time grid)")
    return HistoryTable(theta, values[None], slopes[None], breaks)
