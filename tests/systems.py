"""Generated test systems with known structure, written as study YAML.

``swing_ring(N)``: a ring of N delayed swing machines (ex:swingEq), 2N states. Machine i has
the angle deviation d_i = y_i - ye and the speed v_i = y_i'; neighbours on the ring are coupled
by the standard Kuramoto-type line flow K sin(y_j - y_i) (the classical power-network model
of identical machines on a cycle, as in Dorfler and Bullo's synchronisation survey):

    d_i' = v_i
    v_i' = -a v_i - at v_i(t - tau) + w - sin(d_i + ye)
           + K (sin(d_{i+1} - d_i) + sin(d_{i-1} - d_i))        (indices mod N)

The synchronous state d = v = 0 is the equilibrium of interest. The coupling linearises to
the ring Laplacian, whose eigenvalue for Fourier mode k is 4 sin^2(pi k / N); so the
characteristic equation splits into the scalar ones

    lambda^2 + a lambda + at lambda exp(-lambda tau) + cos(ye) + 4 K sin^2(pi k / N) = 0,

modes k and N - k coincide: every Hopf point of a mode 0 < k < N/2 is double
(:func:`ring_hopf_points` solves them in closed form). The family perturbs machine 0 only.
"""

from __future__ import annotations

import math

import numpy as np

A, AT, W = 0.05, 0.125, 0.5


def ring_states(N: int) -> list[str]:
    return [f"d{i}" for i in range(N)] + [f"v{i}" for i in range(N)]


def swing_ring(N: int, *, K: float = 0.2, tau: float = 20.0, range_=(0.0, 25.0),
               target: float | None = None, box_angle: float = 7.0, box_speed: float = 1.0,
               t_end: float = 200.0, equilibrium: bool = True) -> str:
    """The study YAML of the ring (module docstring), quotient norm as studies/swing.yaml."""
    rhs = []
    for i in range(N):
        nxt, prv = (i + 1) % N, (i - 1) % N
        rhs.append(f"    d{i}: v{i}")
        rhs.append(f"    v{i}: -a*v{i} - at*v{i}(t - tau) + w - sin(d{i} + ye) "
                   f"+ K*(sin(d{nxt} - d{i}) + sin(d{prv} - d{i}))")
    states = ring_states(N)
    box = ", ".join([f"d{i}: [{-box_angle}, {box_angle}]" for i in range(N)] +
                    [f"v{i}: [{-box_speed}, {box_speed}]" for i in range(N)])
    others = ", ".join(f"{s}: 0" for s in states if s not in ("d0", "v0"))
    lines = [
        "format: roa/1",
        f"name: ring of {N} delayed swing machines",
        "system:",
        f"  states: [{', '.join(states)}]",
        "  parameters:",
        f"    a: {A}", f"    at: {AT}", f"    w: {W}", f"    tau: {tau!r}", f"    K: {K!r}",
        "  constants:",
        "    ye: asin(w)",
        "  rhs:",
        *rhs,
    ]
    if equilibrium:
        lines.append(f"  equilibrium: [{', '.join('0' for _ in states)}]")
    lines += [
        "norm:",
        "  space: quotient",
        "  history: auto",
        "  outer: 2",
        "families:",
        "  - name: machine0",
        "    params: [p1, p2]",
        f"    phi: {{d0: p1, v0: p2, {others}}}",
        "scan:",
        "  scheme: star",
        "  rays: 8",
        "  radius: [0, 3]",
        "  step: 0.1",
        "  tolerance: 1.0e-2",
        "solver:",
        "  method: rk45",
        "  rtol: 1.0e-6",
        "  atol: 1.0e-8",
        f"  t_end: {t_end!r}",
        "  converged_below: 1.0e-3",
        "  diverged_above: 1.0e+3",
        "  escaped_above: 2.0",
        "  output_step: 0.1",
        "bifurcation:",
        "  parameter: tau",
        f"  range: [{range_[0]!r}, {range_[1]!r}]",
        f"  target: {tau if target is None else target!r}",
        "  equilibria:",
        f"    box: {{{box}}}",
        "  collocation: {intervals: 40, degree: 4}",
    ]
    return "\n".join(lines) + "\n"


def ring_residual(theta: np.ndarray, K: float) -> np.ndarray:
    """The angle equations of an equilibrium (v = 0), written independently of roa:
    w - sin(theta_i + ye) + K (sin(theta_{i+1} - theta_i) + sin(theta_{i-1} - theta_i))."""
    ye = math.asin(W)
    nxt, prv = np.roll(theta, -1), np.roll(theta, 1)
    return W - np.sin(theta + ye) + K * (np.sin(nxt - theta) + np.sin(prv - theta))


def ring_jacobian(theta: np.ndarray, K: float) -> np.ndarray:
    ye = math.asin(W)
    N = theta.size
    cn = np.cos(np.roll(theta, -1) - theta)
    cp = np.cos(np.roll(theta, 1) - theta)
    J = np.diag(-np.cos(theta + ye) - K * (cn + cp))
    idx = np.arange(N)
    J[idx, (idx + 1) % N] += K * cn
    J[idx, (idx - 1) % N] += K * cp
    return J


def ring_hopf_points(N: int, K: float, tau_max: float) -> list[tuple[float, float, int]]:
    """Closed-form Hopf points (tau, omega, multiplicity) of the synchronous state on
    (0, tau_max], sorted by tau. For mode k (c = cos(ye) + 4 K sin^2(pi k / N)) a root
    lambda = i omega needs at^2 omega^2 = (omega^2 - c)^2 + a^2 omega^2, i.e.
    omega^2 - c = +- omega sqrt(at^2 - a^2), and exp(-i omega tau) = (omega^2 - c - i a omega)
    / (i at omega) fixes tau modulo 2 pi / omega."""
    ye = math.asin(W)
    out: list[tuple[float, float, int]] = []
    s = math.sqrt(AT ** 2 - A ** 2)
    for k in range(N // 2 + 1):
        c = math.cos(ye) + 4.0 * K * math.sin(math.pi * k / N) ** 2
        mult = 1 if k == 0 or 2 * k == N else 2
        # (omega^2 - c) = +- s omega: omega = (+-s + sqrt(s^2 + 4c)) / 2
        for sign in (1.0, -1.0):
            om = 0.5 * (sign * s + math.sqrt(s * s + 4.0 * c))
            # -om^2 + c + i a om + i at om e^{-i om tau} = 0
            #   =>  e^{-i om tau} = (om^2 - c - i a om) / (i at om)
            z = (om * om - c - 1j * A * om) / (1j * AT * om)
            phase = -math.atan2(z.imag, z.real)          # om tau = phase mod 2 pi
            t0 = (phase % (2 * math.pi)) / om
            j = 0
            while t0 + 2 * math.pi * j / om <= tau_max:
                t = t0 + 2 * math.pi * j / om
                if t > 0:
                    out.append((t, om, mult))
                j += 1
    out.sort()
    return out
