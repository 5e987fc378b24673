"""The client's replay (roa_cli.cluster.record): a batch cut into sub-slices, each integrated
into a Recorder, merged and replayed into a trajectory set, writes what the batch written
directly in one process writes (no cluster needed)."""

from pathlib import Path

import h5py
import numpy as np
import pytest

from roa_cli.cluster import record
from roa_cli.dde.solve import integrate
from roa_cli.scan.run import ScanContext
from roa_cli.store.trajectories import TrajectorySet
from roa_cli.study.load import load_study
from tests.cluster.compare import differences

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def swing():
    st = load_study(str(ROOT / "studies" / "swing.yaml"))
    return ScanContext.build(st, ["constant"], {"t_end": 60.0})


def _points():
    # small ones converge late, large ones diverge early, some stay undecided at t_end
    rng = np.random.default_rng(3)
    return rng.uniform(-1.6, 1.6, (40, 2))


def _records(ctx, table, ids, cuts) -> list[dict]:
    """The records of the sub-slices between ``cuts``, each integrated on its own."""
    recs = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        rows = np.arange(a, b)
        rec = record.Recorder()
        integrate(ctx.system, table.rows(rows), ctx.options, ctx.norm, sink=rec,
                  ids=ids[rows])
        recs.append(rec.record())
    return recs


def _replayed(ts, ctx, table, ids, cuts):
    record.replay(record.merge(_records(ctx, table, ids, cuts)), ts)


def _write(path, ctx, P, cuts, via=_replayed):
    """The batch P written into a set directly (cuts None) or by ``via`` in the sub-slices
    between ``cuts``."""
    fam = ctx.families[0]
    table = fam.table(P, nodes_per_unit=ctx.nodes_per_unit[0])
    ids = 100 + np.arange(P.shape[0])
    with h5py.File(path, "w") as f:
        ts = TrajectorySet.for_system(f.require_group("set"), ctx.system, ctx.options,
                                      fam.params)
        ts.expect(ids, P, fam.norms(P, ctx.norm), np.zeros(len(P)), np.full(len(P), -1),
                  np.zeros(len(P)), np.full(len(P), np.nan))
        if cuts is None:
            integrate(ctx.system, table, ctx.options, ctx.norm, sink=ts, ids=ids)
        else:
            via(ts, ctx, table, ids, cuts)
        ts.flush()


@pytest.mark.parametrize("cuts", [[0, 40], [0, 1, 17, 40], [0, 10, 20, 30, 40]])
def test_replayed_slices_write_the_batch(tmp_path, swing, cuts):
    P = _points()
    _write(tmp_path / "direct.h5", swing, P, None)
    _write(tmp_path / "replayed.h5", swing, P, cuts)
    assert differences(tmp_path / "direct.h5", tmp_path / "replayed.h5") == []
    with h5py.File(tmp_path / "direct.h5", "r") as f:      # the test has something to see
        v = f["set/traj/verdict"][()]
        assert len(set(v.tolist())) >= 2 and len(v) == 40


def test_a_different_order_of_rows_is_seen(tmp_path, swing):
    """The comparison itself can fail: rows replayed in another order give another file."""
    P = _points()
    _write(tmp_path / "direct.h5", swing, P, None)
    _write(tmp_path / "reversed.h5", swing, P[::-1].copy(), [0, 40])
    assert differences(tmp_path / "direct.h5", tmp_path / "reversed.h5")
