"""``make bench``: run the W1 configurations, each in its own process, and write the results.

    python bench/run.py                 # everything (a few minutes)
    python bench/run.py --only jitcdde,roa-numba-2t
    python bench/run.py --render bench/results/w1-summary.json  # only redo docs/benchmarks.md

Every configuration of bench/w1.py runs in a fresh process, so peak RSS (ru_maxrss from
wait4) and thread settings are its own. Results go to bench/results/full/ (not committed) and
their summary to bench/results/w1-summary.json (bench/result_files.py); the table with ratios
first goes to docs/benchmarks.md. Nothing
here is part of ``make test``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402

import common as C  # noqa: E402
import result_files  # noqa: E402

ORDER = ["reference", "roa-numpy", "roa-numba-1t", "roa-numba-2t", "roa-numba-1t-c20",
         "roa-numba-2t-c20", "roa-numba-tsit5-1t-c20", "roa-numba-tsit5-2t-c20",
         "roa-numba-bs23-2t",
         "roa-numba-rk4-2t", "jitcdde", "scipy-mos", "limit-rk4", "rk4-throughput-1t",
         "rk4-throughput-2t", "compile-cold", "compile-warm"]
W1_ROWS = ["roa-numba-2t", "roa-numba-1t", "roa-numba-2t-c20", "roa-numba-1t-c20",
           "roa-numba-tsit5-2t-c20", "roa-numba-tsit5-1t-c20", "roa-numba-bs23-2t", "roa-numba-rk4-2t",
           "roa-numpy", "jitcdde", "scipy-mos", "limit-rk4"]
LABELS = {
    "roa-numba-2t": "roa numba rk45, 2 threads",
    "roa-numba-1t": "roa numba rk45, 1 thread",
    "roa-numba-2t-c20": "roa numba rk45, 2 threads, chunk_time 20",
    "roa-numba-1t-c20": "roa numba rk45, 1 thread, chunk_time 20",
    "roa-numba-tsit5-2t-c20": "roa numba tsit5, 2 threads, chunk_time 20",
    "roa-numba-tsit5-1t-c20": "roa numba tsit5, 1 thread, chunk_time 20",
    "roa-numba-bs23-2t": "roa numba bs23, 2 threads",
    "roa-numba-rk4-2t": "roa numba rk4 h = 0.05, 2 threads",
    "roa-numpy": "roa numpy rk45 (reference backend)",
    "jitcdde": "jitcdde 1.8 (C, Bogacki-Shampine), 1 core",
    "scipy-mos": "scipy solve_ivp RK45, method of steps, 1 core (extrapolated)",
    "limit-rk4": "compiled fixed-step RK4 h = 0.05, hand-written, 1 core",
}


def run_child(name: str, env_extra: dict | None = None) -> dict:
    """One configuration in a fresh process (it reports its own peak RSS, common.emit)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(env_extra or {})
    config = {"compile-cold": "compile", "compile-warm": "compile"}.get(name, name)
    t0 = time.perf_counter()
    # in an empty directory: jitcdde builds its C module with setuptools in the working
    # directory, which would read this project's pyproject.toml and refuse it
    with tempfile.TemporaryDirectory(prefix="roa-bench-") as work:
        proc = subprocess.run([sys.executable, os.path.join(HERE, "w1.py"), config],
                              capture_output=True, env=env, text=True, cwd=work)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"config": name, "error": proc.stderr.strip().splitlines()[-5:],
                "process_elapsed": elapsed}
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["config"] = name
    result["process_elapsed"] = elapsed
    return result


#: configurations that take seconds: run ``repeat`` times, the fastest run is kept (on a shared
#: machine the minimum is the least disturbed measurement); all walls are recorded
REPEATABLE = {"roa-numba-1t", "roa-numba-2t", "roa-numba-1t-c20", "roa-numba-2t-c20",
              "roa-numba-bs23-2t", "roa-numba-rk4-2t", "jitcdde", "limit-rk4",
              "rk4-throughput-1t", "rk4-throughput-2t"}


