# The paper's WMR basis (section V.B): the six quadratic monomials of the regulation error, in the paper's order.
defaults:
  - polynomial

terms: [x1^2, x2^2, x3^2, x1x2, x2x3, x1x3]
