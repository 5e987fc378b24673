"""Damage to a run file, each kind a function ``(path, rng) -> what it did`` (issue 20).

Used by the pinned cases (tests/cli/test_damaged_runs.py) and the property tests
(tests/cli/test_fuzz_contract.py). Every function edits the file in place: bytes with plain
file I/O, objects with plain h5py (as a user's own script or a bad disk would).
"""

from __future__ import annotations

import os
import struct

import h5py
import numpy as np


def _sets(f: h5py.File) -> list[str]:
    out = []
    f.visititems(lambda name, obj: out.append(name) if isinstance(obj, h5py.Group)
                 and "traj" in obj and "pieces" in obj else None)
    return sorted(out)


def objects(path) -> list[str]:
    """Every group and dataset of the file (HDF5 paths without the leading '/')."""
    out: list[str] = []
    with h5py.File(path, "r") as f:
        f.visit(out.append)
    return out


def attributes(path) -> list[tuple[str, str]]:
    """(object, attribute) for every attribute of the file ('' is the root)."""
    with h5py.File(path, "r") as f:
        out = [("", k) for k in f.attrs]
        f.visititems(lambda name, obj: out.extend((name, k) for k in obj.attrs) and None)
    return out


# --------------------------------------------------------------------------- bytes

def truncate(path, fraction: float) -> str:
    size = os.path.getsize(path)
    keep = int(size * fraction)
    with open(path, "r+b") as fh:
        fh.truncate(keep)
    return f"truncated to {keep} of {size} bytes"


def flip(path, rng: np.random.Generator, count: int, within: int | None = None) -> str:
    """Flip ``count`` random bytes (in the first ``within`` bytes, else anywhere)."""
    size = os.path.getsize(path)
    hi = min(size, within or size)
    raw = bytearray(open(path, "rb").read())
    pos = rng.integers(0, hi, count)
    for p in pos:
        raw[p] ^= int(rng.integers(1, 256))
    open(path, "wb").write(bytes(raw))
    return f"flipped {count} bytes in the first {hi}"


def zero_chunk(path, dataset: str, nbytes: int = 64) -> str:
    """Zero the first bytes of the first stored chunk of ``dataset`` (a bad sector)."""
    with h5py.File(path, "r") as f:
        ds = f[dataset]
        off = ds.id.get_offset() if ds.chunks is None else ds.id.get_chunk_info(0).byte_offset
    raw = bytearray(open(path, "rb").read())
    raw[off:off + nbytes] = bytes(nbytes)
    open(path, "wb").write(bytes(raw))
    return f"zeroed {nbytes} bytes of {dataset}'s first chunk"


def stored_at(path, dataset: str) -> tuple[int, int]:
    """(file offset, bytes) of the stored data of ``dataset``: its first chunk, or its
    contiguous bytes, or for text the bytes of its first text in HDF5's global heap."""
    with h5py.File(path, "r") as f:
        ds = f[dataset]
        at = ds.id.get_offset() if ds.chunks is None else ds.id.get_chunk_info(0).byte_offset
        size = ds.id.get_storage_size() if ds.chunks is None else \
            ds.id.get_chunk_info(0).size
        if h5py.check_string_dtype(ds.dtype) is None:
            return at, size
    return _heap_object(path, at)


