"""The run file (RUN.h5): one per study, self-describing, written by one process at a time.

Root attributes (docs/hdf5-layout.md): ``schema`` (this module's SCHEMA_VERSION),
``roa_version``, ``h5py_version``, ``hdf5_version``, ``created`` / ``modified`` (UTC ISO 8601),
``study_name``, ``study_hash``. The study is kept verbatim (``/study/source``) and resolved with
defaults filled (``/study/resolved``, JSON). Commands add their own groups (``/scan``,
``/secondary``, ``/bifurcation``, ...). ``-o`` onto a file of another study is refused.

Durability (docs/hdf5-layout.md, Durability): a writer holds an exclusive ``flock`` on the
file (a second writer is refused with the first one's ``writer`` attribute: pid, host,
command, start), HDF5's own locking is off, and the metadata cache never evicts, so the file
on disk changes its structure only in ``flush()``: between two flushes it is the file of the
last flush plus data that nothing points to yet. Readers open without a lock and see the last
flush.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import errno
import fcntl
import json
import os
import resource
import socket
import sys
from typing import Iterator

import h5py
import numpy as np

from roa_cli import __version__
from roa_cli.errors import (StoreBusyError, StoreDamagedError, StoreError, StoreMismatchError,
                            StoreWriteError)
from roa_cli.store.blocks import copy_attrs, copy_without_orphans, orphan_bytes
from roa_cli.store import schema, writer

SCHEMA_VERSION = "roa-run/4"

#: files left open after a failed write (see open_run); the CLI exits without closing them
_ABANDONED: list = []
#: file name -> the descriptor holding its lock (open_run), used by :func:`reserve`
_FDS: dict[str, int] = {}
#: room reserved before a flush for the metadata it writes (bytes)
FLUSH_RESERVE = 256 * 1024


def reserve(f: h5py.File, nbytes: int) -> None:
    """Make sure the file can grow by ``nbytes`` before HDF5 writes them: the file size limit
    (``ulimit -f``) and the free space of its file system. A full disk or the limit then
    fails here, with the file of the last flush intact, and never halfway through a flush
    (which would leave a superblock that points past the end of the file)."""
    fd = _FDS.get(f.filename)
    if fd is None:
        return
    end = max(os.fstat(fd).st_size, int(f.id.get_filesize())) + int(nbytes)
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    st = os.fstatvfs(fd)
    free = st.f_bavail * st.f_frsize
    if soft != resource.RLIM_INFINITY and end > soft:
        why = f"the file size limit ({soft} bytes, ulimit -f) would be exceeded"
    elif nbytes > free:
        why = f"no space left on the device ({free} bytes free, {nbytes} needed)"
    else:
        return
    raise StoreWriteError(f"cannot write {f.filename}: {why}; it keeps what was flushed "
                          f"before")


def flush(f: h5py.File) -> None:
    """reserve() room for the metadata, then flush the file to disk."""
    reserve(f, FLUSH_RESERVE)
    f.flush()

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
    "bifurcation_resume": ("system", "norm", "bifurcation"),
}
#: the section a group is the result of, when not its own name (see study_conflicts)
_OWN = {"bifurcation_resume": "bifurcation"}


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
               and not (group in replaces and s == _OWN.get(group, group))]
        if hit:
            out.append(f"/{group} was computed from the study's {', '.join(hit)} "
                       f"section{'s' if len(hit) > 1 else ''}, which changed")
    return out


def check_resumable(path, study, group: str) -> None:
    """Refuse ``--resume`` of ``/group`` in ``path`` for ``study`` when a section the group
    is computed from (DEPENDS) differs from the stored one: StoreMismatchError (exit code 2)
    naming the sections. A resume continues the stopped run of the same study."""
    with read_run(path) as f:
        if group not in f:
            return
        hit = [c for c in study_conflicts(f, study)
               if c.startswith(f"/{group} ") or "section_hashes" not in f.attrs]
    if hit:
        raise StoreMismatchError(
            f"--resume continues the stopped run of the study it was started with, but {path} "
            f"differs: {'; '.join(hit)}. Resume with that study, or run without --resume into "
            f"another -o file", file=os.fspath(path))


def same_arguments(old: str, new: str, what: str) -> None:
    """``--resume`` continues ``what`` (``the stopped scan``) with the arguments it was
    started with: InputError naming each that differs between the JSON records ``old`` (stored)
    and ``new``."""
    from roa_cli.errors import InputError

    if old == new:
        return
    a, b = json.loads(old), json.loads(new)
    diff = ", ".join(f"{k} {a.get(k)} -> {b.get(k)}" for k in sorted(set(a) | set(b))
                     if a.get(k) != b.get(k))
    raise InputError(f"--resume continues {what} with its own arguments; these differ: "
                     f"{diff}", key="--resume")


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
        schema.text_dataset(g, name, data)
    g.attrs["source_path"] = str(study.source_path or "")


def _fapl(write: bool) -> h5py.h5p.PropFAID:
    """File access: no HDF5 file locking (roa's own flock decides, see :func:`_lock`) and,
    for a writer, a metadata cache that only writes at a flush (no evictions)."""
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_fclose_degree(h5py.h5f.CLOSE_STRONG)
    fapl.set_file_locking(False, True)
    if write:
        cfg = fapl.get_mdc_config()
        cfg.evictions_enabled = False
        cfg.incr_mode = cfg.flash_incr_mode = cfg.decr_mode = 0    # required without evictions
        fapl.set_mdc_config(cfg)
    return fapl


def _fcpl() -> h5py.h5p.PropFCID:
    """File creation: HDF5 never reuses the space of a deleted or moved object (file space
    strategy NONE). With reuse, a group rewritten between two flushes (``/scan/*/rays``
    every round, ``/sweep`` every value) could put its new bytes where the file of the last
    flush keeps the old ones, and a kill -9 before the next flush would leave that file
    pointing at them. The space given up so is reclaimed by :func:`reclaim`."""
    fcpl = h5py.h5p.create(h5py.h5p.FILE_CREATE)
    fcpl.set_file_space_strategy(h5py.h5f.FSPACE_STRATEGY_NONE, False, 1)
    return fcpl


def _h5open(path: str, write: bool, create: bool) -> h5py.File:
    fapl = _fapl(write)
    name = path.encode()
    if create:
        fid = h5py.h5f.create(name, h5py.h5f.ACC_TRUNC, fapl=fapl, fcpl=_fcpl())
    else:
        fid = h5py.h5f.open(name, h5py.h5f.ACC_RDWR if write else h5py.h5f.ACC_RDONLY,
                            fapl=fapl)
    return h5py.File(fid)


def _writer_of(path: str) -> str:
    """Who writes ``path`` according to its ``writer`` attribute ('' if unknown)."""
    try:
        with _h5open(path, write=False, create=False) as f:
            w = f.attrs.get("writer")
    except Exception:       # a file in its very first moments, or not HDF5 at all
        return ""
    if not w:
        return ""
    try:
        d = json.loads(str(w))
    except ValueError:
        return str(w)
    return (f"pid {d.get('pid')} on {d.get('host')}, '{d.get('command')}', "
            f"since {d.get('started')}")


def _lock(path: str) -> int:
    """An exclusive flock on ``path`` (created empty if missing); returns its descriptor."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise StoreError(f"cannot open run file {path}: {exc.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise StoreError(f"cannot lock run file {path}: {exc.strerror}") from None
        who = _writer_of(path) or "another process, not yet identified"
        raise StoreBusyError(f"{path} is being written by another roa run ({who}); wait "
                             f"for it to finish or write to another -o file",
                             file=path) from None
    return fd


def _writer_record() -> str:
    return json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                       "command": " ".join(["roa"] + sys.argv[1:]), "started": _now()})


@contextlib.contextmanager
def open_run(path: str | os.PathLike, study, mode: str = "a",
             replaces: tuple[str, ...] = ()) -> Iterator[h5py.File]:
    """Open (or create) the run file of ``study`` for writing.

    A new file gets the root attributes and the stored study. An existing one must hold
    results that the study's sections leave valid (:func:`study_conflicts`: a group computed
    from a section that changed), else :class:`StoreMismatchError` naming the section; the
    file then records this study (a section added or changed that no stored result depends
    on, e.g. a new ``bifurcation`` section next to ``/scan``). ``replaces``: the groups
    the caller rewrites whole (``roa bifurcate``'s /bifurcation), whatever they held. The
    file is locked for the duration (:func:`_lock`); signals wait for the writer's
    checkpoints (roa_cli.stop.deferred).
    """
    from roa_cli import stop

    path = os.fspath(path)
    fd = _lock(path)
    f = None
    written = False         # a file refused on open is closed without a write
    try:
        fresh = os.fstat(fd).st_size == 0 or mode == "w"
        if not fresh:
            _readable(path)
        try:
            f = _h5open(path, write=True, create=fresh)
        except OSError as exc:
            raise _open_error(path, exc) from None
        if not fresh:
            check_schema(f, path, write=True)
            schema.validate(f, path)    # before anything is written to it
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
        written = True
        _FDS[f.filename] = fd
        f.attrs["modified"] = _now()
        f.attrs["writer"] = _writer_record()
        flush(f)
        with stop.deferred():
            try:
                yield f
            except OSError as exc:          # h5py's error of a failed write, or a read
                if schema.read_failure(exc) and "write" not in str(exc).lower():
                    raise _damaged(path, exc) from None
                raise StoreWriteError(f"cannot write {path}: {exc}; it keeps what was "
                                      f"flushed before") from None
            except (KeyError, ValueError, TypeError, RuntimeError) as exc:
                if schema.read_failure(exc):
                    raise _damaged(path, exc) from None
                raise
    except StoreWriteError:
        # HDF5 cannot close a file whose writes fail (its close flushes, and may crash):
        # leave it open, as a kill would; the file on disk is that of the last flush
        _ABANDONED.append(f)
        f = None
        raise
    finally:
        try:
            if f is not None:
                writer.drain()      # no background sample write outlives its file
        finally:
            try:
                if f is not None:
                    try:
                        if f.id.valid and written:
                            f.attrs["writer"] = ""   # closed (check reports a stale one)
                        f.close()
                    except Exception as exc:    # a full disk: the last flush stays valid
                        if written:             # (refused before any write: its error stands)
                            raise StoreWriteError(f"cannot finish writing {path}: {exc}; it "
                                                  f"keeps what was flushed before") from None
            finally:
                _FDS.pop(path, None)
                os.close(fd)


def _readable(path: str) -> None:
    """A clear StoreDamagedError (exit code 2) for a file that HDF5 cannot open (truncated,
    not HDF5)."""
    if os.path.isdir(path):
        raise StoreDamagedError("a directory, not a run file", file=path)
    if os.path.getsize(path) == 0:
        raise StoreDamagedError("the file is empty (a writer was stopped before it wrote "
                                "anything)", file=path)
    try:
        ok = h5py.is_hdf5(path)
    except OSError:
        ok = False
    if not ok:
        raise StoreDamagedError("not a readable HDF5 file (damaged or truncated, or not "
                                "written by roa)", file=path)


def _open_error(path: str, exc: OSError) -> StoreError:
    """The error of a file HDF5 refuses to open: permissions (exit 1) or damage (exit 2)."""
    text = " ".join(str(exc).split())
    if "errno = 13" in text or "Permission denied" in text:
        return StoreError(f"cannot open run file {path}: permission denied")
    return StoreDamagedError(f"not a readable HDF5 file (damaged or truncated?): {text}",
                             file=path)


def _damaged(path: str, exc: BaseException) -> StoreDamagedError:
    """A read of ``path`` that HDF5 could not do (schema.read_failure) as one line."""
    return StoreDamagedError(f"the run file cannot be read (damaged?): {schema._reason(exc)}",
                             file=path, where=schema.failed_object(exc))


@contextlib.contextmanager
def read_run(path: str | os.PathLike, validate: bool = True) -> Iterator[h5py.File]:
    """Open a run file read-only (no lock: a file being written is read as of its last
    flush), checking that it is a roa run file of this schema and, with ``validate``, its
    layout (roa_cli.store.schema): a fault is a StoreDamagedError (exit code 2) naming the
    HDF5 path. A read that HDF5 fails later (a damaged chunk) is one too."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise StoreDamagedError("no such run file", file=path)
    _readable(path)
    try:
        f = _h5open(path, write=False, create=False)
    except OSError as exc:
        raise _open_error(path, exc) from None
    try:
        check_schema(f, path)
        if validate:
            schema.validate(f, path)
        try:
            yield f
        except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
            if schema.read_failure(exc):
                raise _damaged(path, exc) from None
            raise
    finally:
        f.close()


def check_schema(f: h5py.File, path: str, write: bool = False) -> None:
    """The root attribute ``schema`` names this layout (or, to read, one of
    schema.UNCHECKED: the same layout without checksums), else StoreDamagedError (exit 2)."""
    try:
        found = f.attrs.get("schema")
    except Exception as exc:                                 # noqa: BLE001 - h5py's reason
        raise _damaged(path, exc) from None
    if found is None:
        raise StoreDamagedError("an HDF5 file but not a roa run file (no 'schema' "
                                "attribute)", file=path, where="/")
    if schema._is_text(found) and str(found) in schema.UNCHECKED:
        if not write:
            return
        raise StoreDamagedError(f"its schema is {str(found)!r}, written without the checksums "
                                f"of {SCHEMA_VERSION}: this roa reads it but does not add to "
                                f"it; write into a new -o file (or read it with the roa "
                                f"version that wrote it, {f.attrs.get('roa_version', '?')!s})",
                                file=path, where="/")
    if not schema._is_text(found) or str(found) != SCHEMA_VERSION:
        shown = repr(str(found)) if schema._is_text(found) else schema._describe(found)
        raise StoreDamagedError(f"its schema is {shown}; this roa reads "
                                f"{SCHEMA_VERSION} and roa-run/3 (roa-run/1 stored raw float "
                                f"samples, roa-run/2 gzip'd residuals): "
                                f"re-run the commands into a new file, or read it with the roa "
                                f"version that wrote it ({f.attrs.get('roa_version', '?')!s})",
                                file=path, where="/")


def stored_study(f: h5py.File):
    """The study stored in a run file, re-loaded from its verbatim source."""
    from roa_cli.study.load import load_study_text

    from roa_cli.errors import InputError
    from roa_cli.study.load import study_hash

    try:
        source = f["study/source"][()]
        if isinstance(source, bytes):
            source = source.decode("utf-8")
        path = str(f["study"].attrs.get("source_path", "") or "")
    except (KeyError, OSError, UnicodeDecodeError) as exc:
        raise StoreDamagedError(f"the stored study cannot be read ({schema._reason(exc)})",
                                file=f.filename, where="/study/source") from None
    try:
        study = load_study_text(str(source), path="")
    except InputError as exc:
        raise StoreDamagedError(f"the stored study does not load: {exc.describe()}",
                                file=f.filename, where="/study/source") from None
    if "study_hash" in f.attrs and study_hash(study) != str(f.attrs["study_hash"]):
        raise StoreDamagedError("the stored study does not match the file's study_hash (its "
                                "text was changed or damaged)", file=f.filename,
                                where="/study/source")
    return dataclasses.replace(study, source_path=path or f"{f.filename}:/study/source")


def replace_group(parent: h5py.Group, name: str) -> h5py.Group:
    """A fresh, empty group ``name`` (an old one of that name is removed)."""
    if name in parent:
        del parent[name]
    return parent.create_group(name)


def _copy_members(src: h5py.Group, dst: h5py.Group) -> None:
    """Every member of ``src`` into ``dst`` by HDF5's object copy, except trajectory sets
    with orphan samples (roa_cli.store.blocks.copy_without_orphans) and the groups
    that hold them (copied member by member)."""

    waste: set[str] = set()

    def visit(name, obj):
        if isinstance(obj, h5py.Group) and {"traj", "pieces", "samples"} <= set(obj):
            if orphan_bytes(obj) or np.any(obj["pieces/traj"][...] < 0):
                waste.add(obj.name)
    src.visititems(visit)

    def copy(group: h5py.Group, into: h5py.Group) -> None:
        for key in group:
            obj = group[key]
            if obj.name in waste:
                copy_without_orphans(obj, into)
            elif isinstance(obj, h5py.Group) and any(w.startswith(obj.name + "/")
                                                     for w in waste):
                sub = into.create_group(key)
                copy_attrs(obj, sub)
                copy(obj, sub)
            else:
                group.copy(obj, into, name=key)
    copy(src, dst)


def reclaim(path: str | os.PathLike) -> tuple[int, int]:
    """Rewrite a run file without the space that nothing in it points to (objects deleted or
    rewritten by later runs, see :func:`_fcpl`; bytes a killed writer left past the end of
    its last flush; the samples of orphan pieces): every group, dataset and attribute is
    copied into a new file (HDF5's object copy, the stored chunks as they are; the
    trajectory sets with orphans without them), which then replaces ``path``. Takes the
    writer's lock (a file being written is refused). Returns (bytes before, bytes after)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise StoreError(f"no such run file: {path}")
    fd = _lock(path)
    tmp = f"{path}.reclaim-{os.getpid()}"
    try:
        _readable(path)
        before = os.path.getsize(path)
        try:
            with _h5open(path, write=False, create=False) as src:
                check_schema(src, path)
                dst = _h5open(tmp, write=True, create=True)
                try:
                    for name in src.attrs:
                        dst.attrs.create(name, src.attrs[name],
                                         dtype=src.attrs.get_id(name).dtype)
                    dst.attrs["writer"] = ""
                    _copy_members(src, dst)
                finally:
                    dst.close()
        except OSError as exc:
            raise StoreError(f"cannot rewrite {path}: {exc}; the file is unchanged") from None
        tfd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(tfd)
        finally:
            os.close(tfd)
        os.replace(tmp, path)
        return before, os.path.getsize(path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
        os.close(fd)
