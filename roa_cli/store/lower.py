"""The ``/lower`` group of a run file (docs/lower.md, docs/hdf5-layout.md): write and read.

Written whole by ``roa lower`` (an older group is replaced). Root attributes of the group:
``layout``, ``R_check`` (the proved bound with --certify), ``R_check_float``, ``method``,
``certified``, ``norm_space``, ``x_e``, ``delay`` (the largest); one
subgroup per weight choice (``tuned``, ``identity``) with the attributes of the estimate
(``R_check``, ``r``, ``alpha1``, ``alpha2``, ``margin``) and the datasets ``W0``, ``W1``,
``W2``, ``U0``, ``gamma`` (|g| <= gamma . (|x_1|, ..., |x_D(t - h)|) at r); ``result`` holds the command's JSON.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Optional

import h5py
import numpy as np

from roa_cli.store.runfile import replace_group
from roa_cli.store.schema import CHECKSUM, text_dataset

GROUP = "lower"
LAYOUT = "roa-lower/1"
_ESTIMATE_ATTRS = ("R_check", "r", "alpha1", "alpha2", "margin")


def write_lower(f: h5py.File, result) -> h5py.Group:
    """Write a :class:`roa_cli.lower.run.LowerResult` into ``f/lower``."""
    g = replace_group(f, GROUP)
    g.attrs["layout"] = LAYOUT
    g.attrs["description"] = ("R_check <= R_X: every initial function of norm below R_check is "
                              "attracted by x_e (Lyapunov-Krasovskii functional of complete "
                              "type, docs/lower.md)")
    g.attrs["R_check"] = float(result.R_check)
    g.attrs["method"] = result.to_json()["method"]
    g.attrs["certified"] = bool(result.certified)
    g.attrs["R_check_float"] = float(result.R_check_float)
    g.attrs["norm_space"] = result.space
    g.attrs["x_e"] = np.asarray(result.x_e, dtype=float)
    g.attrs["delay"] = float(result.delay)
    for name, est in (("tuned", result.best), ("identity", result.plain)):
        s = g.create_group(name)
        for k in _ESTIMATE_ATTRS:
            s.attrs[k] = float(getattr(est, k))
        for k in ("W0", "W1", "W2"):
            s.create_dataset(k, data=np.asarray(getattr(est.weights, k), dtype=float),
                             **CHECKSUM)
        s.create_dataset("U0", data=np.asarray(est.constants.U0, dtype=float), **CHECKSUM)
        s.create_dataset("gamma", data=np.asarray(est.gamma, dtype=float), **CHECKSUM)
    text_dataset(g, "result", json.dumps(result.to_json(), default=float))
    return g


@dataclass(frozen=True)
class StoredLower:
    """What the report needs of ``/lower``."""

    R_check: float
    certified: bool
    method: str
    r: float
    alpha1: float
    alpha2: float
    identity: Optional[float]


def read_lower(f: h5py.File) -> Optional[StoredLower]:
    """The stored lower bound, or None when ``roa lower`` has not written one."""
    if GROUP not in f:
        return None
    g = f[GROUP]
    if str(g.attrs.get("layout", "")) != LAYOUT:
        return None
    t = g["tuned"].attrs
    ident = g["identity"].attrs.get("R_check") if "identity" in g else None
    method = g.attrs.get("method", "")
    return StoredLower(float(g.attrs["R_check"]), bool(g.attrs.get("certified", False)),
                       method.decode() if isinstance(method, bytes) else str(method),
                       float(t["r"]), float(t["alpha1"]), float(t["alpha2"]),
                       None if ident is None or not math.isfinite(ident) else float(ident))
