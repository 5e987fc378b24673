"""The lock-step tile kernel (roa_cli.dde.lockstep) against the fixed-step row kernel.

Every lane runs the row stepper's arithmetic into a ring of records of its own, so results
must be the row kernel's bit for bit: samples, verdicts, reasons, step counts; the row kernel
is itself tested against the numpy reference and exact solutions (test_kernel.py).
"""

import numpy as np
import pytest

pytest.importorskip("numba")

from roa_cli.dde import lockstep, solve  # noqa: E402
from roa_cli.dde.initial import constant_table  # noqa: E402
from roa_cli.dde.kernel import NumbaAdvance  # noqa: E402
from roa_cli.dde.lockstep import (LockstepAdvance, TileHistory, lockstep_usable,  # noqa: E402
                                  ring_records)
from roa_cli.dde.solve import SolveOptions, integrate  # noqa: E402
from roa_cli.dde.tableau import TABLEAUS  # noqa: E402
from roa_cli.families import make_family  # noqa: E402
from roa_cli.norms import make_norm  # noqa: E402
from roa_cli.study.load import load_study  # noqa: E402
from roa_cli.system import compile_system  # noqa: E402


def _study(name):
    study = load_study(f"studies/{name}.yaml")
    system = compile_system(study.system)
    return study, system, make_norm(study.norm, system.states, system.tau_max)


@pytest.fixture(scope="module")
def swing():
    return _study("swing")


def _both(monkeypatch, system, table, options, norm):
    """(row kernel, lock-step kernel) trajectories of the same batch."""
    seen = {}
    original = solve.select_advance

    def rows_only(backend, system_, table_, tab, bps=None):
        return NumbaAdvance(system_, table_, tab)

    def spy(backend, system_, table_, tab, bps=None):
        adv = original(backend, system_, table_, tab, bps)
        seen["advance"] = adv
        return adv

    monkeypatch.setattr(solve, "select_advance", rows_only)
    by_rows = integrate(system, table, options, norm, backend="numba")
    monkeypatch.setattr(solve, "select_advance", spy)
    by_tiles = integrate(system, table, options, norm, backend="numba")
    assert isinstance(seen["advance"], LockstepAdvance)
    return by_rows, by_tiles, seen["advance"]


def _assert_identical(a_list, b_list):
    assert len(a_list) == len(b_list)
    for a, b in zip(a_list, b_list):
        assert (a.id, a.verdict, a.reason) == (b.id, b.verdict, b.reason)
        assert a.t_decided == b.t_decided and a.steps == b.steps
        assert np.array_equal(a.x, b.x, equal_nan=True)
        assert np.array_equal(a.r, b.r, equal_nan=True)


def _grid(side, lo, hi):
    g = np.linspace(lo, hi, side)
    p1, p2 = np.meshgrid(g, g, indexing="ij")
    return np.stack([p1.ravel(), p2.ravel()], axis=1)


RK4 = dict(method="rk4", h_fixed=0.05, converged_below=1e-3, escaped_above=1.0,
           output_step=0.05, chunk_time=5.0)


def test_constant_family_identical_to_row_kernel(swing, monkeypatch):
    # 81 rows: two full tiles and a partial one; diverging, converging and undecided rows,
    # so lanes are decided inside a tile and tiles get repacked
    _, system, norm = swing
    opt = SolveOptions(t_end=120.0, diverged_above=(30.0,), **RK4)
    table = constant_table(_grid(9, -1.3, 1.3), system.tau_max)
    rows, tiles, adv = _both(monkeypatch, system, table, opt, norm)
    _assert_identical(rows, tiles)
    verdicts = {t.verdict for t in tiles}
    assert {"diverged", "undecided"} <= verdicts
    assert adv.calls > 0


def test_jump_and_cos_families_identical(swing, monkeypatch):
    study, system, norm = swing
    opt = SolveOptions(t_end=60.0, diverged_above=(30.0,), **RK4)
    for name in ("jump", "cos"):
        spec = next(f for f in study.families if f.name == name)
        fam = make_family(spec, system)
        table = fam.table(_grid(6, -1.2, 1.2))
        rows, tiles, _ = _both(monkeypatch, system, table, opt, norm)
        _assert_identical(rows, tiles)


