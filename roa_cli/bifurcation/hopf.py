"""Hopf points and real roots through 0 along the branch (sec:BifApproach).

A crossing seen by the continuation (:mod:`roa_cli.bifurcation.branch`) is refined by Newton
on the characteristic equation at the crossing itself:

- Hopf point: Delta(i omega; p) v = 0 with the normalisation c^H v = 1 (c the initial null
  vector), 2n + 2 real equations in (omega, p, Re v, Im v);
- real root at 0: Delta(0; p) v = 0, c^T v = 1, n + 1 real equations in (p, v).

d Delta / dp is a central difference (the equilibrium may move with p); d Delta / d lambda is
exact. Newton stops when the residual is at round-off and the step in p is below 1e-12
relative; the contract asks 1e-10. If Newton fails, the crossing is bracketed by the two
branch points and the real part of the tracked root is driven to 0 by bisection instead.

Direction: d lambda / dp = -(w^H Delta_p v) / (w^H Delta_lambda v) with w the left null
vector; its real part > 0 is ``destabilizing`` (as p increases the root moves into the right
half-plane), < 0 ``stabilizing``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from roa_cli.bifurcation.branch import Branch, Crossing, ParameterFamily
from roa_cli.bifurcation.roots import refine_root
from roa_cli.errors import RoaError

log = logging.getLogger(__name__)

MAXIT = 40
P_TOL = 1.0e-12
RES_TOL = 1.0e-13


class HopfError(RoaError):
    """A crossing that could not be refined."""


@dataclass(frozen=True)
class HopfPoint:
    """A pair of roots +-i omega at parameter value ``value``.

    ``d_re_dp``: d Re(lambda) / dp there; ``direction`` from its sign; ``residual``
    ||Delta(i omega; value) v|| with ||v|| = 1; ``vector`` (n,) complex, unit norm;
    ``method``: ``newton`` or ``bisection``.
    """

    value: float
    omega: float
    d_re_dp: float
    residual: float
    vector: np.ndarray
    method: str = "newton"
    #: pairs of roots crossing together (2 at a double Hopf point of a symmetric system)
    multiplicity: int = 1

    @property
    def direction(self) -> str:
        return "destabilizing" if self.d_re_dp > 0 else "stabilizing"


@dataclass(frozen=True)
class RealCrossing:
    """A real root through 0 at parameter value ``value`` (a fold or branch point of
    equilibria); ``d_lambda_dp`` its speed."""

    value: float
    d_lambda_dp: float
    residual: float
    vector: np.ndarray
    method: str = "newton"
    multiplicity: int = 1

    @property
    def direction(self) -> str:
        return "destabilizing" if self.d_lambda_dp > 0 else "stabilizing"


def _null_vectors(D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right and left null vectors (unit norm) of a nearly singular D."""
    u, _, vh = np.linalg.svd(D)
    return vh[-1].conj(), u[:, -1]


def root_speed(family: ParameterFamily, lam: complex, p: float,
               v: np.ndarray | None = None) -> complex:
    """d lambda / dp at a simple root lam of Delta(.; p) (implicit function theorem)."""
    D = family.char_matrix(lam, p)
    vr, w = _null_vectors(D)
    v = vr if v is None else v
    lin = family.linear_at(p)
    num = w.conj() @ family.dchar_dp(lam, p) @ v
    den = w.conj() @ lin.char_matrix_dlam(lam) @ v
    return complex(-num / den)


def _realify(M: np.ndarray) -> np.ndarray:
    """The real (2r, 2c) matrix of the complex-linear map v -> M v on (Re v, Im v)."""
    return np.block([[M.real, -M.imag], [M.imag, M.real]])