def run_all(names: list[str], repeat: int = 3) -> dict:
    results = {}
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    cache = tempfile.mkdtemp(prefix="roa-bench-cache-")
    for name in names:
        sys.stderr.write(f"[bench] {name} ...\n")
        sys.stderr.flush()
        extra = None
        if name.startswith("compile-"):
            extra = {"NUMBA_CACHE_DIR": os.path.join(cache, "numba"),
                     "ROA_CACHE_DIR": os.path.join(cache, "roa")}
        runs = [run_child(name, extra) for _ in range(repeat if name in REPEATABLE else 1)]
        good = [r for r in runs if "error" not in r]
        res = min(good, key=lambda r: r.get("wall", 0.0)) if good else runs[0]
        if len(good) > 1:
            res["walls_of_repeats"] = [r["wall"] for r in good]
        results[name] = res
        with open(os.path.join(HERE, "results", "w1-partial.tmp"), "w") as fh:
            json.dump(results, fh)   # survives an interrupted run
        msg = res.get("error") or f"wall {res.get('wall', res.get('first_call', 0)):.2f} s"
        sys.stderr.write(f"[bench] {name}: {msg} (process {res['process_elapsed']:.0f} s)\n")
    return results


# -------------------------------------------------------------------------------------------
# summary


def _errors(res: dict, ref: dict) -> dict:
    errs = {}
    for key, want in ref.get("x_at_100", {}).items():
        got = res.get("x_at_100", {}).get(key)
        if want is not None and got is not None:
            errs[key] = float(np.max(np.abs(np.asarray(got) - np.asarray(want))))
    return errs


