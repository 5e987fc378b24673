"""The sample codec and the reader: exact on the tolerance grid, and any t within tolerance."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest

from roa_cli.store import codec
from roa_cli.store.trajectories import SampleReader, TrajectorySet


def _pieces(x, r, counts, q, rel=None):
    """encode() of consecutive pieces of ``counts`` rows, and each piece's decoded columns
    by the compiled and the numpy decoder."""
    counts = np.asarray(counts)
    starts = np.cumsum(counts) - counts
    buf, orders, rices, qexp, nbytes = codec.encode(x, r, starts, counts, q, rel)
    assert nbytes.sum() == buf.size
    off = np.cumsum(nbytes) - nbytes
    out = []
    for p in range(counts.size):
        piece = buf[off[p]:off[p] + nbytes[p]]
        qp = np.ldexp(1.0, qexp[p].astype(int))
        a = codec.decode(piece, int(counts[p]), orders[p], rices[p], qp)
        if orders[p, 0] != codec.RAW:
            assert np.all(qp >= q)
            b = codec.decode_numpy(piece, int(counts[p]), orders[p], rices[p], qp)
            assert np.array_equal(a, b)
        out.append(a)
    return buf, orders, rices, out


@pytest.mark.parametrize("c", [0, 1, 2, 3, 6, 7, 500])
def test_decode_gives_the_quantised_values_bit_for_bit(c):
    rng = np.random.default_rng(c)
    t = np.arange(c) * 0.05
    x = np.column_stack((np.sin(1.3 * t), 3 * np.cos(0.7 * t) + rng.normal(0, 1e-6, c)))
    r = np.abs(np.sin(t)) + 0.1
    q = np.array([2.0 ** -27, 2.0 ** -27, 2.0 ** -12])
    counts = [c, 1, c] if c else [1]
    xx, rr = np.concatenate([x, x[:1] if c else [[0.5, 0.25]], x]), np.concatenate(
        [r, r[:1] if c else [0.5], r])
    buf, orders, rices, got = _pieces(xx, rr, counts, q)
    at = 0
    for cnt, v in zip(counts, got):
        ref = np.column_stack((xx[at:at + cnt], np.log(rr[at:at + cnt])))
        assert np.array_equal(v, np.rint(ref / q) * q)
        assert np.all(np.abs(v - ref) <= q / 2)
        at += cnt
    if c == 500:                       # smooth states: a high order; every piece coded
        assert orders[0, 0] >= 4 and np.all(orders >= 0)
        assert buf.size < 0.3 * 24 * sum(counts)


def test_non_finite_or_huge_pieces_are_stored_raw():
    q = np.array([2.0 ** -27, 2.0 ** -20])
    for bad in (np.nan, np.inf, 1e12):
        x = np.array([[1.0], [bad], [3.0]])
        r = np.array([0.5, 0.25, 0.125])
        buf, orders, _, got = _pieces(x, r, [3], q)
        assert np.all(orders == codec.RAW) and buf.size == 3 * 2 * 8
        assert np.array_equal(got[0], np.column_stack((x, r)), equal_nan=True)
    _, orders, _, got = _pieces(np.ones((4, 1)), np.array([1.0, 0.0, 1.0, 1.0]), [4], q)
    assert np.all(orders == codec.RAW) and got[0][1, 1] == 0.0        # log 0: raw


def test_a_jump_costs_a_few_bytes_and_extremes_round_trip():
    """A jump of 1e6 quanta in a smooth column: its differences are exceptions, the piece
    stays well below twice the size without the jump; differences of values near 2^50
    quanta decode exactly."""
    t = np.arange(1000) * 0.05
    x = np.sin(t)[:, None].copy()
    x[500:] += 1e6 * 2.0 ** -27
    r = np.ones(1000)
    q = np.array([2.0 ** -27, 2.0 ** -12])
    buf, orders, rices, got = _pieces(x, r, [1000], q)
    smooth, _, srice, _ = _pieces(np.sin(t)[:, None], r, [1000], q)
    assert orders[0, 0] >= 0 and smooth.size < buf.size < 1.5 * smooth.size
    assert np.array_equal(got[0][:, 0], np.rint(x[:, 0] / q[0]) * q[0])
    big = np.where(np.arange(64) % 2, 1, -1)[:, None] * (2.0 ** 49.9) * q[0]
    _, orders, _, got = _pieces(big, np.ones(64), [64], q)
    assert np.array_equal(got[0][:, 0], np.rint(big[:, 0] / q[0]) * q[0])


def test_the_quantum_follows_the_relative_tolerance_of_the_smallest_value():
    """rel_j min |x_j| over a piece sets its quantum where that exceeds q_j: every decoded
    value within rel |x| / 2 of the true one, fewer bytes for large values."""
    t = np.arange(2000) * 0.05
    x = np.column_stack((100 + 40 * np.sin(t), np.sin(t)))      # far from 0, and crossing it
    r = np.abs(x[:, 0])
    q = np.array([2.0 ** -27, 2.0 ** -27, 2.0 ** -12])
    rel = np.array([1e-6, 1e-6, 0.0])
    fine, _, _, _ = _pieces(x, r, [2000], q)
    buf, _, _, got = _pieces(x, r, [2000], q, rel)
    err = np.abs(got[0][:, :2] - x)
    assert np.all(err[:, 0] <= 1e-6 * 60 / 2) and np.all(err[:, 1] <= q[1] / 2)
    assert err[:, 0].max() > q[0]                       # the coarser quantum is used
    assert buf.size < 0.75 * fine.size


def test_the_plain_python_encoder_writes_the_compiled_bytes():
    """Without numba the same function runs as plain Python: the same bytes."""
    rng = np.random.default_rng(3)
    t = np.arange(300) * 0.05
    x = np.column_stack((np.sin(t) + rng.normal(0, 1e-7, 300), np.exp(-t)))
    r = np.abs(np.cos(t)) + 0.2
    x[250, 1] = np.nan                                  # the last piece is raw
    q = np.array([2.0 ** -26, 2.0 ** -26, 2.0 ** -12])
    starts, counts = np.array([0, 7, 8, 200]), np.array([7, 1, 192, 100])
    rel = np.array([1e-6, 1e-6, 0.0])
    buf, orders, rices, qexp, nbytes = codec.encode(x, r, starts, counts, q, rel)
    out = np.empty(codec.max_bytes(counts, 3), dtype=np.uint8)
    o2, k2, e2, n2 = (np.empty_like(a) for a in (orders, rices, qexp, nbytes))
    used = codec._encode_loop(x, r, starts, counts, q, rel, out, o2, k2, e2, n2,
                              np.empty((3, 192), dtype=np.int64),
                              np.empty((3, 192), dtype=np.uint64))
    assert np.array_equal(out[:used], buf) and np.array_equal(o2, orders)
    assert np.array_equal(k2, rices) and np.array_equal(n2, nbytes)
    assert np.array_equal(e2, qexp) and qexp[0, 1] > np.log2(q[1])     # exp(-t) near 1
    assert orders[3, 0] == codec.RAW and orders[2, 0] >= 0


@pytest.mark.parametrize("noise", [0.0, 1e-9, 1e-6, 1e-3, 1e2])
def test_every_rice_parameter_and_escape_round_trips(noise):
    """Noise from none to 2^37 quanta (Rice parameters 0 .. 37, the low bits more than 32
    at a time), jumps (escaped values) and piece lengths around the 64-bit words of the
    bit streams: both decoders give the quantised values exactly."""
    rng = np.random.default_rng(int(noise * 1e9) % 1000)
    counts = [1, 2, 63, 64, 65, 127, 129, 600, 1031]
    N = sum(counts)
    t = np.arange(N) * 0.05
    x = np.column_stack((np.sin(t), np.cos(0.3 * t))) + rng.normal(0, noise, (N, 2))
    x[[70, 300, 900], 0] += [3.0, -40.0, 1e4]                 # jumps: escapes
    r = np.exp(np.sin(t)) + rng.uniform(0, noise, N)
    q = np.array([2.0 ** -27, 2.0 ** -27, 2.0 ** -12])
    buf, orders, rices, got = _pieces(x, r, counts, q)
    at = 0
    for cnt, v, o in zip(counts, got, orders):
        ref = np.column_stack((x[at:at + cnt], np.log(r[at:at + cnt])))
        if o[0] != codec.RAW:
            assert np.array_equal(v, np.rint(ref / q) * q)
        at += cnt
    if noise == 1e2:
        assert rices.max() > 32


def test_a_short_buffer_is_an_error_not_garbage():
    t = np.arange(200) * 0.05
    q = np.array([2.0 ** -27, 2.0 ** -12])
    buf, orders, rices, _ = _pieces(np.sin(t)[:, None], np.ones(200) + t, [200], q)
    assert orders[0, 0] >= 0
    with pytest.raises(ValueError):
        codec.decode(buf[:buf.size // 2], 200, orders[0], rices[0], q)


@pytest.mark.parametrize("p, coarse", [((0.3, -0.4), False), ((1.5, 1.5), True)])
def test_a_stored_trajectory_at_any_t_is_within_the_solver_tolerance(tmp_path, p, coarse):
    """The swing equation (ex:swingEq) over three delays (breakpoints t = 0, tau, 2 tau):
    the stored trajectory (output_step 0.05, encoded) evaluated on a 0.001 grid against the
    engine's own samples on that grid: |error| <= atol + rtol |x| everywhere. A trajectory
    that slips poles (x1 far from 0: pieces with a quantum set by rtol |x1|): its decoded
    samples within the tolerance of the engine's (between samples the degree-5
    interpolation of so fast a motion at output_step 0.05 is not: 3.7 times the tolerance
    near t = tau, with or without quantisation)."""
    from roa_cli.dde.solve import SolveOptions, integrate
    from roa_cli.families import make_family
    from roa_cli.norms import make_norm
    from roa_cli.study.load import load_study
    from roa_cli.system import compile_system

    st = load_study("studies/swing.yaml")
    system = compile_system(st.system)
    norm = make_norm(st.norm, st.system.states, system.tau_max)
    fam = make_family(next(f for f in st.families if f.name == "cos"), system)
    table = fam.table(np.array([p]))
    base = SolveOptions.from_spec(st.solver, t_end=60.0, converged_below=1e-9)
    base = dataclasses.replace(base, escaped_above=1e9, diverged_above=(1e9,) * system.n)
    with h5py.File(tmp_path / "t.h5", "w") as f:
        ts = TrajectorySet.for_system(f.create_group("set"), system, base, fam.params)
        ts.expect([0], [p], [1.0], [0], [0], [0], [0.5])
        integrate(system, table, base, norm, sink=ts, ids=np.array([0]), backend="numpy")
        ts.flush()
        rd = SampleReader(f["set"])
        t_store, x_store, _ = rd.samples(0)
        fine_opts = dataclasses.replace(base, output_step=0.001)
        fine = integrate(system, table, fine_opts, norm, backend="numpy")[0]
        tf = fine.t[fine.t <= t_store[-1]]
        xf = fine.x[:tf.size]
        got = rd.at(0, tf)
        assert np.any(rd.qexp[:, :-1] > np.log2(rd.quanta[:-1])) == coarse
    own = integrate(system, table, base, norm, backend="numpy")[0]
    assert own.t.size == t_store.size
    err = np.abs(x_store - own.x) / (base.atol + base.rtol * np.abs(own.x))
    assert np.max(err) <= 0.76                      # the codec: at most 0.75 atol or rtol |x| / 2
    if coarse:
        return
    tol = base.atol + base.rtol * np.abs(xf)
    ratio = np.max(np.abs(got - xf) / tol)
    print("max error / tolerance", ratio)
    assert ratio < 1.0
    assert 0.0 in rd.breaks and 20.0 in rd.breaks and 40.0 in rd.breaks


def test_the_plain_h5py_recipe_of_the_layout_doc_reads_what_the_reader_reads(tmp_path):
    """docs/hdf5-layout.md's code (plain h5py and numpy) against SampleReader, on pieces of
    every kind: coded pieces of several orders and Rice parameters, a raw piece."""
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "hdf5-layout.md").read_text()
    code = re.search(r"```python\n(.*?)```", doc.split("### Samples")[1], re.S).group(1)
    ns: dict = {}
    exec(compile(code, "docs/hdf5-layout.md", "exec"), ns)      # our own documentation
    t = np.arange(300) * 0.05
    rows = [5 * np.sin(3 * t) + 6, np.exp(0.2 * t), np.full(300, 1e-3), np.where(t > 7, np.nan, t)]
    with h5py.File(tmp_path / "t.h5", "w") as f:
        ts = TrajectorySet(f.create_group("set"), n=1, m=1, output_step=0.05)
        ids = np.arange(len(rows))
        ts.expect(ids, [[0.0]] * 4, [1.0] * 4, [0] * 4, [0] * 4, [0] * 4, [1.0] * 4)
        x = np.stack(rows)[:, :, None]
        ts.chunk(ids, 0, np.full(4, 300), x, np.abs(np.stack(rows)))
        ts.verdicts(ids, ["escaped"] * 4, np.zeros(4), ["r"] * 4, np.zeros(4), np.zeros(4))
        ts.flush()
        g = f["set"]
        rd = SampleReader(g)
        orders = g["pieces/order"][...]
        assert np.any(orders == codec.RAW) and len(set(orders.ravel())) > 2
        assert len(set(g["pieces/rice"][...].ravel())) > 2
        for j in range(g["pieces/traj"].shape[0]):
            np.testing.assert_array_equal(ns["piece"](g, j), rd.columns(j))