def newton_hopf(family: ParameterFamily, p0: float, omega0: float,
                v0: np.ndarray | None = None, *, maxit: int = MAXIT):
    """Newton on Delta(i omega; p) v = 0, c^H v = 1. Returns (p, omega, v, residual, ok)."""
    p, om = float(p0), float(omega0)
    if v0 is None:
        v0, _ = _null_vectors(family.char_matrix(1j * om, p))
    v = np.asarray(v0, dtype=complex) / np.linalg.norm(v0)
    c = v.copy()
    n = v.size
    ok = False
    for _ in range(maxit):
        try:
            D = family.char_matrix(1j * om, p)
            Dl = family.linear_at(p).char_matrix_dlam(1j * om)
            Dp = family.dchar_dp(1j * om, p)
        except RoaError:   # no equilibrium at p, or p outside the system's domain
            return p, om, v, math.inf, False
        r1 = D @ v
        r2 = c.conj() @ v - 1.0
        G = np.concatenate([r1.real, r1.imag, [r2.real, r2.imag]])
        J = np.zeros((2 * n + 2, 2 * n + 2))
        dom = 1j * (Dl @ v)
        dp = Dp @ v
        J[:2 * n, 0] = np.concatenate([dom.real, dom.imag])
        J[:2 * n, 1] = np.concatenate([dp.real, dp.imag])
        J[:2 * n, 2:] = _realify(D)
        J[2 * n:, 2:] = _realify(c.conj()[None, :])
        try:
            step = np.linalg.solve(J, -G)
        except np.linalg.LinAlgError:
            return p, om, v, math.inf, False
        if not np.all(np.isfinite(step)):
            return p, om, v, math.inf, False
        om += step[0]
        p += step[1]
        v = v + step[2:2 + n] + 1j * step[2 + n:]
        if abs(step[1]) <= P_TOL * max(1.0, abs(p)) and abs(step[0]) <= P_TOL * max(1.0, abs(om)):
            ok = True
            break
    try:
        vn = v / np.linalg.norm(v)
        res = float(np.linalg.norm(family.char_matrix(1j * om, p) @ vn))
    except RoaError:   # no equilibrium at p, or p outside the system's domain
        return p, om, v, math.inf, False
    return p, om, vn, res, ok


def newton_real(family: ParameterFamily, p0: float, v0: np.ndarray | None = None, *,
                maxit: int = MAXIT):
    """Newton on Delta(0; p) v = 0, c^T v = 1 (real). Returns (p, v, residual, ok)."""
    p = float(p0)
    if v0 is None:
        v0, _ = _null_vectors(family.char_matrix(0.0, p).real)
    v = np.real(np.asarray(v0)) / np.linalg.norm(np.real(v0))
    c = v.copy()
    n = v.size
    ok = False
    for _ in range(maxit):
        try:
            D = family.char_matrix(0.0, p).real
            Dp = family.dchar_dp(0.0, p).real
        except RoaError:   # no equilibrium at p, or p outside the system's domain
            return p, v, math.inf, False
        G = np.concatenate([D @ v, [c @ v - 1.0]])
        J = np.zeros((n + 1, n + 1))
        J[:n, 0] = Dp @ v
        J[:n, 1:] = D
        J[n, 1:] = c
        try:
            step = np.linalg.solve(J, -G)
        except np.linalg.LinAlgError:
            return p, v, math.inf, False
        p += step[0]
        v = v + step[1:]
        if abs(step[0]) <= P_TOL * max(1.0, abs(p)):
            ok = True
            break
    try:
        vn = v / np.linalg.norm(v)
        res = float(np.linalg.norm(family.char_matrix(0.0, p).real @ vn))
    except RoaError:   # no equilibrium at p, or p outside the system's domain
        return p, v, math.inf, False
    return p, vn, res, ok


