"""Issue 20 through the commands: bad input exits 2 with one line on stderr, a run that cannot
give a result exits 1 with one line, and nothing else reaches the terminal."""

from __future__ import annotations

import pytest

from roa_cli.cli.scan import _num
from tests.study.test_input_validation import BASE


def one_line(result, code: int, *parts: str) -> str:
    assert result.exit_code == code, (result.exit_code, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("Error: ") and "Traceback" not in result.stderr
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]


def write(tmp_path, text: str, name: str = "s.yaml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("old, new, part", [
    ("name: small", "name: small # \x00", "U+0000"),
    ("name: small", 'name: "\\ud800"', "U+D800"),
    ("name: small", 'name: "a\\udcff"', "U+DCFF"),
])
def test_validate_refuses_characters_with_one_line(roa, tmp_path, old, new, part):
    path = write(tmp_path, BASE.replace(old, new))
    one_line(roa("validate", path), 2, f"{path}:2", part)


def test_validate_refuses_sizes_before_any_work(roa, tmp_path):
    path = write(tmp_path, BASE + "sweep:\n  parameter: a\n  values: {from: 1, to: 2, "
                 "num: 1000000000}\n")
    one_line(roa("validate", path), 2, "key 'sweep.values.num'", "above the limit")


@pytest.mark.parametrize("old, new, key", [("tau: 1}", "tau: 0}", "system.rhs.x"),
                                           ("x(t - tau)", "x(t - 0)", "system.rhs.x"),
                                           ("0.5*x(t - tau)", "0.5*x", "system.rhs")])
def test_zero_delay_validates_but_scan_and_test_refuse_it(roa, tmp_path, old, new, key):
    path = write(tmp_path, BASE.replace(old, new))
    assert roa("validate", path).exit_code == 0
    one_line(roa("scan", path, "-o", tmp_path / "r.h5", "--quiet"), 2, f"key '{key}'",
             f"{path}:")
    one_line(roa("test", path, "--phi", "x=1"), 2, f"key '{key}'")
    assert not (tmp_path / "r.h5").exists()


@pytest.mark.parametrize("value", ["nan", "inf", "1e300"])
def test_t_end_that_is_not_finite_or_too_long(roa, tmp_path, value):
    path = write(tmp_path, BASE)
    one_line(roa("scan", path, "-o", tmp_path / "r.h5", "--t-end", value, "--quiet"), 2,
             "key '--t-end'")
    one_line(roa("test", path, "--phi", "x=1", "--t-end", value), 2, "key '--t-end'")


def test_phi_with_a_byte_that_is_not_utf8(roa, tmp_path):
    path = write(tmp_path, BASE)
    one_line(roa("test", path, "--phi", "x=1\udcff"), 2, "byte 0xFF", "not UTF-8")


def test_huge_phi_is_refused_without_warnings(roa, tmp_path):
    # used to leak numpy RuntimeWarnings (the suite turns them into errors)
    path = write(tmp_path, BASE)
    one_line(roa("test", path, "--phi", "x=1e308", "--backend", "numpy"), 2,
             "beyond the limit of 1e+150")


def test_large_numbers_print_short():
    assert _num(0.5625) == "0.5625" and _num(1e308) == "1e+308" and _num(-2.5e7) == "-2.5e+07"


def test_a_scan_whose_every_trajectory_failed_exits_1(tmp_path, caplog):
    # 'failed' (step-size underflow with finite stages, the step limit): no result, exit 1;
    # more than half failed: a warning. (A rhs that is NaN, such as log of a negative state,
    # now gives 'diverged' or, with system.domain, 'escaped': issue 18.)
    from types import SimpleNamespace

    from roa_cli.cli.scan import check_failures
    from roa_cli.errors import IntegrationError

    def result(*counts):
        return SimpleNamespace(bounds=[SimpleNamespace(family=f"f{i}", simulated=sum(c.values()),
                                                       counts=c) for i, c in enumerate(counts)])

    missing = str(tmp_path / "none.h5")          # no stored reason to quote
    with pytest.raises(IntegrationError, match="every trajectory failed: 12 of the 12") as info:
        check_failures(result({"failed": 8}, {"failed": 4}), missing)
    assert info.value.exit_code == 1
    check_failures(result({"failed": 2, "converged": 10}), missing)      # quietly fine
    with caplog.at_level("WARNING"):
        check_failures(result({"failed": 7, "diverged": 1}, {"converged": 2}), missing)
    assert "7 of the 10 trajectories failed" in caplog.text
    check_failures(result({}), missing)


@pytest.mark.reproduce
def test_exploding_rhs_ends_with_the_step_history_cap(roa, tmp_path):
    # 1e308*x**3: the steps shrink to the floor and the history grew until a 1 GB allocation
    # failed; now the cap ends the run (exit 1, one line)
    path = write(tmp_path, BASE.replace("- x**3", "- 1e308*x**3"))
    one_line(roa("scan", path, "-o", tmp_path / "r.h5", "--quiet"), 1, "the steps became tiny")


@pytest.mark.parametrize("args, part", [
    (["sweep", "{s}", "-o", "{o}", "--values", "0:1:1000000000"], "above the limit of 10000"),
    (["sweep", "{s}", "-o", "{o}", "--values", "nan,1"], "finite"),
    (["scan", "{s}", "-o", "{o}", "--rays", "1000000000"], "1<=x<=100000"),
    (["scan", "{s}", "-o", "{o}", "--lookahead", "0"], "--lookahead"),
    (["scan", "{s}", "-o", "{o}", "--grid", "p=0:1:100000", "--grid", "q=0:1:100000"],
     "above the limit of 10000000"),
    (["scan", "{s}", "-o", "{o}", "--grid", "p=0:inf:10"], "finite"),
    (["nope"], "No such command"),
])
def test_command_line_sizes_and_usage_errors_are_one_line(roa, tmp_path, args, part):
    study = write(tmp_path, BASE + "sweep:\n  parameter: a\n  values: [1, 2]\n")
    args = [a.format(s=study, o=tmp_path / "r.h5") for a in args]
    one_line(roa(*args), 2, part)
    assert not (tmp_path / "r.h5").exists()
