"""``roa test STUDY --phi x1=EXPR --phi x2=EXPR [--run RUN.h5] [--plot FILE]`` (R1): one
initial function simulated to its verdict, its norm ||phi||_X, the decision time, and whether
the norm is below the best known bound of a run file (docs/report.md).

The click command is ``test_command`` (registered as ``test``) so that pytest does not collect
it as a test.
"""

from __future__ import annotations

import os

import click

from roa_cli.cli.errors import emit_json, handle_errors
from roa_cli.cli.options import (backend_option, json_option, study_argument, t_end_option,
                                verbose_option)

_PLOT_FORMATS = (".png", ".pdf", ".svg")


@click.command("test")
@study_argument
@click.option("--phi", "phi", multiple=True, metavar="STATE=EXPR", required=True,
              help="The initial function of one state on [-tau_max, 0], an expression of theta "
                   "and the study's parameters and constants (repeat per state). As in the "
                   "study's families it is the deviation x - x_e from the equilibrium: "
                   "x=0 is x_e itself; missing states are at x_e. With --absolute it is the "
                   "state x itself.")
@click.option("--absolute", is_flag=True,
              help="--phi gives the state x(theta) itself, not its deviation from x_e.")
@click.option("--run", "run", metavar="RUN.h5", type=click.Path(dir_okay=False, path_type=str),
              default=None, help="Compare ||phi||_X with the best bound of this run file (the "
                                 "same study).")
@click.option("--plot", "plot", metavar="FILE", type=click.Path(dir_okay=False, path_type=str),
              default=None, help="Draw x(t; phi) and t -> ||x_t||_X (.png, .pdf or .svg).")
@t_end_option
@backend_option
@json_option
@verbose_option
@handle_errors
def test_command(study, phi, run, plot, t_end, backend, absolute, as_json):
    """Simulate one initial function of STUDY: converged or not, ||phi||_X, when it was
    decided. Exit code 0 for every verdict except 'failed' (1)."""
    from roa_cli.errors import InputError
    from roa_cli.probe import best_bound, parse_phi, probe
    from roa_cli.report.figures import plot_probe
    from roa_cli.study.load import check_t_end, load_study, require_delays

    st = load_study(study)
    require_delays(st)
    check_t_end(st, t_end)
    spec = parse_phi(st, phi, absolute=absolute)
    if plot is not None and os.path.splitext(plot)[1].lower() not in _PLOT_FORMATS:
        raise InputError(f"--plot FILE must end in {', '.join(_PLOT_FORMATS)}", key="--plot")
    best = best_bound(run, st) if run else None
    overrides = {"t_end": t_end} if t_end else None
    res = probe(st, spec, solver_overrides=overrides, backend=backend, best=best,
                absolute=absolute)
    if plot is not None:
        solver = st.solver
        plot_probe(res, plot, states=st.system.states, space=st.norm.space,
                   converged_below=solver.converged_below, escaped_above=solver.escaped_above)
    out = res.to_json()
    out["plot"] = plot
    if as_json:
        emit_json(out)
    else:
        phi_txt = ", ".join(f"{k} = {v}" for k, v in res.phi.items())
        stab = res.x_e.stability
        if stab is not None and not stab.stable:
            click.echo(f"x_e is UNSTABLE: rightmost characteristic root {stab.root_text()}, "
                       "so R_X = 0 whatever this trajectory does")
        what = "the state itself" if absolute else "the deviation x - x_e"
        click.echo(f"phi: {phi_txt}  (theta in [{res.theta[0]:g}, 0]; {what}, "
                   f"x_e: {res.x_e.text()})")
        click.echo(f"||phi||_X = {res.norm:.6g} ({st.norm.space})")
        click.echo(f"verdict: {res.verdict} at t = {res.t_decided:.6g} ({res.reason})")
        if res.outside_domain:
            click.echo("phi lies outside system.domain: it is not an initial condition of the "
                       "model and bounds nothing (the scan does not simulate such functions)")
        if best is not None:
            if best["R_hat"] is None:
                why = f": {best['note']}" if best.get("note") else ""
                click.echo(f"best known bound: none in {run}{why}")
            else:
                rel = "below" if res.below_best else "not below"
                click.echo(f"||phi||_X is {rel} the best known bound R_hat = {best['R_hat']:.6g}"
                           f" ({best['source']}, {best['name']})")
                if res.new_bound:
                    click.echo("this function is not convergent: a new, smaller upper bound "
                               f"R_hat <= {res.norm:.6g}")
        if plot:
            click.echo(f"plot: {plot}")
    if res.verdict == "failed":
        raise click.exceptions.Exit(1)
