# Gaussian radial basis functions phi_k = exp(-|z - c_k|^2 / (2 s_k^2)) of z = xbar / scale, centred at the goal:
# phi_c(x) = phi(x) - phi(0) - phi'(0) x, so phi_c(0) = 0, phi_c'(0) = 0 (V_hat(0) = 0, u_hat(0) = 0) and
# phi_c = O(|x|^2) there (aac_torch/bases/rbf.py, aac_torch/bases/base.py CentredBasis).
defaults:
  - /schema/basis/rbf@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

_target_: aac_torch.bases.RBFBasis
layout: random     # random: n_centres drawn uniformly in the box [low, high] (seeded); grid: counts per dimension
n_centres: 40      # random layout: how many centres to draw (with symmetric: 80 centres, 40 >= 36 pairs for n = 8)
counts: 3          # grid layout: centres per dimension, a number or a list of n (prod(counts) in all: 27 for n = 3)
low: -1.0          # the box of centres, in units of z: a number or a list of n
high: 1.0
width: 1.0         # Gaussian width s in units of z: one number, or a list of one per centre (draws, then mirrors)
symmetric: true    # add the mirror image -c of every centre: features in pairs phi(z), phi(-z), an even V_hat
seed: ${seed}      # seeds the random centres (the top-level seed)
scale: 4.0         # z = xbar / scale (a number or a list of n): fits box and widths to an experiment's errors
calibrate: true    # gains so that the summed features curve at the goal like the summed quadratic monomials, so a
                   # broadcast initial weight starts from the polynomial basis's V_hat near the goal; false: raw
