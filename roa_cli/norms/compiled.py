"""The switch and the compiler of the norms' compiled loops (numba, where it is installed).

Every loop compiled here has a numpy twin in the same package that the tests compare bit for
bit; ``COMPILED = False`` (tests) makes every caller take its numpy path.
"""

from __future__ import annotations

from roa_cli.jit import jitted

#: compiled helpers (numba) where available; False forces the numpy reference paths (tests)
COMPILED = True


def compile_loop(fn, *, parallel: bool = False, helpers: tuple = ()):
    """``fn`` compiled by roa_cli.jit.jitted (with ``helpers``, names of functions of fn's
    module that it calls), or None without numba or with COMPILED off. ``parallel``: the
    ``_prange`` loop of fn's module is spread over numba's threads (``_prange`` becomes
    numba.prange there before the first compilation)."""
    if not COMPILED:
        return None
    try:
        import numba
    except ImportError:   # pragma: no cover - numba missing
        return None
    if parallel:
        fn.__globals__["_prange"] = numba.prange
    return jitted(fn, parallel=parallel, helpers=helpers)


def enabled() -> bool:
    """Whether the compiled loops are switched on (COMPILED); callers that keep a compiled
    loop ask this before they use it."""
    return COMPILED
