"""Errors -> exit codes and one-line messages; the JSON printer. Only cli/ prints.

Exit codes (docs/study-format.md): 0 success, 1 a failed run (any other RoaError),
2 bad input (InputError: a study file, an expression, a command-line value, a run file of
another study), 130 interrupted by SIGINT (Ctrl-C), 143 stopped by SIGTERM (roa_cli.stop):
what was finished stays in the run file. No traceback for any of these; unexpected
exceptions (bugs) keep theirs.
"""

from __future__ import annotations

import functools
import json
import math
import os
import sys
from typing import Any

import click

from roa_cli.errors import InputError, RoaError, StoreWriteError

_KEPT = "roa_cli.kept"


def set_kept(text: str) -> None:
    """Say what survives an interrupt from now on (``RUN.h5 keeps the 40 finished rays``).

    Printed after ``Interrupted`` on Ctrl-C; commands update it as they make progress.
    """
    ctx = click.get_current_context(silent=True)
    if ctx is not None:
        ctx.find_root().meta[_KEPT] = text


def _kept() -> str:
    ctx = click.get_current_context(silent=True)
    text = ctx.find_root().meta.get(_KEPT) if ctx is not None else None
    return text or "nothing was written"


def error_message(exc: RoaError) -> str:
    """``Error: <file>:<line>, key '<key>': <message>`` (location parts only when known)."""
    text = exc.describe() if isinstance(exc, InputError) else str(exc)
    return f"Error: {' '.join(text.split())}"


def handle_errors(fn):
    """Decorator for a command callback: RoaError -> message on stderr + its exit code,
    SIGINT / SIGTERM -> exit code 130 / 143 with a line saying what was kept."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from roa_cli import stop

        stop.install()
        try:
            return fn(*args, **kwargs)
        except StoreWriteError as exc:
            # the run file could not be written (a full disk): exit at once, without the
            # close that would write to it again; the file is that of its last flush
            click.echo(error_message(exc), err=True)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(1)
        except RoaError as exc:
            click.echo(error_message(exc), err=True)
            raise click.exceptions.Exit(getattr(exc, "exit_code", 1)) from None
        except KeyboardInterrupt as exc:
            code = getattr(exc, "exit_code", 130)
            what = "Terminated (SIGTERM)" if code == 143 else "Interrupted"
            click.echo(f"{what}; {_kept()}.", err=True)
            raise click.exceptions.Exit(code) from None
    return wrapper


def jsonable(obj: Any) -> Any:
    """Plain JSON data from numpy scalars/arrays, tuples, sets, dataclass-free mappings.

    NaN and infinities become None (JSON null): the contract's "not found" is null.
    """
    try:
        import numpy as np
    except ImportError:  # pragma: no cover - numpy is a dependency
        np = None
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if np is not None:
        if isinstance(obj, np.bool_):
            return bool(obj)
        if isinstance(obj, np.integer):
            return int(obj)
        if isinstance(obj, np.floating):
            return jsonable(float(obj))
        if isinstance(obj, np.complexfloating):
            return [jsonable(float(obj.real)), jsonable(float(obj.imag))]
        if isinstance(obj, np.ndarray):
            return jsonable(obj.tolist())
    if isinstance(obj, complex):
        return [jsonable(obj.real), jsonable(obj.imag)]
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in obj]
    raise TypeError(f"cannot express {type(obj).__name__} in JSON")


def emit_json(obj: Any) -> None:
    """Print ``obj`` as one JSON object on stdout (the only thing a ``--json`` run prints
    there)."""
    click.echo(json.dumps(jsonable(obj), indent=2, allow_nan=False))
