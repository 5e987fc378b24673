"""W1, one configuration per process: ``python bench/w1.py CONFIG`` prints one JSON line.

Configurations (see bench/README.md):

  roa-numpy            roa's numpy reference backend, rk45
  roa-numba-1t/-2t     roa's numba backend, rk45, on 1 / 2 threads
  roa-numba-1t/2t-c20  the same with chunk_time = 20 (verdict checks and sink deliveries
                       every 20 time units instead of 5; decisions stay at sample resolution)
  roa-numba-bs23-2t    the same with Bogacki-Shampine 3(2) (the step count of a low order pair)
  roa-numba-rk4-2t     roa's numba backend, fixed-step rk4 h = 0.05
  jitcdde              jitcdde (C backend), one trajectory after the other, early verdicts by
                       hand: integrate in chunks of 5 time units, the Q-norm of the last 20
                       time units from the Hermite spline's extrema
  scipy-mos            scipy solve_ivp (RK45) by the method of steps, a few trajectories,
                       extrapolated to the grid
  limit-rk4            a hand-written compiled fixed-step RK4 for this one equation
  reference            tight tolerance states at t = 100 (scipy DOP853 by the method of
                       steps, rtol = atol = 1e-12) for the error table, and tight verdicts of
                       the whole grid (roa numba rk45, rtol = atol = 1e-10) to judge
                       disagreements
  rk4-throughput       roa numba rk4 h = 0.05 on a batch of 10^4 (100 x 100 grid), t_end = 50,
                       no early verdicts: trajectory-steps per second (threads from argv);
                       run twice in one process (first run, then the steady state)
  compile              roa numba with an empty cache directory: compile time, then the time
                       to load the cache in a second process (run.py does both)

Each prints wall and CPU seconds of the measured part (compilation and warm-up excluded and
reported separately), per-trajectory verdicts, decision times, steps, and states at t = 100.
"""

from __future__ import annotations

import os
import sys
import time
import warnings

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402

import common as C  # noqa: E402


# -------------------------------------------------------------------------------------------
# roa


class Recorder:
    """A sink that keeps what the bench needs: verdicts, steps, x(t = 100) of some ids."""

    def __init__(self, B, record_ids, k_record):
        self.verdict = [""] * B
        self.t_decided = np.full(B, np.nan)
        self.steps = np.zeros(B, dtype=np.int64)
        self.rejected = np.zeros(B, dtype=np.int64)
        self.record = {int(i): None for i in record_ids}
        self.k_record = k_record

    def chunk(self, ids, k0, counts, x, r):
        k = self.k_record - k0
        if 0 <= k < x.shape[1]:
            for pos, tid in enumerate(ids):
                tid = int(tid)
                if tid in self.record and counts[pos] > k:
                    self.record[tid] = x[pos, k].tolist()

    def verdicts(self, ids, verdicts, t_decided, reasons, steps, rejected):
        for pos, tid in enumerate(ids):
            self.verdict[int(tid)] = verdicts[pos]
            self.t_decided[int(tid)] = t_decided[pos]
            self.steps[int(tid)] = steps[pos]
            self.rejected[int(tid)] = rejected[pos]


class NoVerdicts:
    """A norm window that never reports convergence (pure throughput runs)."""

    def window(self, table):
        return self

    def push(self, samples, valid):
        return np.ones(samples.shape[:2])

    def keep(self, index):
        pass


def roa_setup():
    from roa_cli.norms import make_norm
    from roa_cli.study.load import load_study
    from roa_cli.system import compile_system

    study = load_study(os.path.join(ROOT, "studies", "swing.yaml"))
    system = compile_system(study.system)
    assert system.delays == (C.TAU,), system.delays
    norm = make_norm(study.norm, system.states, system.tau_max)
    return system, norm


