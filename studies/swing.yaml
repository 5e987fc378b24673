# The delayed swing equation of the paper, Example ex:swingEq.
#
#   y'' + a y' + at y'(t - tau) + sin(y) = w,   x = [y - ye, y'],   ye = asin(w)
#
# in state space form eq:delayedSwingEq with the parameters eq:param_swing_eq. The paper's
# numbers for this study (tau = 20): min_k R^k_Q = R^3_Q = 0.65 (primary, the cos family),
# R^T_Q = 0.503 (secondary, constant family, fig:Secondary), R^LC_Q = 0.507 (limit cycle).
format: roa/1
name: delayed swing equation
description: >-
  Swing equation with delayed damping (ex:swingEq, eq:delayedSwingEq, eq:param_swing_eq):
  upper bounds on the radius of attraction of x_e = 0 in the quotient space Q (eq:QNorm_PC).

system:
  states: [x1, x2]                 # x1 = y - ye (angle), x2 = y' (angular velocity)
  parameters:                      # eq:param_swing_eq
    a: 0.05                        # instantaneous damping
    at: 0.125                      # delayed damping (tilde a)
    w: 0.5                         # drive, w in (0, 1)
    tau: 20                        # the delay
  constants:
    ye: asin(w)                    # the equilibrium angle y_e = arcsin(w)
  rhs:                             # eq:delayedSwingEq
    x1: x2
    x2: -a*x2 - at*x2(t - tau) + w - sin(x1 + ye)
  equilibrium: [0, 0]              # x_e = [0, 0]

norm:                              # (i) selection of the state space: eq:QNorm_PC
  space: quotient                  # Q = PC / {phi_1(0) = 0, phi_2 = 0}
  history: auto                    # the delayed states: [x2] (the x1 history is irrelevant)
  outer: 2                         # ||phi||_Q = sqrt(|phi_1(0)|^2 + ||phi_2||_C^2)

families:                          # (ii) primary initial functions, phi_1 = p1 (eq:phi1p1)
  - name: constant                 # phi_2^1 = p2 (fig:DOA_pixel_const)
    params: [p1, p2]
    phi: {x1: p1, x2: p2}
  - name: jump                     # phi_2^2 = p2 chi_{0}(theta) (eq:Initial_stepFunctions)
    params: [p1, p2]
    phi: {x1: p1, x2: p2*at0(theta)}
  - name: cos                      # phi_2^3 = p2 cos(omega theta), omega = 4 pi/tau (fig:ROA_pixel)
    params: [p1, p2]
    phi: {x1: p1, x2: p2*cos(4*pi/tau*theta)}
  - name: sin                      # phi_2^4 = p2 sin(omega theta), omega = 4 pi/tau (fig:ROA_pixel)
    params: [p1, p2]
    phi: {x1: p1, x2: p2*sin(4*pi/tau*theta)}
  - name: constant0                # Phi^0 = {phi = [0, -p]} of fig:limit_cycles_norms
    params: [p]
    phi: {x1: 0, x2: -p}

scan:                              # (iii) star-like scheme of fig:p1_p2_plane
  scheme: star
  rays: 72                         # equidistant directions in the (p1, p2) plane
  radius: [0, 3]
  step: 0.05
  tolerance: 1.0e-3
  grid: {p1: [-1.5, 1.5, 101], p2: [-1.5, 1.5, 101]}   # fig:ROA_pixel: roa scan --scheme grid

solver:                            # sec:SimApproach
  method: rk45
  rtol: 1.0e-6
  atol: 1.0e-8
  t_end: 2000                      # t_num
  converged_below: 1.0e-3          # delta_num of eq:hat_D_X_numerical
  diverged_above: 1.0e+3
  escaped_above: 2.0
  output_step: 0.05

bifurcation:                       # (v) sec:BifApproach, fig:limit_cycles
  parameter: tau
  range: [0, 25]                   # from the delay-free end
  target: 20                       # the limit cycle of fig:limit_cycle_x0 (R^LC_Q = 0.507)
  equilibria:
    box: {x1: [-7, 7], x2: [-1, 1]}
  collocation: {intervals: 40, degree: 4}

sweep:                             # fig:limit_cycles_norms: bounds over the delay
  parameter: tau
  values: {from: 1, to: 25, num: 49}
  families: [constant0]
