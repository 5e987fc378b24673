"""Writing the results of ``roa secondary`` to ``/secondary`` of the run file
(layout: docs/secondary.md, section 6)."""

from __future__ import annotations

from typing import Optional

import h5py
import numpy as np

from roa_cli.dde.initial import HistoryTable
from roa_cli.secondary.results import Candidate, FamilyResult, SecondaryResult
from roa_cli.store.runfile import TEXT, replace_group
from roa_cli.store.schema import CHECKSUM, text_dataset


def text_or(v) -> str:
    return "" if v is None else str(v)


def nan_or(v) -> float:
    return np.nan if v is None else float(v)


def write_table(g: h5py.Group, table: HistoryTable, doc: str) -> None:
    g.attrs["description"] = doc
    th = g.create_dataset("theta", data=table.theta, **CHECKSUM)
    th.attrs["description"] = "nodes in [-tau_max, 0]; a repeated node is a jump (left value first)"
    g.create_dataset("values", data=table.values[0], **CHECKSUM).attrs["description"] = \
        "phi at the nodes (J, n)"
    g.create_dataset("slopes", data=table.slopes[0], **CHECKSUM).attrs["description"] = \
        "d phi / d theta at the nodes (J, n), cubic Hermite between nodes"
    g.create_dataset("breaks", data=table.breaks, **CHECKSUM).attrs["description"] = \
        "theta where phi or a derivative may be discontinuous"


def write_candidates(g: h5py.Group, cands: list[Candidate]) -> None:
    cg = replace_group(g, "candidates")
    cg.attrs["description"] = ("the smallest minimising states of the set's trajectories, "
                               "rebuilt and (with verification) re-simulated")
    C = len(cands)
    cols = {
        "group": ([c.group for c in cands], TEXT, "trajectory set of the source trajectory"),
        "row": (np.array([c.row for c in cands], dtype=np.int64), None,
                "source trajectory row"),
        "t_min": (np.array([c.t_min for c in cands], dtype=float), None,
                  "time of the minimising state"),
        "r_sampled": (np.array([c.segment.r_sampled for c in cands], dtype=float), None,
                      "stored r(t_min)"),
        "norm": (np.array([c.norm for c in cands], dtype=float), None,
                 "||x_{t_min}||_X of the rebuilt table"),
        "verified": (np.array([c.verified for c in cands], dtype=bool), None,
                     "re-simulation non-convergent"),
        "verification": ([("" if c.outcome is None else c.outcome.verdict) for c in cands],
                         TEXT, "verdict of the re-simulation ('' not run)"),
        "verification_reason": ([("" if c.outcome is None else c.outcome.reason)
                                 for c in cands], TEXT, "why"),
        "verification_row": (np.array([-1 if c.outcome is None else c.outcome.row
                                       for c in cands], dtype=np.int64), None,
                             "row of the re-simulation in the verify set"),
        "verification_tight": ([("" if c.outcome_tight is None else c.outcome_tight.verdict)
                                for c in cands], TEXT,
                               "verdict of the re-simulation at tightened tolerances"),
        "verification_tight_row": (np.array([-1 if c.outcome_tight is None else
                                             c.outcome_tight.row for c in cands],
                                            dtype=np.int64), None,
                                   "row of the re-simulation in the verify_tight set"),
    }
    for name, (data, dtype, doc) in cols.items():
        if dtype is TEXT:
            ds = text_dataset(cg, name, data)
        else:
            ds = cg.create_dataset(name, data=data, **CHECKSUM)
        ds.attrs["description"] = doc
    for j, c in enumerate(cands):
        write_table(cg.create_group(f"c{j}"), c.segment.table,
                     f"candidate {j}: x_t at t = {c.t_min:g} of row {c.row} of {c.group}")


