"""A drift-free linear plant with an unknown scalar input gain: xdot = theta B0 u, a validation case whose optimal
value is known in closed form."""

from __future__ import annotations

from typing import Sequence

import torch

from aac_torch.config_values import as_numbers
from aac_torch.errors import ConfigError, check_gains
from aac_torch.plants.base import DriftFreePlant


def _symmetric_sqrt(matrix: torch.Tensor) -> torch.Tensor:
    values, vectors = torch.linalg.eigh(matrix)
    return vectors @ torch.diag_embed(values.clamp(min=0).sqrt()) @ vectors.transpose(-1, -2)


class LinearDriftFree(DriftFreePlant):
    """xdot = theta B0 u with B0 (n, m) known and theta > 0 unknown (p = 1): g = theta B0, Y = vec(B0).

    With A = 0 the algebraic Riccati equation of the cost xbar^T Q xbar + u^T R u reads P M P = Q with
    M = B R^-1 B^T and B = theta B0; for B0 of full row rank its positive definite solution is

        P = M^(-1/2) (M^(1/2) Q M^(1/2))^(1/2) M^(-1/2),

    so V*(xbar) = xbar^T P xbar and u* = -R^-1 B^T P xbar (see :meth:`optimal_value_matrix`).

    Parameters
    ----------
    B0 : Sequence[Sequence[float]]
        The known input matrix B0 (n x m), as a nested list. For B0 of full row rank the plant knows its optimal
        value, so metrics.json reports critic_error against the exact optimal critic weights on a quadratic basis.
    theta : float
        The true scalar input gain theta > 0, unknown to the controller (p = 1).
    """

    param_names = (r"\theta",)

    def __init__(self, B0: Sequence[Sequence[float]] = ((1.0, 0.0), (0.5, 1.0)), theta: float = 2.0):
        b0 = as_numbers(B0)
        if b0 is None:
            raise ConfigError("B0", "an n x m matrix (a nested list)", B0)
        if b0.ndim != 2 or 0 in b0.shape or not torch.isfinite(b0).all():
            raise ConfigError("B0", "an n x m matrix of finite numbers (a nested list)", B0)
        check_gains(positive={"theta": theta})
        n, m = b0.shape
        super().__init__(n=n, m=m, p=1)
        self.state_names = tuple(f"x_{i + 1}" for i in range(n))
        self.input_names = tuple(f"u_{j + 1}" for j in range(m))
        self.register_buffer("B0", b0)
        self.set_theta_true([float(theta)])

    def regressor(self, x: torch.Tensor) -> torch.Tensor:
        # column-major vec(B0): column j of B0 is entries j*n ... j*n + n - 1
        return self.B0.T.reshape(1, self.n * self.m, 1).expand(x.shape[0], -1, -1)

    def optimal_value_matrix(self, Q: torch.Tensor, R: torch.Tensor) -> torch.Tensor | None:
        """P (n, n) of V* = xbar^T P xbar for the true theta, or None where B0 lacks full row rank (no stabilising
        solution: some direction of x cannot be moved); (B, n, n) for per-run parameters, Q (B, n, n) or R (B, m, m)."""
        b = self.theta_true.reshape(-1, 1, 1) * self.B0  # (1 or B, n, m)
        m_matrix = b @ torch.linalg.solve(R, b.transpose(-1, -2))
        m_matrix = (m_matrix + m_matrix.transpose(-1, -2)) / 2
        values, vectors = torch.linalg.eigh(m_matrix)
        if (values.min(dim=-1).values <= 1e-12 * values.max(dim=-1).values.clamp(min=1.0)).any():
            return None
        root = vectors @ torch.diag_embed(values.sqrt()) @ vectors.transpose(-1, -2)
        inverse_root = vectors @ torch.diag_embed(values.rsqrt()) @ vectors.transpose(-1, -2)
        p = inverse_root @ _symmetric_sqrt(root @ Q @ root) @ inverse_root
        p = (p + p.transpose(-1, -2)) / 2
        return p if self.theta_true.ndim == 2 or Q.ndim == 3 or R.ndim == 3 else p[0]
