"""``roa validate``: exit codes, the JSON object, one-line errors; the CLI frame's helpers."""

from __future__ import annotations

import json
import math

import click
import numpy as np
import pytest
from click.testing import CliRunner

from roa_cli import __version__
from roa_cli.cli.errors import emit_json, handle_errors, jsonable, set_kept
from roa_cli.errors import IntegrationError


def test_validate_swing_json(roa, studies):
    result = roa("validate", studies / "swing.yaml", "--json")
    assert result.exit_code == 0, result.stderr
    info = result.json
    assert info is not None and result.stderr == ""
    assert info["name"] == "delayed swing equation"
    assert info["states"] == ["x1", "x2"]
    assert info["parameters"] == {"a": 0.05, "at": 0.125, "w": 0.5, "tau": 20.0}
    assert info["constants"]["ye"]["expression"] == "asin(w)"
    assert abs(info["constants"]["ye"]["value"] - math.asin(0.5)) < 1e-15
    assert info["delays"] == [{"value": 20.0, "expression": "tau", "states": ["x2"]}]
    assert info["delayed_states"] == ["x2"]
    assert [f["name"] for f in info["families"]] == ["constant", "jump", "cos", "sin",
                                                     "constant0"]
    assert info["families"][1] == {"name": "jump", "params": ["p1", "p2"],
                                   "phi": {"x1": "p1", "x2": "p2*at0(theta)"}}
    assert info["norm"] == {"space": "quotient", "history": ["x2"], "history_auto": True,
                            "outer": 2.0}
    assert info["solver"]["method"] == "rk45" and info["solver"]["t_end"] == 2000.0
    assert info["solver"]["diverged_above"] == [1000.0]
    assert info["sections"] == ["system", "norm", "families", "scan", "solver", "bifurcation",
                                "sweep"]


def test_validate_delay_values_follow_the_parameters(roa, tmp_path):
    study = tmp_path / "two.yaml"
    study.write_text("format: roa/1\nsystem:\n  states: [x, y]\n  parameters: {tau: 2}\n"
                     "  rhs:\n    x: -x + 0.5*y(t - 3*tau/2) + x(t - tau)\n"
                     "    y: -y(t - tau) + y(t - 1.5*tau)\n"
                     "norm: {space: quotient, outer: .inf}\n")
    result = roa("validate", study, "--json")
    assert result.exit_code == 0, result.stderr
    delays = result.json["delays"]
    assert [d["value"] for d in delays] == [2.0, 3.0]       # distinct, ascending, merged
    assert delays[0]["states"] == ["x", "y"] and delays[1]["states"] == ["y"]
    assert result.json["delayed_states"] == ["x", "y"]
    assert result.json["norm"]["outer"] == "inf"
    assert result.json["families"] == []


@pytest.mark.parametrize("name", ["swing", "scalar_tau1", "scalar_tau5"])
def test_validate_human_output(roa, studies, name):
    result = roa("validate", studies / f"{name}.yaml")
    assert result.exit_code == 0, result.stderr
    out = result.stdout
    for part in ("states:", "parameters:", "delays:", "delayed states:", "norm:", "families:",
                 "solver:", "sections:"):
        assert part in out
    if name == "swing":
        assert "ye = asin(w) = 0.523598775598" in out
        assert "tau = 20  (delays x2)" in out
        assert "norm: quotient, history [x2]" in out
    else:
        assert "norm: pc" in out and "jump (p): x = p*at0(theta)" in out


def test_bad_input_one_line_on_stderr_exit_2(roa, studies, tmp_path):
    text = (studies / "swing.yaml").read_text().replace("  rtol: 1.0e-6", "  rtoll: 1.0e-6")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    line = next(i + 1 for i, s in enumerate(text.splitlines()) if "rtoll" in s)
    for args in (("validate", bad), ("validate", bad, "--json")):
        result = roa(*args)
        assert result.exit_code == 2
        assert result.stdout == ""
        err = result.stderr.strip()
        assert "\n" not in err and "Traceback" not in err
        assert err.startswith(f"Error: {bad}:{line}, key 'solver.rtoll': unknown key 'rtoll'; "
                              "did you mean 'rtol'?")


