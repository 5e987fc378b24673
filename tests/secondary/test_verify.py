"""Verification: re-simulating tabulated initial functions, and what it catches."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from roa_cli.dde.initial import constant_table
from roa_cli.secondary import run_secondary
from roa_cli.secondary.run import _Context
from roa_cli.secondary.verify import Job, Simulator, scaled
from roa_cli.store.runfile import stored_study
from roa_cli.store.trajectories import CODES, SampleReader, TrajectorySet, read_index

from .conftest import exact_x


@pytest.fixture(scope="module")
def ctx(scanned_file):
    with h5py.File(scanned_file, "r") as f:
        study = stored_study(f)
    return _Context(study, ["constant"], None)


def test_simulator_stores_rows_and_matches_the_closed_form(ctx, tmp_path):
    sim = Simulator(ctx.system, ctx.norm, ctx.options, backend="numpy")
    table = constant_table(np.array([[0.5], [1.5], [-1.25]]), 1.0)
    with h5py.File(tmp_path / "s.h5", "w") as f:
        ts = TrajectorySet(f.create_group("s"), 1, 1, ctx.options.output_step)
        out = sim.run([Job(ts, table, np.array([[0.5], [1.5], [-1.25]]))])[0]
        again = sim.run([Job(ts, table.rows([1]), np.array([[1.5]]))])[0]
        idx = read_index(f["s"])
        t, x, r = SampleReader(f["s"]).samples(out[1].row)
    assert [o.verdict for o in out] == ["converged", "diverged", "diverged"]
    assert [o.row for o in out] == [0, 1, 2] and again[0].row == 3
    assert np.allclose(idx.norm, [0.5, 1.5, 1.25, 1.5])
    assert again[0].t_decided == out[1].t_decided          # a row's numbers are its own
    # blow-up: |x| passes diverged_above = 1e3 at the exact time (within the last step)
    for o, x0 in ((out[1], 1.5), (out[2], -1.25)):
        t_exact = 0.5 * np.log((1 - 1e-6) / (1 - x0 ** -2))
        assert o.t_decided == pytest.approx(t_exact, rel=1e-3)
    ok = np.abs(x[:, 0]) < 50
    assert np.allclose(x[ok, 0], exact_x(1.5, t[ok]), rtol=1e-5)


def test_scaled_tables_scale_values_slopes_and_norms(ctx):
    fam = ctx.family["constant"]
    base = fam.table(np.array([[0.8]]))
    s = np.array([0.25, 1.0, 2.0])
    tab = scaled(base, s)
    assert tab.batch == 3
    assert np.allclose(ctx.norm.of_table(tab), 0.8 * s)
    assert np.array_equal(tab.values[2], 2.0 * base.values[0])


def test_a_fake_nonconvergent_trajectory_is_caught_by_verification(run_copy):
    """A trajectory stored as 'diverged' that converges (a stand-in for one that shadows the
    unstable set beyond t_end and converges later): its minimum state is tiny, a spurious
    bound without verification; its re-simulation converges, so it is not used."""
    with h5py.File(run_copy, "r+") as f:
        g = f["scan/constant"]
        idx = read_index(g)
        conv = np.flatnonzero((idx.verdict == "converged") & (np.abs(idx.p[:, 0]) > 0.6))
        fake = int(conv[0])
        v = g["traj/verdict"][...]
        v[fake] = CODES["diverged"]
        g["traj/verdict"][...] = v
    plain = run_secondary(run_copy, verify=False, families=["constant"], backend="numpy")
    fr = plain.families[0]
    assert fr.best.row == fake and fr.best.norm < 1e-3       # the spurious bound
    assert plain.to_json()["R_hat_T"] < 1e-3 and not plain.to_json()["verified"]
    res = run_secondary(run_copy, families=["constant"], candidates=2, backend="numpy")
    fr = res.families[0]
    assert [c.row for c in fr.rejected] == [fake]
    assert fr.rejected[0].outcome.verdict == "converged" and not fr.rejected[0].verified
    assert fr.best.verified and fr.best.row != fake
    assert fr.best.norm >= 1.0 - 1e-9
    out = res.to_json()
    assert out["R_hat_T"] == fr.best.norm and out["verified"] is True
    fam = out["families"]["constant"]
    assert fam["rejected"][0]["row"] == fake
    assert fam["rejected"][0]["verification"] == "converged"
    with h5py.File(run_copy, "r") as f:
        c = f["secondary/families/constant/candidates"]
        assert list(c["row"][...]) == [fake, fr.best.row]
        assert list(c["verified"][...]) == [False, True]
        assert c["verification"][0].decode() == "converged"


def test_every_family_unverified_gives_no_bound(run_copy):
    """Only the fake is a candidate (candidates=1): the family reports it as unverified and
    R_hat_T is None (the inf of the empty set), not the spurious number."""
    with h5py.File(run_copy, "r+") as f:
        g = f["scan/constant"]
        idx = read_index(g)
        fake = int(np.flatnonzero(idx.verdict == "converged")[-1])
        v = g["traj/verdict"][...]
        v[fake] = CODES["escaped"]
        g["traj/verdict"][...] = v
        r_fake = float(g["traj/r_min"][fake])
    res = run_secondary(run_copy, families=["constant"], candidates=1, backend="numpy")
    out = res.to_json()
    assert out["R_hat_T"] is None and out["verified"] is False
    fam = out["families"]["constant"]
    assert fam["verified"] is False and fam["R_hat_T"] == pytest.approx(r_fake, abs=1e-9)
    with h5py.File(run_copy, "r") as f:
        assert np.isnan(f["secondary"].attrs["R_hat_T"])
        assert f["secondary/families/constant"].attrs["verified"] == False  # noqa: E712


def test_the_resimulation_continues_the_source_trajectory(secondary_file):
    """Semigroup property, numerically: the trajectory from the rebuilt x_{t_min} follows the
    stored trajectory from t_min on (the jump family: the state contains the jump)."""
    path, res = secondary_file
    fr = {f.name: f for f in res.families}["jump"]
    best = fr.best
    assert best.outcome.verdict in ("diverged", "escaped")
    with h5py.File(path, "r") as f:
        t_src, x_src, _ = SampleReader(f["scan/jump"]).samples(best.row)
        t_ver, x_ver, _ = SampleReader(f["secondary/verify"]).samples(best.outcome.row)
        t_tight, x_tight, _ = SampleReader(f["secondary/verify_tight"]).samples(
            best.outcome_tight.row)
        assert f["secondary/verify_tight"].attrs["rtol"] == pytest.approx(1e-7)
    k = int(round(best.t_min / 0.05))
    n = min(t_ver.size, t_src.size - k)
    ok = np.abs(x_src[k:k + n, 0]) < 3
    assert ok.sum() > 30
    # the distance from the saddle x = +-1 agrees to the integration error, which grows with
    # it (e^{2t}): relatively, 1e-3
    saddle = np.sign(x_src[k, 0])
    d_src = x_src[k:k + n][ok, 0] - saddle
    assert np.allclose(x_ver[:n][ok, 0] - saddle, d_src, rtol=1e-3, atol=0)
    m = min(t_tight.size, n)
    ok2 = ok[:m]
    assert np.allclose(x_tight[:m][ok2, 0] - saddle, x_src[k:k + m][ok2, 0] - saddle,
                       rtol=1e-3, atol=0)
    assert x_ver[0, 0] == x_src[k, 0]                       # x(0) of the state is the sample
