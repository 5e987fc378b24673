"""Characteristic roots of a linear DDE with constant discrete delays (sec:BifApproach).

The linearisation at an equilibrium is x'(t) = A0 x(t) + sum_k A_k x(t - tau_k); its
characteristic matrix is

    Delta(lambda) = lambda I - A0 - sum_k A_k exp(-lambda tau_k),

and its characteristic roots (the spectrum of the infinitesimal generator) are the zeros of
det Delta. The rightmost roots are found in two stages:

1. Chebyshev pseudospectral discretisation of the infinitesimal generator on [-tau_max, 0]
   (Breda, Maset and Vermiglio, SIAM J. Sci. Comput. 27 (2005); the default of DDE-BIFTOOL):
   N + 1 Chebyshev extremal nodes theta_0 = 0 > ... > theta_N = -tau_max, the derivative
   d/dtheta by the Chebyshev differentiation matrix on rows 1..N and the DDE itself on row 0
   (the delayed values by barycentric interpolation). N is chosen from the delays and the wanted
   region Re(lambda) >= r_min: every root there satisfies |lambda| <= rho(r_min) =
   ||A0|| + sum_k ||A_k|| exp(-r_min tau_k), and exp(lambda theta) with |lambda| <= rho is
   resolved on [-tau_max, 0] once N exceeds about rho tau_max / 2 (see :func:`degree_for`).
2. Newton refinement of each eigenvalue in the region on det Delta(lambda) = 0, by the
   scale-free step 1 / trace(Delta^-1 Delta') (:func:`newton_correction`). A root is kept only
   if Newton converges close to where it started, its last correction is below
   :data:`RESIDUAL_TOL` and the null vector of Delta there has a small backward error;
   eigenvalues of the discretisation that approximate no root (spurious ones) are discarded and
   reported as such. (The backward error alone does not tell them apart: where
   exp(-lambda tau) is huge, Delta can be numerically singular far from any root.)

A linearisation without delayed terms (every tau_k = 0, or every A_k = 0) is an ODE with
exactly n roots, the eigenvalues of A0 + sum_k A_k; it is handled as such, not discretised.

Shapes: A0 (n, n), A (K, n, n), taus (K,); roots are complex arrays sorted by decreasing real
part (then decreasing imaginary part).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from roa_cli.errors import RoaError

log = logging.getLogger(__name__)

#: largest generator matrix (rows) the pseudospectral method builds by default
MAX_GENERATOR_SIZE = 400
#: how often :func:`rightmost_roots` widens the region to the left
WIDENINGS = 8
#: smallest Chebyshev degree used
MIN_DEGREE = 8
#: Newton: relative step size below which a root counts as converged
NEWTON_TOL = 1.0e-13
#: Newton iterations per root (linear convergence at multiple roots needs a few dozen)
NEWTON_MAXIT = 60
#: largest Newton correction |det Delta / det Delta'| / (1 + |lambda|) of a kept root
RESIDUAL_TOL = 1.0e-10
#: largest backward error ||Delta v|| / (scale ||v||) of a kept root's null vector
BACKWARD_TOL = 1.0e-8
#: relative distance below which two refined roots are the same root
SAME_ROOT_TOL = 1.0e-7
#: largest distance |lambda - mu| / (1 + |mu|) between a kept root and its discretised eigenvalue
MOVE_TOL = 1.0e-2

_EPS = float(np.finfo(float).eps)


class RootError(RoaError):
    """Characteristic roots that cannot be computed as asked (bad matrices, sizes)."""


@dataclass(frozen=True)
class LinearDDE:
    """x'(t) = A0 x(t) + sum_k A[k] x(t - taus[k]); A0 (n, n), A (K, n, n), taus (K,)."""

    A0: np.ndarray
    A: np.ndarray
    taus: np.ndarray

    def __post_init__(self):
        A0 = np.asarray(self.A0, dtype=float)
        n = A0.shape[0] if A0.ndim == 2 else -1
        if A0.ndim != 2 or A0.shape != (n, n) or n < 1:
            raise RootError(f"A0 must be a square matrix, got shape {A0.shape}")
        A = np.asarray(self.A, dtype=float).reshape(-1, n, n)
        taus = np.asarray(self.taus, dtype=float).reshape(-1)
        if A.shape[0] != taus.shape[0]:
            raise RootError(f"{A.shape[0]} delayed matrices but {taus.shape[0]} delays")
        if not (np.all(np.isfinite(A0)) and np.all(np.isfinite(A)) and np.all(np.isfinite(taus))):
            raise RootError("the linearisation has non-finite entries")
        if np.any(taus < 0):
            raise RootError(f"negative delay in {taus.tolist()}")
        object.__setattr__(self, "A0", A0)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "taus", taus)
        object.__setattr__(self, "_norms", (float(np.linalg.norm(A0, 2)),
                                            tuple(float(np.linalg.norm(a, 2)) for a in A)))

    @property
    def n(self) -> int:
        return self.A0.shape[0]

    @property
    def tau_max(self) -> float:
        return float(self.taus.max()) if self.taus.size else 0.0

    def reduced(self) -> "LinearDDE":
        """The same equation with zero delays folded into A0 and zero matrices dropped."""
        A0 = self.A0.copy()
        keep = []
        for k in range(self.taus.size):
            if self.taus[k] == 0.0:
                A0 += self.A[k]
            elif np.any(self.A[k] != 0.0):
                keep.append(k)
        return LinearDDE(A0, self.A[keep].reshape(-1, self.n, self.n), self.taus[keep])

    @property
    def is_ode(self) -> bool:
        """No delayed term acts: finitely many roots, those of A0 + sum A_k."""
        return all(t == 0.0 or not np.any(a != 0.0) for t, a in zip(self.taus, self.A))

    def ode_matrix(self) -> np.ndarray:
        """A0 + sum_k A_k (the Jacobian of the delay-free system)."""
        return self.A0 + self.A.sum(axis=0)

    def char_matrix(self, lam: complex) -> np.ndarray:
        """Delta(lambda) = lambda I - A0 - sum_k A_k exp(-lambda tau_k), shape (n, n)."""
        lam = complex(lam)
        out = lam * np.eye(self.n, dtype=complex) - self.A0
        for tau, a in zip(self.taus, self.A):
            out -= a * np.exp(-lam * tau)
        return out

    def char_matrix_dlam(self, lam: complex) -> np.ndarray:
        """d Delta / d lambda = I + sum_k tau_k A_k exp(-lambda tau_k), shape (n, n)."""
        lam = complex(lam)
        out = np.eye(self.n, dtype=complex)
        for tau, a in zip(self.taus, self.A):
            out += tau * a * np.exp(-lam * tau)
        return out

    def scale(self, lam: complex) -> float:
        """|lambda| + ||A0|| + sum_k ||A_k|| |exp(-lambda tau_k)| (backward error weight)."""
        lam = complex(lam)
        s = abs(lam) + self._norms[0]
        for tau, a_norm in zip(self.taus, self._norms[1]):
            s += a_norm * math.exp(min(-lam.real * tau, 700.0))
        return float(s)

    def modulus_bound(self, r_min: float) -> float:
        """rho(r_min): every root with Re(lambda) >= r_min has |lambda| <= rho.

        From lambda v = A0 v + sum_k A_k exp(-lambda tau_k) v with ||v|| = 1. Infinite when the
        bound overflows.
        """
        rho = self._norms[0]
        for tau, a_norm in zip(self.taus, self._norms[1]):
            expo = -r_min * tau
            if expo > 700.0:
                return math.inf
            rho += a_norm * math.exp(expo)
        return rho


