"""Step 4: the derivative of v along the nonlinear system against its bound -xi^T S xi."""

import numpy as np
import pytest

from roa_cli.lower.estimate import s_matrix
from roa_cli.lower.functional import Weights, constants, embed
from roa_cli.lower.lyapunov import LyapunovMatrix
from roa_cli.lower.problem import setup
from roa_cli.lower.remainder import Remainder
from roa_cli.study.load import load_study
from roa_cli.system import compile_system
from tests.lower.conftest import STUDIES, logistic
from tests.lower.test_functional import nodes


@pytest.mark.parametrize("make", [lambda: load_study(STUDIES / "scalar_tau1.yaml"),
                                  lambda: load_study(STUDIES / "swing.yaml"),
                                  lambda: logistic(shifted=False)])
def test_dv_dt_below_its_bound(make):
    st = make()
    system = compile_system(st.system)
    pb = setup(st, system)
    rem = Remainder(system, pb.x_e, pb.D)
    n, D, h = system.n, list(pb.D), pb.h
    w = Weights(np.diag(np.linspace(1.0, 1.5, n)), 0.4 * np.eye(len(D)), 0.1 * np.eye(len(D)))
    c = constants(pb.A0, pb.A1, h, pb.D, w, active=rem.active)
    W1, W2 = embed(w.W1, pb.D, n), embed(w.W2, pb.D, n)
    U = LyapunovMatrix(pb.A0, pb.A1, h, w.W0 + W1 + h * W2)
    t, q = nodes(-h, 0.0)
    Ut = U.at(-h - t)                                    # (N, n, n)
    rng = np.random.default_rng(4)
    for r in (0.02, 0.2):
        gam = rem.gammas(np.array([r]))[0]
        S = s_matrix(c, gam[None], True)[0]
        for _ in range(40):
            coef = rng.standard_normal((3, n))
            phi = (coef[0] + coef[1] * np.cos(2 * t[:, None]) + coef[2] * t[:, None] / h)
            x = rng.standard_normal(n)
            scale = r / max(np.abs(phi).max(), np.linalg.norm(x)) * rng.uniform(0.2, 1.0)
            phi, x = phi * scale, x * scale
            y = phi[0]                                   # the node nearest -h stands for x(t-h)
            xd = pb.x_e + np.zeros(n)
            xd[D] += y[D]
            f = system.rhs((pb.x_e + x)[None], xd[None, None])[0]
            g = f - pb.A0 @ x - pb.A1 @ y
            inner = U.U0 @ x + np.einsum("k,kij,jl,kl->i", q, Ut, pb.A1, phi)
            dv = (-x @ w.W0 @ x - y @ W1 @ y - np.einsum("k,ki,ij,kj->", q, phi, W2, phi)
                  + 2 * g @ inner)
            J = np.sqrt(q @ (phi[:, D] ** 2).sum(axis=1))
            xi = np.concatenate([np.abs(x), np.abs(y[D]), [J]])
            assert dv <= -xi @ S @ xi + 1e-12 * (1 + abs(dv))
