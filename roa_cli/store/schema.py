"""The run file's layout, checked when a file is opened (docs/input-validation.md, Run files).

:func:`problems` walks a file and lists what does not follow docs/hdf5-layout.md, each as
(HDF5 path, what is wrong): every object opens; every attribute a writer of roa uses has its
type (``ATTRS``: ``R_hat`` a number, ``codes`` texts, ...); every dataset but the sample
blocks is read whole, so HDF5 verifies each chunk's Fletcher32 checksum (``CHECKSUM``, on
every array roa writes) and this module each text's ``crc32`` (:func:`text_dataset`); the
root attributes and ``/study``; every trajectory set has its tables with their types and
shapes, one length per table, finite norms >= 0, verdicts that index ``codes``, and pieces
that point at stored rows and at blocks that exist and hold them; ``/secondary``,
``/bifurcation``, ``/sweep`` and ``/lower`` have their datasets, of their types and shapes
(the lengths of a table agree), with values in range and indices that point at stored rows
(``GROUPS``). Sample blocks are checked when they are read (:func:`read_failure`); ``roa
check`` decodes them all. :func:`validate` raises the first problem as a
:class:`StoreDamagedError` (exit code 2, one line naming the file and the HDF5 path).
"""

from __future__ import annotations

import json
import os
import zlib

import h5py
import numpy as np

from roa_cli.errors import StoreDamagedError

#: HDF5's read failures that mean damaged data (a filter, a checksum, a short read)
_READ_WORDS = ("read", "checksum", "filter", "inflate", "decompress", "truncated", "eof",
               "addr", "ran off", "bad", "corrupt", "b-tree", "btree", "heap", "signature")

# --------------------------------------------------------------------------- checksums
#: create_dataset's keywords for an array of numbers: chunked, with HDF5's Fletcher32 checksum
#: per chunk, so a damaged chunk fails to read (a scalar cannot be chunked: none is written)
CHECKSUM = {"fletcher32": True}
#: layouts this roa reads, written without checksums (roa-run/4 is roa-run/3 with them)
UNCHECKED = ("roa-run/3",)
#: the attribute with the CRC-32 of a text dataset's UTF-8 bytes (:func:`text_dataset`)
CRC = "crc32"
#: variable-length UTF-8 text (as roa_cli.store.runfile.TEXT)
_TEXT = h5py.string_dtype(encoding="utf-8")


def text_crc(values) -> int:
    """CRC-32 of one text or a list of texts: their UTF-8 bytes, each ended by a NUL."""
    items = [values] if isinstance(values, (str, bytes)) else list(np.asarray(
        values, dtype=object).ravel())
    crc = 0
    for v in items:
        b = v if isinstance(v, bytes) else str(v).encode("utf-8", "surrogatepass")
        crc = zlib.crc32(b + b"\0", crc)
    return crc


def array_crc(values) -> int:
    """CRC-32 of an array's values as little-endian bytes in C order."""
    a = np.ascontiguousarray(values)
    return zlib.crc32(a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes())


def array_dataset(g: h5py.Group, name: str, data) -> h5py.Dataset:
    """An array of numbers stored contiguous, with the attribute ``crc32`` of its bytes: for
    the small datasets rewritten whole as a command goes (``/scan/<family>/rays`` every
    round, ``/sweep`` every value), where a chunked dataset's index would be left behind
    as dead space at each rewrite (the file never reuses space, docs/hdf5-layout.md)."""
    ds = g.create_dataset(name, data=data)
    ds.attrs[CRC] = np.uint32(array_crc(ds[()]))
    return ds


def text_dataset(g: h5py.Group, name: str, data) -> h5py.Dataset:
    """A text dataset (one text, or a 1-D list) with the attribute ``crc32`` of its bytes.
    HDF5 keeps variable-length text in a heap outside the dataset's chunks, where no filter
    reaches; :func:`problems` compares the CRC when the file is opened."""
    if isinstance(data, (str, bytes)):
        ds = g.create_dataset(name, data=data, dtype=_TEXT)
    else:
        items = [str(x) for x in data]
        ds = g.create_dataset(name, shape=(len(items),), dtype=_TEXT)
        if items:
            ds[...] = items
        data = items
    ds.attrs[CRC] = np.uint32(text_crc(data))
    return ds


# --------------------------------------------------------------------------- attribute types
TEXT, TEXTS, NUMBER, NUMBERS, INT, BOOL = "text", "texts", "number", "numbers", "int", "bool"
_KIND_WORDS = {TEXT: "a text", TEXTS: "a list of texts", NUMBER: "a number",
               NUMBERS: "a 1-D array of numbers", INT: "an integer", BOOL: "a boolean"}

#: attribute name -> its type, wherever it appears (the writers use each name for one thing)
ATTRS = {name: TEXT for name in (
    "schema", "roa_version", "h5py_version", "hdf5_version", "numpy_version", "created",
    "modified", "study_name", "study_hash", "section_hashes", "writer", "source_path",
    "description", "unit", "label", "time_unit", "codec", "kind", "stopped", "solver",
    "R_hat_family", "R_hat_description", "R_hat_T_family", "R_hat_T_ref_family",
    "R_hat_T_description", "R_hat_EQ_description", "R_hat_LC_description",
    "unseen_share_description", "source_set", "source_kind", "source_verdict",
    "verification_verdict", "verification_reason", "verification_tight_verdict",
    "verification_tight_reason", "layout", "method", "norm_space", "parameter", "settings",
    "designs", "failures", "ended_early", "notes", "outside_domain")}
ATTRS.update({name: TEXTS for name in ("codes", "states", "params", "phi", "families",
                                       "counted_verdicts")})
ATTRS.update({name: NUMBER for name in (
    "R_hat", "R_hat_T", "R_hat_T_ref", "R_hat_primary", "R_hat_EQ", "R_hat_LC", "R_check",
    "output_step", "last_wall_seconds", "wall_seconds", "seconds", "t_min", "r_sampled",
    "sampling_error", "source_norm", "source_row", "verification_t_decided", "alpha1",
    "alpha2", "margin", "r", "delay", "atol", "rtol", "start", "target", "unseen_share")})
