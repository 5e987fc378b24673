"""Study builders for the bifurcation tests (studies given as text, or the paper's files)."""

from __future__ import annotations

from pathlib import Path

import pytest

from roa_cli.study.load import load_study, load_study_text

STUDIES = Path(__file__).resolve().parents[2] / "studies"


def study_text(states, parameters, rhs, *, constants=None, bifurcation=None,
               norm="space: pc", equilibrium=None) -> str:
    """A minimal study file: ``rhs`` maps state -> expression text."""
    lines = ["format: roa/1", "name: test", "system:", f"  states: [{', '.join(states)}]",
             "  parameters:"]
    lines += [f"    {k}: {v!r}" for k, v in parameters.items()]
    if constants:
        lines.append("  constants:")
        lines += [f"    {k}: {v}" for k, v in constants.items()]
    lines.append("  rhs:")
    lines += [f"    {k}: {v}" for k, v in rhs.items()]
    if equilibrium is not None:
        lines.append(f"  equilibrium: [{', '.join(repr(float(v)) for v in equilibrium)}]")
    lines += ["norm:", f"  {norm}"]
    if bifurcation:
        lines.append("bifurcation:")
        lines += [f"  {line}" for line in bifurcation]
    return "\n".join(lines) + "\n"


@pytest.fixture
def make_study():
    def make(*args, **kwargs):
        return load_study_text(study_text(*args, **kwargs))
    return make


@pytest.fixture(scope="session")
def swing():
    return load_study(STUDIES / "swing.yaml")


@pytest.fixture(scope="session")
def scalar1():
    return load_study(STUDIES / "scalar_tau1.yaml")


@pytest.fixture(scope="session")
def scalar5():
    return load_study(STUDIES / "scalar_tau5.yaml")