def summarize(results: dict) -> dict:
    ref = results.get("reference", {})
    tight = ref.get("tight_verdict")
    base = results.get("roa-numpy", {}).get("verdict")
    rows = {}
    for name in W1_ROWS:
        res = results.get(name)
        if not res or "error" in res:
            continue
        B = res["trajectories"]
        if "steps" in res:
            steps = np.asarray(res["steps"], dtype=float)
            verdicts = res["verdict"]
        else:   # scipy: a sample
            steps = np.asarray(list(res["steps_sample"].values()), dtype=float)
            verdicts = None
        row = {"label": LABELS[name], "wall_s": res["wall"], "cpu_s": res["cpu"],
               "threads": res["threads"], "ms_per_trajectory": 1e3 * res["wall"] / B,
               "steps_per_trajectory": float(steps.mean()),
               "trajectory_steps_per_s": float(steps.mean() * B / res["wall"]),
               "peak_rss_mb": res.get("peak_rss_mb"),
               "compile_s": res.get("compile", res.get("warmup")),
               "kernel_wall_s": res.get("kernel_wall")}
        errs = _errors(res, ref)
        row["error_at_100_max"] = max(errs.values()) if errs else None
        row["error_at_100"] = errs
        if verdicts is not None and tight is not None:
            row["verdicts_differing_from_tight"] = [i for i, (a, b) in enumerate(zip(verdicts,
                                                                                      tight))
                                                    if a != b]
        if verdicts is not None and base is not None:
            row["verdicts_differing_from_roa_numpy"] = [i for i, (a, b) in
                                                        enumerate(zip(verdicts, base)) if a != b]
        if verdicts is not None:
            row["verdict_counts"] = {v: verdicts.count(v) for v in sorted(set(verdicts))}
        else:
            samp = res["verdict_sample"]
            row["verdicts_differing_from_tight"] = [int(i) for i, v in samp.items()
                                                    if tight is not None and tight[int(i)] != v]
            row["extrapolated_from"] = res["extrapolated_from"]
        rows[name] = row
    ratios = {}

    def ratio(key, a, b, field="wall_s", den_field=None):
        """rows[b][field] / rows[a][den_field or field], when both runs are there."""
        if a in rows and b in rows:
            num, den = rows[b].get(field), rows[a].get(den_field or field)
            if num is not None and den:
                ratios[key] = num / den

    ratio("jitcdde / roa numba 1 thread (wall)", "roa-numba-1t", "jitcdde")
    ratio("jitcdde / roa numba 1 thread (CPU)", "roa-numba-1t", "jitcdde", "cpu_s")
    ratio("jitcdde / roa numba 2 threads (wall)", "roa-numba-2t", "jitcdde")
    ratio("jitcdde / roa numba 1 thread, chunk 20 (wall)", "roa-numba-1t-c20", "jitcdde")
    ratio("jitcdde / roa numba 1 thread, chunk 20 (CPU)", "roa-numba-1t-c20", "jitcdde",
          "cpu_s")
    ratio("jitcdde / roa numba 2 threads, chunk 20 (wall)", "roa-numba-2t-c20", "jitcdde")
    ratio("roa numba 1 thread / fixed-step limit (wall)", "limit-rk4", "roa-numba-1t")
    ratio("roa numba 1 thread / fixed-step limit (CPU)", "limit-rk4", "roa-numba-1t",
          "cpu_s")
    ratio("roa numba 2 threads / fixed-step limit (wall)", "limit-rk4", "roa-numba-2t")
    ratio("roa numba 1 thread, chunk 20 / fixed-step limit (CPU)", "limit-rk4",
          "roa-numba-1t-c20", "cpu_s")
    ratio("roa numba 2 threads, chunk 20 / fixed-step limit (wall)", "limit-rk4",
          "roa-numba-2t-c20")
    ratio("roa numba kernel only, 1 thread / fixed-step limit (wall)", "limit-rk4",
          "roa-numba-1t", "kernel_wall_s", "wall_s")
    ratio("roa numba kernel only, 1 thread, chunk 20 / fixed-step limit (wall)", "limit-rk4",
          "roa-numba-1t-c20", "kernel_wall_s", "wall_s")
    ratio("jitcdde / roa numba tsit5 1 thread, chunk 20 (wall)", "roa-numba-tsit5-1t-c20",
          "jitcdde")
    ratio("jitcdde / roa numba tsit5 2 threads, chunk 20 (wall)", "roa-numba-tsit5-2t-c20",
          "jitcdde")
    ratio("roa numpy / roa numba 1 thread (wall)", "roa-numba-1t", "roa-numpy")
    ratio("scipy method of steps / roa numba 1 thread (wall)", "roa-numba-1t", "scipy-mos")
    ratio("steps bs23 / steps rk45", "roa-numba-2t", "roa-numba-bs23-2t",
          "steps_per_trajectory")
    ratio("steps jitcdde / steps roa rk45", "roa-numba-2t", "jitcdde", "steps_per_trajectory")
    ratio("steps rk45 / steps tsit5", "roa-numba-tsit5-2t-c20", "roa-numba-2t-c20",
          "steps_per_trajectory")
    through = {}
    for name in ("rk4-throughput-1t", "rk4-throughput-2t"):
        res = results.get(name)
        if res and "error" not in res:
            through[name] = {
                "trajectories": res["trajectories"], "threads": res["threads"],
                "total_steps": res["total_steps"], "wall_s": res["wall"],
                "kernel_wall_s": res["kernel_wall"],
                "steps_per_s_per_core": res["total_steps"] / res["wall"] / res["threads"],
                "kernel_steps_per_s_per_core": res["total_steps"] / res["kernel_wall"]
                / res["threads"], "peak_rss_mb": res.get("peak_rss_mb")}
            if res.get("steady_kernel_wall"):
                through[name]["steady_wall_s"] = res["steady_wall"]
                through[name]["steady_steps_per_s_per_core"] = (
                    res["total_steps"] / res["steady_wall"] / res["threads"])
                through[name]["steady_kernel_steps_per_s_per_core"] = (
                    res["total_steps"] / res["steady_kernel_wall"] / res["threads"])
    comp = {k: results[k] for k in ("compile-cold", "compile-warm") if k in results}
    return {"rows": rows, "ratios": ratios, "throughput": through, "compile": comp,
            "reference": {"tight_wall_s": ref.get("tight_wall"), "scipy_wall_s": ref.get("wall"),
                          "tight_counts": ({v: tight.count(v) for v in sorted(set(tight))}
                                           if tight else None)}}


def _fmt(x, spec=".3g"):
    return "-" if x is None else format(x, spec)


def _yardsticks() -> list[str]:
    """The yardstick section (bench/yardsticks.py), from its latest results."""
    import yardsticks

    return yardsticks.render_section(result_files.load("yardsticks") or {})