ATTRS.update({name: NUMBERS for name in ("quanta", "breaks", "R_hat_argmin_p", "source_p",
                                         "x_e", "x_interest", "range", "box_lower",
                                         "box_upper")})
ATTRS.update({name: INT for name in (
    "R_hat_argmin_trajectory", "passes", "rounds_completed", "simulated", "trajectories",
    "nonconvergent", "found", "starts", "degree", "intervals", "nearest_count",
    "rejected_steps", "unmatched_images", CRC)})
ATTRS.update({name: BOOL for name in ("count_undecided", "verify", "refine", "complete",
                                      "verified", "R_hat_T_verified", "certified",
                                      "shift_applicable")})


def _is_text(v) -> bool:
    if isinstance(v, (str, bytes)):
        return True
    a = np.asarray(v)
    return a.ndim == 0 and a.dtype.kind in "OSU" and isinstance(a.item(), (str, bytes))


def _kind_ok(kind: str, v) -> bool:
    if kind == TEXT:
        return _is_text(v)
    a = np.asarray(v)
    if kind == TEXTS:
        return a.ndim <= 1 and (a.dtype.kind in "SU" or (
            a.dtype.kind == "O" and all(isinstance(x, (str, bytes)) for x in a.ravel())))
    if kind == BOOL:
        return a.ndim == 0 and (a.dtype.kind == "b" or (a.dtype.kind in "iu" and
                                                        int(a) in (0, 1)))
    if kind == INT:
        return a.ndim == 0 and a.dtype.kind in "iu"
    if kind == NUMBER:
        return a.ndim == 0 and a.dtype.kind in "iuf"
    return a.ndim == 1 and a.dtype.kind in "iuf"              # NUMBERS


def _check_attrs(obj, out: list) -> None:
    try:
        items = list(obj.attrs.items())
    except Exception as exc:                                 # noqa: BLE001 - h5py's reason
        out.append((obj.name, f"its attributes cannot be read ({_reason(exc)})"))
        return
    for name, value in items:
        kind = ATTRS.get(name)
        if kind is not None and not _kind_ok(kind, value):
            out.append((obj.name, f"attribute '{name}' must be {_KIND_WORDS[kind]}, "
                                  f"found {_describe(value)}"))
        elif isinstance(value, bytes) or (kind in (TEXT, TEXTS) and not _utf8(value)):
            out.append((obj.name, f"attribute '{name}' is not UTF-8 text"))


def _utf8(v) -> bool:
    for x in np.asarray(v, dtype=object).ravel():
        if isinstance(x, bytes):
            try:
                x.decode("utf-8")
            except UnicodeDecodeError:
                return False
    return True


def _describe(v) -> str:
    if _is_text(v):
        text = v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v)
        return f"the text {text[:40]!r}"
    a = np.asarray(v)
    return f"{a.dtype} of shape {a.shape}" if a.ndim else f"{a.dtype} {a.item()!r}"


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text.strip("'\"")


# --------------------------------------------------------------------------- the walk

def _members(g: h5py.Group, out: list) -> list:
    """(name, object) of every member of ``g`` that opens; a failure is a problem at its
    path (HDF5's metadata checksums find a damaged object header or B-tree here)."""
    try:
        names = list(g.keys())
    except Exception as exc:                                 # noqa: BLE001 - h5py's reason
        out.append((g.name, f"its members cannot be listed ({_reason(exc)})"))
        return []
    found = []
    for name in names:
        try:
            found.append((name, g[name]))
        except Exception as exc:                             # noqa: BLE001
            out.append((f"{g.name.rstrip('/')}/{name}",
                        f"the object cannot be opened ({_reason(exc)})"))
    return found


def _walk(g: h5py.Group, out: list, found: dict) -> None:
    """Open every object below ``g`` (depth first) and check its attributes; every dataset
    goes to ``found['datasets']``, every set's ``samples/`` to ``found['blocks']``."""
    _check_attrs(g, out)
    for name, obj in _members(g, out):
        if isinstance(obj, h5py.Group):
            is_set = _is_set(obj)
            if is_set:
                found.setdefault("sets", []).append(obj)
            _walk(obj, out, found)
            if is_set and isinstance(obj.get("samples"), h5py.Group):
                found.setdefault("blocks", set()).add(obj["samples"].name)
        elif isinstance(obj, h5py.Dataset):
            _check_attrs(obj, out)
            found.setdefault("datasets", []).append(obj)
        else:
            out.append((obj.name, "neither a group nor a dataset"))


def _contents(found: dict, out: list, checksums: bool) -> list:
    """Read every dataset but the sample blocks: HDF5 verifies each chunk's Fletcher32 checksum
    as it reads it, a text dataset's ``crc32`` is compared here. ``checksums``: the file's
    layout has them (roa-run/4), so an array of numbers without one, or a text without its
    CRC, is a fault too (a dataset another program rewrote): returned, to be listed after
    the faults of structure (which such a dataset may have as well)."""
    skip, missing = found.get("blocks", set()), []
    for ds in found.get("datasets", []):
        if ds.parent.name in skip:
            continue
        try:
            data = ds[()]
        except Exception as exc:                             # noqa: BLE001 - h5py's reason
            why = _reason(exc)
            if "checksum" in why.lower() or "filter" in why.lower():
                why = f"its stored bytes fail their checksum ({why})"
            out.append((ds.name, f"cannot be read: {why}"))
            continue
        info = h5py.check_string_dtype(ds.dtype)
        text = info is not None and info.length is None     # (fixed-length: not roa's)
        if CRC in ds.attrs and (text or ds.dtype.kind in "biuf"):
            try:
                same = int(ds.attrs[CRC]) == (text_crc(data) if text else array_crc(data))
            except (TypeError, ValueError):
                same = False
            if not same:
                out.append((ds.name, f"its {'text' if text else 'values'} do"
                                     f"{'es' if text else ''} not match its checksum "
                                     f"(attribute 'crc32'): the stored bytes are damaged"))
        elif checksums and text and ds.maxshape[:1] != (None,):
            missing.append((ds.name, "has no checksum (attribute 'crc32'), which roa-run/4 "
                                 "gives every text it writes whole"))
        elif checksums and not text and ds.ndim and not ds.fletcher32:
            missing.append((ds.name, "has no checksum (Fletcher32 or attribute 'crc32'), "
                                     "which roa-run/4 gives every array it writes"))
    return missing


