"""The critic: V_hat = Wc^T phi(xbar) with a normalised least-squares weight law."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from aac_torch.bases.base import Basis
from aac_torch.config_values import broadcast_vector
from aac_torch.errors import ConfigError, check_gains
from aac_torch.learning.projection import check_radius, project_ball, warn_outside
from aac_torch.per_run import PerRunSettings


def broadcast_weights(value: float | Sequence[float], size: int, key: str) -> torch.Tensor:
    """Weights from config: a scalar broadcast to ``size`` entries, or an explicit list of that length; ``key`` is the
    argument's name."""
    return broadcast_vector(value, size, key, f"weights (the basis has {size} features)")


def check_vanishes_at_goal(basis: Basis, tolerance: float = 1e-10) -> None:
    """A value basis must give phi(0) = 0 and phi'(0) = 0, so that V_hat(0) = 0 and u_hat(0) = 0 at the goal for any
    weights (eq:ApproxValueControl); a constant or linear feature would leave a bias or a push at the goal. The error
    names the argument ``basis`` (of the critic, and the config node of the same name)."""
    buffer = next((b for b in basis.buffers() if b.is_floating_point()), None)  # the basis's dtype and device
    zero = torch.zeros(1, basis.n_inputs, dtype=torch.get_default_dtype() if buffer is None else buffer.dtype,
                       device=None if buffer is None else buffer.device)
    phi, jac = basis.features_and_jacobian(zero)
    size = torch.maximum(phi[0].abs(), jac[0].abs().amax(dim=1))  # (N,): each feature's worst at the goal
    if not bool((size <= tolerance).all()):  # NaN fails too
        worst = [k for k in range(len(size)) if not size[k] <= tolerance]
        try:
            labels = basis.feature_labels([f"x{i + 1}" for i in range(basis.n_inputs)])
            named = ", ".join(labels[k] for k in worst[:4]) + (", ..." if len(worst) > 4 else "")
        except Exception:  # noqa: BLE001 - a user's basis without labels: its features' indices
            named = ", ".join(f"phi_{k + 1}" for k in worst[:4]) + (", ..." if len(worst) > 4 else "")
        raise ConfigError("basis", "features that vanish with their Jacobian at the goal, phi(0) = 0 and phi'(0) = 0",
                          f"max |phi(0)|, |phi'(0)| = {size.max().item():.3g} (features {named})")


class Critic(PerRunSettings, nn.Module):
    """Value estimate, Bellman error and the critic laws.

    Its gains, bound and initial values may hold one value per run (:class:`~aac_torch.per_run.PerRunSettings`).

    Parameters
    ----------
    basis : Basis
        The features phi shared with the actor (the builder passes the ``basis`` node); they must vanish with their
        Jacobian at the goal.
    gamma_c : float
        Critic learning gain (eq:wCHatUpdate).
    c1 : float
        Normalisation constant of the critic laws, whose denominator is 1 + c1 w^T Gamma w (eq:wCHatUpdate,
        eq:GammaUpdate).
    c2 : float
        Gamma(0) = c2 I.
    gamma : float | None
        Rate of the Gamma law (eq:GammaUpdate); None uses gamma_c.
    initial_weights : float | Sequence[float]
        Wc(0): a number for every weight, or a list of basis size.
    weight_bound : float
        Radius of the projection ball on Wc.
    """

    per_run_settings = ("gamma_c", "c1", "c2", "gamma", "initial_weights", "weight_bound")

    def __init__(self, basis: Basis, gamma_c: float = 1.0, c1: float = 1.0, c2: float = 100.0,
                 gamma: float | None = None, initial_weights: float | Sequence[float] = 0.0,
                 weight_bound: float = 1e4):
        super().__init__()
        self.basis = basis
        check_gains(positive={"gamma_c": gamma_c, "c2": c2, "gamma": gamma_c if gamma is None else gamma},
                    non_negative={"c1": c1})
        check_radius("weight_bound", weight_bound)
        self.gamma_c, self.c1, self.c2 = float(gamma_c), float(c1), float(c2)
        self.gamma = self.gamma_c if gamma is None else float(gamma)
        self.weight_bound = float(weight_bound)
        check_vanishes_at_goal(basis)
        self.register_buffer("initial_weights", broadcast_weights(initial_weights, basis.n_features, "initial_weights"))
        warn_outside(type(self).__name__, self.initial_weights, self.weight_bound)

    def initial_state(self, batch_size: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(Wc(0), Gamma(0) = c2 I), each with a leading batch dimension."""
        n = self.basis.n_features
        eye = torch.eye(n, dtype=self.initial_weights.dtype, device=self.initial_weights.device)
        gamma0 = self.per_row("c2", eye.expand(batch_size, n, n)) * eye
        return self.initial_weights.expand(batch_size, n).clone(), gamma0.expand(batch_size, n, n).clone()

    @staticmethod
    def value(weights: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        """V_hat = Wc^T phi (eq:ApproxValueControl): (B,)."""
        return (weights * phi).sum(dim=-1)

    @staticmethod
    def bellman_error(weights: torch.Tensor, w: torch.Tensor, running_cost: torch.Tensor) -> torch.Tensor:
        """delta = Wc^T w + r(xbar, u_hat) with w = phi' g(x, theta_hat) u_hat (eq:tempDiff, eq:w): (B,)."""
        return torch.linalg.vecdot(weights, w) + running_cost  # (B, N) rows: the product and sum in one call

    def rates(self, weights: torch.Tensor, gamma_matrix: torch.Tensor, w: torch.Tensor,
              delta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Wc_dot = proj(-gamma_c Gamma w delta / (1 + c1 w^T Gamma w))      (eq:wCHatUpdate)
        Gamma_dot = -gamma Gamma w w^T Gamma / (1 + c1 w^T Gamma w)           (eq:GammaUpdate)"""
        gamma_w = torch.bmm(gamma_matrix, w.unsqueeze(2)).squeeze(2)  # Gamma w (bmm: a 3-d @ costs twice as much)
        normaliser = 1.0 + self.per_row("c1", delta) * torch.linalg.vecdot(w, gamma_w)
        weights_rate = -self.per_row("gamma_c", gamma_w) * gamma_w * (delta / normaliser).unsqueeze(1)
        # the scale on Gamma w, (R, N), before the outer product: one operation on (R, N, N) instead of a product
        # and a division (timed inside a 256-run IBVS Monte Carlo: 233 against 116 us an evaluation)
        scaled = (-self.per_row("gamma", normaliser) / normaliser).unsqueeze(1) * gamma_w
        gamma_rate = scaled.unsqueeze(2) * gamma_w.unsqueeze(1)
        return project_ball(weights, weights_rate, self.per_row("weight_bound", weights)), gamma_rate

    def extra_repr(self) -> str:
        return f"gamma_c={self.gamma_c}, c1={self.c1}, c2={self.c2}, gamma={self.gamma}, bound={self.weight_bound}"

