"""Small run files with known answers, shared by the report, sweep and command tests.

The study is the cubic x1' = a x1 + x1^3 (+ 0 * x1(t - tau), so the DDE machinery runs),
x2' = -x2 in PC with the sup norm. For a < 0 the domain of attraction of 0 among constant
initial functions is exactly |p1| < sqrt(-a) (the equilibria x1 = +-sqrt(-a) bound it), and
||phi||_PC = |p| for the families below, so every bound is known in closed form:

- family ``axis`` (phi = [p, 0]): R_hat(Phi) -> sqrt(-a) from above;
- family ``plane`` (phi = [p1, p2]): on the ray at angle th the first non-convergent modulus
  is sqrt(-a) / |cos th|, and on a grid a point converges iff |p1| < sqrt(-a);
- the other equilibria [+-sqrt(-a), 0] at distance sqrt(-a): R_hat_EQ = sqrt(-a) exactly;
- a diverging trajectory from p1 > sqrt(-a) grows monotonically, so its smallest state norm is
  its initial one: R_hat^T = R_hat.
"""

from __future__ import annotations

from pathlib import Path

STUDY = """\
format: roa/1
name: cubic with a dummy delay
description: x1' = a x1 + x1^3, x2' = -x2; R_X = sqrt(-a) for a < 0
system:
  states: [x1, x2]
  parameters: {a: -1, tau: 1}
  rhs:
    x1: a*x1 + x1**3 + 0*x1(t - tau)
    x2: -x2
  equilibrium: [0, 0]
norm: {space: pc}
families:
  - name: axis
    params: [p]
    phi: {x1: p, x2: 0}
  - name: plane
    params: [p1, p2]
    phi: {x1: p1, x2: p2}
scan: {scheme: star, rays: 8, radius: [0, 2], step: 0.25, tolerance: 1.0e-3}
solver: {t_end: 60, output_step: 0.05, converged_below: 1.0e-3}
bifurcation:
  parameter: a
  range: [-2, 0.5]
  target: -1
  equilibria: {box: {x1: [-3, 3], x2: [-1, 1]}}
sweep: {parameter: a, values: [-1, -0.25, 0.5], families: [axis]}
"""

#: the scan grid of the pixel figure: |p1| < 1 converges
GRID = {"p1": (-1.5, 1.5, 7), "p2": (-1.5, 1.5, 5)}


def write_study(directory: Path, text: str = STUDY, name: str = "cubic.yaml") -> Path:
    path = Path(directory) / name
    path.write_text(text)
    return path


def build_run(directory: Path, *, secondary: bool = True, bifurcate: bool = True,
              grid: bool = True, name: str = "run.h5", text: str = STUDY) -> Path:
    """A run file of the cubic study: star scan of both families, a grid scan of ``plane``,
    secondary extraction and bifurcation (each optional). A few seconds (numpy backend)."""
    from roa_cli.scan.run import run_scan
    from roa_cli.study.load import load_study

    study_path = write_study(directory, text)
    study = load_study(study_path)
    run = Path(directory) / name
    run_scan(study, run, backend="numpy")
    if grid:
        run_scan(study, run, families=("plane",), scheme="grid", grid=GRID, backend="numpy")
    if secondary:
        from roa_cli.secondary import run_secondary

        run_secondary(run, backend="numpy")
    if bifurcate:
        from roa_cli.bifurcation.analysis import analyse
        from roa_cli.store.bifurcation import write_bifurcation
        from roa_cli.store.runfile import open_run

        result = analyse(study, log2=6)
        with open_run(run, study) as f:
            write_bifurcation(f, result)
    return run


def cached_run(tmp_path_factory, **kw) -> Path:
    """:func:`build_run` once per test session (shared by every test module that asks)."""
    key = "cubic-" + "-".join(f"{k}{int(v) if isinstance(v, bool) else v}"
                              for k, v in sorted(kw.items()))
    directory = tmp_path_factory.getbasetemp() / key
    run = directory / "run.h5"
    if not (directory / "done").exists():
        directory.mkdir(exist_ok=True)
        if run.exists():
            run.unlink()
        build_run(directory, **kw)
        (directory / "done").write_text("ok")
    return run


#: x' = -x(t - tau) + x^3: a Hopf point at tau = pi/2 (omega = 1), subcritical: an unstable
#: periodic orbit around the stable equilibrium for tau < pi/2
HOPF_STUDY = """\
format: roa/1
name: delayed negative feedback with a cubic
system:
  states: [x]
  parameters: {tau: 1.5}
  rhs: {x: -x(t - tau) + x**3}
  equilibrium: [0]
norm: {space: pc}
families:
  - {name: constant, params: [p], phi: {x: p}}
scan: {scheme: star, rays: 2, radius: [0, 2], step: 0.25, tolerance: 1.0e-2}
solver: {t_end: 60}
bifurcation:
  parameter: tau
  range: [0, 1.8]
  target: 1.5
  equilibria: {box: {x: [-2, 2]}}
  collocation: {intervals: 20, degree: 3}
"""


def build_orbit_run(directory: Path) -> Path:
    """``roa bifurcate``'s results (with the periodic orbits) for HOPF_STUDY. About 3 s."""
    from roa_cli.bifurcation.analysis import analyse
    from roa_cli.store.bifurcation import write_bifurcation
    from roa_cli.store.runfile import open_run
    from roa_cli.study.load import load_study

    study = load_study(write_study(directory, HOPF_STUDY, "hopf.yaml"))
    result = analyse(study, log2=6)
    run = Path(directory) / "orbits.h5"
    with open_run(run, study) as f:
        write_bifurcation(f, result)
        if "orbits" not in f["bifurcation"] and getattr(result, "orbits", None) is not None:
            from roa_cli.store.bifurcation import write_orbits   # until write_bifurcation does

            write_orbits(f["bifurcation"], result.orbits, len(study.system.states))
    return run
