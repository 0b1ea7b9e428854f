# The adaptive Dormand-Prince 8 method, at tighter tolerances. With dtype=float32, an rtol of at least 1.2e-8 (a tenth
# of float32's resolution; below it the steps shrink with the tolerance): solver.rtol=1e-7 solver.atol=1e-9.
defaults:
  - /schema/solver/torchdiffeq@_here_
  - _self_

method: dopri8
rtol: 1.0e-9
atol: 1.0e-11
options:
  max_num_steps: 10000
