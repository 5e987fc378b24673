"""roa_cli.expr.hypot: the vectorised hypot of the compiled norm loops against np.hypot (the
numbers the numpy paths give) and against CPython's math.hypot (an independent one)."""

import math
import platform

import numpy as np
import pytest

from roa_cli.expr import hypot as H
from roa_cli.jit import jitted

numba = pytest.importorskip("numba")


def _compiled():
    return jitted(H.hypot_into)


def _run(x, y, fast):
    out = np.empty_like(x)
    _compiled()(x, y, out, x.size, fast)
    return out


def _bits(a):
    return np.asarray(a, dtype=np.float64).view(np.int64)


def _pairs(seed, m=200_000):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=m) * 10.0 ** rng.uniform(-12, 12, m)
    y = rng.normal(size=m) * 10.0 ** rng.uniform(-12, 12, m)
    return x, y


def _glibc_at_least(major, minor):
    lib, ver = platform.libc_ver()
    if lib != "glibc" or not ver:
        return False
    return tuple(int(v) for v in ver.split(".")[:2]) >= (major, minor)


@pytest.mark.skipif(not (_glibc_at_least(2, 35) and platform.machine() == "x86_64"),
                    reason="the fast loop is glibc's x86-64 hypot (2.35 and later) only")
def test_the_check_passes_where_libm_is_glibc_x86_64():
    assert H.fast_hypot_matches_numpy()


def test_fast_loop_is_np_hypot_where_the_check_passed():
    """Where the check passed: pairs other than the check's (a separate seed, magnitudes
    1e-12 .. 1e12, both signs, ratios up to 1e24) and values of a norm's range are bit for
    bit np.hypot. Where it failed, it failed for a reason: the fast loop does differ from
    np.hypot on the check's own pairs (so the loops rightly use libm)."""
    if not H.fast_hypot_matches_numpy():
        x, y = H._check_pairs()
        with np.errstate(over="ignore"):
            assert not np.array_equal(_run(x, y, True), np.hypot(x, y))
        return
    for seed in (1, 2):
        x, y = _pairs(seed)
        np.testing.assert_array_equal(_bits(_run(x, y, True)), _bits(np.hypot(x, y)))
    rng = np.random.default_rng(5)
    a, p = np.abs(rng.normal(size=100_000)), np.abs(rng.normal(size=100_000)) * 1e-3
    np.testing.assert_array_equal(_bits(_run(a, p, True)), _bits(np.hypot(a, p)))


@pytest.mark.parametrize("fast", [True, False])
def test_special_values_go_to_libm(fast):
    """NaN, inf, zeros of both signs, subnormals, the largest double, values past the fast
    range and ratios below 2^-54: np.hypot's results, NaN where it gives NaN."""
    special = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 5e-324, 2.2e-308, 1e-200, 1e-140,
                        2.0 ** -450, 2.0 ** 450, 1e140, 1e200, 1.7976931348623157e308, 1.0,
                        -3.0, 2.0 ** -54, 1.0 + 2.0 ** -52])
    x = np.repeat(special, special.size)
    y = np.tile(special, special.size)
    got = _run(x, y, fast)
    with np.errstate(over="ignore"):
        ref = np.hypot(x, y)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    ok = ~np.isnan(ref)
    np.testing.assert_array_equal(_bits(got[ok]), _bits(ref[ok]))


def test_libm_loop_is_np_hypot():
    x, y = _pairs(3, 50_000)
    np.testing.assert_array_equal(_bits(_run(x, y, False)), _bits(np.hypot(x, y)))


def test_accuracy_against_cpython_math_hypot():
    """CPython's math.hypot is its own algorithm (not libm's): the fast loop is within one
    unit in the last place of it everywhere and equal to it nearly always."""
    x, y = _pairs(4, 20_000)
    got = _run(x, y, True)
    ref = np.array([math.hypot(a, b) for a, b in zip(x, y)])
    ulps = np.abs(_bits(got) - _bits(ref))
    assert ulps.max() <= 1
    assert np.mean(ulps == 0) > 0.99


def test_out_of_range_inputs_do_not_raise_in_the_compiled_loop():
    """Zeros (h = 0 divides by zero in the formula) and overflowing squares: no error, and the
    libm value replaces the formula's."""
    x = np.array([0.0, 1e300, 0.0, 3.0])
    y = np.array([0.0, 1e300, 4.0, 4.0])
    np.testing.assert_array_equal(_run(x, y, True), np.hypot(x, y))
