"""Where the fixed-step kernels' time goes: the rk4 throughput workload (bench/w1.py,
rk4-throughput) with variants of a stepper that leave one part of a step out.

    python bench/kernel_variants.py                      # the lock-step kernel, 3 rounds
    python bench/kernel_variants.py --kernel row         # the row stepper (rk4 forced onto it)
    python bench/kernel_variants.py base norec --rounds 5
    python bench/kernel_variants.py base --chunk 50      # each row through t_end in one call

Variants (the numbers they give are wrong on purpose; only their time counts):
  base       the stepper as it is
  norhs      no rhs call (row: k = -y instead; lock-step: the rhs's output kept from before)
  nolookup   no delayed-value lookups
  noout      no output samples
  noscatter  (lock-step) output samples computed, not written into the sample buffer
  norec      row: every record into slot 0 (no compaction); lock-step: records not written
  rowscatter (lock-step) each step's samples written lane by lane into the rows of the sample
             buffer, as before the per-tile staging (the comparison of docs/engine.md)

Each variant is generated from roa_cli/dde/kernel.py's build_kernel (or
roa_cli/dde/lockstep.py's build_tile) source by a textual edit, in a temporary module (never
installed). Variants run in alternation, one process each,
``--rounds`` times, and the fastest kernel time of each is kept: this machine's speed drifts by
up to 1.5x within minutes, so a variant measured minutes after another is no comparison.
Prints kernel trajectory-steps per second and its ratio to base (per step: a variant whose
wrong numbers make rows diverge early takes fewer steps). One thread, 10^4
trajectories, t_end 50 (1000 steps each), no early verdicts. Not part of ``make test``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

ROW_EDITS = {
    "norhs": [("rhs(yi, xd, kout)", "for m in range(n):\n"
               "                    kout[m] = -yi[m]")],
    "nolookup": [("                for k in range(K):\n                    sq = s_base",
                  "                for k in range(0):\n                    sq = s_base")],
    "noout": [("for kk in range(nextk, k_hi + 1):", "for kk in range(nextk, nextk):")],
    "norec": [("            slot = count[q]\n", "            slot = 0\n"),
              ("            count[q] = slot + 1\n", "")],
}
TILE_EDITS = {
    "norhs": [("                rhs(w)\n", "")],
    "nolookup": [("                for k in range(K):\n                    sq = s_base",
                  "                for k in range(0):\n                    sq = s_base")],
    "noout": [("for kk in range(nextk, k_hi + 1):", "for kk in range(nextk, nextk):")],
    "noscatter": [("                        buf[r, col, m] = stage[col, m, l]",
                   "                        pass")],
    "rowscatter": [("                        stage[col, m, l] = v\n",
                    "                        stage[0, m, l] = v\n"
                    "                for l in range(L):\n"
                    "                    if alive[l]:\n"
                    "                        r = lane_row[tile, l]\n"
                    "                        for m in range(n):\n"
                    "                            buf[r, col, m] = stage[0, m, l]\n"),
                   ("                        buf[r, col, m] = stage[col, m, l]",
                    "                        pass")],
    "norec": [("                        rec[tile, slot, o + l] = coef[j, m, l]",
               "                        pass")],
}
KERNELS = {"row": ("kernel.py", "def build_kernel(", "# all rows", ROW_EDITS, "build_kernel"),
           "lockstep": ("lockstep.py", "def build_tile(", "def _advance_tiles(", TILE_EDITS,
                        "build_tile")}
VARIANTS = ["base", *sorted(set(ROW_EDITS) | set(TILE_EDITS))]


def variant_source(name: str, which: str = "lockstep") -> str:
    """A module defining the stepper builder with the variant's edit applied."""
    filename, first, after, edits, _ = KERNELS[which]
    if name != "base" and name not in edits:
        raise SystemExit(f"variant {name} does not apply to the {which} kernel")
    src = (ROOT / "roa_cli" / "dde" / filename).read_text()
    start = src.index(first)
    end = src.index(after, start)
    body = src[start:end]
    for old, new in edits.get(name, []):
        if old not in body:
            raise SystemExit(f"variant {name}: the kernel source no longer contains {old!r}")
        body = body.replace(old, new)
    module = filename[:-3]
    head = (f"from roa_cli.dde import {module} as _source\n"
            "globals().update({k: v for k, v in vars(_source).items() if not k.startswith('__')})"
            "\n\n\n")
    # the last line of the slice may be a section comment: cut at the builder's return
    body = body[:body.rindex("    return ") + body[body.rindex("    return "):].index("\n") + 1]
    return head + body


def child(name: str, chunk: float, side: int, which: str) -> None:
    """One measurement in this process: prints a JSON line."""
    sys.path.insert(0, str(HERE))
    import numpy as np

    import w1
    from roa_cli.dde import kernel, lockstep, solve

    folder = Path(tempfile.mkdtemp(prefix="roa-kv-"))
    (folder / f"kv_{which}_{name}.py").write_text(variant_source(name, which))
    sys.path.insert(0, str(folder))
    module = __import__(f"kv_{which}_{name}")
    builder = KERNELS[which][4]
    setattr(kernel if which == "row" else lockstep, builder, getattr(module, builder))
    if which == "row":   # rk4 would go to the lock-step kernel
        solve.select_advance = (lambda backend, system, table, tab, bps=None:
                                kernel.NumbaAdvance(system, table, tab))
    g = np.linspace(-0.5, 0.5, side)
    p1, p2 = np.meshgrid(g, g, indexing="ij")
    x0 = np.stack([p1.ravel(), p2.ravel()], axis=1)
    res = w1.roa_run("numba", "rk4", 1, x0=x0, t_end=50.0, norm=w1.NoVerdicts(), chunk=chunk)
    steps = int(np.sum(res["steps"]))
    print(json.dumps({"variant": name, "kernel_s": res["kernel_wall"], "wall_s": res["wall"],
                      "steps": steps}))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("variants", nargs="*", help=f"some of {', '.join(VARIANTS)} (default: all)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--chunk", type=float, default=5.0, help="chunk_time (default 5)")
    ap.add_argument("--side", type=int, default=100, help="grid side (side^2 trajectories)")
    ap.add_argument("--kernel", choices=sorted(KERNELS), default="lockstep")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child(args.child, args.chunk, args.side, args.kernel)
    edits = KERNELS[args.kernel][3]
    names = args.variants or ["base", *edits]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant(s) {', '.join(unknown)}; choose from {', '.join(VARIANTS)}")
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_NUM_THREADS="1")
    best: dict[str, dict] = {}
    for rnd in range(args.rounds):
        for name in names:
            cmd = [sys.executable, __file__, "--child", name, "--chunk", str(args.chunk),
                   "--side", str(args.side), "--kernel", args.kernel]
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True,
                                 cwd=tempfile.gettempdir())
            res = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"round {rnd + 1} {name}: kernel {res['kernel_s']:.2f} s", file=sys.stderr)
            if name not in best or res["kernel_s"] < best[name]["kernel_s"]:
                best[name] = res
    ref = best.get("base")
    for name in names:
        r = best[name]
        rate = r["steps"] / r["kernel_s"]
        rel = f", {rate / (ref['steps'] / ref['kernel_s']):.2f} x base" if ref else ""
        print(f"{name:9s} kernel {r['kernel_s']:.2f} s for {r['steps']} steps, "
              f"{rate:.3g} trajectory-steps/s{rel}")


if __name__ == "__main__":
    main()
