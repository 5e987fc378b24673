"""The layout check of /bifurcation with its periodic orbits (roa_cli.store.schema, issue 20).

A run file with ``roa bifurcate``'s part 1 and part 2 (tests/report/_runs.py, HOPF_STUDY: one
Hopf point, one branch of orbits, one orbit at the target) is damaged in one way; the check
on open must name the HDF5 path and what is wrong. Random damage of the group runs ``report``
and ``check`` in a child with a time and a memory limit (tests/cli/_contained.py): exit 0, or
exit 2 with one line, and exit 2 whenever a byte of a dataset's stored data was flipped.
"""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from roa_cli.store import schema
from tests.cli import _damage as D
from tests.cli._contained import contained
from tests.cli.test_fuzz_contract import assert_contract
from tests.report._runs import build_orbit_run

B = "bifurcation/orbits/branches/0"
T = "bifurcation/orbits/target"


@pytest.fixture(scope="module")
def orbit_run(tmp_path_factory):
    return build_orbit_run(tmp_path_factory.mktemp("orbits"))


def first_problem(path):
    with h5py.File(path, "r") as f:
        found = schema.problems(f)
    return found[0] if found else None


def test_the_whole_file_passes(orbit_run):
    assert first_problem(orbit_run) is None


#: (name, damage, HDF5 path, fragment of what is wrong)
FAULTS = [
    ("a branch naming no Hopf point", lambda p: _move(p, B, "bifurcation/orbits/branches/4"),
     "/bifurcation/orbits/branches/4", "names no Hopf point (/bifurcation/hopf has 1)"),
    ("a period of 0", lambda p: D.set_values(p, f"{B}/period", 0.0, 2),
     f"/{B}/period", "row 2 is 0.0: must be a finite period > 0"),
    ("profiles of another shape", lambda p: D.replace(p, f"{B}/profiles", np.zeros((3, 3))),
     f"/{B}/profiles", "must be numbers of shape (P={P}, 128, n=1), found float64"),
    ("a NaN in a profile", lambda p: D.set_values(p, f"{T}/profiles", np.nan, (0, 5, 0)),
     f"/{T}/profiles", "element (0, 5, 0) is nan: must be finite"),
    ("a special point beyond the branch", lambda p, P: D.set_values(
        p, f"{B}/special_points/index", P - 1, 0),
     f"/{B}/special_points/index", "row 0 is {P1}: must be an index in 0..{P2}"),
    ("a special point of an unknown kind", lambda p: _retext(
        p, f"{B}/special_points/kind", ["cusp"]),
     f"/{B}/special_points/kind", "row 0 is 'cusp': must be one of fold"),
    ("an orbit on a branch not stored", lambda p: D.set_values(p, f"{T}/branch", 3, 0),
     f"/{T}/branch", "row 0 is 3: must name a stored branch"),
    ("the target's multipliers deleted", lambda p: D.delete(p, f"{T}/multipliers"),
     f"/{T}/multipliers", "the dataset is missing"),
    ("a short column", lambda p, P: D.replace(p, f"{B}/unstable", np.zeros(P - 1, dtype="i4")),
     f"/{B}/unstable", "must be integers of shape (P={P},)"),
    ("a byte flipped in the min_norm curve", lambda p: D.flip_in(p, f"{B}/min_norm"),
     f"/{B}/min_norm", "checksum"),
    ("a byte flipped in a verdict text", lambda p: D.flip_in(p, f"{T}/simulation_verdict"),
     f"/{T}/simulation_verdict", "does not match its checksum"),
]


def _move(p, src, dst):
    with h5py.File(p, "r+") as f:
        f.move(src, dst)


def _retext(p, name, items):
    with h5py.File(p, "r+") as f:
        del f[name]
        parent, _, leaf = name.rpartition("/")
        schema.text_dataset(f[parent], leaf, items)


@pytest.mark.parametrize("name,damage,where,what", FAULTS, ids=[c[0] for c in FAULTS])
def test_faults_of_the_orbits_are_found(orbit_run, tmp_path, name, damage, where, what):
    bad = tmp_path / "bad.h5"
    shutil.copy(orbit_run, bad)
    with h5py.File(orbit_run, "r") as f:
        P = f[f"{B}/period"].shape[0]             # the orbits the continuation stored
    if damage.__code__.co_argcount == 2:
        damage(bad, P)
    else:
        damage(bad)
    what = what.format(P=P, P1=P - 1, P2=P - 2)
    found = first_problem(bad)
    assert found is not None and found[0] == where and what in found[1], found


def test_a_fault_is_one_line_in_report(orbit_run, tmp_path):
    bad = tmp_path / "bad.h5"
    shutil.copy(orbit_run, bad)
    D.set_values(bad, f"{B}/period", np.nan, 0)
    out = contained(["report", str(bad)], seconds=60)
    assert_contract(out)
    assert out["code"] == 2 and f"HDF5 path /{B}/period: row 0 is nan" in out["stderr"]


@settings(max_examples=15, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2 ** 32 - 1), command=st.sampled_from(("report", "check")),
       damages=st.integers(1, 3))
def test_random_damage_of_the_orbits_keeps_the_contract(orbit_run, tmp_path, seed, command,
                                                        damages):
    bad = tmp_path / f"bad-{seed}.h5"
    shutil.copy(orbit_run, bad)
    rng = np.random.default_rng(seed)
    what = D.damage_at_random(bad, rng, damages, within="bifurcation")
    out = contained([command, str(bad)], seconds=60, memory=1_500_000_000)
    out["damage"] = what
    assert_contract(out)
    if D.still_flipped(bad, what):
        assert out["code"] == 2, out                # a checksum is never silent
    bad.unlink()
