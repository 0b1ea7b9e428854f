# Monomials of the regulation error (aac_torch.bases.PolynomialBasis). degrees: all monomials of each total degree
# (order of itertools.combinations_with_replacement); terms: an explicit list such as [x1^2, x1x2] (1-based), which wins.
# Every key, its type and its default: docs/configuration.md (generated from the class signatures).
defaults:
  - /schema/basis/polynomial@_here_
  - _self_