def test_expression_error_exit_2(roa, tmp_path):
    bad = tmp_path / "expr.yaml"
    bad.write_text("format: roa/1\nsystem:\n  states: [x]\n  rhs:\n"
                   "    x: \"__import__('os').system('echo hi')\"\nnorm: {space: pc}\n")
    result = roa("validate", bad)
    assert result.exit_code == 2 and result.stdout == ""
    err = result.stderr.strip()
    assert err.startswith(f"Error: {bad}:5, key 'system.rhs.x': ") and "\n" not in err


def test_missing_file_exit_2(roa, tmp_path):
    result = roa("validate", tmp_path / "nope.yaml", "--json")
    assert result.exit_code == 2 and result.stdout == ""
    assert result.stderr.strip() == f"Error: {tmp_path / 'nope.yaml'}: no such file"


def test_usage_errors_and_version(roa):
    assert roa("validate").exit_code == 2                       # click: missing argument
    result = roa("--version")
    assert result.exit_code == 0 and result.stdout.strip() == f"roa {__version__}"
    result = roa("--help")
    assert result.exit_code == 0 and "validate" in result.stdout


# --------------------------------------------------------------------------- the frame's helpers

def test_jsonable_converts_numpy_and_non_finite():
    data = {"a": np.float64(1.5), "b": np.int32(3), "c": np.array([1.0, np.nan, np.inf]),
            "d": (np.bool_(True), float("-inf")), "e": np.complex128(1 + 2j)}
    out = jsonable(data)
    assert out == {"a": 1.5, "b": 3, "c": [1.0, None, None], "d": [True, None], "e": [1.0, 2.0]}
    assert type(out["b"]) is int and type(out["d"][0]) is bool
    json.dumps(out, allow_nan=False)
    with pytest.raises(TypeError):
        jsonable(object())


def _command(body):
    @click.command()
    @handle_errors
    def cmd():
        body()
        emit_json({"ok": np.float32(0.5)})
    return cmd


def test_handle_errors_exit_codes():
    runner = CliRunner()

    def failed_run():
        raise IntegrationError("step size underflow at t = 3")

    result = runner.invoke(_command(failed_run))
    assert result.exit_code == 1 and result.stdout == ""
    assert result.stderr.strip() == "Error: step size underflow at t = 3"

    def interrupted():
        set_kept("out.h5 keeps the 12 finished rays")
        raise KeyboardInterrupt

    result = runner.invoke(_command(interrupted))
    assert result.exit_code == 130 and result.stdout == ""
    assert result.stderr.strip() == "Interrupted; out.h5 keeps the 12 finished rays."

    def interrupted_early():
        raise KeyboardInterrupt

    result = runner.invoke(_command(interrupted_early))
    assert result.exit_code == 130
    assert "nothing was written" in result.stderr

    result = runner.invoke(_command(lambda: None))
    assert result.exit_code == 0 and json.loads(result.stdout) == {"ok": 0.5}


def test_verbose_logs_go_to_stderr():
    import logging

    from roa_cli.cli.options import verbose_option

    @click.command()
    @verbose_option
    def cmd():
        logging.getLogger("roa_cli.test").info("progress note")
        logging.getLogger("roa_cli.test").debug("detail")
        click.echo("{}")

    runner = CliRunner()
    quiet = runner.invoke(cmd, [])
    assert quiet.stdout == "{}\n" and quiet.stderr == ""
    loud = runner.invoke(cmd, ["-v"])
    assert loud.stdout == "{}\n" and "progress note" in loud.stderr and "detail" not in loud.stderr
    louder = runner.invoke(cmd, ["-vv"])
    assert "detail" in louder.stderr
    logger = logging.getLogger("roa_cli")
    assert logger.propagate and not logger.handlers          # restored after each command


def test_shared_options():
    from roa_cli.cli.options import families_option, output_option, study_argument

    @click.command()
    @study_argument
    @output_option(required=False)
    @families_option
    def cmd(study, output, families):
        click.echo(json.dumps([study, output, families]))

    @click.command()
    @output_option
    def needs_output(output):
        click.echo(output)

    runner = CliRunner()
    r = runner.invoke(cmd, ["s.yaml", "--families", "a, b", "--families", "c"])
    assert json.loads(r.stdout) == ["s.yaml", None, ["a", "b", "c"]]
    r = runner.invoke(cmd, ["s.yaml", "-o", "run.h5"])
    assert json.loads(r.stdout) == ["s.yaml", "run.h5", None]
    assert runner.invoke(needs_output, []).exit_code == 2
    assert runner.invoke(needs_output, ["--output", "x.h5"]).stdout == "x.h5\n"
