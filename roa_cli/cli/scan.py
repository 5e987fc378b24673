"""``roa scan STUDY -o RUN.h5``: the primary sweep (sec:primary) and R_hat (def:hat_R_X)."""

from __future__ import annotations

import logging
import math

import click

from roa_cli.errors import InputError, IntegrationError
from roa_cli.study.limits import MAX_GRID_POINTS, MAX_RAYS

from roa_cli.cli.errors import emit_json, handle_errors, set_kept
from roa_cli.cli.options import (backend_option, cluster_options, count_undecided_option,
                                families_option, json_option, output_option, quiet_option,
                                study_argument, t_end_option, verbose_option)
from roa_cli.cli.progress import RoundProgress

log = logging.getLogger(__name__)


def parse_grid(items) -> dict | None:
    """``("p1=-1.5:1.5:41", ...)`` -> ``{"p1": (-1.5, 1.5, 41)}``; bad text is an input error."""
    if not items:
        return None
    out = {}
    for item in items:
        try:
            name, rng = item.split("=", 1)
            lo, hi, num = rng.split(":")
            lo, hi, num = float(lo), float(hi), int(num)
        except ValueError:
            raise InputError(f"--grid expects PARAM=LO:HI:NUM, got {item!r}",
                             key="--grid") from None
        if not (lo < hi and num >= 2):
            raise InputError(f"--grid {item}: need LO < HI and NUM >= 2", key="--grid")
        if not (math.isfinite(lo) and math.isfinite(hi)) or num > MAX_GRID_POINTS:
            raise InputError(f"--grid {item}: need finite LO and HI and NUM <= "
                             f"{MAX_GRID_POINTS}", key="--grid")
        out[name.strip()] = (lo, hi, num)
    points = math.prod(num for _, _, num in out.values())
    if points > MAX_GRID_POINTS:
        raise InputError(f"the --grid axes give {points} points, above the limit of "
                         f"{MAX_GRID_POINTS} (one simulation each)", key="--grid")
    return out


def _fmt(v) -> str:
    return "null (none found)" if v is None else _num(v)


def _num(v: float) -> str:
    """Four decimals, or six significant digits for large numbers (never 309 digits)."""
    return f"{v:.4f}" if abs(v) < 1e6 else f"{v:.6g}"


#: the share of failed trajectories above which a scan warns that its bounds rest on few
FAILED_WARN = 0.5


def check_failures(res, output: str) -> None:
    """A scan whose every trajectory failed ('failed': the integrator could not proceed, e.g.
    a non-finite rhs) has no result: IntegrationError (exit code 1) saying why; one where
    more than FAILED_WARN of them failed warns on stderr."""
    total = sum(b.simulated for b in res.bounds)
    failed = sum(b.counts.get("failed", 0) for b in res.bounds)
    if total == 0 or failed == 0 or failed <= FAILED_WARN * total:
        return
    why = _a_failure_reason(output, [b.family for b in res.bounds if b.counts.get("failed")])
    text = f"{failed} of the {total} trajectories failed" + (f" ({why})" if why else "")
    if failed == total:
        raise IntegrationError(f"every trajectory failed: {text}; no bound can be given "
                               "(try `roa test` with one initial function to see it)")
    log.warning("%s; the bounds rest on the other %d", text, total - failed)


def _a_failure_reason(output: str, families: list[str]) -> str:
    """The reason stored with the first failed trajectory of the first such family."""
    import h5py

    from roa_cli.store.trajectories import read_index

    try:
        with h5py.File(output, "r") as f:
            idx = read_index(f["scan"][families[0]])
    except (OSError, KeyError, ValueError):
        return ""
    reasons = idx.reason[idx.verdict == "failed"]
    return str(reasons[0]) if reasons.size else ""


@click.command()
@study_argument
@output_option
@families_option
@click.option("--rays", type=click.IntRange(min=1, max=MAX_RAYS), default=None,
              help="Rays of the star scheme (default: the study's scan.rays).")
@click.option("--scheme", type=click.Choice(["star", "grid", "random"]), default=None,
              help="Override the study's scan.scheme.")
