"""Sample blocks of a trajectory set (``samples/``): writing one, and copying a set without
the orphan pieces a stopped run leaves (``roa check --repair``, docs/hdf5-layout.md).

Apart from roa_cli.store.trajectories so that the file-level repair in
roa_cli.store.runfile uses it without importing the trajectory sets (which import runfile).
"""

from __future__ import annotations

import h5py
import numpy as np

_SAMPLE_CHUNK = 1 << 18           # bytes per chunk of a sample block (each with a checksum)


def new_block(samples: h5py.Group, block: int, data: np.ndarray) -> None:
    """The block ``block`` of ``samples/``: the bytes ``data``, written once, in chunks of at
    most _SAMPLE_CHUNK bytes, each with a checksum."""
    parts = -(-data.size // _SAMPLE_CHUNK)              # chunks of equal size: no padding
    ds = samples.create_dataset(f"{block:06d}", data=data, chunks=(-(-data.size // parts),),
                                fletcher32=True)
    ds.attrs["description"] = "bytes of the sample codec's pieces (pieces/)"


def copy_attrs(src, dst) -> None:
    """Every attribute of ``src`` onto ``dst``, with its stored type."""
    for name in src.attrs:
        dst.attrs.create(name, src.attrs[name], dtype=src.attrs.get_id(name).dtype)


def _table_like(src: h5py.Dataset, parent: h5py.Group, values: np.ndarray) -> None:
    """A copy of the extendable table ``src`` holding ``values``: its type, chunks, filters
    and attributes (its creation properties), and the rows given."""
    shape = (values.shape[0],) + src.shape[1:]
    space = h5py.h5s.create_simple(shape, tuple(h5py.h5s.UNLIMITED if m is None else m
                                                for m in src.maxshape))
    name = src.name.rsplit("/", 1)[-1].encode()
    ds = h5py.Dataset(h5py.h5d.create(parent.id, name, src.id.get_type(), space,
                                      dcpl=src.id.get_create_plist()))
    if values.shape[0]:
        ds[...] = values
    copy_attrs(src, ds)


def orphan_bytes(g: h5py.Group) -> int:
    """Bytes of ``samples/`` of the set ``g`` that no live piece (pieces/traj >= 0) holds:
    orphan pieces (a run stopped before their trajectories were decided) and blocks whose
    pieces were never indexed."""
    pc = g["pieces"]
    live = pc["traj"][...] >= 0
    held = int(pc["nbytes"][...][live].sum())
    return sum(int(g["samples"][k].shape[0]) for k in g["samples"]) - held


def copy_without_orphans(src: h5py.Group, dst_parent: h5py.Group) -> None:
    """Copy the trajectory set ``src`` into ``dst_parent`` (same name) without its orphan
    pieces and the bytes nothing points to (``roa check --repair``): the live pieces' rows
    in their order, each block that holds only live bytes copied as it is stored, the
    others rewritten with just the live pieces' bytes (their ``start`` moved), blocks
    without live pieces left out. The decoded samples of every row are unchanged."""
    name = src.name.rsplit("/", 1)[-1]
    g = dst_parent.create_group(name)
    copy_attrs(src, g)
    for key in src:
        if key not in ("pieces", "samples"):
            src.copy(src[key], g, name=key)
    pc = src["pieces"]
    cols = {key: pc[key][...] for key in pc}
    live = np.flatnonzero(cols["traj"] >= 0)
    block, start, nbytes = cols["block"][live], cols["start"][live], cols["nbytes"][live]
    start = start.copy()
    samples = g.create_group("samples")
    copy_attrs(src["samples"], samples)
    for b in np.unique(block):
        ds = src["samples"][f"{int(b):06d}"]
        mine = np.flatnonzero(block == b)
        mine = mine[np.argsort(start[mine], kind="stable")]
        ends = np.cumsum(nbytes[mine])
        if np.array_equal(start[mine], ends - nbytes[mine]) and ends[-1] == ds.shape[0]:
            src["samples"].copy(ds, samples)            # every byte live: as it is stored
            continue
        data = ds[...]
        new_block(samples, int(b), np.concatenate(
            [data[a:a + n] for a, n in zip(start[mine], nbytes[mine])]))
        copy_attrs(ds, samples[f"{int(b):06d}"])
        start[mine] = ends - nbytes[mine]
    cols["start"][live] = start
    pieces = g.create_group("pieces")
    copy_attrs(pc, pieces)
    for key in pc:
        _table_like(pc[key], pieces, cols[key][live])
