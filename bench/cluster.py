"""The dask executor (roa_cli.cluster, issue 21): what a task costs, where the time goes,
strong scaling, and the model for larger clusters (docs/benchmarks.md, Cluster).

    python bench/cluster.py overhead        # per-task costs on a local cluster of 2 workers
    python bench/cluster.py scaling [N]     # W3 at N x N (default 101): in-process 2 threads,
                                            #   --workers 1, --workers 2, in alternated pairs
    python bench/cluster.py model           # the model of 8, 64, 512 workers from the above

``overhead`` measures, on the swing study's W3 grid (constant family, t_end 2000):
- the scheduler's round trip per task: 400 tasks that return at once, submitted together;
- a task's fixed cost on a worker: integrate() of one row with t_end = 0.5;
- the kernel time per trajectory: tasks of TASK_ROWS grid rows, timed on the worker;
- the client's cost per trajectory: merge + replay of the records into a trajectory set,
  its flush included, and the bytes a record takes (pickled).
Results go to results/cluster-latest.json; ``model`` reads them.
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
RESULTS = HERE / "results" / "cluster-latest.json"
SWING = ROOT / "studies" / "swing.yaml"
ROA = str(Path(sys.executable).with_name("roa"))


def _load():
    return json.loads(RESULTS.read_text()) if RESULTS.exists() else {}


def _save(key, value):
    data = _load()
    data[key] = value
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")


def _noop(x):
    return x


def _timed_task(recipe, options, table, ids):
    from roa_cli.cluster import dask as cd

    t0 = time.perf_counter()
    out = cd.simulate(recipe, options, table, ids, None, 1)
    return time.perf_counter() - t0, out


def overhead(rows_per_task: int = 128, tasks: int = 8) -> dict:
    import h5py
    import numpy as np

    from roa_cli.cluster import Recipe
    from roa_cli.cluster import record
    from roa_cli.cluster.dask import TASK_ROWS, DaskExecutor
    from roa_cli.scan import scheme
    from roa_cli.scan.run import ScanContext
    from roa_cli.store.trajectories import TrajectorySet
    from roa_cli.study.load import load_study

    rows_per_task = rows_per_task or TASK_ROWS
    st = load_study(str(SWING))
    ctx = ScanContext.build(st, ["constant"])
    recipe = Recipe.of(st, ["constant"])
    fam = ctx.families[0]
    P = scheme.grid_points({"p1": (-1.5, 1.5, 201), "p2": (-1.5, 1.5, 201)}, fam.params)
    rng = np.random.default_rng(0)
    pick = rng.choice(P.shape[0], rows_per_task * tasks, replace=False)
    P = P[np.sort(pick)]
    ex = DaskExecutor(workers=2)
    c = ex.client
    out = {"rows_per_task": rows_per_task, "tasks": tasks}
    try:
        c.submit(_noop, 0).result()
        futs = c.map(_noop, range(400), pure=False)
        t0 = time.perf_counter()
        futs = c.map(_noop, range(400, 800), pure=False)
        c.gather(futs)
        out["scheduler_round_trip_ms"] = (time.perf_counter() - t0) / 400 * 1e3
        rf = ex._recipe_future(recipe)
        tiny = fam.table(P[:1], nodes_per_unit=ctx.nodes_per_unit[0])
        import dataclasses
        short = dataclasses.replace(ctx.options, t_end=0.5)
        for w in range(2):                   # build the context and compile on both workers
            c.submit(_timed_task, rf, short, tiny, np.arange(1), pure=False).result()
        t0 = time.perf_counter()
        fs = [c.submit(_timed_task, rf, short, tiny, np.arange(1), pure=False)
              for _ in range(40)]
        res = c.gather(fs)
        out["fixed_task_ms_on_worker"] = 1e3 * float(np.median([r[0] for r in res]))
        out["fixed_task_ms_round_trip"] = (time.perf_counter() - t0) / 40 * 1e3
        tables = [fam.table(P[i * rows_per_task:(i + 1) * rows_per_task],
                            nodes_per_unit=ctx.nodes_per_unit[0]) for i in range(tasks)]
        t0 = time.perf_counter()
        fs = [c.submit(_timed_task, rf, ctx.options, tables[i],
                       np.arange(i * rows_per_task, (i + 1) * rows_per_task), pure=False)
              for i in range(tasks)]
        res = c.gather(fs)
        wall = time.perf_counter() - t0
        kernel = [r[0] for r in res]
        recs = [r[1] for r in res]
        out["kernel_ms_per_trajectory"] = 1e3 * sum(kernel) / (rows_per_task * tasks)
        out["task_seconds_median"] = float(np.median(kernel))
        out["two_worker_wall_seconds"] = wall
        sizes = [len(pickle.dumps(r, protocol=5)) for r in recs]
        out["record_bytes_per_trajectory"] = sum(sizes) / (rows_per_task * tasks)
        samples = sum(int(ch[2].sum()) for r in recs for ch in r["chunks"])
        out["samples_per_trajectory"] = samples / (rows_per_task * tasks)
        with tempfile.TemporaryDirectory() as work:
            with h5py.File(os.path.join(work, "replay.h5"), "w") as f:
                ts = TrajectorySet.for_system(f.require_group("set"), ctx.system,
                                              ctx.options, fam.params)
                ids = np.arange(rows_per_task * tasks)
                ts.expect(ids, P, fam.norms(P, ctx.norm), np.zeros(ids.size),
                          np.full(ids.size, -1), np.zeros(ids.size),
                          np.full(ids.size, np.nan))
                record.replay(record.merge([recs[0]]), ts)      # warm: compiled helpers loaded
                ts.flush()
                t0 = time.perf_counter()
                merged = [record.merge([r]) for r in recs[1:]]
                t1 = time.perf_counter()
                for calls in merged:
                    record.replay(calls, ts)
                ts.flush()
                t2 = time.perf_counter()
                n_timed = ids.size - rows_per_task
                out["client_merge_ms_per_trajectory"] = (t1 - t0) / n_timed * 1e3
                out["client_sink_ms_per_trajectory"] = (t2 - t1) / n_timed * 1e3
                out["client_ms_per_trajectory"] = (t2 - t0) / n_timed * 1e3
    finally:
        ex.close()
    out["overhead_share_at_task_rows"] = (out["scheduler_round_trip_ms"]
                                          / (out["task_seconds_median"] * 1e3))
    out["load_average"] = os.getloadavg()[0]
    _save("overhead", out)
    return out


def _command(n: int, how: str, out: str) -> list[str]:
    cmd = [ROA, "scan", str(SWING), "-o", out, "--families", "constant", "--scheme", "grid",
           "--grid", f"p1=-1.5:1.5:{n}", "--grid", f"p2=-1.5:1.5:{n}", "--quiet", "--json"]
    if how.startswith("workers"):
        cmd += ["--workers", how[len("workers"):]]
    return cmd


def _one(n: int, how: str) -> tuple[float, float]:
    """(wall, cpu) seconds of one whole command; cpu is user + system of the command and of
    every process it waited for (the local cluster's worker processes)."""
    import resource

    with tempfile.TemporaryDirectory(prefix="roa-bench-") as work:
        out = os.path.join(work, "w3.h5")
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(_command(n, how, out), check=True, capture_output=True,
                       env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def scaling(n: int = 201, pairs: int = 3) -> dict:
    """Whole commands, in alternated pairs (A B A B ...): 2 local workers against the
    in-process run (2 numba threads), and 1 against 2 workers; wall and CPU seconds, the
    ratios pair by pair, their medians kept, and the load average before and after."""
    import numpy as np

    res = {"grid": n, "pairs": pairs, "load_average": [os.getloadavg()[0]]}
    for a, b in (("workers2", "inprocess"), ("workers1", "workers2")):
        runs = {a: [], b: []}
        for _ in range(pairs):
            for how in (a, b):
                runs[how].append(_one(n, how))
        wa, wb = (np.array([w for w, _ in runs[k]]) for k in (a, b))
        ca, cb = (np.array([c for _, c in runs[k]]) for k in (a, b))
        res[f"{a}_vs_{b}"] = {a: wa.tolist(), b: wb.tolist(), f"{a}_cpu": ca.tolist(),
                              f"{b}_cpu": cb.tolist(),
                              "ratio_median": float(np.median(wa / wb)),
                              "cpu_ratio_median": float(np.median(ca / cb))}
        res["load_average"].append(os.getloadavg()[0])
    _save(f"scaling_{n}", res)
    return res


def model(workers=(8, 64, 512), trajectories: int = 10 ** 6) -> dict:
    """Throughput of a random scheme of ``trajectories`` on W workers from the measured
    costs: the workers give W / (kernel + fixed) trajectories per second, the client takes
    at most 1 / client, the scheduler 1 / round trip tasks per second (times rows per task);
    the slowest of the three sets the wall."""
    o = _load()["overhead"]
    k = o["kernel_ms_per_trajectory"] / 1e3
    rows = o["rows_per_task"]
    fixed = o["fixed_task_ms_on_worker"] / 1e3 / rows
    client = o["client_ms_per_trajectory"] / 1e3
    sched = o["scheduler_round_trip_ms"] / 1e3 / rows
    out = {}
    for w in workers:
        rates = {"workers": w / (k + fixed), "client": 1 / client, "scheduler": 1 / sched}
        limit = min(rates, key=rates.get)
        out[str(w)] = {"rates_per_s": rates, "bottleneck": limit,
                       "hours": trajectories / rates[limit] / 3600,
                       "client_MB_per_s": rates[limit] * o["record_bytes_per_trajectory"] / 1e6}
    _save("model", out)
    return out


def _f(v, spec=".3g") -> str:
    return "-" if v is None else format(v, spec)


def render_section(data: dict) -> list[str]:
    """The Cluster section of docs/benchmarks.md from results/cluster-latest.json."""
    lines = ["## Cluster: the dask executor (bench/cluster.py)", ""]
    o = data.get("overhead")
    if o:
        lines += [
            f"Local cluster of 2 single-threaded worker processes, swing W3 grid rows "
            f"(constant family, t_end 2000), tasks of {o['rows_per_task']} rows; load "
            f"average {_f(o.get('load_average'), '.1f')} on the 2 cores while measured.", "",
            "| cost | value |", "| --- | --- |",
            f"| scheduler round trip per task (400 empty tasks at once) | "
            f"{_f(o['scheduler_round_trip_ms'])} ms |",
            f"| fixed cost of a task on the worker (integrate of 1 row, t_end 0.5) | "
            f"{_f(o['fixed_task_ms_on_worker'])} ms |",
            f"| kernel time per trajectory (1 numba thread) | "
            f"{_f(o['kernel_ms_per_trajectory'])} ms |",
            f"| a task of {o['rows_per_task']} rows (median) | "
            f"{_f(o['task_seconds_median'])} s |",
            f"| scheduler cost / task time | {_f(100 * o['overhead_share_at_task_rows'])} % |",
            f"| samples per trajectory | {_f(o['samples_per_trajectory'], '.0f')} |",
            f"| record sent back per trajectory | "
            f"{_f(o['record_bytes_per_trajectory'] / 1e3, '.0f')} kB |",
            f"| client: merge per trajectory | "
            f"{_f(o.get('client_merge_ms_per_trajectory'))} ms |",
            f"| client: sink (stage, encode, write) per trajectory | "
            f"{_f(o.get('client_sink_ms_per_trajectory'))} ms |", ""]
    for key in sorted(k for k in data if k.startswith("scaling_")):
        sc = data[key]
        n = sc["grid"]
        load = sc.get("load_average")
        lines += [f"Strong scaling, W3 at {n} x {n} (`roa scan ... --scheme grid`, whole "
                  f"commands, alternated pairs, {sc['pairs']} pairs, median of the ratios"
                  + (f"; load average {load[0]:g} to {load[-1]:g} on the 2 cores from other "
                     f"work, so W3 itself, 201 x 201, did not fit" if load else "") + "):",
                  ""]
        for name, res in sc.items():
            if isinstance(res, dict):
                walls = ", ".join(f"{k} {min(v):.1f}-{max(v):.1f} s"
                                  for k, v in res.items() if isinstance(v, list))
                lines.append(f"- {name.replace('_vs_', ' / ')}: ratio "
                             f"{res['ratio_median']:.2f} ({walls})")
        lines.append("")
    if o and o.get("client_ms_per_trajectory"):
        k, c = o["kernel_ms_per_trajectory"], o["client_ms_per_trajectory"]
        lines += [
            f"Reading: the client writes every trajectory itself (merge, then the trajectory "
            f"set's staging, encoding and HDF5 writes), {c:.2g} ms per trajectory here against "
            f"{k:.2g} ms of kernel per trajectory on one worker core, so the client keeps up "
            f"with about {k / c:.1f} worker cores. Beyond that, more workers only wait for the "
            f"client. The in-process run pays the same sink cost on the same cores, which is "
            f"why the local cluster cannot beat it on this 2-core machine and why `--workers "
            f"2` is far from twice `--workers 1` (the client needs a core as well). The "
            f"scheduler's cost per task is small against a task of "
            f"{o['rows_per_task']} rows, and it stays small until the client is many times "
            f"faster. The cluster scales when the workers send encoded samples (the codec's "
            f"pieces) instead of float64 samples, and the client only appends them; that "
            f"needs a store API (a worker-side encoder and an append of encoded pieces), not "
            f"written yet.", ""]
    m = data.get("model")
    if m:
        lines += ["Model, 10^6 trajectories of this kind (rates in trajectories per second):",
                  "", "| workers | workers' rate | client's rate | scheduler's rate | "
                  "bottleneck | hours | client ingest MB/s |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for w, row in sorted(m.items(), key=lambda kv: int(kv[0])):
            r = row["rates_per_s"]
            lines.append(f"| {w} | {r['workers']:.0f} | {r['client']:.0f} | "
                         f"{r['scheduler']:.0f} | {row['bottleneck']} | {row['hours']:.2f} | "
                         f"{row['client_MB_per_s']:.0f} |")
        lines.append("")
    return lines


def main(argv=None) -> None:
    """``make bench``'s part: overhead, scaling on a 61 x 61 grid, the model."""
    overhead()
    scaling(int((argv or ["61"])[0]))
    model()


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "overhead"
    if what == "overhead":
        print(json.dumps(overhead(), indent=1))
    elif what == "scaling":
        print(json.dumps(scaling(int(sys.argv[2]) if len(sys.argv) > 2 else 101), indent=1))
    elif what == "model":
        print(json.dumps(model(), indent=1))
    else:
        raise SystemExit(f"unknown part {what!r} (overhead, scaling, model)")
