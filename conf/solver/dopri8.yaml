# The adaptive Dormand-Prince 8 method, at tighter tolerances.
defaults:
  - /schema/solver/torchdiffeq@_here_
  - _self_

method: dopri8
rtol: 1.0e-9
atol: 1.0e-11
options:
  max_num_steps: 10000
