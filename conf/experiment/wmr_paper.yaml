# @package _global_
# The wheeled mobile robot of the paper, section V.B, with every number the paper gives; what it leaves open (stack
# size and interval, derivative step, projection bounds, sigma2, the solver tolerances, the horizon of 20 s) keeps
# the project's defaults (docs/configuration.md). The plant's true (a, b) = (1.5, 1.0) are its defaults.
defaults:
  - override /plant: wmr
  - override /basis: wmr_paper     # the paper's six quadratic terms (conf/basis/wmr_paper.yaml)
  - override /probing: paper
  - override /estimator: concurrent_learning

t_final: 20.0
x0: [2.0, 2.0, 0.7853981633974483]        # (X, Y, psi) = (2, 2, pi/4)
x_d: [0.0, 0.0, 1.5707963267948966]       # (0, 0, pi/2)
theta_range: [[1.0, 2.0], [0.5, 1.5]]   # batch=monte_carlo: true (a, b) drawn from these

cost:
  Q: 2.0             # 2 I3
  R: 1.0             # I2

critic:
  gamma_c: 10.0
  c1: 10.0
  initial_weights: 5.0

actor:
  gamma_a2: 10.9
  initial_weights: 10.0

estimator:           # gamma_theta 0.01 and k_cl 50 (the paper's) are the defaults
  theta_hat0: [1.0, 0.5]
