"""Periodic orbits by piecewise polynomial collocation: the BVP eq:BVP (sec:BifApproach).

A T-periodic solution x(t) of x'(t) = f(x(t), x(t - tau_1), ..., x(t - tau_K)) is written on
the normalised period as z(s) = x(s T), s in [0, 1], which solves (eq:BVP)

    z'(s) = T f(z(s), z(s - tau_1 / T), ..., z(s - tau_K / T)),   z(s) = z(s + 1),

the delayed arguments taken mod 1. The unknowns are the profile z, the period T and the
bifurcation parameter p (the delays and the coefficients may depend on p).

Discretisation (as in DDE-BIFTOOL, Engelborghs et al. 2001):

- a mesh 0 = t_0 < ... < t_L = 1 and on each interval a polynomial of degree m, represented by
  its values at m + 1 Chebyshev-Lobatto points (shared at the mesh points, so z is continuous;
  the node at s = 1 is the node at s = 0, so z is periodic): L m nodes in all, the node values
  Z (L m, n) are the profile's unknowns;
- the equation imposed at the m Gauss-Legendre points of every interval (L m n equations);
- a delayed value z(s - tau_k / T) read from the polynomial of the interval that contains
  (s - tau_k / T) mod 1;
- the integral phase condition int_0^1 <z(s), z_ref'(s)> ds = 0 against a reference profile
  (the previous orbit on a branch), exact by the same Gauss rule (the integrand has degree
  2m - 1);
- the remaining conditions are linear in the unknowns (pseudo-arclength, a fixed parameter,
  a fixed value of p + j T), given as rows by the caller.

Newton uses the analytic Jacobian (the symbolic derivatives of :class:`roa_cli.system.System`:
A0, A_k, df/dp and d tau_k / dp) assembled as a scipy.sparse matrix (each collocation row
touches (1 + K)(m + 1) nodes) and factorised by a sparse LU. A system with more conditions
than unknowns (an extra condition that removes a singular direction) is solved in the
least-squares sense (Gauss-Newton, which converges quadratically on a consistent system).

Mesh adaptation equidistributes the error monitor h_i^(m+1) |z^(m+1)| over the intervals, the
(m + 1)-st derivative estimated from the jumps of the (piecewise constant) m-th derivative
between neighbouring intervals (the estimate of de Boor and of AUTO and DDE-BIFTOOL).

Layout of the unknown vector u (size L m n + 2): the node values Z row by row (node-major,
state-minor), then T, then p.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Optional, Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.polynomial import legendre as npleg

from roa_cli.errors import RoaError
from roa_cli.expr.nodes import Sym, delayed_terms, symbols
from roa_cli.jit import jitted

log = logging.getLogger(__name__)

#: Newton: converged once max|du| <= STEP_TOL (1 + max|u|)
STEP_TOL = 1.0e-10
#: Newton iterations per solve
MAXIT = 12
#: steps that stop shrinking below STALL_TOL (1 + max|u|) are round-off: converged
STALL_TOL = 1.0e-7
#: a converged solve must also have max|F| <= RES_TOL (1 + max|u|) (a least-squares solve can
#: stall at a minimum of |F| that is no solution)
RES_TOL = 1.0e-7


class CollocationError(RoaError):
    """A collocation problem that cannot be set up as asked (bad mesh, degree, sizes)."""


# ----------------------------------------------------------------------------------------------
# the reference basis on one interval


class Basis:
    """The Lagrange basis of degree m on the Chebyshev-Lobatto points of [0, 1].

    ``nodes`` (m + 1,), ``gauss`` (m,) and ``weights`` (m,) the Gauss-Legendre rule on [0, 1];
    ``P`` (m, m + 1) and ``D`` (m, m + 1) the basis values and derivatives at the Gauss points;
    ``Dm`` (m + 1,) the (constant) m-th derivatives; ``integrals`` (m + 1,) = int_0^1 l_j.
    The basis is evaluated through its Legendre coefficients (well conditioned for any m).
    """

    def __init__(self, m: int):
        if not 1 <= m <= 20:
            raise CollocationError(f"the collocation degree must be in 1..20, got {m}")
        self.m = m
        self.nodes = (1.0 - np.cos(np.pi * np.arange(m + 1) / m)) / 2.0
        self.nodes[0], self.nodes[-1] = 0.0, 1.0
        V = npleg.legvander(2.0 * self.nodes - 1.0, m)
        self.C = np.linalg.inv(V)                       # l_j(x) = sum_k C[k, j] P_k(x)
        self.Cd = npleg.legder(self.C, axis=0) * 2.0   # d/du = 2 d/dx
        xg, wg = npleg.leggauss(m)
        self.gauss = (xg + 1.0) / 2.0
        self.weights = wg / 2.0
        self.P, self.D = self.evaluate(self.gauss)
        self.Dm = npleg.legder(self.C, m=m, axis=0)[0] * 2.0 ** m
        self.integrals = self.weights @ self.P

    def evaluate(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values and u-derivatives of the m + 1 basis functions at u (N,): (N, m + 1) each."""
        return self.values(u), self.derivatives(u)

    def values(self, u: np.ndarray) -> np.ndarray:
        """The values alone (the first part of :meth:`evaluate`)."""
        x = 2.0 * np.asarray(u, dtype=float) - 1.0
        return npleg.legvander(x, self.m) @ self.C

    def derivatives(self, u: np.ndarray) -> np.ndarray:
        """The u-derivatives alone (the second part of :meth:`evaluate`)."""
        x = 2.0 * np.asarray(u, dtype=float) - 1.0
        return npleg.legvander(x, self.m - 1) @ self.Cd


