"""Refinement: the k-section and the scale / ray bisections on the delay-free limit."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest

from roa_cli.secondary import run_secondary
from roa_cli.secondary.extract import row_minima
from roa_cli.secondary.refine import Bisection, bisect
from roa_cli.store.trajectories import read_index


def test_bisection_finds_a_threshold_in_the_predicted_number_of_rounds():
    calls = []

    def flags(pts):
        calls.append(pts.size)
        return pts > math.sqrt(2)

    b = bisect(flags, 0.0, 2.0, 1e-9, per_round=4)
    assert b.stopped == "tolerance"
    assert b.lo <= math.sqrt(2) < b.hi and b.hi - b.lo <= 1e-9 * b.hi
    # each round divides the bracket by per_round + 1 = 5
    assert b.rounds == math.ceil(math.log(2.0 / (1e-9 * math.sqrt(2))) / math.log(5))
    assert sum(calls) == 4 * b.rounds == len(b.tried)


def test_bisection_keeps_a_tried_nonconvergent_point_when_the_set_is_no_interval():
    def nonconvergent(x):
        return (x > 0.3) & ~((x > 0.5) & (x < 0.9))

    b = bisect(lambda p: nonconvergent(p), 0.0, 1.0, 1e-6, per_round=3)
    assert nonconvergent(np.array([b.hi]))[0] and not nonconvergent(np.array([b.lo]))[0]
    assert b.hi == pytest.approx(0.3, abs=1e-6)
    assert all(f == bool(nonconvergent(np.array([p]))[0]) for p, f in b.tried)


def test_bisection_stops_at_floating_point_resolution_and_after_max_rounds():
    b = bisect(lambda p: p > 1.0, 0.5, 2.0, 0.0, per_round=2)
    assert b.stopped == "floating point resolution"
    assert b.lo <= 1.0 < b.hi and np.nextafter(b.lo, 2.0) >= b.hi or b.hi - b.lo < 1e-15
    c = Bisection(0.0, 1.0, 1e-12, per_round=1, max_rounds=3)
    while c.points().size:
        c.update([True])
    assert c.stopped == "max_rounds" and c.rounds == 3 and c.hi == 0.125
    with pytest.raises(ValueError, match="lo < hi"):
        Bisection(1.0, 1.0, 1e-3)
    d = Bisection(0.0, 1.0, 1e-3)
    d.points()
    with pytest.raises(ValueError, match="one flag per point"):
        d.update([True])


@pytest.fixture(scope="module")
def refined(scanned_file, tmp_path_factory):
    import shutil

    path = tmp_path_factory.mktemp("refine") / "run.h5"
    shutil.copy(scanned_file, path)
    res = run_secondary(path, refine=True, families=["ramp", "jump"], per_round=8,
                        candidates=2, ray_tolerance=1e-8, backend="numpy")
    return path, res


def test_refinement_approaches_the_known_radius_one(refined):
    path, res = refined
    out = res.to_json()
    assert out["R_hat_T"] - 1.0 > 1e-3                     # ramp/jump: x(t_min) above 1
    assert 1.0 - 1e-9 <= out["R_hat_T_ref"] < 1.0 + 2e-6
    assert out["R_hat_T_ref"] <= out["R_hat_T"]
    for fr in res.families:
        r = fr.refine
        # scale: the state's sup is its value at 0, which is what the ODE sees: s* ||phi|| = 1
        assert r.scale.stopped == "tolerance"
        assert 1.0 - 1e-9 <= r.scale.hi * r.base_norm <= 1.0 + 2e-6
        assert r.scale.lo * r.base_norm < 1.0
        # ray: the boundary p = 1 bracketed to 1e-8
        assert r.ray.stopped == "tolerance" and r.ray.width <= 1e-8 * r.ray.hi
        assert 1.0 < r.ray.hi < 1.0 + 1e-7
        assert r.best.verified and 1.0 - 1e-9 <= r.best.norm < 1.0 + 2e-6
        j = out["families"][fr.name]["refine"]
        assert j["R_hat_T"] == r.best.norm and j["verified"] is True
        assert j["scale"]["norm_hi"] == pytest.approx(r.scale.hi * r.base_norm)
        assert j["ray"]["line"]["direction"] in ([1.0], [-1.0])    # x -> -x is a symmetry


def test_refined_trajectories_are_stored_and_obey_the_known_answer(refined):
    path, res = refined
    with h5py.File(path, "r") as f:
        rg = f["secondary/refine"]
        assert rg.attrs["description"]
        assert f["secondary"].attrs["complete"] == True  # noqa: E712
        assert f["secondary"].attrs["R_hat_T_ref"] == pytest.approx(res.to_json()["R_hat_T_ref"])
        for fr in res.families:
            for kind in ("scale", "ray"):
                g = rg[fr.name][kind]
                idx = read_index(g)
                b = json.loads(g.attrs["bisection"])
                assert len(idx) == b["simulated"] > 0
                nc = np.flatnonzero(np.isin(idx.verdict, ["diverged", "escaped"]))
                r_min, _ = row_minima(g, nc)
                assert np.all(r_min >= 1.0 - 1e-9)
            sc = read_index(rg[fr.name]["scale"])
            assert np.allclose(sc.norm, sc.p[:, 0] * fr.refine.base_norm)
            ray = read_index(rg[fr.name]["ray"])
            d = rg[fr.name]["ray"].attrs["direction"]
            assert np.allclose(ray.modulus[:, None] * d[None, :], ray.p)
            best = rg[fr.name]["best"]
            assert best.attrs["R_hat_T"] == fr.refine.best.norm
            assert best.attrs["verified"] == True  # noqa: E712
            assert best["curve/t"].shape == best["curve/r"].shape
            assert "c0" in rg[fr.name]["candidates"]
        assert "verify" in rg and "verify_tight" in rg