def write_best(g: h5py.Group, best: Optional[Candidate], curve) -> None:
    for key in ("R_hat_T", "t_min", "r_sampled", "sampling_error", "source_row",
                "source_norm"):
        g.attrs[key] = np.nan
    g.attrs["verified"] = False
    if best is None:
        return
    g.attrs["R_hat_T"] = best.norm
    g.attrs["t_min"] = best.t_min
    g.attrs["r_sampled"] = best.segment.r_sampled
    g.attrs["sampling_error"] = best.segment.sampling_error
    g.attrs["source_set"] = best.group
    g.attrs["source_kind"] = best.source
    g.attrs["source_row"] = best.row
    g.attrs["source_p"] = np.asarray(best.p, dtype=float)
    g.attrs["source_norm"] = best.primary_norm
    g.attrs["source_verdict"] = best.verdict
    g.attrs["verified"] = best.verified
    g.attrs["verification_verdict"] = "" if best.outcome is None else best.outcome.verdict
    g.attrs["verification_reason"] = "" if best.outcome is None else best.outcome.reason
    g.attrs["verification_t_decided"] = np.nan if best.outcome is None else \
        best.outcome.t_decided
    tight = best.outcome_tight
    g.attrs["verification_tight_verdict"] = "" if tight is None else tight.verdict
    g.attrs["verification_tight_reason"] = "" if tight is None else tight.reason
    write_table(g.create_group("segment"), best.segment.table,
                 "the secondary initial function x_{t_min} (fig:Secondary)")
    if curve is not None:
        cg = g.create_group("curve")
        cg.attrs["description"] = "t -> ||x_t||_X of the source trajectory (fig:Secondary)"
        cg.create_dataset("t", data=curve[0], compression="gzip", **CHECKSUM).attrs["unit"] = "time"
        cg.create_dataset("r", data=curve[1], compression="gzip", **CHECKSUM).attrs["unit"] = "norm"


def write_family(parent: h5py.Group, fr: FamilyResult, rows, r_min, k_min, dt) -> None:
    g = replace_group(parent, fr.name)
    g.attrs["description"] = f"secondary initial functions of family '{fr.name}' (eq:secondary)"
    g.attrs["R_hat_primary"] = nan_or(fr.R_hat_primary)
    g.attrs["trajectories"] = fr.trajectories
    g.attrs["nonconvergent"] = fr.nonconvergent
    write_best(g, fr.best, fr.curve)
    rg = g.create_group("rows")
    rg.attrs["description"] = "per counted trajectory: min_k r(t_k) and its first arg-min"
    rg.create_dataset("row", data=np.asarray(rows, dtype=np.int64), **CHECKSUM)
    rg.create_dataset("r_min", data=np.asarray(r_min, dtype=float),
                      **CHECKSUM).attrs["unit"] = "norm"
    tm = np.where(np.asarray(k_min) >= 0, np.asarray(k_min) * dt, np.nan)
    rg.create_dataset("t_min", data=tm, **CHECKSUM).attrs["unit"] = "time"
    write_candidates(g, fr.candidates)


def write_summary(g: h5py.Group, res: SecondaryResult, complete: bool) -> None:
    b = res.best()
    g.attrs["R_hat_T"] = np.nan if b is None else b.R_hat_T
    g.attrs["R_hat_T_family"] = "" if b is None else b.name
    g.attrs["R_hat_T_verified"] = bool(b is not None and b.best.verified)
    v, name = res.best_refined() if res.refine else (None, None)
    g.attrs["R_hat_T_ref"] = nan_or(v)
    g.attrs["R_hat_T_ref_family"] = text_or(name)
    g.attrs["verify"] = res.verify
    g.attrs["refine"] = res.refine
    g.attrs["counted_verdicts"] = list(res.counted)
    g.attrs["R_hat_primary"] = nan_or(res.R_hat_primary)
    g.attrs["simulated"] = res.simulated + res.replayed    # a resumed run's replays included
    g.attrs["complete"] = complete
    g.attrs["wall_seconds"] = res.wall
    g.attrs["R_hat_T_description"] = (
        "min over families of the smallest norm of a state x_t, t >= 0, of a stored "
        "non-convergent trajectory (eq:secondary); with verify, only states whose "
        "re-simulation is again non-convergent count; NaN: none")
    g.file.flush()
