"""Where `roa scan` spends its time, timed from inside without a profiler (issue 8 part 3).

    python bench/scan_shares.py W2          # the full star scan of the swing study
    python bench/scan_shares.py W3-101      # the 101 x 101 grid of its constant family

Runs ``run_scan`` in this process (numba on both cores, the run file in a temporary folder,
deleted afterwards) with wrappers that add up the wall time of its parts: the kernel calls
(``NumbaAdvance.__call__``, the lock-step kernel's included), ``integrate`` in all, its
per-batch norm window set-up (``norm_window``) and per-chunk verdicts (``chunk_verdicts``), r(t)
(``_SlidingWindow.push``), the sink (``TrajectorySet.chunk``, ``verdicts``, ``flush``, and
the time ``flush`` and later writes wait for the background writer), the initial functions
(``Family.norms``, ``Family.table``), ``Scanner.write_rays`` / ``write_bounds``; and, in the
writer thread, the sample writes themselves. Parts nest (integrate holds the kernel, r(t) and
the sink's chunk and verdicts), so the shares do not add up to 100 %. Prints one line per
part: seconds, share of ``run_scan``, calls and time a call, then how many samples r(t) took in how many pushes.
Not part of ``make test``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    which = argv[0] if argv else "W2"
    if which not in ("W2", "W3-101"):
        raise SystemExit("choose W2 or W3-101")
    import roa_cli.dde.solve as S
    import roa_cli.families as F
    import roa_cli.scan.run as RUN
    from roa_cli.dde import kernel
    from roa_cli.store import trajectories as T
    from roa_cli.study.load import load_study

    acc: dict[str, float] = {}
    ncalls: dict[str, int] = {}

    def wrap(owner, name, label):
        orig = getattr(owner, name)

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return orig(*a, **k)
            finally:
                acc[label] = acc.get(label, 0.0) + time.perf_counter() - t0
                ncalls[label] = ncalls.get(label, 0) + 1
        setattr(owner, name, timed)

    wrap(RUN, "integrate", "integrate")
    wrap(S, "norm_window", "integrate: norm window set-up")
    wrap(S, "chunk_verdicts", "integrate: chunk_verdicts")
    wrap(kernel.NumbaAdvance, "__call__", "kernel calls")
    wrap(S._SlidingWindow, "push", "r(t) (norm window push)")
    pushes = {"calls": 0, "rows": 0, "samples": 0}
    timed_push = S._SlidingWindow.push

    def counted_push(self, samples, valid):
        pushes["calls"] += 1
        pushes["rows"] += samples.shape[0]
        pushes["samples"] += samples.shape[0] * samples.shape[1]
        return timed_push(self, samples, valid)
    S._SlidingWindow.push = counted_push
    wrap(T.TrajectorySet, "chunk", "sink: chunk staging")
    wrap(T.TrajectorySet, "verdicts", "sink: verdicts (pieces gathered)")
    wrap(T.TrajectorySet, "flush", "sink: flush")
    wrap(T.TrajectorySet, "_wait_write", "sink: waiting for the writer")
    wrap(T.TrajectorySet, "_write_blocks", "writer thread: sample writes")
    wrap(T.codec, "encode", "writer thread: encode")
    wrap(F.Family, "norms", "initial functions: norms")
    wrap(F.Family, "table", "initial functions: tables")
    wrap(RUN.Scanner, "write_rays", "scan: write_rays")
    wrap(RUN.Scanner, "write_bounds", "scan: write_bounds")
    study = load_study(ROOT / "studies" / "swing.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.h5"
        t0 = time.perf_counter()
        if which == "W2":
            RUN.run_scan(study, path, families=["constant", "jump", "cos", "sin"])
        else:
            RUN.run_scan(study, path, families=["constant"], scheme="grid",
                         grid={"p1": (-1.5, 1.5, 101), "p2": (-1.5, 1.5, 101)})
        wall = time.perf_counter() - t0
    print(f"{which}: run_scan {wall:.1f} s")
    for label, sec in acc.items():
        k = ncalls.get(label, 0)
        print(f"  {label:34s} {sec:6.1f} s  {100 * sec / wall:5.1f} %  {k:6d} calls, "
              f"{sec / max(k, 1) * 1e6:8.0f} us a call")
    if pushes["calls"]:
        per = acc.get("r(t) (norm window push)", 0.0) / max(pushes["samples"], 1) * 1e9
        print(f"  r(t): {pushes['samples']:.3g} samples in {pushes['calls']} pushes of "
              f"{pushes['rows'] / pushes['calls']:.1f} rows on average, {per:.0f} ns a sample")


if __name__ == "__main__":
    main()
