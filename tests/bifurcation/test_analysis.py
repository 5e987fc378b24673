"""``roa bifurcate`` part 1 on the paper's studies: equilibria with norms and stability, Hopf
points and the contract's JSON (the time it takes is a benchmark: make bench, W5)."""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace

import numpy as np
import pytest

from roa_cli.bifurcation.analysis import analyse, to_json
from roa_cli.errors import StudyError

YE = math.asin(0.5)


@pytest.fixture(scope="module")
def swing_run(swing):
    t0 = time.perf_counter()
    result = analyse(swing, orbits=False)       # part 1 only; part 2: test_orbit_continuation
    return result, time.perf_counter() - t0


def test_swing_covers_the_requested_range(swing_run):
    result, _ = swing_run
    assert result.range == (0.0, 25.0) and result.start == 0.0


def test_swing_equilibria_norms_and_stability(swing_run):
    result, _ = swing_run
    eqs = {round(float(e.x[0]), 9): e for e in result.equilibria}
    assert set(eqs) == {round(v, 9) for v in (0.0, 2 * math.pi, -2 * math.pi,
                                              math.pi - 2 * YE, math.pi - 2 * YE - 2 * math.pi)}
    first = result.equilibria[0]
    assert first.of_interest and np.array_equal(first.x, [0.0, 0.0]) and first.norm == 0.0
    for e in result.equilibria:
        assert abs(e.x[1]) < 1e-14
        # Q-norm with history [x2]: sqrt(|x1|^2 + 0) = |x1|
        assert e.norm == pytest.approx(abs(e.x[0]), rel=1e-14)
        assert e.distance == pytest.approx(abs(e.x[0]), rel=1e-14)
        saddle = math.cos(e.x[0] + YE) < 0
        # a saddle: lambda^2 + a lambda + at lambda e^{-lambda tau} - |cos| = 0 has a real
        # positive root (the left side is negative at 0 and grows without bound)
        assert e.stable == (not saddle)
        if saddle:
            lam = e.rightmost[0]
            assert lam.imag == 0 and lam.real > 0 and e.unstable == 1
            f = lam ** 2 + 0.05 * lam + 0.125 * lam * np.exp(-20 * lam) + math.cos(e.x[0] + YE)
            assert abs(f) < 1e-12
        else:
            # same linearisation as the origin: stable at tau = 20
            assert np.allclose(e.rightmost, first.rightmost, atol=1e-12)
            assert e.rightmost[0].real < 0
    assert result.R_hat_EQ == pytest.approx(math.pi - 2 * YE, rel=1e-14)


def test_swing_rightmost_roots_solve_the_characteristic_equation(swing_run):
    result, _ = swing_run
    roots = result.equilibria[0].rightmost
    assert roots.size == 6
    assert np.all(np.diff(roots.real) <= 1e-12)
    for lam in roots:
        f = lam ** 2 + 0.05 * lam + 0.125 * lam * np.exp(-20 * lam) + math.cos(YE)
        assert abs(f) < 1e-12


def test_swing_json_follows_the_contract(swing_run):
    result, _ = swing_run
    data = json.loads(json.dumps(to_json(result), allow_nan=False))
    assert data["parameter"] == "tau"
    assert data["orbits"] == [] and data["R_hat_LC"] is None
    assert len(data["hopf"]) == 7
    for h in data["hopf"]:
        assert set(h) >= {"value", "omega", "direction"}
        assert h["direction"] in ("stabilizing", "destabilizing")
        assert 0 < h["value"] <= 25
    for e in data["equilibria"]:
        assert set(e) >= {"x", "norm", "stable", "rightmost"}
        assert all(len(r) == 2 for r in e["rightmost"])
        assert all(a[0] >= b[0] - 1e-12 for a, b in zip(e["rightmost"], e["rightmost"][1:]))
    assert data["equilibria"][0]["stable"] is True
    stab = data["stability"]
    assert [s["unstable"] for s in stab] == [0, 2] * 4
    assert stab[0]["from"] == 0.0 and stab[-1]["to"] == 25.0
    inner = [s["from"] for s in stab[1:]]
    assert inner == pytest.approx([h["value"] for h in data["hopf"]], abs=1e-12)


def test_target_in_an_unstable_window(swing):
    st = replace(swing, bifurcation=replace(swing.bifurcation, target=22.0,
                                            box={"x1": (-1.0, 1.0), "x2": (-1.0, 1.0)}))
    result = analyse(st, log2=6, orbits=False)
    (e,) = result.equilibria
    assert e.of_interest and not e.stable and e.unstable == 2
    assert result.R_hat_EQ is None and to_json(result)["R_hat_EQ"] is None


@pytest.mark.parametrize("name", ["scalar1", "scalar5"])
def test_scalar_example(name, request):
    study = request.getfixturevalue(name)
    result = analyse(study)
    assert result.hopf == [] and result.real_crossings == []
    assert np.all(result.branch.unstable == 0)
    xs = [float(e.x[0]) for e in result.equilibria]
    assert xs[0] == 0.0 and result.equilibria[0].stable
    assert sorted(xs[1:]) == pytest.approx([-math.sqrt(2), math.sqrt(2)], abs=1e-14)
    for e in result.equilibria[1:]:
        # linearisation 3 x^2 - 1 = 5 at +-sqrt(2): lambda = 5 - e^{-lambda tau}, a root in (4, 5)
        assert not e.stable and 4.0 < e.rightmost[0].real < 5.0
        assert e.norm == pytest.approx(1.414, abs=5e-4)
    assert result.R_hat_EQ == pytest.approx(math.sqrt(2), rel=1e-14)
    assert to_json(result)["hopf"] == []


def test_a_given_equilibrium_must_be_one(make_study):
    st = make_study(["x"], {"tau": 1.0}, {"x": "-x - x(t - tau) + x**3"},
                    equilibrium=[0.3], bifurcation=["parameter: tau", "range: [0, 2]"])
    with pytest.raises(StudyError, match="not an equilibrium"):
        analyse(st)
