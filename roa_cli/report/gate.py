"""``roa report RUN.h5 --require R``: is every initial function of norm <= R attracted?

The requirement R_X >= R (requirement R3 of the paper) against the interval
[R_check, R_hat] of the run file:

- ``proved`` (exit 0): R <= R_check, the functional of roa lower covers the ball;
- ``refuted`` (exit 1): R >= R_hat, a verified non-convergent initial function (or invariant
  set) of norm R_hat lies in the ball; it is named;
- ``undecided`` (exit 3): R_check < R < R_hat; a larger R_check (roa lower, or a sharper
  functional) or a smaller R_hat (more families, roa secondary, roa bifurcate) would decide.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

EXIT = {"proved": 0, "refuted": 1, "undecided": 3}


@dataclass
class Verdict:
    status: str
    required: float
    R_check: Optional[float]
    R_hat: Optional[float]
    reason: str
    refuted_by: Optional[dict] = None

    @property
    def exit_code(self) -> int:
        return EXIT[self.status]

    def to_json(self) -> dict:
        return {"status": self.status, "required": self.required, "R_check": self.R_check,
                "R_hat": self.R_hat, "reason": self.reason, "refuted_by": self.refuted_by,
                "exit_code": self.exit_code}


def decide(table, required: float) -> Verdict:
    """The verdict of a :class:`roa_cli.report.bounds.BoundTable` on R_X >= ``required``."""
    low = None if table.lower is None else table.lower.R_check
    best = table.best()
    hat = None if best is None else best.value
    if low is not None and required <= low:
        return Verdict("proved", required, low, hat,
                       f"R = {required:g} <= R_check = {low:.6g}: every initial function of "
                       f"norm <= R is attracted ({table.lower.method})")
    if hat is not None and required >= hat:
        who = {"source": best.source, "name": best.name, **best.attained_by}
        return Verdict("refuted", required, low, hat,
                       f"R = {required:g} >= R_hat = {hat:.6g}: {best.source} {best.name} "
                       f"({best.status}) has norm {hat:.6g} and is not attracted", who)
    todo = []
    if low is None:
        todo.append("run `roa lower STUDY -o RUN.h5` for R_check")
    else:
        todo.append(f"a lower bound above {required:g} (R_check = {low:.6g})")
    if hat is None:
        todo.append("a verified upper bound (roa scan / secondary / bifurcate)")
    else:
        todo.append(f"a non-convergent initial function of norm <= {required:g} (R_hat = "
                    f"{hat:.6g}: more families, roa secondary, roa bifurcate)")
    return Verdict("undecided", required, low, hat,
                   "not decided: needs " + " or ".join(todo))
