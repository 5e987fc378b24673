"""W2 - W5 of issue 8: whole `roa` commands, each in its own process, timed from outside.

    W2  roa scan studies/swing.yaml --families constant,jump,cos,sin        (72 rays, t_end 2000)
    W3  roa scan studies/swing.yaml --families constant --scheme grid
            --grid p1=-1.5:1.5:N --grid p2=-1.5:1.5:N                      (N = 201; 101 quick)
    W4  roa scan studies/scalar_tau5.yaml (its four families, star scan)
    W5  roa bifurcate on studies/swing.yaml with bifurcation.range [0, 20]

    python bench/w2_w5.py                  # all, W3 at 201 x 201
    python bench/w2_w5.py W2 W3-101 W5     # some (merged into results/w2w5-summary.json)

Per run: wall and CPU seconds of the process (os.wait4: user + system), its peak RSS, the size
of the run file; for scans also trajectories, steps (accepted) per trajectory and
trajectory-steps per second of CPU, read back from the run file. Targets: W2 < 60 s, W3 < 300 s,
W5 < 120 s, peak RSS < 2 GB.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
import common as C  # noqa: E402
import result_files  # noqa: E402
ROA = str(Path(sys.executable).with_name("roa"))
SWING = ROOT / "studies" / "swing.yaml"
SCALAR = ROOT / "studies" / "scalar_tau5.yaml"

TARGETS = {"W2": 60.0, "W3": 300.0, "W3-101": None, "W5": 120.0, "W4": None}
RSS_TARGET_MB = 2048.0


def derived(study: Path, old: str, new: str, where: Path) -> Path:
    """A copy of ``study`` with the one line that starts with ``old`` replaced by ``new``."""
    lines = study.read_text().splitlines()
    hits = [i for i, s in enumerate(lines) if s.startswith(old)]
    if len(hits) != 1:
        raise SystemExit(f"{old!r} starts {len(hits)} lines of {study}")
    lines[hits[0]] = new
    out = where / f"derived-{study.name}"
    out.write_text("\n".join(lines) + "\n")
    return out


def workload(name: str, work: Path) -> tuple[list[str], str]:
    out = str(work / f"{name}.h5")
    if name == "W2":
        return [ROA, "scan", str(SWING), "-o", out, "--families", "constant,jump,cos,sin",
                "--quiet", "--json"], "star scan, 4 families x 72 rays, t_end 2000"
    if name.startswith("W3"):
        n = 101 if name == "W3-101" else 201
        return [ROA, "scan", str(SWING), "-o", out, "--families", "constant", "--scheme", "grid",
                "--grid", f"p1=-1.5:1.5:{n}", "--grid", f"p2=-1.5:1.5:{n}", "--quiet",
                "--json"], f"grid {n} x {n}, constant family, t_end 2000"
    if name == "W4":
        return [ROA, "scan", str(SCALAR), "-o", out, "--quiet", "--json"], \
            "scalar example tau = 5, four families, star scan, t_end 1000"
    if name == "W5":
        study = derived(SWING, "  range: [0, 25]", "  range: [0, 20]", work)
        return [ROA, "bifurcate", str(study), "-o", out, "--json"], \
            "roa bifurcate, tau in [0, 20], orbits from every Hopf point"
    raise SystemExit(f"unknown workload {name!r}")


def shown(cmd: list[str], work: Path) -> str:
    """The command as typed from the repository root (run files as RUN.h5)."""
    words = []
    for c in cmd:
        if c == ROA:
            c = "roa"
        elif c.startswith(str(work)):
            c = "RUN.h5" if c.endswith(".h5") else "derived-" + c.rsplit("derived-", 1)[-1]
        elif c.startswith(str(ROOT) + os.sep):
            c = os.path.relpath(c, ROOT)
        words.append(c)
    return " ".join(words)


def timed(cmd: list[str]) -> dict:
    """Run cmd; wall, CPU (user + system) and peak RSS of that process alone."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    rc, out, err, tm = C.timed_process(cmd, env=env, cwd=ROOT)
    if rc != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {rc}\n{err[-3000:]}")
    return {**tm, "stdout": json.loads(out) if out.strip().startswith("{") else out[-2000:]}