@dataclass(frozen=True)
class RootSet:
    """Characteristic roots with Re >= r_min, refined and filtered.

    ``roots`` (R,) complex, sorted by decreasing real part; ``multiplicity`` (R,) how many
    eigenvalues of the discretisation converged to each root (the algebraic multiplicity when
    the discretisation is fine enough); ``residual`` (R,) |Newton correction| on det Delta at
    each root (its estimated distance to the exact root); ``vectors`` (R, n)
    right null vectors of Delta (unit norm); ``discarded`` eigenvalues of the discretisation
    in the region that approximate no root; ``degree`` the Chebyshev degree N (0 for an ODE);
    ``complete_above``: N is what :func:`degree_for` asks for the region Re >= complete_above
    (no root there missed, to the heuristic's confidence; -inf for an ODE, +inf when N covers
    no region); ``complete``: that region contains the whole of Re >= r_min. Every root
    reported is Newton-verified, complete or not.
    """

    roots: np.ndarray
    multiplicity: np.ndarray
    residual: np.ndarray
    vectors: np.ndarray
    discarded: np.ndarray
    r_min: float
    degree: int
    complete_above: float
    raw: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, complex))

    @property
    def complete(self) -> bool:
        return self.complete_above <= self.r_min

    def unstable_count(self, threshold: float = 0.0) -> int:
        """Roots with Re(lambda) > threshold, counted with multiplicity."""
        return int(self.multiplicity[self.roots.real > threshold].sum())

    def rightmost(self, count: int) -> np.ndarray:
        """The ``count`` rightmost roots (with conjugates adjacent), shape (<= count,)."""
        return self.roots[:count]


