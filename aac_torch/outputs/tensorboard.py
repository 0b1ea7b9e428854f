"""Live TensorBoard logging of a run: a callback that writes the samples as they arrive (about every 100).

Steps are simulated time in milliseconds. Tags are namespaced (state/, control/, value/, critic/, actor/,
estimator/, bellman/, cost/); with B > 1 run 0 is logged under the plain tag and the batch median under tag + "/median".
At the end of a run its overrides and final metrics (metrics/<key>) go to the HParams tab, and its learning-health
warnings (aac_torch/health.py) to the text "health" and the scalar health/warnings (run 0's count).
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path
from typing import Any, Mapping

import torch
from tensorboard.compat.proto.summary_pb2 import Summary
from torch.utils.tensorboard import SummaryWriter
from torch.utils.tensorboard.summary import hparams

# sample key -> tag prefix of its components; scalars per run get a tag of their own below
VECTOR_TAGS = {"x": "state/x", "u": "control/u", "probe": "control/probe", "Wc": "critic/Wc", "Wa": "actor/Wa",
               "theta_hat": "estimator/theta_hat", "theta_true": "estimator/theta_true"}
SCALAR_TAGS = {"value": "value/V", "lambda_min": "estimator/lambda_min", "bellman_error": "bellman/delta",
               "J": "cost/J"}
STANDARD_KEYS = set(VECTOR_TAGS) | set(SCALAR_TAGS) | {"t", "xbar", "u_hat", "valid"}


class TensorBoardLogger:
    def __init__(self, log_dir: Path, every: int = 1, histogram_every: int = 100):
        self.writer = SummaryWriter(log_dir=str(log_dir))
        self.every = max(1, every)
        self.histogram_every = max(1, histogram_every)
        self.count = 0

    def add_config(self, yaml_text: str) -> None:
        self.writer.add_text("config", "```yaml\n" + yaml_text + "\n```", 0)

    @staticmethod
    def _columns(samples: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """tag -> (B, S) values, one column per scalar tag."""
        columns = {"state/xbar_norm": samples["xbar"].norm(dim=-1)}
        columns.update({tag: samples[key] for key, tag in SCALAR_TAGS.items()})
        vectors = {key: (tag, samples[key]) for key, tag in VECTOR_TAGS.items()}
        vectors.update({key: (f"plant/{key}", samples[key]) for key in samples if key not in STANDARD_KEYS})
        for tag, values in vectors.values():
            values = values.reshape(*values.shape[:2], -1)
            columns.update({f"{tag}/{i}": values[..., i] for i in range(values.shape[2])})
        return columns

    def __call__(self, samples: dict[str, torch.Tensor]) -> None:
        columns = {tag: values.detach().cpu() for tag, values in self._columns(samples).items()}
        batch = next(iter(columns.values())).shape[0]
        runs = {tag: values[0].tolist() for tag, values in columns.items()}
        medians = {f"{tag}/median": values.median(dim=0).values.tolist() for tag, values in columns.items()} \
            if batch > 1 else {}
        for k, t in enumerate(samples["t"].tolist()):
            index, self.count = self.count, self.count + 1
            if index % self.every:
                continue
            step = round(t * 1000)
            # one event per step carrying every scalar: far cheaper than one add_scalar call per tag
            values = [Summary.Value(tag=tag, simple_value=series[k]) for tag, series in (runs | medians).items()]
            self.writer.file_writer.add_summary(Summary(value=values), step)
            if index % self.histogram_every == 0:
                self.writer.add_histogram("critic/Wc", samples["Wc"][0, k].detach().cpu(), step)
                self.writer.add_histogram("actor/Wa", samples["Wa"][0, k].detach().cpu(), step)
        self.writer.flush()

    def add_hparams(self, overrides: Mapping[str, Any], metrics: Mapping[str, Any]) -> None:
        """The run's overrides (and its status) as hyperparameters, and its final numeric metrics as metrics/<key>
        (the batch median of a per-run list) and summary/<key> (the batch summary: success_rate,
        final_state_error_median, ...), in this run's own event folder: TensorBoard opened at a sweep's folder
        then compares its jobs. (SummaryWriter.add_hparams would write them to a sub-run of their own.)"""
        values = {key: value if isinstance(value, (bool, int, float, str)) else str(value)
                  for key, value in overrides.items()}
        values["status"] = str(metrics.get("status"))
        scalars = {f"metrics/{key}": value for key, value in
                   ((key, _final_number(value)) for key, value in metrics.items()) if value is not None}
        for key, value in (metrics.get("summary") or {}).items():  # the batch: success_rate, final_state_error_p90, ...
            for name, number in (value.items() if isinstance(value, dict) else [("", value)]):
                if _final_number(number) is not None:
                    scalars["summary/" + "_".join(filter(None, (key, name)))] = _final_number(number)
        step = round(float(metrics.get("t_final") or 0) * 1000)
        health = metrics.get("health")
        if health is not None:
            scalars["health/warnings"] = float(len(health[0])) if health else 0.0
            self.writer.add_text("health", health_text(health, metrics.get("health_notes") or []), step)
        for summary in hparams(values, scalars):
            self.writer.file_writer.add_summary(summary, step)
        for tag, value in scalars.items():
            self.writer.add_scalar(tag, value, step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()


def health_text(health: list[list[str]], notes: list[str]) -> str:
    """The health warnings as Markdown: the notes, then a line per run with warnings (the first HEALTH_RUNS)."""
    lines = [f"- note: {note}" for note in notes]
    flagged = [(run, warnings) for run, warnings in enumerate(health) if warnings]
    for run, warnings in flagged[:HEALTH_RUNS]:
        lines += [f"- run {run}: {warning}" for warning in warnings]
    if len(flagged) > HEALTH_RUNS:
        lines.append(f"- ... and {len(flagged) - HEALTH_RUNS} more runs with warnings")
    return "\n".join(lines) if lines else f"no warnings ({len(health)} runs)"


HEALTH_RUNS = 20  # the runs listed in the health text; metrics.json has every one


def _final_number(value: Any) -> float | None:
    """A number, or the median of a per-run list of numbers (NaN when no run has one); None for anything else."""
    def number(item: Any) -> bool:
        return isinstance(item, (int, float)) and not isinstance(item, bool)

    if number(value):
        return float(value)
    if isinstance(value, (list, tuple)) and value and all(number(item) or item is None for item in value):
        finite = [float(item) for item in value if item is not None and math.isfinite(item)]
        return statistics.median(finite) if finite else math.nan
    return None
