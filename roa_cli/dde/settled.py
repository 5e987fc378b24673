"""Trajectories that settle at another equilibrium: 'escaped' at t_end, not 'undecided'.

A multistable system (two wells, a warm and a cold state, a grid with several operating
points) sends many initial functions to an equilibrium x* other than x_e. Their r(t) =
||x_t - x_e||_X stays near ||x* - x_e||, often below ``escaped_above``, so by r alone they end
'undecided' and bound nothing. This module applies the converged rule of eq:hat_D_X_numerical
to x* instead of x_e: at t_end a trajectory is 'escaped' (non-convergent) when

- Newton from its last state x(t_end) finds an equilibrium x* with ||x* - x_e||_X > 2
  converged_below (x* is not x_e: the two converged_below balls are disjoint),
- x* is exponentially stable (its rightmost characteristic root has Re < 0), and
- ||x_{t_end} - x*||_X < converged_below, the norm taken over the stored samples of the last
  delay window (as r(t) is).

That is the standard by which 'converged' is established for x_e. A trajectory near an
unstable equilibrium stays 'undecided' (it may leave it later), and its reason names that
equilibrium: an invariant set away from x_e whose norm bounds R_X (sec:BifApproach).

:func:`watch` wraps the engine's sink: it keeps the samples of the last window of every row
and rewrites the verdicts of undecided rows before they reach the inner sink.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass(frozen=True)
class OtherEquilibrium:
    """An equilibrium y* in deviation coordinates (n,), its norm ||y*||_X as a constant
    function, whether it is exponentially stable and the text of its rightmost root."""

    y: np.ndarray
    norm: float
    stable: bool
    root_text: str


class SettledSink:
    """A sink (roa_cli.dde.solve.Sink) in front of ``inner``: see the module docstring.

    ``system`` is the deviation system the engine integrates, ``norm`` the study's Norm,
    ``k_end`` the index of the sample at t_end, ``dt`` the output step, ``delta`` the
    converged_below threshold, ``shift`` x_e (for the text of x*)."""

    def __init__(self, inner, system, norm, *, k_end: int, dt: float, delta: float,
                 shift: np.ndarray):
        self.inner = inner
        self.system = system
        self.norm = norm
        self.k_end = int(k_end)
        self.delta = float(delta)
        self.shift = shift
        # samples of the window [t_end - tau_max, t_end]: indices k_first .. k_end
        self.k_first = max(0, self.k_end - int(math.ceil(norm.tau_max / dt - 1e-9)))
        self.kept: list[tuple[np.ndarray, int, np.ndarray, np.ndarray]] = []
        self.found: list[OtherEquilibrium] = []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def chunk(self, ids, k0, counts, x, r):
        if counts.size and k0 + int(counts.max()) - 1 >= self.k_first:
            lo = max(0, self.k_first - k0)
            hi = int(counts.max())
            self.kept.append((np.array(ids), k0, np.array(counts),
                              np.array(x[:, lo:hi], copy=True)))
        self.inner.chunk(ids, k0, counts, x, r)

    def verdicts(self, ids, verdicts, t_decided, reasons, steps, rejected):
        rows = [i for i, v in enumerate(verdicts) if v == "undecided"]
        if rows:
            verdicts = list(verdicts)
            reasons = list(reasons)
            windows = [self._window(int(ids[i])) for i in rows]
            ends = np.array([w[-1] if w is not None else np.full(self.system.n, np.nan)
                             for w in windows])
            near = self._nearest(ends)
            for i, w, eq in zip(rows, windows, near):
                if w is None or eq is None:
                    continue
                dist = self._segment_norm(w - eq.y)
                where = self._text(eq)
                if eq.stable and dist < self.delta:
                    verdicts[i] = "escaped"
                    reasons[i] = (f"settled at the equilibrium {where} (exponentially stable, "
                                  f"rightmost root {eq.root_text}; ||x* - x_e|| = "
                                  f"{eq.norm:.4g}): ||x_t - x*|| = {dist:.3g} < "
                                  f"converged_below = {self.delta:g} at t_end")
                elif dist < self.delta:
                    reasons[i] += (f"; x_t is within {dist:.3g} of the unstable equilibrium "
                                   f"{where} (rightmost root {eq.root_text}), an invariant "
                                   f"set at norm {eq.norm:.4g} from x_e")
        self._drop(ids)
        self.inner.verdicts(ids, verdicts, t_decided, reasons, steps, rejected)

    # -- pieces ----------------------------------------------------------------------------
    def _window(self, tid: int) -> Optional[np.ndarray]:
        """The samples k_first .. k_end of trajectory ``tid`` (W, n), or None if missing."""
        parts = []
        for ids, k0, counts, x in self.kept:
            hit = np.flatnonzero(ids == tid)
            if hit.size:
                j = int(hit[0])
                lo = max(0, self.k_first - k0)
                parts.append(x[j, :max(0, int(counts[j]) - lo)])
        if not parts:
            return None
        w = np.concatenate(parts)
        if w.shape[0] != self.k_end - self.k_first + 1 or not np.all(np.isfinite(w)):
            return None
        return w

    def _drop(self, ids) -> None:
        """Forget the kept samples of decided rows (a batch's rows decide over many chunks)."""
        gone = np.asarray(ids)
        kept = []
        for cids, k0, counts, x in self.kept:
            stay = ~np.isin(cids, gone)
            if stay.any():
                kept.append((cids[stay], k0, counts[stay], x[stay]))
        self.kept = kept

    def _segment_norm(self, w: np.ndarray) -> float:
        """||w||_X of the samples w (W, n) of one window, as r(t) is taken from samples."""
        h = self.norm.history_values(w)
        if self.norm.history_kind == "l2":
            dt_w = self.norm.tau_max / max(1, w.shape[0] - 1)
            sq = h * h
            h = math.sqrt(float(dt_w * (sq.sum() - 0.5 * (sq[0] + sq[-1]))))
        else:
            h = float(np.max(h)) if h.size else 0.0
        p = float(self.norm.point_values(w[-1:])[0])
        return float(self.norm.combine(np.array([h]), np.array([p]))[0])

    def _nearest(self, ends: np.ndarray) -> list[Optional[OtherEquilibrium]]:
        """Per last state (m, n): the equilibrium Newton reaches from it, if not x_e."""
        from roa_cli.bifurcation.equilibria import newton

        out: list[Optional[OtherEquilibrium]] = [None] * len(ends)
        ok_rows = np.flatnonzero(np.all(np.isfinite(ends), axis=1))
        if not ok_rows.size:
            return out
        with np.errstate(all="ignore"):
            y, ok, _ = newton(self.system, ends[ok_rows])
        for j, i in enumerate(ok_rows.tolist()):
            if ok[j]:
                out[i] = self._classify(y[j])
        return out

    def _classify(self, y: np.ndarray) -> Optional[OtherEquilibrium]:
        size = float(self.norm.of_constant(y[None, :])[0])
        if not size > 2.0 * self.delta:
            return None                    # x_e itself (or too close to it to tell apart)
        for eq in self.found:
            if np.max(np.abs(eq.y - y)) <= 1e-8 * (1.0 + np.max(np.abs(y))):
                return eq
        from roa_cli.equilibrium import local_stability

        stab = local_stability(self.system, y)
        eq = OtherEquilibrium(y.copy(), size,
                              stab is not None and stab.rightmost is not None
                              and stab.rightmost.real < 0.0,
                              "unknown" if stab is None else stab.root_text())
        self.found.append(eq)
        return eq

    def _text(self, eq: OtherEquilibrium) -> str:
        x = eq.y + self.shift
        names = getattr(self.system, "states", ()) or tuple(f"x{i + 1}" for i in range(len(x)))
        return ", ".join(f"{s} = {v:.6g}" for s, v in zip(names, x))


def watch(sink, system, norm, *, k_end: int, dt: float, delta: float, shift: np.ndarray):
    """``sink`` wrapped in a :class:`SettledSink`, or ``sink`` itself where ``norm`` is not a
    study norm or ``system`` has no equilibrium equations (test doubles of either)."""
    if not all(hasattr(norm, a) for a in ("history_values", "point_values", "combine",
                                          "of_constant", "tau_max", "history_kind")):
        return sink
    if not all(hasattr(system, a) for a in ("equilibrium_residual", "jac", "K", "delays")):
        return sink
    return SettledSink(sink, system, norm, k_end=k_end, dt=dt, delta=delta, shift=shift)