# --------------------------------------------------------------------------- discretisation

def chebyshev(N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chebyshev extremal nodes x_j = cos(j pi / N) on [-1, 1], their differentiation matrix
    (N+1, N+1) and barycentric weights (N+1,)."""
    if N < 1:
        raise RootError(f"Chebyshev degree must be >= 1, got {N}")
    j = np.arange(N + 1)
    x = np.cos(np.pi * j / N)
    c = np.where((j == 0) | (j == N), 2.0, 1.0) * (-1.0) ** j
    dx = x[:, None] - x[None, :]
    D = np.outer(c, 1.0 / c) / (dx + np.eye(N + 1))
    D -= np.diag(D.sum(axis=1))
    w = (-1.0) ** j * np.where((j == 0) | (j == N), 0.5, 1.0)
    return x, D, w


def interpolation_row(x: np.ndarray, w: np.ndarray, t: float) -> np.ndarray:
    """Lagrange basis values l_j(t) of the nodes x (barycentric form), shape (N+1,)."""
    d = t - x
    hit = np.flatnonzero(np.abs(d) <= 1e-15 * (1.0 + abs(t)))
    if hit.size:
        row = np.zeros_like(x)
        row[hit[0]] = 1.0
        return row
    q = w / d
    return q / q.sum()


def generator_matrix(lin: LinearDDE, N: int) -> np.ndarray:
    """The pseudospectral discretisation of the infinitesimal generator, (n(N+1), n(N+1)).

    Unknowns: u_j ~ phi(theta_j), theta_j = tau_max (x_j - 1) / 2, j = 0..N (theta_0 = 0).
    Block row 0: A0 u_0 + sum_k A_k sum_j l_j(-tau_k) u_j; block rows j >= 1: (D u)_j.
    """
    n, tm = lin.n, lin.tau_max
    if tm <= 0.0:
        raise RootError("the pseudospectral discretisation needs a positive delay")
    x, D, w = chebyshev(N)
    M = np.kron((2.0 / tm) * D, np.eye(n))
    M[:n, :] = 0.0
    M[:n, :n] = lin.A0
    for tau, a in zip(lin.taus, lin.A):
        row = interpolation_row(x, w, 1.0 - 2.0 * tau / tm)
        M[:n, :] += np.kron(row[None, :], a)
    return M


def degree_for(lin: LinearDDE, r_min: float) -> float:
    """Chebyshev degree that resolves every root with Re >= r_min (may be inf).

    The eigenfunctions exp(lambda theta) on [-tau_max, 0] have |lambda| tau_max / 2 <=
    c = rho(r_min) tau_max / 2 (:meth:`LinearDDE.modulus_bound`); their Chebyshev coefficients
    decay super-geometrically beyond degree c, so N = 1.5 c + 12 leaves a margin for 1e-6
    accurate eigenvalues, which Newton then refines to full precision.
    """
    rho = lin.modulus_bound(r_min)
    return 1.5 * rho * lin.tau_max / 2.0 + 12.0


def region_for_degree(lin: LinearDDE, N: int) -> float:
    """The largest region Re >= r that degree N resolves by :func:`degree_for` (+inf if none,
    -inf for an ODE)."""
    if lin.is_ode:
        return -math.inf
    if degree_for(lin, 0.0) > N:
        return math.inf
    lo, hi = -1.0, 0.0
    while degree_for(lin, lo) <= N:
        lo, hi = 2.0 * lo, lo
        if lo < -1e6:
            return -math.inf
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if degree_for(lin, mid) <= N:
            hi = mid
        else:
            lo = mid
    return hi


def max_degree(n: int, max_size: int = MAX_GENERATOR_SIZE) -> int:
    return max(MIN_DEGREE, max_size // n - 1)


# --------------------------------------------------------------------------- Newton

def newton_correction(lin: LinearDDE, lam: complex) -> complex:
    """det Delta(lam) / (d/dlam det Delta(lam)) = 1 / trace(Delta^-1 Delta').

    The Newton step on det Delta, independent of how det is scaled: near a simple root it is
    the distance to the root, near a root of multiplicity m about 1/m of it. 0 where Delta is
    exactly singular; inf where trace(Delta^-1 Delta') vanishes.
    """
    Dl = lin.char_matrix(lam)
    try:
        X = np.linalg.solve(Dl, lin.char_matrix_dlam(lam))
    except np.linalg.LinAlgError:
        return 0.0j
    t = complex(np.trace(X))
    if not np.isfinite(t):
        return 0.0j if not np.all(np.isfinite(X)) and np.all(np.isfinite(Dl)) else complex(math.inf)
    return complex(math.inf) if t == 0.0 else 1.0 / t


def null_vector(lin: LinearDDE, lam: complex) -> tuple[np.ndarray, float]:
    """Unit right null vector v of Delta(lam) (smallest singular vector) and the backward error
    ||Delta(lam) v|| / scale(lam)."""
    Dl = lin.char_matrix(lam)
    _, sv, vh = np.linalg.svd(Dl)
    v = vh[-1].conj()
    return v, float(np.linalg.norm(Dl @ v) / lin.scale(lam))


def refine_root(lin: LinearDDE, lam0: complex, *, maxit: int = NEWTON_MAXIT,
                tol: float = NEWTON_TOL, max_move: float = math.inf) -> tuple[complex, float, bool]:
    """Newton on det Delta(lambda) = 0 from lam0 (steps by :func:`newton_correction`).

    Returns (lam, error, converged) where ``error`` is |newton_correction(lam)| at the final
    point, an estimate of the distance to the root that does not depend on how Delta is scaled
    (so it tells a root from a point where Delta is merely tiny relative to exp(-lambda tau)).
    Converges quadratically at simple roots, linearly at multiple ones. Gives up (converged
    False) once the iterate is farther than ``max_move`` from lam0.
    """
    lam = complex(lam0)
    converged = False
    for _ in range(maxit):
        step = newton_correction(lin, lam)
        if not np.isfinite(step):
            return lam, math.inf, False
        lam -= step
        if not np.isfinite(lam) or abs(lam - lam0) > max_move:
            return lam, math.inf, False
        if abs(step) <= tol * (1.0 + abs(lam)):
            converged = True
            break
    err = abs(newton_correction(lin, lam))
    return lam, (err if np.isfinite(err) else math.inf), converged


# --------------------------------------------------------------------------- roots

def _sort_key(lam: complex) -> tuple[float, float]:
    return (-round(lam.real, 12), -lam.imag)


def _ode_roots(lin: LinearDDE, r_min: float) -> RootSet:
    J = lin.ode_matrix()
    vals, vecs = np.linalg.eig(J)
    ode = LinearDDE(J, np.zeros((0, lin.n, lin.n)), np.zeros(0))
    out = []
    for i in sorted(range(vals.size), key=lambda i: _sort_key(complex(vals[i]))):
        lam = complex(vals[i])
        if abs(lam.imag) <= 1e-14 * (1.0 + abs(lam)):
            lam = complex(lam.real, 0.0)
        v = vecs[:, i] / np.linalg.norm(vecs[:, i])
        out.append((lam, v, abs(newton_correction(ode, lam))))
    keep = [o for o in out if o[0].real >= r_min]
    return RootSet(roots=np.array([o[0] for o in keep], dtype=complex),
                   multiplicity=np.ones(len(keep), dtype=int),
                   residual=np.array([o[2] for o in keep]),
                   vectors=np.array([o[1] for o in keep], dtype=complex).reshape(-1, lin.n),
                   discarded=np.zeros(0, complex), r_min=r_min, degree=0, complete_above=-math.inf,
                   raw=vals.astype(complex))


def roots_in_region(lin: LinearDDE, r_min: float, *, degree: int | None = None,
                    max_size: int = MAX_GENERATOR_SIZE,
                    residual_tol: float = RESIDUAL_TOL) -> RootSet:
    """All characteristic roots with Re(lambda) >= r_min, refined and filtered.

    ``degree`` forces the Chebyshev degree N (default: :func:`degree_for`, capped so the
    generator matrix has at most ``max_size`` rows; ``complete_above`` of the result tells
    down to where the degree used covers the region).
    """
    lin = lin.reduced()
    if lin.is_ode:
        return _ode_roots(lin, r_min)
    n = lin.n
    need = degree_for(lin, r_min)
    cap = max_degree(n, max_size)
    if degree is None:
        N = int(min(cap, max(MIN_DEGREE, math.ceil(need))))
    else:
        N = int(degree)
    complete_above = float(r_min) if need <= N else region_for_degree(lin, N)
    M = generator_matrix(lin, N)
    vals = np.linalg.eigvals(M)     # eigenvectors are not needed: Newton works on det Delta
    slack = 0.1 * max(abs(r_min), 0.1)
    cand = np.flatnonzero(vals.real >= r_min - slack)
    accepted: list[list] = []   # [lam, v, res, count]
    discarded = []
    for i in cand:
        mu = complex(vals[i])
        lam, err, ok = refine_root(lin, mu, max_move=MOVE_TOL * (1.0 + abs(mu)))
        if ok and err <= residual_tol * (1.0 + abs(lam)) and \
                abs(lam - mu) <= MOVE_TOL * (1.0 + abs(mu)):
            v, res = null_vector(lin, lam)
            ok = res <= BACKWARD_TOL
        else:
            ok = False
        if not ok:
            if mu.real >= r_min:
                discarded.append(mu)
            continue
        if abs(lam.imag) <= 1e-12 * (1.0 + abs(lam)):
            lam = complex(lam.real, 0.0)
        for acc in accepted:
            if abs(acc[0] - lam) <= SAME_ROOT_TOL * (1.0 + abs(lam)):
                acc[3] += 1
                if err < acc[2]:
                    acc[0], acc[1], acc[2] = lam, v, err
                break
        else:
            accepted.append([lam, v, err, 1])
    accepted = [a for a in accepted if a[0].real >= r_min]
    accepted.sort(key=lambda a: _sort_key(a[0]))
    if complete_above > r_min:
        log.debug("Chebyshev degree %d < %.0f asked by Re >= %g: complete only for Re >= %g",
                  N, need, r_min, complete_above)
    return RootSet(roots=np.array([a[0] for a in accepted], dtype=complex),
                   multiplicity=np.array([a[3] for a in accepted], dtype=int),
                   residual=np.array([a[2] for a in accepted], dtype=float),
                   vectors=np.array([a[1] for a in accepted], dtype=complex).reshape(-1, n),
                   discarded=np.array(discarded, dtype=complex), r_min=float(r_min),
                   degree=N, complete_above=complete_above, raw=vals.astype(complex))


def rightmost_roots(lin: LinearDDE, count: int = 6, *, r_min: float | None = None,
                    max_size: int = MAX_GENERATOR_SIZE) -> RootSet:
    """At least ``count`` rightmost roots when they exist (all roots with Re >= r_min).

    Without ``r_min`` the region starts at Re >= -d, d = 1/max(1, tau_max) (the scale on which
    roots near the axis are spaced at this delay), and is widened to the left by d, 1.5 d,
    2.25 d, ... while the discretisation asked for stays below the cap, until ``count`` roots
    are found. If they are not, a last pass with the largest degree searches
    Re >= min(4 r, -1 - ||A0||): its roots are all genuine, and ``complete_above`` tells down
    to where none can be missing. An ODE's n roots are returned all.
    """
    lin = lin.reduced()
    if lin.is_ode:
        return _ode_roots(lin, -math.inf)
    if r_min is not None:
        return roots_in_region(lin, float(r_min), max_size=max_size)
    cap = max_degree(lin.n, max_size)
    d = 1.0 / max(1.0, lin.tau_max)
    r, best = -d, None
    for k in range(WIDENINGS):
        if degree_for(lin, r) > cap:
            break
        best = roots_in_region(lin, r, max_size=max_size)
        if best.roots.size >= count:
            return best
        r -= d * 1.5 ** k
    else:
        return best
    wide = min(4.0 * r, -1.0 - lin._norms[0])
    last = roots_in_region(lin, wide, degree=cap)
    if best is None:
        return last
    return _merge(best, last)


def _merge(narrow: RootSet, wide: RootSet) -> RootSet:
    """The wide set with any root of the narrow one it lacks; completeness of the better."""
    roots = list(wide.roots)
    extra = [i for i, lam in enumerate(narrow.roots)
             if not any(abs(lam - mu) <= SAME_ROOT_TOL * (1.0 + abs(lam)) for mu in roots)]
    order = sorted(range(len(roots) + len(extra)), key=lambda i: _sort_key(
        complex(roots[i]) if i < len(roots) else complex(narrow.roots[extra[i - len(roots)]])))

    def pick(a, b):
        full = list(a) + [b[i] for i in extra]
        return [full[i] for i in order]

    n = wide.vectors.shape[1]
    return RootSet(roots=np.array(pick(wide.roots, narrow.roots), dtype=complex),
                   multiplicity=np.array(pick(wide.multiplicity, narrow.multiplicity), dtype=int),
                   residual=np.array(pick(wide.residual, narrow.residual), dtype=float),
                   vectors=np.array(pick(wide.vectors, narrow.vectors),
                                    dtype=complex).reshape(-1, n),
                   discarded=wide.discarded, r_min=wide.r_min, degree=wide.degree,
                   complete_above=min(wide.complete_above, narrow.complete_above), raw=wide.raw)
