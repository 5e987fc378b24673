"""``roa sweep STUDY -o SWEEP.h5`` (R5): bounds over the study's sweep parameter: the scan of
the chosen families and the secondary extraction at every value, unstable values reported as
such, merged with R_hat^LC along the periodic-orbit branches of ``roa bifurcate`` when present
(docs/report.md)."""

from __future__ import annotations

import contextlib
import math
import time

import click

from roa_cli.cli.errors import emit_json, handle_errors, set_kept
from roa_cli.cli.options import (backend_option, cluster_options, families_option, json_option, output_option,
                                plots_options, quiet_option, study_argument, t_end_option,
                                verbose_option)
from roa_cli.study.limits import MAX_RAYS, MAX_SWEEP_VALUES


def _values(ctx, param, value):
    """``--values 1,2,3`` or ``--values FROM:TO:NUM``."""
    if value is None:
        return None
    try:
        if ":" in value:
            a, b, n = value.split(":")
            n = int(n)
            if n < 1:
                raise ValueError
            if n > MAX_SWEEP_VALUES:
                raise click.BadParameter(f"NUM = {n} is above the limit of {MAX_SWEEP_VALUES} "
                                         "values (each is a whole scan)", ctx=ctx, param=param)
            a, b = float(a), float(b)
            if not (math.isfinite(a) and math.isfinite(b)):
                raise click.BadParameter(f"FROM and TO must be finite numbers, got {value!r}",
                                         ctx=ctx, param=param)
            if n == 1:
                return (a,)
            return tuple(a + (b - a) * k / (n - 1) for k in range(n - 1)) + (b,)
        vals = tuple(float(v) for v in value.split(",") if v.strip())
        if not vals or len(vals) > MAX_SWEEP_VALUES:
            raise ValueError
        if not all(math.isfinite(v) for v in vals):
            raise click.BadParameter(f"values must be finite numbers, got {value!r}", ctx=ctx,
                                     param=param)
        return vals
    except ValueError:
        raise click.BadParameter(f"expected V1,V2,... or FROM:TO:NUM, got {value!r}",
                                 ctx=ctx, param=param) from None


@click.command()
@study_argument
@output_option
@families_option
@click.option("--values", callback=_values, default=None, metavar="V1,V2,..|FROM:TO:NUM",
              help="Override sweep.values.")
@click.option("--rays", type=click.IntRange(min=1, max=MAX_RAYS), default=None,
              help="Rays of the star scheme at each value (default: scan.rays).")
@click.option("--half-rays", is_flag=True,
              help="Only directions with angle in [0, pi): p > 0 for a one-parameter family "
                   "(the paper's Phi^0 = {[0, -p], p > 0}).")
@click.option("--secondary/--no-secondary", "secondary", default=None,
              help="Secondary extraction with verification at each value (default: on).")
@click.option("--refine", is_flag=True, help="The scan's refinement pass at each value.")
@click.option("--lower", is_flag=True,
              help="Also the lower bound R_check of roa lower at each stable value "
                   "(docs/lower.md), drawn under the upper bounds.")
@t_end_option
@backend_option
@click.option("--keep-runs", metavar="DIR", type=click.Path(file_okay=False, path_type=str),
              default=None, help="Keep the run file of each value in DIR (default: deleted "
                                 "once its bounds are read).")
@click.option("--run", "run", metavar="RUN.h5", type=click.Path(dir_okay=False, path_type=str),
              default=None, help="Take the periodic-orbit branches (R_hat^LC) and the target "
                                 "results from this run file (default: SWEEP.h5 itself).")
@click.option("--resume", is_flag=True,
              help="Continue the stopped sweep in SWEEP.h5 (same study and options): its "
                   "finished values are kept, the others computed.")
@plots_options("fig:limit_cycles_norms")
@quiet_option
@json_option
@verbose_option
@handle_errors
@cluster_options
def sweep(*, study, output, families, values, rays, half_rays, secondary, refine, t_end,
          backend, keep_runs, run, resume, plots, fmt, quiet, as_json, lower, executor):
    """Bounds on the radius of attraction at every value of the study's sweep parameter."""
    from roa_cli.cli.progress import RoundProgress
    from roa_cli.cli.report import _open
    from roa_cli.report.build import RunData, lc_bound_at, norms_data
    from roa_cli.report.figures import NAMES
    from roa_cli.report.read import read_orbits
    from roa_cli.report.tables import fmt as ffmt, sweep_table
    from roa_cli.store.runfile import read_run
    from roa_cli.study.load import check_t_end, load_study, require
    from roa_cli.sweep import run_sweep

    st = load_study(study)
    require(st, "sweep", "families", "scan")
    check_t_end(st, t_end)
    set_kept(f"{output} keeps every finished value (continue with --resume)")
    overrides = {"t_end": t_end} if t_end else None

    def progress(label):
        return RoundProgress(label, disable=True if quiet else None)

    def on_value(pt, i, count):
        if quiet or as_json:
            return
        what = pt.status
        if pt.status == "bounded":
            what += f", R_hat = {ffmt(pt.R_hat)}, R_hat_T = {ffmt(pt.R_hat_T)}"
        click.echo(f"[{i + 1}/{count}] {res_param} = {pt.value:g}: {what} "
                   f"({pt.seconds:.1f} s)", err=True)

    res_param = st.sweep.parameter
    t0 = time.perf_counter()
    res = run_sweep(st, output, families=families, values=values, rays=rays,
                    half_rays=half_rays, solver_overrides=overrides, secondary=secondary,
                    keep_runs=keep_runs, backend=backend, refine=refine, on_value=on_value,
                    progress_factory=None if quiet else progress, lower=lower,
                    executor=executor, resume=resume)
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(read_run(output))
        src = stack.enter_context(_open(run)) if run else f
        rd = RunData(src)
        orb = read_orbits(src)
        lc = None
        if orb is not None and orb.branches and orb.parameter == res.parameter:
            lc = {pt.value: lc_bound_at(orb, pt.value) for pt in res.points}
        figure = None
        if plots:
            import os

            os.makedirs(plots, exist_ok=True)
            figure = os.path.join(plots, f"{NAMES['limit_cycles_norms']}.{fmt}")
            norms_data(rd, sweep=res, orbits=orb).draw(figure, rd.space)
    out = res.to_json()
    out["R_hat_LC"] = None if lc is None else [{"value": v, "R_hat_LC": b}
                                              for v, b in lc.items()]
    out["figure"] = figure
    out["wall_seconds"] = round(time.perf_counter() - t0, 3)
    if as_json:
        emit_json(out)
        return
    click.echo(f"{st.name}: sweep of {res.parameter} over {len(res.points)} values, families "
               f"{', '.join(res.families)}, secondary {'on' if res.secondary else 'off'}, "
               f"{res.seconds:.1f} s -> {output}")
    click.echo(sweep_table(res, lc))
    if figure:
        click.echo(f"fig:limit_cycles_norms: {figure}")
