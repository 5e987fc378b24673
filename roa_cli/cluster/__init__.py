"""Where a command's engine batches run: in this process (the default) or on a
dask.distributed cluster (docs/cluster.md).

The drivers (roa_cli.scan.run, roa_cli.secondary.verify, roa_cli.sweep) describe each round's
work as :class:`Batch` objects, the rows one ``integrate`` call takes in-process, each with
its sink, and hand them to :func:`run_batches`. Without an executor that is the in-process
loop, ``integrate`` after ``integrate`` in order. With a :class:`roa_cli.cluster.dask.DaskExecutor`
the batches are split into tasks, simulated on the workers, which also encode the samples
into the trajectory sets' pieces; the client appends them and replays the verdicts here in
batch order (roa_cli.cluster.record), so the client alone writes the run file, and writes
what the in-process run writes.

A :class:`Recipe` is what a worker needs to rebuild the system and norm (the study, the
families, the solver overrides; the compiled system itself is not picklable): it goes to each
worker once, which builds and keeps the context (its kernels compiled once per process).
"""

from __future__ import annotations

import hashlib
import pickle
from dataclasses import dataclass, field

import numpy as np

from roa_cli.dde.solve import integrate
from roa_cli.errors import RoaError


class ClusterError(RoaError):
    """The cluster could not run the work (no scheduler, a lost scheduler, a task that kept
    killing its workers): exit code 1; the run file keeps every completed batch."""


@dataclass
class Batch:
    """Rows of one in-process ``integrate`` call: ``table`` (HistoryTable), ``ids`` their
    batch ids, ``sink`` the client-side sink (a TrajectorySet or a wrapper of one)."""

    table: object
    ids: np.ndarray
    sink: object


@dataclass(frozen=True)
class Recipe:
    """How a worker rebuilds a driver's system and norm from the study, as every driver does
    (roa_cli.equilibrium.deviation_system, roa_cli.norms.make_norm); ``families`` and
    ``solver_overrides`` take part in the key only."""

    study: object
    families: tuple = ()
    solver_overrides: tuple = ()          # sorted (key, value) pairs
    key: str = field(default="", compare=False)

    @classmethod
    def of(cls, study, families=None, solver_overrides=None) -> "Recipe":
        fams = tuple(families or ())
        over = tuple(sorted((solver_overrides or {}).items()))
        digest = hashlib.sha256(pickle.dumps((study, fams, over))).hexdigest()[:24]
        return cls(study, fams, over, digest)

    def build(self):
        """(system, norm) as the client has them."""
        from roa_cli.equilibrium import deviation_system
        from roa_cli.norms import make_norm

        system, _ = deviation_system(self.study)
        return system, make_norm(self.study.norm, self.study.system.states, system.tau_max)


def run_batches(executor, system, norm, options, batches: list[Batch], *, recipe=None,
                progress=None, backend=None) -> None:
    """Integrate every batch into its sink: in this process, in order, when ``executor`` is
    None (the default path), else on the executor's cluster (``recipe`` then says how the
    workers rebuild ``system`` and ``norm``)."""
    if executor is None:
        kwargs = {} if backend is None else {"backend": backend}
        for b in batches:
            integrate(system, b.table, options, norm, sink=b.sink, ids=b.ids,
                      progress=progress, **kwargs)
        return
    if recipe is None:
        raise ClusterError("internal: a cluster run needs the recipe of its system")
    executor.wait(executor.submit(recipe, system, options, batches, backend), progress)


def submit_batches(executor, system, norm, options, batches: list[Batch], *, recipe=None,
                   backend=None):
    """Start the batches on the cluster and return a handle for :func:`finish_batches`
    (a round of a fixed scheme runs while the previous one is written); in-process, nothing
    starts until :func:`finish_batches`."""
    if executor is None:
        return ("local", system, norm, options, batches, backend)
    return executor.submit(recipe, system, options, batches, backend)


def finish_batches(executor, handle, progress=None) -> None:
    if executor is None:
        _, system, norm, options, batches, backend = handle
        run_batches(None, system, norm, options, batches, progress=progress, backend=backend)
        return
    executor.wait(handle, progress)
