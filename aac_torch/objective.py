"""What a run returns to a sweeper (hydra/sweeper=optuna minimizes it): the ``objective`` node."""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import torch

from aac_torch.errors import ConfigError

REDUCTIONS = {"median": statistics.median, "mean": statistics.fmean, "min": min, "max": max}

# The numeric keys of every run's metrics.json (aac_torch.metrics.run_metrics): one number, or one per run (a null
# where a run has none, e.g. fe_time before finite excitation, critic_error where W* is unknown). Vectors per run
# (theta_hat, theta_true, optimal_critic_weights) cannot be reduced to one number and are left out.
RUN_METRICS = ("cost", "final_state_error", "error_ratio", "theta_error", "actor_critic_gap", "lambda_min", "fe_time",
               "stack_replacements", "accepted_steps", "critic_error", "t_final", "wall_time_s", "nfe", "batch_size")
# with a camera (aac_torch.metrics.image_metrics); left_image is a flag, not a number
IMAGE_METRICS = ("final_pixel_error", "first_exit_time")


def metric_names(plant_signals: Iterable[str] = (), camera: bool = False) -> list[str]:
    """The metrics an objective can reduce in a run: :data:`RUN_METRICS`, the plant's own signals (each also a
    metric: ``DriftFreePlant.extra_signals``) and, with a camera, :data:`IMAGE_METRICS`."""
    return [*RUN_METRICS, *(IMAGE_METRICS if camera else ()), *plant_signals]


@dataclass(frozen=True)
class Objective:
    """A metric of metrics.json reduced over the batch, with a penalty for a run that did not end ok.

    Parameters
    ----------
    metric : str
        A numeric key of metrics.json: cost, final_state_error, theta_error, error_ratio, ...
    reduce : str
        How the batch is reduced: median, mean, min or max.
    penalty : float
        Returned by a run that fails or diverges, or whose metric is missing or not finite (finite: optuna's sweeper
        rejects NaN).
    """

    metric: str = "cost"
    reduce: str = "median"
    penalty: float = 1.0e6

    def __post_init__(self):
        if not isinstance(self.metric, str):
            raise ConfigError("metric", "the name of a numeric key of metrics.json, e.g. cost", self.metric)
        if self.reduce not in REDUCTIONS:
            raise ConfigError("reduce", f"one of {list(REDUCTIONS)}", self.reduce)
        if isinstance(self.penalty, bool) or not isinstance(self.penalty, (int, float)) \
                or not math.isfinite(self.penalty):
            raise ConfigError("penalty", "a finite number (optuna's sweeper rejects NaN)", self.penalty)

    def check_metric(self, names: Iterable[str]) -> None:
        """Raise a ConfigError on ``metric`` unless it is one of ``names`` (:func:`metric_names`), so that a
        misspelt metric fails before the run rather than after it."""
        names = list(names)
        if self.metric not in names:
            raise ConfigError("metric", f"a numeric metric of metrics.json, one of {names}", self.metric)

    def check_experiment(self, experiment: Any) -> None:
        """:meth:`check_metric` against the metrics that ``experiment`` (an :class:`aac_torch.Experiment`) will
        produce: its plant's own signals, evaluated once at its first initial state, and its camera's."""
        plant = experiment.system.plant
        x0 = experiment.x0[:1]
        with torch.no_grad(), plant.for_runs(torch.zeros(1, dtype=torch.long, device=x0.device)):
            signals = plant.extra_signals(x0, plant.initial_hidden(x0))
        self.check_metric(metric_names(signals, camera=experiment.camera is not None))

    def value(self, metrics: Mapping[str, Any]) -> float:
        """The reduced metric, or the penalty for a run that is not ok or a missing or non-finite value."""
        if metrics["status"] != "ok":
            return float(self.penalty)
        value = metrics.get(self.metric)
        numbers = value if isinstance(value, list) else [value]
        if self.metric not in metrics or not numbers or not all(
                item is None or (isinstance(item, (int, float)) and not isinstance(item, bool)) for item in numbers):
            raise ConfigError("metric", "a numeric key of metrics.json, e.g. cost or final_state_error", self.metric)
        if any(item is None for item in numbers):
            return float(self.penalty)
        result = float(REDUCTIONS[self.reduce](numbers))
        return result if math.isfinite(result) else float(self.penalty)
