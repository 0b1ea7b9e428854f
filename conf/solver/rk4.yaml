defaults:
  - /schema/solver/torchdiffeq@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

method: rk4
rtol: 1.0e-7     # unused by fixed-step methods
atol: 1.0e-9
options:
  step_size: 1.0e-3
continued: true  # unused: a fixed-grid method starts afresh each segment
compile: false   # only for the adaptive methods, with continued: true
