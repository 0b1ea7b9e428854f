method: rk4
rtol: 1.0e-7     # unused by fixed-step methods
atol: 1.0e-9
options:
  step_size: 1.0e-3
