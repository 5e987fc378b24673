"""Tableaus check themselves; their continuous extensions have the documented order."""

import numpy as np
import pytest

from roa_cli.dde.tableau import TABLEAUS, ButcherTableau


def one_step(tab, h):
    """Stages of y' = y from y0 = 1 over a step h: returns K (s,)."""
    K = np.zeros(tab.stages)
    for i in range(tab.stages):
        K[i] = 1.0 + h * (tab.A[i, :i] @ K[:i])
    return K


@pytest.mark.parametrize("name", sorted(TABLEAUS))
def test_step_order(name):
    tab = TABLEAUS[name]
    errs = [abs(1 + h * tab.b @ one_step(tab, h) - np.exp(h)) for h in (0.1, 0.05)]
    assert np.log2(errs[0] / errs[1]) == pytest.approx(tab.order + 1, abs=0.2)


@pytest.mark.parametrize("name", sorted(TABLEAUS))
def test_dense_output_order(name):
    tab = TABLEAUS[name]
    sig = 0.37
    errs = []
    for h in (0.1, 0.05):
        K = one_step(tab, h)
        errs.append(abs(1 + h * tab.dense_weights(np.array(sig)) @ K - np.exp(sig * h)))
    assert np.log2(errs[0] / errs[1]) == pytest.approx(tab.dense_order + 1, abs=0.25)


@pytest.mark.parametrize("name", sorted(TABLEAUS))
def test_dense_output_hits_both_ends(name):
    tab = TABLEAUS[name]
    assert np.allclose(tab.dense_weights(np.array(0.0)), 0.0)
    assert np.allclose(tab.dense_weights(np.array(1.0)), tab.b)


def test_embedded_pair_error_order():
    tab = TABLEAUS["rk45"]
    est = [abs(h * tab.e @ one_step(tab, h)) for h in (0.1, 0.05)]
    assert np.log2(est[0] / est[1]) == pytest.approx(tab.error_order + 1, abs=0.2)


def test_a_broken_tableau_is_refused():
    good = TABLEAUS["rk4"]
    with pytest.raises(ValueError, match="order condition"):
        ButcherTableau(name="bad", c=good.c, A=good.A, b=good.b + [0.01, -0.01, 0, 0], e=None,
                       order=4, error_order=4, fsal=False, dense=good.dense, dense_order=3)
    with pytest.raises(ValueError, match="row sums"):
        ButcherTableau(name="bad", c=good.c + [0, 0.1, 0, 0], A=good.A, b=good.b, e=None,
                       order=4, error_order=4, fsal=False, dense=good.dense, dense_order=3)
