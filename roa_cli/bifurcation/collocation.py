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
  a fixed value p + j T, an amplitude condition), given as rows by the caller.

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

    # -- pieces shared with the monodromy operator -------------------------------------------
    def linear_data(self, mesh: Mesh, profile: Profile, T: float, p: float) -> dict:
        """Everything the collocation equations need at (profile, T, p).

        x (N, n) at the collocation points, dx (N, n) z' there, for each delay k: the
        delayed points s_k = c - tau_k / T (unwrapped, N), their interval and local
        coordinate, basis values and derivatives (N, m + 1), xd (K, N, n), dxd (K, N, n);
        the system at p, f (N, n), A0 (N, n, n), A (K, N, n, n)."""
        system = self.system_at(p)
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
        n, K = self.n, self.K
        N = mesh.size
        m = mesh.degree
        b = mesh.basis
        iv = mesh.colloc_interval
        q = np.tile(np.arange(m), mesh.L)
        Pc = b.P[q]                                       # (N, m + 1)
        Dc = b.D[q] / mesh.h[iv][:, None]
        nodes_c = mesh.node_index[iv]                     # (N, m + 1)
        eye = np.eye(n)
        rows_base = (np.arange(N)[:, None] * n + np.arange(n)[None, :])    # (N, n)

        # own block: D_j delta_ab - T A0_ab P_j, entries (N, a, j, b)
        own = Dc[:, None, :, None] * eye[None, :, None, :] \
            - T * d["A0"][:, :, None, :] * Pc[:, None, :, None]
        rows = [np.broadcast_to(rows_base[:, :, None, None], own.shape)]
        cols = [np.broadcast_to(nodes_c[:, None, :, None] * n + np.arange(n)[None, None, None, :],
                                own.shape)]
        vals = [own]
        for k in range(K):
            blk = -T * d["A"][k][:, :, None, :] * d["Bs"][k][:, None, :, None]
            nodes_s = mesh.node_index[d["s_interval"][k]]
            rows.append(np.broadcast_to(rows_base[:, :, None, None], blk.shape))
            cols.append(np.broadcast_to(nodes_s[:, None, :, None] * n
                                        + np.arange(n)[None, None, None, :], blk.shape))
            vals.append(blk)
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
        rows.append(np.arange(Nn))
        cols.append(np.full(Nn, Nn))
        vals.append(colT.ravel())
        rows.append(np.arange(Nn))
        cols.append(np.full(Nn, Nn + 1))
        vals.append(colp.ravel())
        # phase row: d/dZ[node, b] of sum_c wq <x(c), dref(c)> = sum_c wq P_j(c) dref_b(c)
        ph = (wq[:, None, None] * Pc[:, :, None] * dref[:, None, :])        # (N, m + 1, n)
        rows.append(np.full(ph.size, Nn))
        cols.append((nodes_c[:, :, None] * n + np.arange(n)[None, None, :]).ravel())
        vals.append(ph.ravel())
        R = np.concatenate([np.asarray(r).ravel() for r in rows])
        C = np.concatenate([np.asarray(c).ravel() for c in cols])
        V = np.concatenate([np.asarray(v).ravel() for v in vals])
        return sp.csr_matrix((V, (R, C)), shape=(Nn + 1, Nn + 2))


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


def fixed_value(mesh: Mesh, n: int, state: int, value: float, phase: float = 0.0):
    """The condition z_state(phase) = value (phase on a mesh point)."""
    i, u = mesh.locate(np.array([phase]))
    B, _ = mesh.basis.evaluate(u)
    row = np.zeros(mesh.size * n + 2)
    for j, node in enumerate(mesh.node_index[i[0]]):
        row[node * n + state] += B[0, j]
    return row, float(value)


@dataclass
class NewtonResult:
    """The outcome of one Newton solve. ``reason`` says why it stopped ("converged" or the
    failure: singular Jacobian, non-finite values, non-positive period, divergence, too many
    iterations); ``residual`` max|F| at the returned u; ``history`` max|du| per iteration."""

    u: np.ndarray
    ok: bool
    iterations: int
    residual: float
    reason: str
    seconds: float = 0.0
    history: list[float] = field(default_factory=list)


def newton(bvp: PeriodicBVP, mesh: Mesh, u0: np.ndarray, ref: Profile,
           conditions: Sequence[tuple[np.ndarray, float]], *, tol: float = STEP_TOL,
           maxit: int = MAXIT) -> NewtonResult:
    """Newton on [collocation; phase; conditions] from u0 (see the module docstring).

    ``conditions``: rows c (len(u),) with values v, meaning c . u = v. Square systems are
    solved by sparse LU, overdetermined ones by least squares (dense; meant for small
    problems with an extra condition)."""
    t0 = time.perf_counter()
    u = np.array(u0, dtype=float, copy=True)
    C = np.array([c for c, _ in conditions], dtype=float).reshape(len(conditions), u.size)
    cv = np.array([v for _, v in conditions], dtype=float)
    rows = mesh.size * bvp.n + 1 + len(conditions)
    if rows < u.size:
        raise CollocationError(f"{rows} equations for {u.size} unknowns: add a condition")
    history: list[float] = []
    reason = f"no convergence in {maxit} iterations"
    ok = False
    F = None
    for it in range(1, maxit + 1):
        try:
            R, J = bvp.evaluate(mesh, u, ref)
        except CollocationError as exc:
            reason = str(exc)
            break
        except RoaError as exc:          # the parameter left where the system is defined
            reason = f"the system cannot be evaluated: {exc}"
            break
        F = np.concatenate((R, C @ u - cv))
        if not np.all(np.isfinite(F)) or not np.all(np.isfinite(J.data)):
            reason = "non-finite residual or Jacobian"
            break
        Jf = sp.vstack([J, sp.csr_matrix(C)], format="csc")
        try:
            if rows == u.size:
                with np.errstate(all="ignore"):
                    du = spla.splu(Jf).solve(-F)
            else:
                du = np.linalg.lstsq(Jf.toarray(), -F, rcond=None)[0]
        except RuntimeError as exc:
            reason = f"singular Jacobian ({exc})"
            break
        if not np.all(np.isfinite(du)):
            reason = "singular Jacobian (non-finite Newton step)"
            break
        step = float(np.max(np.abs(du)))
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
        if it >= 3 and step <= STALL_TOL * scale and step > 0.5 * history[-2]:
            ok = True                 # stagnation at the round-off level of a stiff problem
            reason = "converged (round-off)"
            break
        if it >= 3 and step > 2.0 * history[0] and step > history[-2]:
            reason = f"diverging (Newton step grew from {history[0]:.3g} to {step:.3g})"
            break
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
    return NewtonResult(u=u, ok=ok, iterations=len(history), residual=residual, reason=reason,
                        seconds=time.perf_counter() - t0, history=history)


def tangent(bvp: PeriodicBVP, mesh: Mesh, u: np.ndarray, ref: Profile,
            previous: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The unit tangent (weighted norm) of the branch at u: J t = 0 (collocation and phase
    rows), <previous, t>_W = 1, so it points the way the branch was going."""
    _, J = bvp.evaluate(mesh, u, ref)
    row = sp.csr_matrix((previous * weights)[None, :])
    M = sp.vstack([J, row], format="csc")
    rhs = np.zeros(M.shape[0])
    rhs[-1] = 1.0
    with np.errstate(all="ignore"):
        t = spla.splu(M).solve(rhs)
    if not np.all(np.isfinite(t)):
        raise CollocationError("singular Jacobian while computing the branch tangent")
    return t / math.sqrt(float(t @ (weights * t)))
