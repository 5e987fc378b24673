"""R_check of the examples: below the known upper bounds and R_X, and sound in simulation."""

import numpy as np
import pytest

from tests.lower.simulate import basis_family, on_sphere

#: the paper's verified upper bounds (the study files' comments)
PAPER_R_HAT = {"scalar_tau1.yaml": 1.1, "scalar_tau5.yaml": 0.4, "swing.yaml": 0.503}


@pytest.mark.parametrize("eps", [0.0, 0.01])
def test_ode_limit_recovers_the_ode_radius(lower_of, eps):
    """x' = -x + x^3 (+ eps x(t - 1)): R_X = 1 at eps = 0, R_check -> 1."""
    _, res = lower_of(("ode", eps))
    assert res.R_check < 1.0
    assert res.R_check > (0.99 if eps == 0 else 0.95)


def test_delayed_logistic(lower_of):
    """Hutchinson, r tau = 1, about x_e = 1: R_X <= 1 (the constant 0 is an equilibrium)."""
    _, res = lower_of(("logistic", None))
    assert 0.03 < res.R_check < 1.0
    # the same equation written about x_e = 1 gives the same bound
    from roa_cli.lower.run import lower_bound
    from tests.lower.conftest import logistic

    other = lower_bound(logistic(shifted=False))
    assert other.x_e[0] == pytest.approx(1.0, abs=1e-12)
    assert other.R_check == pytest.approx(res.R_check, rel=1e-9)


@pytest.mark.parametrize("name", sorted(PAPER_R_HAT))
def test_below_the_paper_bounds(lower_of, name):
    _, res = lower_of(("file", name))
    assert 0 < res.R_check < PAPER_R_HAT[name]
    assert res.R_check >= res.plain.R_check > 0


@pytest.mark.parametrize("key", [("file", "scalar_tau1.yaml"), ("file", "scalar_tau5.yaml"),
                                 ("logistic", None), ("ode", 0.01)])
def test_random_functions_below_R_check_converge(lower_of, key):
    """Random Legendre polynomials (degree 3) and the study's families, on the sphere of
    radius 0.999 R_check: every one converges."""
    st, res = lower_of(key)
    rng = np.random.default_rng(11)
    spec = basis_family(st)
    P = rng.standard_normal((300, len(spec.params)))
    _, _, verdicts = on_sphere(st, spec, P, 0.999 * res.R_check)
    assert verdicts.count("converged") == len(verdicts)
    for fam in st.families:
        P = rng.standard_normal((8, len(fam.params)))
        _, _, verdicts = on_sphere(st, fam, P, 0.999 * res.R_check)
        assert set(verdicts) == {"converged"}, fam.name


def test_swing_sound_in_simulation(lower_of):
    st, res = lower_of(("file", "swing.yaml"))
    rng = np.random.default_rng(5)
    spec = basis_family(st, degree=2)
    P = rng.standard_normal((60, len(spec.params)))
    _, _, verdicts = on_sphere(st, spec, P, 0.999 * res.R_check)
    assert set(verdicts) == {"converged"}


def test_tuning_gains(lower_of):
    for key, gain in [(("file", "scalar_tau1.yaml"), 1.2), (("file", "swing.yaml"), 3.0),
                      (("logistic", None), 1.1), (("ode", 0.01), 2.0)]:
        _, res = lower_of(key)
        assert res.R_check > gain * res.plain.R_check, key