def roa_run(backend, method, threads, rtol=C.RTOL, atol=C.ATOL, x0=None, t_end=C.T_END,
            norm=None, h_fixed=0.05, chunk=C.CHUNK):
    import numba

    from roa_cli.dde import kernel
    from roa_cli.dde.initial import constant_table
    from roa_cli.dde.solve import SolveOptions, integrate

    numba.set_num_threads(threads)
    system, study_norm = roa_setup()
    norm = norm or study_norm
    x0 = C.grid() if x0 is None else x0
    opt = SolveOptions(method=method, rtol=rtol, atol=atol, t_end=t_end,
                       converged_below=C.DELTA, diverged_above=(C.DIVERGED,),
                       escaped_above=C.ESCAPED, output_step=C.DT, chunk_time=chunk,
                       h_fixed=h_fixed)
    # warm-up: compiles (or loads) the rhs and the kernel; timed separately
    t0 = time.perf_counter()
    integrate(system, constant_table(x0[:2], C.TAU), opt, norm, sink=Recorder(2, [], -1),
              backend=backend)
    warm = time.perf_counter() - t0
    sink = Recorder(x0.shape[0], C.ERROR_IDS, int(round(C.T_ERR / C.DT)))
    kernel_time = [0.0]
    if backend == "numba":   # time spent inside the kernel calls (row and lock-step kernels)
        from roa_cli.dde import lockstep

        def timed(orig):
            def timed_prepare(*p):
                f = orig(*p)

                def call(*a):
                    t = time.perf_counter()
                    out = f(*a)
                    kernel_time[0] += time.perf_counter() - t
                    return out
                return call
            return timed_prepare
        kernel.prepare_kernel = timed(kernel.prepare_kernel)
        lockstep.prepare_tiles = timed(lockstep.prepare_tiles)
    w0, c0 = time.perf_counter(), time.process_time()
    integrate(system, constant_table(x0, C.TAU), opt, norm, sink=sink, backend=backend)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"wall": wall, "cpu": cpu, "warmup": warm, "threads": threads, "chunk_time": chunk,
            "kernel_wall": kernel_time[0] if backend == "numba" else None,
            "compile_log": list(kernel.COMPILE_LOG), "verdict": sink.verdict,
            "t_decided": sink.t_decided.tolist(), "steps": sink.steps.tolist(),
            "rejected": sink.rejected.tolist(),
            "x_at_100": {str(k): v for k, v in sink.record.items()},
            "trajectories": int(x0.shape[0])}


# -------------------------------------------------------------------------------------------
# jitcdde


def jitcdde_run():
    import symengine
    from jitcdde import UnsuccessfulIntegration, jitcdde, t, y

    warnings.simplefilter("ignore")
    f = [y(1), -C.A * y(1) - C.AT * y(1, t - C.TAU) + C.W - symengine.sin(y(0) + C.YE)]
    t0 = time.perf_counter()
    dde = jitcdde(f, delays=[C.TAU], max_delay=C.TAU, verbose=False)
    dde.compile_C(simplify=False, do_cse=False, verbose=False)
    compile_s = time.perf_counter() - t0
    dde.set_integration_parameters(atol=C.ATOL, rtol=C.RTOL)
    x0 = C.grid()
    B = x0.shape[0]
    verdict, t_dec = [""] * B, np.full(B, np.nan)
    steps = np.zeros(B, dtype=np.int64)
    rejected = np.zeros(B, dtype=np.int64)
    record = {int(i): None for i in C.ERROR_IDS}
    w0, c0 = time.perf_counter(), time.process_time()
    for b in range(B):
        dde.constant_past([x0[b, 0], x0[b, 1]], time=0.0)
        try:
            x_T = dde.step_on_discontinuities()   # integrates to t = tau (the first breakpoint)
            T = C.TAU
            while True:
                if T == C.T_ERR and b in record:
                    record[b] = x_T.tolist()
                if not np.all(np.abs(x_T) <= C.DIVERGED):
                    verdict[b], t_dec[b] = "diverged", T
                    break
                # r(T) >= |x(T)|: the window's sup is needed only when x(T) is small
                if np.hypot(x_T[0], x_T[1]) < C.DELTA or T >= C.T_END:
                    anchors = dde.DDE.get_full_state()
                    m2 = C.hermite_sup(anchors, 1, T - C.TAU, T)
                    r = float(np.hypot(x_T[0], m2))
                    if r < C.DELTA:
                        verdict[b], t_dec[b] = "converged", T
                        break
                    if T >= C.T_END:
                        verdict[b], t_dec[b] = C.verdict_at_end(r), T
                        break
                T += C.CHUNK
                x_T = dde.integrate(T)
        except UnsuccessfulIntegration:
            verdict[b], t_dec[b] = "failed", np.nan
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    # steps and rejections in a second, untimed pass (a counting wrapper costs ~10 % here)
    counter = {"acc": 0, "rej": 0}
    plain = dde.try_single_step

    def counted(length):
        ok = plain(length)
        counter["acc" if ok else "rej"] += 1
        return ok

    dde.try_single_step = counted
    for b in range(B):
        if not np.isfinite(t_dec[b]):
            continue
        counter["acc"] = counter["rej"] = 0
        dde.constant_past([x0[b, 0], x0[b, 1]], time=0.0)
        dde.step_on_discontinuities()
        if t_dec[b] > C.TAU:
            dde.integrate(t_dec[b])
        steps[b] = counter["acc"]
        rejected[b] = counter["rej"]
    return {"wall": wall, "cpu": cpu, "compile": compile_s, "threads": 1, "verdict": verdict,
            "rejected": rejected.tolist(),
            "t_decided": t_dec.tolist(), "steps": steps.tolist(),
            "x_at_100": {str(k): v for k, v in record.items()}, "trajectories": B}


