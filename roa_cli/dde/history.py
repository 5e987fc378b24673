"""The dense past of every trajectory in a batch: step polynomials in a per-row buffer.

Each accepted step [t0, t0 + h] leaves a polynomial x(t0 + sigma h) = sum_j C[j] sigma^j
(the tableau's continuous extension). Only the last max-delay window is needed: records that
end before t - tau_max are dropped when a row's buffer fills, so memory follows the number of
steps per delay window, not t_end. Before t = 0 the past is the initial function
(:class:`roa_cli.dde.initial.HistoryTable`).
"""

from __future__ import annotations

import numpy as np

from roa_cli.dde.initial import HistoryTable
from roa_cli.errors import IntegrationError

#: most steps one trajectory may keep within one delay window, and most bytes of step records
#: a batch may hold: beyond them the steps have become so small (atol or rtol far below the
#: solution's scale, a stiff or exploding rhs) that the run would not end before the memory
MAX_RECORDS_PER_ROW = 1 << 20
MAX_RECORD_BYTES = 2_000_000_000


def check_growth(rows: int, capacity: int, d: int, n: int, window: float) -> None:
    """Raise IntegrationError (exit code 1, one line) if a history of ``capacity`` records
    per row would exceed :data:`MAX_RECORDS_PER_ROW` or :data:`MAX_RECORD_BYTES`."""
    nbytes = rows * capacity * (d * n + 2) * 8.0
    if capacity > MAX_RECORDS_PER_ROW or nbytes > MAX_RECORD_BYTES:
        raise IntegrationError(
            f"the step history would need {nbytes / 1e9:.3g} GB ({capacity} steps within one "
            f"delay window of {window:g} for each of {rows} trajectories): the steps became "
            "tiny; raise solver.atol or solver.rtol, or check the right-hand side for values "
            "that explode")


class StepHistory:
    """Step records of R rows. Arrays (R, M) / (R, M, d, n); unused slots have t0 = +inf."""

    def __init__(self, rows: int, n: int, degree: int, capacity: int = 64):
        self.n = n
        self.d = degree + 1
        self.t0 = np.full((rows, capacity), np.inf)
        self.h = np.ones((rows, capacity))
        self.coef = np.zeros((rows, capacity, self.d, n))
        self.count = np.zeros(rows, dtype=np.int64)

    @property
    def capacity(self) -> int:
        return self.t0.shape[1]

    def keep(self, index: np.ndarray) -> None:
        """Keep only the given rows (in that order): the batch shrinks as verdicts come."""
        self.t0 = self.t0[index]
        self.h = self.h[index]
        self.coef = self.coef[index]
        self.count = self.count[index]

    def append(self, rows: np.ndarray, t0: np.ndarray, h: np.ndarray, coef: np.ndarray,
               t_now: np.ndarray, window: float) -> None:
        """Add one record per listed row (rows unique); t_now: (R_all,) current time of every row."""
        if rows.size == 0:
            return
        if np.any(self.count[rows] >= self.capacity):
            self._make_room(t_now, window)
        slot = self.count[rows]
        self.t0[rows, slot] = t0
        self.h[rows, slot] = h
        self.coef[rows, slot] = coef
        self.count[rows] += 1

    def _make_room(self, t_now: np.ndarray, window: float) -> None:
        """Drop records that ended before t - window; grow the buffer if that is not enough."""
        ends = self.t0 + self.h
        drop = np.sum(ends < (t_now - window)[:, None], axis=1)
        drop = np.minimum(drop, np.maximum(self.count - 1, 0))   # keep the newest record
        if np.any(drop > 0):
            cols = np.arange(self.capacity)[None, :] + drop[:, None]
            valid = cols < self.capacity
            cols = np.minimum(cols, self.capacity - 1)
            r = np.arange(self.t0.shape[0])[:, None]
            self.t0 = np.where(valid, self.t0[r, cols], np.inf)
            self.h = np.where(valid, self.h[r, cols], 1.0)
            self.coef = self.coef[r, cols]
            self.count = self.count - drop
            stale = np.arange(self.capacity)[None, :] >= self.count[:, None]
            self.t0[stale] = np.inf
        if np.max(self.count) >= 0.75 * self.capacity:
            extra = self.capacity
            R = self.t0.shape[0]
            check_growth(R, 2 * self.capacity, self.d, self.n, window)
            self.t0 = np.concatenate([self.t0, np.full((R, extra), np.inf)], axis=1)
            self.h = np.concatenate([self.h, np.ones((R, extra))], axis=1)
            self.coef = np.concatenate([self.coef, np.zeros((R, extra, self.d, self.n))], axis=1)

    def evaluate(self, rows: np.ndarray, s: np.ndarray, from_left: bool) -> np.ndarray:
        """x(s) for s > 0 (one time per row): (R,) -> (R, n)."""
        t0 = self.t0[rows]
        if from_left:
            i = np.sum(t0 < s[:, None], axis=1) - 1
        else:
            i = np.sum(t0 <= s[:, None], axis=1) - 1
        i = np.maximum(i, 0)
        h = self.h[rows, i]
        sigma = (s - self.t0[rows, i]) / h
        coef = self.coef[rows, i]                 # (R, d, n)
        out = coef[:, -1, :].copy()
        for j in range(self.d - 2, -1, -1):
            out *= sigma[:, None]
            out += coef[:, j, :]
        return out


def delayed_values(hist: StepHistory, table: HistoryTable, ids: np.ndarray, rows: np.ndarray,
                   s: np.ndarray, from_left: bool) -> np.ndarray:
    """x(s) for rows of the active batch: the initial function where s <= 0, else the steps.

    ``rows`` index the active arrays, ``ids`` the original batch (the initial functions).
    At s == 0 a query from the left takes phi(0-), from the right x(0) = phi(0) (both from the
    table, so no step record is needed yet).
    """
    out = np.empty((rows.size, hist.n))
    past = s <= 0          # s == 0: phi(0-) from the left, x(0) = phi(0) from the right
    if np.any(past):
        out[past] = table.evaluate(s[past], ids[rows[past]], from_left=from_left)
    now = ~past
    if np.any(now):
        out[now] = hist.evaluate(rows[now], s[now], from_left)
    return out
