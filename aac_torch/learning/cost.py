"""The local cost r(xbar, u) = Q(xbar) + u^T R u (eq:localCost)."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from aac_torch.errors import ConfigError


def as_matrix(value: float | Sequence, size: int, key: str) -> torch.Tensor:
    """A square matrix from config: a scalar s gives s I, a flat list its diagonal, a nested list the matrix."""
    try:
        matrix = torch.as_tensor(value, dtype=torch.get_default_dtype())
    except (TypeError, ValueError):
        raise ConfigError(key, f"a number, a list of {size} or a {size}x{size} matrix", value) from None
    if matrix.ndim == 0:
        matrix = matrix * torch.eye(size)
    elif matrix.ndim == 1 and matrix.shape[0] == size:
        matrix = torch.diag(matrix)
    if matrix.shape != (size, size):
        raise ConfigError(key, f"a number, a list of {size} or a {size}x{size} matrix", value)
    if not torch.isfinite(matrix).all():
        raise ConfigError(key, "finite entries", value)
    return matrix


def _check_symmetric(matrix: torch.Tensor, key: str, value: object) -> None:
    if not torch.allclose(matrix, matrix.T, rtol=1e-10, atol=1e-12):
        raise ConfigError(key, "a symmetric matrix", value)


class QuadraticCost(nn.Module):
    """Q(xbar) = xbar^T Q xbar with Q symmetric positive semidefinite, and R symmetric positive definite."""

    def __init__(self, n: int, m: int, Q: float | Sequence = 1.0, R: float | Sequence = 1.0):
        super().__init__()
        q_matrix, r_matrix = as_matrix(Q, n, "cost.Q"), as_matrix(R, m, "cost.R")
        _check_symmetric(q_matrix, "cost.Q", Q)
        _check_symmetric(r_matrix, "cost.R", R)
        if torch.linalg.eigvalsh(q_matrix).min() < -1e-12 * max(1.0, q_matrix.abs().max().item()):
            raise ConfigError("cost.Q", "a positive semidefinite matrix", Q)
        if torch.linalg.eigvalsh(r_matrix).min() <= 0:
            raise ConfigError("cost.R", "a positive definite matrix", R)
        self.register_buffer("Q", q_matrix)
        self.register_buffer("R", r_matrix)
        self.register_buffer("R_inv", torch.linalg.inv(r_matrix))

    def state_cost(self, xbar: torch.Tensor) -> torch.Tensor:
        """Q(xbar): (B,)."""
        return torch.einsum("bi,ij,bj->b", xbar, self.Q, xbar)

    def control_cost(self, u: torch.Tensor) -> torch.Tensor:
        """u^T R u: (B,)."""
        return torch.einsum("bi,ij,bj->b", u, self.R, u)

    def forward(self, xbar: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.state_cost(xbar) + self.control_cost(u)
