"""``roa bifurcate STUDY -o RUN.h5 [--json]``."""

from __future__ import annotations

import math

import h5py


def test_bifurcate_swing_json(roa, studies, tmp_path):
    out = tmp_path / "run.h5"
    result = roa("bifurcate", studies / "swing.yaml", "-o", out, "--json", "--no-orbits")
    assert result.exit_code == 0, result.stderr
    data = result.json
    assert data is not None
    assert data["parameter"] == "tau" and data["orbits"] == [] and data["R_hat_LC"] is None
    assert [h["direction"] for h in data["hopf"]] == \
        ["destabilizing", "stabilizing"] * 3 + ["destabilizing"]
    assert abs(data["hopf"][0]["value"] - 2.00304801517216) < 1e-10
    eq = data["equilibria"]
    assert eq[0]["x"] == [0.0, 0.0] and eq[0]["stable"] is True and eq[0]["norm"] == 0.0
    assert len(eq) == 5
    assert abs(data["R_hat_EQ"] - (math.pi - 2 * math.asin(0.5))) < 1e-12
    with h5py.File(out, "r") as f:
        assert f["bifurcation/hopf/value"].shape == (7,)
        assert f["bifurcation"].attrs["parameter"] == "tau"


def test_bifurcate_text_report(roa, studies, tmp_path):
    out = tmp_path / "run.h5"
    result = roa("bifurcate", studies / "scalar_tau5.yaml", "-o", out)
    assert result.exit_code == 0, result.stderr
    assert "Hopf points: none in the range" in result.stdout
    assert "R_hat_EQ = 1.41421" in result.stdout
    assert "written to" in result.stdout


def test_bifurcate_needs_the_section(roa, tmp_path):
    study = tmp_path / "s.yaml"
    study.write_text("format: roa/1\nname: s\nsystem:\n  states: [x]\n  parameters: {tau: 1}\n"
                     "  rhs: {x: -x(t - tau)}\nnorm: {space: pc}\n")
    result = roa("bifurcate", study, "-o", tmp_path / "run.h5", "--json")
    assert result.exit_code == 2
    assert "bifurcation" in result.stderr and result.stdout == ""


def test_bifurcate_refuses_a_run_file_of_another_study(roa, studies, tmp_path):
    out = tmp_path / "run.h5"
    assert roa("bifurcate", studies / "scalar_tau1.yaml", "-o", out).exit_code == 0
    result = roa("bifurcate", studies / "scalar_tau5.yaml", "-o", out, "--json")
    assert result.exit_code == 2
    assert "another study" in result.stderr


def test_bifurcate_ring_says_how_many_equilibria_and_names_the_states(roa, tmp_path):
    """A ring of 4 delayed swing machines (tests/systems.py): double Hopf points, the count of
    equilibria, distances, and the study's own state names (d0.., v0..) in the text."""
    from roa_cli.report.read import read_equilibria
    from tests.systems import swing_ring

    study = tmp_path / "ring4.yaml"
    study.write_text(swing_ring(4, tau=2.2, range_=(0.0, 2.2)))
    out = tmp_path / "run.h5"
    text = roa("bifurcate", study, "-o", out, "--no-orbits")
    assert text.exit_code == 0, text.stderr
    s = text.stdout
    assert "[double: 2 pairs of roots]" in s
    assert "x_e" not in s and "x[" not in s and "x =" not in s
    assert "stability of the equilibrium of interest (every state 0)" in s
    assert "d2 = 2.42449" in s and "distance 2.43564" in s
    assert "R_hat_EQ = 2.43564 (4 equilibria at that distance" in s
    assert "search coverage" in s
    data = roa("bifurcate", study, "-o", out, "--no-orbits", "--json").json
    summ = data["equilibrium_search"]
    assert summ["found"] == len(data["equilibria"]) > 100
    assert summ["nearest_count"] == 4
    assert f"{summ['found']} found" in s
    assert [h["multiplicity"] for h in data["hopf"]] == [1, 2, 1]
    far = [e for e in data["equilibria"] if e["stable"] is None]
    assert far and all(e["rightmost"] == [] and e["unstable"] is None for e in far)
    assert all(e["distance"] >= data["R_hat_EQ"] for e in data["equilibria"][1:])
    with h5py.File(out, "r") as f:
        assert list(f["bifurcation/hopf/multiplicity"][()]) == [1, 2, 1]
        assert f["bifurcation/equilibria"].attrs["found"] == summ["found"]
        eq = read_equilibria(f)
    assert eq.found == summ["found"] and eq.starts == summ["starts"]
    assert eq.unseen_share == summ["unseen_share"]
    assert eq.others[0].distance == data["R_hat_EQ"] and eq.others[0].stable is False
    assert any(o.stable is None for o in eq.others)


def test_orbit_branch_checks_and_failures_are_in_the_text():
    from types import SimpleNamespace as NS

    from roa_cli.bifurcation.continuation import Failure
    from roa_cli.cli.bifurcate import render_orbits

    def branch(i, crit):
        return NS(index=i, hopf_value=1.5 + i, hopf_direction="destabilizing",
                  criticality=crit, points=[0, 1, 2], end="left the range", specials=[],
                  failures=[Failure("singular Jacobian", 1.7, 6.2, 0.01, 2)] if i == 1 else [])

    orb = NS(branches=[branch(0, "supercritical"), branch(1, "subcritical"),
                       branch(2, "supercritical")],
             emergence=[{"criticality": "supercritical", "hopf_multiplicity": 1,
                         "orbit_unstable": 3, "expected": 0, "consistent": False},
                        {"criticality": "subcritical", "hopf_multiplicity": 1,
                         "orbit_unstable": 1, "expected": 1, "consistent": True},
                        {"criticality": "supercritical", "hopf_multiplicity": 2,
                         "orbit_unstable": 2, "expected": None, "consistent": None}],
             at_target=[], target=2.2, R_hat_LC=None, norm_space="pc",
             timing=lambda: {"newton_steps": 0}, failures=["a failure elsewhere"])
    text = "\n".join(render_orbits(NS(orbits=orb, parameter="tau")))
    assert "emergence check: FAILED (the first orbit has 3 unstable multipliers, 0 expected" \
        in text
    assert "emergence check: passed" in text
    assert "not applicable at a multiple Hopf point" in text
    assert "failure: Newton failed after orbit 2 (tau = 1.7" in text
    assert "failure: a failure elsewhere" in text


def test_a_cluster_of_special_points_prints_as_one_line():
    from types import SimpleNamespace as NS

    from roa_cli.cli.bifurcate import _specials_text

    near = [NS(kind=k, parameter=1.5903463 + 1e-9 * i, period=20.0 + i)
            for i, k in enumerate(["torus", "period_doubling", "torus", "branch_point"])]
    apart = [NS(kind="fold", parameter=0.7, period=3.0), NS(kind="torus", parameter=0.9,
                                                            period=4.0)]
    lines = _specials_text(apart + near, "delta")
    assert lines[:2] == ["    fold near delta = 0.7 (T = 3)", "    torus near delta = 0.9 (T = 4)"]
    assert len(lines) == 3
    assert lines[2].startswith("    4 multiplier crossings near delta = 1.59035 (torus 2, "
                               "period doubling 1, branch point 1) at periods T = 20 to 23")
    assert _specials_text(near[:3], "delta")[0] == "    torus near delta = 1.59035 (T = 20)"
