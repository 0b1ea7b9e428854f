# The adaptive Dormand-Prince 5(4) method (aac_torch.simulation.SolverSettings), carried across stack recordings.
# max_num_steps bounds the steps of one segment between stack recordings: a run that needs more is stiff beyond
# use (a blow-up) and ends as "diverged" instead of stalling.
# Every key, its type and its default: docs/configuration.md (generated from the class signatures).
defaults:
  - /schema/solver/torchdiffeq@_here_
  - _self_

options:
  max_num_steps: 10000
