"""roa_cli.report.read on the cubic run, whose every number is known in closed form
(tests/report/_runs.py): the boundary of Phi ∩ D_X is |p1| = 1."""

from __future__ import annotations

import math

import numpy as np

from roa_cli.report import read

TOL = 1e-3      # the scan's bisection tolerance


def test_primary_bounds_and_what_attains_them(cubic):
    prim = read.read_primary(cubic)
    assert {f.name for f in prim.families} == {"axis", "plane"}
    for fam in prim.families:
        assert 1.0 < fam.R_hat <= 1.0 + TOL
        assert fam.argmin_verdict == "diverged"
        assert abs(abs(fam.argmin_p[0]) - fam.R_hat) < 1e-12      # on the p1 axis
        assert sum(fam.counts.values()) == fam.simulated
    assert prim.count_undecided is False


def test_ray_boundaries_bracket_the_exact_crossing(cubic):
    rays = read.read_rays(cubic["scan/plane"])
    d, lo, hi = rays.direction, rays.last_convergent, rays.first_nonconvergent
    c = np.abs(d[:, 0])
    crossing = c > 1.0 / 2.0                       # 1/|cos| within the radius 2
    assert np.all(np.isnan(hi[~crossing]))         # the rays at +-90 degrees never cross
    assert np.all(hi[crossing] * c[crossing] > 1.0)
    assert np.all(lo[crossing] * c[crossing] <= 1.0 + 1e-12)
    assert np.all(hi[crossing] - lo[crossing] <= TOL + 1e-12)
    b = rays.boundary()
    assert b.shape == (int(crossing.sum()), 2)
    assert np.allclose(np.abs(b[:, 0]), 1.0, atol=TOL)
    hull = rays.hull()
    assert hull.shape == (d.shape[0] + 1, 2) and np.array_equal(hull[0], hull[-1])
    assert np.isnan(hull).any(axis=1).sum() == 2          # the two rays without a crossing


def test_norms_equal_parameter_moduli(cubic):
    assert read.norms_are_parameter_moduli(cubic["scan/plane"])
    assert read.norms_are_parameter_moduli(cubic["scan/axis"])


def test_grid_map_is_the_exact_basin(cubic):
    gm = read.read_grid(cubic["scan/plane"], "plane")
    assert np.allclose(gm.p1, np.linspace(-1.5, 1.5, 7))
    assert np.allclose(gm.p2, np.linspace(-1.5, 1.5, 5))
    for i, p1 in enumerate(gm.p1):
        for j in range(gm.p2.size):
            want = ("converged" if abs(p1) < 1 else "undecided" if math.isclose(abs(p1), 1)
                    else "diverged")         # |p1| = 1 is the equilibrium x1 = +-1 itself
            assert gm.verdict[i, j] == want, (p1, gm.p2[j])
    assert read.read_grid(cubic["scan/axis"], "axis") is None      # one parameter


def test_trajectories_near_critical(cubic):
    trajs = read.trajectories_near_critical(cubic["scan/axis"], count=6)
    signs = {np.sign(t.p[0]) for t in trajs}
    assert signs == {1.0, -1.0}                       # both rays of a one-parameter family
    for s in (1.0, -1.0):
        mine = [t for t in trajs if np.sign(t.p[0]) == s]
        mods = [t.modulus for t in mine]
        assert mods == sorted(mods) and len(mine) <= 6
        nc = [t for t in mine if t.verdict == "diverged"]
        conv = [t for t in mine if t.verdict != "diverged"]
        assert nc and conv
        assert min(t.modulus for t in nc) - max(t.modulus for t in conv) <= TOL + 1e-12
        for t in mine:                                 # samples are the stored trajectory
            assert t.t.size == t.x.shape[0] == t.r.size and abs(t.x[0, 0] - t.p[0]) < 1e-12


def test_secondary_equals_primary_for_monotone_divergence(cubic):
    sec = read.read_secondary(cubic)
    prim = read.read_primary(cubic)
    for fam in sec.families:
        assert fam.verified is True and fam.source_kind == "scan"
        assert fam.t_min == 0.0
        assert math.isclose(fam.R_hat_T, prim.family(fam.name).R_hat, rel_tol=1e-9)
    assert sec.best().R_hat_T == min(f.R_hat_T for f in sec.families)
    t, r, seg = read.read_secondary_curve(cubic, sec.best().name)
    assert t[0] == 0.0 and np.all(np.diff(r) >= -1e-12)        # monotone growth
    assert seg.values.shape[1] == 2


def test_equilibria_bound_is_exact(cubic):
    eq = read.read_equilibria(cubic)
    assert eq.parameter == "a" and eq.target == -1.0
    assert abs(eq.R_hat_EQ - 1.0) < 1e-12
    assert [abs(o.x[0]) for o in eq.others[:2]] == [1.0, 1.0]
    br = read.read_branch(cubic)
    # x1' = a x1 (+ the cubic): unstable exactly for a > 0
    assert np.all((br.unstable > 0) == (br.values > 0))


def test_absent_groups_read_as_none(scan_only):
    import h5py

    with h5py.File(scan_only, "r") as f:
        assert read.read_secondary(f) is None
        assert read.read_equilibria(f) is None
        assert read.read_branch(f) is None
        assert read.read_orbits(f) is None
        assert read.read_primary(f) is not None
