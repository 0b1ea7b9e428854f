# Concurrent-learning estimate of theta (eq:thetaHatDot); sigma modification (eq:ParameterUpdateSigmaMod) until the
# history stack is exciting (aac_torch.learning.ConcurrentLearningEstimator). The paper gives the gains per
# experiment; the rest are the project's choices.
# Every key, its type and its default: docs/configuration.md (generated from the class signatures).
defaults:
  - /schema/estimator/concurrent_learning@_here_
  - _self_
