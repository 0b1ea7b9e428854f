# Drift-free linear plant xdot = theta B0 u (aac_torch.plants.LinearDriftFree): B0 (n x m) known, theta > 0 unknown
# (p = 1). For B0 of full row rank the plant knows its optimal value xbar^T P xbar (the Riccati equation with A = 0),
# so metrics.json reports critic_error against the exact optimal critic weights on a quadratic basis.
# Every key, its type and its default: docs/configuration.md (generated from the class signatures).
defaults:
  - /schema/plant/linear@_here_
  - _self_
