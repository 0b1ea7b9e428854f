# Features from a fixed random network (seeded, never trained): the last hidden layer h_L of
# h_l = sigma(W_l h_(l-1) + b_l), h_0 = xbar / scale, with W_l ~ N(0, weight_std^2 / fan_in), b_l ~ N(0, bias_std^2),
# centred at the goal: phi_c(x) = h_L(x) - h_L(0) - h_L'(0) x, so phi_c(0) = 0, phi_c'(0) = 0 and
# phi_c = O(|x|^2) there (aac_torch/bases/mlp.py, aac_torch/bases/base.py CentredBasis).
defaults:
  - /schema/basis/mlp@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

_target_: aac_torch.bases.MLPBasis
hidden: [64]         # hidden widths; the last is the number of features (>= 36 for the IBVS calibration)
activation: softplus # softplus, tanh, sigmoid, silu or sin; convex softplus units keep the calibrated sum a bowl
seed: ${seed}        # seeds the weights (the top-level seed)
scale: 3.0           # h_0 = xbar / scale (a number or a list of n): keeps an experiment's errors off saturation
weight_std: 1.0
bias_std: 1.0        # > 0: with tanh or sin, zero biases give an odd network with no curvature at the goal
calibrate: true      # as in rbf.yaml: the summed features curve at the goal like the summed quadratic monomials
