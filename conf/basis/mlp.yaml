# Features from a fixed random network (seeded, never trained): the last hidden layer h_L of
# h_l = sigma(W_l h_(l-1) + b_l), h_0 = xbar / scale, with W_l ~ N(0, weight_std^2 / fan_in), b_l ~ N(0, bias_std^2),
# centred at the goal: phi_c(x) = h_L(x) - h_L(0) - h_L'(0) x, so phi_c(0) = 0, phi_c'(0) = 0 and
# phi_c = O(|x|^2) there (aac_torch.bases.MLPBasis, aac_torch.bases.CentredBasis).
# Every key, its type and its default: docs/configuration.md (generated from the class signatures).
defaults:
  - /schema/basis/mlp@_here_
  - _self_

seed: ${seed}        # the top-level seed
