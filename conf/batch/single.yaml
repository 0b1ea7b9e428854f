# One run by default; batch.size=B adds B - 1 runs that start in a box around x0 and share the plant's theta
# (aac_torch.BatchSpec). For Monte Carlo over initial states and true parameters, pick batch=monte_carlo.
# Every key, its type and its default: docs/configuration.md (generated from the class signatures).
defaults:
  - /schema/batch/single@_here_
  - _self_

seed: ${seed}      # the top-level seed
