"""``roa bifurcate STUDY -o RUN.h5 [--json] [--no-orbits]``: equilibria, stability and Hopf
points along the study's bifurcation parameter, and the periodic orbits from the Hopf points
(sec:BifApproach; docs/bifurcation.md)."""

from __future__ import annotations

import math

import click

from roa_cli.bifurcation.analysis import BifurcationResult, analyse, to_json
from roa_cli.bifurcation.equilibria import named_point
from roa_cli.cli.errors import emit_json, handle_errors, set_kept
from roa_cli.cli.options import json_option, output_option, study_argument, verbose_option
from roa_cli.store.bifurcation import write_bifurcation
from roa_cli.store.runfile import open_run
from roa_cli.study.load import load_study, require


def _c(z: complex) -> str:
    sign = "+" if z.imag >= 0 else "-"
    return f"{z.real:.6g} {sign} {abs(z.imag):.6g}i"


#: other equilibria listed in the text report (all of them are in --json and RUN.h5)
LISTED = 10
#: "double", "triple" Hopf points
_TIMES = {2: "double", 3: "triple"}


def _multiplicity(m: int) -> str:
    return "" if m <= 1 else f"  [{_TIMES.get(m, f'{m}-fold')}: {m} pairs of roots]"


def _equilibrium_line(result: BifurcationResult, e) -> str:
    if e.stable is None:
        state = "roots not computed"
    else:
        state = "stable" if e.stable else f"unstable ({e.unstable} roots Re > 0)"
        lam = _c(complex(e.rightmost[0])) if e.rightmost.size else "none found"
        state += f", rightmost root {lam}"
    return (f"  {named_point(result.states, e.x)}: distance {e.distance:.6g}, norm {e.norm:.6g}, "
            f"{state}")


def render(result: BifurcationResult) -> str:
    """The human-readable report."""
    p = result.parameter
    lo, hi = result.range
    states = result.states
    lines = [f"bifurcation parameter {p} on [{lo:g}, {hi:g}], continued from {p} = "
             f"{result.start:g} ({len(result.branch.points)} points)"]
    lines.append("stability of the equilibrium of interest "
                 f"({named_point(states, result.x_interest)}):")
    for iv in result.stability_intervals():
        what = "stable" if iv["unstable"] == 0 else f"unstable ({iv['unstable']} roots Re > 0)"
        lines.append(f"  {p} in [{iv['from']:.10g}, {iv['to']:.10g}]: {what}")
    if result.hopf:
        lines.append("Hopf points:")
        for h in result.hopf:
            lines.append(f"  {p} = {h.value:.12g}  omega = {h.omega:.12g}  "
                         f"(period {2 * math.pi / h.omega:.6g})  {h.direction}"
                         f"{_multiplicity(h.multiplicity)}")
    else:
        lines.append("Hopf points: none in the range")
    for c in result.real_crossings:
        lines.append(f"real root through 0 at {p} = {c.value:.12g} ({c.direction})"
                     f"{_multiplicity(c.multiplicity)}")
    others = [e for e in result.equilibria if not e.of_interest]
    summ = result.search_summary()
    lines.append(f"equilibria at {p} = {result.target:g} in the box: {summ['found']} found "
                 f"({summ['others']} other than the one of interest) from {summ['starts']} "
                 f"Newton starts; distance from the equilibrium of interest in the study's norm "
                 f"({result.norm_space}):")
    for e in others[:LISTED]:
        lines.append(_equilibrium_line(result, e))
    if len(others) > LISTED:
        lines.append(f"  ... {len(others) - LISTED} more, the farthest at distance "
                     f"{others[-1].distance:.6g} (all in --json and the run file)")
    r = result.R_hat_EQ
    if r is None:
        lines.append("upper bound from the other equilibria: none (no other equilibrium in "
                     "the box)")
    else:
        near = result.nearest()
        ns = summ["nearest_starts"]
        how = ", ".join(f"{v} {k}" for k, v in ns.items() if v) or "none"
        lines.append(f"upper bound from the other equilibria: R_hat_EQ = {r:.6g} "
                     f"({len(near)} equilibri{'um' if len(near) == 1 else 'a'} at that "
                     f"distance, reached by starts: {how})")
    u = summ["unseen_share"]
    if u == 0.0:
        lines.append("search coverage: every equilibrium the box starts reached was reached "
                     "by at least two of them (Good-Turing estimate of the unseen share: 0)")
    elif u is not None:
        lines.append(f"search coverage: about {100 * u:.2g}% of further box starts would find "
                     f"an equilibrium not listed (Good-Turing estimate)")
    if result.orbits is not None:
        lines += render_orbits(result)
    for note in result.notes:
        lines.append(f"note: {note}")
    return "\n".join(lines)


def _emergence_text(em: dict) -> str:
    if em.get("hopf_multiplicity", 1) > 1:
        return ("emergence check: not applicable at a multiple Hopf point "
                "(the other pair also gives multipliers at 1)")
    if em.get("consistent") is None:
        return "emergence check: not decided (no orbit or no stability information)"
    if em["consistent"]:
        return "emergence check: passed"
    return (f"emergence check: FAILED (the first orbit has {em['orbit_unstable']} unstable "
            f"multipliers, {em['expected']} expected for a {em['criticality']} branch)")


#: more special points than this at one parameter value (6 digits) print as one summary line
SPECIALS_CLUSTER = 3


