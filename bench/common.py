"""Shared pieces of the benchmarks: the W1 workload, the Q-norm by hand, peers' helpers.

W1 (issue 8): the swing study (eq:delayedSwingEq with eq:param_swing_eq: a = 0.05,
at = 0.125, w = 0.5, tau = 20, ye = asin(w)), a 32 x 32 grid of constant initial functions
phi = (p1, p2) on [-1, 1]^2, t_end = 1000, rtol = atol = 1e-6, early verdicts:

- converged at the first t with r(t) = ||x_t||_Q < 1e-3 (eq:QNorm_PC: r(t)^2 = x1(t)^2 +
  sup over [t - 20, t] of x2^2, the initial function included while t < 20);
- diverged as soon as |x_i| > 1e3;
- at t_end escaped if r >= 2, else undecided.

Nothing here is imported by roa itself; the peers (jitcdde, scipy) get the same equation
written by hand.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
from datetime import datetime, timezone

import numpy as np

A, AT, W, TAU = 0.05, 0.125, 0.5, 20.0
YE = math.asin(W)
T_END = 1000.0
RTOL = ATOL = 1e-6
DELTA = 1e-3          # converged_below
DIVERGED = 1e3        # diverged_above
ESCAPED = 2.0         # escaped_above
DT = 0.05             # output step of roa (and of the norm's samples)
CHUNK = 5.0           # verdict checks every 5 time units (the peers' chunks)
T_ERR = 100.0         # where errors against the tight reference are measured
GRID_N = 32


def grid(n: int = GRID_N) -> np.ndarray:
    """(n*n, 2) constant initial functions (p1, p2) on [-1, 1]^2, p1 the slow index."""
    g = np.linspace(-1.0, 1.0, n)
    p1, p2 = np.meshgrid(g, g, indexing="ij")
    return np.stack([p1.ravel(), p2.ravel()], axis=1)


def nearest_ids(points, n: int = GRID_N) -> list[int]:
    x0 = grid(n)
    return [int(np.argmin(np.sum((x0 - np.asarray(p)) ** 2, axis=1))) for p in points]


#: trajectories whose state at t = 100 is compared with the tight reference (those decided
#: before t = 100 are left out of the error table)
ERROR_IDS = nearest_ids([(0.1, 0.1), (-0.3, 0.4), (0.5, -0.5), (0.0, 0.8), (0.8, 0.0),
                         (-0.6, -0.2), (0.35, 0.35), (-0.9, 0.6)])


def swing_f(x1, x2, x2_delayed):
    """eq:delayedSwingEq, one state or numpy arrays."""
    return x2, -A * x2 - AT * x2_delayed + W - np.sin(x1 + YE)


def hermite_sup(anchors, comp: int, lo: float, hi: float) -> float:
    """sup over [lo, hi] of |y_comp| of the cubic Hermite spline through jitcdde's anchors
    (time, state, derivative): endpoint values and interior critical points per segment."""
    t = np.array([a[0] for a in anchors])
    y = np.array([a[1][comp] for a in anchors])
    d = np.array([a[2][comp] for a in anchors])
    lo, hi = max(lo, t[0]), min(hi, t[-1])
    i0 = max(int(np.searchsorted(t, lo, side="right")) - 1, 0)
    i1 = min(int(np.searchsorted(t, hi, side="left")), t.size - 1)
    t0, t1 = t[i0:i1], t[i0 + 1:i1 + 1]
    y0, y1, d0, d1 = y[i0:i1], y[i0 + 1:i1 + 1], d[i0:i1], d[i0 + 1:i1 + 1]
    h = t1 - t0
    # y(t0 + u h) = y0 + u h d0 + u^2 (3 (y1 - y0) - h (2 d0 + d1)) + u^3 (2 (y0 - y1) + h (d0 + d1))
    c1, c2, c3 = h * d0, 3 * (y1 - y0) - h * (2 * d0 + d1), 2 * (y0 - y1) + h * (d0 + d1)
    ulo = np.clip((lo - t0) / h, 0.0, 1.0)
    uhi = np.clip((hi - t0) / h, 0.0, 1.0)
    cand = [ulo, uhi]
    qa, qb, qc = 3 * c3, 2 * c2, c1
    disc = qb * qb - 4 * qa * qc
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        for root in ((-qb + sq) / (2 * qa), (-qb - sq) / (2 * qa),
                     np.where(qa == 0, -qc / qb, np.nan)):
            ok = np.isfinite(root) & (root >= ulo) & (root <= uhi)
            cand.append(np.where(ok, root, ulo))
    best = 0.0
    for u in cand:
        val = y0 + u * (c1 + u * (c2 + u * c3))
        best = max(best, float(np.max(np.abs(val))) if val.size else 0.0)
    return best


def verdict_at_end(r_end: float) -> str:
    return "escaped" if r_end >= ESCAPED else "undecided"


# -------------------------------------------------------------------------------------------
# scipy solve_ivp by the method of steps (the plain baseline, and the tight reference)


def mos_trajectory(p, t_end=T_END, rtol=RTOL, atol=ATOL, method="RK45", early=True,
                   t_record=T_ERR):
    """Method of steps on [k tau, (k+1) tau] with scipy.integrate.solve_ivp and dense output;
    the delayed x2 comes from the previous interval's dense solution. With ``early`` the same
    verdict rules as roa on the 0.05 sample grid. Returns dict(verdict, t_decided, steps,
    x_record)."""
    from scipy.integrate import solve_ivp

    p1, p2 = float(p[0]), float(p[1])
    prev = None
    y0 = np.array([p1, p2])
    steps = 0
    hist = np.full(int(round(TAU / DT)), abs(p2))   # |x2| at the last 400 samples (phi: p2)
    x_record = None
    k_total = 0
    n_int = int(math.ceil(t_end / TAU))
    for k in range(n_int):
        t0, t1 = k * TAU, min((k + 1) * TAU, t_end)
        if prev is None:
            def rhs(t, x):
                return swing_f(x[0], x[1], p2)
        else:
            sol_prev = prev

            def rhs(t, x, sol_prev=sol_prev):
                return swing_f(x[0], x[1], sol_prev(t - TAU)[1])
        sol = solve_ivp(rhs, (t0, t1), y0, method=method, rtol=rtol, atol=atol,
                        dense_output=True)
        if not sol.success:
            return dict(verdict="failed", t_decided=t0, steps=steps, x_record=x_record)
        steps += sol.t.size - 1
        if t0 <= t_record <= t1:
            x_record = sol.sol(t_record).tolist()
        if early:
            ks = np.arange(k_total if k == 0 else k_total + 1, int(round(t1 / DT)) + 1)
            ts = ks * DT
            xs = sol.sol(ts)
            bad = np.flatnonzero(np.any(np.abs(xs) > DIVERGED, axis=0))
            a2 = np.concatenate([hist, np.abs(xs[1])])
            L = hist.size
            from numpy.lib.stride_tricks import sliding_window_view
            win = sliding_window_view(a2, L + 1)[-ts.size:].max(axis=1)
            r = np.sqrt(xs[0] ** 2 + win ** 2)
            conv = np.flatnonzero(r < DELTA)
            first_bad = bad[0] if bad.size else None
            first_conv = conv[0] if conv.size else None
            if first_bad is not None and (first_conv is None or first_bad <= first_conv):
                return dict(verdict="diverged", t_decided=float(ts[first_bad]), steps=steps,
                            x_record=x_record)
            if first_conv is not None:
                return dict(verdict="converged", t_decided=float(ts[first_conv]),
                            steps=steps, x_record=x_record)
            hist = a2[-L:]
            k_total = int(ks[-1])
            r_end = float(r[-1])
        y0 = sol.y[:, -1]
        prev = sol.sol
    v = verdict_at_end(r_end) if early else "undecided"
    return dict(verdict=v, t_decided=float(t_end), steps=steps, x_record=x_record)


# -------------------------------------------------------------------------------------------
# the compiled fixed-step limit


def rk4_limit_kernel():
    """A hand-written compiled fixed-step RK4 for W1, one trajectory at a time: the delayed
    x2 from a ring of the last tau/h steps' cubic step polynomials (O(1), no search), the
    Q-norm's sliding sup of |x2| over [t - tau, t] by a monotone deque (O(1) amortised), the
    verdicts checked at every step (= every output sample, h = 0.05). This is what a code
    specialised to this one equation reaches on this machine ('the practical limit')."""
    import numba

    @numba.njit(error_model="numpy")
    def run(x0s, h, t_end, t_record, delta, diverged, escaped, out_v, out_t, out_steps,
            out_x):
        nlag = int(round(TAU / h))
        rec = int(round(t_record / h))
        B = x0s.shape[0]
        ring = np.empty((nlag, 4))         # x2's step polynomials of the last nlag steps
        cap = nlag + 2
        dq_i = np.empty(cap, dtype=np.int64)   # monotone deque of (step, |x2|)
        dq_v = np.empty(cap)
        for b in range(B):
            p1 = x0s[b, 0]
            p2 = x0s[b, 1]
            y0 = p1
            y1 = p2
            head = 0
            tail = 1
            dq_i[0] = 0                    # phi_2 = p2 on [-tau, 0]: one entry at step 0
            dq_v[0] = abs(p2)
            nsteps = int(round(t_end / h))
            verdict = 3                    # 0 conv 1 div 2 esc 3 undecided
            t_dec = t_end
            st = 0
            while st < nsteps:
                slot = st % nlag
                if st < nlag:
                    d0 = p2
                    dm = p2
                    d1 = p2
                else:
                    d0 = ring[slot, 0]
                    dm = ring[slot, 0] + 0.5 * (ring[slot, 1] + 0.5 * (ring[slot, 2]
                                                                      + 0.5 * ring[slot, 3]))
                    d1 = ring[slot, 0] + ring[slot, 1] + ring[slot, 2] + ring[slot, 3]
                k11 = y1
                k12 = -A * y1 - AT * d0 + W - math.sin(y0 + YE)
                a0 = y0 + 0.5 * h * k11
                a1 = y1 + 0.5 * h * k12
                k21 = a1
                k22 = -A * a1 - AT * dm + W - math.sin(a0 + YE)
                a0 = y0 + 0.5 * h * k21
                a1 = y1 + 0.5 * h * k22
                k31 = a1
                k32 = -A * a1 - AT * dm + W - math.sin(a0 + YE)
                a0 = y0 + h * k31
                a1 = y1 + h * k32
                k41 = a1
                k42 = -A * a1 - AT * d1 + W - math.sin(a0 + YE)
                ring[slot, 0] = y1
                ring[slot, 1] = h * k12
                ring[slot, 2] = h * (-1.5 * k12 + k22 + k32 - 0.5 * k42)
                ring[slot, 3] = h * (2.0 / 3.0 * (k12 - k22 - k32 + k42))
                y0 = y0 + h / 6.0 * (k11 + 2.0 * k21 + 2.0 * k31 + k41)
                y1 = y1 + h / 6.0 * (k12 + 2.0 * k22 + 2.0 * k32 + k42)
                st += 1
                if st == rec:
                    out_x[b, 0] = y0
                    out_x[b, 1] = y1
                if not (abs(y0) <= diverged and abs(y1) <= diverged):
                    verdict = 1
                    t_dec = st * h
                    break
                v = abs(y1)
                while tail > head and dq_v[(tail - 1) % cap] <= v:
                    tail -= 1
                dq_i[tail % cap] = st
                dq_v[tail % cap] = v
                tail += 1
                while dq_i[head % cap] < st - nlag:
                    head += 1
                m = dq_v[head % cap]
                r = math.sqrt(y0 * y0 + m * m)
                if r < delta:
                    verdict = 0
                    t_dec = st * h
                    break
                if st == nsteps:
                    verdict = 2 if r >= escaped else 3
            out_v[b] = verdict
            out_t[b] = t_dec
            out_steps[b] = st
        return 0

    return run


LIMIT_VERDICTS = ("converged", "diverged", "escaped", "undecided")


# -------------------------------------------------------------------------------------------
# measurement helpers


def machine() -> dict:
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    versions = {"python": platform.python_version()}
    for mod in ("numpy", "scipy", "numba", "llvmlite", "jitcdde", "symengine"):
        try:
            versions[mod] = __import__(mod).__version__
        except Exception:   # not installed (the bench reports it)
            versions[mod] = None
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, cwd=os.path.dirname(__file__)).stdout.strip()
    except OSError:
        commit = ""
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "versions": versions, "commit": commit, "loadavg_at_start": load,
            "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}


def emit(result: dict) -> None:
    """The child's one line of JSON on stdout, with the process's peak RSS and CPU time."""
    import resource

    use = resource.getrusage(resource.RUSAGE_SELF)
    result["peak_rss_mb"] = use.ru_maxrss / 1024.0      # KiB on Linux
    result["process_cpu"] = use.ru_utime + use.ru_stime
    sys.stdout.write(json.dumps(result) + "\n")
    sys.stdout.flush()


def timed_process(cmd: list[str], env: dict | None = None,
                  cwd: str | os.PathLike | None = None) -> tuple[int, str, str, dict]:
    """Run ``cmd`` as one whole process: (returncode, stdout, stderr, {wall_s, cpu_s,
    peak_rss_mb}) of that process alone (os.wait4's accounting of the child)."""
    import tempfile
    import time

    with tempfile.TemporaryFile() as fo, tempfile.TemporaryFile() as fe:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=fo, stderr=fe, env=env, cwd=cwd)
        _, status, ru = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        fo.seek(0)
        fe.seek(0)
        return (os.waitstatus_to_exitcode(status), fo.read().decode(), fe.read().decode(),
                {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime,
                 "peak_rss_mb": ru.ru_maxrss / 1024})
