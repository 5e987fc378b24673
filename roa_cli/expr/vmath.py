"""sin and cos for the compiled kernels that LLVM can vectorise (and that are faster scalar).

libm's ``sin`` is a call LLVM cannot vectorise, and in the lock-step kernel's lane loops the
swing equation's four sines per RK4 step would dominate the step (``python bench/micro.py
sin`` times both). These
are the classic fdlibm algorithms (Sun Microsystems' freely distributable libm, as in
FreeBSD's msun: ``__ieee754_rem_pio2``'s medium-size case, ``__kernel_sin`` and
``__kernel_cos``), written branch-free:

- the argument is reduced by ``fn = rint(x 2/pi)`` with pi/2 in three parts of 33 bits, so
  every product ``fn * part`` is exact while ``|fn| < 2^20``; the reduced argument is a
  double-double ``y0 + y1`` good to about 118 bits (fdlibm's second iteration, always);
- both kernels are evaluated and ``fn mod 4`` selects ``+-sin`` or ``+-cos`` (a select, not a
  branch);
- :func:`sin_poly` / :func:`cos_poly` are that path alone, valid for ``|x| < SMALL``; outside
  it (and for nan/inf) :func:`sin` / :func:`cos` call ``math.sin`` / ``math.cos``.

Accuracy (tests/expr/test_vmath.py): within 1 ulp of libm everywhere the polynomial is used
(libm itself is correctly rounded in practice, fdlibm's bound is < 1 ulp), including next to
multiples of pi/2; numpy's reference backend uses ``np.sin``, which differs from libm in the
last bit likewise. Vectorised tile code (codegen's ``rhs_tile``) uses the ``_poly`` forms in
its lane loop and recomputes any lane with a large argument through the scalar functions, so
a lane's numbers never depend on its tile-mates.
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba

    _inline = numba.njit(inline="always", cache=True, error_model="numpy")
    # compiled once, as functions of their own, with the generated kernels' fast-math flags
    _call = numba.njit(cache=True, error_model="numpy", fastmath={"contract"})
except ImportError:  # pragma: no cover - exercised only where numba is missing
    def _inline(f):
        return f

    _call = _inline

#: the polynomial path is used for |x| < SMALL (|rint(x 2/pi)| < 2^20 with margin)
SMALL = 1.0e6

# 2/pi, and pi/2 as pio2_1 + pio2_2 + pio2_3 (33 significant bits each) with the tails
_INVPIO2 = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_2T = 2.02226624879595063154e-21

# minimax coefficients of fdlibm's __kernel_sin (S1..S6) and __kernel_cos (C1..C6)
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11


@_inline
def _reduce(x):
    """(fn, y0, y1): x = fn pi/2 + (y0 + y1), |y0| <= pi/4 (about), for |fn| < 2^20."""
    fn = np.rint(x * _INVPIO2)
    t = x - fn * _PIO2_1          # exact
    w = fn * _PIO2_2              # exact
    r = t - w
    w = fn * _PIO2_2T - ((t - r) - w)
    y0 = r - w
    y1 = (r - y0) - w
    return fn, y0, y1


@_inline
def _ksin(x, y):
    z = x * x
    w = z * z
    r = _S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)
    v = z * x
    return x - ((z * (0.5 * y - v * r) - y) - v * _S1)


@_inline
def _kcos(x, y):
    z = x * x
    w = z * z
    r = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + (z * r - x * y))


@_inline
def _octant(x):
    """(fn mod 4, sin(y), cos(y)) for x = fn pi/2 + y: both kernels, for a select."""
    fn, y0, y1 = _reduce(x)
    return np.int64(fn) & 3, _ksin(y0, y1), _kcos(y0, y1)


@_inline
def sin_poly(x):
    """sin(x) for |x| < SMALL, branch-free (vectorisable)."""
    k, s, c = _octant(x)
    v = s if (k & 1) == 0 else c
    return v if k < 2 else -v


@_inline
def cos_poly(x):
    """cos(x) for |x| < SMALL, branch-free (vectorisable)."""
    k, s, c = _octant(x)
    v = c if (k & 1) == 0 else s
    return -v if ((k + 1) & 2) != 0 else v


@_inline
def sin(x):
    """sin(x): the polynomial for |x| < SMALL, libm beyond (and for nan, inf)."""
    if math.fabs(x) < SMALL:
        return sin_poly(x)
    return math.sin(x)


@_inline
def cos(x):
    """cos(x): the polynomial for |x| < SMALL, libm beyond (and for nan, inf)."""
    if math.fabs(x) < SMALL:
        return cos_poly(x)
    return math.cos(x)


#: sin and cos that numba calls instead of inlining them: a scalar kernel with many sines
#: then compiles in time linear in their number, not numba's inlining of every call site
#: (the same values bit for bit: tests/expr/test_codegen.py)
sin_call = _call(getattr(sin, "py_func", sin))
cos_call = _call(getattr(cos, "py_func", cos))

#: what codegen emits for a tree function (scalar form, tile lane-loop form)
FUNCTIONS = {"sin": ("sin", "sin_poly"), "cos": ("cos", "cos_poly")}
#: the scalar form that is called, not inlined (codegen: kernels with many sines and cosines)
CALLED = {"sin": "sin_call", "cos": "cos_call"}


def source_digest() -> str:
    """A hash of this module's source: part of codegen's cache keys, because numba's disk
    cache of a generated kernel does not notice changes in the functions it inlines."""
    import hashlib
    from pathlib import Path

    return hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]