def _is_set(g: h5py.Group) -> bool:
    """A trajectory set: a group with a ``traj`` or ``pieces`` group."""
    try:
        return any(isinstance(g.get(k), h5py.Group) for k in ("traj", "pieces"))
    except Exception:                                        # noqa: BLE001 - seen by _walk
        return False


def _dataset(g: h5py.Group, name: str, out: list):
    path = f"{g.name.rstrip('/')}/{name}"
    if name not in g:
        out.append((path, "the dataset is missing"))
        return None
    obj = g[name]
    if not isinstance(obj, h5py.Dataset):
        out.append((path, "must be a dataset, found a group"))
        return None
    return obj


def _text_scalar(g: h5py.Group, name: str, out: list):
    ds = _dataset(g, name, out)
    if ds is None:
        return None
    if ds.shape != () or h5py.check_string_dtype(ds.dtype) is None:
        out.append((ds.name, f"must be one text, found {ds.dtype} of shape {ds.shape}"))
        return None
    raw = ds[()]
    try:
        return raw.decode("utf-8") if isinstance(raw, bytes) else str(raw)
    except UnicodeDecodeError as exc:
        out.append((ds.name, f"is not UTF-8 text (byte {exc.start})"))
        return None


def _root(f: h5py.File, out: list) -> None:
    for name in ("study_name", "study_hash"):
        if name not in f.attrs:
            out.append(("/", f"the root attribute '{name}' is missing"))
    hashes = f.attrs.get("section_hashes")
    if hashes is not None and _is_text(hashes):
        try:
            ok = isinstance(json.loads(str(hashes)), dict)
        except ValueError:
            ok = False
        if not ok:
            out.append(("/", "attribute 'section_hashes' is not a JSON object"))
    if "study" not in f:
        out.append(("/study", "the group is missing (the stored study)"))
        return
    g = f["study"]
    if not isinstance(g, h5py.Group):
        out.append(("/study", "must be a group"))
        return
    _text_scalar(g, "source", out)
    resolved = _text_scalar(g, "resolved", out)
    if resolved is not None:
        try:
            json.loads(resolved)
        except ValueError:
            out.append((f"{g.name}/resolved", "is not JSON"))


# --------------------------------------------------------------------------- trajectory sets
F, I, S = "f", "iu", "text"
#: traj/ columns: name -> dtype kind ('p' is (N, m), the others (N,))
TRAJ = {"p": F, "norm": F, "verdict": I, "reason": S, "t_decided": F, "pass": I, "ray": I,
        "round": I, "modulus": F, "steps": I, "rejected": I, "n_samples": I, "r_min": F,
        "k_min": I}
#: pieces/ columns every codec has: (P,) integers
PIECES = ("traj", "k0", "count", "block", "start")


def _columns(g: h5py.Group, table: str, spec: dict, out: list, ndim=None) -> dict | None:
    """The datasets ``spec`` (name -> dtype kind) of ``g/table``, each of its kind and
    number of dimensions (``ndim``: name -> ndim, default 1), one length for all."""
    if table not in g or not isinstance(g[table], h5py.Group):
        out.append((f"{g.name}/{table}", "the group is missing"))
        return None
    t = g[table]
    cols = {}
    for name, kind in spec.items():
        ds = _dataset(t, name, out)
        if ds is None:
            continue
        if kind == S:
            good = h5py.check_string_dtype(ds.dtype) is not None
        else:
            good = ds.dtype.kind in kind
        want = (ndim or {}).get(name, 1)
        if not good or ds.ndim != want:
            what = "text" if kind == S else ("numbers" if kind == F else "integers")
            out.append((ds.name, f"must be {want}-D {what}, found {ds.dtype} of shape "
                                 f"{ds.shape}"))
            continue
        cols[name] = ds
    if len(cols) < len(spec):
        return None
    lengths = {ds.shape[0] for ds in cols.values()}
    if len(lengths) > 1:
        out.append((t.name, f"its columns have different lengths "
                            f"({', '.join(f'{k} {ds.shape[0]}' for k, ds in cols.items())})"))
        return None
    return cols


def _read(ds, out: list):
    try:
        return ds[...]
    except Exception as exc:                                 # noqa: BLE001 - a bad chunk
        out.append((ds.name, f"cannot be read ({_reason(exc)})"))
        return None


def _first(mask) -> int | None:
    hit = np.flatnonzero(mask)
    return int(hit[0]) if hit.size else None


