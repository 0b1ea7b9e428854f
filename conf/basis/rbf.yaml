# Gaussian radial basis functions phi_k = exp(-|z - c_k|^2 / (2 s_k^2)) of z = xbar / scale, centred at the goal:
# phi_c(x) = phi(x) - phi(0) - phi'(0) x, so phi_c(0) = 0, phi_c'(0) = 0 (V_hat(0) = 0, u_hat(0) = 0) and
# phi_c = O(|x|^2) there (aac_torch.bases.RBFBasis, aac_torch.bases.CentredBasis).
# Every key, its type and its default: docs/configuration.md (generated from the class signatures).
defaults:
  - /schema/basis/rbf@_here_
  - _self_

seed: ${seed}      # the top-level seed
