"""The command group: every command registered, each imported only when it runs."""

import subprocess
import sys
from pathlib import Path

import click
from click.testing import CliRunner

from roa_cli.cli.main import COMMANDS, SUMMARIES, main

ROOT = Path(__file__).resolve().parents[2]


def test_every_lazy_command_resolves_to_its_click_command():
    ctx = click.Context(main)
    assert main.list_commands(ctx) == list(COMMANDS)
    for name in COMMANDS:
        command = main.get_command(ctx, name)
        assert isinstance(command, click.Command)
        assert command.name == name


def test_help_lists_every_command():
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0
    for name in COMMANDS:
        assert f"  {name} " in result.output


def test_help_summaries_are_the_commands_own():
    assert list(SUMMARIES) == list(COMMANDS)
    ctx = click.Context(main)
    for name in COMMANDS:
        command = main.get_command(ctx, name)
        for limit in (30, 45, 80, 1000):
            summary = click.Command(name, help=SUMMARIES[name])
            assert (summary.get_short_help_str(limit)
                    == command.get_short_help_str(limit)), (name, limit)


def test_help_imports_no_command_module():
    mods = _imported_after(
        "from roa_cli.cli.main import main\n"
        "try:\n    main(['--help'])\n"
        "except SystemExit as e:\n    assert e.code == 0, e.code")
    assert not any(m.startswith("roa_cli.cli.") and m != "roa_cli.cli.main" for m in mods)


def test_unknown_command_is_a_usage_error():
    result = CliRunner().invoke(main, ["scna"])
    assert result.exit_code == 2
    assert "No such command" in result.output


def _imported_after(code: str) -> set[str]:
    script = code + "\nimport sys; print(' '.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    return set(out.split())


def test_importing_the_group_imports_no_command_module():
    mods = _imported_after("import roa_cli.cli.main")
    assert not any(m.startswith("roa_cli.cli.") and m != "roa_cli.cli.main" for m in mods)
    assert "scipy" not in mods


def test_validate_imports_only_the_equilibrium_part_of_the_bifurcation_code():
    # validate resolves x_e (Newton) and its stability (characteristic roots), nothing of
    # the continuation or the periodic orbits
    mods = _imported_after(
        "from roa_cli.cli.main import main\n"
        "try:\n    main(['validate', 'studies/swing.yaml', '--json'])\n"
        "except SystemExit as e:\n    assert e.code == 0, e.code")
    assert "roa_cli.cli.validate" in mods
    assert "roa_cli.bifurcation.equilibria" in mods
    heavy = ("collocation", "orbits", "continuation", "floquet", "analysis", "branch")
    assert not any(m.startswith(f"roa_cli.bifurcation.{h}") for m in mods for h in heavy)
