defaults:
  - /schema/solver/torchdiffeq@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

method: dopri8
rtol: 1.0e-9
atol: 1.0e-11
options:
  max_num_steps: 10000
continued: true   # carry the solver across stack recordings, restart it only where the stack changed; false: every segment
