"""W2 / W3: the swing example's primary numbers (ex:swingEq part (iii)) and their sensitivity.

W2 is the star scan of studies/swing.yaml (fig:p1_p2_plane: 72 rays, four families, step 0.05,
bisection to 1e-3) and its variations (rays, step, --refine, t_end, converged_below,
--count-undecided); W3 the 101 x 101 grid of the constant family (fig:DOA_pixel_const).
Every run is one `roa scan` process (the command is recorded with the result, so anyone can
rerun it), timed from outside (wall, CPU, peak RSS of that process); its run file is read,
measured and deleted (the full scan is about 210 MB). Variations that have no
command-line option get a derived study file: studies/swing.yaml with exactly one line
replaced (the replacement is recorded too).

    python bench/w2_w3.py list
    python bench/w2_w3.py run full rays36 ...      # one scan at a time; merges into the JSON
    python bench/w2_w3.py run all
    python bench/w2_w3.py analyse RUN.h5            # the numbers of an existing run file
    python bench/w2_w3.py profile                   # verdicts along the best rays / arcs
    python bench/w2_w3.py tend-check                # the fast test's t_end claim

Results: bench/results/w2w3-summary.json (full: bench/results/full/, not committed).

The "0.05-grid reading" of a ray is its first non-convergent modulus on the march
radius[0] + k * step, before bisection (the paper read R_hat = 0.65 off such a march); a
family's reading is the smallest over its rays.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import common as C  # noqa: E402
import result_files  # noqa: E402

STUDY = ROOT / "studies" / "swing.yaml"
ROA = str(Path(sys.executable).with_name("roa"))
FAMILIES = "constant,jump,cos,sin"
NON_CONVERGENT = ("diverged", "escaped")

#: name -> (what, {study line: replacement line}, extra roa scan arguments)
EXPERIMENTS: dict[str, tuple[str, dict, list]] = {
    "full": ("the study's settings: 72 rays, step 0.05, t_end 2000, delta_num 1e-3", {}, []),
    "rays36": ("36 rays", {}, ["--rays", "36"]),
    "rays144": ("144 rays", {}, ["--rays", "144"]),
    "step0025": ("march step 0.025", {"  step: 0.05": "  step: 0.025"}, []),
    "refine": ("--refine (step 0.01 below each crossing, finer rays by the best ones)", {},
               ["--refine"]),
    "tend1000": ("t_end 1000", {}, ["--t-end", "1000"]),
    "tend4000": ("t_end 4000", {}, ["--t-end", "4000"]),
    "cb1e-4": ("converged_below (delta_num) 1e-4",
               {"  converged_below: 1.0e-3          # delta_num of eq:hat_D_X_numerical":
                "  converged_below: 1.0e-4"}, []),
    "undecided": ("--count-undecided (the paper's plain rule r(t_num) >= delta_num)", {},
                  ["--count-undecided"]),
    "undecided1000": ("--count-undecided at t_end 1000", {},
                      ["--count-undecided", "--t-end", "1000"]),
    "grid101": ("101 x 101 grid of the constant family, p1, p2 in [-1.5, 1.5] (the study's "
                "scan.grid)", {}, ["--scheme", "grid", "--families", "constant"]),
    "fast2000": ("8 rays, constant and cos (the fast test of tests/reference)", {},
                 ["--rays", "8", "--families", "constant,cos"]),
    "fast1000": ("8 rays, constant and cos, t_end 1000", {},
                 ["--rays", "8", "--families", "constant,cos", "--t-end", "1000"]),
    "fast500": ("8 rays, constant and cos, t_end 500", {},
                ["--rays", "8", "--families", "constant,cos", "--t-end", "500"]),
}


# --- running ---------------------------------------------------------------------------------

def derived_study(replace: dict, where: Path) -> Path:
    """studies/swing.yaml with each key line replaced by its value (each must occur once)."""
    if not replace:
        return STUDY
    lines = STUDY.read_text().splitlines()
    for old, new in replace.items():
        hits = [i for i, s in enumerate(lines) if s == old]
        if len(hits) != 1:
            raise SystemExit(f"line {old!r} occurs {len(hits)} times in {STUDY}")
        lines[hits[0]] = new
    out = where / "swing-derived.yaml"
    out.write_text("\n".join(lines) + "\n")
    return out


def command(name: str, study: Path, out: Path) -> list[str]:
    _, _, extra = EXPERIMENTS[name]
    fams = [] if "--families" in extra else ["--families", FAMILIES]
    return [ROA, "scan", str(study), "-o", str(out), *fams, *extra, "--json", "--quiet"]


def timed(cmd: list[str]) -> tuple[int, str, str, dict]:
    """Run cmd in the checkout; (returncode, stdout, stderr, {wall, cpu, peak_rss_mb})."""
    return C.timed_process(cmd, cwd=ROOT)


def run_one(name: str, keep: bool = False, workdir: Path | None = None) -> dict:
    what, replace, _ = EXPERIMENTS[name]
    workdir = Path(workdir or tempfile.mkdtemp(prefix="w2w3-"))
    study = derived_study(replace, workdir)
    out = workdir / f"{name}.h5"
    if out.exists():
        out.unlink()
    cmd = command(name, study, out)
    load = os.getloadavg()[0]
    rc, so, se, tm = timed(cmd)
    if rc != 0:
        raise SystemExit(f"{name}: roa scan exited {rc}\n{se[-2000:]}")
    res = {"name": name, "what": what, "command": shell_text(cmd, study, out, replace),
           "load_at_start": load, **tm, "scan": json.loads(so), "machine": machine()}
    res["file_mb"] = out.stat().st_size / 2 ** 20
    res["analysis"] = analyse(out)
    if not keep:
        out.unlink()
    return res


def shell_text(cmd, study, out, replace) -> str:
    """The command as a user would type it from the repository root."""
    words = ["roa"] + cmd[1:]
    words = [("studies/swing.yaml" if w == str(STUDY) else "swing-derived.yaml"
              if w == str(study) else "RUN.h5" if w == str(out) else w) for w in words]
    text = " ".join(shlex.quote(w) for w in words)
    if replace:
        subs = "; ".join(f"s/^{old.split('#')[0].rstrip()}.*$/{new}/" for old, new in
                         replace.items())
        text = f"sed -e '{subs}' studies/swing.yaml > swing-derived.yaml && " + text
    return text


# --- reading a run file ----------------------------------------------------------------------

def analyse(path) -> dict:
    """Per family: R_hat, its argmin, verdict counts, per-ray brackets, the step-grid reading;
    for grid scans the smallest non-convergent norm."""
    import h5py

    from roa_cli.store.trajectories import read_index

    out = {}
    with h5py.File(path, "r") as f:
        scan = f["scan"]
        resolved = json.loads(f["study/resolved"][()])
        step = float(resolved["scan"]["step"])
        counted = NON_CONVERGENT + (("undecided",) if bool(scan.attrs["count_undecided"]) else ())
        out["R_hat"] = float(scan.attrs["R_hat"])
        out["R_hat_family"] = str(scan.attrs["R_hat_family"])
        out["step"] = step
        fams = {}
        for name, g in scan.items():
            if not isinstance(g, h5py.Group) or "traj" not in g:
                continue
            idx = read_index(g)
            nc = np.isin(idx.verdict, counted)
            fam = {"R_hat": float(g.attrs["R_hat"]),
                   "argmin_p": [float(v) for v in g.attrs["R_hat_argmin_p"]],
                   "trajectories": len(idx),
                   "verdicts": {str(v): int(np.sum(idx.verdict == v))
                                for v in np.unique(idx.verdict)},
                   "samples": int(g["traj/n_samples"][...].sum())}
            if nc.any():
                j = np.flatnonzero(nc)[np.argmin(idx.norm[nc])]
                fam["argmin"] = {"p": [float(v) for v in idx.p[j]], "norm": float(idx.norm[j]),
                                 "verdict": str(idx.verdict[j]),
                                 "t_decided": float(idx.t_decided[j]),
                                 "ray": int(idx.ray[j]), "modulus": float(idx.modulus[j]),
                                 "pass": int(idx.pass_[j])}
                fam["angle_deg"] = math.degrees(math.atan2(idx.p[j][1], idx.p[j][0])) \
                    if idx.p.shape[1] == 2 else None
            if "rays" in g:
                fam["passes"] = {}
                for pname, rg in g["rays"].items():
                    d = rg["direction"][...]
                    lo = rg["last_convergent"][...]
                    hi = rg["first_nonconvergent"][...]
                    pid = int(pname.replace("pass", ""))
                    entry = {"label": str(rg.attrs["label"]), "rays": int(d.shape[0]),
                             "angle_deg": [math.degrees(math.atan2(v[1], v[0])) for v in d]
                             if d.shape[1] == 2 else None,
                             "lo": lo.tolist(), "hi": hi.tolist(),
                             "bracket_width_max": float(np.nanmax(hi - lo))
                             if np.isfinite(hi).any() else None}
                    if pid == 0:
                        march = march_reading(idx, nc, step, d.shape[0])
                        entry["first_nc_on_march"] = march.tolist()
                        entry["grid_reading"] = float(np.nanmin(march)) \
                            if np.isfinite(march).any() else None
                        # the bracket top rounded up to the step grid must be that march point
                        up = np.ceil(hi / step - 1e-9) * step
                        fin = np.isfinite(hi)
                        entry["ceil_hi_equals_march"] = bool(np.allclose(up[fin], march[fin]))
                    fam["passes"][pname] = entry
                p0 = fam["passes"].get("pass0")
                if p0 is not None:
                    fam["grid_reading"] = p0["grid_reading"]
            fams[name] = fam
        out["families"] = fams
        grid_reading = [v.get("grid_reading") for v in fams.values()]
        grid_reading = [v for v in grid_reading if v is not None]
        out["grid_reading"] = min(grid_reading) if grid_reading else None
        out["grid_reading_family"] = (min((v["grid_reading"], k) for k, v in fams.items()
                                          if v.get("grid_reading") is not None)[1]
                                      if grid_reading else None)
    return out


def march_reading(idx, nc, step: float, nrays: int) -> np.ndarray:
    """Per ray of pass 0: the smallest non-convergent modulus on the march grid k * step
    (radius[0] = 0); NaN when the ray stayed convergent."""
    k = idx.modulus / step
    on = (idx.pass_ == 0) & (np.abs(k - np.round(k)) < 1e-9) & nc
    out = np.full(nrays, np.nan)
    for r in range(nrays):
        s = on & (idx.ray == r)
        if s.any():
            out[r] = float(idx.modulus[s].min())
    return out


# --- verdicts along rays and arcs ------------------------------------------------------------

def profile() -> dict:
    """Verdicts at fine moduli along the families' best rays and along an arc through the cos
    family's argmin: where the basin is not star-shaped (convergent islands above the first
    crossing, or non-convergent layers below it)."""
    from roa_cli.dde.solve import integrate
    from roa_cli.scan.run import ScanContext
    from roa_cli.study.load import load_study

    st = load_study(STUDY)
    ctx = ScanContext.build(st, ["constant", "jump", "cos", "sin"])
    names = [s.name for s in ctx.specs]
    code = {"converged": ".", "diverged": "D", "escaped": "E", "undecided": "u", "failed": "F"}

    def verdicts(fam, P):
        k = names.index(fam)
        tab = ctx.families[k].table(P, nodes_per_unit=ctx.nodes_per_unit[k])
        return [t.verdict for t in integrate(ctx.system, tab, ctx.options, ctx.norm)]

    out = {"rays": [], "arcs": []}
    # (family, angle in degrees): each family's best ray of the 72-ray scan, and cos at -135
    # (on the 8-ray subset too)
    for fam, ang in (("cos", -100.0), ("cos", -135.0), ("constant", -105.0),
                     ("jump", 95.0), ("sin", 180.0)):
        m = np.round(np.arange(0.30, 0.90 + 1e-9, 0.001), 6)
        a = math.radians(ang)
        t0 = time.perf_counter()
        v = verdicts(fam, m[:, None] * np.array([math.cos(a), math.sin(a)]))
        nc = np.isin(v, NON_CONVERGENT)
        first = float(m[np.argmax(nc)]) if nc.any() else None
        conv_above = int(np.sum(~nc & (m > first))) if first is not None else 0
        out["rays"].append({"family": fam, "angle_deg": ang, "moduli": [m[0], m[-1], 0.001],
                            "strip": "".join(code[x] for x in v), "first_nc": first,
                            "convergent_above_first_nc": conv_above,
                            "points_above_first_nc": int(np.sum(m > first)) if first else 0,
                            "wall_s": time.perf_counter() - t0})
    for fam, radius in (("cos", 0.630), ("cos", 0.634), ("constant", 0.675)):
        ang = np.round(np.arange(-180.0, 0.0 + 1e-9, 0.25), 4)
        a = np.radians(ang)
        v = verdicts(fam, radius * np.stack([np.cos(a), np.sin(a)], axis=1))
        nc = np.isin(v, NON_CONVERGENT)
        out["arcs"].append({"family": fam, "radius": radius, "angles_deg": [-180.0, 0.0, 0.25],
                            "strip": "".join(code[x] for x in v),
                            "nonconvergent_angles": ang[nc].tolist()})
    # a polar pixel grid of the cos family's sector around its minimum: how low do the
    # non-convergent layers go at a resolution far below the scan's?
    ang = np.round(np.arange(-130.0, -95.0 + 1e-9, 0.25), 4)
    rad = np.round(np.arange(0.600, 0.640 + 1e-9, 0.001), 6)
    A, Rr = np.meshgrid(np.radians(ang), rad, indexing="ij")
    P = np.stack([(Rr * np.cos(A)).ravel(), (Rr * np.sin(A)).ravel()], axis=1)
    t0 = time.perf_counter()
    v = np.array(verdicts("cos", P)).reshape(A.shape)
    nc = np.isin(v, NON_CONVERGENT)
    first = [float(rad[np.argmax(row)]) if row.any() else None for row in nc]
    i, j = np.unravel_index(np.argmin(np.where(nc, Rr, np.inf)), nc.shape) if nc.any() \
        else (None, None)
    out["sector"] = {"family": "cos", "angles_deg": [-130.0, -95.0, 0.25],
                     "radii": [0.600, 0.640, 0.001], "points": int(P.shape[0]),
                     "nonconvergent": int(nc.sum()),
                     "min_nc_radius": None if i is None else float(rad[j]),
                     "min_nc_angle_deg": None if i is None else float(ang[i]),
                     "first_nc_per_angle": first,
                     "rows": ["".join(code[x] for x in row) for row in v],
                     "wall_s": time.perf_counter() - t0}
    return out


def tend_check(t_ends=(500.0, 1000.0)) -> dict:
    """The fast test's claim: the 8-ray scan of constant and cos simulates the same points
    with the same counted verdicts at a shorter t_end as at the study's 2000; which verdict
    labels change."""
    import h5py

    from roa_cli.scan.run import run_scan
    from roa_cli.store.trajectories import read_index
    from roa_cli.study.load import load_study

    st = load_study(STUDY)
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for T in (*t_ends, 2000.0):
            path = Path(tmp) / f"t{int(T)}.h5"
            run_scan(st, path, families=["constant", "cos"], rays=8,
                     solver_overrides={"t_end": T})
            with h5py.File(path, "r") as f:
                res[T] = {fam: read_index(f["scan"][fam]) for fam in ("constant", "cos")}
            path.unlink()
    out = {}
    ref = res[2000.0]
    for T in t_ends:
        for fam, b in ref.items():
            a = res[T][fam]
            ka = {tuple(np.round(x, 12)): v for x, v in zip(a.p, a.verdict)}
            kb = {tuple(np.round(x, 12)): (v, td) for x, v, td in zip(b.p, b.verdict,
                                                                     b.t_decided)}
            common = set(ka) & set(kb)
            changes = sorted((list(k), ka[k], kb[k][0], float(kb[k][1])) for k in common
                             if ka[k] != kb[k][0])
            flips = sum((ka[k] in NON_CONVERGENT) != (kb[k][0] in NON_CONVERGENT)
                        for k in common)
            out[f"{fam}@{int(T)}"] = {"points": len(ka), "points_2000": len(kb),
                                      "same_points": set(ka) == set(kb),
                                      "counted_flips": int(flips),
                                      "label_changes": len(changes),
                                      "changes": changes}
    return out


# --- command line ----------------------------------------------------------------------------

def machine() -> dict:
    import numba
    import scipy

    def commit():
        try:
            return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                                  capture_output=True, text=True).stdout.strip()
        except OSError:
            return None

    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__, "scipy": scipy.__version__, "numba": numba.__version__,
            "commit": commit(), "date": datetime.now(timezone.utc).isoformat(timespec="minutes")}


def merge(results: dict) -> None:
    data = result_files.load("w2w3", {"runs": {}})
    data.pop("summarised", None)
    data["machine"] = machine()
    for k, v in results.items():
        if k in ("profile", "tend_check"):
            data[k] = v
        else:
            data["runs"][k] = v
    result_files.save("w2w3", data)


def summary(res: dict) -> str:
    a = res["analysis"]
    fam = " ".join(f"{k}={v['R_hat']:.4f}" for k, v in a["families"].items())
    return (f"{res['name']}: {res['wall_s']:.1f} s wall, {res['cpu_s']:.1f} s CPU, "
            f"{res['file_mb']:.0f} MB, R_hat {a['R_hat']:.4f} ({a['R_hat_family']}), "
            f"grid reading {a['grid_reading']}; {fam}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list")
    r = sub.add_parser("run")
    r.add_argument("names", nargs="+")
    r.add_argument("--keep", action="store_true", help="keep the run files")
    r.add_argument("--workdir", default=None)
    an = sub.add_parser("analyse")
    an.add_argument("path")
    sub.add_parser("profile")
    sub.add_parser("tend-check")
    args = ap.parse_args(argv)
    if args.cmd == "list":
        for k, (what, _, _) in EXPERIMENTS.items():
            print(f"{k:<14} {what}")
    elif args.cmd == "analyse":
        print(json.dumps(analyse(args.path), indent=1, default=float))
    elif args.cmd == "profile":
        res = profile()
        merge({"profile": res})
        for x in res["rays"]:
            print(x["family"], x["angle_deg"], "first nc", x["first_nc"],
                  "convergent above", x["convergent_above_first_nc"], "/",
                  x["points_above_first_nc"])
        for x in res["arcs"]:
            print(x["family"], x["radius"], "non-convergent at", x["nonconvergent_angles"])
        sec = res["sector"]
        print("sector", sec["family"], sec["points"], "points,", sec["nonconvergent"],
              "non-convergent, smallest at |p| =", sec["min_nc_radius"], "angle",
              sec["min_nc_angle_deg"], f"({sec['wall_s']:.1f} s)")
    elif args.cmd == "tend-check":
        res = tend_check()
        merge({"tend_check": res})
        for k, v in res.items():
            print(k, {x: y for x, y in v.items() if x != "changes"})
    else:
        names = list(EXPERIMENTS) if args.names == ["all"] else args.names
        for n in names:
            if n not in EXPERIMENTS:
                raise SystemExit(f"unknown experiment {n!r}; see `list`")
        for n in names:            # one scan at a time: the machine has two cores
            res = run_one(n, keep=args.keep, workdir=args.workdir)
            merge({n: res})
            print(summary(res), flush=True)


if __name__ == "__main__":
    main()
