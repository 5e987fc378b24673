"""Refinement beyond the paper: bisections that push secondary functions towards the boundary.

Two one-dimensional searches, both by :func:`bisect` (a k-section: ``per_round`` points of
the bracket per round, simulated as one batch):

- **scale**: s * phi_sec for s in (0, 1]; s = 0 is the equilibrium (convergent), s = 1 the
  verified secondary function (non-convergent). The smallest non-convergent s found gives
  the bound s * ||phi_sec|| (norms are homogeneous).
- **ray**: the family's best ray p = m d, bisected from the scan's bracket down to a
  relative width far below the scan's tolerance. Initial functions that close to the
  boundary of the domain of attraction have trajectories that follow the saddle-type set on
  the boundary (rem:StableManifold) for a long time before they leave, so the extraction
  on them finds states near that set: the smallest secondary norms.

The new trajectories are stored as trajectory sets and go through the same extraction and
verification as the scan's (roa_cli.secondary.run).
"""

from __future__ import annotations

from typing import Callable

import numpy as np


class Bisection:
    """A k-section of [lo, hi] with hi non-convergent and lo not, driven from outside
    (``points`` then ``update``), so several run in lockstep as one engine batch per round.

    Each round tries ``per_round`` equidistant interior points; the new hi is the smallest
    non-convergent one, the new lo the largest other point below it (the non-convergent set
    need not be an interval: hi is always a tried non-convergent point, or the start). Done
    when hi - lo <= rel_tol * |hi|, when the points can no longer be told apart in floating
    point, or after ``max_rounds``.
    """

    def __init__(self, lo: float, hi: float, rel_tol: float, per_round: int = 4,
                 max_rounds: int = 60):
        if not hi > lo:
            raise ValueError(f"bisection needs lo < hi, got [{lo}, {hi}]")
        self.lo, self.hi = float(lo), float(hi)
        self.start = (self.lo, self.hi)
        self.rel_tol = float(rel_tol)
        self.k = max(1, int(per_round))
        self.max_rounds = int(max_rounds)
        self.rounds = 0
        self.tried: list[tuple[float, bool]] = []
        self.stopped = ""
        self._pts = np.zeros(0)

    @property
    def done(self) -> bool:
        return bool(self.stopped)

    @property
    def width(self) -> float:
        return self.hi - self.lo

    def points(self) -> np.ndarray:
        """The next round's points (empty once done)."""
        if self.stopped:
            return np.zeros(0)
        if self.hi - self.lo <= self.rel_tol * abs(self.hi):
            self.stopped = "tolerance"
            return np.zeros(0)
        if self.rounds >= self.max_rounds:
            self.stopped = "max_rounds"
            return np.zeros(0)
        pts = self.lo + (self.hi - self.lo) * np.arange(1, self.k + 1) / (self.k + 1)
        pts = np.unique(pts[(pts > self.lo) & (pts < self.hi)])
        if pts.size == 0:
            self.stopped = "floating point resolution"
        self._pts = pts
        return pts

    def update(self, flags) -> None:
        """The outcome of the last ``points()``: True where non-convergent."""
        flags = np.asarray(flags, dtype=bool)
        pts = self._pts
        if flags.size != pts.size:
            raise ValueError("one flag per point")
        if pts.size == 0:
            return
        self.rounds += 1
        self.tried.extend(zip(pts.tolist(), flags.tolist()))
        if flags.any():
            first = int(np.argmax(flags))
            self.hi = float(pts[first])
            if first > 0:
                self.lo = float(pts[first - 1])
        else:
            self.lo = float(pts[-1])
        self._pts = np.zeros(0)

    def summary(self) -> dict:
        return {"start": list(self.start), "lo": self.lo, "hi": self.hi,
                "relative_width": self.width / abs(self.hi) if self.hi else None,
                "rounds": self.rounds, "simulated": len(self.tried), "stopped": self.stopped}


def bisect(flags_of: Callable[[np.ndarray], np.ndarray], lo: float, hi: float,
           rel_tol: float, per_round: int = 4, max_rounds: int = 60) -> Bisection:
    """Run one :class:`Bisection` to its end; ``flags_of(points) -> non-convergent flags``."""
    b = Bisection(lo, hi, rel_tol, per_round, max_rounds)
    while True:
        pts = b.points()
        if pts.size == 0:
            return b
        b.update(flags_of(pts))
