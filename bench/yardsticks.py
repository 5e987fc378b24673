"""W1 against the yardsticks of ../shared/peers (issue 23): whole processes, alternated pairs.

    python bench/yardsticks.py [--pairs 5] [--peers DIR]

- The peer: ``w1_jitcdde.py`` (jitcdde written as a user writes it, its C compilation
  included), one whole process, against ``roa scan`` of the same 32 x 32 grid of constant
  initial functions (studies/swing.yaml with atol = 1e-6, t_end = 1000), one whole process,
  on 2 threads and on 1 (NUMBA_NUM_THREADS). The runs alternate peer, roa 2t, roa 1t, ...;
  each pair's ratio is taken and the median reported, for wall and CPU (user + system of
  the process, from wait4). Verdicts: the peer's against roa's in-process W1 run (bench/w1.py
  roa-numba-2t: the same settings and grid).
- The limit at equal accuracy: ``limit_w1.c`` (``cc -O3 -march=native``) at the h whose error
  at t = 100 (``limit_w1_error.c`` against h = 0.005) is nearest roa's error at t = 100 on
  the same five initial functions (rk45, rtol = atol = 1e-6; the reference is the same RK4
  at h = 0.005). Its process CPU time against roa's CPU time inside the scan (bench/w1.py
  roa-numba-2t: the integrate call, compilation and imports excluded).

Writes bench/results/yardsticks-summary.json (full: results/full/, not committed) and prints
the ratios as one JSON line; bench/run.py runs it and renders its section first.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import common as C  # noqa: E402
import result_files  # noqa: E402

#: the yardsticks' directory (ROA_PEERS overrides it: a checkout elsewhere)
PEERS = Path(os.environ.get("ROA_PEERS", ROOT.parent / "shared" / "peers"))
ROA = str(Path(sys.executable).with_name("roa"))
#: steps that divide tau = 20 (limit_w1.c needs the delayed values on its grid)
H_CANDIDATES = (0.05, 0.08, 0.1, 0.125, 0.16, 0.2, 0.25, 0.4, 0.5)
H_REF = 0.005
#: limit_w1_error.c's five constant initial functions
ERROR_POINTS = ((0.3, 0.2), (-0.5, 0.1), (0.1, -0.6), (0.6, 0.3), (-0.2, -0.4))


def timed(cmd: list[str], env: dict | None = None, cwd: str | None = None) -> dict:
    """One whole process: wall, CPU (user + system) and stdout."""
    rc, out, err, tm = C.timed_process(cmd, env=env, cwd=cwd)
    if rc != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {rc}:\n{err[-2000:]}")
    return {"wall": tm["wall_s"], "cpu": tm["cpu_s"], "stdout": out}


def build(work: Path) -> dict:
    """The limit's two programs, compiled as the peers' README says."""
    exe = {}
    for name in ("limit_w1", "limit_w1_error"):
        exe[name] = str(work / name)
        subprocess.run(["cc", "-O3", "-march=native", str(PEERS / f"{name}.c"), "-o",
                        exe[name], "-lm"], check=True)
    return exe


def limit_errors(exe: str) -> dict:
    """Max |x(100) - x_ref(100)| over the five functions, for each candidate h."""
    def states(h):
        out = subprocess.run([exe, repr(h)], capture_output=True, text=True, check=True).stdout
        return np.array([[float(v) for v in line.split()] for line in out.splitlines()])

    ref = states(H_REF)
    return {h: float(np.max(np.abs(states(h) - ref))) for h in H_CANDIDATES}, ref


def roa_error(ref: np.ndarray) -> float:
    """roa's (rk45, rtol = atol = 1e-6, the numba backend) max error at t = 100 on the five
    functions, against the RK4 reference at h = 0.005."""
    sys.path.insert(0, str(ROOT))
    from roa_cli.dde.initial import constant_table
    from roa_cli.dde.solve import SolveOptions, integrate
    import w1

    system, _ = w1.roa_setup()
    opt = SolveOptions(method="rk45", rtol=C.RTOL, atol=C.ATOL, t_end=C.T_ERR,
                       converged_below=0.0, diverged_above=(C.DIVERGED,),
                       escaped_above=C.ESCAPED, output_step=C.DT)
    x0 = np.array(ERROR_POINTS)
    sink = w1.Recorder(len(x0), range(len(x0)), int(round(C.T_ERR / C.DT)))
    integrate(system, constant_table(x0, C.TAU), opt, w1.NoVerdicts(), sink=sink,
              backend="numba")
    got = np.array([sink.record[i] for i in range(len(x0))])
    return float(np.max(np.abs(got - ref)))


def peer_error(ref: np.ndarray, work: Path) -> float:
    """The peer's max error at t = 100 on the five functions (jitcdde set up as
    w1_jitcdde.py: rtol = atol = 1e-6, constant past, step_on_discontinuities)."""
    os.chdir(work)   # jitcdde builds its module in the working directory
    from jitcdde import jitcdde, t, y
    from symengine import sin

    dde = jitcdde([y(1), -C.A * y(1) - C.AT * y(1, t - C.TAU) + C.W - sin(y(0) + C.YE)],
                  delays=[C.TAU], max_delay=C.TAU, verbose=False)
    dde.compile_C(simplify=False, do_cse=False, chunk_size=0, verbose=False)
    dde.set_integration_parameters(atol=C.ATOL, rtol=C.RTOL)
    got = []
    for p1, p2 in ERROR_POINTS:
        dde.purge_past()
        dde.constant_past([p1, p2], time=0.0)
        dde.step_on_discontinuities()
        got.append(dde.integrate(C.T_ERR))
    return float(np.max(np.abs(np.array(got) - ref)))


def w1_study(work: Path) -> Path:
    """studies/swing.yaml with atol = 1e-6 (W1's tolerances)."""
    text = (ROOT / "studies" / "swing.yaml").read_text()
    old = "  atol: 1.0e-8\n"
    if text.count(old) != 1:
        raise SystemExit(f"studies/swing.yaml: expected one line {old!r}")
    path = work / "w1.yaml"
    path.write_text(text.replace(old, "  atol: 1.0e-6\n"))
    return path


def roa_cmd(study: Path, out: Path) -> list[str]:
    return [ROA, "scan", str(study), "-o", str(out), "--families", "constant", "--scheme",
            "grid", "--grid", f"p1=-1:1:{C.GRID_N}", "--grid", f"p2=-1:1:{C.GRID_N}",
            "--t-end", repr(C.T_END), "--json", "--quiet"]


def pairs(work: Path, count: int, limit_exe: str, h: float) -> dict:
    """Alternated runs: peer, roa 2 threads, roa 1 thread, limit; per-pair ratios."""
    study = w1_study(work)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    runs = {"peer": [], "roa-2t": [], "roa-1t": [], "limit": [], "limit-h0.25": [],
            "roa-inside": []}
    peer_out = None
    for _ in range(count):
        r = timed([sys.executable, str(PEERS / "w1_jitcdde.py"), str(C.GRID_N)], env=env,
                  cwd=str(work))
        peer_out = json.loads(r.pop("stdout").strip().splitlines()[-1])
        runs["peer"].append(r)
        for threads in (2, 1):
            out = work / "w1.h5"
            if out.exists():
                out.unlink()
            r = timed(roa_cmd(study, out), env=dict(env, NUMBA_NUM_THREADS=str(threads)),
                      cwd=str(work))
            r["scan"] = json.loads(r.pop("stdout"))["families"]["constant"]["verdicts"]
            runs[f"roa-{threads}t"].append(r)
        for key, hh in (("limit", h), ("limit-h0.25", 0.25)):
            r = timed([limit_exe, repr(hh)])
            r["line"] = r.pop("stdout").strip()
            runs[key].append(r)
        r = timed([sys.executable, str(HERE / "w1.py"), "roa-numba-2t"],
                  env=env, cwd=str(work))
        w = json.loads(r.pop("stdout").strip().splitlines()[-1])
        runs["roa-inside"].append({"wall": w["wall"], "cpu": w["cpu"],
                                   "kernel_wall": w["kernel_wall"], "verdict": w["verdict"]})
    res = {"runs": runs, "pairs": count, "peer_result": peer_out}
    for key in ("limit", "limit-h0.25"):
        res[f"roa core time inside the scan / {key} (CPU)"] = statistics.median(
            q["cpu"] / p["cpu"] for p, q in zip(runs[key], runs["roa-inside"]))
    # the peer's verdicts are p2-major, bench/w1.py's p1-major
    n = C.GRID_N
    peer_v = np.array(peer_out["verdicts"]).reshape(n, n).T.ravel()
    roa_v = np.array(runs["roa-inside"][-1]["verdict"])
    res["verdicts_peer_vs_roa_differ"] = int(np.sum(peer_v != roa_v))
    res["verdict_counts"] = {"peer": peer_out["counts"],
                             "roa": {v: int(np.sum(roa_v == v)) for v in set(roa_v.tolist())}}
    for t in ("2t", "1t"):
        for field in ("wall", "cpu"):
            res[f"peer / roa {t} ({field})"] = statistics.median(
                p[field] / q[field] for p, q in zip(runs["peer"], runs[f"roa-{t}"]))
    for k, v in runs.items():
        for r in v:
            r.pop("verdict", None)
        res[f"median {k} wall"] = statistics.median(r["wall"] for r in v)
        res[f"median {k} cpu"] = statistics.median(r["cpu"] for r in v)
    return res


def render_section(res: dict) -> list[str]:
    """The yardstick section of docs/benchmarks.md (bench/run.py puts it first)."""
    if not res or "peer / roa 2t (wall)" not in res:
        return []
    load = res.get("load_at_start") or [None]
    pairs_n = res["pairs"]
    h = res["limit_h"]
    rows = [
        ("peer (jitcdde loop) / roa scan, 2 threads, whole process (wall)",
         res["peer / roa 2t (wall)"], ">= 8"),
        ("peer / roa scan, 2 threads, whole process (CPU)", res["peer / roa 2t (cpu)"], ""),
        ("peer / roa scan, 1 thread, whole process (wall)", res["peer / roa 1t (wall)"],
         ">= 5"),
        ("peer / roa scan, 1 thread, whole process (CPU)", res["peer / roa 1t (cpu)"], ">= 5"),
        (f"roa core time inside the scan / compiled limit at equal accuracy (h = {h:g}, CPU)",
         res["roa core time inside the scan / limit (CPU)"], "<= 3"),
        ("roa core time inside the scan / compiled limit at h = 0.25 (CPU)",
         res["roa core time inside the scan / limit-h0.25 (CPU)"], ""),
    ]
    med = lambda k: res.get(f"median {k}")
    lines = ["## W1 against the yardsticks (bench/yardsticks.py)", "",
             f"{res['machine']['date']}, {res['machine']['cpu']}, commit "
             f"{res['machine']['commit'] or '-'}. "
             f"{pairs_n} alternated pairs of whole processes (peer, roa 2 threads, roa 1 thread, "
             "limit, roa in-process); each pair's ratio, median over the pairs. Load average "
             f"at start {load[0]:.1f} on 2 cores (other jobs share the machine: the CPU ratios "
             "are the ones to trust).", "",
             "| ratio | value | target (issue 23) |", "| --- | --- | --- |"]
    lines += [f"| {k} | {v:.2f} | {t} |" for k, v, t in rows]
    errs = res["limit_errors_at_100"]
    lines += ["", "| run | median wall s | median CPU s |", "| --- | --- | --- |"]
    for key, label in (("peer", "peer: ../shared/peers/w1_jitcdde.py 32, whole process"),
                       ("roa-2t", "roa scan of the grid, 2 threads, whole process"),
                       ("roa-1t", "roa scan of the grid, 1 thread, whole process"),
                       ("roa-inside", "roa inside the scan (integrate call), 2 threads"),
                       ("limit", f"limit_w1.c at h = {h:g}"),
                       ("limit-h0.25", "limit_w1.c at h = 0.25")):
        lines.append(f"| {label} | {med(key + ' wall'):.2f} | {med(key + ' cpu'):.2f} |")
    lines += ["", f"- Error at t = 100 (max over limit_w1_error.c's five constant initial "
              f"functions, against RK4 at h = {H_REF}): roa rk45 (rtol = atol = 1e-6) "
              f"{res['roa_error_at_100']:.2e}, the peer {res['peer_error_at_100']:.2e}, the "
              "limit " + ", ".join(f"h = {k}: {v:.1e}" for k, v in errs.items()) + f". The "
              f"limit's h is the one whose error is nearest roa's: h = {h:g}. (On W1's "
              "ERROR_IDS, trajectories nearer the basin boundary, roa's error against DOP853 "
              "is larger, about 2.6e-4, which matches h = 0.25: that row is the issue's "
              "yardstick.)",
              f"- Verdicts: the peer and roa differ on {res['verdicts_peer_vs_roa_differ']} of "
              f"{C.GRID_N ** 2} ({res['verdict_counts']}); the peer checks every 5 time units "
              "with |x| at chunk ends, roa at every output sample with the Q-norm.",
              "- roa's whole process includes its imports, the kernel cache load and writing "
              "every trajectory to the HDF5 run file; the peer's includes its C compilation.",
              ""]
    return lines


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=5)
    a = ap.parse_args(argv)
    load = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="roa-yard-") as tmp:
        work = Path(tmp)
        exe = build(work)
        errs, ref = limit_errors(exe["limit_w1_error"])
        err_roa = roa_error(ref)
        err_peer = peer_error(ref, work)
        h = min(errs, key=lambda k: abs(np.log(errs[k] / err_roa)))
        res = {"load_at_start": load, "roa_error_at_100": err_roa,
               "peer_error_at_100": err_peer,
               "limit_errors_at_100": {repr(k): v for k, v in errs.items()}, "limit_h": h}
        res.update(pairs(work, a.pairs, exe["limit_w1"], h))
    res["load_at_end"] = os.getloadavg()
    res["machine"] = C.machine()
    result_files.save("yardsticks", res)
    print(json.dumps({k: v for k, v in res.items() if k not in ("runs", "peer_result")}))
    return res


if __name__ == "__main__":
    main()
