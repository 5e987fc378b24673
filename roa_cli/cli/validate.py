"""``roa validate STUDY [--json]``: parse and check a study file, print what was understood."""

from __future__ import annotations

import math

import click

from roa_cli.cli.errors import emit_json, handle_errors
from roa_cli.cli.options import json_option, study_argument, verbose_option
from roa_cli.expr.nodes import to_text
from roa_cli.study.load import load_study
from roa_cli.study.schema import Study
from roa_cli.system import compile_system


def _system_numbers(study: Study):
    """(values, delays, delayed_states, x_e) from the compiled System: values are parameters
    then constants; delays are distinct values ascending, each with its expression and states;
    x_e the equilibrium of interest (roa_cli.equilibrium) with its stability."""
    from roa_cli.equilibrium import local_stability, resolve

    system = compile_system(study.system)
    point = resolve(study.system, system, study.where("system.equilibrium"))
    if system.K and min(system.delays) > 0:
        from dataclasses import replace

        point = replace(point, stability=local_stability(system, point.x))
    delays = [{"value": float(tau), "expression": to_text(node),
               "states": [system.states[i] for i in idx]}
              for tau, node, idx in zip(system.delays, system.delay_nodes,
                                        system.delayed_states)]
    delayed = [system.states[i] for i in system.history_states]
    return dict(system.values), delays, delayed, point


def summary(study: Study) -> dict:
    """What ``roa validate --json`` prints (docs/study-format.md, 'roa validate')."""
    sy = study.system
    values, delays, delayed, x_e = _system_numbers(study)
    constants = {name: {"expression": text, "value": values[name]}
                 for (name, _), text in zip(sy.constants, sy.constants_text)}
    families = []
    for fam in study.families:
        item = {"name": fam.name, "params": list(fam.params)}
        if fam.basis is not None:
            item["phi"] = None
            item["basis"] = {"kind": fam.basis.kind, "degree": fam.basis.degree,
                             "components": list(fam.basis.components)}
        else:
            item["phi"] = dict(zip(sy.states, fam.phi_text))
        families.append(item)
    solver = study.solver
    return {
        "valid": True,
        "file": study.source_path,
        "name": study.name,
        "description": study.description,
        "states": list(sy.states),
        "parameters": dict(sy.parameters),
        "constants": constants,
        "rhs": dict(zip(sy.states, sy.rhs_text)),
        "equilibrium": [float(v) for v in x_e.x],
        "equilibrium_source": {**x_e.to_json(),
                               "given": None if sy.equilibrium is None else
                               {"values": list(sy.equilibrium_text) or
                                [float(v) for v in sy.equilibrium],
                                "guess": sy.equilibrium_guess}},
        "domain": None if sy.domain is None else
        {s: [_jinf(lo), _jinf(hi)] for s, (lo, hi) in zip(sy.states, sy.domain)
         if (lo, hi) != (-math.inf, math.inf)},
        "delays": delays,
        "delayed_states": delayed,
        "families": families,
        "norm": {"space": study.norm.space, "history": list(study.norm.history),
                 "history_auto": study.norm.history_auto,
                 "outer": "inf" if math.isinf(study.norm.outer) else study.norm.outer},
        "solver": {"method": solver.method, "rtol": solver.rtol, "atol": solver.atol,
                   "t_end": "auto" if solver.t_end_auto else solver.t_end,
                   "converged_below": solver.converged_below,
                   "diverged_above": list(solver.diverged_above),
                   "escaped_above": solver.escaped_above, "output_step": solver.output_step,
                   "h_fixed": solver.h_fixed, "h_max": solver.h_max},
        "sections": list(study.sections),
    }


def _jinf(v):
    return ("inf" if v > 0 else "-inf") if math.isinf(v) else v


_HOW = {"given": "as given", "refined": "the given values refined by Newton",
        "guess": "Newton from the given guess",
        "default": "Newton from 0 (the study gives no equilibrium)"}


def _g(v) -> str:
    return "inf" if isinstance(v, float) and math.isinf(v) else f"{v:g}"