def _specials_text(specials, p: str) -> list[str]:
    """One line per special point of a branch; a cluster of more than SPECIALS_CLUSTER at the
    same parameter value (to 6 digits: a branch whose period grows while the parameter stands
    still, as near a homoclinic orbit) as one line with the counts per kind and the periods."""
    groups: dict[str, list] = {}
    for sp in specials:
        groups.setdefault(f"{sp.parameter:.6g}", []).append(sp)
    lines = []
    for value, group in groups.items():
        if len(group) <= SPECIALS_CLUSTER:
            lines += [f"    {sp.kind.replace('_', ' ')} near {p} = {value} (T = {sp.period:.6g})"
                      for sp in group]
            continue
        kinds: dict[str, int] = {}
        for sp in group:
            kinds[sp.kind.replace("_", " ")] = kinds.get(sp.kind.replace("_", " "), 0) + 1
        periods = [sp.period for sp in group]
        counts = ", ".join(f"{k} {c}" for k, c in kinds.items())
        lines.append(f"    {len(group)} multiplier crossings near {p} = {value} ({counts}) at "
                     f"periods T = {min(periods):.6g} to {max(periods):.6g}: the parameter "
                     f"stands still while the period changes, so they are not resolved one "
                     f"by one (all listed in --json)")
    return lines


def render_orbits(result: BifurcationResult) -> list[str]:
    """The periodic-orbit part of the report (part 2)."""
    orb = result.orbits
    p = result.parameter
    lines = ["periodic orbits (a branch from every Hopf point):"]
    emergence = list(orb.emergence) + [{}] * (len(orb.branches) - len(orb.emergence))
    for br, em in zip(orb.branches, emergence):
        lines.append(f"  branch {br.index} from {p} = {br.hopf_value:.8g} ({br.hopf_direction}): "
                     f"{br.criticality}, {len(br.points) - 1} orbits; {br.end}")
        if em:
            lines.append(f"    {_emergence_text(em)}")
        lines += _specials_text(br.specials, p)
        for f in br.failures:
            lines.append(f"    failure: {f.describe(p)}")
    if orb.at_target:
        lines.append(f"orbits at {p} = {orb.target:g} (norm: {orb.norm_space}):")
        for o in orb.at_target:
            stab = "stable" if o.unstable == 0 else f"unstable ({o.unstable} multiplier(s) " \
                                                     f"outside the unit circle)"
            sim = "" if o.simulation is None else f"; simulation: {o.simulation.verdict}"
            src = "" if o.shift == 0 else f" (image of {p} - {o.shift} T)"
            lines.append(f"  branch {o.branch}{src}: T = {o.period:.8g}, min norm "
                         f"{o.min_norm:.6g}, {stab}{sim}")
    else:
        lines.append(f"orbits at {p} = {orb.target:g}: none found")
    r = orb.R_hat_LC
    lines.append("upper bound from the periodic orbits: " +
                 ("none" if r is None else f"R_hat_LC = {r:.6g}"))
    tm = orb.timing()
    if tm["newton_steps"]:
        lines.append(f"  ({tm['continuation_steps']} continuation steps, "
                     f"{1e3 * tm['seconds_per_newton_step']:.2g} ms per Newton step, "
                     f"{1e3 * tm['seconds_per_continuation_step']:.3g} ms per continuation "
                     f"step, {orb.seconds:.1f} s in all)")
    branch_failures = {f.describe(p) + f" (branch {br.index})"
                       for br in orb.branches for f in br.failures}
    for fail in orb.failures:
        if fail not in branch_failures:
            lines.append(f"  failure: {fail}")
    return lines


@click.command()
@study_argument
@output_option
@json_option
@click.option("--orbits/--no-orbits", default=True, show_default=True,
              help="Compute the periodic orbits from the Hopf points (part 2).")
@click.option("--resume", is_flag=True,
              help="Continue the stopped bifurcate run in RUN.h5 (same study and options): "
                   "its finished branches of periodic orbits are kept.")
@verbose_option
@handle_errors
def bifurcate(study, output, as_json, orbits, resume):
    """Equilibria, stability along the parameter, Hopf points and the periodic orbits that
    start at them of STUDY (its 'bifurcation:' section); results go to RUN.h5 (group
    /bifurcation)."""
    import json
    import os

    from roa_cli.store.bifurcation import PROGRESS, Progress
    from roa_cli.store.runfile import check_resumable

    st = load_study(study)
    require(st, "bifurcation")
    if resume and os.path.exists(output) and os.path.getsize(output) > 0:
        check_resumable(output, st, PROGRESS)
    record = json.dumps({"orbits": bool(orbits)}, sort_keys=True)
    with open_run(output, st, replaces=() if resume else ("bifurcation", PROGRESS)) as f:
        progress = Progress(f, record, resume, output)
        set_kept(f"{output} keeps every finished branch of periodic orbits (continue with "
                 f"--resume)")
        result = analyse(st, orbits=orbits, checkpoint=progress)
        write_bifurcation(f, result)
        progress.finish()
    set_kept(f"{output} holds the bifurcation results")
    if progress.kept:
        result.notes.append(f"{progress.kept} branch(es) of periodic orbits kept from the "
                            f"stopped run (--resume)")
    if as_json:
        emit_json(to_json(result))
    else:
        click.echo(render(result))
        click.echo(f"written to {output} (group /bifurcation)")
