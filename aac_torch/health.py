"""Learning-health warnings of a finished run: signs in its samples that the learning went wrong though it ran "ok".

Each warning is a short string whose text before the first colon is a stable code, e.g.
``"value_negative: min V_hat = -2.8 at t = 3.1 s"``. The checks, per run, over the samples at which the run was
integrated (``valid``; a frozen run's held samples are left out):

* ``value_negative``: the critic's value estimate V_hat went below zero (V* >= 0), by more than
  VALUE_TOLERANCE times its largest magnitude.
* ``error_grew``: the state error ended larger than it started (error_ratio > ERROR_GROWTH).
* ``fe_never``: finite excitation never held (lambda_min never above ``estimator.fe_threshold``): theta_hat had only
  its gradient and sigma-modification terms.
* ``weights_moving``: Wc or Wa still moving at the end: their change over the last SETTLING_FRACTION of the run's
  horizon, relative to their final norm, above WEIGHT_DRIFT.
* ``theta_at_bound``: a component of theta_hat ended on its projection box (within the projection band of a face),
  where the projection, not the data, holds it.
* ``theta_outside``: the plant's true theta left the projection box, so theta_hat cannot reach it. Not an error: a
  robustness study may put theta there on purpose (``theta_range``, ``plant.theta_true``).

And one note for the whole run: ``theta_not_drawn``, a batch of several runs that share the plant's true theta (no
``batch.theta``, i.e. no ``theta_range``): a Monte Carlo over the initial states only. None of these changes a run's
status.
"""

from __future__ import annotations

from collections import Counter
from typing import Any, Mapping

import torch

from aac_torch.monte_carlo import BatchSpec

VALUE_TOLERANCE = 1e-6  # V_hat below -VALUE_TOLERANCE * max |V_hat| is negative (rounding near the goal is not)
ERROR_GROWTH = 1.0  # error_ratio above this: the run ended further from the goal than it started
SETTLING_FRACTION = 0.1  # the end of the run over which the weights should have settled: its last 10 %
WEIGHT_DRIFT = 0.05  # a relative change of Wc or Wa over that end above 5 % is still learning


def code(warning: str) -> str:
    """The stable code of a warning: its text before the first colon."""
    return warning.split(":", 1)[0]