def _trajectory_set(g: h5py.Group, out: list) -> None:
    n0 = len(out)
    for name in ("output_step", "codes", "codec"):
        if name not in g.attrs:
            out.append((g.name, f"attribute '{name}' is missing"))
    if len(out) > n0:
        return
    step, codes = g.attrs["output_step"], np.asarray(g.attrs["codes"])
    if not (np.ndim(step) == 0 and np.asarray(step).dtype.kind in "iuf"
            and np.isfinite(step) and step > 0):
        out.append((g.name, f"attribute 'output_step' must be a finite number > 0, found "
                            f"{_describe(step)}"))
    name = str(g.attrs["codec"])
    if name not in CODECS:
        out.append((g.name, f"attribute 'codec' is {name!r}; this roa reads "
                            f"{', '.join(CODECS)}"))
    if len(out) > n0:
        return
    columns, check_pieces = CODECS[name]
    traj = _columns(g, "traj", TRAJ, out, {"p": 2})
    if "samples" not in g or not isinstance(g["samples"], h5py.Group):
        out.append((f"{g.name}/samples", "the group is missing"))
    if traj is None:
        return
    N = traj["norm"].shape[0]
    params = g.attrs.get("params")
    m = traj["p"].shape[1]
    if params is not None and np.asarray(params).size != m:
        out.append((traj["p"].name, f"has {m} columns, but the set has "
                                    f"{np.asarray(params).size} parameters"))
    # the values the results are computed from
    norm, verdict = _read(traj["norm"], out), _read(traj["verdict"], out)
    n_samples = _read(traj["n_samples"], out)
    if norm is not None and (i := _first(~(np.isfinite(norm) & (norm >= 0)))) is not None:
        out.append((traj["norm"].name, f"row {i} is {float(norm[i])!r}: a norm is a finite "
                                       f"number >= 0"))
    if verdict is not None and (i := _first((verdict < 0) | (verdict >= codes.size))) \
            is not None:
        out.append((traj["verdict"].name, f"row {i} is {int(verdict[i])}, not an index into "
                                          f"the {codes.size} codes"))
    if n_samples is not None and np.any(n_samples < 0):
        out.append((traj["n_samples"].name, "holds a negative count"))
    r_min, k_min = _read(traj["r_min"], out), _read(traj["k_min"], out)
    if r_min is not None and (i := _first(~(r_min >= 0))) is not None:
        out.append((traj["r_min"].name, f"row {i} is {float(r_min[i])!r}: a minimum of norms "
                                        f"is a number >= 0 (inf: no samples)"))
    if k_min is not None and n_samples is not None and \
            (i := _first((k_min < -1) | (k_min >= np.maximum(n_samples, 0)) & (k_min != -1))) \
            is not None:
        out.append((traj["k_min"].name, f"row {i} is {int(k_min[i])}: not -1 or one of its "
                                        f"{int(n_samples[i])} samples"))
    spec = dict.fromkeys(PIECES, I)
    spec.update({k: I for k in columns})
    pieces = _columns(g, "pieces", spec, out, columns)
    if pieces is None or len(out) > n0:
        return
    cols = {k: _read(pieces[k], out) for k in spec}
    if any(v is None for v in cols.values()):
        return
    pc = f"{g.name}/pieces"

    def bad(mask, column, why) -> bool:
        j = _first(mask)
        if j is not None:
            out.append((f"{pc}/{column}", f"piece {j}: {why} ({int(cols[column].flat[j])})"))
        return j is not None

    bad(cols["traj"] >= N, "traj", f"points at a row beyond the {N} stored")
    bad(cols["k0"] < 0, "k0", "a negative first sample")
    bad(cols["count"] < 1, "count", "a piece without samples")
    rows = {}
    for key, ds in _members(g["samples"], []):               # (failures: seen by _walk)
        if isinstance(ds, h5py.Dataset) and key.isdigit():
            if ds.dtype.kind != "u" or ds.ndim not in (1, 2):
                out.append((ds.name, f"a block of samples must hold unsigned integers, found "
                                     f"{ds.dtype} of shape {ds.shape}"))
            rows[int(key)] = ds.shape[0] if ds.ndim else 0

    def within(col: str, at: str, k) -> None:
        """Pieces with k > 0 rows (or bytes) in block ``col`` from ``at``: it exists and
        holds them."""
        need = k > 0
        blk = cols[col]
        exists = np.array([int(b) in rows for b in blk], dtype=bool)
        if not bad(need & ~exists, col, "names a block of samples/ that does not exist"):
            size = np.array([rows.get(int(b), 0) for b in blk])
            bad(need & ((cols[at] < 0) | (cols[at] + k > size)), at,
                "reaches outside its block")

    check_pieces(g, cols, bad, within, out)


def _rice_pieces(g: h5py.Group, c: dict, bad, within, out: list) -> None:
    """roa-rice/1 (roa_cli.store.codec): a byte range of a block per piece, per column its
    order, Rice parameter and quantum."""
    from roa_cli.store import codec

    quanta = np.asarray(g.attrs.get("quanta", []))
    if not (quanta.ndim == 1 and quanta.size >= 2 and quanta.dtype.kind == "f"
            and np.all(np.isfinite(quanta)) and np.all(quanta > 0)):
        out.append((g.name, f"attribute 'quanta' must be n + 1 >= 2 finite numbers > 0, "
                            f"found {_describe(quanta)}"))
        return
    for name in ("order", "rice", "qexp"):
        ds = g["pieces"][name]
        if ds.shape[1:] != (quanta.size,):
            out.append((ds.name, f"must be (P, {quanta.size}), found {ds.shape}"))
            return
    order = c["order"]
    if bad((order < codec.RAW) | (order > codec.MAX_ORDER), "order",
           f"a difference order outside {codec.RAW}..{codec.MAX_ORDER}"):
        return
    if bad((c["rice"] < 0) | (c["rice"] > 63), "rice", "a Rice parameter outside 0..63"):
        return
    if bad((c["qexp"] < -1074) | (c["qexp"] > 1023), "qexp", "a quantum outside float64"):
        return
    if bad(c["nbytes"] < 0, "nbytes", "a negative byte count"):
        return
    within("block", "start", c["nbytes"])


#: the sample codec of a set (its attribute ``codec``) -> (its further pieces/ columns, all
#: integers: name -> ndim; the check of their values, given the columns read, ``bad(mask,
#: column, why)`` and ``within(block column, start column, rows)``)
CODECS = {"roa-rice/1": ({"nbytes": 1, "order": 2, "rice": 2, "qexp": 2}, _rice_pieces)}


def _rays(g: h5py.Group, out: list) -> None:
    if "rays" not in g:
        return
    for name in g["rays"]:
        rg = g["rays"][name]
        if not isinstance(rg, h5py.Group):
            out.append((rg.name, "must be a group"))
            continue
        cols = {}
        for col, ndim in (("direction", 2), ("ray", 1), ("last_convergent", 1),
                          ("first_nonconvergent", 1)):
            ds = _dataset(rg, col, out)
            if ds is None:
                continue
            if ds.dtype.kind not in "iuf" or ds.ndim != ndim:
                out.append((ds.name, f"must be {ndim}-D numbers, found {ds.dtype} of shape "
                                     f"{ds.shape}"))
                continue
            cols[col] = ds
        if "domain_exit" in rg:                  # star rays of a study with system.domain
            ds = _dataset(rg, "domain_exit", out)
            if ds is not None and (ds.dtype.kind != "f" or ds.ndim != 1):
                out.append((ds.name, f"must be 1-D numbers, found {ds.dtype} of shape "
                                     f"{ds.shape}"))
            elif ds is not None:
                cols["domain_exit"] = ds
        if len(cols) >= 4 and len({ds.shape[0] for ds in cols.values()}) > 1:
            out.append((rg.name, "its columns have different lengths"))


