"""The ``roa`` command group (console script ``roa = roa_cli.cli.main:main``).

One module per command under roa_cli/cli/; registering one is two lines below: the import
and ``main.add_command``.
"""

from __future__ import annotations

import click

from roa_cli import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="roa", message="%(prog)s %(version)s")
def main():
    """Upper bounds on the radius of attraction of an equilibrium of a delay differential
    equation (Scholl, Hagenmeyer, Groell: norm-based domains of attraction).

    Every command takes --json (one JSON object on stdout) and exits 0 on success, 1 on a
    failed run, 2 on bad input, 130 when interrupted.
    """


from roa_cli.cli.validate import validate  # noqa: E402

main.add_command(validate)

from roa_cli.cli.bifurcate import bifurcate  # noqa: E402

main.add_command(bifurcate)

from roa_cli.cli.scan import scan  # noqa: E402

main.add_command(scan)

from roa_cli.cli.report import report  # noqa: E402

main.add_command(report)

from roa_cli.cli.test import test_command  # noqa: E402

main.add_command(test_command)

from roa_cli.cli.secondary import secondary  # noqa: E402

main.add_command(secondary)

from roa_cli.cli.compare import compare  # noqa: E402

main.add_command(compare)

from roa_cli.cli.sweep import sweep  # noqa: E402

main.add_command(sweep)
