"""Run files compared by their contents: every trajectory set's rows and decoded samples,
every other dataset and attribute except the wall-clock ones (the layout of the encoded
samples, samples/ and pieces/, depends on when the background writer finished, even
in-process; their decoded values are compared)."""

from __future__ import annotations

import h5py
import numpy as np

from roa_cli.store.trajectories import SampleReader

#: attributes that hold times or the writing process, not results
CLOCK = {"wall_seconds", "last_wall_seconds", "seconds", "wall", "writer", "created",
         "modified", "roa_version", "command"}


def _equal(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    if a.dtype.kind == "f" and b.dtype.kind == "f":
        return bool(np.array_equal(a, b, equal_nan=True))
    return bool(np.array_equal(a, b))


def contents(path) -> dict:
    """path in the file -> value: datasets outside samples/ and pieces/, attributes (not
    CLOCK), and for every trajectory set ``<set>/row<i>`` the decoded (t, x, r) of row i."""
    out = {}
    with h5py.File(path, "r", locking=False) as f:
        def visit(name, obj):
            parts = name.split("/")
            if "samples" in parts or "pieces" in parts:
                return
            for k, v in obj.attrs.items():
                if k not in CLOCK and not (k == "crc32" and parts[-1] in CLOCK):
                    out[f"{name}@{k}"] = v          # (a clock's checksum follows its values)
            if isinstance(obj, h5py.Dataset):
                if parts[-1] not in CLOCK:
                    out[name] = obj[()]
            elif "traj" in obj and "pieces" in obj:
                rd = SampleReader(obj)
                for row in range(obj["traj"]["norm"].shape[0]):
                    out[f"{name}/row{row}"] = rd.samples(row)
        for k, v in f.attrs.items():
            if k not in CLOCK:
                out[f"@{k}"] = v
        f.visititems(visit)
    return out


def differences(a, b) -> list[str]:
    """The keys where the files differ (empty: the same results)."""
    ca, cb = contents(a), contents(b)
    bad = sorted(set(ca) ^ set(cb))
    for k in sorted(set(ca) & set(cb)):
        u, v = ca[k], cb[k]
        if isinstance(u, tuple):
            if not all(_equal(p, q) for p, q in zip(u, v)):
                bad.append(k)
        elif not _equal(u, v):
            bad.append(k)
    return bad


def pieces(path) -> dict:
    """Trajectory set -> the sorted list of its stored pieces, each (trajectory row, k0,
    count, order, rice, qexp, bytes): what the file holds apart from the blocks' layout."""
    out = {}
    with h5py.File(path, "r", locking=False) as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Group) and "traj" in obj and "pieces" in obj:
                pc = obj["pieces"]
                cols = {k: pc[k][()] for k in ("traj", "k0", "count", "block", "start",
                                               "nbytes", "order", "rice", "qexp")}
                rows = []
                for j in range(cols["traj"].size):
                    a, nb = int(cols["start"][j]), int(cols["nbytes"][j])
                    blk = obj["samples"][f"{int(cols['block'][j]):06d}"] if nb else None
                    data = bytes(blk[a:a + nb]) if nb else b""
                    rows.append((int(cols["traj"][j]), int(cols["k0"][j]),
                                 int(cols["count"][j]), tuple(cols["order"][j].tolist()),
                                 tuple(cols["rice"][j].tolist()),
                                 tuple(cols["qexp"][j].tolist()), data))
                out[name] = sorted(rows)
        f.visititems(visit)
    return out
