"""The basis interface shared by every value-function approximator."""

from __future__ import annotations

import torch
from torch import nn


class Basis(nn.Module):
    """Features phi(xbar) of the critic V_hat = Wc^T phi and of the actor.

    Subclasses set ``n_inputs`` and ``n_features`` and implement :meth:`forward` (B, N) and :meth:`jacobian`
    (B, N, n), the latter analytically: the laws evaluate it at every solver stage.
    """

    n_inputs: int
    n_features: int

    def forward(self, xbar: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def jacobian(self, xbar: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def features_and_jacobian(self, xbar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(phi, phi'), for bases that share work between the two."""
        return self(xbar), self.jacobian(xbar)

    def feature_names(self) -> list[str]:
        return [f"phi{k}" for k in range(self.n_features)]

    def extra_repr(self) -> str:
        return f"n_inputs={self.n_inputs}, n_features={self.n_features}"
