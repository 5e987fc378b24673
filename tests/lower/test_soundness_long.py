"""The acceptance check of issue 22 at full size (``make reproduce``): 10^4 initial functions
of norm 0.999 R_check converge, and the scan's best non-convergent functions scaled onto that
sphere converge too."""

import numpy as np
import pytest

from tests.lower.simulate import basis_family, on_sphere

pytestmark = pytest.mark.reproduce


@pytest.mark.parametrize("key", [("file", "scalar_tau1.yaml"), ("file", "scalar_tau5.yaml"),
                                 ("logistic", None), ("ode", 0.1)])
def test_ten_thousand_random_functions(lower_of, key):
    st, res = lower_of(key)
    rng = np.random.default_rng(2026)
    for degree in (1, 3, 6):
        spec = basis_family(st, degree)
        P = rng.standard_normal((3000, len(spec.params)))
        _, _, verdicts = on_sphere(st, spec, P, 0.999 * res.R_check)
        assert verdicts.count("converged") == len(verdicts), (degree, set(verdicts))
    for fam in st.families:
        P = rng.standard_normal((1000 // len(st.families), len(fam.params)))
        _, _, verdicts = on_sphere(st, fam, P, 0.999 * res.R_check)
        assert set(verdicts) == {"converged"}, fam.name


def test_swing_thousand_random_functions(lower_of):
    st, res = lower_of(("file", "swing.yaml"))
    rng = np.random.default_rng(2027)
    spec = basis_family(st, 3)
    P = rng.standard_normal((1000, len(spec.params)))
    _, _, verdicts = on_sphere(st, spec, P, 0.999 * res.R_check)
    assert set(verdicts) == {"converged"}


def test_scan_minimisers_scaled_onto_the_sphere(tmp_path_factory, tmp_path):
    """The cubic run (R_X = 1): each family's non-convergent function of smallest norm,
    scaled by 0.999 R_check / R_hat, converges."""
    from roa_cli.lower.run import lower_bound
    from roa_cli.report.read import read_primary
    from roa_cli.store.runfile import read_run
    from roa_cli.study.load import load_study
    from tests.report._runs import cached_run, write_study

    run = cached_run(tmp_path_factory, secondary=False, bifurcate=False, grid=False)
    st = load_study(write_study(tmp_path))
    R = lower_bound(st).R_check
    with read_run(run) as f:
        prim = read_primary(f)
    fams = {fam.name: fam for fam in st.families}
    for fam in prim.families:
        assert fam.R_hat is not None and fam.R_hat > R
        P = np.asarray(fam.argmin_p, dtype=float)[None, :]
        _, _, verdicts = on_sphere(st, fams[fam.name], P, 0.999 * R)
        assert verdicts == ["converged"]