def render(info: dict) -> str:
    """The human-readable form of :func:`summary`."""
    lines = [f"study: {info['name']}  ({info['file']})", "format: roa/1, valid"]
    lines.append(f"states: {', '.join(info['states'])}")
    params = ", ".join(f"{k} = {_g(v)}" for k, v in info["parameters"].items())
    lines.append(f"parameters: {params or 'none'}")
    if info["constants"]:
        lines.append("constants:")
        for k, c in info["constants"].items():
            lines.append(f"  {k} = {c['expression']} = {c['value']:.12g}")
    lines.append("right-hand side:")
    for s, text in info["rhs"].items():
        lines.append(f"  {s}' = {text}")
    src = info["equilibrium_source"]
    xe = ", ".join(f"{s} = {float(v)!r}" for s, v in zip(info["states"], info["equilibrium"]))
    lines.append(f"equilibrium x_e: {xe}  ({_HOW[src['how']]}; residual "
                 f"||f(x_e)|| = {src['residual']:.3g})")
    stab = src["stability"]
    if stab is None and info["delays"]:
        lines.append("  stability unknown: the linearisation at x_e is not finite (the rhs is "
                     "not differentiable there)")
    if stab is not None:
        lam = stab["rightmost"]
        root = "none found" if lam is None else \
            f"{lam[0]:.4g} {'+' if lam[1] >= 0 else '-'} {abs(lam[1]):.4g}i"
        lines.append(f"  {'exponentially stable' if stab['stable'] else 'UNSTABLE (R_X = 0)'}"
                     f": rightmost characteristic root {root}"
                     + ("" if stab["stable"] else f", {stab['unstable_roots']} with Re > 0"))
    lines.append("  coordinates: families and --phi give the deviation phi - x_e (p = 0 is "
                 "x_e); norms, thresholds and stored trajectories are deviations from x_e")
    if info["domain"]:
        lines.append("domain: " + ", ".join(f"{s} in [{_g(float(lo))}, {_g(float(hi))}]"
                                            for s, (lo, hi) in info["domain"].items()))
    if info["delays"]:
        lines.append("delays:")
        for d in info["delays"]:
            lines.append(f"  {d['expression']} = {_g(d['value'])}  (delays {', '.join(d['states'])})")
    else:
        lines.append("delays: none (an ODE)")
    lines.append(f"delayed states: {', '.join(info['delayed_states']) or 'none'}")
    norm = info["norm"]
    text = f"norm: {norm['space']}"
    if norm["space"] == "quotient":
        hist = ", ".join(norm["history"]) or "none"
        text += (f", history [{hist}]{' (auto: the delayed states)' if norm['history_auto'] else ''}"
                 f", outer {norm['outer'] if isinstance(norm['outer'], str) else _g(norm['outer'])}")
    else:
        text += f" (whole history of {', '.join(norm['history'])})"
    lines.append(text)
    if info["families"]:
        lines.append("families:")
        for fam in info["families"]:
            head = f"  {fam['name']} ({', '.join(fam['params'])})"
            if fam["phi"] is not None:
                lines.append(head + ": " + ", ".join(f"{s} = {t}" for s, t in fam["phi"].items()))
            else:
                b = fam["basis"]
                lines.append(head + f": {b['kind']} basis of degree {b['degree']} on "
                             f"{', '.join(b['components'])}")
    else:
        lines.append("families: none")
    s = info["solver"]
    lines.append(f"solver: {s['method']}, rtol {_g(s['rtol'])}, atol {_g(s['atol'])}, "
                 f"t_end {s['t_end'] if s['t_end'] == 'auto' else _g(s['t_end'])}, "
                 f"converged below {_g(s['converged_below'])}, "
                 f"diverged above {', '.join(_g(v) for v in s['diverged_above'])}, "
                 f"escaped above {_g(s['escaped_above'])}, output step {_g(s['output_step'])}")
    lines.append(f"sections: {', '.join(info['sections'])}")
    return "\n".join(lines)


@click.command()
@study_argument
@json_option
@verbose_option
@handle_errors
def validate(study, as_json):
    """Parse and check STUDY; print what was understood."""
    info = summary(load_study(study))
    if as_json:
        emit_json(info)
    else:
        click.echo(render(info))