# -------------------------------------------------------------------------------------------
# scipy, the limit, the reference


def scipy_run(count=8):
    x0 = C.grid()
    rng = np.random.default_rng(0)
    ids = sorted(set(C.ERROR_IDS[:4]) | set(rng.choice(x0.shape[0], count - 4,
                                                       replace=False).tolist()))
    out = {}
    w0, c0 = time.perf_counter(), time.process_time()
    for i in ids:
        out[i] = C.mos_trajectory(x0[i])
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    scale = x0.shape[0] / len(ids)
    return {"wall": wall * scale, "cpu": cpu * scale, "measured_wall": wall, "threads": 1,
            "extrapolated_from": len(ids), "ids": ids,
            "verdict_sample": {str(i): out[i]["verdict"] for i in ids},
            "t_decided_sample": {str(i): out[i]["t_decided"] for i in ids},
            "steps_sample": {str(i): out[i]["steps"] for i in ids},
            "x_at_100": {str(i): out[i]["x_record"] for i in ids if i in C.ERROR_IDS},
            "trajectories": int(x0.shape[0])}


def limit_run():
    run = C.rk4_limit_kernel()
    x0 = C.grid()
    B = x0.shape[0]
    out_v = np.zeros(B, dtype=np.int64)
    out_t = np.zeros(B)
    out_s = np.zeros(B, dtype=np.int64)
    out_x = np.full((B, 2), np.nan)
    t0 = time.perf_counter()
    run(x0[:1].copy(), 0.05, 1.0, 0.5, C.DELTA, C.DIVERGED, C.ESCAPED, out_v[:1], out_t[:1],
        out_s[:1], out_x[:1])
    compile_s = time.perf_counter() - t0
    w0, c0 = time.perf_counter(), time.process_time()
    run(x0, 0.05, C.T_END, C.T_ERR, C.DELTA, C.DIVERGED, C.ESCAPED, out_v, out_t, out_s, out_x)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    names = C.LIMIT_VERDICTS
    rec = {str(i): (out_x[i].tolist() if out_t[i] >= C.T_ERR else None) for i in C.ERROR_IDS}
    return {"wall": wall, "cpu": cpu, "compile": compile_s, "threads": 1,
            "verdict": [names[v] for v in out_v], "t_decided": out_t.tolist(),
            "steps": out_s.tolist(), "x_at_100": rec, "trajectories": B}


def reference_run():
    x0 = C.grid()
    w0 = time.perf_counter()
    states = {}
    for i in C.ERROR_IDS:
        res = C.mos_trajectory(x0[i], t_end=C.T_ERR, rtol=1e-12, atol=1e-12, method="DOP853",
                               early=False)
        states[str(i)] = res["x_record"]
    scipy_s = time.perf_counter() - w0
    tight = roa_run("numba", "rk45", 2, rtol=1e-10, atol=1e-10)
    return {"wall": scipy_s, "x_at_100": states, "tight_verdict": tight["verdict"],
            "tight_t_decided": tight["t_decided"], "tight_steps": tight["steps"],
            "tight_wall": tight["wall"]}


