"""hypot(x, y) = sqrt(x^2 + y^2) for the compiled norm loops, row by row and vectorised.

r(t) of the swing study is one hypot per output sample (the outer 2-norm of eq:QNorm_PC), and
a call of libm's hypot is the bulk of the compiled sliding window's time. :func:`hypot_into`
computes it with Borges' algorithm ("An improved algorithm for hypot(a, b)", 2019), the one
glibc 2.35 and later uses where it is built without FMA (x86-64): a square root corrected by
one division, in a loop numba vectorises (``python bench/micro.py hypot`` times both).

The numbers must stay those of ``np.hypot`` (the numpy reference paths of roa_cli.norms use
it, and the compiled ones are pinned to them bit for bit). So the fast loop is used only where
:func:`fast_hypot_matches_numpy` found it equal to ``np.hypot`` on a fixed set of pairs across
the range it covers (2^-450 <= min, max < 2^450, min > max 2^-54; anything else, NaN and inf
included, goes to libm either way). Elsewhere (another libm, an FMA build) ``fast`` is False and
the loop calls libm's hypot for every value: slower, the same numbers as before.
"""

from __future__ import annotations

import math

import numpy as np

from roa_cli.jit import jitted

#: the range of the fast formula: squares neither overflow nor lose bits to underflow
_LO = 2.0 ** -450
_HI = 2.0 ** 450
#: below ay <= ax * _EPS, hypot is ax + ay (libm's rule)
_EPS = 2.0 ** -54


def hypot_into(x, y, out, n, fast):
    """out[i] = hypot(x[i], y[i]) for i < n (1-d float64 arrays; ``out`` must not share memory
    with ``x`` or ``y``). ``fast``: Borges' formula in range, libm outside; else libm for all.
    Written for numba (plain Python runs it too, slowly)."""
    if not fast:
        for i in range(n):
            out[i] = math.hypot(x[i], y[i])
        return
    outside = 0
    for i in range(n):                       # branch-free: numba vectorises this loop
        a = abs(x[i])
        b = abs(y[i])
        ax = b if a < b else a
        ay = a if a < b else b
        h = math.sqrt(ax * ax + ay * ay)
        d1 = h - ay
        d2 = h - ax
        c = h <= 2.0 * ay
        t1 = ax * (2.0 * d1 - ax) if c else 2.0 * d2 * (ax - 2.0 * ay)
        t2 = (d1 - 2.0 * (ax - ay)) * d1 if c else (4.0 * d2 - ay) * ay + d2 * d2
        out[i] = h - (t1 + t2) / (2.0 * h)
        outside += 0 if (ax < _HI and ay >= _LO and ay > ax * _EPS) else 1
    if outside == 0:
        return
    for i in range(n):                       # outside the range (and NaN, inf, 0): libm
        a = abs(x[i])
        b = abs(y[i])
        ax = b if a < b else a
        ay = a if a < b else b
        if not (ax < _HI and ay >= _LO and ay > ax * _EPS):
            out[i] = math.hypot(x[i], y[i])


def _check_pairs() -> tuple[np.ndarray, np.ndarray]:
    """The fixed pairs of the check: random magnitudes over the fast range and both signs,
    ratios near the formula's branch (min/max = 1/sqrt(3)) and near its ends (equal values,
    min = max 2^-54), and the range's edges."""
    rng = np.random.default_rng(20261217)
    m = 1 << 15
    big = rng.normal(size=m) * 2.0 ** rng.uniform(-440, 440, m)
    x = [big, rng.normal(size=m), rng.normal(size=m) * 1e-6]
    y = [rng.normal(size=m) * 2.0 ** rng.uniform(-60, 60, m) * np.abs(big),
         rng.normal(size=m), rng.normal(size=m) * 10.0 ** rng.uniform(-9, 3, m)]
    u = np.abs(rng.normal(size=m)) + 0.5
    for ratio in (1 / math.sqrt(3.0), 1.0, 2.0 ** -54, 2.0 ** -53):
        x.append(u)
        y.append(u * ratio * (1.0 + rng.uniform(-1e-3, 1e-3, m)))
    edge = np.array([_LO, _HI, _LO * 2, _HI / 2, 0.0, 1.0, 3.0, 5e-324])
    x.append(np.repeat(edge, edge.size))
    y.append(np.tile(edge, edge.size))
    return np.concatenate(x), np.concatenate(y)


_VERDICT: list = []


def fast_hypot_matches_numpy() -> bool:
    """Whether the compiled fast loop equals ``np.hypot`` bit for bit on :func:`_check_pairs`
    here (checked once per process; False without numba)."""
    if not _VERDICT:
        fn = jitted(hypot_into)
        ok = False
        if fn is not None:
            x, y = _check_pairs()
            out = np.empty_like(x)
            fn(x, y, out, x.size, True)
            with np.errstate(over="ignore"):
                ok = bool(np.array_equal(out, np.hypot(x, y)))
        _VERDICT.append(ok)
    return _VERDICT[0]


__all__ = ["hypot_into", "fast_hypot_matches_numpy"]
