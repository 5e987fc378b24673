"""Progress on stderr for long runs (tqdm): rounds, trajectories decided, active batch size."""

from __future__ import annotations

import sys

from tqdm import tqdm


class RoundProgress:
    """A tqdm bar counting decided trajectories; the postfix shows the round and batch."""

    def __init__(self, label: str, disable: bool | None = None):
        self.bar = tqdm(desc=label, unit="traj", file=sys.stderr, dynamic_ncols=True,
                        mininterval=0.5, disable=disable, leave=True)
        self.done_before = 0
        self.last = 0
        self.round = 0

    def __call__(self, decided: int, active: int, t_chunk: float) -> None:
        if decided < self.last:          # a new round started
            self.done_before += self.last
            self.round += 1
        self.last = decided
        self.bar.n = self.done_before + decided
        self.bar.set_postfix_str(f"round {self.round + 1}, active {active}, t {t_chunk:g}",
                                 refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()
