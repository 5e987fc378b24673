"""Micro-benchmarks quoted in docstrings and notes (not part of ``make test``).

    python bench/micro.py idle-kernel     # one kernel call with every row already done
    python bench/micro.py profile-eval    # collocation Profile values at 1e5 points
    python bench/micro.py sup-push        # the fused sup-norm push, ns per sample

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
    from roa_cli.bifurcation import collocation as co

    mesh = co.Mesh.uniform(40, 4)
    rng = np.random.default_rng(0)
    p = co.Profile(mesh, rng.normal(size=(mesh.size, 2)))
    s = rng.uniform(0.0, 1.0, 100_000)
    print(f"Profile at 1e5 points {best_of(lambda: p(s)) * 1e3:.1f} ms")


def sup_push() -> None:
    from roa_cli import norms
    from roa_cli.dde.initial import constant_table

    rng = np.random.default_rng(1)
    B, dt, tau = 2000, 0.05, 20.0
    norm = norms.QuotientNorm(("a", "b"), tau, (1,), (0,), 2.0)
    state = norm.sliding_state(norm.initial_window(constant_table(rng.normal(size=(B, 2)), tau),
                                                   dt))
    samples = rng.normal(size=(B, 100, 2))
    state.push(samples)
    seconds = best_of(lambda: state.push(samples), number=40)
    print(f"sup push {seconds / (B * 100) * 1e9:.1f} ns per sample")


CASES = {"idle-kernel": idle_kernel, "profile-eval": profile_eval, "sup-push": sup_push}

if __name__ == "__main__":
    names = sys.argv[1:] or list(CASES)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        raise SystemExit(f"unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}")
    for name in names:
        CASES[name]()
