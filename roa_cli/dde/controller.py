"""Step-size control, kept apart from the stepper: error norms, step factors, breakpoints.

Every function works row by row: a trajectory's step sizes depend on its own numbers only,
never on its batch-mates (batched, serial and distributed runs give the same numbers).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np


@dataclass(frozen=True)
class Controller:
    """An integral controller h_new = h * clip(safety * err^(-1/(q+1)), min_factor, max_factor).

    ``q`` is the order of the embedded (lower order) solution. After a rejected step the
    factor is at most 1.
    """

    rtol: float
    atol: float
    q: int
    safety: float = 0.9
    min_factor: float = 0.2
    max_factor: float = 5.0

    def error_norm(self, err: np.ndarray, y0: np.ndarray, y1: np.ndarray) -> np.ndarray:
        """Scaled RMS norm of the local error estimate: (R, n) -> (R,)."""
        scale = self.atol + self.rtol * np.maximum(np.abs(y0), np.abs(y1))
        return np.sqrt(np.mean((err / scale) ** 2, axis=1))

    def factor(self, err_norm: np.ndarray, accepted: np.ndarray) -> np.ndarray:
        """Step factor for the next attempt (R,)."""
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            f = self.safety * err_norm ** (-1.0 / (self.q + 1))
        f = np.where(np.isfinite(f), f, np.where(err_norm == 0, self.max_factor,
                                                 self.min_factor))
        f = np.clip(f, self.min_factor, self.max_factor)
        return np.where(accepted, f, np.minimum(f, 1.0))

    def initial_step(self, y0, f0, rhs_at, h_cap: np.ndarray) -> np.ndarray:
        """The starting step of every row (Hairer-Norsett-Wanner II.4 / scipy's rule).

        ``rhs_at(h)`` returns f(h, y0 + h f0) for the rows (one extra evaluation).
        """
        scale = self.atol + self.rtol * np.abs(y0)
        d0 = np.sqrt(np.mean((y0 / scale) ** 2, axis=1))
        d1 = np.sqrt(np.mean((f0 / scale) ** 2, axis=1))
        h0 = np.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / np.where(d1 > 0, d1, 1.0))
        h0 = np.minimum(h0, h_cap)
        f1 = rhs_at(h0)
        d2 = np.sqrt(np.mean(((f1 - f0) / scale) ** 2, axis=1)) / h0
        big = np.maximum(d1, d2)
        with np.errstate(divide="ignore", over="ignore"):
            h1 = np.where(big <= 1e-15, np.maximum(1e-6, h0 * 1e-3),
                          (0.01 / np.where(big > 0, big, 1.0)) ** (1.0 / (self.q + 1)))
        return np.minimum(np.minimum(100 * h0, h1), h_cap)


def propagated_breakpoints(seeds: np.ndarray, delays: tuple[float, ...], t_end: float,
                           levels: int = 5) -> np.ndarray:
    """Times t in (0, t_end] where the solution may lose smoothness.

    A jump of phi or of one of its derivatives at theta_j (the seeds, theta = 0 included)
    reappears smoothed by one order at theta_j + tau_k for every delay, and so on: the points
    theta_j + sum_k n_k tau_k with 1 <= sum n_k <= ``levels`` (past that level the jump is in a
    derivative beyond every method's order here). t_end is always included.
    """
    seeds = np.unique(np.asarray(seeds, dtype=float))
    delays = tuple(d for d in delays if d > 0)
    out = {float(t_end)}
    for counts in product(range(levels + 1), repeat=len(delays)):
        total = sum(counts)
        if total == 0 or total > levels:
            continue
        shift = float(np.dot(counts, delays))
        for s in seeds:
            t = s + shift
            if 0 < t < t_end:
                out.add(t)
    return np.array(sorted(out))