def render(doc: dict) -> str:
    s = doc["summary"]
    m = doc["machine"]
    v = m["versions"]
    lines = ["# Benchmarks", "",
             "Generated by `make bench` (bench/run.py; workloads in bench/w1.py and "
             "bench/common.py). Absolute times on a shared 2-core machine are noise; the "
             "ratios, measured back to back, are the result. Raw numbers: "
             "`bench/results/w1-summary.json` (full arrays in bench/results/full/, not committed).", "",
             f"Machine: {m['cpu']}, {m['cores']} cores, {m['platform']}; load average at "
             f"start {_fmt(m['loadavg_at_start'][0] if m['loadavg_at_start'] else None)}. "
             f"Date: {m['date']}. Commit: {m['commit'] or '-'}.", "",
             "Versions: " + ", ".join(f"{k} {val}" for k, val in v.items() if val) + ".", "",
             *_yardsticks(),
             "## W1 in process: swing study, 32 x 32 constant initial functions, t_end = 1000, "
             "rtol = atol = 1e-6, early verdicts", "",
             "Each configuration is timed inside its process, compilation and imports excluded. "
             "The 'jitcdde' row here is bench/w1.py's own harness, which computes the exact "
             "sup of jitcdde's spline in Python after every chunk: a slower peer than the loop "
             "a user writes, so its ratios flatter roa. The ratios to quote are the yardsticks "
             "above (whole processes, the user-style peer, the limit at equal accuracy).", "",
             "### Ratios", "", "| ratio | value | target (issue 8) |", "| --- | --- | --- |"]
    targets = {k: ">= 5" for k in s["ratios"] if k.startswith("jitcdde / roa numba 1")}
    targets.update({k: ">= 8" for k in s["ratios"] if k.startswith("jitcdde / roa numba 2")})
    targets.update({k: "<= 2" for k in s["ratios"] if "fixed-step limit" in k})
    for key, val in s["ratios"].items():
        lines.append(f"| {key} | {val:.2f} | {targets.get(key, '')} |")
    lines += ["", "### Runs", "",
              "| run | wall s | CPU s | ms / trajectory | steps / trajectory | "
              "trajectory-steps / s | peak RSS MB | max error at t = 100 | verdicts != tight "
              "| verdicts != roa numpy |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, row in s["rows"].items():
        dt = row.get("verdicts_differing_from_tight")
        dn = row.get("verdicts_differing_from_roa_numpy")
        lines.append(
            f"| {row['label']} | {row['wall_s']:.2f} | {row['cpu_s']:.2f} | "
            f"{row['ms_per_trajectory']:.3f} | {row['steps_per_trajectory']:.0f} | "
            f"{row['trajectory_steps_per_s']:.3g} | {_fmt(row['peak_rss_mb'], '.0f')} | "
            f"{_fmt(row['error_at_100_max'], '.2e')} | "
            f"{'-' if dt is None else len(dt)} | {'-' if dn is None else len(dn)} |")
    lines += ["", "Notes:", "",
              "- Quick runs were repeated (--repeat) and the fastest kept; the machine is "
              "shared with other jobs, so CPU seconds are the steadier measure of one thread. "
              "Wall and CPU exclude compilation and a 2-trajectory warm-up (reported below); "
              "roa's include everything around the kernel (initial steps, norm windows, "
              "verdicts, sinks). For roa numba the time inside the kernel calls was "
              + ", ".join(f"{LABELS[n]}: {r['kernel_wall_s']:.2f} s"
                          for n, r in s["rows"].items() if r.get("kernel_wall_s")) + ".",
              "- 'max error at t = 100': the largest |x_i(100) - x_ref,i(100)| over the "
              f"trajectories of ERROR_IDS still running at t = 100; the reference is scipy "
              "DOP853 by the method of steps at rtol = atol = 1e-12. Equal tolerances are not "
              "equal accuracy: jitcdde's error test is per component, roa's an RMS norm.",
              "- 'verdicts != tight': trajectories whose verdict differs from roa numba rk45 "
              "at rtol = atol = 1e-10 (" + str(s["reference"]["tight_counts"]) + "). They lie "
              "on the boundary of the basin, where the verdict is decided by digits "
              "below the tolerance.",
              "- jitcdde checks its verdicts every 5 time units (after `integrate(T)`: |x(T)| "
              "first, then the exact sup of its Hermite spline over the last 20 time units); "
              "roa and the fixed-step limit at every output sample (0.05). jitcdde's steps "
              "were counted in a second, untimed pass.",
              "- scipy: " + (f"{s['rows']['scipy-mos'].get('extrapolated_from')} trajectories "
                             "measured, times scaled to 1024." if "scipy-mos" in s["rows"]
                             else "not run."), ""]
    if s["throughput"]:
        lines += ["## Fixed-step rk4 throughput (target >= 1.5e7 trajectory-steps / s / core "
                  "at batches >= 1e4)", "",
                  "| threads | trajectories | steps | wall s | trajectory-steps / s / core | "
                  "same, kernel only | second run: wall s | second run: per core | "
                  "second run: kernel only | peak RSS MB |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for row in s["throughput"].values():
            lines.append(f"| {row['threads']} | {row['trajectories']} | {row['total_steps']} | "
                         f"{row['wall_s']:.2f} | {row['steps_per_s_per_core']:.3g} | "
                         f"{row['kernel_steps_per_s_per_core']:.3g} | "
                         f"{_fmt(row.get('steady_wall_s'), '.2f')} | "
                         f"{_fmt(row.get('steady_steps_per_s_per_core'), '.3g')} | "
                         f"{_fmt(row.get('steady_kernel_steps_per_s_per_core'), '.3g')} | "
                         f"{_fmt(row['peak_rss_mb'], '.0f')} |")
        lines += ["", "Swing system, 100 x 100 constant initial functions on [-0.5, 0.5]^2, "
                  "t_end = 50, no early verdicts (every trajectory runs 1000 steps). The "
                  "second run is the same workload again in the same process: the step-record "
                  "ring (64 MB) is already in memory, as in a long scan; the first also pays "
                  "its page faults.", ""]
    if s["compile"]:
        lines += ["## Compilation", ""]
        for key, res in s["compile"].items():
            if "error" in res:
                lines.append(f"- {key}: failed ({res['error']})")
                continue
            log = res.get("compile_log") or [{}]
            parts = "; ".join(
                f"{e.get('part', 'kernel')} {e.get('seconds', float('nan')):.2f} s "
                f"({'from the disk cache' if e.get('cache_hit') else 'compiled'})"
                for e in log)
            lines.append(f"- {key}: first integrate call {res['first_call']:.2f} s "
                         f"({parts}; generated rhs {res['rhs']:.2f} s).")
        lines += ["", "The cold run uses an empty NUMBA_CACHE_DIR; the warm run is a second "
                  "process with the same directory. The parallel driver serves every system "
                  "and is compiled once per machine; the row stepper once per tableau and "
                  "shape (n, number of delays, delayed states), whatever the system and its "
                  "parameter values (the right-hand side is a function pointer).", ""]
    w2w5 = result_files.load("w2w5")
    if w2w5 is not None:
        import w2_w5
        lines += w2_w5.render_section(w2w5)
    clus = os.path.join(HERE, "results", "cluster-latest.json")
    if os.path.exists(clus):
        import cluster
        with open(clus) as fh:
            lines += cluster.render_section(json.load(fh))
    notes = os.path.join(HERE, "notes.md")
    if os.path.exists(notes):
        with open(notes) as fh:
            lines += ["", fh.read().strip(), ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="comma-separated configurations (default: all)")
    ap.add_argument("--render", help="re-render docs/benchmarks.md from a results JSON")
    ap.add_argument("--no-w2w5", action="store_true",
                    help="skip W2 - W5 (bench/w2_w5.py; run by default without --only)")
    ap.add_argument("--no-yardsticks", action="store_true",
                    help="skip W1 against the peer and the compiled limit (bench/yardsticks.py)")
    ap.add_argument("--pairs", type=int, default=5,
                    help="alternated pairs of the yardstick runs (default 5)")
    ap.add_argument("--no-cluster", action="store_true",
                    help="skip the dask executor's part (bench/cluster.py)")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs of each quick configuration; the fastest is kept (default 3)")
    args = ap.parse_args(argv)
    if args.render:
        with open(args.render) as fh:
            doc = json.load(fh)
    else:
        names = args.only.split(",") if args.only else ORDER
        machine = C.machine()
        results = run_all(names, args.repeat)
        if args.only:   # merge into the latest full run (a summary cannot be re-summarised)
            old = result_files.load("w1")
            if old is not None and result_files.is_full(old):
                old["results"].update(results)
                results = old["results"]
        if not args.only and not args.no_yardsticks:
            import yardsticks
            yardsticks.main(["--pairs", str(args.pairs)])
        if not args.only and not args.no_w2w5:
            import w2_w5
            w2_w5.main([])
        if not args.only and not args.no_cluster:
            import cluster
            cluster.main([])
        doc = {"machine": machine, "results": results}
        doc["summary"] = summarize(results)
        result_files.save("w1", doc, stamped=True)
    if result_files.is_full(doc):
        doc["summary"] = summarize(doc["results"])
    with open(os.path.join(ROOT, "docs", "benchmarks.md"), "w") as fh:
        fh.write(render(doc))
    sys.stderr.write("[bench] wrote docs/benchmarks.md, bench/results/w1-summary.json and "
                     "bench/results/full/w1-latest.json\n")
    for key, val in doc["summary"]["ratios"].items():
        sys.stderr.write(f"  {key}: {val:.2f}\n")


if __name__ == "__main__":
    main()
