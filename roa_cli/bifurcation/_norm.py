"""The norm of a constant function phi(theta) = x on [-tau_max, 0] (private to bifurcation).

An equilibrium x_e is the invariant set {phi = x_e}; its norm in the study's space X is what
prop:invSet_notInDOA turns into an upper bound on R_X. For a constant function:

- ``pc``: sup_theta ||phi(theta)||_2 = ||x||_2;
- ``quotient`` (eq:QNorm): the outer p-norm of (||x[H]||_2, ||x[not H]||_2), H the history
  states (their sup over theta is the value), the others counted by phi(0) = x;
- ``m2``: ||phi(0)||_2 + (int_{-tau_max}^0 ||phi||_2^2)^(1/2) = ||x||_2 (1 + sqrt(tau_max)).

The general norms of initial functions live elsewhere; this one only knows constants.
"""

from __future__ import annotations

import math

import numpy as np

from roa_cli.errors import RoaError


def outer_norm(parts: np.ndarray, p: float) -> float:
    """The p-norm (p = 1, 2 or inf) of a small vector of component norms."""
    parts = np.abs(np.asarray(parts, dtype=float))
    if math.isinf(p):
        return float(parts.max()) if parts.size else 0.0
    if p == 1:
        return float(parts.sum())
    if p == 2:
        return float(np.sqrt(np.sum(parts ** 2)))
    raise RoaError(f"outer norm p must be 1, 2 or inf, got {p}")


def constant_function_norm(x: np.ndarray, space: str, states: tuple[str, ...],
                           history: tuple[str, ...] = (), outer: float = 2.0,
                           tau_max: float = 0.0) -> float:
    """||phi||_X of phi(theta) = x (n,) on [-tau_max, 0] (see the module docstring)."""
    x = np.asarray(x, dtype=float).reshape(-1)
    if x.size != len(states):
        raise RoaError(f"{x.size} values for {len(states)} states")
    if space == "pc":
        return float(np.linalg.norm(x))
    if space == "m2":
        return float(np.linalg.norm(x) * (1.0 + math.sqrt(max(tau_max, 0.0))))
    if space == "quotient":
        h = np.array([s in history for s in states])
        return outer_norm([np.linalg.norm(x[h]), np.linalg.norm(x[~h])], outer)
    raise RoaError(f"unknown norm space {space!r}")