# --------------------------------------------------------------------------- result groups
B = "biu"                        # a flag: a boolean or an integer 0 / 1


def finite(v):
    return ~np.isfinite(v), "must be finite"


def at_least_0(v):
    return ~(v >= 0), "must be a number >= 0"


def at_least_0_or_nan(v):
    return v < 0, "must be >= 0 or NaN"


def not_nan(v):
    return np.isnan(v), "must not be NaN"


def among(*allowed):
    def check(v):
        items = np.array([x.decode("utf-8", "replace") if isinstance(x, bytes) else x
                          for x in np.asarray(v, dtype=object).ravel()], dtype=object)
        return ~np.isin(items, list(allowed)).reshape(np.shape(v)), \
            f"must be one of {', '.join(map(str, allowed))}"
    return check


def below(n: int, low: int = 0):
    def check(v):
        return (v < low) | (v >= n), f"must be an index in {low}..{n - 1}" if n > low \
            else f"must be {low} (nothing to point at)"
    return check


def _array(g: h5py.Group, name: str, out: list, kind: str, shape: tuple, dims: dict,
           check=None, optional: bool = False):
    """The values of ``g/name``: a dataset of dtype ``kind`` (F numbers, I integers, B flags,
    S text) and ``shape``, whose entries are lengths or names of lengths (bound in ``dims`` by
    the first dataset that has them: every table's columns agree), whose values pass
    ``check`` (values -> (bad mask, why)). None, with the problem listed, if not."""
    ds = _member(g, name, out, h5py.Dataset, optional)
    if ds is None:
        return None
    text = h5py.check_string_dtype(ds.dtype) is not None
    good = text if kind == S else (not text and ds.dtype.kind in kind)
    bound = dict(dims)                  # a name's first axis binds it for the others
    good = good and ds.ndim == len(shape)
    for w, n in zip(shape, ds.shape) if good else ():
        if (bound.setdefault(w, n) if isinstance(w, str) else w) != n:
            good = False
    want = [dims.get(w, w) if isinstance(w, str) else w for w in shape]
    if not good:
        what = {F: "numbers", I: "integers", B: "flags (0 or 1)", S: "texts"}[kind]
        names = ", ".join(f"{s_}={w}" if isinstance(s_, str) and not isinstance(w, str)
                          else str(w) for s_, w in zip(shape, want))
        out.append((ds.name, f"must be {what} of shape ({names}{',' if len(want) == 1 else ''})"
                          f", found {ds.dtype} of shape {ds.shape}"))
        return None
    dims.update(bound)
    v = ds[()]
    if kind == B:
        check = check or (lambda x: (~np.isin(x, (0, 1)), "must be 0 or 1"))
    if check is not None and np.size(v):
        bad, why = check(v)
        if (i := _first(np.ravel(bad))) is not None:
            at = np.unravel_index(i, np.shape(v))
            where = f"row {at[0]}" if len(at) == 1 else \
                f"element {tuple(int(k) for k in at)}"
            item = np.ravel(v)[i]
            shown = item.decode("utf-8", "replace") if isinstance(item, bytes) else \
                item.item() if isinstance(item, np.generic) else item
            out.append((ds.name, f"{where} is {shown!r}: {why}"))
            return None
    return v


def _member(parent: h5py.Group, name: str, out: list, cls, optional: bool = False):
    """``parent/name`` if it is a ``cls`` (h5py.Group or h5py.Dataset), else None with the
    problem listed (none for a missing ``optional`` one)."""
    path = f"{parent.name.rstrip('/')}/{name}"
    kind, other = ("group", "dataset") if cls is h5py.Group else ("dataset", "group")
    if name not in parent:
        if not optional:
            out.append((path, f"the {kind} is missing"))
        return None
    obj = parent[name]
    if not isinstance(obj, cls):
        out.append((path, f"must be a {kind}, found a {other}"))
        return None
    return obj


def _group(parent: h5py.Group, name: str, out: list, optional: bool = False):
    return _member(parent, name, out, h5py.Group, optional)


def _layout(g: h5py.Group, want: str, out: list) -> bool:
    found = g.attrs.get("layout")
    if found is None or not _is_text(found) or str(found) != want:
        out.append((g.name, f"attribute 'layout' must be {want!r}, found "
                            f"{'none' if found is None else _describe(found)}"))
        return False
    return True


def _has(g: h5py.Group, attr: str, out: list) -> bool:
    if attr not in g.attrs:
        out.append((g.name, f"attribute '{attr}' is missing"))
        return False
    return True


def _rows_of(f: h5py.File, path) -> int | None:
    """The rows of the trajectory set at ``path`` (None: there is none)."""
    ds = f.get(f"{str(path).rstrip('/')}/traj/norm") if str(path).startswith("/") else None
    return ds.shape[0] if isinstance(ds, h5py.Dataset) and ds.ndim == 1 else None


def _history_table(g: h5py.Group, out: list, n: int | None) -> None:
    """A table of an initial function (secondary.store.write_table): theta, values, slopes."""
    d = {} if n is None else {"n": n}
    _array(g, "theta", out, F, ("J",), d, finite)
    _array(g, "values", out, F, ("J", "n"), d, finite)
    _array(g, "slopes", out, F, ("J", "n"), d, finite)
    _array(g, "breaks", out, F, ("K",), d, finite)