def test_step_limit_and_blow_up_reasons_identical(monkeypatch):
    # the scalar example at tau = 5: finite-time blow-ups, and a step limit for the rest
    _, system, norm = _study("scalar_tau5")
    x0 = np.linspace(-2.0, 2.0, 70)[:, None]
    opt = SolveOptions(method="rk4", h_fixed=0.01, t_end=30.0, converged_below=1e-4,
                       diverged_above=(1e3,), escaped_above=10.0, output_step=0.05,
                       chunk_time=2.0, max_steps=1500)
    rows, tiles, _ = _both(monkeypatch, system, constant_table(x0, system.tau_max), opt,
                           norm)
    _assert_identical(rows, tiles)
    reasons = " ".join(t.reason for t in tiles)
    assert "step limit 1500" in reasons and "diverged_above" in reasons


def test_batch_invariance(swing):
    _, system, norm = swing
    opt = SolveOptions(t_end=80.0, diverged_above=(30.0,), **RK4)
    x0 = _grid(8, -1.2, 1.2)
    full = integrate(system, constant_table(x0, system.tau_max), opt, norm, backend="numba")
    pick = np.array([3, 40, 63])
    alone = integrate(system, constant_table(x0[pick], system.tau_max), opt, norm,
                      backend="numba")
    for i, tr in zip(pick, alone):
        assert np.array_equal(full[i].x, tr.x, equal_nan=True)
        assert (full[i].verdict, full[i].reason) == (tr.verdict, tr.reason)


def test_usable_only_for_fixed_steps_with_shared_breakpoints():
    shared = np.array([[1.0, 2.0, np.inf]] * 3)
    own = shared.copy()
    own[1, 0] = 1.5
    assert lockstep_usable(TABLEAUS["rk4"], shared)
    assert lockstep_usable(TABLEAUS["rk4"], shared[:1])
    assert not lockstep_usable(TABLEAUS["rk4"], own)
    assert not lockstep_usable(TABLEAUS["rk45"], shared)


def test_select_advance(swing):
    _, system, _ = swing
    table = constant_table(np.zeros((2, 2)), system.tau_max)
    bps = np.array([[20.0, 40.0]])
    assert isinstance(solve.select_advance(None, system, table, TABLEAUS["rk4"], bps),
                      LockstepAdvance)
    row = solve.select_advance(None, system, table, TABLEAUS["rk45"], bps)
    assert type(row) is NumbaAdvance
    own = np.array([[20.0, 40.0], [15.0, 40.0]])
    assert type(solve.select_advance(None, system, table, TABLEAUS["rk4"], own)) \
        is NumbaAdvance


def test_ring_covers_the_delay_window():
    M = ring_records(20.0, 0.05, np.array([[20.0, 40.0, 60.0]]), 20.0)
    assert M & (M - 1) == 0 and M >= 20.0 / 0.05 + 4
    # many breakpoints inside one window need one record each
    many = np.arange(0.01, 20.0, 0.1)[None, :]
    assert ring_records(20.0, 0.05, many, 20.0) >= 400 + many.size
    # every row's copy of the same breakpoints counts once (the driver passes all rows')
    assert M == 512
    assert ring_records(20.0, 0.05, np.tile([[20.0, 40.0, 60.0]], (4096, 1)), 20.0) == M
    assert ring_records(20.0, 0.05, np.tile(many, (64, 1)), 20.0) \
        == ring_records(20.0, 0.05, many, 20.0)