def _heap_object(path, at: int) -> tuple[int, int]:
    """(offset, size) of the text a variable-length heap ID at ``at`` points to: the ID is
    (length u32, collection address u64, object index u32); a collection is 'GCOL', version,
    3 reserved bytes, its size u64, then objects (index u16, references u16, 4 reserved,
    size u64, the data padded to 8 bytes)."""
    raw = open(path, "rb").read()
    _, addr, index = struct.unpack_from("<IQI", raw, at)
    assert raw[addr:addr + 4] == b"GCOL"
    end, pos = addr + struct.unpack_from("<Q", raw, addr + 8)[0], addr + 16
    while pos + 16 <= end:
        k, _, size = struct.unpack_from("<HH4xQ", raw, pos)
        if k == index:
            return pos + 16, size
        pos += 16 + -(-size // 8) * 8
    raise AssertionError("heap object not found")


def flip_in(path, dataset: str, rng: np.random.Generator | None = None) -> str:
    """Flip one byte of the stored data of ``dataset`` (a bad sector under it)."""
    with h5py.File(path, "r") as f:
        if f[dataset].size == 0 or f[dataset].id.get_storage_size() == 0:
            return "no change (nothing stored)"
    at, size = stored_at(path, dataset)
    if size == 0:
        return "no change (an empty text)"
    k = at + (int(rng.integers(size)) if rng is not None else 0)
    raw = bytearray(open(path, "rb").read())
    raw[k] ^= 0x5A if rng is None else int(rng.integers(1, 256))
    open(path, "wb").write(bytes(raw))
    return f"flipped byte {k - at} of /{dataset}'s stored data"


# --------------------------------------------------------------------------- objects

def delete(path, name: str) -> str:
    with h5py.File(path, "r+") as f:
        del f[name]
    return f"deleted /{name}"


def replace(path, name: str, data) -> str:
    """Replace the dataset ``name`` by ``data`` (another shape or type; its attributes but
    the checksum ``crc32`` kept)."""
    with h5py.File(path, "r+") as f:
        attrs = {k: v for k, v in f[name].attrs.items() if k != "crc32"}
        del f[name]
        ds = f.create_dataset(name, data=data)
        for k, v in attrs.items():
            ds.attrs[k] = v
    return f"replaced /{name} by {np.asarray(data).dtype} {np.shape(data)}"


def set_values(path, name: str, values, index=slice(None)) -> str:
    """Write ``values`` into ``name[index]`` (same shape and type, wrong content; a
    ``crc32`` attribute made to match, as by a program that writes the layout wrongly)."""
    from roa_cli.store.schema import array_crc

    with h5py.File(path, "r+") as f:
        f[name][index] = values
        if "crc32" in f[name].attrs:
            f[name].attrs["crc32"] = np.uint32(array_crc(f[name][()]))
    return f"wrote {values!r} into /{name}[{index}]"


def set_attr(path, name: str, attr: str, value) -> str:
    with h5py.File(path, "r+") as f:
        f[name or "/"].attrs[attr] = value
    return f"set /{name} attribute {attr} to {value!r}"


def del_attr(path, name: str, attr: str) -> str:
    with h5py.File(path, "r+") as f:
        del f[name or "/"].attrs[attr]
    return f"deleted /{name} attribute {attr}"


def first_set(path) -> str:
    with h5py.File(path, "r") as f:
        return _sets(f)[0]


def first_block(path, tset: str | None = None) -> str:
    tset = tset or first_set(path)
    with h5py.File(path, "r") as f:
        return f"{tset}/samples/{sorted(f[tset]['samples'])[0]}"


# --------------------------------------------------------------------------- at random

#: values of another type or shape for a dataset or attribute
ODD_VALUES = ["text", b"\xff\xfe", 7, -1, 2 ** 40, 1.5, np.nan, np.inf, -np.inf,
              np.zeros(0), np.zeros((2, 3)), np.array(["a", "b"], dtype=object),
              np.arange(5, dtype="i1"), np.array([np.nan] * 3)]


def random_damage(path, rng: np.random.Generator, within: str = "") -> str:
    """One damage of a random kind at a random place (``within``: in that group, by h5py;
    or a byte flipped in the stored data of one of its datasets)."""
    kinds = ["delete", "retype", "attr", "del_attr", "values", "zero_chunk", "flip_in"]
    if not within:
        kinds += ["truncate", "flip", "flip_head"]
    kind = rng.choice(kinds)
    objs = [o for o in objects(path) if o.startswith(within)]
    if kind == "truncate":
        return truncate(path, float(rng.uniform(0, 1)))
    if kind == "flip":
        return flip(path, rng, int(rng.integers(1, 300)))
    if kind == "flip_head":
        return flip(path, rng, int(rng.integers(1, 40)), within=8192)
    if kind == "delete":
        return delete(path, objs[int(rng.integers(len(objs)))])
    if kind == "flip_in":
        with h5py.File(path, "r") as f:
            dsets = [o for o in objs if isinstance(f[o], h5py.Dataset)]
        return flip_in(path, dsets[int(rng.integers(len(dsets)))], rng)
    if kind in ("retype", "values"):
        with h5py.File(path, "r") as f:
            dsets = [o for o in objs if isinstance(f[o], h5py.Dataset)]
        name = dsets[int(rng.integers(len(dsets)))]
        if kind == "retype":
            return replace(path, name, ODD_VALUES[int(rng.integers(len(ODD_VALUES)))])
        with h5py.File(path, "r") as f:
            ds = f[name]
            if ds.size == 0 or ds.dtype.kind not in "iuf":
                return "no change (an empty or text dataset)"
            shape = ds.shape
        pos = tuple(int(rng.integers(s)) for s in shape)
        value = rng.choice([np.nan, -1, 10 ** 6, -(10 ** 6), 2 ** 31 - 1, 0, np.inf])
        with h5py.File(path, "r+") as f:
            ds = f[name]
            if ds.dtype.kind in "iu":
                value = 0 if not np.isfinite(value) else value
                info = np.iinfo(ds.dtype)
                value = int(np.clip(value, info.min, info.max))
            ds[pos] = value
        return f"wrote {value} into /{name}{list(pos)}"
    if kind == "zero_chunk":
        with h5py.File(path, "r") as f:
            chunked = [o for o in objs if isinstance(f[o], h5py.Dataset) and f[o].chunks
                       and f[o].id.get_num_chunks()]
        if not chunked:
            return "no change (no chunked dataset)"
        return zero_chunk(path, chunked[int(rng.integers(len(chunked)))],
                          int(rng.integers(1, 200)))
    attrs = [(o, a) for o, a in attributes(path) if o.startswith(within)]
    obj, attr = attrs[int(rng.integers(len(attrs)))]
    if kind == "del_attr":
        return del_attr(path, obj, attr)
    return set_attr(path, obj, attr, ODD_VALUES[int(rng.integers(len(ODD_VALUES)))])


def damage_at_random(path, rng: np.random.Generator, count: int, within: str = "") -> list:
    """``count`` random damages (:func:`random_damage`), fewer if plain h5py cannot open the
    file any more."""
    what = []
    for _ in range(count):
        try:
            what.append(random_damage(path, rng, within))
        except (OSError, KeyError, ValueError, TypeError, RuntimeError, IndexError):
            break
    return what


def still_flipped(path, what: list) -> bool:
    """Whether a dataset that :func:`flip_in` damaged (``what``: the damages done) is still in
    the file, as it was flipped (not deleted or replaced since)."""
    flipped = [w.split(" of /", 1)[1].rsplit("'s stored data", 1)[0] for w in what
               if w.startswith("flipped byte")]
    flipped = [n for n in flipped if not n.endswith("traj/reason")]    # (no checksum)
    later = " ".join(what)
    try:
        with h5py.File(path, "r") as f:
            return any(name in f and f"/{name} by" not in later and f"into /{name}" not in
                       later for name in flipped)
    except (OSError, KeyError, ValueError, RuntimeError):
        return False
