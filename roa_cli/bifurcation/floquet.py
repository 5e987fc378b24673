"""Floquet multipliers of a periodic orbit from a discretised monodromy operator.

Along a T-periodic orbit z (normalised time s in [0, 1]) the variational equation is

    y'(s) = T ( A0(s) y(s) + sum_k A_k(s) y(s - tau_k / T) ),

A0(s) = df/dx(t), A_k(s) = df/dx(t - tau_k) evaluated on the orbit. Its monodromy operator
maps the state y_0 (the segment of y on [-r, 0], r = tau_max / T, possibly several periods
long) to the state y_1 one period later. Its nonzero eigenvalues are the Floquet multipliers;
one of them is 1 (the trivial multiplier, the orbit's own time shift), and its distance from 1
measures the accuracy of the discretisation. Stability: every other multiplier inside the
unit circle.

The discretisation is the collocation of :mod:`roa_cli.bifurcation.collocation` on the
extended interval [-J, 1], J = ceil(r), whose mesh is the orbit's mesh repeated on every
period (as in DDE-BIFTOOL): the nodes on [-J, 0] (cut to the interval that contains -r) are
the history, the collocation equations on [0, 1] give the nodes on (0, 1] by a sparse solve,
and M maps the history to the history shifted by one period. M is formed as a dense matrix and
all its eigenvalues are computed when it is small (at most ``dense_max`` rows), otherwise the
``count`` largest in modulus come from ARPACK with M applied through the sparse LU.

Shapes: multipliers (M,) complex, sorted by decreasing modulus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from roa_cli.bifurcation.collocation import (Mesh, PeriodicBVP, coupling_entries,
                                             derivative_entries, unpack)
from roa_cli.errors import RoaError

#: largest monodromy matrix whose full spectrum is computed densely
DENSE_MAX = 200
#: multipliers asked from ARPACK for larger ones
COUNT = 16
#: |mu| > 1 + UNSTABLE_TOL counts as unstable (the trivial multiplier excluded)
UNSTABLE_TOL = 1.0e-6


class FloquetError(RoaError):
    """The monodromy operator could not be formed or its eigenvalues not computed."""


@dataclass(frozen=True)
class Multipliers:
    """Floquet multipliers of one orbit.

    ``values`` (M,) complex, by decreasing modulus (all of the discretisation, or the
    ``count`` largest); ``trivial`` the index of the one taken for the trivial multiplier
    (nearest to 1); ``trivial_error`` = |mu_trivial - 1|; ``size`` the order of the
    discretised operator; ``method`` "dense" or "arpack".
    """

    values: np.ndarray
    trivial: int
    size: int
    method: str

    @property
    def trivial_error(self) -> float:
        return float(abs(self.values[self.trivial] - 1.0))

    def nontrivial(self) -> np.ndarray:
        return np.delete(self.values, self.trivial)

    def unstable_count(self, tol: float = UNSTABLE_TOL) -> int:
        """Multipliers with |mu| > 1 + tol, the trivial one excluded."""
        return int(np.sum(np.abs(self.nontrivial()) > 1.0 + tol))

    @property
    def stable(self) -> bool:
        return self.unstable_count() == 0

    def leading(self, count: int = 8) -> np.ndarray:
        """The ``count`` largest nontrivial multipliers."""
        return self.nontrivial()[:count]


def monodromy_parts(bvp: PeriodicBVP, mesh: Mesh, u: np.ndarray):
    """The collocation of the variational equation on [-J, 1]: (B_new, B_hist, e0, J).

    Columns of B_hist: the history nodes e0 .. J N of the extended mesh (times n), of B_new
    the nodes J N + 1 .. (J + 1) N; rows: the N n collocation equations on [0, 1]."""
    n = bvp.n
    profile, T, p = unpack(mesh, u, n)
    d = bvp.linear_data(mesh, profile, T, p)
    N, m = mesh.size, mesh.degree
    b = mesh.basis
    taus = d["taus"]
    r = float(taus.max()) / T if taus.size else 0.0
    J = max(1, int(math.ceil(r - 1e-12)))
    iv = mesh.colloc_interval
    q = np.tile(np.arange(m), mesh.L)
    local = iv[:, None] * m + np.arange(m + 1)[None, :]          # unwrapped, 0 .. N
    own_e = J * N + local                                          # extended node numbers
    Pc, Dc = b.P[q], b.D[q] / mesh.h[iv][:, None]
    # entries with columns e n + b in extended node numbers e (shifted to e0 below)
    parts = [derivative_entries(Dc, own_e, n),
             coupling_entries(-T * d["A0"], Pc, own_e, n)]
    lowest = [int(own_e.min())]
    for k in range(taus.size):
        s = d["s"][k]                                              # c - tau_k / T, >= -r
        copy = np.floor(s)
        i, _ = mesh.locate(s - copy)
        e = (copy.astype(int) + J)[:, None] * N + i[:, None] * m + np.arange(m + 1)[None, :]
        lowest.append(int(e.min()))
        parts.append(coupling_entries(-T * d["A"][k], d["Bs"][k], e, n))
    rows = np.concatenate([r for r, _, _ in parts])
    ecols = np.concatenate([c for _, c, _ in parts])
    vals = np.concatenate([v for _, _, v in parts])
    if min(lowest) < 0:
        raise FloquetError("a delayed point lies before the extended mesh")
    e0 = min(min(lowest), J * N)
    cols = ecols - e0 * n
    width = ((J + 1) * N - e0 + 1) * n
    B = sp.csc_matrix((vals, (rows, cols)), shape=(N * n, width))
    split = (J * N - e0 + 1) * n
    return B[:, split:], B[:, :split], e0, J


def multipliers(bvp: PeriodicBVP, mesh: Mesh, u: np.ndarray, *, dense_max: int = DENSE_MAX,
                count: int = COUNT) -> Multipliers:
    """The Floquet multipliers of the orbit u (see the module docstring)."""
    n = bvp.n
    B_new, B_hist, e0, J = monodromy_parts(bvp, mesh, u)
    N = mesh.size
    S = B_hist.shape[1]                       # n (J N - e0 + 1)
    if not (np.all(np.isfinite(B_new.data)) and np.all(np.isfinite(B_hist.data))):
        raise FloquetError("non-finite entries in the variational equation")
    try:
        # in node order B_new is block lower triangular (a delayed point lies before its
        # collocation point): the natural ordering keeps the LU's fill inside those blocks
        lu = spla.splu(B_new.tocsc(), permc_spec="NATURAL", diag_pivot_thresh=0.01)
    except RuntimeError as exc:
        raise FloquetError(f"singular collocation matrix of the variational equation ({exc})")
    # the new state at history node e (e0 <= e <= J N) is the old one at e + N if e + N <= J N,
    # else the freshly computed node e + N; history node numbers relative to e0
    hist_nodes = np.arange(e0, J * N + 1)
    src = hist_nodes + N
    shifted = src <= J * N
    fresh_pos = src[~shifted] - (J * N + 1)   # index among the N new nodes
    sh_rows = (np.flatnonzero(shifted)[:, None] * n + np.arange(n)[None, :]).ravel()
    sh_cols = ((src[shifted] - e0)[:, None] * n + np.arange(n)[None, :]).ravel()
    fr_rows = (np.flatnonzero(~shifted)[:, None] * n + np.arange(n)[None, :]).ravel()
    fr_src = (fresh_pos[:, None] * n + np.arange(n)[None, :]).ravel()

    if S <= dense_max:
        M = np.zeros((S, S))
        M[sh_rows, sh_cols] = 1.0
        with np.errstate(all="ignore"):
            X = lu.solve(-B_hist.toarray())               # (N n, S)
        M[fr_rows] = X[fr_src]
        if not np.all(np.isfinite(M)):
            raise FloquetError("non-finite monodromy matrix")
        mu = np.linalg.eigvals(M)
        method = "dense"
    else:
        def matvec(v):
            v = np.asarray(v).ravel()
            out = np.empty(S, dtype=np.result_type(v, float))
            out[sh_rows] = v[sh_cols]
            y = lu.solve(-(B_hist @ v.real)) + (1j * lu.solve(-(B_hist @ v.imag))
                                                if np.iscomplexobj(v) else 0.0)
            out[fr_rows] = y[fr_src]
            return out

        op = spla.LinearOperator((S, S), matvec=matvec, dtype=float)
        k = min(count, S - 2)
        try:
            # a fixed start vector (ARPACK's default is random): the same orbit gives the
            # same multipliers in every run, so a resumed `roa bifurcate` ends bit for bit
            v0 = np.random.default_rng(0).standard_normal(S)
            mu = spla.eigs(op, k=k, which="LM", return_eigenvectors=False, tol=1e-12,
                           maxiter=5000, v0=v0)
        except spla.ArpackNoConvergence as exc:
            mu = exc.eigenvalues
            if mu.size == 0:
                raise FloquetError("ARPACK did not converge on the monodromy operator") from None
        method = "arpack"
    mu = np.asarray(mu, dtype=complex)
    order = np.lexsort((-mu.imag, -np.abs(mu)))
    mu = mu[order]
    trivial = int(np.argmin(np.abs(mu - 1.0)))
    return Multipliers(values=mu, trivial=trivial, size=S, method=method)
