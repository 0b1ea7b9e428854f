"""The concurrent-learning (CL) estimate of the input-gain parameters theta."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from aac_torch.config_values import broadcast_vector
from aac_torch.errors import ConfigError, check_count, check_gains
from aac_torch.learning.derivatives import STENCILS
from aac_torch.learning.history_stack import HistoryStack, StackRows
from aac_torch.learning.projection import project_box
from aac_torch.module_parts import Part
from aac_torch.per_run import PerRunSettings


def _per_parameter(value: float | Sequence[float], p: int, key: str) -> torch.Tensor:
    return broadcast_vector(value, p, key, f"values (the plant has {p} parameters)")


class ConcurrentLearningEstimator(PerRunSettings, nn.Module):
    """theta_hat and its update law (eq:thetaHatDot, with eq:ParameterUpdateSigmaMod before finite excitation).

        th_dot = proj( gamma_th Y^T (u_hat^T kron Wc^T phi')^T + k_cl gamma_th sum_j calY_j^T (xdot_j - calY_j th) )
                                                        once lambda_min(sum_j calY_j^T calY_j) > fe_threshold,
        th_dot = proj( gamma_th Y^T (u_hat^T kron Wc^T phi')^T - sigma2 th )     before,

    where proj keeps theta_hat in the box [theta_min, theta_max], which the plant needs away from zero. Its gains,
    box, threshold and theta_hat(0) may hold one value per run (:class:`~aac_torch.per_run.PerRunSettings`); the
    stack's size and the instants of its recordings and samples are one for the batch.

    Parameters
    ----------
    n_params : int
        p, the number of parameters theta (the builder passes the plant's).
    gamma_theta : float
        Gain gamma_theta of both estimator laws (eq:thetaHatDot, eq:ParameterUpdateSigmaMod).
    k_cl : float
        Gain of the concurrent-learning term over the history stack (eq:thetaHatDot).
    sigma2 : float
        Sigma-modification gain before finite excitation (eq:ParameterUpdateSigmaMod).
    theta_hat0 : float | Sequence[float]
        theta_hat(0): a number for every parameter, or a list of p.
    theta_min : float | Sequence[float]
        Lower corner of the projection box, away from zero so that g(x, theta_hat) keeps its rank: a number for
        every parameter, or a list of p.
    theta_max : float | Sequence[float]
        Upper corner of the projection box: a number for every parameter, or a list of p.
    projection_band : float
        Fraction of the box width in which the smooth projection acts.
    stack_size : int
        M, the number of recorded points in the history stack.
    dt_stack : float
        Seconds between candidate points: one every dt_stack.
    derivative : str
        How xdot_j is obtained: ``exact`` (the plant's true derivative), ``central``, ``five_point`` or
        ``backward`` differences, or ``savitzky_golay`` (the slope of a quadratic fit to 9 samples, which averages
        out measurement noise) (the keys of :data:`STENCILS`).
    derivative_step : float
        Finite-difference step h in seconds.
    fe_threshold : float
        Finite excitation holds once lambda_min(sum calY^T calY) exceeds this.
    """

    per_run_settings = ("gamma_theta", "k_cl", "sigma2", "theta_hat0", "theta_min", "theta_max", "projection_band",
                        "fe_threshold")
    theta_min, theta_max = Part(), Part()  # read at every evaluation (aac_torch/module_parts.py)

    def __init__(self, n_params: int, gamma_theta: float = 0.01, k_cl: float = 50.0, sigma2: float = 0.01,
                 theta_hat0: float | Sequence[float] = 1.0, theta_min: float | Sequence[float] = 0.1,
                 theta_max: float | Sequence[float] = 10.0, projection_band: float = 0.01, stack_size: int = 20,
                 dt_stack: float = 0.1, derivative: str = "central", derivative_step: float = 1e-3,
                 fe_threshold: float = 1e-3):
        super().__init__()
        if derivative not in STENCILS:
            raise ConfigError("derivative", f"one of {sorted(STENCILS)}", derivative)
        check_gains(positive={"gamma_theta": gamma_theta, "dt_stack": dt_stack, "derivative_step": derivative_step,
                              "projection_band": projection_band},
                    non_negative={"k_cl": k_cl, "sigma2": sigma2, "fe_threshold": fe_threshold})
        self.p = n_params = check_count("n_params", n_params)
        self.gamma_theta, self.k_cl, self.sigma2 = float(gamma_theta), float(k_cl), float(sigma2)
        self.stack_size, self.dt_stack = check_count("stack_size", stack_size), float(dt_stack)
        self.derivative, self.derivative_step = derivative, float(derivative_step)
        self.stencil = STENCILS[derivative]
        if self.stencil is not None:  # the stencil's points around a recording must fall between recordings
            span = max(self.stencil.offsets) - min(self.stencil.offsets)
            if self.dt_stack <= span * self.derivative_step:
                raise ConfigError("dt_stack", f"an interval longer than the {derivative} stencil's span, {span:g} x "
                                  f"derivative_step = {span * self.derivative_step:g} s", dt_stack)
        self.fe_threshold = float(fe_threshold)
        if float(projection_band) > 1:
            raise ConfigError("projection_band", "a fraction of the box width, in (0, 1]", projection_band)
        self.projection_band = float(projection_band)
        lower = _per_parameter(theta_min, n_params, "theta_min")
        upper = _per_parameter(theta_max, n_params, "theta_max")
        start = _per_parameter(theta_hat0, n_params, "theta_hat0")
        if not (lower < upper).all():
            raise ConfigError("theta_min", f"bounds below theta_max = {upper.tolist()}", lower.tolist())
        if ((lower <= 0) & (upper >= 0)).any():  # proj keeps theta_hat away from zero, where g loses rank
            raise ConfigError("theta_min", f"a box that excludes zero in every component with theta_max = "
                              f"{upper.tolist()}", lower.tolist())
        if not ((lower <= start) & (start <= upper)).all():
            raise ConfigError("theta_hat0", f"values inside [{lower.tolist()}, {upper.tolist()}]",
                              start.tolist())
        self.register_buffer("theta_min", lower)
        self.register_buffer("theta_max", upper)
        self.register_buffer("theta_hat0", start)

    def initial_state(self, batch_size: int) -> torch.Tensor:
        return self.theta_hat0.expand(batch_size, self.p).clone()

    def new_stack(self, batch_size: int, n: int) -> HistoryStack:
        return HistoryStack(self.stack_size, batch_size, n, self.p, self.theta_hat0.dtype, self.theta_hat0.device,
                            threshold=self.fe_threshold)

    def sample_offsets(self) -> tuple[float, ...]:
        """Times, relative to a recording time, at which the derivative rule needs the state."""
        if self.stencil is None:
            return (0.0,)
        return tuple(o * self.derivative_step for o in self.stencil.offsets)

    def excited(self, stack: HistoryStack) -> torch.Tensor:
        """The online finite-excitation check (Assumption ass:FiniteExcitation): (B,) bool."""
        return stack.excited

    def rate(self, theta_hat: torch.Tensor, regressor: torch.Tensor, u_hat: torch.Tensor,
             value_gradient: torch.Tensor, stack: HistoryStack | StackRows) -> torch.Tensor:
        """theta_hat_dot (B, p). regressor: Y(x) (B, n*m, p); value_gradient: phi'^T Wc (B, n)."""
        b, n = value_gradient.shape
        # (u_hat^T kron Wc^T phi')^T has entry j*n + i equal to u_hat_j (phi'^T Wc)_i
        kron = (u_hat.unsqueeze(2) * value_gradient.unsqueeze(1)).view(b, 1, -1)
        gamma_theta = self.per_row("gamma_theta", theta_hat)
        rate = gamma_theta * torch.bmm(kron, regressor).squeeze(1)  # gamma_th Y^T (u_hat^T kron Wc^T phi')^T
        every, some = stack.every_excited, stack.any_excited  # Python flags, set when the stack changes
        if some:  # the CL term k_cl gamma_th sum_j calY_j^T (xdot_j - calY_j th)
            concurrent = self.per_row("k_cl", theta_hat) * gamma_theta * (
                stack.correlation - torch.bmm(stack.information, theta_hat.unsqueeze(2)).squeeze(2))
        sigma2 = self.per_row("sigma2", theta_hat)
        if every:
            rate = rate + concurrent
        elif not some:
            rate = rate - sigma2 * theta_hat  # sigma modification (eq:ParameterUpdateSigmaMod)
        else:
            rate = rate + torch.where(stack.excited[:, None], concurrent, -sigma2 * theta_hat)
        return project_box(theta_hat, rate, self.per_row("theta_min", theta_hat), self.per_row("theta_max", theta_hat),
                           self.per_row("projection_band", theta_hat))

    def extra_repr(self) -> str:
        return (f"gamma_theta={self.gamma_theta}, k_cl={self.k_cl}, sigma2={self.sigma2}, M={self.stack_size}, "
                f"dt_stack={self.dt_stack}, derivative={self.derivative}")
