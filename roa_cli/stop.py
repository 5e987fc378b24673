"""SIGINT and SIGTERM: stop at a consistent point and keep every finished result.

The command-line wrapper (roa_cli.cli.errors.handle_errors) installs :func:`install`. A
signal raises :class:`Interrupted` (a KeyboardInterrupt, so every ``finally`` runs):

- at once, outside a :func:`deferred` section;
- inside one (a run file open for writing), at the next :func:`checkpoint`: the trajectory
  sets call it when the engine hands them a chunk, before they touch their buffers, so the
  writer's state is whole when the command flushes what was decided and closes the file.
  A second signal raises at once.

Exit codes (docs/study-format.md): 130 after SIGINT, 143 after SIGTERM (128 + signal).
"""

from __future__ import annotations

import contextlib
import signal
import threading

_STATE = {"depth": 0, "pending": None}


class Interrupted(KeyboardInterrupt):
    """A stop asked for by a signal; ``exit_code`` is 128 + the signal number."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.exit_code = 128 + signum


def _handler(signum, frame):
    if _STATE["depth"] > 0 and _STATE["pending"] is None:
        _STATE["pending"] = signum
        return
    _STATE["pending"] = None
    raise Interrupted(signum)


def install() -> None:
    """Handle SIGINT and SIGTERM as above (only from the main thread; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _handler)


@contextlib.contextmanager
def deferred():
    """While open, a signal waits for the next :func:`checkpoint`."""
    _STATE["depth"] += 1
    try:
        yield
    finally:
        _STATE["depth"] -= 1


def checkpoint() -> None:
    """Raise the signal that arrived during a deferred section, if any."""
    signum = _STATE["pending"]
    if signum is not None:
        _STATE["pending"] = None
        raise Interrupted(signum)


def requested() -> bool:
    return _STATE["pending"] is not None
