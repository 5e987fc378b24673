"""The run file (RUN.h5): one per study, self-describing, written by one process at a time.

Root attributes (docs/hdf5-layout.md): ``schema`` (this module's SCHEMA_VERSION),
``roa_version``, ``h5py_version``, ``hdf5_version``, ``created`` / ``modified`` (UTC ISO 8601),
``study_name``, ``study_hash``. The study is kept verbatim (``/study/source``) and resolved with
defaults filled (``/study/resolved``, JSON). Commands add their own groups (``/scan``,
``/secondary``, ``/bifurcation``, ...). ``-o`` onto a file of another study is refused.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
from typing import Iterator

import h5py
import numpy as np

from roa_cli import __version__
from roa_cli.errors import StoreError, StoreMismatchError
from roa_cli.store import writer

SCHEMA_VERSION = "roa-run/1"

#: string dtype for variable-length UTF-8 text in datasets and attributes
TEXT = h5py.string_dtype(encoding="utf-8")


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _study_identity(study) -> tuple[str, str, str]:
    from roa_cli.study.load import study_hash, study_to_json

    resolved = json.dumps(study_to_json(study), sort_keys=True)
    return study_hash(study), resolved, study.source_text or ""


#: the study sections each result group is computed from; a group not listed depends on all
DEPENDS = {
    "scan": ("system", "norm", "families", "scan", "solver"),
    "secondary": ("system", "norm", "families", "scan", "solver"),
    "bifurcation": ("system", "norm", "bifurcation"),
    "sweep": ("system", "norm", "families", "scan", "solver", "sweep"),
    "lower": ("system", "norm"),
}


def study_conflicts(f: h5py.File, study, replaces: tuple[str, ...] = ()) -> list[str]:
    """Why the results in ``f`` do not hold for ``study``: one text per result group that
    depends on a section that differs (none: they all hold). A group in ``replaces`` (the
    command rewrites it whole) may have its own section changed (``/bifurcation`` its
    ``bifurcation``), not the others. A file without per-section hashes compares the whole
    study."""
    from roa_cli.study.load import SECTIONS, section_hashes, study_hash

    stored = f.attrs.get("section_hashes")
    if stored is None:
        if str(f.attrs.get("study_hash", "")) == study_hash(study):
            return []
        return ["its study hash differs from this study's (the file records no per-section "
                "identity: it was written by an older roa, whose hash may differ for the same "
                "study)"]
    old = json.loads(str(stored))
    new = section_hashes(study)
    changed = [s for s in SECTIONS if old.get(s) != new.get(s)]
    out = []
    for group in f:
        if group == "study" or not changed:
            continue
        hit = [s for s in DEPENDS.get(group, SECTIONS) if s in changed
               and not (group in replaces and s == group)]
        if hit:
            out.append(f"/{group} was computed from the study's {', '.join(hit)} "
                       f"section{'s' if len(hit) > 1 else ''}, which changed")
    return out


def _store_study(f: h5py.File, study) -> None:
    """The study (verbatim and resolved) and its identity, replacing an earlier one."""
    from roa_cli.study.load import section_hashes

    digest, resolved, source = _study_identity(study)
    f.attrs["study_name"] = study.name
    f.attrs["study_hash"] = digest
    f.attrs["section_hashes"] = json.dumps(section_hashes(study), sort_keys=True)
    g = f.require_group("study")
    for name, data in (("source", source), ("resolved", resolved)):
        if name in g:
            del g[name]
        g.create_dataset(name, data=data, dtype=TEXT)
    g.attrs["source_path"] = str(study.source_path or "")


@contextlib.contextmanager
def open_run(path: str | os.PathLike, study, mode: str = "a",
             replaces: tuple[str, ...] = ()) -> Iterator[h5py.File]:
    """Open (or create) the run file of ``study`` for writing.

    A new file gets the root attributes and the stored study. An existing one must hold
    results that the study's sections leave valid (:func:`study_conflicts`: a group computed
    from a section that changed), else :class:`StoreMismatchError` naming the section; the
    file then records this study (a section added or changed that no stored result depends
    on, e.g. a new ``bifurcation`` section next to ``/scan``). ``replaces``: the groups
    the caller rewrites whole (``roa bifurcate``'s /bifurcation), whatever they held.
    """
    path = os.fspath(path)
    exists = os.path.exists(path)
    try:
        f = h5py.File(path, mode)
    except OSError as exc:
        raise StoreError(f"cannot open run file {path}: {exc}") from None
    try:
        if exists and "schema" not in f.attrs and len(f.keys()) + len(f.attrs) > 0:
            raise StoreMismatchError(f"{path} is an HDF5 file but not a roa run file (no "
                                     f"'schema' attribute); refusing to modify it", file=path)
        if exists and "schema" in f.attrs:
            check_schema(f, path)
            conflicts = study_conflicts(f, study, replaces)
            if conflicts:
                raise StoreMismatchError(
                    f"{path} holds results of another study "
                    f"({f.attrs.get('study_name', '?')!s}): {'; '.join(conflicts)}. Use "
                    f"another -o file.", file=path)
            _store_study(f, study)
        else:
            f.attrs["schema"] = SCHEMA_VERSION
            f.attrs["roa_version"] = __version__
            f.attrs["h5py_version"] = h5py.__version__
            f.attrs["hdf5_version"] = h5py.version.hdf5_version
            f.attrs["numpy_version"] = np.__version__
            f.attrs["created"] = _now()
            _store_study(f, study)
        f.attrs["modified"] = _now()
        yield f
    finally:
        try:
            writer.drain()      # no background sample write outlives its file
        finally:
            f.close()


@contextlib.contextmanager
def read_run(path: str | os.PathLike) -> Iterator[h5py.File]:
    """Open a run file read-only, checking that it is one."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise StoreError(f"no such run file: {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise StoreError(f"{path} is not a readable HDF5 file: {exc}") from None
    try:
        check_schema(f, path)
        yield f
    finally:
        f.close()


def check_schema(f: h5py.File, path: str) -> None:
    schema = f.attrs.get("schema")
    if schema is None:
        raise StoreError(f"{path} is not a roa run file (no 'schema' attribute)")
    if str(schema) != SCHEMA_VERSION:
        raise StoreError(f"{path} has schema {schema!s}; this roa reads {SCHEMA_VERSION}")


def stored_study(f: h5py.File):
    """The study stored in a run file, re-loaded from its verbatim source."""
    from roa_cli.study.load import load_study_text

    source = f["study/source"][()]
    if isinstance(source, bytes):
        source = source.decode("utf-8")
    path = f["study"].attrs.get("source_path", "<run file>")
    return load_study_text(source, path=str(path) or "<run file>")


def replace_group(parent: h5py.Group, name: str) -> h5py.Group:
    """A fresh, empty group ``name`` (an old one of that name is removed)."""
    if name in parent:
        del parent[name]
    return parent.create_group(name)