def _masked(values: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """values (B, T, ...) as float, NaN at the samples that are not valid."""
    mask = valid.reshape(*valid.shape, *[1] * (values.ndim - 2))
    return torch.where(mask, values.double(), float("nan"))


def _drift(weights: torch.Tensor, t: torch.Tensor, last: torch.Tensor) -> torch.Tensor:
    """(B,): ||W(t_end) - W(t_end - SETTLING_FRACTION t_end)|| / ||W(t_end)|| of each run, t_end its last valid
    sample (index ``last``)."""
    rows = torch.arange(weights.shape[0])
    t_end = t[last]
    start = torch.searchsorted(t, t_end * (1 - SETTLING_FRACTION)).clamp(max=weights.shape[1] - 1)
    start = torch.minimum(start, last)
    end, begin = weights[rows, last], weights[rows, start]
    return (end - begin).norm(dim=-1) / end.norm(dim=-1).clamp(min=torch.finfo(end.dtype).tiny)


def run_health(samples: Mapping[str, torch.Tensor], error_ratio: list[float], fe_threshold: float,
               theta_min: torch.Tensor | None = None, theta_max: torch.Tensor | None = None,
               projection_band: float = 0.01) -> list[list[str]]:
    """The warnings of each run (a list per run, empty when healthy); see the module's docstring.

    Parameters
    ----------
    samples : mapping of str to Tensor
        The run's samples: ``t`` (T,), ``value``, ``lambda_min`` (B, T), ``Wc``, ``Wa``, ``theta_hat`` (B, T, k) and
        ``valid`` (B, T) where there is one.
    error_ratio : list of float
        Per run, ||xbar(t_final)|| / ||xbar(0)|| (metrics.json's).
    fe_threshold : float
        The estimator's finite-excitation threshold.
    theta_min, theta_max : Tensor, optional
        The estimator's projection box (p,); None skips ``theta_at_bound`` and ``theta_outside`` (which reads the
        samples' ``theta_true`` (B, T, p), where there is one).
    projection_band : float
        The fraction of the box's width within which theta_hat counts as on a face.
    """
    t = samples["t"].double().cpu()
    valid = samples.get("valid")
    valid = torch.ones(samples["value"].shape[:2], dtype=torch.bool) if valid is None else valid.cpu()
    last = (valid.long().cumsum(dim=1) * valid).argmax(dim=1)  # each run's last valid sample
    rows = torch.arange(valid.shape[0])
    value = _masked(samples["value"].detach().cpu(), valid)
    scale = value.abs().nan_to_num(0.0).amax(dim=1)
    lowest, lowest_at = value.nan_to_num(float("inf")).min(dim=1)
    excitation = _masked(samples["lambda_min"].detach().cpu(), valid).nan_to_num(float("-inf")).amax(dim=1)
    drifts = {name: _drift(samples[name].detach().cpu().double(), t, last) for name in ("Wc", "Wa")}
    theta = samples["theta_hat"].detach().cpu().double()[rows, last]  # (B, p) at each run's end
    true = samples.get("theta_true")
    if true is not None:  # each run's smallest and largest true theta over its valid samples, (B, p) each
        true = _masked(true.detach().cpu(), valid)
        true_low, true_high = true.nan_to_num(float("inf")).amin(dim=1), true.nan_to_num(float("-inf")).amax(dim=1)
    health: list[list[str]] = []
    for run in range(valid.shape[0]):
        warnings = []
        if lowest[run] < -VALUE_TOLERANCE * scale[run]:
            warnings.append(f"value_negative: min V_hat = {float(lowest[run]):.3g} < 0 "
                            f"at t = {float(t[lowest_at[run]]):.4g} s")
        ratio = error_ratio[run]
        if ratio is not None and ratio > ERROR_GROWTH:
            warnings.append(f"error_grew: error_ratio = {ratio:.3g} > {ERROR_GROWTH:g}")
        if not excitation[run] > fe_threshold:
            warnings.append(f"fe_never: lambda_min never above fe_threshold = {fe_threshold:g} "
                            f"(max {float(excitation[run]):.3g})")
        # NaN (a non-finite weight) compares False: divergence reports those
        moving = [f"{name} {100 * float(drift[run]):.3g} %" for name, drift in drifts.items()
                  if drift[run] > WEIGHT_DRIFT]
        if moving:
            warnings.append(f"weights_moving: {', '.join(moving)} change over the last {100 * SETTLING_FRACTION:g} % "
                            f"of the run (> {100 * WEIGHT_DRIFT:g} %)")
        if theta_min is not None and theta_max is not None:
            bounds = zip(theta[run].tolist(), theta_min.tolist(), theta_max.tolist(),
                         (projection_band * (theta_max - theta_min)).tolist())
            resting = [f"theta_hat[{i}] = {value_i:.4g} at its {'lower' if value_i <= low + width else 'upper'} "
                       f"bound {low if value_i <= low + width else high:g}"
                       for i, (value_i, low, high, width) in enumerate(bounds)
                       if value_i <= low + width or value_i >= high - width]
            if resting:
                warnings.append(f"theta_at_bound: {', '.join(resting)} (within the projection band)")
            if true is not None:
                outside = [f"theta_true[{i}] = {low_i:.4g} below {low:g}" if low_i < low else
                           f"theta_true[{i}] = {high_i:.4g} above {high:g}"
                           for i, (low_i, high_i, low, high) in enumerate(zip(
                               true_low[run].tolist(), true_high[run].tolist(), theta_min.tolist(), theta_max.tolist()))
                           if low_i < low or high_i > high]
                if outside:
                    warnings.append(f"theta_outside: {', '.join(outside)}, outside the projection box: theta_hat "
                                    "cannot reach it")
        health.append(warnings)
    return health


def batch_notes(batch: BatchSpec | None) -> list[str]:
    """Notes on the whole run, from how its batch was drawn: ``theta_not_drawn`` for several runs sharing theta."""
    if batch is not None and batch.size > 1 and batch.theta is None and batch.grid is None:  # a grid says its own
        return [f"theta_not_drawn: the batch's {batch.size} runs share the plant's true theta (no batch.theta / "
                "theta_range): it varies the initial states only"]
    return []


def health_counts(health: list[list[str]]) -> dict[str, Any]:
    """Over a batch: ``runs_with_warnings`` and ``warnings``, code -> the number of runs that have it."""
    codes = Counter(name for warnings in health for name in dict.fromkeys(code(w) for w in warnings))
    return {"runs_with_warnings": sum(bool(warnings) for warnings in health), "warnings": dict(codes)}