def scan_counts(path: Path) -> dict:
    """Trajectories and accepted steps of every family in a run file's /scan."""
    import h5py
    import numpy as np

    from roa_cli.store.trajectories import read_index

    traj = steps = 0
    fams = {}
    with h5py.File(path, "r") as f:
        for name, g in f["scan"].items():
            if not isinstance(g, h5py.Group) or "traj" not in g:
                continue
            idx = read_index(g)
            fams[name] = {"trajectories": len(idx), "steps": int(np.sum(idx.steps)),
                          "verdicts": {str(v): int(np.sum(idx.verdict == v))
                                       for v in np.unique(idx.verdict)}}
            traj += len(idx)
            steps += int(np.sum(idx.steps))
    return {"trajectories": traj, "steps": steps, "families": fams}


def run(name: str) -> dict:
    with tempfile.TemporaryDirectory(prefix="roa-bench-", dir=os.environ.get("TMPDIR")) as d:
        work = Path(d)
        cmd, what = workload(name, work)
        load = os.getloadavg()[0]
        res = {"name": name, "what": what, "load_at_start": load,
               "command": shown(cmd, work), **timed(cmd)}
        out = work / f"{name}.h5"
        res["file_mb"] = out.stat().st_size / 2 ** 20 if out.exists() else None
        if cmd[1] == "scan":
            res.update(scan_counts(out))
            res["steps_per_trajectory"] = res["steps"] / max(res["trajectories"], 1)
            res["trajectory_steps_per_cpu_s"] = res["steps"] / res["cpu_s"]
            res["ms_per_trajectory_cpu"] = 1e3 * res["cpu_s"] / max(res["trajectories"], 1)
        target = TARGETS.get(name)
        res["target_wall_s"] = target
        res["wall_over_target"] = None if target is None else res["wall_s"] / target
        res["rss_over_target"] = res["peak_rss_mb"] / RSS_TARGET_MB
        return res


def render_section(data: dict) -> list[str]:
    """The W2 - W5 table of docs/benchmarks.md (bench/run.py appends it)."""
    runs = data.get("runs", {})
    if not runs:
        return []
    m = data.get("machine", {})
    lines = ["## W2 - W5: whole commands (bench/w2_w5.py)", "",
             f"Raw numbers: `bench/results/w2w5-summary.json` ({m.get('date', '-')}, commit "
             f"{m.get('commit') or '-'}). Each command is one process, timed from outside: "
             "wall, CPU (user + system) and peak RSS of that process, numba on 2 threads. "
             "'wall / target' and 'RSS / 2 GB' are the ratios against issue 8.", "",
             "| workload | command | wall s | CPU s | wall / target | trajectories | "
             "steps / trajectory | trajectory-steps / CPU s | peak RSS MB | RSS / 2 GB | "
             "run file MB | load at start |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name in ("W2", "W3", "W3-101", "W4", "W5"):
        r = runs.get(name)
        if r is None:
            continue
        ratio = r.get("wall_over_target")
        spt = r.get("steps_per_trajectory")
        tps = r.get("trajectory_steps_per_cpu_s")
        lines.append(
            f"| {name}: {r['what']} | `{r['command']}` | {r['wall_s']:.1f} | "
            f"{r['cpu_s']:.1f} | {'-' if ratio is None else format(ratio, '.2f')} | "
            f"{r.get('trajectories') or '-'} | {'-' if spt is None else format(spt, '.0f')} | "
            f"{'-' if tps is None else format(tps, '.3g')} | {r['peak_rss_mb']:.0f} | "
            f"{r['rss_over_target']:.2f} | {r['file_mb'] or 0:.0f} | {r['load_at_start']:.2f} |")
    return lines + [""]


def main(argv: list[str]) -> None:
    names = argv or ["W2", "W3", "W4", "W5"]
    data = result_files.load("w2w5", {"runs": {}})
    data.pop("summarised", None)
    data["machine"] = C.machine()
    for n in names:           # one at a time: the machine has two cores
        res = run(n)
        data["runs"][n] = res
        result_files.save("w2w5", data)
        print(f"{n}: wall {res['wall_s']:.1f} s, CPU {res['cpu_s']:.1f} s, peak RSS "
              f"{res['peak_rss_mb']:.0f} MB, trajectories {res.get('trajectories')}, "
              f"file {res['file_mb'] or 0:.0f} MB", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
