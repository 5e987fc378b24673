"""``roa report RUN.h5 [--plots DIR] [--format png|pdf|svg] [--json]``: every bound of a run
file side by side, the combined R_hat, and the paper's figures (docs/report.md)."""

from __future__ import annotations

import time

import click

from roa_cli.cli.errors import emit_json, handle_errors
from roa_cli.cli.options import json_option, plots_options, run_argument, verbose_option


def _open(run):
    """A run file for reading; a missing or foreign file is bad input (exit code 2)."""
    import os

    import h5py

    from roa_cli.errors import InputError
    from roa_cli.store.runfile import read_run

    if not os.path.exists(run):
        raise InputError("no such run file", file=run)
    if os.path.isdir(run) or not h5py.is_hdf5(run):
        raise InputError("not an HDF5 run file (write one with roa scan STUDY -o RUN.h5)",
                         file=run)
    return read_run(run)


def report_data(f, plots=None, fmt="png", only=None) -> tuple[dict, object, list, object]:
    """(JSON, bound table, figure outcomes, sweep) of an open run file."""
    from roa_cli.report.bounds import collect
    from roa_cli.report.build import draw_all
    from roa_cli.sweep import read_sweep

    table = collect(f)
    figs = draw_all(f, plots, fmt, only=only) if plots else []
    sw = read_sweep(f)
    out = table.to_json()
    out["figures"] = [o.to_json() for o in figs]
    out["sweep"] = None if sw is None else sw.to_json()
    return out, table, figs, sw


@click.command()
@run_argument
@plots_options("the paper's figures from what RUN.h5 holds")
@click.option("--figure", "only", multiple=True,
              type=click.Choice(["scalarExample", "ROA_pixel", "p1_p2_plane", "Secondary",
                                 "limit_cycles", "limit_cycles_norms"]),
              help="Only this figure (repeatable; default: all).")
@click.option("--require", "required", type=click.FloatRange(min=0), default=None,
              metavar="R",
              help="Gate: exit 0 if every initial function of norm <= R is proved attracted "
                   "(R <= R_check), 1 if refuted (R >= R_hat), 3 if undecided.")
@json_option
@verbose_option
@handle_errors
def report(run, plots, fmt, only, required, as_json):
    """Every bound in RUN.h5 with its source and status, the combined R_hat (the smallest
    verified bound) and, with --plots, the paper's figures."""
    t0 = time.perf_counter()
    with _open(run) as f:
        out, table, figs, sw = report_data(f, plots, fmt, only or None)
    out["seconds"] = round(time.perf_counter() - t0, 3)
    verdict = None
    if required is not None:
        from roa_cli.report.gate import decide

        verdict = decide(table, required)
        out["require"] = verdict.to_json()
    if as_json:
        emit_json(out)
    else:
        _print(run, table, sw, figs, plots, verdict)
    if verdict is not None and verdict.exit_code:
        raise click.exceptions.Exit(verdict.exit_code)


def _print(run, table, sw, figs, plots, verdict):
    from roa_cli.report.tables import bound_table, sweep_table

    click.echo(bound_table(table, f"{table.study} ({run}), norm: {table.space}"))
    if sw is not None:
        click.echo("")
        click.echo(f"sweep over {sw.parameter} ({len(sw.points)} values):")
        click.echo(sweep_table(sw))
    if figs:
        click.echo("")
        click.echo(f"figures in {plots}:")
        for o in figs:
            click.echo(f"  {o.label:<24} " + (o.path if o.path else o.note)
                       + (f"  ({o.note})" if o.path else ""))
    if verdict is not None:
        click.echo("")
        click.echo(f"require R_X >= {verdict.required:g}: {verdict.status} (exit "
                   f"{verdict.exit_code}): {verdict.reason}")
