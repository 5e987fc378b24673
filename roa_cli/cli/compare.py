"""``roa compare A.h5 B.h5 [...] [--plots DIR]`` (R4): the bounds of several runs side by side,
and the figures overlaid where the runs share axes (docs/report.md)."""

from __future__ import annotations

import contextlib

import click

from roa_cli.cli.errors import emit_json, handle_errors
from roa_cli.cli.options import json_option, plots_options, verbose_option


@click.command()
@click.argument("runs", nargs=-1, required=True, metavar="A.h5 B.h5 ...",
                type=click.Path(dir_okay=False, path_type=str))
@click.option("--labels", default=None, metavar="A,B,...",
              help="Names of the runs in tables and legends (default: the file names).")
@plots_options("the overlays")
@json_option
@verbose_option
@handle_errors
def compare(runs, labels, plots, fmt, as_json):
    """Bounds of several run files (systems or configurations) side by side."""
    from roa_cli.cli.report import _open
    from roa_cli.errors import InputError
    from roa_cli.report.bounds import collect
    from roa_cli.report.build import RunData
    from roa_cli.report.compare import Run, draw_overlays, labels_for, to_json
    from roa_cli.report.tables import compare_table

    if len(runs) < 2:
        raise InputError("roa compare needs at least two run files", key="RUNS")
    names = labels_for(runs)
    if labels:
        names = [s.strip() for s in labels.split(",")]
        if len(names) != len(runs) or len(set(names)) != len(names):
            raise InputError(f"--labels needs {len(runs)} distinct names, got {labels!r}",
                             key="--labels")
    with contextlib.ExitStack() as stack:
        items = []
        for name, path in zip(names, runs):
            f = stack.enter_context(_open(path))
            items.append(Run(name, path, RunData(f), collect(f)))
        out = to_json(items)
        figs = draw_overlays(items, plots, fmt) if plots else []
    out["figures"] = [o.to_json() for o in figs]
    if as_json:
        emit_json(out)
        return
    for r in items:
        click.echo(f"{r.label}: {r.table.study} ({r.path})")
    click.echo("")
    click.echo(compare_table(names, [r.table for r in items]))
    if out["smallest"] is not None:
        click.echo(f"smallest R_hat: {out['smallest']}")
    if figs:
        click.echo("")
        click.echo(f"figures in {plots}:")
        for o in figs:
            click.echo(f"  {o.label:<28} " + (o.path if o.path else o.note))