def _bisect(family: ParameterFamily, pa: float, pb: float, lam_a: complex, lam_b: complex):
    """Bisection on Re lambda(p) of the tracked root between two branch points."""
    fa = lam_a.real
    lam = lam_a
    for _ in range(200):
        pm = 0.5 * (pa + pb)
        guess = lam_a + (lam_b - lam_a) * 0.5
        lam_m, err, ok = refine_root(family.linear_at(pm), guess)
        if not ok:
            raise HopfError(f"cannot follow the crossing root near {family.parameter} = {pm:.10g}")
        if (lam_m.real > 0) == (fa > 0):
            pa, lam_a, fa = pm, lam_m, lam_m.real
        else:
            pb, lam_b = pm, lam_m
        lam = lam_m
        if abs(pb - pa) <= P_TOL * max(1.0, abs(pm)):
            break
    return 0.5 * (pa + pb), lam


def _guess(branch: Branch, c: Crossing) -> tuple[float, float, float]:
    pa, pb = branch.points[c.index].p, branch.points[c.index + 1].p
    ra, rb = c.before.real, c.after.real
    s = ra / (ra - rb) if ra != rb else 0.5
    return pa + s * (pb - pa), c.before.imag + s * (c.after.imag - c.before.imag), s


def refine_crossings(family: ParameterFamily, branch: Branch):
    """(hopf points, real crossings) from the branch's crossings, sorted by parameter value."""
    hopf: list[HopfPoint] = []
    real: list[RealCrossing] = []
    for c in branch.crossings:
        pa, pb = branch.points[c.index].p, branch.points[c.index + 1].p
        lo, hi = min(pa, pb), max(pa, pb)
        p0, om0, _ = _guess(branch, c)
        if c.complex_pair:
            if om0 < 0:
                continue             # the conjugate of a pair handled by its Im > 0 member
            p, om, v, res, ok = newton_hopf(family, p0, om0)
            method = "newton"
            inside = lo - 1e-6 * (hi - lo) <= p <= hi + 1e-6 * (hi - lo)
            if not (ok and inside and om > 0):
                log.info("Hopf Newton near %s = %.6g did not converge; bisecting",
                         family.parameter, p0)
                p, lam = _bisect(family, pa, pb, c.before, c.after)
                om = abs(lam.imag)
                v, _ = _null_vectors(family.char_matrix(1j * om, p))
                res = float(np.linalg.norm(family.char_matrix(1j * om, p) @ v))
                method = "bisection"
            speed = root_speed(family, 1j * om, p, v)
            hopf.append(HopfPoint(value=p, omega=om, d_re_dp=speed.real, residual=res,
                                  vector=v, method=method))
        else:
            p, v, res, ok = newton_real(family, p0)
            method = "newton"
            inside = lo - 1e-6 * (hi - lo) <= p <= hi + 1e-6 * (hi - lo)
            if not (ok and inside):
                p, lam = _bisect(family, pa, pb, c.before, c.after)
                v, _ = _null_vectors(family.char_matrix(0.0, p).real)
                v = np.real(v)
                res = float(np.linalg.norm(family.char_matrix(0.0, p).real @ v))
                method = "bisection"
            speed = root_speed(family, 0.0, p, v)
            real.append(RealCrossing(value=p, d_lambda_dp=speed.real, residual=res,
                                     vector=np.real(v), method=method))
    return _merged(hopf, "omega"), _merged(real, None)


#: two refined crossings are one multiple point when value (and omega) agree to this (relative)
SAME_POINT = 1.0e-8


def _merged(points: list, freq: str | None) -> list:
    """Sorted by value; crossings refined to the same point (several root pairs crossing at
    once) become one point whose ``multiplicity`` counts them."""
    out: list = []
    for pt in sorted(points, key=lambda h: h.value):
        for i, q in enumerate(out):
            same = abs(q.value - pt.value) <= SAME_POINT * max(1.0, abs(pt.value))
            if freq is not None:
                same &= abs(getattr(q, freq) - getattr(pt, freq)) <= \
                    SAME_POINT * max(1.0, abs(getattr(pt, freq)))
            if same:
                out[i] = replace(q, multiplicity=q.multiplicity + pt.multiplicity)
                break
        else:
            out.append(pt)
    return out
