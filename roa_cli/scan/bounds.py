"""Upper bounds from simulated initial functions (def:hat_R_X, eq:hat_R_X).

R_hat(Phi^k) is the smallest norm among the family's simulated functions whose trajectory is
non-convergent; R_hat(Phi) = min_k. Which verdicts count is explicit: 'diverged' and 'escaped'
always; 'undecided' only under the paper's plain rule r(t_num) >= delta_num
(``count_undecided``); 'failed' never. No non-convergent function: the bound is None (inf of
the empty set, right after eq:hat_R_X), never a made-up number.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from roa_cli.dde.solve import NON_CONVERGENT


def counted_verdicts(count_undecided: bool = False) -> tuple[str, ...]:
    return NON_CONVERGENT + (("undecided",) if count_undecided else ())


@dataclass
class FamilyBound:
    family: str
    R_hat: float | None
    p: list[float] | None = None
    norm: float | None = None
    row: int | None = None
    verdict: str | None = None
    simulated: int = 0
    counts: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        out = {"R_hat": self.R_hat, "simulated": self.simulated, "verdicts": self.counts,
               "argmin": None}
        if self.R_hat is not None:
            out["argmin"] = {"p": self.p, "norm": self.norm, "trajectory": self.row,
                             "verdict": self.verdict}
        return out


def family_bound(name: str, p: np.ndarray, norms: np.ndarray, verdicts: np.ndarray,
                 count_undecided: bool = False, mask: np.ndarray | None = None) -> FamilyBound:
    """The bound of one family from its stored trajectories (optionally a subset ``mask``)."""
    verdicts = np.asarray(verdicts, dtype=object)
    sel = np.ones(norms.size, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    counts = {v: int(np.sum((verdicts == v) & sel)) for v in np.unique(verdicts[sel])}
    nc = sel & np.isin(verdicts, counted_verdicts(count_undecided)) & np.isfinite(norms)
    if not np.any(nc):
        return FamilyBound(name, None, simulated=int(sel.sum()), counts=counts)
    idx = np.flatnonzero(nc)
    best = idx[np.argmin(norms[idx])]
    return FamilyBound(name, float(norms[best]), [float(v) for v in p[best]],
                       float(norms[best]), int(best), str(verdicts[best]),
                       simulated=int(sel.sum()), counts=counts)


def overall(bounds: list[FamilyBound]) -> FamilyBound | None:
    """min_k R_hat(Phi^k) with the family that attains it (None if no family has a bound)."""
    found = [b for b in bounds if b.R_hat is not None]
    return min(found, key=lambda b: b.R_hat) if found else None
