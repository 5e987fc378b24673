"""The /bifurcation group of a run file: self-describing, replaced on re-run, read back."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pytest

from roa_cli.bifurcation.analysis import analyse, to_json
from roa_cli.errors import StoreError
from roa_cli.store.bifurcation import GROUP, read_bifurcation, write_bifurcation
from roa_cli.store.runfile import open_run
from roa_cli.study.load import load_study

STUDIES = Path(__file__).resolve().parents[2] / "studies"


@pytest.fixture(scope="module")
def scalar_result():
    study = load_study(STUDIES / "scalar_tau1.yaml")
    return study, analyse(study, log2=6)


def test_written_group_is_self_describing(tmp_path, scalar_result):
    study, result = scalar_result
    path = tmp_path / "run.h5"
    with open_run(path, study) as f:
        write_bifurcation(f, result)
    with h5py.File(path, "r") as f:
        g = f[GROUP]
        assert g.attrs["parameter"] == "tau" and g.attrs["target"] == 1.0
        assert list(g) == ["branch", "equilibria", "hopf", "orbits", "real_crossings"]
        datasets = []
        g.visititems(lambda name, obj: datasets.append(obj) if isinstance(obj, h5py.Dataset)
                     else None)
        assert len(datasets) >= 20
        for d in datasets:
            assert d.attrs["description"] and "unit" in d.attrs, d.name
        b = g["branch"]
        assert np.array_equal(b["parameter"][()], result.branch.values)
        assert np.array_equal(b["unstable"][()], result.branch.unstable)
        e = g["equilibria"]
        assert e["x"].shape == (3, 1)
        assert e["norm"][()] == pytest.approx([0.0, math.sqrt(2), math.sqrt(2)])
        assert list(e["stable"][()]) == [1, 0, 0]
        assert g["hopf/value"].shape == (0,)


def test_rerun_replaces_the_group_and_reads_back(tmp_path, scalar_result):
    study, result = scalar_result
    path = tmp_path / "run.h5"
    with open_run(path, study) as f:
        f.create_group("scan").attrs["kept"] = 1          # another command's results stay
        write_bifurcation(f, result)
    fewer = replace(result, equilibria=result.equilibria[:1])
    with open_run(path, study) as f:
        write_bifurcation(f, fewer)
    with h5py.File(path, "r") as f:
        assert f["scan"].attrs["kept"] == 1
        data = read_bifurcation(f)
    assert len(data["equilibria"]) == 1 and data["R_hat_EQ"] is None
    full = to_json(fewer)
    assert data["parameter"] == full["parameter"] and data["hopf"] == full["hopf"]
    assert data["equilibria"][0]["x"] == full["equilibria"][0]["x"]
    assert np.array_equal(data["equilibria"][0]["rightmost"], full["equilibria"][0]["rightmost"])


def test_reading_a_file_without_results(tmp_path, scalar_result):
    study, _ = scalar_result
    path = tmp_path / "run.h5"
    with open_run(path, study) as f:
        with pytest.raises(StoreError):
            read_bifurcation(f)
