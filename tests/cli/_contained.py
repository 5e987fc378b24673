"""Run ``roa ARGS`` in a child process with a time limit and an address-space limit.

The children are forked from a fork server (multiprocessing's ``forkserver`` context): a clean
process that has imported roa's commands once, so a case costs a fork, not an interpreter
start, and the test process (which may have started OpenMP threads, with which fork is
unsafe) is never forked itself.
"""

from __future__ import annotations

import multiprocessing
import os
import resource
import signal
import traceback

from click.testing import CliRunner

import roa_cli.cli.check  # noqa: F401 - imported once in the fork server
import roa_cli.cli.compare  # noqa: F401
import roa_cli.cli.lower  # noqa: F401
import roa_cli.cli.report  # noqa: F401
import roa_cli.cli.scan  # noqa: F401
import roa_cli.cli.secondary  # noqa: F401
import roa_cli.cli.sweep  # noqa: F401
import roa_cli.cli.test  # noqa: F401
import roa_cli.cli.validate  # noqa: F401
import roa_cli.lower.run  # noqa: F401 - what those commands import when they run
import roa_cli.probe  # noqa: F401
import roa_cli.report.build  # noqa: F401
import roa_cli.scan.run  # noqa: F401
import roa_cli.secondary  # noqa: F401
import roa_cli.store.check  # noqa: F401
import roa_cli.sweep  # noqa: F401
from roa_cli.cli.main import main

_CTX = multiprocessing.get_context("forkserver")
_CTX.set_forkserver_preload([__name__])


def _vm_size() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")


def _hog(study):
    return [0] * (10 ** 10)


def _spin(study):
    while True:
        pass


_HOOKS = {"hog": _hog, "spin": _spin}


def _child(args, seconds, memory, hook, conn) -> None:
    try:
        limit = _vm_size() + memory
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.alarm(seconds)
        if hook is not None:                       # for the harness's own test
            roa_cli.cli.validate.summary = _HOOKS[hook]
        result = CliRunner().invoke(main, args, catch_exceptions=True)
        escaped, where = None, ""
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            escaped = type(result.exception).__name__
            where = "".join(traceback.format_exception(*result.exc_info)[-3:])
        out = {"code": result.exit_code, "stdout": result.stdout, "stderr": result.stderr,
               "escaped": escaped, "where": where}
    except BaseException as exc:                   # noqa: BLE001 - reported to the parent
        out = {"code": None, "stdout": "", "stderr": "", "escaped": type(exc).__name__}
    conn.send(out)
    conn.close()


def contained(args: list[str], seconds: int = 20, memory: int = 1_500_000_000,
              hook: str | None = None) -> dict:
    """``roa ARGS`` in a child: exit code, stdout, stderr and the type of an exception that
    escaped click (``timeout`` or ``signal N`` when the child was killed)."""
    receive, send = _CTX.Pipe(duplex=False)
    proc = _CTX.Process(target=_child, args=(list(args), seconds, memory, hook, send))
    proc.start()
    send.close()
    out = None
    if receive.poll(seconds + 30):
        try:
            out = receive.recv()
        except EOFError:
            out = None
    proc.join(5)
    if proc.is_alive():
        proc.kill()
        proc.join()
    if out is None:
        code = proc.exitcode
        why = ("timeout" if code == -signal.SIGALRM else
               f"signal {-code}" if code is not None and code < 0 else f"exit {code}")
        out = {"code": None, "stdout": "", "stderr": "", "escaped": why}
    return out
