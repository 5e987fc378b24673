"""The reason texts of verdicts, shared by the numpy driver and the compiled kernels.

Each names the state by the study's own name (``names``: the system's states; an index is
used only where no names are known) and the time, so that a user can find the trajectory's
fault in their own terms (docs/engine.md, Verdicts).
"""

from __future__ import annotations

import math
from typing import Sequence


def state_name(names: Sequence[str], j: int) -> str:
    return names[j] if 0 <= j < len(names) else f"x[{j}]"


def underflow(h: float, t: float) -> str:
    return f"step size underflow (h = {h:.3g}) at t = {t:.6g}"


def non_finite(names: Sequence[str], j: int, t: float, h: float) -> str:
    return (f"{state_name(names, j)} is not finite at every step size down to h = {h:.3g} at "
            f"t = {t:.6g}: the right-hand side is not defined there (NaN or inf); a "
            f"system.domain makes such a trajectory 'escaped' where it leaves the domain")


def diverged(names: Sequence[str], j: int, value: float, div, t: float) -> str:
    name = state_name(names, j)
    if not math.isfinite(value):
        return f"{name} - x_e became {value} at t = {t:.6g}"
    return f"|{name} - x_e| = {value:.4g} > diverged_above = {div[j]:g} at t = {t:.6g}"


def step_limit(max_steps: int, t: float) -> str:
    return f"step limit {max_steps} reached at t = {t:.6g}"


def outside_domain(names: Sequence[str], j: int, value: float, lo: float, hi: float,
                   t: float, initial: bool = False) -> str:
    name = state_name(names, j)
    side = f"< {lo:g}" if value < lo else f"> {hi:g}"
    where = f"the initial function has {name}" if initial else f"{name}"
    at = "" if initial else f" at t = {t:.6g}"
    return f"left system.domain: {where} = {value:.6g} {side}{at}"
