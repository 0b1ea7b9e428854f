"""The learned policy on its own: the final actor rolled out with learning frozen and no probing.

A run's cost J mixes the learning transient (early policies, probing) with the policy it ends with. Here the final
weights Wa(T) and theta_hat(T) of each run drive the plant as a fixed :class:`~aac_torch.closed_loop.Policy`
(:class:`FrozenActor`), through the same closed loop and simulator with ``policy=`` and :class:`NoProbe`, from the
run's own x0 and from the states of ``evaluate.x0``: its cost J_policy over the same horizon.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from typing import Sequence

import torch

from aac_torch.closed_loop import ClosedLoop, Policy
from aac_torch.config_values import as_numbers
from aac_torch.errors import ConfigError, described, dtype_name
from aac_torch.plants.base import DriftFreePlant
from aac_torch.probing import NoProbe
from aac_torch.simulation import SimulationResult, simulate


@dataclass
class EvaluateSettings:
    """The rollouts of the learned policy after a run (the ``evaluate`` config node). Off by default: a rollout is a
    second simulation per start (cheaper than learning, but it adds to a run's time). The rollouts cover the run's
    horizon, so that J_policy, J and J* are costs over the same time.

    Parameters
    ----------
    enabled : bool
        Whether a run rolls out its final policy: metrics.json's ``J_policy`` (from the run's x0) and
        ``evaluate`` (from ``x0`` below).
    x0 : Sequence[Sequence[float]] | None
        New initial states, a list of lists of n numbers; each run's policy is rolled out from every one. Null:
        only the run's own x0.
    """

    enabled: bool = False
    x0: Sequence[Sequence[float]] | None = None

    def __post_init__(self):
        if not isinstance(self.enabled, bool):
            raise ConfigError("enabled", "true or false", self.enabled)

    def starts(self, n: int) -> torch.Tensor:
        """``x0`` as (E, n), E = 0 for none; a ConfigError on ``x0`` unless it is a list of lists of n finite
        numbers."""
        if self.x0 is None:
            return torch.zeros(0, n)
        states = as_numbers(self.x0)
        states = torch.full((0, 0), math.nan) if states is None else states
        if states.ndim != 2 or states.shape[1] != n or not states.shape[0] or not torch.isfinite(states).all():
            raise ConfigError("x0", f"a list of initial states, each a list of {n} finite numbers, or null",
                              self.x0)
        return states


def _rows(values: torch.Tensor, rows: int) -> torch.Tensor:
    """Per-run values (B, ...) for ``rows`` rows, run-major (the layout of ``DriftFreePlant.theta_rows``)."""
    if rows % values.shape[0]:
        raise ValueError(f"{rows} rows for {values.shape[0]} runs")
    return values.repeat_interleave(rows // values.shape[0], dim=0)


class FrozenActor(Policy):
    """The actor's law with fixed weights: u = -1/2 R^-1 g(x, theta_hat)^T phi'^T Wa (eq:actor), Wa and theta_hat
    one row per run (B, N) and (B, p), for B runs or their rows run-major.

    Parameters
    ----------
    system : ClosedLoop
        The loop whose basis and actor give the law.
    weights, theta_hat : torch.Tensor
        The frozen actor weights (B, N) and parameter estimates (B, p).
    """

    def __init__(self, system: ClosedLoop, weights: torch.Tensor, theta_hat: torch.Tensor):
        super().__init__()
        self.basis, self.actor = system.basis, system.actor
        self.register_buffer("weights", weights.detach().clone())
        self.register_buffer("theta_hat", theta_hat.detach().clone())

    def forward(self, t: torch.Tensor, x: torch.Tensor, xbar: torch.Tensor, hidden: torch.Tensor,
                plant: DriftFreePlant) -> torch.Tensor:
        _, jacobian = self.basis.features_and_jacobian(xbar)
        phi_gain = jacobian @ plant.gain(x, _rows(self.theta_hat, x.shape[0]))
        return self.actor.control(_rows(self.weights, x.shape[0]), phi_gain)


def frozen_loop(system: ClosedLoop, weights: torch.Tensor, theta_hat: torch.Tensor, copies: int = 1) -> ClosedLoop:
    """The loop of ``system`` driven by its runs' frozen policies, without probing, for B * ``copies`` rows
    (run-major: each run's policy and true theta ``copies`` times)."""
    plant = copy.deepcopy(system.plant)
    if plant.theta_true.ndim == 2:
        plant.set_theta_true(_rows(plant.theta_true, plant.theta_true.shape[0] * copies))
    policy = FrozenActor(system, _rows(weights, weights.shape[0] * copies), _rows(theta_hat, weights.shape[0] * copies))
    return ClosedLoop(plant, system.basis, system.cost, system.critic, system.actor, system.estimator, NoProbe(),
                      system.x_desired, policy=policy)


def _check_rollout(system: ClosedLoop, weights: object, theta_hat: object, starts: object) -> None:
    dtype, features, p, n = system.plant.theta_true.dtype, system.basis.n_features, system.plant.p, system.plant.n
    kind = dtype_name(dtype)
    if not (isinstance(weights, torch.Tensor) and weights.ndim == 2 and weights.shape[0] >= 1
            and weights.shape[1] == features and weights.dtype == dtype):
        raise ConfigError("weights", f"the runs' actor weights, a (B, N = {features}) tensor of {kind}",
                          described(weights))
    runs = weights.shape[0]
    if not (isinstance(theta_hat, torch.Tensor) and theta_hat.shape == (runs, p) and theta_hat.dtype == dtype):
        raise ConfigError("theta_hat", f"the runs' estimates, a (B = {runs}, p = {p}) tensor of {kind}",
                          described(theta_hat))
    if not (isinstance(starts, torch.Tensor) and starts.ndim == 2 and starts.shape[1] == n
            and starts.shape[0] >= runs and starts.shape[0] % runs == 0 and starts.dtype == dtype):
        raise ConfigError("starts", f"E starts of each of the B = {runs} runs, a (B * E, n = {n}) tensor of {kind}",
                          described(starts))


def rollout(experiment, weights: torch.Tensor, theta_hat: torch.Tensor, starts: torch.Tensor,
            t_final: float) -> SimulationResult:
    """Each run's frozen policy from each of ``starts`` (B * E, n), run-major (rows b * E ... b * E + E - 1 are run
    b's), over [0, t_final]: a :class:`~aac_torch.simulation.SimulationResult` of B * E rows, its samples' ``J``
    the cost J_policy.

    The solver is the experiment's, with one step shared by the rows (a policy reads its weights by row, so the rows
    must stay the batch's) and not compiled. A ConfigError on ``weights``, ``theta_hat`` or ``starts`` where they
    are not (B, N), (B, p) and (B * E, n) in the loop's dtype (a theta_hat of more rows than the weights had given
    a run's later starts another run's estimate)."""
    _check_rollout(experiment.system, weights, theta_hat, starts)
    copies = starts.shape[0] // weights.shape[0]
    loop = frozen_loop(experiment.system, weights, theta_hat, copies)
    solver = dataclasses.replace(experiment.solver, per_run=False, compile=False)
    return simulate(loop, starts, t_final, experiment.dt_sample, solver,
                    limits=experiment.limits, max_samples=experiment.output.max_samples)
