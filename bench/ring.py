"""Compile time and per-trajectory cost against the state count: the ring of N delayed swing
machines (tests/systems.py swing_ring, 2N states, one delay).

    python bench/ring.py                       # N = 2, 4, 8, 16, 32; table on stdout
    python bench/ring.py --sizes 2,8 --json out.json
    python bench/ring.py --child N             # one process: prints one JSON line

Each N runs in two fresh processes:

- cold: NUMBA_CACHE_DIR (and ROA_CACHE_DIR, the generated right-hand sides) are new empty
  directories, so everything compiles (the parallel driver and the row stepper as well as
  the rhs): the first integrate call, timed (wall and CPU);
- new size: the cache directory already holds the kernels of another size (the ring of
  N = 1 was run in it first), as on a machine where roa has run before, and the rhs cache
  is empty: what a new system of a new size costs. Then 16 trajectories (constant initial
  functions, (d0, v0) on a circle of radius 1, every other state 0) to t_end = 200 at
  rtol = 1e-6, atol = 1e-8 are timed warm: ms (wall and CPU) and steps per trajectory.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

RAYS = 16


def child(N: int, threads: int) -> dict:
    import numba
    import numpy as np

    from roa_cli.dde import kernel
    from roa_cli.dde.initial import constant_table
    from roa_cli.dde.solve import SolveOptions, integrate
    from roa_cli.norms import make_norm
    from roa_cli.study.load import load_study_text
    from roa_cli.system import compile_system
    from tests.systems import swing_ring

    numba.set_num_threads(threads)
    study = load_study_text(swing_ring(N))
    system = compile_system(study.system)
    norm = make_norm(study.norm, system.states, system.tau_max)
    n = system.n
    ang = np.linspace(0.0, 2 * np.pi, RAYS, endpoint=False)
    x0 = np.zeros((RAYS, n))
    x0[:, system.states.index("d0")] = np.cos(ang)
    x0[:, system.states.index("v0")] = np.sin(ang)
    opt = SolveOptions(method="rk45", rtol=1e-6, atol=1e-8, t_end=200.0, output_step=0.1)

    class Sink:
        steps = None

        def chunk(self, *a):
            pass

        def verdicts(self, ids, verdicts, t_decided, reasons, steps, rejected):
            self.steps = np.asarray(steps)

    t0, c0 = time.perf_counter(), time.process_time()
    integrate(system, constant_table(x0[:2], system.tau_max), opt, norm, sink=Sink(),
              backend="numba")
    first, first_cpu = time.perf_counter() - t0, time.process_time() - c0
    sink = Sink()
    w0, c0 = time.perf_counter(), time.process_time()
    integrate(system, constant_table(x0, system.tau_max), opt, norm, sink=sink,
              backend="numba")
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"N": N, "n": n, "first_call": first, "first_call_cpu": first_cpu,
            "compile": sum(e["seconds"] for e in kernel.COMPILE_LOG if not e["cache_hit"]),
            "compile_log": kernel.COMPILE_LOG, "wall": wall, "cpu": cpu,
            "ms_per_traj": 1e3 * wall / RAYS, "cpu_ms_per_traj": 1e3 * cpu / RAYS,
            "steps_per_traj": float(np.mean(sink.steps))}


def run(N: int, cache: str, threads: int) -> dict:
    """One child process with numba's cache in ``cache`` and an empty cache of generated
    right-hand sides (a new system: its rhs compiles)."""
    with tempfile.TemporaryDirectory(prefix="roa-ring-rhs-") as rhs_cache:
        return _run(N, cache, threads, rhs_cache)


def _run(N: int, cache: str, threads: int, rhs_cache: str) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, ROA_CACHE_DIR=rhs_cache)
    env["PYTHONPATH"] = ROOT + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, __file__, "--child", str(N), "--threads",
                           str(threads)], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["process"] = time.perf_counter() - t0
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--child", type=int)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sizes", default="2,4,8,16,32")
    ap.add_argument("--json")
    ap.add_argument("--no-cold", action="store_true", help="only the new-size runs")
    a = ap.parse_args()
    if a.child is not None:
        print(json.dumps(child(a.child, a.threads)))
        return
    rows = []
    with tempfile.TemporaryDirectory(prefix="roa-ring-") as shared:
        run(1, shared, a.threads)    # a machine where roa has run before
        for N in (int(s) for s in a.sizes.split(",")):
            c = {"first_call": math.nan, "first_call_cpu": math.nan, "compile": math.nan}
            if not a.no_cold:
                with tempfile.TemporaryDirectory(prefix="roa-ring-cold-") as cold:
                    c = run(N, cold, a.threads)
            w = run(N, shared, a.threads)
            rows.append({"N": N, "n": w["n"], "cold_first_call": c["first_call"],
                         "cold_first_call_cpu": c["first_call_cpu"],
                         "cold_compile": c["compile"], "new_size_first_call": w["first_call"],
                         "new_size_first_call_cpu": w["first_call_cpu"],
                         "new_size_compile": w["compile"], "ms_per_traj": w["ms_per_traj"],
                         "cpu_ms_per_traj": w["cpu_ms_per_traj"],
                         "steps_per_traj": w["steps_per_traj"], "load": os.getloadavg()[0]})
            r = rows[-1]
            print(f"N={N:3d} n={r['n']:3d}  first call: cold {r['cold_first_call']:6.2f} s "
                  f"({r['cold_first_call_cpu']:6.2f} CPU), new size "
                  f"{r['new_size_first_call']:6.2f} s ({r['new_size_first_call_cpu']:6.2f} CPU)  "
                  f"warm {r['ms_per_traj']:7.2f} ms/traj ({r['cpu_ms_per_traj']:7.2f} CPU)  "
                  f"{r['steps_per_traj']:.0f} steps  load {r['load']:.1f}", flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
