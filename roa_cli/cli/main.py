"""The ``roa`` command group (console script ``roa = roa_cli.cli.main:main``).

One module per command under roa_cli/cli/; registering one is one line of ``COMMANDS`` below.
A command's module is imported only when that command runs (``roa --help`` lists them from
``SUMMARIES``): importing all of them would pull scipy (for ``bifurcate``) into every command.
"""

from __future__ import annotations

import importlib
import sys

import click

from roa_cli import __version__

#: command name -> "module:attribute" of its click command, in the order ``--help`` lists them
COMMANDS = {
    "validate": "roa_cli.cli.validate:validate",
    "bifurcate": "roa_cli.cli.bifurcate:bifurcate",
    "scan": "roa_cli.cli.scan:scan",
    "report": "roa_cli.cli.report:report",
    "test": "roa_cli.cli.test:test_command",
    "secondary": "roa_cli.cli.secondary:secondary",
    "compare": "roa_cli.cli.compare:compare",
    "sweep": "roa_cli.cli.sweep:sweep",
    "lower": "roa_cli.cli.lower:lower",
    "check": "roa_cli.cli.check:check",
}

#: the first sentence of each command's help, which ``roa --help`` lists without importing
#: the command; tests/cli/test_main.py checks that each is the command's own
SUMMARIES = {
    "validate": "Parse and check STUDY; print what was understood.",
    "bifurcate": "Equilibria, stability along the parameter, Hopf points and the periodic "
                 "orbits that start at them of STUDY (its 'bifurcation:' section); results "
                 "go to RUN.h5 (group /bifurcation).",
    "scan": "Simulate the study's primary families; store every trajectory; print R_hat.",
    "report": "Every bound in RUN.h5 with its source and status, the combined R_hat (the "
              "smallest verified bound) and, with --plots, the paper's figures.",
    "test": "Simulate one initial function of STUDY: converged or not, ||phi||_X, when it "
            "was decided.",
    "secondary": "Secondary initial functions from the trajectories stored in RUN.h5; print "
                 "R_hat_T.",
    "compare": "Bounds of several run files (systems or configurations) side by side.",
    "sweep": "Bounds on the radius of attraction at every value of the study's sweep "
             "parameter.",
    "lower": "A lower bound R_check <= R_X from a Lyapunov-Krasovskii functional of "
             "complete type; results go to RUN.h5 (group /lower).",
    "check": "Verify RUN.h5 (tables, pieces, blocks, every sample decodes) and say what it "
             "holds.",
}


class LazyGroup(click.Group):
    """A click group that imports a command's module on first use (click's documented
    lazy-loading pattern): ``roa scan`` never imports the bifurcation code."""

    def __init__(self, *args, lazy: dict[str, str], **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy = dict(lazy)

    def list_commands(self, ctx):
        return list(self.lazy) + sorted(set(self.commands) - set(self.lazy))

    def format_commands(self, ctx, formatter):
        """The command list of ``--help`` from :data:`SUMMARIES`, shortened as click shortens
        a command's help, without importing any command (commands not in SUMMARIES, added
        with add_command, are asked for their own)."""
        names = self.list_commands(ctx)
        if not names:
            return
        limit = formatter.width - 6 - max(len(name) for name in names)
        rows = []
        for name in names:
            if name in SUMMARIES and name not in self.commands:
                summary = click.Command(name, help=SUMMARIES[name])   # click's shortening
                rows.append((name, summary.get_short_help_str(limit)))
                continue
            command = self.get_command(ctx, name)
            if command is not None and not command.hidden:
                rows.append((name, command.get_short_help_str(limit)))
        with formatter.section("Commands"):
            formatter.write_dl(rows)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True,
             **extra):
        """click's main, except that a bad command-line value is one line on stderr
        (``Error: Invalid value for '--rays': ...``, exit code 2) like every other bad
        input, not click's usage block."""
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            code = super().main(args, prog_name, complete_var, False, **extra)
        except click.exceptions.UsageError as exc:
            command = exc.ctx.command_path if exc.ctx is not None else "roa"
            click.echo(f"Error: {' '.join(exc.format_message().split())} (see "
                       f"'{command} --help')", err=True)
            sys.exit(exc.exit_code)
        except click.exceptions.ClickException as exc:
            exc.show()
            sys.exit(exc.exit_code)
        except click.exceptions.Abort:
            click.echo("Aborted!", err=True)
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)

    def get_command(self, ctx, name):
        if name in self.lazy and name not in self.commands:
            module, attr = self.lazy[name].split(":")
            command = getattr(importlib.import_module(module), attr)
            if not isinstance(command, click.Command):
                raise TypeError(f"{self.lazy[name]} is not a click command")
            self.add_command(command, name)
        return super().get_command(ctx, name)


@click.group(cls=LazyGroup, lazy=COMMANDS,
             context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="roa", message="%(prog)s %(version)s")
def main():
    """Upper bounds on the radius of attraction of an equilibrium of a delay differential
    equation (Scholl, Hagenmeyer, Groell: norm-based domains of attraction).

    Every command takes --json (one JSON object on stdout) and exits 0 on success, 1 on a
    failed run, 2 on bad input, 130 when interrupted (SIGINT), 143 when stopped by SIGTERM.
    """
