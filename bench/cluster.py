"""The dask executor (roa_cli.cluster, issue 21): what a task costs, where the time goes,
strong scaling, and the model for larger clusters (docs/benchmarks.md, Cluster).

    python bench/cluster.py overhead        # per-task costs on a local cluster of 2 workers
    python bench/cluster.py scaling [N]     # W3 at N x N (default 201): --workers 2 against
                                            #   in-process (2 threads), --workers 1 against
                                            #   --workers 2, whole commands, alternated pairs
    python bench/cluster.py model           # the model of 8, 64, 512 workers from the above

``overhead`` measures, on rows of the swing study's W3 grid (constant family, t_end 2000):
- the scheduler's round trip per task: 400 tasks that return at once, submitted together;
- a task's fixed cost on a worker: simulate_kept of one row with t_end = 0.5;
- per trajectory on a worker: the simulation into a kept record, and the encoding of its
  pieces (tasks of 128 rows);
- per trajectory on the client: cutting the pieces from the shapes, appending the encoded
  pieces, the verdicts and the flush; and the bytes the client receives (pickled).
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
    """simulate_kept on the worker: (seconds, CPU seconds, the kept record)."""
    from roa_cli.cluster import dask as cd

    t0, c0 = time.perf_counter(), time.process_time()
    out = cd.simulate_kept(recipe, options, table, ids, None, 1)
    return time.perf_counter() - t0, time.process_time() - c0, out


def _timed_encode(kept, *args):
    from roa_cli.cluster import record

    t0, c0 = time.perf_counter(), time.process_time()
    out = record.encode_kept(kept, *args)
    return time.perf_counter() - t0, time.process_time() - c0, out


def _timed_shape(timed):
    from roa_cli.cluster import record

    return timed[0], timed[1], record.shape(timed[2])


def _third(timed):
    return timed[2]


def _grid_rows(n_rows: int):
    """(context, recipe, family, P): n_rows points of the 201 x 201 W3 grid, spread over it."""
    import numpy as np

    from roa_cli.cluster import Recipe
    from roa_cli.scan import scheme
    from roa_cli.scan.run import ScanContext
    from roa_cli.study.load import load_study

    st = load_study(str(SWING))
    ctx = ScanContext.build(st, ["constant"])
    fam = ctx.families[0]
    P = scheme.grid_points({"p1": (-1.5, 1.5, 201), "p2": (-1.5, 1.5, 201)}, fam.params)
    pick = np.random.default_rng(0).choice(P.shape[0], n_rows, replace=False)
    return ctx, Recipe.of(st, ["constant"]), fam, P[np.sort(pick)]


def overhead(rows_per_task: int = 128, tasks: int = 8) -> dict:
    """The costs of the model (module docstring), on a local cluster of 2 workers."""
    import dataclasses

    import h5py
    import numpy as np

    from roa_cli.cluster import record
    from roa_cli.cluster.dask import DaskExecutor
    from roa_cli.store.trajectories import TrajectorySet

    ctx, recipe, fam, P = _grid_rows(rows_per_task * tasks)
    ex = DaskExecutor(workers=2)
    c = ex.client
    out = {"rows_per_task": rows_per_task, "tasks": tasks,
           "load_average_before": os.getloadavg()[0]}
    try:
        c.submit(_noop, 0).result()
        c.gather(c.map(_noop, range(400), pure=False))
        t0, c0 = time.perf_counter(), time.process_time()
        c.gather(c.map(_noop, range(400, 800), pure=False))
        out["scheduler_round_trip_ms"] = (time.perf_counter() - t0) / 400 * 1e3
        # the local scheduler runs in this process: its CPU (and the client's) per task
        out["scheduler_cpu_ms_per_task"] = (time.process_time() - c0) / 400 * 1e3
        rf = ex._recipe_future(recipe)
        tiny = fam.table(P[:1], nodes_per_unit=ctx.nodes_per_unit[0])
        short = dataclasses.replace(ctx.options, t_end=0.5)
        for _ in range(2):                   # build the context and compile on both workers
            c.submit(_timed_task, rf, short, tiny, np.arange(1), pure=False).result()
        res = c.gather([c.submit(_timed_task, rf, short, tiny, np.arange(1), pure=False)
                        for _ in range(40)])
        out["fixed_task_ms_on_worker"] = 1e3 * float(np.median([r[0] for r in res]))
        tables = [fam.table(P[i * rows_per_task:(i + 1) * rows_per_task],
                            nodes_per_unit=ctx.nodes_per_unit[0]) for i in range(tasks)]
        t0 = time.perf_counter()
        kept = [c.submit(_timed_task, rf, ctx.options, tables[i],
                         np.arange(i * rows_per_task, (i + 1) * rows_per_task), pure=False)
                for i in range(tasks)]
        shapes = c.gather([c.submit(_timed_shape, f, pure=False) for f in kept])
        kept = [c.submit(_third, f, pure=False) for f in kept]
        n = rows_per_task * tasks
        out["kernel_ms_per_trajectory"] = 1e3 * sum(s[0] for s in shapes) / n
        out["kernel_cpu_ms_per_trajectory"] = 1e3 * sum(s[1] for s in shapes) / n
        out["task_seconds_median"] = float(np.median([s[0] for s in shapes]))
        shapes = [s[2] for s in shapes]
        out["samples_per_trajectory"] = float(sum(int(s["tally"][1].sum())
                                                  for s in shapes)) / n
        with tempfile.TemporaryDirectory() as work:
            with h5py.File(os.path.join(work, "append.h5"), "w") as f:
                ts = TrajectorySet.for_system(f.require_group("set"), ctx.system,
                                              ctx.options, fam.params)
                ids = np.arange(n)
                ts.expect(ids, P, fam.norms(P, ctx.norm), np.zeros(n), np.full(n, -1),
                          np.zeros(n), np.full(n, np.nan))
                t0, c0 = time.perf_counter(), time.process_time()
                calls, planned = record.cut(shapes)
                t_cut, c_cut = time.perf_counter() - t0, time.process_time() - c0
                enc = c.gather([c.submit(_timed_encode, k, *p, ts.quanta, ts.rel, ts.breaks,
                                         ts.dt, pure=False) for k, p in zip(kept, planned)])
                out["encode_ms_per_trajectory"] = 1e3 * sum(e[0] for e in enc) / n
                out["encode_cpu_ms_per_trajectory"] = 1e3 * sum(e[1] for e in enc) / n
                enc = [e[2] for e in enc]
                out["bytes_to_client_per_trajectory"] = sum(
                    len(pickle.dumps(x, protocol=5)) for x in shapes + enc) / n
                t0, c0 = time.perf_counter(), time.process_time()
                record.finish(ts, shapes, enc, calls)
                ts.flush()
                out["client_ms_per_trajectory"] = (time.perf_counter() - t0 + t_cut) / n * 1e3
                out["client_cpu_ms_per_trajectory"] = ((time.process_time() - c0 + c_cut)
                                                       / n * 1e3)
                out["client_cut_ms_per_trajectory"] = t_cut / n * 1e3
    finally:
        ex.close()
    out["tasks_per_batch"] = 3                # simulate, shape, encode
    out["overhead_share_at_task_rows"] = (3 * out["scheduler_cpu_ms_per_task"] / rows_per_task
                                          / (out["kernel_cpu_ms_per_trajectory"]
                                             + out["encode_cpu_ms_per_trajectory"]))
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
    """Whole commands in alternated pairs: 2 local workers against the in-process run (2
    numba threads), then 1 against 2 workers; with pairs=1 the run sequence is in-process,
    2 workers, 1 worker (each pair adjacent, the 2-worker run shared). Wall and CPU seconds,
    the pair ratios and their medians, the load average between runs; saved after each
    run."""
    import numpy as np

    if pairs == 1:
        seq = [("inprocess", "workers2"), ("workers2", "workers1")]
    else:
        seq = [("workers2", "inprocess")] * pairs + [("workers1", "workers2")] * pairs
    res = {"grid": n, "pairs": pairs, "load_average": [os.getloadavg()[0]]}
    runs: dict[str, list] = {}
    order = []
    for pair in seq:
        for how in pair:
            if pairs == 1 and order and how == order[-1]:
                continue                     # the shared 2-worker run
            runs.setdefault(how, []).append(_one(n, how))
            order.append(how)
            res["load_average"].append(os.getloadavg()[0])
            res["runs"] = {k: [list(v) for v in vals] for k, vals in runs.items()}
            res["order"] = order
            _save(f"scaling_{n}", res)
    for a, b in (("workers2", "inprocess"), ("workers1", "workers2")):
        m = min(len(runs.get(a, [])), len(runs.get(b, [])))
        if m == 0:
            continue
        wa, wb = (np.array([w for w, _ in runs[k][:m]]) for k in (a, b))
        ca, cb = (np.array([c for _, c in runs[k][:m]]) for k in (a, b))
        res[f"{a}_vs_{b}"] = {a: wa.tolist(), b: wb.tolist(), f"{a}_cpu": ca.tolist(),
                              f"{b}_cpu": cb.tolist(),
                              "ratio_median": float(np.median(wa / wb)),
                              "cpu_ratio_median": float(np.median(ca / cb))}
    _save(f"scaling_{n}", res)
    return res


def _tasks(batch: int, threads: int) -> int:
    """Tasks of a batch of ``batch`` rows on ``threads`` worker threads (DaskExecutor._cuts)."""
    import math

    from roa_cli.cluster.dask import MIN_TASK_ROWS, TASK_ROWS

    return max(math.ceil(batch / TASK_ROWS), min(threads, max(1, batch // MIN_TASK_ROWS)))


def model(workers=(8, 64, 512), trajectories: int = 10 ** 6, batches=(2048, 65536)) -> dict:
    """A random scheme of ``trajectories`` on W single-threaded workers, scan.batch B rows a
    round, from the measured costs. A round is cut into T tasks (DaskExecutor._cuts) of
    R = B / T rows; two rounds are in flight (the next one runs while the client writes
    this one), so min(W, 2 T) workers are busy, each at 1 / (kernel + encode + fixed / R)
    trajectories a second. The client takes 1 / client (cut, append, verdicts, flush) and the
    scheduler R / (3 round trips) (three tasks per R rows: simulate, shape, encode); the
    slowest of the three sets the wall. All costs are CPU seconds: each of the three is a
    process with a core of its own (the scheduler's: client and scheduler CPU per task of the
    local cluster, an upper bound)."""
    o = _load()["overhead"]
    k = (o["kernel_cpu_ms_per_trajectory"] + o["encode_cpu_ms_per_trajectory"]) / 1e3
    fixed = o["fixed_task_ms_on_worker"] / 1e3
    client = o["client_cpu_ms_per_trajectory"] / 1e3
    trip = o["scheduler_cpu_ms_per_task"] / 1e3
    out = {}
    for B in batches:
        for w in workers:
            T = _tasks(B, w)
            R = B / T
            rates = {"workers": min(w, 2 * T) / (k + fixed / R), "client": 1 / client,
                     "scheduler": R / (o["tasks_per_batch"] * trip)}
            limit = min(rates, key=rates.get)
            out[f"{w}@{B}"] = {"workers": w, "batch": B, "rows_per_task": R,
                               "rates_per_s": rates, "bottleneck": limit,
                               "hours": trajectories / rates[limit] / 3600,
                               "client_MB_per_s": rates[limit]
                               * o["bytes_to_client_per_trajectory"] / 1e6}
    _save("model", out)
    return out


def _f(v, spec=".3g") -> str:
    return "-" if v is None else format(v, spec)


def _quiet_reading(sc: dict) -> list[str]:
    """What the CPU seconds say a quiet 2-core machine would show: a run that keeps both
    cores busy takes its CPU seconds / 2, one worker keeps one core busy (the client needs
    little of the other)."""
    import numpy as np

    one, two = sc.get("workers1_vs_workers2", {}), sc.get("workers2_vs_inprocess", {})
    if "workers1_cpu" not in one or "inprocess_cpu" not in two:
        return []
    c1 = float(np.median(one["workers1_cpu"]))
    c2 = float(np.median(one["workers2_cpu"] + two["workers2_cpu"]))
    ci = float(np.median(two["inprocess_cpu"]))
    return [f"CPU-bound reading for a quiet machine: `--workers 1` about {c1:.0f} s (one "
            f"core), `--workers 2` about {c2 / 2:.0f} s ({c2:.0f} CPU seconds on 2 cores), "
            f"the in-process run about {ci / 2:.0f} s ({ci:.0f} CPU seconds on 2 threads): "
            f"at best {2 * c1 / c2:.2f}x from 1 to 2 workers, and 2 workers at "
            f"{c2 / ci:.2f} times the in-process run; worker start-up (serial, a few "
            f"seconds) and the last tasks' imbalance come on top. The cluster's own "
            f"bookkeeping (heartbeats, monitors, polls) costs CPU in proportion to wall "
            f"time, so on a loaded machine its CPU seconds overstate a quiet run's.", ""]


def render_section(data: dict) -> list[str]:
    """The Cluster section of docs/benchmarks.md from results/cluster-latest.json."""
    lines = ["## Cluster: the dask executor (bench/cluster.py)", ""]
    o = data.get("overhead")
    if o:
        R = o["rows_per_task"]
        cpu = o["kernel_cpu_ms_per_trajectory"] + o["encode_cpu_ms_per_trajectory"]
        lines += [
            f"Local cluster of 2 single-threaded worker processes, rows of the W3 grid "
            f"(constant family, t_end 2000), tasks of {R} rows; load average "
            f"{_f(o.get('load_average_before'), '.1f')} to {_f(o.get('load_average'), '.1f')} "
            f"on the 2 cores while measured (worker times are wall seconds on a worker; "
            f"their CPU seconds in brackets).", "",
            "| cost | value |", "| --- | --- |",
            f"| scheduler round trip per task (400 empty tasks at once) | "
            f"{_f(o['scheduler_round_trip_ms'])} ms |",
            f"| scheduler and client CPU per task (the same) | "
            f"{_f(o.get('scheduler_cpu_ms_per_task'))} ms |",
            f"| fixed cost of a task on the worker (1 row, t_end 0.5) | "
            f"{_f(o['fixed_task_ms_on_worker'])} ms |",
            f"| worker: simulation and keep per trajectory | "
            f"{_f(o['kernel_ms_per_trajectory'])} ms "
            f"({_f(o.get('kernel_cpu_ms_per_trajectory'))} ms) |",
            f"| worker: encoding per trajectory | {_f(o['encode_ms_per_trajectory'])} ms "
            f"({_f(o.get('encode_cpu_ms_per_trajectory'))} ms) |",
            f"| a task of {R} rows (median) | {_f(o['task_seconds_median'])} s |",
            f"| scheduler cost (3 tasks: simulate, shape, encode) / CPU time of the rows | "
            f"{_f(100 * o['overhead_share_at_task_rows'])} % |",
            f"| rows a task needs for a 1 % scheduler share (3 tasks' scheduler CPU against "
            f"the CPU time of its rows) | "
            f"{_f(300 * o['scheduler_cpu_ms_per_task'] / cpu, '.0f')} |",
            f"| samples per trajectory | {_f(o['samples_per_trajectory'], '.0f')} |",
            f"| sent to the client per trajectory (shape and encoded pieces) | "
            f"{_f(o['bytes_to_client_per_trajectory'] / 1e3)} kB |",
            f"| client per trajectory (cut the pieces, append, verdicts, flush) | "
            f"{_f(o['client_ms_per_trajectory'])} ms "
            f"({_f(o.get('client_cpu_ms_per_trajectory'))} ms) |", ""]
    for key in sorted(k for k in data if k.startswith("scaling_")):
        sc = data[key]
        n = sc["grid"]
        load = sc.get("load_average") or []
        lines += [f"Strong scaling, W3 at {n} x {n} (`roa scan studies/swing.yaml --families "
                  f"constant --scheme grid --grid p1=-1.5:1.5:{n} --grid p2=-1.5:1.5:{n}`), "
                  f"whole commands in alternated pairs, {sc['pairs']} pairs, median of the "
                  f"pair ratios; CPU seconds include the worker processes"
                  + (f"; load average {min(load):.1f} to {max(load):.1f} on the 2 cores from "
                     f"other work" if load else "")
                  + (f"; {sc['note']}" if sc.get("note") else "") + ":", ""]
        for name, res in sc.items():
            if "_vs_" not in name:
                continue
            walls = ", ".join(f"{k} {min(v):.1f}-{max(v):.1f} s"
                              for k, v in res.items() if isinstance(v, list)
                              and not k.endswith("_cpu"))
            cpus = ", ".join(f"{k[:-4]} {min(v):.1f}-{max(v):.1f} s"
                             for k, v in res.items() if isinstance(v, list)
                             and k.endswith("_cpu"))
            cpu = res.get("cpu_ratio_median")
            lines.append(f"- {name.replace('_vs_', ' / ')}: wall ratio "
                         f"{res['ratio_median']:.2f} ({walls})"
                         + (f"; CPU ratio {cpu:.2f} ({cpus})" if cpu is not None else ""))
        lines += [""] + _quiet_reading(sc)
    m = data.get("model")
    if m and o:
        lines += [f"Model, a random scheme of 10^6 such trajectories on W single-threaded "
                  f"workers (rates in trajectories per second; bench/cluster.py model; "
                  f"scan.batch B rows a round):", "",
                  "| workers | B | rows per task | workers' rate | client's rate | "
                  "scheduler's rate | bottleneck | minutes | client ingest MB/s |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for _, row in sorted(m.items(), key=lambda kv: (kv[1]["batch"], kv[1]["workers"])):
            r = row["rates_per_s"]
            lines.append(f"| {row['workers']} | {row['batch']} | {row['rows_per_task']:.0f} | "
                         f"{r['workers']:.0f} | {r['client']:.0f} | {r['scheduler']:.0f} | "
                         f"{row['bottleneck']} | {60 * row['hours']:.1f} | "
                         f"{row['client_MB_per_s']:.1f} |")
        lines += [""] + _model_reading(o)
    return lines


def _model_reading(o: dict) -> list[str]:
    """The model's reading in words, from the measured costs."""
    k = o["kernel_cpu_ms_per_trajectory"] + o["encode_cpu_ms_per_trajectory"]
    c = o["client_cpu_ms_per_trajectory"]
    t = o.get("scheduler_cpu_ms_per_task")
    if not t:
        return []
    mb = o["bytes_to_client_per_trajectory"] / 1e6 / (c / 1e3)
    at128 = 128 / (3 * t) * k / 1e3 * 1e3
    return [f"Reading: a worker spends {k:.2g} ms of CPU per trajectory (simulation, keep, "
            f"encoding), the client {c:.2g} ms (cut, append, verdicts, flush), so one client "
            f"keeps up with about {k / c:.0f} workers; beyond that the client is the limit "
            f"at about {1e3 / c:.0f} trajectories a second, and it then receives "
            f"{mb:.0f} MB/s of encoded pieces (a 1 Gbit/s link carries about 120 MB/s, so "
            f"on such a network the link comes first). The scheduler spends {t:.2g} ms per "
            f"task, three tasks per {o['rows_per_task']} rows: it keeps up with about "
            f"{at128:.0f} workers at tasks of 128 rows. A random scheme's two rounds in "
            f"flight must give every worker a task of that size: with scan.batch = 2048 "
            f"more than 16 workers get smaller tasks (down to 8 rows) and the scheduler "
            f"becomes the limit; a larger scan.batch (65536 in the table) keeps the tasks "
            f"at 128 rows.", ""]


def main(argv=None) -> None:
    """``make bench``'s part: overhead, scaling on W3's 201 x 201 grid, the model."""
    overhead()
    scaling(int((argv or ["201"])[0]))
    model()


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "overhead"
    if what == "overhead":
        print(json.dumps(overhead(), indent=1))
    elif what == "scaling":
        print(json.dumps(scaling(int(sys.argv[2]) if len(sys.argv) > 2 else 201), indent=1))
    elif what == "model":
        print(json.dumps(model(), indent=1))
    else:
        raise SystemExit(f"unknown part {what!r} (overhead, scaling, model)")