def _candidates(f: h5py.File, g: h5py.Group, out: list, n: int | None, verify) -> None:
    d: dict = {}
    group = _array(g, "group", out, S, ("C",), d)
    rows = _array(g, "row", out, I, ("C",), d, lambda v: (v < 0, "must be a row >= 0"))
    if group is not None and rows is not None:
        for j, (name, row) in enumerate(zip(group, rows)):
            n_rows = _rows_of(f, name.decode() if isinstance(name, bytes) else name)
            if n_rows is not None and row >= n_rows:
                out.append((f"{g.name}/row", f"row {j} is {int(row)}: beyond the {n_rows} "
                                             f"rows of its set"))
    _array(g, "t_min", out, F, ("C",), d, at_least_0)
    _array(g, "r_sampled", out, F, ("C",), d, at_least_0)
    _array(g, "norm", out, F, ("C",), d, at_least_0)
    _array(g, "verified", out, B, ("C",), d)
    for name in ("verification", "verification_reason", "verification_tight"):
        _array(g, name, out, S, ("C",), d)
    for name, vset in (("verification_row", verify[0]), ("verification_tight_row", verify[1])):
        top = -1 if vset is None else vset
        _array(g, name, out, I, ("C",), d, lambda v, top=top: (
            (v < -1) | (v >= max(top, 0)) & (v != -1),
            f"must be -1 or a row of the re-simulations ({top} stored)" if top >= 0 else
            "must be -1 (no re-simulations stored)"))
    for j in range(d.get("C", 0)):
        t = _group(g, f"c{j}", out)
        if t is not None:
            _history_table(t, out, n)


def _secondary(f: h5py.File, out: list) -> None:
    """/secondary (docs/secondary.md, section 6), every family and refinement."""
    g = _group(f, "secondary", out)
    n = None
    if g is None:
        return
    states = next((s.attrs.get("states") for s in f.get("scan", {}).values()
                   if isinstance(s, h5py.Group) and "states" in s.attrs), None) \
        if isinstance(f.get("scan"), h5py.Group) else None
    if states is not None:
        n = np.asarray(states).size

    def family(fg: h5py.Group, verify) -> None:
        rows = _group(fg, "rows", out, optional=True)
        if rows is not None:
            d: dict = {}
            top = _rows_of(f, f"/scan/{fg.name.rsplit('/', 1)[-1]}")
            _array(rows, "row", out, I, ("R",), d, below(top) if top is not None else
                   (lambda v: (v < 0, "must be a row >= 0")))
            _array(rows, "r_min", out, F, ("R",), d, at_least_0)
            _array(rows, "t_min", out, F, ("R",), d, at_least_0_or_nan)
        cand = _group(fg, "candidates", out, optional=True)
        if cand is not None:
            _candidates(f, cand, out, n, verify)
        seg = _group(fg, "segment", out, optional=True)
        if seg is not None:
            _history_table(seg, out, n)
        curve = _group(fg, "curve", out, optional=True)
        if curve is not None:
            d = {}
            _array(curve, "t", out, F, ("L",), d, finite)
            _array(curve, "r", out, F, ("L",), d, at_least_0)
        row, where = fg.attrs.get("source_row"), fg.attrs.get("source_set")
        if row is not None and where is not None and np.isfinite(row):
            top = _rows_of(f, str(where))
            if top is not None and not 0 <= row < top:
                out.append((fg.name, f"attribute 'source_row' is {np.asarray(row).item()!r}, "
                                     f"not a row of {where} ({top} rows)"))

    def verify_rows(parent):
        return tuple(_rows_of(f, f"{parent.name}/{k}") for k in ("verify", "verify_tight"))

    fams = _group(g, "families", out, optional=not bool(g.attrs.get("complete", False)))
    for _, fg in _members(fams, out) if fams is not None else []:
        if isinstance(fg, h5py.Group):
            family(fg, verify_rows(g))
    ref = _group(g, "refine", out, optional=True)
    for name, fg in _members(ref, out) if ref is not None else []:
        if isinstance(fg, h5py.Group) and not _is_set(fg):
            if "base" in fg and isinstance(fg["base"], h5py.Group):
                _history_table(fg["base"], out, n)
            best = _group(fg, "best", out, optional=True)
            if best is not None:
                family(best, verify_rows(ref))
            cand = _group(fg, "candidates", out, optional=True)
            if cand is not None:
                _candidates(f, cand, out, n, verify_rows(ref))


def _lower(f: h5py.File, out: list) -> None:
    """/lower (docs/hdf5-layout.md): the weights of both estimates and the JSON result."""
    g = f["lower"]
    if not _layout(g, "roa-lower/1", out) or not _has(g, "x_e", out):
        return
    x_e = np.asarray(g.attrs.get("x_e", []))
    d = {"n": x_e.size}
    for name in ("R_check", "R_check_float", "delay"):
        v = g.attrs.get(name)
        if v is None:
            out.append((g.name, f"attribute '{name}' is missing"))
        elif not (np.ndim(v) == 0 and v >= 0):
            out.append((g.name, f"attribute '{name}' must be a number >= 0, found "
                                f"{_describe(v)}"))
    for name in ("tuned", "identity"):
        s = _group(g, name, out)
        if s is None:
            continue
        e = dict(d)
        _array(s, "W0", out, F, ("n", "n"), e, finite)
        _array(s, "W1", out, F, ("d", "d"), e, finite)
        _array(s, "W2", out, F, ("d", "d"), e, finite)
        _array(s, "U0", out, F, ("n", "n"), e, finite)
        if "d" in e:
            _array(s, "gamma", out, F, (e["n"] + e["d"],), e, at_least_0)
        for k in ("R_check", "r", "alpha1", "alpha2"):
            if k not in s.attrs:
                out.append((s.name, f"attribute '{k}' is missing"))
    text = _array(g, "result", out, S, (), {})
    if text is not None:
        try:
            ok = isinstance(json.loads(text.decode() if isinstance(text, bytes) else text),
                            dict)
        except (ValueError, UnicodeDecodeError):
            ok = False
        if not ok:
            out.append((f"{g.name}/result", "is not a JSON object"))


