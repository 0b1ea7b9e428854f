"""The basis interface shared by every value-function approximator."""

from __future__ import annotations

import torch
from torch import nn

from aac_torch.errors import ConfigError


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


class CentredBasis(Basis):
    """A basis built from raw features phi (e.g. radial or network ones), centred at the goal and calibrated:

        phi_c(xbar) = diag(gains) (phi(xbar) - phi(0) - phi'(0) xbar),      phi_c' = diag(gains) (phi' - phi'(0)).

    Then phi_c(0) = 0 and phi_c'(0) = 0, so V_hat(0) = 0 and u_hat(0) = 0 at the goal, and phi_c = O(|xbar|^2) there,
    the order a value function with its minimum at the goal has. Centring takes only constants and linear functions
    out of the span, and the gains change no span: they fix what a broadcast initial weight means. With
    ``calibrate`` the gains make the summed features curve at the goal like the summed full quadratic monomial basis
    (the paper's choice in both experiments): sum_k phi_c,k = 1/2 xbar^T (I + 1 1^T) xbar + O(|xbar|^3), so a scalar
    Wc(0) or Wa(0) starts near the goal from the same V_hat and policy as on the polynomial basis. Raw features do
    not give that on their own: a sum of Gaussians or of tanh units curves either way, and in the WMR experiment a
    sum with the wrong curvature sends the robot off (measured with calibrate false). The gains are the least-norm
    solution; a feature with no curvature at the goal gets gain 0, i.e. drops out. Keep float64: the centring
    subtracts O(1) numbers to leave O(|xbar|^2) ones.

    Subclasses set ``n_inputs`` and ``n_features``, implement :meth:`raw_features_and_jacobian` and call
    :meth:`centre` last in ``__init__``.
    """

    def raw_features_and_jacobian(self, xbar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The uncentred (phi (B, N), phi' (B, N, n))."""
        raise NotImplementedError

    def centre(self, calibrate: bool, key: str = "calibrate") -> None:
        """Store phi(0), phi'(0) and the gains (all ones without ``calibrate``); ``key`` names the argument that
        asked for the calibration, in the error of a basis that cannot reach it."""
        zero = torch.zeros(1, self.n_inputs, dtype=torch.get_default_dtype())
        phi0, jac0 = self.raw_features_and_jacobian(zero)
        self.register_buffer("phi0", phi0[0])
        self.register_buffer("jac0", jac0[0])
        gains = torch.ones(self.n_features, dtype=zero.dtype)
        if calibrate:
            if torch.is_inference_mode_enabled():
                raise RuntimeError("build a calibrated basis outside torch.inference_mode(): it differentiates phi'")
            # the Hessians at the goal, once, by autograd through the analytic Jacobian: (N, n, n)
            jacobian_at = lambda x: self.raw_features_and_jacobian(x)[1][0]  # noqa: E731
            hessians = torch.autograd.functional.jacobian(jacobian_at, zero)[:, :, 0]
            curvature = hessians.reshape(self.n_features, -1).T  # (n^2, N)
            target = (torch.eye(self.n_inputs, dtype=zero.dtype) + 1.0).reshape(-1)
            gains = torch.linalg.pinv(curvature) @ target  # the least-norm gains
            if (curvature @ gains - target).abs().max() > torch.finfo(zero.dtype).eps ** 0.5 * target.abs().max():
                need = self.n_inputs * (self.n_inputs + 1) // 2
                raise ConfigError(key, f"features whose curvatures at the goal span the symmetric {self.n_inputs} x "
                                  f"{self.n_inputs} matrices (at least {need} distinct ones; a mirrored pair gives "
                                  "one), or false", f"{self.n_features} features")
        self.register_buffer("gains", gains)

    def forward(self, xbar: torch.Tensor) -> torch.Tensor:
        return self.features_and_jacobian(xbar)[0]

    def jacobian(self, xbar: torch.Tensor) -> torch.Tensor:
        return self.features_and_jacobian(xbar)[1]

    def features_and_jacobian(self, xbar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        phi, jac = self.raw_features_and_jacobian(xbar)
        phi = phi - self.phi0 - xbar @ self.jac0.T
        return phi * self.gains, (jac - self.jac0) * self.gains[:, None]
