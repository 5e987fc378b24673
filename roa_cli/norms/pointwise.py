"""The two parts of a norm at one point and their join: ||x[idx]||_2 and the outer p-norm."""

from __future__ import annotations

import math

import numpy as np

#: the accepted p of the outer norm
OUTER_P = (1.0, 2.0, math.inf)


def euclid(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """||x[..., idx]||_2 over the last axis (...,); zeros for an empty index. Overflow -> inf."""
    x = np.asarray(x, dtype=float)
    if len(idx) == 0:
        return np.zeros(x.shape[:-1])
    if len(idx) == 1:
        return np.abs(x[..., idx[0]])
    sub = x[..., idx]
    with np.errstate(over="ignore", invalid="ignore"):
        return np.hypot.reduce(sub, axis=-1)


def outer_norm(a: np.ndarray, b: np.ndarray, p: float) -> np.ndarray:
    """||(a, b)||_p for a, b >= 0 (elementwise), p in {1, 2, inf}."""
    with np.errstate(over="ignore", invalid="ignore"):
        if p == 1.0:
            return a + b
        if p == 2.0:
            return np.hypot(a, b)
        return np.maximum(a, b)

