"""Step-size control and breakpoint propagation."""

import numpy as np

from roa_cli.dde.controller import Controller, propagated_breakpoints


def test_breakpoints_single_delay():
    bp = propagated_breakpoints(np.array([0.0]), (1.0,), 10.0, levels=3)
    assert list(bp) == [1.0, 2.0, 3.0, 10.0]


def test_breakpoints_two_delays_and_interior_jump():
    bp = propagated_breakpoints(np.array([-0.5, 0.0]), (1.0, 1.5), 4.0, levels=2)
    expected = sorted({0.5, 1.0, 1.0 + 0.5 - 0.5 + 0.5, 1.5, 2.0, 2.5, 3.0, 1.5 - 0.5, 3.0 - 0.5,
                       2.5 - 0.5, 4.0})
    assert np.allclose(bp, expected)


def test_factor_limits_and_rejection():
    c = Controller(rtol=1e-6, atol=1e-8, q=4)
    f = c.factor(np.array([0.0, 1e-12, 1.0, 1e6, np.inf]), np.array([True, True, True, False, False]))
    assert f[0] == c.max_factor and f[1] == c.max_factor
    assert f[2] == c.safety
    assert f[3] == c.min_factor and f[4] == c.min_factor


def test_error_norm_is_rowwise():
    c = Controller(rtol=1e-3, atol=1e-6, q=2)
    err = np.array([[1e-6, 0.0], [1e-3, 1e-3]])
    y = np.zeros((2, 2))
    e = c.error_norm(err, y, y)
    assert np.allclose(e, [np.sqrt(0.5), 1e3])
    assert np.allclose(c.error_norm(err[1:], y[1:], y[1:]), e[1:])
