"""metrics.json and trajectory.npz, each written to a temporary file and renamed, so no reader sees half a file."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch


def _jsonable(value: Any) -> Any:
    """Non-finite floats become null: strict JSON has no NaN or Infinity."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {key: _jsonable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(item) for item in value]
    return value


def write_metrics(path: Path, metrics: Mapping[str, Any]) -> None:
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_text(json.dumps(_jsonable(metrics), indent=2, allow_nan=False) + "\n")
    os.replace(temporary, path)


def write_trajectory(path: Path, samples: Mapping[str, torch.Tensor]) -> None:
    """Every sampled signal: ``t`` (T,) and the others batch first, (B, T, ...), among them the bool mask ``valid``
    (B, T) of the samples at which each run was integrated (False after a diverged run froze)."""
    arrays = {key: value.detach().cpu().numpy() for key, value in samples.items()}
    temporary = path.with_name(path.name + ".tmp.npz")
    with open(temporary, "wb") as handle:
        np.savez_compressed(handle, **arrays)
    os.replace(temporary, path)


def read_trajectory(path: Path) -> dict[str, np.ndarray]:
    """Every array of a trajectory.npz, ``valid`` (bool) included; a file written before there was a mask has no
    ``valid`` (then nothing says which samples are a frozen run's held state)."""
    with np.load(path) as data:
        return {key: data[key] for key in data.files}
