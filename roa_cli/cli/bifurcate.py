"""``roa bifurcate STUDY -o RUN.h5 [--json]``: equilibria, stability and Hopf points along the
study's bifurcation parameter (sec:BifApproach; docs/bifurcation.md)."""

from __future__ import annotations

import math

import click

from roa_cli.bifurcation.analysis import BifurcationResult, analyse, to_json
from roa_cli.cli.errors import emit_json, handle_errors, set_kept
from roa_cli.cli.options import json_option, output_option, study_argument, verbose_option
from roa_cli.store.bifurcation import write_bifurcation
from roa_cli.store.runfile import open_run
from roa_cli.study.load import load_study, require


def _c(z: complex) -> str:
    sign = "+" if z.imag >= 0 else "-"
    return f"{z.real:.6g} {sign} {abs(z.imag):.6g}i"


def render(result: BifurcationResult) -> str:
    """The human-readable report."""
    p = result.parameter
    lo, hi = result.range
    lines = [f"bifurcation parameter {p} on [{lo:g}, {hi:g}], continued from {p} = "
             f"{result.start:g} ({len(result.branch.points)} points)"]
    lines.append("stability of the equilibrium of interest "
                 f"x_e = [{', '.join(f'{v:.6g}' for v in result.x_interest)}]:")
    for iv in result.stability_intervals():
        what = "stable" if iv["unstable"] == 0 else f"unstable ({iv['unstable']} roots Re > 0)"
        lines.append(f"  {p} in [{iv['from']:.10g}, {iv['to']:.10g}]: {what}")
    if result.hopf:
        lines.append("Hopf points:")
        for h in result.hopf:
            lines.append(f"  {p} = {h.value:.12g}  omega = {h.omega:.12g}  "
                         f"(period {2 * math.pi / h.omega:.6g})  {h.direction}")
    else:
        lines.append("Hopf points: none in the range")
    for c in result.real_crossings:
        lines.append(f"real root through 0 at {p} = {c.value:.12g} ({c.direction})")
    lines.append(f"equilibria at {p} = {result.target:g} in the box "
                 f"({len(result.equilibria)} found, norm: {result.norm_space}):")
    for e in result.equilibria:
        tag = " (of interest)" if e.of_interest else ""
        state = "stable" if e.stable else f"unstable ({e.unstable} roots Re > 0)"
        lam = _c(complex(e.rightmost[0])) if e.rightmost.size else "none found"
        lines.append(f"  x = [{', '.join(f'{v:.6g}' for v in e.x)}]{tag}: norm {e.norm:.6g}, "
                     f"{state}, rightmost root {lam}")
    r = result.R_hat_EQ
    lines.append("upper bound from the other equilibria: " +
                 ("none (no other equilibrium in the box)" if r is None else f"R_hat_EQ = {r:.6g}"))
    for note in result.notes:
        lines.append(f"note: {note}")
    return "\n".join(lines)


@click.command()
@study_argument
@output_option
@json_option
@verbose_option
@handle_errors
def bifurcate(study, output, as_json):
    """Equilibria, stability along the parameter and Hopf points of STUDY (its
    'bifurcation:' section); results go to RUN.h5 (group /bifurcation)."""
    st = load_study(study)
    require(st, "bifurcation")
    result = analyse(st)
    with open_run(output, st) as f:
        write_bifurcation(f, result)
    set_kept(f"{output} holds the bifurcation results")
    if as_json:
        emit_json(to_json(result))
    else:
        click.echo(render(result))
        click.echo(f"written to {output} (group /bifurcation)")
