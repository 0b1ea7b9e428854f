"""Live TensorBoard logging of a run: a callback that writes each segment's samples as they arrive.

Steps are simulated time in milliseconds. Tags are namespaced (state/, control/, value/, critic/, actor/,
estimator/, bellman/, cost/); with B > 1 run 0 is logged under the plain tag and the batch median under tag + "/median".
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch.utils.tensorboard import SummaryWriter

from aac_torch.plants.base import DriftFreePlant

# sample key -> tag prefix of its components; scalars per run get a tag of their own below
VECTOR_TAGS = {"x": "state/x", "u": "control/u", "Wc": "critic/Wc", "Wa": "actor/Wa",
               "theta_hat": "estimator/theta_hat", "theta_true": "estimator/theta_true"}
SCALAR_TAGS = {"value": "value/V", "lambda_min": "estimator/lambda_min", "bellman_error": "bellman/delta",
               "J": "cost/J"}
STANDARD_KEYS = set(VECTOR_TAGS) | set(SCALAR_TAGS) | {"t", "xbar", "u_hat"}


class TensorBoardLogger:
    def __init__(self, log_dir: Path, plant: DriftFreePlant, dt_sample: float, every: int = 1,
                 histogram_every: int = 100):
        self.writer = SummaryWriter(log_dir=str(log_dir))
        self.plant = plant
        self.every = max(1, every)
        self.histogram_every = max(1, histogram_every)
        self.count = 0

    def add_config(self, yaml_text: str) -> None:
        self.writer.add_text("config", "```yaml\n" + yaml_text + "\n```", 0)

    def _scalars(self, tag: str, values: torch.Tensor, step: int) -> None:
        """values: (B,) one scalar per run."""
        self.writer.add_scalar(tag, float(values[0]), step)
        if values.shape[0] > 1:
            self.writer.add_scalar(tag + "/median", float(values.median()), step)

    def __call__(self, samples: dict[str, torch.Tensor]) -> None:
        extra = [key for key in samples if key not in STANDARD_KEYS]
        for k, t in enumerate(samples["t"].tolist()):
            index, self.count = self.count, self.count + 1
            if index % self.every:
                continue
            step = round(t * 1000)
            at = {key: value[:, k].detach().cpu() for key, value in samples.items() if key != "t"}
            self._scalars("state/xbar_norm", at["xbar"].norm(dim=-1), step)
            for key, tag in SCALAR_TAGS.items():
                self._scalars(tag, at[key], step)
            for key, tag in VECTOR_TAGS.items():
                for i in range(at[key].shape[1]):
                    self._scalars(f"{tag}/{i}", at[key][:, i], step)
            for key in extra:
                values = at[key].reshape(at[key].shape[0], -1)
                for i in range(values.shape[1]):
                    self._scalars(f"plant/{key}/{i}", values[:, i], step)
            if index % self.histogram_every == 0:
                self.writer.add_histogram("critic/Wc", at["Wc"][0], step)
                self.writer.add_histogram("actor/Wa", at["Wa"][0], step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()
