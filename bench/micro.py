"""Micro-benchmarks quoted in docstrings and notes (not part of ``make test``).

    python bench/micro.py idle-kernel     # one kernel call with every row already done
    python bench/micro.py profile-eval    # collocation Profile values at 1e5 points
    python bench/micro.py sup-push        # the fused sup-norm push, ns per sample
    python bench/micro.py sin             # libm's sin against vmath's, ns per call
    python bench/micro.py rhs-tile        # the swing rhs on 64 lanes through a pointer
    python bench/micro.py first-touch     # page faults of a fresh 64 MB array
    python bench/micro.py h5-gil          # does h5py release the GIL while it writes?
    python bench/micro.py hypot           # roa_cli.expr.hypot's loop against libm's hypot
    python bench/micro.py window-max      # the compiled window max, with and without NaN
    python bench/micro.py scan-helpers    # W2-sized calls of the per-chunk helpers, alone
    python bench/micro.py kernel-calls    # rk4 throughput workload: ns per step, call by call

Each prints the fastest of 5 repetitions. On a shared machine compare numbers from one
sitting only (alternate the versions being compared).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def best_of(fn, repeat: int = 5, number: int = 1) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def idle_kernel() -> None:
    """W1's swing system, 16 rows to t = 10, then the last kernel call repeated: all rows are
    past t_chunk, so the call is only argument unboxing and the parallel region."""
    import w1
    from roa_cli.dde import kernel

    calls = []
    prepared = []
    orig = kernel.prepare_kernel

    def prepare(spec, args):
        f = orig(spec, args)
        prepared.append(f)

        def call(*a):
            calls.append(a)
            return f(*a)
        return call

    kernel.prepare_kernel = prepare
    g = np.linspace(-0.5, 0.5, 4)
    p1, p2 = np.meshgrid(g, g, indexing="ij")
    x0 = np.stack([p1.ravel(), p2.ravel()], axis=1)
    w1.roa_run("numba", "rk45", 1, x0=x0, t_end=10.0, norm=w1.NoVerdicts())
    f, a = prepared[-1], calls[-1]
    print(f"idle kernel call {best_of(lambda: f(*a), number=2000) * 1e6:.1f} us")


def profile_eval() -> None:
    """A periodic-orbit profile (40 intervals, degree 4, 2 states) at 9000 points, as one
    orbit-norm evaluation of W5 asks: random phases, and 18 runs of 500 consecutive ones (the
    windows of orbits.sampled_min_state_norm); the compiled pass against the numpy form."""
    from roa_cli.bifurcation import collocation as co

    mesh = co.Mesh.uniform(40, 4)
    rng = np.random.default_rng(0)
    p = co.Profile(mesh, rng.normal(size=(mesh.size, 2)))
    runs = (np.arange(18)[:, None] * 0.37 + np.arange(500)[None, :] / 2048 - 2.7).ravel()
    for label, s in (("random", rng.uniform(0.0, 1.0, 9000)), ("in runs", runs)):
        for form, f in (("compiled", lambda: p(s)),
                        ("numpy", lambda: p._evaluate_numpy(s, False))):
            f()
            print(f"Profile at 9000 points, {label}, {form}: {best_of(f, number=20) * 1e3:.2f} ms")


def sup_push() -> None:
    from roa_cli.dde.initial import constant_table
    from roa_cli.norms import QuotientNorm

    rng = np.random.default_rng(1)
    B, dt, tau = 2000, 0.05, 20.0
    norm = QuotientNorm(("a", "b"), tau, (1,), (0,), 2.0)
    state = norm.sliding_state(norm.initial_window(constant_table(rng.normal(size=(B, 2)), tau),
                                                   dt))
    samples = rng.normal(size=(B, 100, 2))
    state.push(samples)
    seconds = best_of(lambda: state.push(samples), number=40)
    print(f"sup push {seconds / (B * 100) * 1e9:.1f} ns per sample")


def sin() -> None:
    """libm's sin (math.sin) against roa_cli.expr.vmath's sin_poly in a loop LLVM can
    vectorise, compiled as the generated kernels are (codegen.FASTMATH) and without
    contraction; ns per call over 10^4 arguments in [-4, 4]."""
    import math

    import numba

    from roa_cli.expr import codegen, vmath

    def loop_of(f, fastmath):
        @numba.njit(fastmath=fastmath)
        def loop(x, out):
            for i in range(x.size):
                out[i] = f(x[i])
        return loop

    @numba.njit(inline="always")
    def libm(v):
        return math.sin(v)

    x = np.random.default_rng(0).uniform(-4, 4, 10_000)
    out = np.empty_like(x)
    for label, f, fm in (("math.sin", libm, False), ("vmath.sin_poly", vmath.sin_poly, False),
                         ("vmath.sin_poly, contract", vmath.sin_poly, codegen.FASTMATH)):
        loop = loop_of(f, fm)
        loop(x, out)
        seconds = best_of(lambda: loop(x, out), number=50)
        print(f"{label}: {seconds / x.size * 1e9:.2f} ns per call")


def rhs_tile() -> None:
    """The swing system's generated rhs_tile (64 lanes, one flat work array) called through a
    function pointer, as the lock-step kernel calls it: ns per lane."""
    import numba
    from numba import types

    from roa_cli.dde.numba_compat import function_pointer
    from roa_cli.expr import codegen
    from roa_cli.study.load import load_study
    from roa_cli.system import compile_system

    system = compile_system(load_study(str(HERE.parent / "studies" / "swing.yaml")).system)
    sig = types.void(types.float64[::1])
    ptr = function_pointer(system.numba_rhs_tile(), sig)

    layout = codegen.tile_layout(2, 1)
    out = layout["out"]

    @numba.njit(types.float64(types.FunctionType(sig), types.float64[::1], types.int64))
    def calls(f, w, count):
        acc = 0.0
        for i in range(count):
            w[0] = i * 1e-9
            f(w)
            acc += w[out]
        return acc

    w = np.random.default_rng(0).uniform(-0.5, 0.5, layout["size"])
    calls(ptr, w, 10)
    count = 100_000
    seconds = best_of(lambda: calls(ptr, w, count))
    print(f"rhs_tile: {seconds / count * 1e9:.0f} ns per call, "
          f"{seconds / count / codegen.TILE * 1e9:.2f} ns per lane")


def first_touch() -> None:
    """Writing one value per page of a fresh 64 MB array (the lock-step records of a
    4096-row batch), three times: the first is memory the process never had, the later ones
    reuse what the first freed."""
    for i in range(3):
        t0 = time.perf_counter()
        a = np.empty(8 * 1024 * 1024)
        a[::512] = 1.0
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        a[::512] = 2.0
        again = time.perf_counter() - t0
        print(f"64 MB, allocation {i + 1}: first touch {first * 1e3:.1f} ms, "
              f"second {again * 1e3:.2f} ms")
        del a


def h5_gil() -> None:
    """A 512 MB write to an uncompressed chunked dataset (as the sample pool) in another
    thread, three times, while this thread counts loop iterations: iterations per second
    during the write against during a thread that sleeps as long. Near 100 %: h5py releases
    the GIL while it copies (roa_cli.store.writer relies on it)."""
    import tempfile
    import threading

    import h5py

    data = np.random.default_rng(0).random((1 << 25, 2))
    with tempfile.TemporaryDirectory() as tmp:
        with h5py.File(Path(tmp) / "gil.h5", "w") as f:
            ds = f.create_dataset("x", shape=data.shape, dtype="f8", chunks=(1 << 14, 2))
            ds[...] = data                             # allocated; later writes overwrite

            def count(target) -> float:
                th = threading.Thread(target=target)
                c, t0 = 0, time.perf_counter()
                th.start()
                while th.is_alive():
                    c += 1
                return c / (time.perf_counter() - t0), time.perf_counter() - t0

            for i in range(3):
                during, seconds = count(lambda: ds.__setitem__(Ellipsis, data))
                idle, _ = count(lambda: time.sleep(seconds))
                print(f"write {i + 1}: {seconds:.2f} s; this thread ran at "
                      f"{100 * during / idle:.0f} % of its speed beside a sleeping thread")


def hypot() -> None:
    """roa_cli.expr.hypot.hypot_into on 2e6 pairs, the fast loop against libm's hypot for every
    value (fast=False), and np.hypot: ns per value."""
    from roa_cli.expr.hypot import fast_hypot_matches_numpy, hypot_into
    from roa_cli.jit import jitted

    fn = jitted(hypot_into)
    rng = np.random.default_rng(0)
    N = 2_000_000
    x, y, out = rng.normal(size=N), rng.normal(size=N), np.empty(N)
    print(f"check passed here: {fast_hypot_matches_numpy()}")
    for fast in (True, False):
        seconds = best_of(lambda: fn(x, y, out, N, fast))
        print(f"hypot_into fast={fast}: {seconds / N * 1e9:.1f} ns per value")
    print(f"np.hypot: {best_of(lambda: np.hypot(x, y)) / N * 1e9:.1f} ns per value")


def window_max() -> None:
    """_TrailingWindow.push (compiled) of 72 rows x 400 values, window 401, one thread's work
    (run with NUMBA_NUM_THREADS=1 for the figure of bench/profile-log.md): NaN-free rows (the
    compare-and-select path) and rows with one NaN in every window (the NaN rules)."""
    from roa_cli.norms import sliding

    rng = np.random.default_rng(0)
    B, m, w = 72, 400, 401
    for label, nan in (("no NaN", False), ("a NaN per row", True)):
        vals = np.abs(rng.normal(size=(B, m)))
        if nan:
            vals[:, 7] = np.nan
        win = sliding._TrailingWindow(B, w, "max")
        win.push(vals)
        seconds = best_of(lambda: win.push(vals), number=50)
        print(f"window max, {label}: {seconds / (B * m) * 1e9:.1f} ns per value")


def scan_helpers() -> None:
    """The per-chunk helpers of `roa scan` at W2's sizes (27 rows, chunks of 400 samples),
    each alone and warm, best of 200 calls: the r(t) push (bench/scan_shares.py measures them
    inside a run, where caches are cold), the chunk's verdicts, and a bare call of the
    verdicts' compiled loop (14 arguments): numba's dispatch."""
    from roa_cli.dde import solve
    from roa_cli.norms import QuotientNorm
    from roa_cli.dde.initial import constant_table
    from roa_cli.jit import jitted

    rng = np.random.default_rng(1)
    R, m, dt, tau = 27, 400, 0.05, 20.0
    norm = QuotientNorm(("a", "b"), tau, (1,), (0,), 2.0)
    state = norm.sliding_state(norm.initial_window(constant_table(rng.normal(size=(R, 2)), tau),
                                                   dt))
    buf = rng.normal(size=(R, 803, 2))
    samples = buf[:, :m]
    state.push(samples)
    print(f"r(t) push, {R} rows x {m} samples: {best_of(lambda: state.push(samples), 200) * 1e6:.0f} us")
    r = rng.uniform(0.5, 2.0, size=(R, m))
    valid = np.full(R, m)
    status = np.zeros(R, dtype=np.int8)
    t_stop = np.full(R, np.nan)
    args = (r, valid, status, t_stop, 400, 1e-3, dt, False, 2.0, 2000.0)
    solve.chunk_verdicts(*args)
    print(f"chunk_verdicts, {R} rows: {best_of(lambda: solve.chunk_verdicts(*args), 200) * 1e6:.1f} us")
    fn = jitted(solve._chunk_verdicts_loop)
    out = (np.empty(R, dtype=np.int8), np.empty(R), np.empty(R, dtype=np.int64), np.empty(R))
    print(f"bare call of its compiled loop: {best_of(lambda: fn(*args, *out), 200) * 1e6:.1f} us")


def kernel_calls() -> None:
    """The rk4 throughput workload (bench/w1.py rk4-throughput-1t: 10^4 rows in slices of
    4096, chunks of 5 time units, one thread), every lock-step kernel call timed: rows, first
    sample, ns per trajectory-step. The first calls of a fresh step-record ring are slow
    (first touches; with numpy's huge-page madvise, NUMPY_MADVISE_HUGEPAGE unset, also
    stalls of a few hundred ms at a later call); compare with NUMPY_MADVISE_HUGEPAGE=0."""
    import w1
    from roa_cli.dde import lockstep

    calls = []
    orig = lockstep.LockstepAdvance.__call__

    def timed(self, tab, ctrl, rhs, delays, delayed, hist, b, buf, k0, t_chunk, *rest):
        t0 = time.perf_counter()
        out = orig(self, tab, ctrl, rhs, delays, delayed, hist, b, buf, k0, t_chunk, *rest)
        calls.append((b.t.shape[0], k0, t_chunk, time.perf_counter() - t0))
        return out

    lockstep.LockstepAdvance.__call__ = timed
    res = w1.throughput_run(1)
    lockstep.LockstepAdvance.__call__ = orig
    dt = 0.05
    for rows, k0, t_chunk, sec in calls:
        steps = rows * (t_chunk - k0 * dt) / dt
        if rows >= 1000 and steps > 0:
            print(f"{rows:5d} rows from k = {k0:4d}: {sec * 1e3:7.1f} ms, "
                  f"{sec / steps * 1e9:6.1f} ns per trajectory-step")
    print(f"kernel: first run {res['kernel_wall']:.2f} s, second {res['steady_kernel_wall']:.2f} s")


CASES = {"kernel-calls": kernel_calls, "scan-helpers": scan_helpers, "hypot": hypot, "window-max": window_max, "idle-kernel": idle_kernel, "profile-eval": profile_eval, "sup-push": sup_push,
         "sin": sin, "rhs-tile": rhs_tile, "first-touch": first_touch, "h5-gil": h5_gil}

if __name__ == "__main__":
    names = sys.argv[1:] or list(CASES)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        raise SystemExit(f"unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}")
    for name in names:
        CASES[name]()
