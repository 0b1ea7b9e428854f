# @package _global_
# Validation against a known optimal solution: the drift-free linear plant xdot = theta B0 u with theta = 2 unknown.
# With A = 0 the Riccati equation gives V* = xbar^T P xbar exactly, so on the quadratic basis [x1^2, x1x2, x2^2] the
# ideal critic weights are W* = (P11, 2 P12, P22) and metrics.json reports critic_error = |Wc(T) - W*| / |W*|.
# The probe is sustained (the critic regressor w = phi' g u_hat must be PE while it learns) and off from 40 s, after
# which the state decays to the goal under the learned policy.
defaults:
  - override /plant: linear
  - override /basis: polynomial    # its default degrees [2]: [x1^2, x1x2, x2^2]
  - override /probing: sines
  - override /estimator: concurrent_learning

t_final: 60.0
x0: [1.0, -1.0]
x_d: [0.0, 0.0]

plant:
  B0: [[1.0, 0.0], [0.5, 1.0]]
  theta: 2.0

cost:
  Q: [2.0, 1.0]      # diag(2, 1)
  R: [1.0, 2.0]      # diag(1, 2)

critic:
  gamma_c: 10.0
  c1: 1.0
  c2: 100.0
  gamma: 1.0         # Gamma's rate below gamma_c: the error of a settled target then decays like (information)^-10,
                     # not 1/information, so the LS memory forgets the early fits made with theta_hat(0) = 0.5 and
                     # the first policies (with gamma = gamma_c, critic_error is 0.21 at 60 s)
  initial_weights: 1.0   # V_hat(0) = x1^2 + x1x2 + x2^2, positive definite, so the first policy stabilises

actor:
  gamma_a: 0.01
  gamma_a2: 0.5      # Wa follows Wc over seconds: the policy stays stabilising while the first critics, fitted with a
                     # wrong theta_hat, are replaced (with 5, some runs of batch.spread=1.5 diverge)
  initial_weights: 1.0

estimator:
  gamma_theta: 0.01  # k_cl large against gamma_theta: the CL term must dominate the gradient term, which pulls
  k_cl: 100.0        # theta_hat down while V_hat is large; gamma_theta k_cl lambda_min (up to ~40/s) sets the step
  sigma2: 0.01
  theta_hat0: 0.5
  theta_min: 0.1
  theta_max: 10.0

probing:             # two sines per channel, four distinct frequencies around the closed-loop poles (1.3, 3 rad/s),
  amplitudes: [[0.5, 0.5], [0.5, 0.5]]   # so x keeps turning in the plane and w = phi' g u_hat (quadratic in x) is PE
  frequencies: [[1.1, 2.9], [1.7, 3.7]]  # rad/s
  phases: 0.0
  decay: 0.0
  t_off: 40.0        # s, a stack recording time; from here the state decays to the goal under the learned policy
