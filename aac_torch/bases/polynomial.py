"""Monomial features: all monomials of chosen total degrees, or an explicit list of terms."""

from __future__ import annotations

import itertools
import math
import re
from typing import Sequence

import torch

from aac_torch.bases.base import Basis
from aac_torch import memory
from aac_torch.errors import ConfigError, check_count
from aac_torch.module_parts import Part

_FACTOR = re.compile(r"x(\d+)(?:\^(\d+))?")


def parse_term(term: str, n_inputs: int) -> list[int]:
    """Exponents of one monomial written as in the paper: ``"x1^2"``, ``"x1x2"`` or ``"x1*x3^2"`` (1-based)."""
    text = term.replace(" ", "").replace("*", "")
    exponents = [0] * n_inputs
    position = 0
    for match in _FACTOR.finditer(text):
        if match.start() != position:
            break
        index = int(match.group(1)) - 1
        if not 0 <= index < n_inputs:
            raise ConfigError("terms", f"variables x1..x{n_inputs}", term)
        exponents[index] += int(match.group(2) or 1)
        if exponents[index] > MAX_DEGREE:
            raise ConfigError("terms", f"monomials of degree at most {MAX_DEGREE} in each variable", term)
        position = match.end()
    if position != len(text) or position == 0:
        raise ConfigError("terms", "monomials such as 'x1^2' or 'x1x2'", term)
    return exponents


MAX_DEGREE = 64  # far beyond any basis a critic learns; a huge degree would enumerate monomials without end


def _listed(value: object, key: str = "terms") -> list:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ConfigError(key, "a list", value)
    return list(value)


def _exponents(term: object, n_inputs: int) -> list[int]:
    """One term given as a row of exponents, checked: n_inputs non-negative integers."""
    expected = f"monomials such as 'x1^2', or rows of {n_inputs} non-negative integer exponents"
    if isinstance(term, (str, bytes)) or not isinstance(term, Sequence) or len(term) != n_inputs:
        raise ConfigError("terms", expected, term)
    return [check_count("terms", e, minimum=0, maximum=MAX_DEGREE) for e in term]


def monomial_exponents(n_inputs: int, degrees: Sequence[int]) -> list[list[int]]:
    """Every monomial of each total degree, degrees in the order given and, within one degree, in the order of
    ``itertools.combinations_with_replacement`` (x1^2, x1x2, x1x3, x2^2, x2x3, x3^2 for n = 3, degree 2)."""
    exponents = []
    for degree in degrees:
        for combo in itertools.combinations_with_replacement(range(n_inputs), degree):
            row = [0] * n_inputs
            for index in combo:
                row[index] += 1
            exponents.append(row)
    return exponents


def _format_term(row: Sequence[int]) -> str:
    factors = [f"x{i + 1}" + (f"^{e}" if e > 1 else "") for i, e in enumerate(row) if e > 0]
    return "".join(factors) or "1"


