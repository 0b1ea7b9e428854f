# Concurrent-learning estimate of theta (eq:thetaHatDot); sigma modification (eq:ParameterUpdateSigmaMod) until the
# history stack is exciting. The paper gives the gains per experiment; the rest are the project's choices.
defaults:
  - /schema/estimator/concurrent_learning@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

_target_: aac_torch.learning.ConcurrentLearningEstimator
gamma_theta: 0.01
k_cl: 50.0
sigma2: 0.01           # sigma-modification gain before finite excitation
theta_hat0: 1.0        # a number for every parameter, or a list of p
theta_min: 0.1         # projection box, away from zero so that g(x, theta_hat) keeps its rank
theta_max: 10.0
projection_band: 0.01  # fraction of the box width in which the smooth projection acts
stack_size: 20         # M recorded points
dt_stack: 0.1          # a candidate point every dt_stack seconds
derivative: central    # xdot_j: exact (the plant's true derivative), central, five_point or backward differences
derivative_step: 1.0e-3    # finite-difference step h (s)
fe_threshold: 1.0e-3   # finite excitation holds once lambda_min(sum calY^T calY) exceeds this
