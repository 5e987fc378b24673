"""The remainder bound |g(x, y)| <= sum_a kappa_a(r) z_a^2 on the ball of radius r."""

import numpy as np
import pytest

from roa_cli.lower.interval import NonSmoothError
from roa_cli.lower.problem import equilibrium, setup
from roa_cli.lower.remainder import LEVELS, Remainder
from roa_cli.study.load import load_study
from roa_cli.system import compile_system
from tests.lower.conftest import STUDIES, logistic, scalar_study


def _remainder(study):
    system = compile_system(study.system)
    pb = setup(study, system)
    return system, pb, Remainder(system, pb.x_e, pb.D)


def test_cubic_is_nearly_exact():
    """g = x^3: int_0^1 (1 - s) 6 s r ds = r, so kappa_x(r) = r up to the s-cells."""
    _, _, rem = _remainder(scalar_study("-x - x(t - tau) + x**3", "tau: 1"))
    r = np.array([0.1, 0.5, 2.0])
    k = rem.kappa(r)
    assert np.all(k[:, 0] >= r) and np.all(k[:, 0] <= r * (1 + 2.0 / LEVELS))
    assert np.all(k[:, 1] == 0) and rem.y_free and rem.active == (0,)


@pytest.mark.parametrize("make", [lambda: load_study(STUDIES / "swing.yaml"),
                                  lambda: logistic(shifted=False),
                                  lambda: scalar_study("-x - 0.5*x(t - tau) + sin(x)*x(t - tau)"
                                                       " - x + exp(x) - 1", "tau: 1")])
def test_bound_holds_at_random_points(make):
    system, pb, rem = _remainder(make())
    n, D = system.n, pb.D
    rng = np.random.default_rng(2)
    for r in (0.05, 0.3, 1.0):
        kap = rem.kappa(np.array([r]))[0]
        z = rng.uniform(-1, 1, size=(4000, n + len(D)))
        z *= r * rng.uniform(0, 1, size=(4000, 1)) / np.maximum(
            np.linalg.norm(z[:, :n], axis=1), np.linalg.norm(z[:, n:], axis=1))[:, None]
        x, y = z[:, :n], z[:, n:]
        xd = np.repeat(pb.x_e[None, :], len(z), axis=0)
        xd[:, list(D)] += y
        f = system.rhs(pb.x_e + x, xd[None])
        g = f - x @ pb.A0.T - y @ pb.A1[:, list(D)].T
        lhs = np.linalg.norm(g, axis=1)
        assert np.all(lhs <= (z ** 2) @ kap + 1e-14)


def test_non_smooth_and_equilibrium():
    st = scalar_study("-x + abs(x)*x - 0.1*x(t - tau)", "tau: 1")
    system = compile_system(st.system)
    with pytest.raises(NonSmoothError):
        Remainder(system, equilibrium(st, system), (0,))
