"""Optional numba compilation of the small bookkeeping loops around the kernel.

A loop written for numba (plain Python over arrays) is compiled on first use, with numba's disk
cache; without numba, :func:`jitted` returns None and the caller takes its numpy path (the same
numbers: every caller's tests run both)."""

from __future__ import annotations

_JITTED: dict = {}


def jitted(fn):
    """``fn`` compiled by numba (nopython, cached on disk, numpy's error model), or None where
    numba is not installed."""
    key = (fn.__module__, fn.__qualname__)
    if key not in _JITTED:
        try:
            import numba
        except ImportError:   # pragma: no cover - numba missing
            _JITTED[key] = None
        else:
            _JITTED[key] = numba.njit(cache=True, error_model="numpy")(fn)
    return _JITTED[key]


__all__ = ["jitted"]
