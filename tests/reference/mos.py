"""An independent reference: the method of steps with scipy's solve_ivp (tests only).

For a scalar DDE x'(t) = f(x(t), x(t - tau)) with x = phi on [-tau, 0): integrate interval by
interval [k tau, (k+1) tau], the delayed value read from the previous interval's dense output
(or phi). Nothing of roa's engine is used.
"""

import numpy as np
from scipy.integrate import solve_ivp


def method_of_steps(f, phi, x0, tau, t_end, rtol=1e-10, atol=1e-12, blowup=1e3):
    """Returns (t, x) samples and 'diverged' / 'converged' / 'open' at t_end."""
    prev = phi
    ts, xs = [], []
    x = x0
    k = 0
    while k * tau < t_end:
        a, b = k * tau, min((k + 1) * tau, t_end)
        past = prev

        def rhs(t, y, past=past):
            return [f(y[0], past(t - tau))]

        def big(t, y):
            return abs(y[0]) - blowup
        big.terminal = True
        sol = solve_ivp(rhs, (a, b), [x], method="DOP853", rtol=rtol, atol=atol,
                        dense_output=True, events=big)
        ts.append(sol.t)
        xs.append(sol.y[0])
        if sol.status == 1 or not np.all(np.isfinite(sol.y)):
            return np.concatenate(ts), np.concatenate(xs), "diverged"
        x = sol.y[0, -1]
        dense = sol.sol
        prev = (lambda s, d=dense: float(d(s)[0]))
        k += 1
    t, xv = np.concatenate(ts), np.concatenate(xs)
    tail = np.abs(xv[t >= t_end - tau]).max()
    return t, xv, ("converged" if tail < 1e-3 else "open")