class PolynomialBasis(Basis):
    """phi_k(xbar) = prod_i xbar_i^E[k, i] with an analytic Jacobian.

    Give ``degrees`` (e.g. ``[2]`` for the full quadratic basis, ``[2, 4]``) or ``terms`` (strings as in the paper,
    e.g. ``["x1^2", "x2^2", "x3^2", "x1x2", "x2x3", "x1x3"]``, or rows of exponents); ``terms`` wins when both are set.

    A basis of quadratic terms only (every total degree 2, the paper's choice) is evaluated as one matrix product:
    phi'(xbar) = (xbar @ D) reshaped to (N, n), with D (n, N*n) the constant coefficients of the linear Jacobian
    (D[j, k*n + i] = d^2 phi_k / dx_i dx_j), and phi = 1/2 phi' xbar (Euler's theorem for a homogeneous quadratic).
    Every other basis takes the general route of powers and products.

    Parameters
    ----------
    n_inputs : int
        n, the size of the regulation error xbar (the builder passes the plant's).
    degrees : Sequence[int] | None
        All monomials of each total degree, in the order of itertools.combinations_with_replacement; ``[2]`` is the
        full quadratic basis.
    terms : Sequence[str | Sequence[int]] | None
        An explicit list of monomials such as ``[x1^2, x1x2]`` (1-based), or rows of exponents, which wins over
        ``degrees``.
    """

    jacobian_tested = True  # against autograd by tests/test_bases.py, so not again at every build
    hessians = Part()  # read at every evaluation (aac_torch/module_parts.py)

    def __init__(self, n_inputs: int, degrees: Sequence[int] | None = (2,),
                 terms: Sequence[str | Sequence[int]] | None = None):
        super().__init__()
        n_inputs = check_count("n_inputs", n_inputs)
        if terms is not None:  # given, it wins, and an empty list is refused (it fell back on degrees)
            rows = [parse_term(t, n_inputs) if isinstance(t, str) else _exponents(t, n_inputs) for t in _listed(terms)]
            if not rows:
                raise ConfigError("terms", "at least one monomial, or null for degrees", list(terms))
        elif degrees:
            degrees = [check_count("degrees", d, maximum=MAX_DEGREE) for d in _listed(degrees, "degrees")]
            # the features' count before they are made: C(n + d - 1, d) monomials of total degree d
            count = sum(math.comb(n_inputs + d - 1, d) for d in set(degrees))
            memory.require(count * count * torch.finfo(torch.get_default_dtype()).bits / 8, "degrees", degrees,
                           "a basis (with the critic's N x N Gamma per run)")
            rows = monomial_exponents(n_inputs, degrees)
        else:
            raise ConfigError("degrees", "a list of total degrees or terms", degrees)
        if len({tuple(row) for row in rows}) < len(rows):  # a feature twice: a basis that is not one (singular Gamma)
            key, given = ("terms", list(_listed(terms))) if terms else ("degrees", degrees)
            raise ConfigError(key, "distinct features (each term, or each total degree, once)", given)
        self.n_inputs = n_inputs
        self.n_features = len(rows)
        self.register_buffer("exponents", torch.tensor(rows, dtype=torch.get_default_dtype()))
        self.quadratic = all(sum(row) == 2 for row in rows)
        if self.quadratic:
            self.register_buffer("hessians", self._hessian_operator(rows), persistent=False)

    def _hessian_operator(self, rows: list[list[int]]) -> torch.Tensor:
        """D (n, N*n) for quadratic terms: D[j, k*n + i] is the constant second derivative of phi_k in x_i and x_j,
        so that phi'_ki = sum_j xbar_j D[j, k*n + i] (2 for xi^2 at i = j; 1 for xixj at (i, j) and (j, i))."""
        n = self.n_inputs
        hessians = torch.zeros(len(rows), n, n, dtype=torch.get_default_dtype())  # (N, n_i, n_j)
        for k, row in enumerate(rows):
            factors = [i for i, e in enumerate(row) for _ in range(e)]  # the two variables of the term
            i, j = factors
            hessians[k, i, j] += 1.0
            hessians[k, j, i] += 1.0
        return hessians.permute(2, 0, 1).reshape(n, len(rows) * n).contiguous()

    def feature_names(self) -> list[str]:
        return [_format_term(row) for row in self.exponents.long().tolist()]

    def feature_labels(self, variables: Sequence[str] | None = None) -> list[str]:
        """The monomials as mathtext (without the $), e.g. ``\\bar{x}_{1}^{2}\\bar{x}_{2}`` or, given the plant's
        names as ``variables``, ``\\bar{X}^{2}\\bar{Y}``."""
        names = list(variables) if variables is not None else [rf"\bar{{x}}_{{{i + 1}}}" for i in range(self.n_inputs)]
        labels = []
        for row in self.exponents.long().tolist():
            factors = [names[i] + (f"^{{{e}}}" if e > 1 else "") for i, e in enumerate(row) if e]
            labels.append("".join(factors) or "1")
        return labels

    def _powers(self, xbar: torch.Tensor) -> torch.Tensor:
        return xbar[:, None, :] ** self.exponents  # (B, N, n); 0 ** 0 = 1

    def forward(self, xbar: torch.Tensor) -> torch.Tensor:
        if self.quadratic:
            return self.features_and_jacobian(xbar)[0]
        return self._powers(xbar).prod(dim=-1)

    def jacobian(self, xbar: torch.Tensor) -> torch.Tensor:
        if self.quadratic:  # phi' = H xbar, without phi (the laws' rates read phi' alone)
            return (xbar @ self.hessians).view(xbar.shape[0], self.n_features, self.n_inputs)  # phi' (B, N, n)
        return self.features_and_jacobian(xbar)[1]

    def features_and_jacobian(self, xbar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.quadratic:
            jacobian = self.jacobian(xbar)
            return 0.5 * torch.bmm(jacobian, xbar.unsqueeze(2)).squeeze(2), jacobian  # phi = 1/2 phi' xbar
        powers = self._powers(xbar)
        # d/dx_i x_i^e = e x_i^(e-1); the clamp keeps 0 ** -1 out where e = 0 (the factor e is zero there anyway)
        derivatives = self.exponents * xbar[:, None, :] ** (self.exponents - 1).clamp(min=0)
        columns = []
        for i in range(self.n_inputs):
            factors = powers.clone()
            factors[..., i] = derivatives[..., i]
            columns.append(factors.prod(dim=-1))
        return powers.prod(dim=-1), torch.stack(columns, dim=-1)
