# Monomials of the regulation error. degrees: all monomials of each total degree (order of
# itertools.combinations_with_replacement); terms: an explicit list such as [x1^2, x1x2] (1-based), which wins.
defaults:
  - /schema/basis/polynomial@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

_target_: aac_torch.bases.PolynomialBasis
degrees: [2]
terms: null
