# A sum of sinusoids per input channel i, optionally decaying and switched off at t_off (aac_torch.probing.SinesProbe):
#   p_i(t) = e^(-decay t) sum_k amplitudes[i][k] sin(frequencies[i][k] t + phases[i][k])  for t < t_off, else 0
# Each table is a number, a list (one per sine, the same on every channel) or a nested list (a row per input channel);
# they broadcast against each other. Frequencies in rad/s, phases in rad. Distinct frequencies per channel keep the
# channels uncorrelated, which the critic regressor's excitation needs when m > 1.
defaults:
  - /schema/probing/sines@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

_target_: aac_torch.probing.SinesProbe
amplitudes: 0.1
frequencies: [1.0, 2.3, 3.7]
phases: 0.0
decay: 0.0           # 1/s; 0 = sustained
t_off: null          # s; null = never off. Best a multiple of estimator.dt_stack (a segment boundary)
