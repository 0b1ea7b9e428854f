"""What a run returns to a sweeper (hydra/sweeper=optuna minimizes it): the ``objective`` node."""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from typing import Any, Mapping

from aac_torch.errors import ConfigError

REDUCTIONS = {"median": statistics.median, "mean": statistics.fmean, "min": min, "max": max}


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
