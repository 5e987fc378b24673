# The scalar nonlinear RFDE of the paper, Example ex:scalarExample (eq:scalarExample):
#
#   x'(t) = -x(t) - x(t - tau) + x(t)^3,   x(theta) = phi(theta), theta in [-tau, 0]
#
# with tau = 5 (fig:scalarExample, the second row). The paper's number for this study:
# R_PC <= R_hat_PC(Phi) = min_i R_hat^i_PC = 0.4.
format: roa/1
name: scalar example, tau = 5
description: >-
  Scalar RFDE x' = -x - x(t - tau) + x^3 (ex:scalarExample) with tau = 5 in PC([-tau, 0], R):
  four one-parameter families of initial functions (fig:scalarExample).

system:
  states: [x]
  parameters:
    tau: 5
  rhs:                             # eq:scalarExample
    x: -x - x(t - tau) + x**3
  equilibrium: [0]                 # the zero equilibrium (the others, +-sqrt(2), are unstable)

norm:                              # PC with the uniform norm (sec:consequecesSpace)
  space: pc

families:                          # the four families of fig:scalarExample, |phi|_C = |p|
  - name: constant                 # phi = p
    params: [p]
    phi: {x: p}
  - name: linear_increasing        # phi = p (theta + tau) / tau
    params: [p]
    phi: {x: p*(theta + tau)/tau}
  - name: jump                     # phi = p chi_{0}(theta) (fig:scalar_step5)
    params: [p]
    phi: {x: p*at0(theta)}
  - name: linear_decreasing        # phi = p theta / tau (fig:scalar_lin_dec5)
    params: [p]
    phi: {x: p*theta/tau}

scan:                              # sec:primary: increase |p| until convergence fails
  scheme: star
  rays: 2                          # one parameter: the directions +p and -p
  radius: [0, 3]
  step: 0.1
  tolerance: 1.0e-3

solver:                            # sec:SimApproach
  method: rk45
  rtol: 1.0e-6
  atol: 1.0e-8
  t_end: 1000                      # t_num. At tau = 5 the zero solution is only weakly
                                   # damped: constant p = 0.2 needs t = 265 to get below
                                   # delta_num (p = 0.365: t = 373), so t_end = 100 would
                                   # leave them all 'undecided'. Diverging ones blow up in
                                   # finite time (p = 0.368: at t = 102).
  converged_below: 1.0e-3          # delta_num
  diverged_above: 1.0e+3
  escaped_above: 2.0
  output_step: 0.05

bifurcation:                       # sec:BifApproach: no Hopf points, equilibria 0 and +-sqrt(2)
  parameter: tau
  range: [0, 10]
  equilibria:
    box: {x: [-3, 3]}
