# The classic fixed-step Runge-Kutta method: options.step_size is required (rtol and atol are unused); a fixed-grid
# method starts afresh at each stack recording.
defaults:
  - /schema/solver/torchdiffeq@_here_
  - _self_

method: rk4
options:
  step_size: 1.0e-3
