"""The swing example (ex:swingEq), part (iv): secondary initial functions at tau = 20.

The paper: R_hat^T_Q = 0.503 from the constant family, all four families similar, below the
primary 0.65 and close to the unstable limit cycle's min_t ||x_t^LC||_Q = 0.507
(rem:StableManifold). Slow (the full 72-ray scan of four families, several minutes):
``make reproduce``. ``ROA_SWING_RUN=path/to/RUN.h5`` reuses a finished scan of
studies/swing.yaml (its /secondary group is replaced).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from roa_cli.dde.initial import HistoryTable
from roa_cli.scan.run import run_scan
from roa_cli.secondary import run_secondary
from roa_cli.study.load import load_study

SWING = Path(__file__).resolve().parents[2] / "studies" / "swing.yaml"
PAPER_R_T = 0.503
PAPER_R_LC = 0.507


def method_of_steps(table: HistoryTable, a=0.05, at=0.125, w=0.5, tau=20.0, t_end=2000.0,
                    blow=1e3) -> tuple[str, float]:
    """An independent integration of eq:delayedSwingEq from a tabulated phi: scipy's DOP853
    at rtol 1e-10 interval by interval (method of steps), the delayed x2 from the previous
    interval's dense output (from the table on the first one, split at its breaks). Verdicts
    as the engine's: diverged (|x_i| > blow), converged (||x_t||_Q < 1e-3 at t = k tau),
    escaped (>= 2 at t_end), undecided."""
    ye = np.arcsin(w)

    def from_table(s):
        return table.evaluate(np.atleast_1d(s), rows=np.zeros(np.size(s), dtype=int))[0, 1]

    def big(t, y):
        return np.max(np.abs(y)) - blow

    big.terminal = True
    prev = None
    y = table.values[0, -1].copy()
    r = np.inf
    for k in range(int(round(t_end / tau))):
        t0 = k * tau
        lag = from_table if prev is None else (lambda s, prev=prev: prev(s)[1])

        def f(t, y, lag=lag):
            return [y[1], -a * y[1] - at * lag(t - tau) + w - np.sin(y[0] + ye)]

        cuts = [t0, t0 + tau]
        if prev is None:
            cuts = sorted({0.0, tau} | {float(b) + tau for b in table.breaks
                                        if 0 < float(b) + tau < tau})
        sols = []
        for lo, hi in zip(cuts[:-1], cuts[1:]):
            sol = solve_ivp(f, (lo, hi), y, method="DOP853", rtol=1e-10, atol=1e-12,
                            dense_output=True, events=big)
            sols.append(sol)
            y = sol.y[:, -1]
            if sol.status == 1:
                return "diverged", float(sol.t[-1])
        r = float(np.hypot(y[0], max(_sup_x2(s, t0, t0 + tau) for s in sols)))
        if r < 1e-3:
            return "converged", t0 + tau
        edges = cuts

        def prev(s, sols=sols, edges=edges):
            i = int(np.clip(np.searchsorted(edges, s, side="right") - 1, 0, len(sols) - 1))
            return sols[i].sol(s)
    return ("escaped" if r >= 2.0 else "undecided"), t_end


def _sup_x2(sol, a, b) -> float:
    """max |x2| of one solve_ivp piece: its steps and a dense grid of [a, b] inside it."""
    tt = np.linspace(a, b, 4001)
    tt = tt[(tt >= sol.t[0]) & (tt <= sol.t[-1])]
    vals = np.abs(sol.y[1])
    if tt.size:
        vals = np.concatenate((vals, np.abs(sol.sol(tt)[1])))
    return float(np.max(vals))


@pytest.mark.reproduce
def test_swing_secondary_bound_reproduces_the_paper(tmp_path):
    path = os.environ.get("ROA_SWING_RUN")
    if not path:
        path = tmp_path / "swing.h5"
        run_scan(load_study(SWING), path, families=["constant", "jump", "cos", "sin"])
    res = run_secondary(path, refine=True)
    out = res.to_json()
    fams = out["families"]
    print(json.dumps({"R_hat_T": out["R_hat_T"], "family": out["R_hat_T_family"],
                      "R_hat_T_ref": out["R_hat_T_ref"], "R_hat_primary": out["R_hat_primary"],
                      "families": {k: {"R_hat_T": v["R_hat_T"], "t_min": v["t_min"],
                                       "refined": v["refine"]["R_hat_T"]}
                                   for k, v in fams.items()}}, indent=1))
    assert set(fams) == {"constant", "jump", "cos", "sin"}
    # verified, from the constant family, at least as good as the paper's 0.503
    assert out["verified"] and out["R_hat_T_family"] == "constant"
    assert 0.49 < out["R_hat_T"] <= PAPER_R_T + 1e-3
    # all families similar (the paper), all verified, all well below the primary bound
    for name, fam in fams.items():
        assert fam["verified"], name
        assert abs(fam["R_hat_T"] - out["R_hat_T"]) < 0.03 * out["R_hat_T"], name
        assert fam["R_hat_T"] < 0.8 * out["R_hat_primary"], name
        # the minimising state resembles the unstable limit cycle: its norm within 3 %
        assert abs(fam["R_hat_T"] / PAPER_R_LC - 1.0) < 0.03, name
    assert out["R_hat_T_ref"] <= out["R_hat_T"]
    # an independent integrator confirms the stored secondary functions' verdicts
    with h5py.File(path, "r") as f:
        for name in fams:
            g = f["secondary/families"][name]
            s = g["segment"]
            table = HistoryTable(s["theta"][...], s["values"][...][None],
                                 s["slopes"][...][None], s["breaks"][...])
            verdict, _ = method_of_steps(table)
            assert verdict in ("diverged", "escaped"), name
