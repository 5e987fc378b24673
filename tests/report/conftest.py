"""Fixtures of the report tests: a run file of the cubic study with known bounds."""

from __future__ import annotations

import h5py
import pytest

from tests.report._runs import cached_run


@pytest.fixture(scope="session")
def cubic_run(tmp_path_factory):
    """Path of the full cubic run (star + grid scan, secondary, bifurcation)."""
    return cached_run(tmp_path_factory)


@pytest.fixture
def cubic(cubic_run):
    """The cubic run file, open read-only."""
    with h5py.File(cubic_run, "r") as f:
        yield f


@pytest.fixture
def scan_only(cubic_run, tmp_path):
    """A copy of the cubic run with only the study and /scan (nothing else ran)."""
    path = tmp_path / "scan_only.h5"
    with h5py.File(cubic_run, "r") as src, h5py.File(path, "w") as dst:
        for k, v in src.attrs.items():
            dst.attrs[k] = v
        src.copy("study", dst)
        src.copy("scan", dst)
    return path