def test_keep_and_repack_move_every_live_lane():
    hist = TileHistory(rows=150, n=2, degree=3, stored=1, lanes=64, records=8)
    assert hist.tiles == 3
    # lane l of tile t holds the number 1000 (64 t + l) + j in record j, coefficient 0
    rec = hist.rec.reshape(hist.tiles, hist.M, hist.Q, hist.L)
    rec[...] = 0.0
    for t in range(hist.tiles):
        for j in range(hist.M):
            rec[t, j, 0, :] = 1000.0 * (64 * t + np.arange(64)) + j
    hist.rt0[:] = np.arange(8.0)
    hist.rcount[:] = 5
    before = {pos: rec[pos // 64, :, 0, pos % 64].copy() for pos in range(150)}
    keep = np.array([1, 2, 5, 70, 71, 149])       # fewer than half the lanes: repack
    hist.keep(keep)
    assert hist.repacks == 1 and hist.tiles == 1
    rec = hist.rec.reshape(hist.tiles, hist.M, hist.Q, hist.L)
    for new, old in enumerate(keep):
        t, l = np.argwhere(hist.lane_row == new)[0]
        np.testing.assert_array_equal(rec[t, :, 0, l], before[old])
    assert np.count_nonzero(hist.lane_row >= 0) == keep.size
    assert np.array_equal(hist.rt0[0], np.arange(8.0)) and hist.rcount[0] == 5
    # a keep that leaves more than half occupied only renumbers
    hist.keep(np.arange(5))
    assert hist.repacks == 1 and sorted(hist.lane_row[hist.lane_row >= 0]) == list(range(5))


def test_spare_buffers_are_reused_not_shared():
    lockstep._SPARE.clear()
    a = TileHistory(rows=64, n=1, degree=3, stored=1, lanes=64, records=16)
    b = TileHistory(rows=64, n=1, degree=3, stored=1, lanes=64, records=16)
    assert not np.shares_memory(a.rec, b.rec)
    flat = a.rec
    del a
    assert len(lockstep._SPARE) == 1
    c = TileHistory(rows=64, n=1, degree=3, stored=1, lanes=64, records=16)
    assert np.shares_memory(c.rec, flat) and not lockstep._SPARE
    more = [TileHistory(rows=64, n=1, degree=3, stored=1, lanes=64, records=16)
            for _ in range(lockstep.SPARE_MAX + 2)]
    del b, c, more
    assert len(lockstep._SPARE) == lockstep.SPARE_MAX     # memory held is bounded


def _vm_flags(addr: int):
    """The VmFlags of the mapping of this process that holds ``addr`` (Linux), or None."""
    try:
        lines = open("/proc/self/smaps").read().splitlines()
    except OSError:
        return None
    inside = False
    for line in lines:
        head = line.split()[0]
        if "-" in head and all(c in "0123456789abcdef-" for c in head):
            lo, hi = (int(x, 16) for x in head.split("-"))
            inside = lo <= addr < hi
        elif inside and line.startswith("VmFlags:"):
            return line.split()[1:]
    return None


def test_fresh_rings_avoid_transparent_huge_pages(monkeypatch):
    """A fresh ring of 4 MB or more is its own mapping advised MADV_NOHUGEPAGE (first touches
    inside the kernel must not wait for huge-page compaction); smaller ones and platforms
    without the advice are plain arrays; either way a writable float64 buffer."""
    import mmap

    big = lockstep._fresh_buffer(1 << 20)            # 8 MB
    small = lockstep._fresh_buffer(1000)
    for a in (big, small):
        assert a.dtype == np.float64 and a.flags.writeable and a.flags.c_contiguous
        a[:] = 2.5
        assert a.sum() == 2.5 * a.size
    assert big.size == 1 << 20 and small.size == 1000
    if hasattr(mmap, "MADV_NOHUGEPAGE"):
        if isinstance(big.base, memoryview):
            flags = _vm_flags(big.ctypes.data)
            if flags is not None:
                assert "nh" in flags, flags
        else:       # the fallback: only where this kernel refuses the advice
            region = mmap.mmap(-1, 1 << 23, flags=mmap.MAP_PRIVATE)
            with pytest.raises(OSError):
                region.madvise(mmap.MADV_NOHUGEPAGE)
    assert small.base is None
    monkeypatch.delattr(mmap, "MADV_NOHUGEPAGE", raising=False)
    plain = lockstep._fresh_buffer(1 << 20)
    assert plain.base is None and plain.size == 1 << 20