def _sweep(f: h5py.File, out: list) -> None:
    """/sweep (docs/report.md): one row per value, every column of one length."""
    from roa_cli.store.layouts import SWEEP_LAYOUT as LAYOUT, SWEEP_STATUSES as STATUSES

    g = f["sweep"]
    if not _layout(g, LAYOUT, out):
        return
    d: dict = {}
    _array(g, "values", out, F, ("V",), d, finite)
    _array(g, "done", out, B, ("V",), d)
    _array(g, "status", out, S, ("V",), d, among(*STATUSES))
    for name in ("reason", "run_file"):
        _array(g, name, out, S, ("V",), d)
    _array(g, "lower_note", out, S, ("V",), d, optional=True)
    _array(g, "stable", out, I, ("V",), d, lambda v: (~np.isin(v, (-1, 0, 1)),
                                                       "must be -1, 0 or 1"))
    _array(g, "unstable_roots", out, I, ("V",), d, lambda v: (v < -1, "must be >= -1"))
    _array(g, "rightmost", out, F, ("V", 2), d)
    for name in ("R_hat", "R_hat_T"):
        _array(g, name, out, F, ("V",), d, at_least_0_or_nan)
    _array(g, "R_check", out, F, ("V",), d, at_least_0_or_nan, optional=True)
    _array(g, "trajectories", out, I, ("V",), d, lambda v: (v < 0, "must be >= 0"))
    _array(g, "seconds", out, F, ("V",), d, at_least_0_or_nan)
    fams = _group(g, "families", out)
    names = [str(x) for x in np.asarray(g.attrs.get("families", []), dtype=object).ravel()]
    for name in names if fams is not None else []:
        h = _group(fams, name, out)
        if h is None:
            continue
        for k in ("R_hat", "R_hat_T"):
            _array(h, k, out, F, ("V",), d, at_least_0_or_nan)
        _array(h, "t_min", out, F, ("V",), d, at_least_0_or_nan)
        _array(h, "argmin_p", out, F, ("V", "m"), dict(d), optional=True)
        _array(h, "verified", out, I, ("V",), d, lambda v: (~np.isin(v, (-1, 0, 1)),
                                                             "must be -1, 0 or 1"))


def _bifurcation(f: h5py.File, out: list) -> None:
    """/bifurcation (docs/bifurcation.md): part 1 and, if computed, the periodic orbits."""
    from roa_cli.store.layouts import BIFURCATION_LAYOUT as LAYOUT, BRANCH_ROOTS

    g = f["bifurcation"]
    if not _layout(g, LAYOUT, out) or not _has(g, "states", out):
        return
    d = {"n": np.asarray(g.attrs.get("states", [])).size}
    sign = (lambda v: (~np.isin(v, (-1, 1)), "must be +1 or -1"))
    b = _group(g, "branch", out)
    if b is not None:
        e = dict(d)
        _array(b, "parameter", out, F, ("P",), e, finite)
        _array(b, "unstable", out, I, ("P",), e, lambda v: (v < 0, "must be >= 0"))
        _array(b, "equilibrium", out, F, ("P", "n"), e, finite)
        _array(b, "rightmost_real", out, F, ("P",), e, not_nan)
        _array(b, "roots", out, F, ("P", BRANCH_ROOTS, 2), e)
        _array(b, "degree", out, I, ("P",), e, lambda v: (v < 0, "must be >= 0"))
    h = _group(g, "hopf", out)
    H = 0
    if h is not None:
        e = dict(d)
        _array(h, "value", out, F, ("H",), e, finite)
        _array(h, "omega", out, F, ("H",), e, at_least_0)
        _array(h, "direction", out, I, ("H",), e, sign)
        _array(h, "d_re_dp", out, F, ("H",), e, not_nan)
        _array(h, "residual", out, F, ("H",), e, at_least_0_or_nan)
        _array(h, "vector", out, F, ("H", "n", 2), e, finite)
        _array(h, "multiplicity", out, I, ("H",), e, lambda v: (v < 1, "must be >= 1"))
        _array(h, "method", out, S, ("H",), e)
        H = e.get("H", 0)
    rc = _group(g, "real_crossings", out)
    if rc is not None:
        e = {}
        _array(rc, "value", out, F, ("X",), e, finite)
        _array(rc, "direction", out, I, ("X",), e, sign)
        _array(rc, "d_lambda_dp", out, F, ("X",), e, not_nan)
    eq = _group(g, "equilibria", out)
    if eq is not None:
        e = dict(d)
        _array(eq, "x", out, F, ("E", "n"), e, finite)
        _array(eq, "norm", out, F, ("E",), e, at_least_0)
        _array(eq, "distance", out, F, ("E",), e, at_least_0)
        _array(eq, "stable", out, I, ("E",), e, lambda v: (~np.isin(v, (0, 1, 2)),
                                                            "must be 0, 1 or 2"))
        _array(eq, "unstable", out, I, ("E",), e, lambda v: (v < -1, "must be >= -1"))
        _array(eq, "of_interest", out, B, ("E",), e)
        _array(eq, "starts", out, I, ("E",), e, lambda v: (v < 0, "must be >= 0"))
        _array(eq, "rightmost", out, F, ("E", "W", 2), e)
    o = _group(g, "orbits", out, optional=True)
    if o is not None:
        _orbits(o, out, d, H)


