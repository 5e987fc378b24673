"""Worker-side encoding (roa_cli.store.pieces, roa_cli.cluster.record.keep / cut / finish): a
batch cut into sub-slices, each kept and encoded on its own, with the pieces cut by the
client's Planner from the sink calls' counts, gives the file of the batch written directly in
one process, piece for piece and byte for byte, also when the early spills (a trajectory's
buffer full, the set's budget exceeded) cut the pieces. No cluster needed."""

import h5py
import numpy as np
import pytest

from roa_cli.cluster import record
from roa_cli.store import trajectories
from tests.cluster.compare import differences, pieces
from tests.cluster.test_record import _points, _records, _write, swing  # noqa: F401  (the fixture)


def _kept(ts, ctx, table, ids, cuts):
    kept = [record.keep(r) for r in _records(ctx, table, ids, cuts)]
    shapes = [record.shape(k) for k in kept]
    calls, planned = record.cut(shapes, ts._piece_starts)
    enc = [record.encode_kept(k, *p, ts.quanta, ts.rel, ts.breaks, ts.dt)
           for k, p in zip(kept, planned)]
    record.finish(ts, shapes, enc, calls)


@pytest.mark.parametrize("spill", ["verdicts only", "early spills", "whole spills"])
@pytest.mark.parametrize("cuts", [[0, 40], [0, 1, 17, 40]])
def test_worker_encoded_pieces_are_the_in_process_pieces(tmp_path, swing, cuts, spill,
                                                         monkeypatch):
    if spill == "early spills":       # a full buffer at 500 samples, the budget at 8000
        monkeypatch.setattr(trajectories, "_FLUSH_SAMPLES", 500)
        monkeypatch.setattr(trajectories, "_BUDGET_SAMPLES", 8000)
    if spill == "whole spills":       # past twice a budget of 1000 every buffer goes whole
        monkeypatch.setattr(trajectories, "_FLUSH_SAMPLES", 500)
        monkeypatch.setattr(trajectories, "_BUDGET_SAMPLES", 1000)
    P = _points()
    _write(tmp_path / "direct.h5", swing, P, None)
    _write(tmp_path / "kept.h5", swing, P, cuts, _kept)
    assert differences(tmp_path / "direct.h5", tmp_path / "kept.h5") == []
    a, b = pieces(tmp_path / "direct.h5"), pieces(tmp_path / "kept.h5")
    assert a == b
    per_traj = np.bincount([k[0] for k in a["set"]])
    assert per_traj.max() > (0 if spill == "verdicts only" else 2)
    with h5py.File(tmp_path / "direct.h5", "r") as f:      # the test has something to see
        assert len(set(f["set/traj/verdict"][()].tolist())) >= 2


def test_a_wrong_cut_is_seen(tmp_path, swing, monkeypatch):
    """The piece comparison can fail: the budget rule left out of the client's cut (a budget
    small enough that past twice it whole buffers are spilled, which moves piece ends)."""
    monkeypatch.setattr(trajectories, "_BUDGET_SAMPLES", 1000)
    P = _points()
    _write(tmp_path / "direct.h5", swing, P, None)
    monkeypatch.setattr(trajectories, "_BUDGET_SAMPLES", 1 << 40)
    _write(tmp_path / "kept.h5", swing, P, [0, 20, 40], _kept)
    assert pieces(tmp_path / "direct.h5") != pieces(tmp_path / "kept.h5")
