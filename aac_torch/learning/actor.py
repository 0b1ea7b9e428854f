"""The actor: u_hat = -1/2 R^-1 g(x, theta_hat)^T phi'^T Wa and its gradient law."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from aac_torch.bases.base import Basis
from aac_torch.config_values import as_numbers
from aac_torch.errors import ConfigError, check_gains
from aac_torch.learning.cost import positive_definite
from aac_torch.learning.critic import broadcast_weights
from aac_torch.learning.projection import check_radius, project_ball, warn_outside
from aac_torch.module_parts import Part
from aac_torch.per_run import PerRunSettings, run_rows


def _input_weight(R: object) -> torch.Tensor:
    """R as the actor takes it: a symmetric positive-definite (m, m) matrix, m its own size (the actor does not know
    the plant's), in the default dtype; a ConfigError on ``R`` otherwise."""
    given = as_numbers(R)
    if given is None or given.ndim != 2:
        raise ConfigError("R", "a symmetric positive-definite (m, m) matrix", R)
    return positive_definite(R, given.shape[0], "R")


class Actor(PerRunSettings, nn.Module):
    """Control and the actor law, on the critic's basis.

    Its gains, bound and initial weights may hold one value per run (:class:`~aac_torch.per_run.PerRunSettings`), and
    so may its -1/2 R^-1 (``control_matrix``, a batch of runs of different R).

    Parameters
    ----------
    basis : Basis
        The features phi shared with the critic (the builder passes the ``basis`` node).
    R : torch.Tensor
        The control weight, a positive definite (m, m) tensor (the builder passes the cost's).
    gamma_a : float
        Gain of the Bellman-error gradient term of the actor law (eq:wAHatUpdate).
    gamma_a2 : float
        Gain pulling Wa towards Wc (eq:wAHatUpdate).
    initial_weights : float | Sequence[float]
        Wa(0): a number for every weight, or a list of basis size.
    weight_bound : float
        Radius of the projection ball on Wa.
    """

    per_run_settings = ("gamma_a", "gamma_a2", "initial_weights", "weight_bound", "control_matrix")
    control_matrix = Part()  # read at every evaluation (aac_torch/module_parts.py)

    def __init__(self, basis: Basis, R: torch.Tensor, gamma_a: float = 0.01, gamma_a2: float = 1.0,
                 initial_weights: float | Sequence[float] = 0.0, weight_bound: float = 1e4):
        super().__init__()
        self.basis = basis
        check_gains(positive={"gamma_a2": gamma_a2}, non_negative={"gamma_a": gamma_a})
        check_radius("weight_bound", weight_bound)
        self.gamma_a, self.gamma_a2 = float(gamma_a), float(gamma_a2)
        self.weight_bound = float(weight_bound)
        # u_hat's -1/2 R^-1, transposed, as one matrix (the only form the laws read R in), laid out as R^-1.T is:
        # one product a control instead of three ops, the same bits (a power of two scales exactly)
        self.register_buffer("control_matrix", (-0.5 * torch.linalg.inv(_input_weight(R))).T)
        self.register_buffer("initial_weights", broadcast_weights(initial_weights, basis.n_features, "initial_weights"))
        warn_outside(type(self).__name__, self.initial_weights, self.weight_bound)

    def initial_state(self, batch_size: int) -> torch.Tensor:
        return self.initial_weights.expand(batch_size, self.basis.n_features).clone()

    def control(self, weights: torch.Tensor, phi_gain: torch.Tensor) -> torch.Tensor:
        """u_hat = -1/2 R^-1 (phi' g)^T Wa (eq:ApproxValueControl); phi_gain = phi' g(x, theta_hat): (B, N, m)."""
        gain_weights = torch.bmm(weights.unsqueeze(1), phi_gain)  # (phi' g)^T Wa, (B, 1, m)
        matrix = self.control_matrix
        if matrix.ndim == 2:  # one R for every run
            return torch.mm(gain_weights.squeeze(1), matrix)
        return torch.bmm(gain_weights, run_rows(matrix, weights.shape[0])).squeeze(1)  # each run's R

    def rate(self, weights: torch.Tensor, critic_weights: torch.Tensor, phi_gain: torch.Tensor, w: torch.Tensor,
             delta: torch.Tensor) -> torch.Tensor:
        """Wa_dot = proj(-gamma_a g_phi (Wa - Wc) delta / sqrt(1 + w^T w) - gamma_a2 (Wa - Wc))     (eq:wAHatUpdate)
        with g_phi = phi' g R^-1 g^T phi'^T."""
        gap = weights - critic_weights
        # g_phi (Wa - Wc) = -2 phi' g c, with c = -1/2 R^-1 (phi' g)^T (Wa - Wc) the control the weight gap would give:
        # without forming the (N, N) matrix g_phi, and -2 taken into the scale (powers of two scale exactly, so 2
        # times gamma_a, a number, is the same bits as 2 times the scale, a tensor op)
        half_g_phi_gap = torch.bmm(phi_gain, self.control(gap, phi_gain).unsqueeze(2)).squeeze(2)  # -g_phi gap / 2
        scale = 2.0 * self.per_row("gamma_a", delta) * delta / torch.sqrt(1.0 + torch.linalg.vecdot(w, w))
        rate = scale.unsqueeze(1) * half_g_phi_gap - self.per_row("gamma_a2", gap) * gap
        return project_ball(weights, rate, self.per_row("weight_bound", weights))

    def extra_repr(self) -> str:
        return f"gamma_a={self.gamma_a}, gamma_a2={self.gamma_a2}, bound={self.weight_bound}"
