"""``roa lower --certify``: R_check as a proven bound, every step in arb ball arithmetic.

The floating-point computation (roa_cli.lower.run) chooses the weights W0, W1, W2 and the
radius r; any choice gives a valid bound, so this module takes them as given and proves the
inequalities the argument of docs/lower.md (step 4) needs, for the exact system whose numbers
are the study's doubles:

1. x_e: Krawczyk's operator (:func:`equilibrium`) maps a small box into its interior, so the
   box holds exactly one zero of f(x, x); A0, A1 are enclosed over that box.
2. Exponential stability (:func:`roa_cli.lower.stability.no_root_right`): the argument
   principle on a rectangle that holds every root with Re >= 0, with every piece of the
   contour enclosed away from 0, proves that no characteristic root has Re >= 0. Then U is
   the integral Lyapunov matrix and the lower bounds alpha1 of v hold.
3. U: exp(M h) and the boundary conditions' solve in arb; U over each grid cell [t_k,
   t_(k+1)] is the ball exp(M [t_k, t_(k+1)]) [vec Y(0); vec Z(0)], so the upper sums of the
   integrals need no Lipschitz term.
4. alpha1 (a positive definite block matrix or lambda_min U(0) minus the Schur integral),
   alpha2, the remainder coefficients gamma(r) (every Hessian entry over the boxes
   x_e +- s r in arb) and the positive definiteness of S(r) (Sylvester's minors).

R_check = lower bound of r sqrt(alpha1 / alpha2). If a step cannot be proved, r is lowered a
few times; if it still fails, :class:`CertifyError` says which step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from roa_cli.expr.diff import derivative
from roa_cli.lower import ball
from roa_cli.lower.ball import CertifyError  # noqa: F401 - raised here, imported from here by callers
from roa_cli.lower.remainder import LEVELS
from roa_cli.lower.stability import no_root_right

#: grid cells on [0, h] for the integrals of U (as roa_cli.lower.functional.CELLS)
CELLS = 1024
#: factors tried on the floating-point radius r until S(r) is proved positive definite
SHRINK = (1.0, 1 - 1e-9, 1 - 1e-6, 1 - 1e-4, 1 - 1e-3, 0.99, 0.95, 0.9, 0.8, 0.5, 0.25)
#: bisection steps between the last factor that failed and the first that was proved
BISECT = 8


@dataclass
class Certificate:
    """The proved R_check and the enclosures it rests on."""

    R_check: float
    r: float
    alpha1: float
    alpha2: float
    gamma: list
    x_e: list                       # [(lo, hi)] per state
    stability: dict
    constants: dict
    rests_on: list = field(default_factory=list)

    def to_json(self) -> dict:
        return {"R_check": self.R_check, "r": self.r, "alpha1": self.alpha1,
                "alpha2": self.alpha2, "gamma": self.gamma, "x_e_enclosure": self.x_e,
                "stability": self.stability, "constants": self.constants,
                "rests_on": list(self.rests_on)}


# -- 1. the equilibrium and the linearisation ------------------------------------------------

def _env(system, D, X):
    """Ball values of the rhs variables at x(t) = x(t - h) = X."""
    env = {s: X[j] for j, s in enumerate(system.states)}
    for j in D:
        env[system.delayed_symbol(0, j)] = X[j]
    return env


def _jacobians(system, D, X):
    """A0, A1 (arb_mat) enclosing the Jacobians over the box X (list of arbs)."""
    n = system.n
    env = _env(system, D, X)
    A0 = [[ball.evaluate(derivative(f, s), env, system.values) for s in system.states]
          for f in system.canonical_rhs]
    A1 = [[ball.point(0.0)] * n for _ in range(n)]
    for i, f in enumerate(system.canonical_rhs):
        for j in D:
            A1[i][j] = ball.evaluate(derivative(f, system.delayed_symbol(0, j)), env,
                                     system.values)
    return ball.matrix(A0), ball.matrix(A1)


def equilibrium(system, D, x0: np.ndarray, iterations: int = 30):
    """A box X (list of arbs) with exactly one zero of F(x) = f(x, x) near x0, by Krawczyk's
    operator K(X) = x0 - C F(x0) + (I - C J(X)) (X - x0) with K(X) inside X."""
    fl = ball.flint()
    n = system.n
    x0 = np.asarray(x0, dtype=float)
    P = [ball.point(v) for v in x0]
    F0 = [ball.evaluate(f, _env(system, D, P), system.values) for f in system.canonical_rhs]
    A0, A1 = _jacobians(system, D, P)
    Jm = ball.midpoints(A0 + A1)
    try:
        C = np.linalg.inv(Jm)
    except np.linalg.LinAlgError:
        raise CertifyError("the Jacobian of f(x, x) is singular at x_e: no enclosure of "
                           "the equilibrium") from None
    Cb = ball.matrix(C)
    eps = 1e-12 * (1 + np.abs(x0)) + np.abs(C @ np.array([float(v.mid()) for v in F0]))
    X = [fl.arb(v, 10 * e) for v, e in zip(x0, eps)]
    CF = Cb * fl.arb_mat([[v] for v in F0])
    for _ in range(iterations):
        B0, B1 = _jacobians(system, D, X)
        I_CJ = fl.arb_mat(n, n, [1 if i == j else 0 for i in range(n) for j in range(n)]) \
            - Cb * (B0 + B1)
        K = I_CJ * fl.arb_mat([[X[j] - P[j]] for j in range(n)])
        Kx = [P[j] - CF[j, 0] + K[j, 0] for j in range(n)]
        if all(X[j].contains_interior(Kx[j]) for j in range(n)):
            return Kx
        X = [fl.arb(Kx[j].mid(), 2 * Kx[j].rad() + 10 * eps[j]).union(X[j])
             for j in range(n)]
    raise CertifyError("Krawczyk's operator did not contract: x_e not enclosed")


# -- 3. the Lyapunov matrix ------------------------------------------------------------------

def _kron(A, B):
    fl = ball.flint()
    p, q, r, s = A.nrows(), A.ncols(), B.nrows(), B.ncols()
    return fl.arb_mat(p * r, q * s, [A[i // r, j // s] * B[i % r, j % s]
                                     for i in range(p * r) for j in range(q * s)])


def _blocks(rows):
    """The arb_mat of a block matrix given as a list of lists of arb_mats."""
    fl = ball.flint()
    out = []
    for brow in rows:
        for i in range(brow[0].nrows()):
            out.append([b[i, j] for b in brow for j in range(b.ncols())])
    return fl.arb_mat(out)


def _eye(n):
    return ball.matrix(np.eye(n))


class BallLyapunov:
    """U of x' = A0 x + A1 x(t - h) for ball A0, A1 and W (doubles or a ball matrix; see
    lyapunov.py)."""

    def __init__(self, A0, A1, h: float, W):
        fl = ball.flint()
        n = A0.nrows()
        m = n * n
        I, Im = _eye(n), _eye(m)
        A0T, A1T = A0.transpose(), A1.transpose()
        self.M = _blocks([[_kron(A0T, I), _kron(A1T, I)],
                          [-_kron(I, A1T), -_kron(I, A0T)]])
        E = (self.M * ball.point(h)).exp()
        E11 = fl.arb_mat([[E[i, j] for j in range(m)] for i in range(m)])
        E12 = fl.arb_mat([[E[i, j] for j in range(m, 2 * m)] for i in range(m)])
        E21 = fl.arb_mat([[E[i, j] for j in range(m)] for i in range(m, 2 * m)])
        E22 = fl.arb_mat([[E[i, j] for j in range(m, 2 * m)] for i in range(m, 2 * m)])
        IA1 = _kron(I, A1T)
        L = _blocks([[Im - E21, -E22],
                     [_kron(A0T, I) + _kron(I, A0T) + IA1 * E11, _kron(A1T, I) + IA1 * E12]])
        Wm = W if isinstance(W, fl.arb_mat) else ball.matrix(np.asarray(W, dtype=float))
        rhs = fl.arb_mat([[0.0]] * m + [[-Wm[i, j]] for j in range(n) for i in range(n)])
        try:
            self.v0 = L.solve(rhs)
        except (ZeroDivisionError, ValueError):
            raise CertifyError("the boundary value problem of the Lyapunov matrix could not "
                               "be proved uniquely solvable") from None
        self.n, self.h = n, float(h)

    def _unvec(self, V, part: int):
        n = self.n
        off = part * n * n
        return ball.flint().arb_mat(n, n, [V[off + j * n + i, 0]
                                           for i in range(n) for j in range(n)])

    @property
    def U0(self):
        return self._unvec(self.v0, 0)

    def cell(self, lo: float, hi: float):
        """Y = U(s), s in [lo, hi] (one ball matrix for the whole cell): exp(M [0, hi - lo])
        times exp(M lo) [vec Y(0); vec Z(0)] (each node's exponential computed afresh, so
        the balls do not grow from cell to cell)."""
        width = ball.flint().arb(hi) - ball.flint().arb(lo)
        step = (self.M * ball.point(0.0).union(width)).exp()
        node = (self.M * ball.point(lo)).exp() * self.v0
        return self._unvec(step * node, 0)


# -- 4. the remainder -----------------------------------------------------------------------

def gammas(rem, X, r: float) -> np.ndarray:
    """gamma (m,) with |g| <= gamma . |z| for |x|, |y| <= r about every x_e in the box X,
    from arb enclosures of the Hessian entries (roa_cli.lower.remainder's formula)."""
    fl = ball.flint()
    system = rem.system
    m = len(rem.names)
    idx = list(range(rem.n)) + list(rem.D)
    k = [[fl.arb(0)] * m for _ in range(rem.n)]
    L = LEVELS
    for lev in range(1, L + 1):
        s1, s0 = fl.arb(lev) / L, fl.arb(lev - 1) / L
        wgt = (s1 - s1 * s1 / 2) - (s0 - s0 * s0 / 2)          # int_{s0}^{s1} (1 - s) ds
        rho = ball.upper(fl.arb(r) * s1)
        env = {}
        for q, name in enumerate(rem.names):
            xe = X[idx[q]]
            env[name] = fl.arb(xe.mid(), ball.upper(xe.rad() + rho))
        for i, H in enumerate(rem.hessian):
            for a in range(m):
                row = fl.arb(0)
                for b in range(m):
                    if H[a][b] == rem._zero:
                        continue
                    row += ball.mag(ball.evaluate(H[a][b], env, system.values))
                k[i][a] = k[i][a] + wgt * row
    out = np.empty(m)
    for a in range(m):
        kap = sum((k[i][a] * k[i][a] for i in range(rem.n)), fl.arb(0)).sqrt()
        out[a] = ball.upper(fl.arb(r) * kap)
    return out


# -- the whole certificate ------------------------------------------------------------------

def certify(system, pb, rem, weights, r_float: float) -> Certificate:
    """The proved R_check for the weights and (at most) the radius r_float."""
    with ball.precision():
        return _certify(system, pb, rem, weights, r_float, no_root_right)


def _certify(system, pb, rem, weights, r_float, no_root_right) -> Certificate:
    fl = ball.flint()
    n, D, h = system.n, tuple(pb.D), float(pb.h)
    d = len(D)
    for Wk in (weights.W0, weights.W1, weights.W2):
        if np.count_nonzero(Wk - np.diag(np.diag(Wk))):
            raise CertifyError("--certify needs diagonal weights")
    X = equilibrium(system, D, pb.x_e)
    A0, A1 = _jacobians(system, D, X)
    stab = no_root_right(A0, [A1] if D else [], [h] if D else [])
    d0 = np.diag(weights.W0).astype(float)
    d1 = np.diag(weights.W1).astype(float) if d else np.zeros(0)
    d2 = np.diag(weights.W2).astype(float) if d else np.zeros(0)
    w1 = float(d1.min()) if d else 0.0
    w2 = float(d2.min()) if d else 0.0
    # W = W0 + W1 + h W2 in balls: dv/dt needs U of exactly this W (a rounded sum would
    # leave an unaccounted x^T (W - W_rounded) x in dv/dt)
    Wb = [[fl.arb(d0[i]) if i == j else fl.arb(0) for j in range(n)] for i in range(n)]
    for q, j in enumerate(D):
        Wb[j][j] = Wb[j][j] + fl.arb(d1[q]) + fl.arb(h) * fl.arb(d2[q])
    U = BallLyapunov(A0, A1, h, fl.arb_mat(Wb))
    U0 = U.U0
    G = list(pb.active) if pb.active is not None else list(range(n))
    A1D = fl.arb_mat(n, d, [A1[i, j] for i in range(n) for j in D]) if d else None
    u0 = ball.norm2_upper(U0)
    beta = np.zeros(n)
    for j in range(n):
        beta[j] = ball.euclid_upper([U0[i, j] for i in G])
    m1 = mu2 = mug2 = m2 = hs2 = schur = fl.arb(0)
    active_delay = bool(d and h > 0 and any(not A1D[i, j].is_zero()
                                            for i in range(n) for j in range(d)))
    if active_delay:
        dt = h / CELLS
        A1DT = A1D.transpose()
        for k in range(CELLS):
            lo, hi = k * dt, (k + 1) * dt if k + 1 < CELLS else h
            Y = U.cell(lo, hi)
            K1 = Y.transpose() * A1D
            c1 = fl.arb(ball.norm2_upper(K1))
            c1g = fl.arb(ball.norm2_upper(fl.arb_mat([[K1[i, j] for j in range(d)]
                                                       for i in G]))) if G else fl.arb(0)
            c2 = fl.arb(ball.norm2_upper(A1DT * Y * A1D))
            cw = fl.arb(hi) - fl.arb(lo)
            wgt = 2 * (fl.arb(h) - fl.arb(lo))            # 2 (h - s) at the cell's left end
            m1 += c1 * cw
            mu2 += c1 * c1 * cw
            mug2 += c1g * c1g * cw
            m2 += wgt * c2 * cw
            hs2 += wgt * c2 * c2 * cw
            if w1 > 0:
                schur += c1 * c1 / (fl.arb(w1) + fl.arb(lo) * fl.arb(w2)) * cw
    elif d:
        schur = fl.arb(0)
    mu, mug, hs = (ball.upper(x.sqrt()) for x in (mu2, mug2, hs2))
    m1, m2 = ball.upper(m1), ball.upper(m2)
    nW1 = float(d1.max()) if d else 0.0
    nW2 = float(d2.max()) if d else 0.0
    # alpha2 (functional.alpha2, every term an upper bound)
    arb = fl.arb
    sW = arb(h) * arb(nW1) + arb(h) * arb(h) * arb(nW2) / 2
    if pb.space in ("pc", "quotient"):
        a = arb(2).sqrt() if (pb.space == "quotient" and math.isinf(pb.outer)) else arb(1)
        a2 = ball.upper(arb(u0) * a * a + 2 * arb(m1) * a + arb(m2) + sW)
    else:
        p, q = arb(u0), arb(hs) + arb(nW1) + arb(h) * arb(nW2)
        a2 = ball.upper((p + q) / 2 + (((p - q) / 2) ** 2 + arb(mu) * arb(mu)).sqrt())
    # alpha1: Kharitonov's block matrix proved positive definite at alpha, or the Schur bound
    a1_float = _float_alpha1(pb, weights, h, w2)
    kh = _kharitonov(A0, A1D, d0, d1, h, w2, D, alpha_float=a1_float, a2=a2)
    lam = ball.lambda_min_lower(U0)
    sch = ball.lower(arb(lam) - schur) if (w1 > 0 or not d) and math.isfinite(lam) else -math.inf
    a1 = min(max(kh, sch), a2)
    if not a1 > 0:
        raise CertifyError(f"alpha1 > 0 could not be proved (float alpha1 {a1_float:.6g})")
    # the radius: S(r) positive definite
    with_delay = bool(D)

    def proved(r):
        gam = gammas(rem, X, r)
        return gam if _s_positive(gam, beta, d0, d1, w2, mug, with_delay, n) else None

    bad = None
    for f in SHRINK:
        gam = proved(r_float * f)
        if gam is not None:
            r = r_float * f
            break
        bad = r_float * f
    else:
        raise CertifyError("S(r) could not be proved positive definite")
    if bad is not None:                 # bisect between the last failure and r
        lo, hi = r, bad
        for _ in range(BISECT):
            mid = 0.5 * (lo + hi)
            g = proved(mid)
            if g is not None:
                lo, r, gam = mid, mid, g
            else:
                hi = mid
    R = ball.lower(arb(r) * (arb(a1) / arb(a2)).sqrt())
    consts = {"u0": u0, "m1": m1, "m2": m2, "mu": mu, "mu_g": mug, "hs": hs,
              "beta": beta.tolist(), "alpha1_kharitonov": kh, "alpha1_schur": sch,
              "lambda_min_U0": lam, "lyapunov_cells": CELLS if active_delay else 0}
    rests_on = [
        "proved (arb ball arithmetic, python-flint): the enclosure of x_e (Krawczyk), of A0 "
        "and A1 over it, of U (exp(M theta) and the boundary value problem's solve), the "
        "integrals of U (ball enclosures over each cell), alpha1, alpha2, the remainder "
        "bound gamma(r) and the positive definiteness of S(r) (Sylvester's minors)",
        "proved: no characteristic root with Re >= 0 (" + stab["method"] + ")",
        "floating point, where any value is valid: the choice of the weights, of r and of "
        "Krawczyk's preconditioner; the phase of each contour piece is read in doubles, "
        "each known to lie in (-pi, pi), and their sum rounded to a multiple of 2 pi",
        "the system as the study's numbers read as doubles; its derivatives are symbolic "
        "(roa_cli.expr.diff)",
    ]
    return Certificate(R, r, a1, a2, gam.tolist(),
                       [(ball.lower(x), ball.upper(x)) for x in X], stab, consts, rests_on)


def _float_alpha1(pb, weights, h, w2) -> float:
    from roa_cli.lower.functional import alpha1, embed

    n = pb.A0.shape[0]
    if pb.D:
        A1D = pb.A1[:, list(pb.D)]
        return alpha1(pb.A0, A1D, weights.W0 + h * w2 * embed(np.eye(len(pb.D)), pb.D, n),
                      weights.W1)
    return alpha1(pb.A0, np.zeros((n, 0)), weights.W0, np.zeros((0, 0)))


def _kharitonov(A0, A1D, d0, d1, h, w2, D, *, alpha_float: float, a2: float) -> float:
    """The largest tried alpha (up to min(alpha_float, a2)) with [[W0 + h w2 I_D + alpha (A0 +
    A0^T), alpha A1D], [alpha A1D^T, W1]] proved positive definite (0 if none); W0 = diag(d0),
    W1 = diag(d1)."""
    fl = ball.flint()
    n = len(d0)
    d = len(D)
    top = min(alpha_float, a2) if math.isfinite(alpha_float) else a2
    for f in (1 - 1e-9, 1 - 1e-6, 1 - 1e-3, 0.99, 0.9, 0.5):
        al = fl.arb(top * f)
        rows = []
        for i in range(n + d):
            row = []
            for j in range(n + d):
                if i < n and j < n:
                    v = al * (A0[i, j] + A0[j, i])
                    if i == j:
                        v += fl.arb(d0[i]) + (fl.arb(h) * fl.arb(w2) if i in D else 0)
                elif i < n:
                    v = al * A1D[i, j - n]
                elif j < n:
                    v = al * A1D[j, i - n]
                else:
                    v = fl.arb(d1[i - n]) if i == j else fl.arb(0)
                row.append(v)
            rows.append(row)
        if ball.positive_definite(fl.arb_mat(rows)):
            return float(top * f)
    return 0.0


def _s_positive(gam, beta, d0, d1, w2, mug, with_delay, n) -> bool:
    """S = diag - (gamma b^T + b gamma^T) proved positive definite (estimate.s_matrix)."""
    fl = ball.flint()
    if with_delay:
        g = list(gam) + [0.0]
        b = list(beta) + [0.0] * (len(gam) - n) + [mug]
        diag = list(d0) + list(d1) + [w2]
    else:
        g, b, diag = list(gam[:n]), list(beta), list(d0)
    k = len(diag)
    if not all(math.isfinite(v) for v in g + b):
        return False
    rows = [[(fl.arb(diag[i]) if i == j else fl.arb(0))
             - fl.arb(g[i]) * fl.arb(b[j]) - fl.arb(b[i]) * fl.arb(g[j]) for j in range(k)]
            for i in range(k)]
    return ball.positive_definite(fl.arb_mat(rows))
