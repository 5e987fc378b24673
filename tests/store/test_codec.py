"""The sample codec and the reader: exact on the tolerance grid, and any t within tolerance."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest

from roa_cli.store import codec
from roa_cli.store.trajectories import SampleReader, TrajectorySet


@pytest.mark.parametrize("c", [0, 1, 2, 3, 6, 7, 500])
def test_decode_gives_the_quantised_values_bit_for_bit(c):
    rng = np.random.default_rng(c)
    t = np.arange(c) * 0.05
    v = np.column_stack((np.sin(1.3 * t), 3 * np.cos(0.7 * t) + rng.normal(0, 1e-6, c),
                         np.abs(np.sin(t))))
    q = np.array([2.0 ** -27, 2.0 ** -27, 2.0 ** -20])
    d, head, res = codec.encode(v, q)
    main, exc = codec.split(res, d)
    assert main.dtype in (np.uint8, np.uint16) and exc.size < max(1, res.size) // 10 + 4
    back = codec.decode(d, head, codec.join(main, exc), q)
    assert np.array_equal(back, np.rint(v / q) * q)
    assert np.all(np.abs(back - v) <= q / 2)
    assert res.shape[0] == c - max(d, 0)


def test_non_finite_or_huge_pieces_are_stored_raw():
    q = np.array([2.0 ** -27, 2.0 ** -20])
    for bad in (np.nan, np.inf, 1e12):
        v = np.array([[1.0, 0.5], [bad, 0.25], [3.0, 0.125]])
        d, head, res = codec.encode(v, q)
        assert d == codec.RAW
        assert np.array_equal(codec.decode(d, head, res, q), v, equal_nan=True)


def test_escaped_values_come_back_in_order():
    res = np.array([[1, 70000], [65535, 3], [2 ** 40, 65534]], dtype=np.uint64)
    main, exc = codec.split(res, 2)
    assert main.dtype == np.uint16 and list(exc) == [70000, 65535, 2 ** 40]
    assert np.array_equal(codec.join(main, exc), res)
    small = np.array([[1, 254]], dtype=np.uint64)
    main, exc = codec.split(small, 1)
    assert main.dtype == np.uint8 and exc.size == 0


def test_zigzag_round_trip_of_extremes():
    D = np.array([0, -1, 1, -2, 2, 2 ** 62, -(2 ** 62)], dtype=np.int64)
    u = codec._zigzag(D)
    assert list(u[:5]) == [0, 1, 2, 3, 4]
    assert np.array_equal(codec._unzigzag(u), D)


def test_a_stored_trajectory_at_any_t_is_within_the_solver_tolerance(tmp_path):
    """The swing equation (ex:swingEq) over three delays (breakpoints t = 0, tau, 2 tau):
    the stored trajectory (output_step 0.05, encoded) evaluated on a 0.001 grid against the
    engine's own samples on that grid: |error| <= atol + rtol |x| everywhere."""
    from roa_cli.dde.solve import SolveOptions, integrate
    from roa_cli.families import make_family
    from roa_cli.norms import make_norm
    from roa_cli.study.load import load_study
    from roa_cli.system import compile_system

    st = load_study("studies/swing.yaml")
    system = compile_system(st.system)
    norm = make_norm(st.norm, st.system.states, system.tau_max)
    fam = make_family(next(f for f in st.families if f.name == "cos"), system)
    table = fam.table(np.array([[0.3, -0.4]]))
    base = SolveOptions.from_spec(st.solver, t_end=60.0, converged_below=1e-9)
    with h5py.File(tmp_path / "t.h5", "w") as f:
        ts = TrajectorySet.for_system(f.create_group("set"), system, base, fam.params)
        ts.expect([0], [[0.3, -0.4]], [1.0], [0], [0], [0], [0.5])
        integrate(system, table, base, norm, sink=ts, ids=np.array([0]), backend="numpy")
        ts.flush()
        rd = SampleReader(f["set"])
        t_store, x_store, _ = rd.samples(0)
        fine_opts = dataclasses.replace(base, output_step=0.001)
        fine = integrate(system, table, fine_opts, norm, backend="numpy")[0]
        tf = fine.t[fine.t <= t_store[-1]]
        xf = fine.x[:tf.size]
        got = rd.at(0, tf)
    tol = base.atol + base.rtol * np.abs(xf)
    ratio = np.max(np.abs(got - xf) / tol)
    print("max error / tolerance", ratio)
    assert ratio < 1.0
    assert 0.0 in rd.breaks and 20.0 in rd.breaks and 40.0 in rd.breaks


def test_the_plain_h5py_recipe_of_the_layout_doc_reads_what_the_reader_reads(tmp_path):
    """docs/hdf5-layout.md's code (plain h5py and numpy) against SampleReader, on pieces of
    every kind: uint8 and uint16 residuals, escaped values, a raw piece."""
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "hdf5-layout.md").read_text()
    code = re.search(r"```python\n(.*?)```", doc.split("### Samples")[1], re.S).group(1)
    ns: dict = {}
    exec(compile(code, "docs/hdf5-layout.md", "exec"), ns)      # our own documentation
    t = np.arange(300) * 0.05
    rows = [np.sin(t), np.exp(0.2 * t), np.full(300, 1e-3), np.where(t > 7, np.nan, t)]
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
        assert set(g["pieces/order"][...]) & {-1} and g["pieces/xcount"][...].sum() > 0
        for j in range(g["pieces/traj"].shape[0]):
            np.testing.assert_array_equal(ns["piece"](g, j), rd.columns(j))


@pytest.mark.parametrize("c", [1, 2, 5, 6, 7, 300])
def test_the_compiled_encoder_gives_the_numpy_encoders_integers(c):
    rng = np.random.default_rng(c)
    t = np.arange(c) * 0.05
    v = np.column_stack((np.sin(t) + rng.normal(0, 1e-7, c), np.exp(-t), np.cos(3 * t)))
    q = np.array([2.0 ** -26, 2.0 ** -26, 2.0 ** -12])
    a = codec.encode(v, q)
    b = codec._encode_numpy(v, q)
    assert a[0] == b[0] and np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
    v[c // 2, 1] = np.nan
    assert codec.encode(v, q)[0] == codec._encode_numpy(v, q)[0] == codec.RAW


def test_encode_samples_and_split_agree_with_their_numpy_forms():
    t = np.arange(400) * 0.05
    x = np.column_stack((np.sin(t), 2 * np.cos(t)))
    r = np.abs(np.sin(t)) + 0.5
    r[200] = 5.0                                   # a kink: escaped values
    q = np.array([2.0 ** -26, 2.0 ** -26, 2.0 ** -12])
    d, head, res = codec.encode_samples(x, r, q)
    d2, head2, res2 = codec._encode_numpy(np.column_stack((x, np.log(r))), q)
    assert d == d2 and np.array_equal(head, head2) and np.array_equal(res, res2)
    main, exc = codec.split(res, d)
    assert exc.size and np.array_equal(codec.join(main, exc), res)
    assert codec.encode_samples(x, np.zeros_like(r), q)[0] == codec.RAW     # log 0
