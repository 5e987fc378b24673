"""The ``roa`` command group (console script ``roa = roa_cli.cli.main:main``).

One module per command under roa_cli/cli/; registering one is one line of ``COMMANDS`` below.
A command's module is imported only when that command runs (or when ``roa --help`` lists
them): importing all of them pulls in scipy for ``bifurcate`` and costs 1.6-2.4 s of every
``roa scan`` on a 2-core machine.
"""

from __future__ import annotations

import importlib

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
}


class LazyGroup(click.Group):
    """A click group that imports a command's module on first use (click's documented
    lazy-loading pattern): ``roa scan`` never imports the bifurcation code."""

    def __init__(self, *args, lazy: dict[str, str], **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy = dict(lazy)

    def list_commands(self, ctx):
        return list(self.lazy) + sorted(set(self.commands) - set(self.lazy))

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
    failed run, 2 on bad input, 130 when interrupted.
    """
