"""``roa secondary RUN.h5``: secondary initial functions (Sec:SecondaryInitialFunctions)."""

from __future__ import annotations

import click

from roa_cli.cli.errors import emit_json, handle_errors, set_kept
from roa_cli.cli.options import (backend_option, cluster_options, count_undecided_option, families_option,
                                json_option, quiet_option, run_argument, t_end_option,
                                verbose_option)
from roa_cli.cli.progress import RoundProgress


def _fmt(v) -> str:
    return "null (none found)" if v is None else f"{v:.4f}"


@click.command()
@run_argument
@click.option("--verify/--no-verify", default=True, show_default=True,
              help="Re-simulate each candidate secondary function; only those that are again "
                   "non-convergent count.")
@click.option("--refine", is_flag=True,
              help="Also bisect s * phi_sec in s and each family's best ray finely (edge "
                   "tracking); reports R_hat_T_ref.")
@families_option
@click.option("--candidates", type=click.IntRange(min=1), default=4, show_default=True,
              help="Smallest minimising states per family (and per refinement set) to rebuild "
                   "and verify.")
@count_undecided_option
@click.option("--tighten", type=click.FloatRange(min=1), default=10.0, show_default=True,
              help="Verification also re-simulates at rtol and atol divided by this (1: off).")
@click.option("--scale-tolerance", type=click.FloatRange(min=0, min_open=True), default=1e-6,
              show_default=True, help="Relative width at which the scale bisection stops.")
@click.option("--ray-tolerance", type=click.FloatRange(min=0, min_open=True), default=1e-10,
              show_default=True, help="Relative width at which the ray bisection stops.")
@click.option("--per-round", type=click.IntRange(min=1), default=4, show_default=True,
              help="Points per bisection round (simulated as one batch).")
@t_end_option
@click.option("--resume", is_flag=True,
              help="Continue the stopped secondary run in RUN.h5 (same options): its stored "
                   "simulations are kept, the rest is run; ends as a run never stopped.")
@backend_option
@quiet_option
@json_option
@verbose_option
@handle_errors
@cluster_options
def secondary(*, run, verify, refine, families, candidates, count_undecided, tighten,
               scale_tolerance, ray_tolerance, per_round, t_end, resume, backend, quiet,
               as_json, executor):
    """Secondary initial functions from the trajectories stored in RUN.h5; print R_hat_T.

    For every non-convergent stored trajectory the state x_t of smallest norm is found; the
    smallest per family are rebuilt as tabulated initial functions, re-simulated (--verify)
    and written to /secondary of RUN.h5.
    """
    from roa_cli.secondary import run_secondary
    from roa_cli.study.load import check_t_end

    check_t_end(None, t_end)

    set_kept(f"{run} keeps /scan and every finished simulation of /secondary (continue "
             f"with --resume)")
    bar = RoundProgress("secondary", disable=True if quiet else None)
    try:
        res = run_secondary(run, verify=verify, refine=refine, count_undecided=count_undecided,
                            candidates=candidates, families=families,
                            scale_tolerance=scale_tolerance, ray_tolerance=ray_tolerance,
                            per_round=per_round, tighten=tighten, backend=backend,
                            solver_overrides={"t_end": t_end} if t_end else None,
                            progress=bar, executor=executor, resume=resume)
    finally:
        bar.close()
    out = res.to_json()
    if as_json:
        emit_json(out)
        return
    click.echo(f"secondary initial functions of {run}: {res.simulated} new simulations"
               + (f" ({res.replayed} kept from the stopped run)" if res.replayed else "")
               + f", {res.wall:.1f} s")
    click.echo(f"{'family':<16} {'R_hat':>8} {'R_hat_T':>8} {'t_min':>9} {'verified':>9} "
               f"{'non-conv.':>9}")
    for f in res.families:
        b = f.best
        ver = "-" if b is None else ("yes" if b.verified else ("no" if verify else "not run"))
        click.echo(f"{f.name:<16} {_fmt(f.R_hat_primary):>8} {_fmt(f.R_hat_T):>8} "
                   f"{'' if b is None else f'{b.t_min:.2f}':>9} {ver:>9} {f.nonconvergent:>9}")
        for c in f.rejected:
            click.echo(f"  unverified: {c.norm:.4f} at t = {c.t_min:.2f} (row {c.row}): "
                       f"re-simulation {c.outcome.verdict}"
                       + ("" if c.outcome_tight is None else
                          f", tightened {c.outcome_tight.verdict}"))
    j = out
    click.echo(f"R_hat_T(Phi) = {_fmt(j['R_hat_T'])}"
               + ("" if j["R_hat_T"] is None else
                  f"  (family {j['R_hat_T_family']}, "
                  f"{'verified' if j['verified'] else 'not verified'})"))
    if refine:
        for f in res.families:
            r = f.refine
            if r is None:
                continue
            for note in r.notes:
                click.echo(f"refine {f.name}: {note}")
            if r.scale is not None:
                click.echo(f"refine {f.name}: scale s in [{r.scale.lo:.6g}, {r.scale.hi:.6g}]"
                           f" -> ||s phi_sec|| = {r.scale.hi * r.base_norm:.5f}")
            if r.ray is not None:
                click.echo(f"refine {f.name}: ray modulus in [{r.ray.lo:.12g}, "
                           f"{r.ray.hi:.12g}] ({r.ray.rounds} rounds)")
            if r.best is not None:
                click.echo(f"refine {f.name}: best {r.best.norm:.5f} at t = {r.best.t_min:.2f}"
                           f" ({r.best.source}, {'verified' if r.best.verified else 'unverified'})")
        click.echo(f"R_hat_T_ref(Phi) = {_fmt(j.get('R_hat_T_ref'))}"
                   + ("" if j.get("R_hat_T_ref") is None else
                      f"  (family {j['R_hat_T_ref_family']})"))