@click.option("--grid", "grid", multiple=True, metavar="PARAM=LO:HI:NUM",
              help="Grid scheme: an axis (repeat per parameter); overrides scan.grid.")
@click.option("--refine", is_flag=True,
              help="Star: a finer modulus step below each crossing and finer rays around the "
                   "best ones; reports how much each bound went down.")
@click.option("--lookahead", type=click.IntRange(min=1, max=1000), default=1, show_default=True,
              help="Star: moduli per ray and round (more parallel work, more simulations).")
@count_undecided_option
@click.option("--resume", is_flag=True,
              help="Continue the stopped scan in RUN.h5 (the same command, stopped by Ctrl-C, "
                   "SIGTERM, kill or a full disk): stored verdicts are replayed, only what was "
                   "not decided is simulated.")
@t_end_option
@backend_option
@quiet_option
@json_option
@verbose_option
@handle_errors
@cluster_options
def scan(*, study, output, families, rays, scheme, grid, refine, lookahead, count_undecided,
          resume, t_end, backend, quiet, as_json, executor):
    """Simulate the study's primary families; store every trajectory; print R_hat."""
    from roa_cli.scan.run import run_scan
    from roa_cli.study.load import check_t_end, load_study, require_delays

    st = load_study(study)
    require_delays(st)
    check_t_end(st, t_end)
    axes = parse_grid(grid)
    set_kept(f"{output} keeps every decided trajectory (continue with --resume)")
    overrides = {"t_end": t_end} if t_end else None
    bar = RoundProgress("scan", disable=True if quiet else None)
    try:
        res = run_scan(st, output, families=families, rays=rays, scheme=scheme, refine=refine,
                       lookahead=lookahead, count_undecided=count_undecided,
                       backend=backend, solver_overrides=overrides, progress=bar,
                       grid=axes, resume=resume, executor=executor)
    finally:
        bar.close()
    check_failures(res, output)
    out = res.to_json()
    if as_json:
        emit_json(out)
        return
    if res.unstable:
        click.echo(f"x_e is UNSTABLE: rightmost characteristic root "
                   f"{res.x_e.stability.root_text()}, so R_X = 0 (no bound below is one)")
    click.echo(f"{st.name}: {res.scheme} scan, {res.trajectories} trajectories in "
               f"{res.rounds} rounds, {res.wall:.1f} s -> {output}")
    if res.x_e is not None and not res.x_e.is_zero:
        click.echo(f"x_e: {res.x_e.text()} (families and norms are deviations from it)")
    click.echo(f"{'family':<20} {'R_hat':>10} {'argmin p':>24} {'simulated':>10}  verdicts")
    for b in res.bounds:
        p = "" if b.p is None else "(" + ", ".join(_num(v) for v in b.p) + ")"
        verdicts = ", ".join(f"{v} {n}" for v, n in sorted(b.counts.items()))
        click.echo(f"{b.family:<20} {_fmt(b.R_hat):>10} {p:>24} {b.simulated:>10}  {verdicts}")
    for b in res.bounds:
        if b.caveat():
            click.echo(f"note: {b.caveat()}")
        if b.domain_note():
            click.echo(f"note: {b.domain_note()}")
    best = res.best
    if res.unstable:
        click.echo("R_hat(Phi) = 0  (x_e unstable; the smallest simulated bound was "
                   f"{_fmt(None if best is None else best.R_hat)})")
    else:
        click.echo(f"R_hat(Phi) = {_fmt(None if best is None else best.R_hat)}"
                   + ("" if best is None else f"  (family {best.family})"))

    for name, r in res.refine.items():
        if r["lowered_by"] is not None:
            click.echo(f"refinement lowered {name} by {r['lowered_by']:.4f} "
                       f"({_fmt(r['before'])} -> {_fmt(r['after'])})")
    for name, bs in res.extra.get("basin_stability", {}).items():
        click.echo(f"basin stability {name}: {bs['fraction']:.4f} "
                   f"(95% CI {bs['ci95'][0]:.4f}..{bs['ci95'][1]:.4f}, {bs['samples']} samples)")
