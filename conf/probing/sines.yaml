# A sum of sinusoids per input channel i, optionally decaying and switched off at t_off (aac_torch.probing.SinesProbe):
#   p_i(t) = e^(-decay t) sum_k amplitudes[i][k] sin(frequencies[i][k] t + phases[i][k])  for t < t_off, else 0
# Each table is a number, a list (one per sine, the same on every channel) or a nested list (a row per input channel);
# they broadcast against each other. Frequencies in rad/s, phases in rad. Distinct frequencies per channel keep the
# channels uncorrelated, which the critic regressor's excitation needs when m > 1.
# Every key, its type and its default: docs/configuration.md (generated from the class signatures).
defaults:
  - /schema/probing/sines@_here_
  - _self_
