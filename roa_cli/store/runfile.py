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


@contextlib.contextmanager
def open_run(path: str | os.PathLike, study, mode: str = "a") -> Iterator[h5py.File]:
    """Open (or create) the run file of ``study`` for writing.

    A new file gets the root attributes and the stored study; an existing one must hold the
    same study (same hash of the resolved study), else :class:`StoreMismatchError`.
    """
    path = os.fspath(path)
    digest, resolved, source = _study_identity(study)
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
            stored = str(f.attrs.get("study_hash", ""))
            if stored != digest:
                raise StoreMismatchError(
                    f"{path} holds results of another study ({f.attrs.get('study_name', '?')!s}, "
                    f"hash {stored[:12]}); this study's hash is {digest[:12]}. Use another -o file.",
                    file=path)
        else:
            f.attrs["schema"] = SCHEMA_VERSION
            f.attrs["roa_version"] = __version__
            f.attrs["h5py_version"] = h5py.__version__
            f.attrs["hdf5_version"] = h5py.version.hdf5_version
            f.attrs["numpy_version"] = np.__version__
            f.attrs["created"] = _now()
            f.attrs["study_name"] = study.name
            f.attrs["study_hash"] = digest
            g = f.require_group("study")
            g.create_dataset("source", data=source, dtype=TEXT)
            g.create_dataset("resolved", data=resolved, dtype=TEXT)
            g.attrs["source_path"] = str(study.source_path or "")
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