def _orbits(o: h5py.Group, out: list, d: dict, H: int) -> None:
    """/bifurcation/orbits: a branch per Hopf point (of the ``H`` stored), the orbits at the
    target; ``d``: the number of states n."""
    from roa_cli.store.layouts import (BRANCH_MULTIPLIERS, BRANCH_PROFILE_SAMPLES,
                                       TARGET_MULTIPLIERS, TARGET_PROFILE_SAMPLES)

    bs = _group(o, "branches", out)
    kept = set()
    for name, br in _members(bs, out) if bs is not None else []:
        if not (name.isdigit() and int(name) < H):
            out.append((br.name, f"names no Hopf point (/bifurcation/hopf has {H})"))
            continue
        kept.add(int(name))
        e = dict(d)
        _array(br, "parameter", out, F, ("P",), e, finite)
        _array(br, "period", out, F, ("P",), e, lambda v: (~(np.isfinite(v) & (v > 0)),
                                                            "must be a finite period > 0"))
        for k in ("amplitude", "min_norm", "min_norm_pc", "trivial_error", "arclength",
                  "error_estimate"):
            _array(br, k, out, F, ("P",), e, at_least_0_or_nan if k != "arclength" else None)
        _array(br, "unstable", out, I, ("P",), e, lambda v: (v < -1, "must be >= -1"))
        _array(br, "multipliers", out, F, ("P", BRANCH_MULTIPLIERS, 2), e)
        _array(br, "degenerate", out, B, ("P",), e)
        _array(br, "profiles", out, F, ("P", BRANCH_PROFILE_SAMPLES, "n"), e, finite)
        sp = _group(br, "special_points", out)
        if sp is not None and "P" in e:
            s = {}
            _array(sp, "kind", out, S, ("K",), s, among("fold", "period_doubling", "torus",
                                                        "branch_point"))
            _array(sp, "index", out, I, ("K",), s, below(e["P"] - 1))
            _array(sp, "parameter", out, F, ("K",), s, not_nan)
            _array(sp, "period", out, F, ("K",), s, not_nan)
            _array(sp, "multiplier", out, F, ("K", 2), s)
    t = _group(o, "target", out)
    if t is None:
        return
    e = dict(d)
    _array(t, "branch", out, I, ("O",), e, lambda v: (~np.isin(v, sorted(kept)),
                                                       "must name a stored branch"))
    _array(t, "shift", out, I, ("O",), e, lambda v: (v < 0, "must be >= 0"))
    _array(t, "parameter", out, F, ("O",), e, finite)
    _array(t, "period", out, F, ("O",), e, lambda v: (~(np.isfinite(v) & (v > 0)),
                                                       "must be a finite period > 0"))
    for k in ("min_norm", "min_norm_pc", "t_min", "trivial_error", "amplitude"):
        _array(t, k, out, F, ("O",), e, at_least_0_or_nan)
    _array(t, "unstable", out, I, ("O",), e, lambda v: (v < -1, "must be >= -1"))
    _array(t, "stable", out, B, ("O",), e)
    _array(t, "multipliers", out, F, ("O", TARGET_MULTIPLIERS, 2), e)
    _array(t, "profiles", out, F, ("O", TARGET_PROFILE_SAMPLES, "n"), e, finite)
    _array(t, "refinement", out, F, ("O", "M", 4), e)
    _array(t, "simulation_verdict", out, S, ("O",), e)
    _array(t, "simulation_consistent", out, I, ("O",), e, lambda v: (
        ~np.isin(v, (-1, 0, 1)), "must be -1, 0 or 1"))
    for k in ("simulation_growth", "simulation_expected"):
        _array(t, k, out, F, ("O",), e)
    _array(t, "shift_matches", out, I, ("O",), e, lambda v: (v < 0, "must be >= 0"))


#: result group -> its check (a group not listed has no check beyond the walk's)
GROUPS = {"secondary": _secondary, "lower": _lower, "sweep": _sweep,
          "bifurcation": _bifurcation}


# --------------------------------------------------------------------------- entry points

def problems(f: h5py.File) -> list[tuple[str, str]]:
    """Everything in ``f`` that does not follow the layout, as (HDF5 path, what is wrong);
    an empty list for a whole file. Reads the attributes and every dataset but the sample
    blocks (each with its checksum), then checks each group against the layout."""
    out: list[tuple[str, str]] = []
    found: dict = {}
    _walk(f, out, found)
    if out:
        return out                      # objects that do not open: the rest would repeat it
    missing = _contents(found, out, checksums=_is_text(f.attrs.get("schema")) and
                        str(f.attrs.get("schema")) not in UNCHECKED)
    if out:
        return out                      # damaged bytes: what is read from them would repeat it
    _root(f, out)
    for g in found.get("sets", []):
        try:
            _trajectory_set(g, out)
            _rays(g, out)
        except Exception as exc:                             # noqa: BLE001 - h5py's reason
            out.append((g.name, f"cannot be read ({_reason(exc)})"))
    for name, check in GROUPS.items():
        if name in f:
            if not isinstance(f[name], h5py.Group):
                out.append((f"/{name}", "must be a group, found a dataset"))
                continue
            try:
                check(f, out)
            except Exception as exc:                         # noqa: BLE001 - h5py's reason
                out.append((f"/{name}", f"cannot be read ({_reason(exc)})"))
    return out + missing


def validate(f: h5py.File, path: str) -> None:
    """:func:`problems`, the first one raised as a :class:`StoreDamagedError`."""
    found = problems(f)
    if found:
        where, what = found[0]
        more = f" (and {len(found) - 1} more problems: roa check lists them)" \
            if len(found) > 1 else ""
        raise StoreDamagedError(what + more, file=os.fspath(path), where=where)


def failed_object(exc: BaseException) -> str | None:
    """The HDF5 path of the dataset or group whose read raised ``exc`` (h5py's frame has it
    as ``self``), or None."""
    tb = exc.__traceback__
    found = None
    while tb is not None:
        obj = tb.tb_frame.f_locals.get("self")
        if isinstance(obj, (h5py.Dataset, h5py.Group)):
            try:
                found = obj.name
            except Exception:                                # noqa: BLE001 - closed
                pass
        tb = tb.tb_next
    return found


def read_failure(exc: BaseException) -> bool:
    """Whether an exception raised while a run file was read is HDF5 failing to read it (a
    damaged chunk or object: its last frame is in h5py), not a bug of roa."""
    if isinstance(exc, (KeyError, OSError, RuntimeError, ValueError, TypeError)):
        tb = exc.__traceback__
        while tb is not None and tb.tb_next is not None:
            tb = tb.tb_next
        file = tb.tb_frame.f_code.co_filename if tb is not None else ""
        if os.sep + "h5py" + os.sep in file or file.startswith("h5py"):
            return True
        return isinstance(exc, OSError) and any(w in str(exc).lower() for w in _READ_WORDS) \
            and "write" not in str(exc).lower()
    return False
