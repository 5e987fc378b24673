"""R4: runs side by side."""

from __future__ import annotations

import contextlib
import os

import h5py

from roa_cli.report.bounds import collect
from roa_cli.report.build import RunData
from roa_cli.report.compare import Run, draw_overlays, labels_for, to_json
from roa_cli.report.tables import compare_table


def test_labels():
    assert labels_for(["a/run.h5", "b/other.h5"]) == ["run", "other"]
    assert labels_for(["a/run.h5", "b/run.h5"]) == ["a/run.h5", "b/run.h5"]


def test_two_runs_side_by_side(cubic_run, scan_only, tmp_path):
    with contextlib.ExitStack() as st:
        runs = []
        for label, path in (("full", cubic_run), ("scan", scan_only)):
            f = st.enter_context(h5py.File(path, "r"))
            runs.append(Run(label, str(path), RunData(f), collect(f)))
        js = to_json(runs)
        figs = {o.key: o for o in draw_overlays(runs, str(tmp_path))}
        text = compare_table(["full", "scan"], [r.table for r in runs])
    assert [r["label"] for r in js["runs"]] == ["full", "scan"]
    assert abs(js["runs"][0]["R_hat"] - 1.0) < 1e-12 and js["smallest"] == "full"
    assert js["runs"][1]["sources"]["equilibria"] is None
    for key in ("bounds", "p1_p2_plane", "Secondary"):
        assert figs[key].path and os.path.getsize(figs[key].path) > 1000
        assert figs[key].label == f"compare:{key}"
    assert figs["limit_cycles_norms"].path is None
    lines = text.splitlines()
    eq = [ln for ln in lines if ln.startswith("equilibria")][0]
    assert eq.split()[-2:] == ["1.0000", "-"]          # the scan-only run has none
