"""roa_cli.expr.vmath: the kernels' sin and cos against libm (math.sin, math.cos)."""

import math

import numpy as np
import pytest

numba = pytest.importorskip("numba")

from roa_cli.expr import codegen, vmath  # noqa: E402


def _applier(fastmath):
    @numba.njit(fastmath=fastmath)
    def apply(which, x):
        return _body(which, x)
    return apply


@numba.njit(inline="always")
def _body(which, x):
    out = np.empty_like(x)
    for i in range(x.size):
        v = x[i]
        if which == 0:
            out[i] = vmath.sin(v)
        elif which == 1:
            out[i] = vmath.cos(v)
        elif which == 2:
            out[i] = vmath.sin_poly(v)
        else:
            out[i] = vmath.cos_poly(v)
    return out


#: as the generated kernels compile them (codegen.FASTMATH: fused multiply-adds) and without
APPLIERS = {"contract": _applier(codegen.FASTMATH), "plain": _applier(False)}


@pytest.fixture(params=sorted(APPLIERS))
def _apply(request):
    return APPLIERS[request.param]


def _ulps(got, want):
    want = np.asarray(want)
    return np.abs(got - want) / np.spacing(np.maximum(np.abs(want), 1e-300))


def _arguments():
    rng = np.random.default_rng(7)
    parts = [rng.uniform(-4, 4, 200_000), rng.uniform(-200, 200, 100_000),
             rng.uniform(-vmath.SMALL, vmath.SMALL, 100_000),
             rng.normal(0.0, 1e-4, 20_000), np.array([0.0, -0.0, 1e-300, -5e-324, 1e-8])]
    k = np.arange(-40_000, 40_000, dtype=float)
    near = k * (math.pi / 2)       # next to multiples of pi/2: the hardest reductions
    parts += [near, np.nextafter(near, np.inf), np.nextafter(near, -np.inf)]
    return np.concatenate(parts)


@pytest.mark.parametrize("which, ref", [(0, math.sin), (1, math.cos), (2, math.sin),
                                        (3, math.cos)])
def test_within_one_ulp_of_libm(_apply, which, ref):
    x = _arguments()
    got = _apply(which, x)
    want = np.array([ref(v) for v in x])
    ulps = _ulps(got, want)
    assert ulps.max() <= 1.0
    assert np.mean(ulps > 0) < 0.06      # most results are libm's to the bit
    # the sign of a zero result and exact values where they are exact
    assert _apply(which, np.array([0.0]))[0] == ref(0.0)


def test_large_and_non_finite_arguments_go_to_libm(_apply):
    x = np.array([vmath.SMALL, -3.5e6, 1e22, 1e300, np.inf, -np.inf, np.nan])
    for which, ref in ((0, math.sin), (1, math.cos)):
        got = _apply(which, x)
        for g, v in zip(got, x):
            w = ref(v) if math.isfinite(v) else math.nan
            assert (math.isnan(g) and math.isnan(w)) or g == w


def test_identities_hold_to_rounding(_apply):
    x = np.linspace(-50, 50, 100_001)
    s = _apply(0, x)
    c = _apply(1, x)
    assert np.max(np.abs(s * s + c * c - 1.0)) < 4e-16
    assert np.array_equal(_apply(0, -x), -s)          # odd
    assert np.array_equal(_apply(1, -x), c)           # even


def test_source_digest_is_a_stable_hash_of_the_module():
    d = vmath.source_digest()
    assert d == vmath.source_digest() and len(d) == 16 and int(d, 16) >= 0
