"""The dask.distributed executor of roa_cli.cluster (docs/cluster.md).

A batch (the rows of one in-process ``integrate`` call) is cut first into the slices that
``integrate`` itself would take (solve._rows_that_fit), then each slice into contiguous tasks
of about ``task_rows`` rows (at least one per worker thread when the slice has rows for it).
A task runs :func:`simulate_kept` on a worker: the context (system, norm) is built once per
worker process from the :class:`roa_cli.cluster.Recipe` scattered to every worker, and the
kernels are compiled once per process (numba's disk cache, roa_cli.expr.codegen, makes it a
load on the next process of the same machine). Its samples stay on the worker; the client
gathers the tasks' shapes in batch order, cuts the slice's pieces from them, has each task's
pieces encoded next to its samples (a high-priority task) and appends the bytes to the
batch's trajectory set (roa_cli.cluster.record.cut, finish; roa_cli.store.pieces) while the
workers go on with the later tasks. A sink that is not a trajectory set gets the records of
:func:`simulate` merged and replayed instead.

Faults: a task whose worker dies is run again by the scheduler on another worker (a kept
record lost with it is computed again for its encoding; the client writes each task once,
from the run that finished); a task that kills ``allowed-failures`` workers,
a lost scheduler or an unreachable one is a ClusterError (exit 1, one line). Ctrl-C (and
SIGTERM) are seen at the next poll while waiting (stop.checkpoint), as in-process at the
next chunk.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
from dataclasses import dataclass

import numpy as np

from roa_cli import stop
from roa_cli.cluster import ClusterError
from roa_cli.cluster import record as rec

log = logging.getLogger(__name__)

#: rows per task (docs/benchmarks.md, Cluster: per-task overhead against kernel time)
TASK_ROWS = 128
#: fewest rows of a task cut only to give every worker thread work
MIN_TASK_ROWS = 8
#: reruns of a task the scheduler cancelled while the client stayed connected
RERUNS = 2
#: seconds between polls while waiting (how soon Ctrl-C is seen)
POLL = 0.2
#: bound on the worker-side cache of contexts (a sweep has one per value)
_KEEP = 4

#: dask settings of a local cluster (docs/cluster.md): the workers' statistical profiler off
#: and the monitors polled less often, so that the cluster's own bookkeeping takes little of
#: the cores the workers share with the client. The nanny's MALLOC_TRIM_THRESHOLD_ is also
#: left out of the workers' environment: setting it turns off glibc's adaptive mmap
#: threshold, and every large sample buffer then costs fresh pages
QUIET_CLUSTER = {"distributed.worker.profile.enabled": False,
                 "distributed.admin.tick.interval": "1s",
                 "distributed.admin.system-monitor.interval": "2s",
                 "distributed.worker.memory.monitor-interval": "1s"}

_CONTEXTS: dict[str, tuple] = {}
_DASK_LOGGERS = ("distributed", "tornado", "asyncio")


def simulate(recipe, options, table, ids, backend, threads):
    """Worker side of a task: integrate ``table`` into a Recorder and return its record."""
    return _simulate(recipe, options, table, ids, backend, threads).record()


def simulate_kept(recipe, options, table, ids, backend, threads):
    """Worker side of a task whose sink is a trajectory set: its record kept for encoding
    (roa_cli.cluster.record.keep); it stays on the worker, the client gathers its shape."""
    return rec.keep(_simulate(recipe, options, table, ids, backend, threads).record())


def _simulate(recipe, options, table, ids, backend, threads):
    from roa_cli.dde.solve import integrate

    ctx = _CONTEXTS.get(recipe.key)
    if ctx is None:
        while len(_CONTEXTS) >= _KEEP:
            _CONTEXTS.pop(next(iter(_CONTEXTS)))
        ctx = _CONTEXTS[recipe.key] = recipe.build()
    system, norm = ctx
    if threads:
        with contextlib.suppress(ImportError, ValueError):
            import numba

            numba.set_num_threads(min(int(threads), numba.config.NUMBA_NUM_THREADS))
    sink = rec.Recorder()
    kwargs = {} if backend is None else {"backend": backend}
    integrate(system, table, options, norm, sink=sink, ids=ids, **kwargs)
    return sink


def worker_threads() -> int:
    """numba threads per task on a worker: ROA_WORKER_THREADS, default 1 (one task per
    worker thread; run a worker per core, or one with its threads in ROA_WORKER_THREADS)."""
    try:
        return max(1, int(os.environ.get("ROA_WORKER_THREADS", "1")))
    except ValueError:
        return 1


def _lost(exc: BaseException) -> bool:
    """Whether ``exc`` says the scheduler (or the connection to it) is gone."""
    from distributed.client import FutureCancelledError
    from distributed.comm.core import CommClosedError

    return isinstance(exc, (CommClosedError, FutureCancelledError, OSError, TimeoutError))


@dataclass
class _Slice:
    """The tasks of one slice: ``futures`` their simulations (kept on the workers when
    ``shapes``, the futures of their shapes, is set), ``args`` (recipe, options, table,
    ids, backend) of each, for a rerun."""

    futures: list
    rows: int
    args: list
    shapes: list | None = None


class DaskExecutor:
    """Runs batches on a dask.distributed cluster: ``scheduler`` (an address) or a local
    cluster of ``workers`` processes started here; closed by :meth:`close`."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None,
                 task_rows: int = TASK_ROWS, dashboard: bool = False):
        try:
            import distributed
        except ImportError:
            from roa_cli.errors import InputError

            raise InputError("--scheduler and --workers need dask.distributed: pip install "
                             "'roa-cli[distributed]'", key="--workers" if workers else
                             "--scheduler") from None
        self.task_rows = max(1, int(task_rows))
        self.cluster = None
        # dask's own log lines (a lost connection logs tracebacks) only with -vv: the
        # command says what happened in one line (ClusterError)
        quiet = not logging.getLogger("roa_cli").isEnabledFor(logging.DEBUG)
        names = [n for n in list(logging.root.manager.loggerDict)
                 if n.split(".")[0] in _DASK_LOGGERS] + list(_DASK_LOGGERS)
        self._log_levels = {n: logging.getLogger(n).level for n in names} if quiet else {}
        for name in self._log_levels:
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        self.address = scheduler
        try:
            if scheduler:
                import dask

                self.client = distributed.Client(
                    scheduler, set_as_default=False,
                    timeout=dask.config.get("distributed.comm.timeouts.connect"))
            else:
                import dask

                environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}))
                environ.pop("MALLOC_TRIM_THRESHOLD_", None)
                with dask.config.set(QUIET_CLUSTER, **{
                        "distributed.nanny.pre-spawn-environ": environ}):
                    self.cluster = distributed.LocalCluster(
                        n_workers=int(workers), threads_per_worker=1, processes=True,
                        dashboard_address=":0" if dashboard else None,
                        silence_logs=logging.CRITICAL)
                self.client = distributed.Client(self.cluster, set_as_default=False)
                self.address = self.cluster.scheduler_address
        except (OSError, TimeoutError, ValueError) as exc:
            self.close()
            raise ClusterError(f"cannot reach the dask scheduler at {scheduler}: "
                               f"{_first_line(exc)}") from None
        self._recipes: dict[str, object] = {}
        self._count = 0
        self._planned: dict[int, list] = {}     # the encode tasks' arguments, for a rerun
        self._encoding: list = []                # encode tasks running (cancelled on a stop)
        self.threads = worker_threads() if scheduler else 1

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def dashboard_link(self) -> str | None:
        try:
            return self.client.dashboard_link
        except Exception:          # no dashboard (bokeh missing, or turned off)
            return None

    def worker_count(self) -> int:
        try:
            info = self.client.scheduler_info(n_workers=-1)
        except TypeError:          # older distributed: no n_workers argument
            info = self.client.scheduler_info()
        except Exception:
            return 1
        return max(1, sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values()))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            if getattr(self, "client", None) is not None:
                self.client.close(timeout=5)
        with contextlib.suppress(Exception):
            if self.cluster is not None:
                self.cluster.close(timeout=5)
        for name, level in getattr(self, "_log_levels", {}).items():
            logging.getLogger(name).setLevel(level)

    # -- batches ---------------------------------------------------------------------------
    def _recipe_future(self, recipe):
        fut = self._recipes.get(recipe.key)
        if fut is None:
            if len(self._recipes) >= _KEEP:
                self._recipes.pop(next(iter(self._recipes)))
            fut = self._recipes[recipe.key] = self.client.scatter(recipe, broadcast=True,
                                                                  hash=False)
        return fut

    def _cuts(self, rows: int, threads: int) -> list[tuple[int, int]]:
        """Contiguous [start, stop) tasks of one slice."""
        pieces = max(math.ceil(rows / self.task_rows),
                     min(threads, max(1, rows // MIN_TASK_ROWS)))
        edges = np.linspace(0, rows, pieces + 1).round().astype(int)
        return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]

    def _submit(self, rf, recipe, options, table, ids, backend, kept=False):
        """A task's simulation, and with ``kept`` the future of its shape too."""
        self._count += 1
        key = f"{recipe.key[:8]}-{self._count}"
        fut = self.client.submit(simulate_kept if kept else simulate, rf, options, table, ids,
                                 backend, self.threads, key=f"roa-simulate-{key}", pure=False)
        if not kept:
            return fut, None
        return fut, self.client.submit(rec.shape, fut, key=f"roa-shape-{key}", pure=False)

    def _result(self, s: _Slice, i: int, progress, done_rows, total, t_end, what="shape",
                encode=None):
        """The record (or shape, or with ``encode`` the encoded pieces) of task i of a slice.
        A task the scheduler cancelled while the client is still connected (its scattered
        study lost with the workers that held it) is submitted again, with the study
        scattered anew, up to RERUNS times."""
        from distributed.client import FutureCancelledError

        for attempt in range(RERUNS + 1):
            try:
                if encode is not None:
                    return encode[i].result()
                return (s.futures[i] if s.shapes is None else s.shapes[i]).result()
            except FutureCancelledError:
                if attempt == RERUNS or self.client.status != "running":
                    raise
            recipe = s.args[i][0]
            held = self._recipes.get(recipe.key)
            if held is None or held.status != "finished":
                self._recipes.pop(recipe.key, None)
            s.futures[i], shape = self._submit(self._recipe_future(recipe), *s.args[i],
                                               kept=s.shapes is not None)
            if s.shapes is not None:
                s.shapes[i] = shape
            if encode is not None:
                encode[i] = self._encode(s.futures[i], *self._planned[id(encode)][i])
            self._wait_all([encode[i] if encode is not None else shape or s.futures[i]],
                           progress, done_rows, total, 0, t_end)

    def submit(self, recipe, system, options, batches, backend=None):
        """Start every batch's tasks; returns the handle :meth:`wait` takes. A batch whose
        sink writes a trajectory set has its samples encoded on the workers (kept there
        until the client has cut the pieces, roa_cli.store.pieces)."""
        from roa_cli.dde.solve import _rows_that_fit
        from roa_cli.store.pieces import target

        try:
            rf = self._recipe_future(recipe)
            threads = self.worker_count()
            handle = []
            for b in batches:
                B = int(b.table.batch)
                ids = np.asarray(b.ids)
                kept = target(b.sink) is not None
                step = max(1, min(B, _rows_that_fit(system, options)))
                slices = []
                for s0 in range(0, B, step):
                    s1 = min(B, s0 + step)
                    s = _Slice([], s1 - s0, [], [] if kept else None)
                    for a, c in self._cuts(s1 - s0, threads):
                        idx = np.arange(s0 + a, s0 + c)
                        s.args.append((recipe, options, b.table.rows(idx), ids[idx], backend))
                        fut, shape = self._submit(rf, *s.args[-1], kept=kept)
                        s.futures.append(fut)
                        if kept:
                            s.shapes.append(shape)
                    slices.append(s)
                handle.append((b, slices, float(options.t_end)))
            return handle
        except Exception as exc:
            if _lost(exc):
                raise self._lost_error(exc) from None
            raise

    def _encode(self, kept, tids, k0, counts, ts):
        """The task encoding the pieces (tids, k0, counts) of a kept record on its worker,
        before any simulation waiting there (the client is waiting for it)."""
        self._count += 1
        return self.client.submit(rec.encode_kept, kept, tids, k0, counts, ts.quanta, ts.rel,
                                  ts.breaks, ts.dt, key=f"roa-encode-{self._count}",
                                  pure=False, priority=10)

    def wait(self, handle, progress=None) -> None:
        """Write every batch of ``handle`` into its sink, in order, as its tasks finish."""
        try:
            for b, slices, t_end in handle:
                done_rows = 0
                total = sum(s.rows for s in slices)
                for s in slices:
                    self._wait_all(s.futures if s.shapes is None else s.shapes, progress,
                                   done_rows, total, (s.rows / max(1, len(s.futures))), t_end)
                    got = [self._result(s, i, progress, done_rows, total, t_end)
                           for i in range(len(s.futures))]
                    if s.shapes is None:
                        rec.replay(rec.merge(got), b.sink)
                    else:
                        self._write_kept(s, b.sink, got, progress, done_rows, total, t_end)
                    for f in s.futures + (s.shapes or []):
                        f.release()
                    done_rows += s.rows
                    if progress is not None:
                        progress(done_rows, total - done_rows, t_end)
        except BaseException as exc:
            self._cancel(handle)
            if isinstance(exc, Exception) and _lost(exc):
                raise self._lost_error(exc) from None
            from distributed.scheduler import KilledWorker

            if isinstance(exc, KilledWorker):
                raise ClusterError(f"a task killed every worker that ran it ({exc}); the "
                                   "run file keeps every completed batch") from None
            raise

    def _write_kept(self, s: _Slice, sink, shapes, progress, done_rows, total, t_end):
        """Cut the slice's pieces from its tasks' shapes, have them encoded where the
        samples are, and append them (roa_cli.cluster.record.cut, finish)."""
        from roa_cli.store.pieces import target

        ts = target(sink)
        calls, planned = rec.cut(shapes, ts._piece_starts)
        args = [p + (ts,) for p in planned]
        encode = [self._encode(f, *a) for f, a in zip(s.futures, args)]
        self._planned[id(encode)] = args
        self._encoding.extend(encode)
        try:
            self._wait_all(encode, progress, done_rows, total, 0, t_end)
            encoded = [self._result(s, i, progress, done_rows, total, t_end, encode=encode)
                       for i in range(len(encode))]
            rec.finish(sink, shapes, encoded, calls)
        finally:
            self._planned.pop(id(encode), None)
        for f in encode:
            f.release()
        self._encoding = []

    def _wait_all(self, futures, progress, done_rows, total, per_task, t_end) -> None:
        """Until every future is done, in order, POLL seconds at a time (a done-callback wakes
        the wait at once; Future.result(timeout=) is not used: under load it can fail inside
        distributed instead of timing out)."""
        seen = -1
        for f in futures:
            ready = threading.Event()
            f.add_done_callback(lambda _f, ev=ready: ev.set())
            while not (ready.wait(POLL) or f.done()):
                stop.checkpoint()
                if self.client.status in ("closed", "closing", "failed"):
                    raise ClusterError(f"lost the dask scheduler at {self.address}; the run "
                                       "file keeps every completed batch")
                now = sum(1 for g in futures if g.done())
                if progress is not None and now != seen:
                    d = done_rows + int(now * per_task)
                    progress(d, total - d, t_end)
                seen = now
            stop.checkpoint()

    def _cancel(self, handle) -> None:
        futs = [f for _, slices, _ in handle for s in slices
                for f in s.futures + (s.shapes or [])] + self._encoding
        self._encoding = []
        with contextlib.suppress(Exception):
            self.client.cancel(futs)

    def _lost_error(self, exc) -> ClusterError:
        return ClusterError(f"lost the dask scheduler at {self.address} "
                            f"({type(exc).__name__}: {_first_line(exc)}); the run file keeps "
                            "every completed batch")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


@contextlib.contextmanager
def executor_for(scheduler: str | None, workers: int | None, *, dashboard: bool = False,
                 task_rows: int = TASK_ROWS):
    """A DaskExecutor for the command's options, closed afterwards; None without either."""
    if not scheduler and not workers:
        yield None
        return
    ex = DaskExecutor(scheduler, workers, task_rows=task_rows, dashboard=dashboard)
    try:
        link = ex.dashboard_link
        log.info("dask cluster at %s, %d worker thread(s)%s", ex.address, ex.worker_count(),
                 f"; dashboard {link}" if link else "")
        yield ex
    finally:
        ex.close()

