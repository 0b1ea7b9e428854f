"""metrics.json, trajectory.npz, optimal.npz and a grid run's grid.csv, each written to a temporary file and renamed,
so no reader sees half a file; the figures go the same way (:func:`write_whole`)."""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch

from aac_torch.interrupts import held_interrupts


def _jsonable(value: Any) -> Any:
    """Non-finite floats become null: strict JSON has no NaN or Infinity."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {key: _jsonable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(item) for item in value]
    return value


def _replace(temporary: Path, path: Path, write: Callable[[Path], None]) -> None:
    """``write`` the temporary file, then rename it over ``path``; a write that fails (a full disk, a Ctrl-C) leaves
    no temporary file behind."""
    try:
        write(temporary)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def write_whole(path: Path, write: Callable[[Path], None]) -> None:
    """``write(temporary)`` a file (a figure), then rename it to ``path``: an interruption or a full disk leaves the
    previous file or none, never half of one. The temporary name ends as ``path`` does (``.tmp.png``), for the
    writers that read the format from the suffix."""
    _replace(path.with_name(f"{path.stem}.tmp{path.suffix}"), path, write)


def write_metrics(path: Path, metrics: Mapping[str, Any]) -> None:
    """metrics.json, whole: Ctrl-C and SIGTERM wait for it (a small file), then interrupt."""
    text = json.dumps(_jsonable(metrics), indent=2, allow_nan=False) + "\n"
    with held_interrupts():
        _replace(path.with_name(path.name + ".tmp"), path, lambda temporary: temporary.write_text(text))


def write_trajectory(path: Path, samples: Mapping[str, torch.Tensor | np.ndarray]) -> None:
    """Every sampled signal: ``t`` (T,) and the others batch first, (B, T, ...), among them the bool mask ``valid``
    (B, T) of the samples at which each run was integrated (False after a diverged run froze). Also optimal.npz's
    trajectories (numpy arrays)."""
    arrays = {key: value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
              for key, value in samples.items()}

    def write(temporary: Path) -> None:
        with open(temporary, "wb") as handle:
            np.savez_compressed(handle, **arrays)

    _replace(path.with_name(path.name + ".tmp.npz"), path, write)


def write_table(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """A CSV file with a header of the first row's keys, one line per row (null and non-finite numbers empty)."""
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(rows[0]) if rows else [], lineterminator="\n")
    writer.writeheader()
    writer.writerows({key: "" if value is None else value for key, value in _jsonable(row).items()} for row in rows)
    with held_interrupts():
        _replace(path.with_name(path.name + ".tmp"), path, lambda temporary: temporary.write_text(text.getvalue()))


def read_trajectory(path: Path) -> dict[str, np.ndarray]:
    """Every array of a trajectory.npz, ``valid`` (bool) included; a file written before there was a mask has no
    ``valid`` (then nothing says which samples are a frozen run's held state)."""
    with np.load(path) as data:
        return {key: data[key] for key in data.files}