def throughput_run(threads, side=100, t_end=50.0):
    """The workload twice in this process: the first run (after the 2-trajectory warm-up)
    also pays the first touch of its step-record ring (64 MB for 4096 rows: page faults,
    slow and variable in this VM, `python bench/micro.py first-touch`); the second reuses
    the ring (lockstep's spare buffers) and shows the steady state of a long scan."""
    g = np.linspace(-0.5, 0.5, side)
    p1, p2 = np.meshgrid(g, g, indexing="ij")
    x0 = np.stack([p1.ravel(), p2.ravel()], axis=1)
    res = roa_run("numba", "rk4", threads, x0=x0, t_end=t_end, norm=NoVerdicts())
    again = roa_run("numba", "rk4", threads, x0=x0, t_end=t_end, norm=NoVerdicts())
    steps = int(np.sum(res["steps"]))
    assert int(np.sum(again["steps"])) == steps
    return {"wall": res["wall"], "cpu": res["cpu"], "kernel_wall": res["kernel_wall"],
            "steady_wall": again["wall"], "steady_kernel_wall": again["kernel_wall"],
            "threads": threads, "trajectories": int(x0.shape[0]), "total_steps": steps,
            "t_end": t_end, "warmup": res["warmup"], "compile_log": res["compile_log"]}


def compile_run():
    """Time the first integrate call of a process (run.py points NUMBA_CACHE_DIR at an empty
    directory for the cold run, then reuses it for the warm one)."""
    from roa_cli.dde import kernel
    from roa_cli.dde.initial import constant_table
    from roa_cli.dde.solve import SolveOptions, integrate

    t0 = time.perf_counter()
    system, norm = roa_setup()
    rhs_t0 = time.perf_counter()
    system.numba_rhs()
    rhs_s = time.perf_counter() - rhs_t0
    opt = SolveOptions(t_end=10.0, rtol=C.RTOL, atol=C.ATOL)
    k0 = time.perf_counter()
    integrate(system, constant_table(C.grid()[:2], C.TAU), opt, norm, sink=Recorder(2, [], -1),
              backend="numba")
    return {"first_call": time.perf_counter() - k0, "rhs": rhs_s,
            "setup_total": time.perf_counter() - t0, "compile_log": list(kernel.COMPILE_LOG)}


CONFIGS = {
    "roa-numpy": lambda: roa_run("numpy", "rk45", 1),
    "roa-numba-1t": lambda: roa_run("numba", "rk45", 1),
    "roa-numba-2t": lambda: roa_run("numba", "rk45", 2),
    "roa-numba-1t-c20": lambda: roa_run("numba", "rk45", 1, chunk=20.0),
    "roa-numba-2t-c20": lambda: roa_run("numba", "rk45", 2, chunk=20.0),
    "roa-numba-tsit5-1t-c20": lambda: roa_run("numba", "tsit5", 1, chunk=20.0),
    "roa-numba-tsit5-2t-c20": lambda: roa_run("numba", "tsit5", 2, chunk=20.0),
    "roa-numba-bs23-2t": lambda: roa_run("numba", "bs23", 2),
    "roa-numba-rk4-2t": lambda: roa_run("numba", "rk4", 2),
    "jitcdde": jitcdde_run,
    "scipy-mos": scipy_run,
    "limit-rk4": limit_run,
    "reference": reference_run,
    "rk4-throughput-1t": lambda: throughput_run(1),
    "rk4-throughput-2t": lambda: throughput_run(2),
    "compile": compile_run,
}


if __name__ == "__main__":
    name = sys.argv[1]
    if name not in CONFIGS:
        sys.exit(f"unknown configuration {name!r}; known: {', '.join(CONFIGS)}")
    result = CONFIGS[name]()
    result["config"] = name
    C.emit(result)
