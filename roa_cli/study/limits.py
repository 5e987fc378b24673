"""Limits on every size and count a study (or a command-line value) can ask for.

The loader checks them where the key is read, before any work, so a typo such as
``num: 1000000000`` ends with one line naming file, line and key and the memory or time the
request would have cost (docs/input-validation.md), instead of a MemoryError or an hour of
computing. Costs are estimated from counts: trajectory-steps at :data:`STEP_RATE`, arrays at
8 bytes per number.
"""

from __future__ import annotations

import math

#: trajectory-steps per second per core of the integration kernel (docs/benchmarks.md measures
#: 1.5e7 - 2.2e7 for rk4; the time estimates below use this rounded figure)
STEP_RATE = 2.0e7

MAX_SWEEP_VALUES = 10_000          # sweep.values: each value is a whole scan
MAX_BASIS_DEGREE = 200             # families[i].basis.degree
MAX_FAMILY_PARAMS = 1_000          # parameters of one family (basis coefficients included)
MAX_RAYS = 100_000                 # scan.rays
MAX_SAMPLES = 10_000_000           # scan.samples
MAX_GRID_POINTS = 10_000_000       # product of the scan.grid axis sizes
MAX_BATCH = 1_000_000              # scan.batch
MAX_MODULI = 1_000_000             # (radius[1] - radius[0]) / step: moduli per ray
MAX_RADIUS = 1.0e150               # scan.radius[1]: norms square the values (1e150^2 < 1.8e308)
MIN_RELATIVE_TOLERANCE = 1.0e-12   # scan.tolerance / radius[1]: double precision bisection
MAX_OUTPUT_SAMPLES = 10_000_000    # t_end / output_step + 1 per trajectory
MAX_STEPS = 50_000_000             # steps one trajectory must take at least (t_end / h cap);
                                   # the engine's SolveOptions.max_steps
CHUNK_TIME = 20.0                  # the engine's SolveOptions.chunk_time (samples buffered)
MAX_BUFFER_SAMPLES = 10_000_000    # (CHUNK_TIME + tau_max) / output_step per trajectory
MAX_COLLOCATION_INTERVALS = 10_000
MAX_COLLOCATION_DEGREE = 50
MAX_COLLOCATION_UNKNOWNS = 1_000_000   # intervals * degree * states: the sparse Newton system


def size_text(nbytes: float) -> str:
    """``3.2 GB``, ``640 kB`` (decimal units)."""
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes:.0f} bytes"


def time_text(steps: float) -> str:
    """The time ``steps`` trajectory-steps take at :data:`STEP_RATE` on one core."""
    seconds = steps / STEP_RATE
    if not math.isfinite(seconds):
        return "forever"
    for unit, scale in (("years", 3.15e7), ("days", 86400.0), ("hours", 3600.0),
                        ("minutes", 60.0)):
        if seconds >= scale:
            return f"{seconds / scale:.3g} {unit}"
    return f"{seconds:.2g} s"


def count_text(n: float) -> str:
    """A count for messages: ``1000000`` as ``1e+06`` only when it is long."""
    if isinstance(n, int) and abs(n) < 10 ** 12:
        return str(n)
    try:
        v = float(n)
    except OverflowError:
        return f"a number of {len(str(abs(n)))} digits"
    return f"{v:.3g}" if math.isfinite(v) else "inf"


def over(value, limit, what: str, cost: str = "") -> str | None:
    """The message for ``value > limit`` (None when within the limit)."""
    if value <= limit:
        return None
    tail = f"; {cost}" if cost else ""
    return f"{what} is {count_text(value)}, above the limit of {count_text(limit)}{tail}"
