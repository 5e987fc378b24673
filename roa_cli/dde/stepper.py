"""One explicit Runge-Kutta attempt for many trajectories at once (the numpy reference).

The stepper knows a tableau and how to get delayed values; it does not decide step sizes
(:mod:`roa_cli.dde.controller`) or verdicts (:mod:`roa_cli.dde.solve`). The step size h is
capped by the smallest delay, so every delayed argument t + c_i h - tau_k lies in the past and
the method stays explicit. Stages at c = 0 read the past from the right, stages at c = 1 from
the left: a step that ends on a breakpoint never sees the value beyond a jump.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from roa_cli.dde.tableau import ButcherTableau

#: delayed(rows, s, from_left) -> (R, n): x(s) for active rows
DelayedFn = Callable[[np.ndarray, np.ndarray, bool], np.ndarray]


@dataclass
class Attempt:
    y1: np.ndarray        # (R, n) proposed state at t + h
    err: np.ndarray | None  # (R, n) local error estimate (None for fixed-step methods)
    K: np.ndarray         # (s, R, n) stage derivatives
    coef: np.ndarray      # (R, d, n) the step polynomial x(t + sigma h) = sum_j coef[j] sigma^j


def delayed_stack(delayed: DelayedFn, rows: np.ndarray, s_base: np.ndarray,
                  delays: tuple[float, ...], from_left: bool) -> np.ndarray:
    """(K, R, n) delayed states x(s_base - tau_k) for every distinct delay."""
    return np.stack([delayed(rows, s_base - tau, from_left) for tau in delays])


def rk_attempt(tab: ButcherTableau, rhs, delays: tuple[float, ...], delayed: DelayedFn,
               rows: np.ndarray, t: np.ndarray, h: np.ndarray, y: np.ndarray,
               k1: np.ndarray) -> Attempt:
    """Try one step of size h from (t, y) for the given active rows; k1 = f at (t, y)."""
    s = tab.stages
    K = np.empty((s,) + y.shape)
    K[0] = k1
    hh = h[:, None]
    for i in range(1, s):
        yi = y.copy()
        for j in range(i):
            a = tab.A[i, j]
            if a != 0.0:
                yi += (hh * a) * K[j]
        ci = tab.c[i]
        xd = delayed_stack(delayed, rows, t + ci * h, delays, from_left=(ci == 1.0))
        K[i] = rhs(yi, xd)
    y1 = y.copy()
    for i in range(s):
        if tab.b[i] != 0.0:
            y1 += (hh * tab.b[i]) * K[i]
    err = None
    if tab.e is not None:
        err = np.zeros_like(y)
        for i in range(s):
            if tab.e[i] != 0.0:
                err += (hh * tab.e[i]) * K[i]
    d = tab.dense.shape[1]
    coef = np.empty((y.shape[0], d + 1, y.shape[1]))
    coef[:, 0] = y
    for j in range(d):
        acc = np.zeros_like(y)
        for i in range(s):
            w = tab.dense[i, j]
            if w != 0.0:
                acc += w * K[i]
        coef[:, j + 1] = hh * acc
    return Attempt(y1=y1, err=err, K=K, coef=coef)
