"""Bellman-error extrapolation: model-based learning laws that need no probing signal.

Kamalapurkar, Walters & Dixon, "Model-based reinforcement learning for approximate optimal regulation", Automatica 64
(2016). With the identified model g(x, theta_hat), the Bellman error is evaluated not only along the trajectory but
also at N points x_k off it, and the critic and actor laws add the average of those terms, so that excitation comes
from the choice of points, not from probing. For a drift-free plant, with the run's Wc, Wa, Gamma and theta_hat:

    omega   = phi'(xbar) g(x, theta_hat) u_hat(x)            (the paper's w; omega_k, delta_k, rho_k likewise at x_k)
    delta   = Wc^T omega + r(xbar, u_hat)                    rho = 1 + nu omega^T Gamma omega
    Wc_dot  = -eta_c1 Gamma (omega / rho) delta - (eta_c2 / N) Gamma sum_k (omega_k / rho_k) delta_k
    Gamma_dot = beta Gamma (1 - tr(Gamma) / Gamma_bar) - eta_c1 Gamma (omega omega^T / rho^2) Gamma
    Wa_dot  = -eta_a1 (Wa - Wc) - eta_a2 Wa
              + (eta_c1 G_phi^T Wa omega^T / (4 rho) + sum_k eta_c2 G_phi,k^T Wa omega_k^T / (4 N rho_k)) Wc

with G_phi = phi' g R^-1 g^T phi'^T. Where this departs from the paper, and why:

- The paper switches Gamma's law off once ||Gamma|| reaches its bound (an indicator). Here the forgetting term fades
  continuously as tr(Gamma) nears ``gamma_bound``: the same bound (tr Gamma >= ||Gamma||), without a right-hand side
  that jumps, which an adaptive solver would chatter on.
- Wc and Wa keep the projection onto the balls of ``critic.weight_bound`` and ``actor.weight_bound``, as the paper's
  (Dani & Bhasin) laws do, so a diverging fit is caught the same way in both methods.
- The paper's drift f is zero here (drift-free plants), so omega is the Dani & Bhasin w.

The points are a module of their own (:class:`ExtrapolationPoints`): a fixed seeded box around the goal, a grid, or
offsets that travel with the state. They are drawn once: the right-hand side must stay a function of (t, state) for an
adaptive solver, which points drawn afresh at every evaluation would break.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple, Sequence

import torch
from torch import nn

from aac_torch.config_values import broadcast_vector
from aac_torch.errors import ConfigError, check_count, check_gains, check_seed
from aac_torch.per_run import PerRunSettings
from aac_torch.plants.base import evaluated

# A grid of more points than this costs more per evaluation than the rest of the laws by far (the IBVS state has 8
# components: 3 per axis would be 6561 points)
MAX_POINTS = 4096


class ExtrapolationPoints(nn.Module):
    """Where the Bellman error is extrapolated: ``forward(x, x_desired)`` gives (R, count, n) states for the rows x
    (R, n). A user's class takes ``n`` (the state size) and ``reach`` (the nominal initial error max_i |x0_i - x_d_i|,
    a length scale for the default radii), both passed by the builder, then its own keys; it sets ``count``.

    Parameters
    ----------
    n : int
        The plant's state size.
    count : int
        How many points each row gets.
    """

    def __init__(self, n: int, count: int):
        super().__init__()
        self.n, self.count = int(n), check_count("count", count, 1, MAX_POINTS)

    def forward(self, x: torch.Tensor, x_desired: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def check_contract(self, n: int, x: torch.Tensor, x_desired: torch.Tensor) -> None:
        """Raise a ConfigError unless ``n`` is the plant's state size, ``count`` a positive integer and the points
        of the rows x (R, n) are a finite (R, count, n); each error on the name of what breaks the contract."""
        if getattr(self, "n", None) != n:
            raise ConfigError("n", f"the plant's n = {n} (the builder passes it)", getattr(self, "n", None))
        count = getattr(self, "count", None)
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_POINTS:
            raise ConfigError("count", f"an integer in [1, {MAX_POINTS}], the number of points", count)
        with torch.no_grad():
            evaluated(self, (x, x_desired), "forward", (x.shape[0], count, n), "points (R, count, n)")


def _radius(radius: float | Sequence[float] | None, reach: float, n: int, fraction: float) -> torch.Tensor:
    """The half-widths (n,): ``radius`` (a number or one per state), or ``fraction * reach`` where it is None."""
    default = fraction * float(reach) if math.isfinite(reach) and reach > 0 else fraction
    values = broadcast_vector(default if radius is None else radius, n, "radius", "half-widths (one per state)")
    if not (torch.isfinite(values).all() and (values > 0).all()):
        raise ConfigError("radius", f"positive, finite half-widths (a number or a list of {n})", radius)
    return values


def _uniform_offsets(count: int, half_widths: torch.Tensor, seed: int) -> torch.Tensor:
    """(count, n) offsets drawn uniformly in the box [-half_widths, half_widths], from a generator of their own."""
    generator = torch.Generator().manual_seed(check_seed(seed))
    unit = torch.rand(count, half_widths.shape[0], generator=generator, dtype=half_widths.dtype)
    return (2.0 * unit - 1.0) * half_widths


class BoxPoints(ExtrapolationPoints):
    """``count`` points drawn once, uniformly (seeded), in the box x_d + [-radius, radius]^n around the goal, the
    same for every run and every instant.

    Parameters
    ----------
    n : int
        The state size (the builder passes the plant's).
    reach : float
        The nominal initial error max_i |x0_i - x_d_i| (the builder passes it): the default radius.
    count : int
        The number of points N.
    radius : float | Sequence[float] | None
        The box's half-width, a number or one per state; None: ``reach``, so the box holds the start.
    seed : int
        The seed of the draw.
    """

    def __init__(self, n: int, reach: float = 1.0, count: int = 32, radius: float | Sequence[float] | None = None,
                 seed: int = 0):
        super().__init__(n, count)
        self.register_buffer("offsets", _uniform_offsets(self.count, _radius(radius, reach, n, 1.0), seed))

    def forward(self, x: torch.Tensor, x_desired: torch.Tensor) -> torch.Tensor:
        return (x_desired + self.offsets).expand(x.shape[0], self.count, self.n)


class GridPoints(ExtrapolationPoints):
    """A regular grid of ``per_axis`` points per state in the box x_d + [-radius, radius]^n: per_axis^n points, at
    most :data:`MAX_POINTS`.

    Parameters
    ----------
    n : int
        The state size (the builder passes the plant's).
    reach : float
        The nominal initial error max_i |x0_i - x_d_i| (the builder passes it): the default radius.
    per_axis : int
        Points per state component (2 or more: the box's faces are on the grid).
    radius : float | Sequence[float] | None
        The box's half-width, a number or one per state; None: ``reach``.
    """

    def __init__(self, n: int, reach: float = 1.0, per_axis: int = 3, radius: float | Sequence[float] | None = None):
        per_axis = check_count("per_axis", per_axis, 2, MAX_POINTS)
        total = per_axis ** int(n)
        if total > MAX_POINTS:
            raise ConfigError("per_axis", f"a grid of at most {MAX_POINTS} points, per_axis^n with n = {n}",
                              f"{per_axis} ({per_axis}^{n} = {total})")
        super().__init__(n, total)
        half = _radius(radius, reach, n, 1.0)
        axes = [torch.linspace(-1.0, 1.0, int(per_axis), dtype=half.dtype) * h for h in half]
        self.register_buffer("offsets", torch.tensor(list(itertools.product(*[a.tolist() for a in axes])),
                                                     dtype=half.dtype).reshape(total, n))

    def forward(self, x: torch.Tensor, x_desired: torch.Tensor) -> torch.Tensor:
        return (x_desired + self.offsets).expand(x.shape[0], self.count, self.n)


class AroundStatePoints(ExtrapolationPoints):
    """``count`` offsets drawn once (seeded) in [-radius, radius]^n, added to the current state: points that travel
    with the run and explore where it is.

    Parameters
    ----------
    n : int
        The state size (the builder passes the plant's).
    reach : float
        The nominal initial error max_i |x0_i - x_d_i| (the builder passes it); the default radius is half of it.
    count : int
        The number of points N.
    radius : float | Sequence[float] | None
        The half-width of the offsets, a number or one per state; None: ``reach / 2``.
    seed : int
        The seed of the draw.
    """

    def __init__(self, n: int, reach: float = 1.0, count: int = 16, radius: float | Sequence[float] | None = None,
                 seed: int = 0):
        super().__init__(n, count)
        self.register_buffer("offsets", _uniform_offsets(self.count, _radius(radius, reach, n, 0.5), seed))

    def forward(self, x: torch.Tensor, x_desired: torch.Tensor) -> torch.Tensor:
        return x[:, None, :] + self.offsets


class PointSignals(NamedTuple):
    """The laws' quantities at the extrapolation points, (R, N_points, ...) each."""

    omega: torch.Tensor  # (R, K, N_features): phi'(xbar_k) g(x_k, theta_hat) u_hat(x_k)
    delta: torch.Tensor  # (R, K): the Bellman error at x_k


class BellmanExtrapolation(PerRunSettings, nn.Module):
    """The critic, Gamma and actor laws of Bellman-error extrapolation (Kamalapurkar, Walters & Dixon 2016; see the
    module's docstring for the laws and where they depart from the paper).

    Parameters
    ----------
    points : ExtrapolationPoints
        Where the Bellman error is extrapolated (the node ``learning.points``).
    eta_c1 : float
        Gain of the critic's trajectory term (and of Gamma's update); 0 learns from the points only.
    eta_c2 : float
        Gain of the critic's extrapolated term; 0 gives the laws without extrapolation.
    eta_a1 : float
        Gain pulling Wa towards Wc.
    eta_a2 : float
        Leakage of Wa towards 0.
    nu : float
        Normalisation constant: rho = 1 + nu omega^T Gamma omega.
    beta : float
        Forgetting rate of Gamma (0: none).
    gamma_bound : float
        The bound Gamma_bar on tr(Gamma), which the forgetting term fades out at; above the critic's c2 * N features.

    The gains may hold one value per run (:class:`~aac_torch.per_run.PerRunSettings`).
    """

    per_run_settings = ("eta_c1", "eta_c2", "eta_a1", "eta_a2", "nu", "beta", "gamma_bound")

    def __init__(self, points: ExtrapolationPoints, eta_c1: float = 1.0, eta_c2: float = 10.0, eta_a1: float = 10.0,
                 eta_a2: float = 0.01, nu: float = 1.0, beta: float = 0.1, gamma_bound: float = 1e4):
        super().__init__()
        if not isinstance(points, ExtrapolationPoints):
            raise ConfigError("points", "extrapolation points (an aac_torch.learning.ExtrapolationPoints)",
                              type(points).__name__)
        self.points = points
        self.eta_c1, self.eta_c2, self.eta_a1, self.eta_a2 = float(eta_c1), float(eta_c2), float(eta_a1), float(eta_a2)
        self.nu, self.beta, self.gamma_bound = float(nu), float(beta), float(gamma_bound)
        check_gains(positive={"eta_a1": self.eta_a1, "gamma_bound": self.gamma_bound},
                    non_negative={"eta_c1": self.eta_c1, "eta_c2": self.eta_c2, "eta_a2": self.eta_a2, "nu": self.nu,
                                  "beta": self.beta})
        if self.eta_c1 == 0 and self.eta_c2 == 0:
            raise ConfigError("eta_c2", "a positive gain where eta_c1 = 0 (the critic would not learn)", eta_c2)
        if not math.isfinite(self.gamma_bound):
            raise ConfigError("gamma_bound", "a finite bound on tr(Gamma)", gamma_bound)

    def check_critic(self, initial_gain: float, n_features: int) -> None:
        """Gamma(0) = c2 I must lie inside the bound: tr Gamma(0) = c2 N < gamma_bound (a ConfigError on
        ``gamma_bound``)."""
        if not initial_gain * n_features < self.gamma_bound:
            raise ConfigError("gamma_bound", f"a bound above tr Gamma(0) = critic.c2 * {n_features} features = "
                              f"{initial_gain * n_features:g}", self.gamma_bound)

    def normaliser(self, gamma_matrix: torch.Tensor, omega: torch.Tensor) -> torch.Tensor:
        """rho = 1 + nu omega^T Gamma omega: (R,) for omega (R, N), or (R, K) for omega (R, K, N)."""
        quadratic = torch.einsum("r...i,rij,r...j->r...", omega, gamma_matrix, omega)
        return 1.0 + self.per_row("nu", quadratic) * quadratic

    @staticmethod
    def excitation(points: PointSignals) -> torch.Tensor:
        """lambda_min((1/N) sum_k omega_k omega_k^T), the excitation the points give: the extrapolated regressors'
        information, which the paper's condition on the points asks to stay positive (there each term is divided by
        rho_k, which needs Gamma; the samples do not keep Gamma, and rho_k only rescales): (R,), NaN for a row whose
        regressors overflow."""
        gram = torch.einsum("rki,rkj->rij", points.omega, points.omega) / points.omega.shape[1]
        # NaN where the regressors overflowed (points far out): eigvalsh fails on the whole batch for one such row
        finite = torch.isfinite(gram).all(dim=2).all(dim=1)
        smallest = torch.linalg.eigvalsh(torch.where(finite[:, None, None], gram, 0.0))[:, 0]
        return torch.where(finite, smallest, torch.nan)

    def rates(self, critic_weights: torch.Tensor, actor_weights: torch.Tensor, gamma_matrix: torch.Tensor,
              omega: torch.Tensor, delta: torch.Tensor,
              points: PointSignals) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(Wc_dot, Gamma_dot, Wa_dot) before projection, for the trajectory's omega (R, N) and delta (R,) and the
        points' signals. Both actor terms use G_phi^T Wa = -2 omega, which holds wherever u_hat is the actor's control
        u_hat = -1/2 R^-1 (phi' g)^T Wa (omega = phi' g u_hat), so G_phi is never formed."""
        count = points.omega.shape[1]
        rho = self.normaliser(gamma_matrix, omega)  # (R,)
        rho_k = self.normaliser(gamma_matrix, points.omega)  # (R, K)
        # what the critic descends: the trajectory's and the points' normalised Bellman errors
        eta_c1, eta_c2 = self.per_row("eta_c1", omega), self.per_row("eta_c2", omega)
        descent = eta_c1 * omega * (delta / rho)[:, None] \
            + (eta_c2 / count) * (points.omega * (points.delta / rho_k)[..., None]).sum(dim=1)
        wc_rate = -(gamma_matrix @ descent[:, :, None])[..., 0]
        gamma_omega = (gamma_matrix @ omega[:, :, None])[..., 0]
        trace = torch.diagonal(gamma_matrix, dim1=-2, dim2=-1).sum(dim=-1)
        fade = (1.0 - trace / self.per_row("gamma_bound", trace)).clamp(min=0.0)
        # the outer product's scale on Gamma omega first: one operation on (R, N, N) fewer (critic.py's rates)
        scaled = (self.per_row("eta_c1", rho) / rho ** 2)[:, None] * gamma_omega
        gamma_rate = self.per_row("beta", gamma_matrix) * fade[:, None, None] * gamma_matrix \
            - scaled[:, :, None] * gamma_omega[:, None, :]
        # (eta G_phi^T Wa omega^T / (4 rho)) Wc with G_phi^T Wa = -2 omega: -eta omega (omega^T Wc) / (2 rho)
        along = (omega * critic_weights).sum(dim=-1) / rho
        along_k = (points.omega * critic_weights[:, None, :]).sum(dim=-1) / rho_k
        pushed = eta_c1 * omega * along[:, None] + (eta_c2 / count) * (points.omega * along_k[..., None]).sum(dim=1)
        wa_rate = -self.per_row("eta_a1", actor_weights) * (actor_weights - critic_weights) \
            - self.per_row("eta_a2", actor_weights) * actor_weights - 0.5 * pushed
        return wc_rate, gamma_rate, wa_rate

    def extra_repr(self) -> str:
        return (f"eta_c1={self.eta_c1}, eta_c2={self.eta_c2}, eta_a1={self.eta_a1}, eta_a2={self.eta_a2}, "
                f"nu={self.nu}, beta={self.beta}, gamma_bound={self.gamma_bound}, points={self.points.count}")
