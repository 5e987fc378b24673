"""Plain-text tables of the report, the sweep and the comparison (only cli/ prints them)."""

from __future__ import annotations

import math
from typing import Optional, Sequence


def fmt(v: Optional[float], digits: int = 4) -> str:
    """A bound for a table: 'none' for the paper's inf of the empty set."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "none"
    return f"{v:.{digits}f}"


def _p(p) -> str:
    return "" if not p else "p = (" + ", ".join("0" if abs(v) < 1e-12 else f"{v:.4g}"
                                                for v in p) + ")"


def _attained(b) -> str:
    a = b.attained_by or {}
    parts = []
    if a.get("p"):
        parts.append(_p(a["p"]))
    if a.get("t_min") is not None:
        parts.append(f"t_min = {a['t_min']:.4g}")
    if a.get("period") is not None:
        parts.append(f"T = {a['period']:.4g}")
    if a.get("x") is not None:
        parts.append("x = [" + ", ".join(f"{v:.4g}" for v in a["x"]) + "]")
    return ", ".join(parts)


def bound_table(table, title: str = "") -> str:
    """The report table: one row per bound with source, status and what attains it, then the
    combined R_hat."""
    lines = []
    if title:
        lines.append(title)
    w = max([len(b.name) for b in table.rows] + [6])
    lines.append(f"{'source':<18} {'name':<{w}} {'bound':>9}  {'status':<10} detail")
    for b in table.rows:
        status = "verified" if b.verified else ("none" if b.value is None else "unverified")
        detail = "; ".join(x for x in (b.status, _attained(b)) if x)
        lines.append(f"{b.source:<18} {b.name:<{w}} {fmt(b.value):>9}  {status:<10} {detail}")
    best = table.best()
    if best is None:
        lines.append("R_hat = none (no verified bound in the file)")
    elif best.source == "stability":
        lines.append(f"R_X = 0: x_e is not exponentially stable at the study's parameters "
                     f"({best.status.split(': ', 1)[1].split(',')[0]}); no other bound is "
                     f"the answer")
    else:
        lines.append(f"R_hat = {best.value:.6g}: the smallest verified bound, from {best.source} "
                     f"({best.name}{', ' + _attained(best) if _attained(best) else ''})")
    low = table.lower
    if low is not None:
        kind = "certified" if low.certified else "floating point"
        hi = "inf" if best is None else f"{best.value:.6g}"
        ratio = "" if best is None else f", R_check / R_hat = {low.R_check / best.value:.3g}"
        lines.append(f"R_X in [R_check, R_hat] = [{low.R_check:.6g}, {hi}] (R_check from roa "
                     f"lower, {kind}{ratio})")
    for src, why in table.absent.items():
        lines.append(f"  absent: {src}: {why}")
    return "\n".join(lines)


def sweep_table(sw, lc: Optional[dict] = None) -> str:
    """One row per sweep value: status, R_hat per family, R_hat^T, and R_hat^LC where a
    branch covers the value (``lc``: value -> bound)."""
    cols = []
    for n in sw.families:
        cols.append((f"R_hat {n}", n, "R_hat"))
        if sw.secondary:
            cols.append((f"R_hat_T {n}", n, "R_hat_T"))
    widths = [max(10, len(c[0])) for c in cols]
    head = f"{sw.parameter:>8} {'status':<15}" + "".join(f" {c[0]:>{w}}"
                                                         for c, w in zip(cols, widths))
    if lc is not None:
        head += f" {'R_hat_LC':>10}"
    lower = any(p.R_check is not None or p.lower_note for p in sw.points)
    if lower:
        head += f" {'R_check':>10}"
    lines = [head]
    for pt in sw.points:
        row = f"{pt.value:>8.4g} {pt.status:<15}"
        for (label, n, key), w in zip(cols, widths):
            fa = pt.families.get(n)
            v = None if fa is None else getattr(fa, key)
            mark = "*" if key == "R_hat_T" and fa is not None and fa.verified is False else ""
            row += f" {fmt(v) + mark:>{w}}"
        if lc is not None:
            row += f" {fmt(lc.get(pt.value)):>10}"
        if lower:
            row += f" {fmt(pt.R_check):>10}"
        lines.append(row)
    if sw.secondary and any(f.verified is False for p in sw.points for f in p.families.values()):
        lines.append("* not verified: the re-simulation converged; not a bound")
    for p in sw.points:
        if p.lower_note and p.status != "unstable":
            lines.append(f"no R_check at {sw.parameter} = {p.value:g}: {p.lower_note}")
    unstable = [p.value for p in sw.points if p.status == "unstable"]
    if unstable:
        lines.append(f"unstable equilibrium (no bound) at {sw.parameter} = "
                     + ", ".join(f"{v:g}" for v in unstable))
    return "\n".join(lines)


def compare_table(names: Sequence[str], tables: Sequence) -> str:
    """Bounds of several runs side by side: rows (source, name), one column per run."""
    keys: list[tuple[str, str]] = []
    for t in tables:
        for b in t.rows:
            if (b.source, b.name) not in keys:
                keys.append((b.source, b.name))
    w = max([len(f"{s} {n}") for s, n in keys] + [10])
    cw = max([len(n) for n in names] + [10])
    lines = [f"{'bound':<{w}} " + " ".join(f"{n:>{cw}}" for n in names)]
    for s, n in keys:
        cells = []
        for t in tables:
            b = next((b for b in t.rows if (b.source, b.name) == (s, n)), None)
            cell = "-" if b is None else fmt(b.value) + ("" if b.verified or b.value is None
                                                          else "*")
            cells.append(f"{cell:>{cw}}")
        lines.append(f"{s + ' ' + n:<{w}} " + " ".join(cells))
    lines.append(f"{'R_hat':<{w}} " + " ".join(f"{fmt(t.R_hat):>{cw}}" for t in tables))
    lines.append(f"{'norm':<{w}} " + " ".join(f"{t.space:>{cw}}" for t in tables))
    lines.append("* unverified (not used in R_hat); - not in that run")
    return "\n".join(lines)