@lru_cache(maxsize=32)
def basis(m: int) -> Basis:
    return Basis(m)


# ----------------------------------------------------------------------------------------------
# mesh and periodic profiles


class Mesh:
    """A mesh 0 = t_0 < ... < t_L = 1 of the normalised period with polynomials of degree m.

    ``nodes`` (L m,) the representation points t_i + h_i xi_j (j < m); ``node_index`` (L, m + 1)
    the node numbers of interval i (the last one of the last interval is node 0);
    ``colloc`` (L m,) the collocation points, interval-major.
    """

    def __init__(self, points: Sequence[float], degree: int):
        t = np.asarray(points, dtype=float).copy()
        if t.ndim != 1 or t.size < 2:
            raise CollocationError("a mesh needs at least one interval")
        if abs(t[0]) > 1e-14 or abs(t[-1] - 1.0) > 1e-14 or np.any(np.diff(t) <= 0):
            raise CollocationError("mesh points must increase strictly from 0 to 1")
        t[0], t[-1] = 0.0, 1.0
        self.points = t
        self.degree = int(degree)
        self.basis = basis(self.degree)
        self.L = t.size - 1
        self.h = np.diff(t)
        m = self.degree
        self.size = self.L * m
        self.node_index = (np.arange(self.L)[:, None] * m + np.arange(m + 1)[None, :]) % self.size
        self.nodes = (t[:-1, None] + self.h[:, None] * self.basis.nodes[None, :m]).ravel()
        self.colloc = (t[:-1, None] + self.h[:, None] * self.basis.gauss[None, :]).ravel()
        self.colloc_interval = np.repeat(np.arange(self.L), m)
        w = np.zeros(self.size)
        np.add.at(w, self.node_index.ravel(),
                  (self.h[:, None] * self.basis.integrals[None, :]).ravel())
        #: int_0^1 z(s) ds = weights @ Z for the piecewise polynomial (exact)
        self.weights = w

    @classmethod
    def uniform(cls, intervals: int, degree: int) -> "Mesh":
        if intervals < 1:
            raise CollocationError(f"at least one mesh interval is needed, got {intervals}")
        return cls(np.linspace(0.0, 1.0, int(intervals) + 1), degree)

    def __repr__(self) -> str:
        return f"Mesh(L={self.L}, m={self.degree})"

    def locate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(interval, local coordinate u in [0, 1]) of the points s taken mod 1."""
        s = np.mod(np.asarray(s, dtype=float), 1.0)
        i = np.clip(np.searchsorted(self.points, s, side="right") - 1, 0, self.L - 1)
        u = np.clip((s - self.points[i]) / self.h[i], 0.0, 1.0)
        return i, u


@dataclass(frozen=True, eq=False)
class Profile:
    """A periodic piecewise polynomial z on a :class:`Mesh`: node values ``values`` (L m, n)."""

    mesh: Mesh
    values: np.ndarray

    @property
    def n(self) -> int:
        return self.values.shape[1]

    def _local(self, s, derivative: bool):
        """(interval, basis values or u-derivatives at s, the interval's node values)."""
        i, u = self.mesh.locate(s)
        basis = self.mesh.basis
        B = basis.derivatives(u) if derivative else basis.values(u)
        Zl = self.values[self.mesh.node_index[i]]       # (N, m + 1, n)
        return i, B, Zl

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """z(s) for s (N,) (any real s, periodic): (N, n)."""
        return self._evaluate(s, derivative=False)

    def derivative(self, s: np.ndarray) -> np.ndarray:
        """z'(s) (derivative in normalised time; one-sided from the right at mesh points)."""
        return self._evaluate(s, derivative=True)

    def _evaluate(self, s, derivative: bool) -> np.ndarray:
        """z(s) or z'(s): one compiled pass over the points where numba is installed (the
        orbit norms evaluate profiles at millions of points: W5 of issue 8 spent a third of
        its time in the numpy form's gathers), else :meth:`_evaluate_numpy`. The two agree
        to rounding (the same formulas, summed in another order; tests/bifurcation/
        test_collocation.py)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        fn = jitted(_profile_loop)
        if fn is None or s.ndim != 1:
            return self._evaluate_numpy(s, derivative)
        out = np.empty((s.size, self.n))
        fn(self.mesh.points, self.mesh.h, self._coefficients(derivative),
           np.ascontiguousarray(s), derivative, out)
        return out

    def _coefficients(self, derivative: bool) -> np.ndarray:
        """Per interval the Legendre coefficients (in x = 2u - 1) of z, or of dz/du:
        (L, m + 1, n) or (L, m, n); computed once per profile (its values never change)."""
        cache = self.__dict__.get("_legendre")
        if cache is None:
            cache = {}
            object.__setattr__(self, "_legendre", cache)
        Q = cache.get(derivative)
        if Q is None:
            basis_ = self.mesh.basis
            C = basis_.Cd if derivative else basis_.C
            Zl = np.asarray(self.values, dtype=float)[self.mesh.node_index]   # (L, m + 1, n)
            Q = cache[derivative] = np.ascontiguousarray(np.einsum("kj,ljc->lkc", C, Zl))
        return Q

    def _evaluate_numpy(self, s, derivative: bool) -> np.ndarray:
        """The numpy form of :meth:`_evaluate` (basis values and the intervals' node values
        for every point, then one einsum)."""
        i, B, Zl = self._local(np.atleast_1d(s), derivative=derivative)
        z = np.einsum("nj,njk->nk", B, Zl)
        return z / self.mesh.h[i][:, None] if derivative else z

    def on(self, mesh: Mesh) -> "Profile":
        """The same function interpolated onto another mesh (exact if it is representable)."""
        return Profile(mesh, self(mesh.nodes))

    def highest_derivative(self) -> np.ndarray:
        """The m-th derivative on each interval (constant there): (L, n)."""
        mesh = self.mesh
        Zl = self.values[mesh.node_index]                 # (L, m + 1, n)
        return np.einsum("j,ljk->lk", mesh.basis.Dm, Zl) / mesh.h[:, None] ** mesh.degree

    def mean(self) -> np.ndarray:
        return self.mesh.weights @ self.values

    def samples(self, count: int) -> np.ndarray:
        """z at ``count`` equally spaced phases s = k / count: (count, n)."""
        return self(np.arange(count) / count)


def _profile_loop(points, h, Q, s, derivative, out):
    """out[p] = z(s[p]) (or z'(s[p])) for a :class:`Profile`, written for numba: per point
    the interval i (Mesh.locate: s mod 1, the last mesh point <= s, u clipped to [0, 1]) and
    sum_k P_k(2u - 1) Q[i, k] (Legendre polynomials by their three-term recurrence; Q the
    intervals' Legendre coefficients, Profile._coefficients), divided by h_i for z'. A NaN
    s gives NaN."""
    L = h.shape[0]
    K = Q.shape[1]
    n = Q.shape[2]
    A = np.empty(K)                         # P_k = A_k x P_{k-1} - B_k P_{k-2}
    B = np.empty(K)
    for k in range(2, K):
        A[k] = (2.0 * k - 1.0) / k
        B[k] = (k - 1.0) / k
    for p in range(s.shape[0]):
        v = s[p] % 1.0
        if v != v:
            for c in range(n):
                out[p, c] = np.nan
            continue
        lo = 0
        hi = points.shape[0]
        while lo < hi:                      # searchsorted(points, v, side="right")
            mid = (lo + hi) >> 1
            if points[mid] <= v:
                lo = mid + 1
            else:
                hi = mid
        i = min(max(lo - 1, 0), L - 1)
        u = (v - points[i]) / h[i]
        u = min(max(u, 0.0), 1.0)
        x = 2.0 * u - 1.0
        scale = 1.0 / h[i] if derivative else 1.0
        for c in range(n):
            out[p, c] = Q[i, 0, c]
        if K > 1:
            for c in range(n):
                out[p, c] += x * Q[i, 1, c]
        p0 = 1.0
        p1 = x
        for k in range(2, K):
            p2 = A[k] * x * p1 - B[k] * p0
            for c in range(n):
                out[p, c] += p2 * Q[i, k, c]
            p0 = p1
            p1 = p2
        if derivative:
            for c in range(n):
                out[p, c] *= scale


def error_monitor(profile: Profile) -> tuple[np.ndarray, float]:
    """(per-interval density |z^(m+1)|^(1/(m+1)) (L,), estimated max local error).

    z^(m+1) on interval i is estimated from the jumps of the m-th derivative to both
    neighbours (periodic); the local error is about h_i^(m+1) |z^(m+1)| / (m+1)!."""
    mesh = profile.mesh
    m = mesh.degree
    Dm = profile.highest_derivative()
    h = mesh.h
    nxt = np.roll(Dm, -1, axis=0)
    hn = np.roll(h, -1)
    right = np.linalg.norm(nxt - Dm, axis=1) / ((h + hn) / 2.0)
    left = np.roll(right, 1)
    d = (left + right) / 2.0
    err = float(np.max(h ** (m + 1) * d) / math.factorial(m + 1))
    return d ** (1.0 / (m + 1)), err


def adapted_mesh(profile: Profile, intervals: Optional[int] = None,
                 degree: Optional[int] = None) -> Mesh:
    """A mesh of ``intervals`` intervals (default: as many as now) that equidistributes the
    error monitor of ``profile``: int over each new interval of the density is the same.

    The density is floored at a small fraction of its mean so flat parts of the orbit keep
    some intervals, and a new interval is at most 5 times an old neighbour's (the monitor is
    only a local estimate)."""
    mesh = profile.mesh
    L = mesh.L if intervals is None else int(intervals)
    rho, _ = error_monitor(profile)
    mean = float(rho @ mesh.h)
    if not math.isfinite(mean) or mean <= 0.0:
        return Mesh.uniform(L, mesh.degree if degree is None else degree)
    rho = np.maximum(rho, 0.05 * mean)
    # smooth once (periodic) so one sharp jump does not starve its neighbours
    rho = np.maximum(rho, 0.2 * np.maximum(np.roll(rho, 1), np.roll(rho, -1)))
    F = np.concatenate(([0.0], np.cumsum(rho * mesh.h)))
    targets = np.linspace(0.0, F[-1], L + 1)
    pts = np.interp(targets, F, mesh.points)
    pts[0], pts[-1] = 0.0, 1.0
    if np.any(np.diff(pts) <= 1e-12):
        return Mesh.uniform(L, mesh.degree if degree is None else degree)
    return Mesh(pts, mesh.degree if degree is None else degree)


# ----------------------------------------------------------------------------------------------
# the boundary value problem


def pack(profile: Profile, period: float, parameter: float) -> np.ndarray:
    """The unknown vector u = [Z.ravel(), T, p]."""
    return np.concatenate((profile.values.ravel(), [float(period), float(parameter)]))


def unpack(mesh: Mesh, u: np.ndarray, n: int) -> tuple[Profile, float, float]:
    return Profile(mesh, u[:-2].reshape(mesh.size, n)), float(u[-2]), float(u[-1])


class PeriodicBVP:
    """eq:BVP for a compiled system as a function of one parameter.

    ``system``: a :class:`roa_cli.system.System` (its other parameters fixed), ``parameter``
    the free one. :meth:`evaluate` returns the collocation residual and phase condition and
    their Jacobian with respect to u = [Z, T, p].
    """

    def __init__(self, system, parameter: str):
        if parameter not in system.spec.parameters:
            raise CollocationError(f"'{parameter}' is not a parameter of the system")
        self.base = system
        self.parameter = parameter
        self.n = system.n
        self.K = system.K
        self._systems: dict[float, object] = {}
        self.evaluations = 0
        #: the parameter is the system's one delay and enters nowhere else: the equations at
        #: any p use the base system's compiled functions with the delay set to p
        self.delay_only = delay_only_parameter(system, parameter)

    def system_at(self, p: float):
        p = float(p)
        hit = self._systems.get(p)
        if hit is None:
            hit = self.base.with_values(**{self.parameter: p})
            if hit.K != self.K:
                raise CollocationError(
                    f"the number of distinct delays changes at {self.parameter} = {p:.10g} "
                    f"({self.K} -> {hit.K}): delays that coincide are not supported on a branch")
            if len(self._systems) > 256:
                self._systems.clear()
            self._systems[p] = hit
        return hit

    def model_at(self, p: float):
        """What the collocation equations read of the system at p (delays, rhs, jac, dparam,
        ddelay): :meth:`system_at`, or, for a :func:`delay_only_parameter`, the base system
        with the delay p (the same numbers without compiling a system for every p)."""
        p = float(p)
        if self.delay_only and math.isfinite(p) and p >= 0.0:
            return _DelayAt(self.base, p)
        return self.system_at(p)

    # -- pieces shared with the monodromy operator -------------------------------------------
    def linear_data(self, mesh: Mesh, profile: Profile, T: float, p: float) -> dict:
        """Everything the collocation equations need at (profile, T, p).

        x (N, n) at the collocation points, dx (N, n) z' there, for each delay k: the
        delayed points s_k = c - tau_k / T (unwrapped, N), their interval and local
        coordinate, basis values and derivatives (N, m + 1), xd (K, N, n), dxd (K, N, n);
        the system at p, f (N, n), A0 (N, n, n), A (K, N, n, n)."""
        system = self.model_at(p)
        m = mesh.degree
        b = mesh.basis
        N = mesh.size
        n = self.n
        Zl = profile.values[mesh.node_index]            # (L, m + 1, n)
        x = np.einsum("qj,ljk->lqk", b.P, Zl).reshape(N, n)
        dx = (np.einsum("qj,ljk->lqk", b.D, Zl) / mesh.h[:, None, None]).reshape(N, n)
        taus = np.asarray(system.delays, dtype=float)
        c = mesh.colloc
        s = c[None, :] - taus[:, None] / T               # (K, N)
        ii, uu = mesh.locate(s.ravel())
        Bs, dBs = b.evaluate(uu)
        ii = ii.reshape(self.K, N)
        Bs = Bs.reshape(self.K, N, m + 1)
        dBs = dBs.reshape(self.K, N, m + 1)
        Zs = profile.values[mesh.node_index[ii]]        # (K, N, m + 1, n)
        xd = np.einsum("knj,knjd->knd", Bs, Zs)
        dxd = np.einsum("knj,knjd->knd", dBs, Zs) / mesh.h[ii][..., None]
        with np.errstate(all="ignore"):
            f = system.rhs(x, xd)
            A0, A = system.jac(x, xd)
        return dict(system=system, x=x, dx=dx, s=s, s_interval=ii, Bs=Bs, dBs=dBs, xd=xd,
                    dxd=dxd, f=f, A0=A0, A=A, taus=taus)

    def evaluate(self, mesh: Mesh, u: np.ndarray, ref: Profile, jacobian: bool = True):
        """(residual (N n + 1,), Jacobian (N n + 1, N n + 2) sparse CSR or None).

        Rows: the collocation equations z'(c) - T f(...) at every collocation point c
        (point-major, state-minor), then the phase condition int <z, ref'> ds."""
        self.evaluations += 1
        n = self.n
        profile, T, p = unpack(mesh, u, n)
        if not (T > 0.0 and math.isfinite(T)):
            raise CollocationError(f"the period must be positive, got {T:.6g}")
        d = self.linear_data(mesh, profile, T, p)
        N = mesh.size
        b = mesh.basis
        R = np.empty(N * n + 1)
        R[:N * n] = (d["dx"] - T * d["f"]).ravel()
        # phase condition: sum over Gauss points of w h <z(c), ref'(c)>
        dref = ref.derivative(mesh.colloc) if ref.mesh is not mesh else _colloc_derivative(ref)
        wq = (mesh.h[:, None] * b.weights[None, :]).ravel()     # (N,)
        R[-1] = float(np.sum(wq[:, None] * d["x"] * dref))
        if not jacobian:
            return R, None
        J = self._jacobian(mesh, d, T, p, dref, wq)
        return R, J

    def _jacobian(self, mesh: Mesh, d: dict, T: float, p: float, dref, wq) -> sp.csr_matrix:
        """The Jacobian of :meth:`evaluate`'s rows. The blocks A0 and A_k enter only where
        they are nonzero at some collocation point (:func:`coupling_entries`): a sparse
        system (a ring of machines) gives a matrix as sparse, and its LU less fill."""
        n, K = self.n, self.K
        N = mesh.size
        m = mesh.degree
        b = mesh.basis
        iv = mesh.colloc_interval
        q = np.tile(np.arange(m), mesh.L)
        Pc = b.P[q]                                       # (N, m + 1)
        Dc = b.D[q] / mesh.h[iv][:, None]
        nodes_c = mesh.node_index[iv]                     # (N, m + 1)
        parts = [derivative_entries(Dc, nodes_c, n),
                 coupling_entries(-T * d["A0"], Pc, nodes_c, n)]
        for k in range(K):
            parts.append(coupling_entries(-T * d["A"][k], d["Bs"][k],
                                          mesh.node_index[d["s_interval"][k]], n))
        # T and p columns
        system = d["system"]
        dtau = system.ddelay(self.parameter) if K else np.zeros(0)
        colT = -d["f"].copy()
        with np.errstate(all="ignore"):
            colp = -T * system.dparam(d["x"], d["xd"], self.parameter)
        for k in range(K):
            Adx = np.einsum("nab,nb->na", d["A"][k], d["dxd"][k])
            colT -= Adx * d["taus"][k] / T
            if dtau[k] != 0.0:
                colp += Adx * dtau[k]
        Nn = N * n
        parts.append((np.arange(Nn), np.full(Nn, Nn), colT.ravel()))
        parts.append((np.arange(Nn), np.full(Nn, Nn + 1), colp.ravel()))
        # phase row: d/dZ[node, b] of sum_c wq <x(c), dref(c)> = sum_c wq P_j(c) dref_b(c)
        ph = (wq[:, None, None] * Pc[:, :, None] * dref[:, None, :])        # (N, m + 1, n)
        parts.append((np.full(ph.size, Nn),
                      (nodes_c[:, :, None] * n + np.arange(n)[None, None, :]).ravel(),
                      ph.ravel()))
        R = np.concatenate([r for r, _, _ in parts])
        C = np.concatenate([c for _, c, _ in parts])
        V = np.concatenate([v for _, _, v in parts])
        return sp.csr_matrix((V, (R, C)), shape=(Nn + 1, Nn + 2))


def derivative_entries(D: np.ndarray, nodes: np.ndarray, n: int):
    """COO entries (rows, cols, values) of z'(c_i) = sum_j D[i, j] z[nodes[i, j]]: row
    i n + a, column nodes[i, j] n + a, value D[i, j], for every state a."""
    rows = np.broadcast_to((np.arange(D.shape[0])[:, None, None] * n
                            + np.arange(n)[None, None, :]), D.shape + (n,))
    cols = nodes[:, :, None] * n + np.arange(n)[None, None, :]
    vals = np.broadcast_to(D[:, :, None], D.shape + (n,))
    return rows.ravel(), cols.ravel(), vals.ravel()


def coupling_entries(M: np.ndarray, B: np.ndarray, nodes: np.ndarray, n: int):
    """COO entries of the term sum_j B[i, j] M[i] z[nodes[i, j]] in the rows of point i:
    row i n + a, column nodes[i, j] n + b, value M[i, a, b] B[i, j]; M (P, n, n), B and
    nodes (P, m + 1). Only the (a, b) where M is nonzero at some point are kept (zeros
    elsewhere are exact: the matrix is the same, its pattern smaller)."""
    a, b = np.nonzero(np.any(M != 0.0, axis=0))
    P = M.shape[0]
    rows = np.broadcast_to((np.arange(P)[:, None] * n + a[None, :])[:, :, None],
                           (P, a.size, B.shape[1]))
    cols = nodes[:, None, :] * n + b[None, :, None]
    vals = M[:, a, b][:, :, None] * B[:, None, :]
    return rows.ravel(), cols.ravel(), vals.ravel()


def delay_only_parameter(system, parameter: str) -> bool:
    """Every delayed term of the rhs is x_i(t - parameter), and the parameter appears nowhere
    else in the rhs, not even through a constant (the tau of the ring and swing studies)."""
    spec = system.spec
    terms = {d for tree in spec.rhs for d in delayed_terms(tree)}
    if not terms or any(d.delay != Sym(parameter) for d in terms):
        return False
    moved = {parameter}                  # the parameter and the constants that depend on it
    for name, tree in spec.constants:
        if symbols(tree) & moved:
            moved.add(name)
    used = set().union(*(symbols(tree) for tree in system.canonical_rhs))
    return not (used & moved)


class _DelayAt:
    """The base system with its one delay, the parameter, set to p (PeriodicBVP.model_at):
    rhs, jac and dparam do not depend on p, d tau / dp = 1."""

    K = 1

    def __init__(self, base, p: float):
        self.base = base
        self.delays = (p,)

    def rhs(self, x, xd):
        return self.base.rhs(x, xd)

    def jac(self, x, xd):
        return self.base.jac(x, xd)

    def dparam(self, x, xd, name):
        return self.base.dparam(x, xd, name)

    def ddelay(self, name):
        return self.base.ddelay(name)


def _colloc_derivative(ref: Profile) -> np.ndarray:
    """ref' at its own collocation points (N, n), without locating them."""
    mesh = ref.mesh
    Zl = ref.values[mesh.node_index]
    return (np.einsum("qj,ljk->lqk", mesh.basis.D, Zl)
            / mesh.h[:, None, None]).reshape(mesh.size, ref.n)


# ----------------------------------------------------------------------------------------------
# conditions and Newton


def weight_vector(mesh: Mesh, n: int, period_weight: float = 1.0,
                  parameter_weight: float = 1.0) -> np.ndarray:
    """Diagonal weights of the inner product <u, v> = int <z_u, z_v> ds + wT T T' + wp p p'
    used for tangents and the pseudo-arclength condition (mesh independent)."""
    return np.concatenate((np.repeat(mesh.weights, n), [period_weight, parameter_weight]))


def fixed_parameter(size: int, value: float) -> tuple[np.ndarray, float]:
    """The condition p = value as a row of the unknowns (size = len(u))."""
    row = np.zeros(size)
    row[-1] = 1.0
    return row, float(value)


def fixed_shifted_parameter(size: int, shift: float, value: float) -> tuple[np.ndarray, float]:
    """The condition p + shift T = value (a T-periodic orbit at p is one at p + j T)."""
    row = np.zeros(size)
    row[-1] = 1.0
    row[-2] = float(shift)
    return row, float(value)


@dataclass
class NewtonResult:
    """The outcome of one Newton solve. ``reason`` says why it stopped ("converged" or the
    failure: singular Jacobian, non-finite values, non-positive period, divergence, too many
    iterations); ``residual`` max|F| at the returned u; ``history`` max|du| per iteration;
    ``factorizations`` how many Jacobians were assembled and factorised; ``factor`` the last
    factorisation (a :func:`factorise` solver, None for least squares), which
    :func:`tangent` can reuse."""

    u: np.ndarray
    ok: bool
    iterations: int
    residual: float
    reason: str
    seconds: float = 0.0
    history: list[float] = field(default_factory=list)
    factorizations: int = 0
    factor: Optional[object] = field(default=None, repr=False)


#: sparse LU options for the collocation matrices: the minimum degree ordering of A^T + A with
#: a weak diagonal preference (SuperLU's symmetric mode) gives about 0.6 of the fill of the
#: default COLAMD ordering on these matrices; partial pivoting still takes over where the
#: diagonal is smaller than DIAG_PIVOT times the column's largest entry
DIAG_PIVOT = 0.01


def factorise(M: sp.spmatrix):
    """The sparse LU of a square matrix M: an object with ``solve(b)`` (SuperLU)."""
    with np.errstate(all="ignore"):
        return spla.splu(sp.csc_matrix(M), permc_spec="MMD_AT_PLUS_A",
                         diag_pivot_thresh=DIAG_PIVOT, options={"SymmetricMode": True})


#: chord Newton (``newton(chord=True)``): a step that shrinks by less than this factor against
#: the one before has the Jacobian re-assembled and re-factorised at the current point
CHORD_RATE = 0.25


def newton(bvp: PeriodicBVP, mesh: Mesh, u0: np.ndarray, ref: Profile,
           conditions: Sequence[tuple[np.ndarray, float]], *, tol: float = STEP_TOL,
           maxit: int = MAXIT, chord: bool = False) -> NewtonResult:
    """Newton on [collocation; phase; conditions] from u0 (see the module docstring).

    ``conditions``: rows c (len(u),) with values v, meaning c . u = v. Square systems are
    solved by sparse LU, overdetermined ones by least squares (dense; meant for small
    problems with an extra condition). ``chord``: keep a factorisation while the steps
    shrink by CHORD_RATE or more (each such step costs one residual and one solve, not an
    assembly and a factorisation); ``maxit`` then counts factorisations, and the steps are at
    most 3 ``maxit``. The divergence and round-off stall tests look at steps taken with a
    fresh Jacobian only."""
    t0 = time.perf_counter()
    u = np.array(u0, dtype=float, copy=True)
    C = np.array([c for c, _ in conditions], dtype=float).reshape(len(conditions), u.size)
    cv = np.array([v for _, v in conditions], dtype=float)
    rows = mesh.size * bvp.n + 1 + len(conditions)
    if rows < u.size:
        raise CollocationError(f"{rows} equations for {u.size} unknowns: add a condition")
    history: list[float] = []
    fresh_steps: list[float] = []
    reason = f"no convergence in {maxit} iterations"
    ok = False
    F = solver = None
    factorizations = 0
    refresh = True
    for it in range(1, (3 * maxit if chord else maxit) + 1):
        if refresh and factorizations >= maxit:
            break
        try:
            R, J = bvp.evaluate(mesh, u, ref, jacobian=refresh)
        except CollocationError as exc:
            reason = str(exc)
            break
        except RoaError as exc:          # the parameter left where the system is defined
            reason = f"the system cannot be evaluated: {exc}"
            break
        F = np.concatenate((R, C @ u - cv))
        if not np.all(np.isfinite(F)) or (refresh and not np.all(np.isfinite(J.data))):
            reason = "non-finite residual or Jacobian"
            break
        if refresh:
            factorizations += 1
            try:
                solver = _newton_solver(J, C, rows == u.size)
            except RuntimeError as exc:
                reason = f"singular Jacobian ({exc})"
                break
        with np.errstate(all="ignore"):
            du = solver.solve(-F)
        if not np.all(np.isfinite(du)):
            reason = "singular Jacobian (non-finite Newton step)"
            break
        step = float(np.max(np.abs(du)))
        fresh = refresh
        refresh = not chord or (bool(history) and step > CHORD_RATE * history[-1])
        history.append(step)
        u += du
        if u[-2] <= 0.0:
            reason = f"the period became non-positive ({u[-2]:.3g})"
            break
        scale = 1.0 + float(np.max(np.abs(u)))
        if step <= tol * scale:
            ok = True
            reason = "converged"
            break
        if not fresh:
            continue
        fresh_steps.append(step)
        if len(fresh_steps) >= 3 and step <= STALL_TOL * scale and step > 0.5 * fresh_steps[-2]:
            ok = True                 # stagnation at the round-off level of a stiff problem
            reason = "converged (round-off)"
            break
        if len(fresh_steps) >= 3 and step > 2.0 * history[0] and step > fresh_steps[-2]:
            reason = f"diverging (Newton step grew from {history[0]:.3g} to {step:.3g})"
            break
    ok, residual, reason = _final_residual(bvp, mesh, u, ref, C, cv, ok=ok, reason=reason, F=F)
    return NewtonResult(u=u, ok=ok, iterations=len(history), residual=residual, reason=reason,
                        seconds=time.perf_counter() - t0, history=history,
                        factorizations=factorizations,
                        factor=solver if isinstance(solver, spla.SuperLU) else None)


class _LeastSquares:
    """The least-squares solve of an overdetermined Newton system (dense)."""

    def __init__(self, M: np.ndarray):
        self.M = M

    def solve(self, b: np.ndarray) -> np.ndarray:
        return np.linalg.lstsq(self.M, b, rcond=None)[0]


def _newton_solver(J: sp.spmatrix, C: np.ndarray, square: bool):
    """A solver of [J; C] du = b: the sparse LU if square, else least squares."""
    Jf = sp.vstack([J, sp.csr_matrix(C)], format="csc")
    return factorise(Jf) if square else _LeastSquares(Jf.toarray())


def _final_residual(bvp, mesh, u, ref, C, cv, *, ok, reason, F):
    """(ok, max|F|, reason) at the end of :func:`newton`: a converged u must have a small
    residual (a least-squares iteration can stall where |F| is smallest but not 0)."""
    residual = math.inf
    if ok:
        try:
            R, _ = bvp.evaluate(mesh, u, ref, jacobian=False)
            residual = float(np.max(np.abs(np.concatenate((R, C @ u - cv)))))
        except RoaError:
            ok, reason = False, "the system cannot be evaluated at the converged point"
        else:
            if not residual <= RES_TOL * (1.0 + float(np.max(np.abs(u)))):
                ok = False
                reason = (f"the iteration stalled at residual {residual:.3g} (a least-squares "
                          f"minimum that is no solution: inconsistent conditions or a start "
                          f"too far away)")
    elif F is not None:
        residual = float(np.max(np.abs(F)))
    return ok, residual, reason


def tangent(bvp: PeriodicBVP, mesh: Mesh, u: np.ndarray, ref: Profile,
            previous: np.ndarray, weights: np.ndarray, factor=None) -> np.ndarray:
    """The unit tangent (weighted norm) of the branch at u: J t = 0 (collocation and phase
    rows), <previous, t>_W = 1, so it points the way the branch was going.

    ``factor``: the last factorisation of a Newton solve that ended at u (NewtonResult);
    the tangent system differs from that one's matrix by a few rows and by the small step
    since, so GMRES preconditioned with it solves it in a few iterations
    (:func:`preconditioned_solve`); a fresh LU where it does not."""
    _, J = bvp.evaluate(mesh, u, ref)
    row = sp.csr_matrix((previous * weights)[None, :])
    M = sp.vstack([J, row], format="csr")
    rhs = np.zeros(M.shape[0])
    rhs[-1] = 1.0
    t = None if factor is None else preconditioned_solve(M, rhs, factor)
    if t is None:
        try:
            lu = factorise(M)
        except RuntimeError as exc:
            raise CollocationError(f"singular Jacobian while computing the branch tangent "
                                   f"({exc})") from None
        with np.errstate(all="ignore"):
            t = lu.solve(rhs)
    if not np.all(np.isfinite(t)):
        raise CollocationError("singular Jacobian while computing the branch tangent")
    return t / math.sqrt(float(t @ (weights * t)))


#: :func:`preconditioned_solve` accepts x when max|M x - b| <= KRYLOV_TOL ||M||_inf max|x|
#: (what a direct sparse LU leaves, with a margin of about 100)
KRYLOV_TOL = 1.0e-14
#: GMRES iterations it allows
KRYLOV_MAXIT = 30


def preconditioned_solve(M: sp.spmatrix, b: np.ndarray, factor) -> Optional[np.ndarray]:
    """M x = b by GMRES with the preconditioner ``factor.solve`` (the LU of a nearby matrix)
    on the right, M P^-1 y = b, x = P^-1 y (GMRES then minimises the true residual; scipy's
    left-preconditioned form stalls near 1e-11 here), or None if the residual does not reach
    KRYLOV_TOL in KRYLOV_MAXIT iterations."""
    norm_M = float(abs(M).sum(axis=1).max())
    if not (norm_M > 0.0 and math.isfinite(norm_M)):
        return None
    MP = spla.LinearOperator(M.shape, matvec=lambda v: M @ factor.solve(v), dtype=float)
    with np.errstate(all="ignore"):
        y, _ = spla.gmres(MP, b, rtol=1e-15, atol=0.0, restart=KRYLOV_MAXIT,
                          maxiter=1)
        x = factor.solve(y)
    if not np.all(np.isfinite(x)):
        return None
    err = float(np.max(np.abs(M @ x - b)))
    return x if err <= KRYLOV_TOL * norm_M * float(np.max(np.abs(x))) else None
