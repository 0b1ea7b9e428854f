"""metrics.json, trajectory.npz, optimal.npz and a grid run's grid.csv, each written to a temporary file and renamed,
so no reader sees half a file; the figures go the same way (:func:`write_whole`)."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import time
import zipfile
import zlib
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch

from aac_torch import forked
from aac_torch.errors import one_line
from aac_torch.interrupts import held_interrupts
from aac_torch.outputs.settings import OutputSettings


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
        with forked.writing(temporary):  # a forked child stopped meanwhile removes it (forked._stopped)
            write(temporary)
        os.replace(temporary, path)
    except BaseException as error:
        with contextlib.suppress(OSError):  # the write's own error is the one to report (a read-only folder's unlink
            temporary.unlink(missing_ok=True)  # error had replaced it)
        if isinstance(error, OSError) and error.errno is not None and error.filename is None:
            error.filename = str(path)  # a full disk in the zip writer named no file: "No space left on device"
        raise


def write_whole(path: Path, write: Callable[[Path], None]) -> None:
    """``write(temporary)`` a file (a figure), then rename it to ``path``: an interruption or a full disk leaves the
    previous file or none, never half of one. The temporary name ends as ``path`` does (``.tmp<pid>.png``), for the
    writers that read the format from the suffix, and is this process's own: two aac-summarize of one sweep at once
    had one rename the other's temporary file from under it."""
    _replace(path.with_name(f"{path.stem}.tmp{os.getpid()}{path.suffix}"), path, write)


def write_metrics(path: Path, metrics: Mapping[str, Any]) -> None:
    """metrics.json, whole: Ctrl-C and SIGTERM wait for it (a small file), then interrupt."""
    text = json.dumps(_jsonable(metrics), indent=2, allow_nan=False) + "\n"
    with held_interrupts():
        _replace(path.with_name(path.name + ".tmp"), path, lambda temporary: temporary.write_text(text))


def write_trajectory(path: Path, samples: Mapping[str, torch.Tensor | np.ndarray],
                     compression: bool | str = OutputSettings.compression) -> None:
    """Every sampled signal: ``t`` (T,) and the others batch first, (B, T, ...), among them the bool mask ``valid``
    (B, T) of the samples at which each run was integrated (False after a diverged run froze). Also optimal.npz's
    trajectories (numpy arrays). ``compression``: true deflates every array, false none, auto those that
    :func:`deflates` (``output.compression``)."""
    arrays = {key: value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
              for key, value in samples.items()}
    if not (isinstance(compression, bool) or compression == "auto"):
        raise ValueError(f"compression: expected true, false or auto, got {compression!r}")
    _replace(path.with_name(path.name + ".tmp.npz"), path, lambda temporary: _savez(temporary, arrays, compression))


# zlib's fastest level: numpy's savez_compressed (level 6) took 14.7 s for a 1024-run batch's samples (527 MB of
# float64: 285 MB written), level 1 5.6 s for 292 MB; samples of noise-like floats gain little from a higher level
COMPRESSION_LEVEL = 1
# output.compression: auto deflates an array only where that at least halves it. The noise-like floats of a batch's
# samples shrink to 0.6-0.96 of their size at 50-90 MB/s (a 256-run IBVS batch: 16 s for 720 MB written as 551 MB);
# what halves (masks, true parameters, a probe every run shares) goes at 150-900 MB/s (benchmarks/RESULTS.md)
DEFLATE_BELOW = 0.5
TRIAL_PIECES, TRIAL_BYTES = 4, 1 << 18  # an array is judged on this many evenly spaced pieces of this many bytes


def deflates(array: np.ndarray) -> bool:
    """Whether zlib at :data:`COMPRESSION_LEVEL` shrinks ``array``'s bytes to :data:`DEFLATE_BELOW` of their size or
    less, judged on :data:`TRIAL_PIECES` evenly spaced pieces of :data:`TRIAL_BYTES` (all of it where it is
    smaller): a few milliseconds for an array of any size."""
    data = np.ascontiguousarray(array).reshape(-1).view(np.uint8)
    if len(data) <= TRIAL_PIECES * TRIAL_BYTES:
        pieces = [data]
    else:
        pieces = [data[start:start + TRIAL_BYTES]
                  for start in np.linspace(0, len(data) - TRIAL_BYTES, TRIAL_PIECES, dtype=np.int64)]
    size = sum(len(piece) for piece in pieces)
    return size > 0 and sum(len(zlib.compress(piece, COMPRESSION_LEVEL)) for piece in pieces) <= DEFLATE_BELOW * size


def _savez(path: Path, arrays: Mapping[str, np.ndarray], compression: bool | str) -> None:
    """numpy's ``savez_compressed`` (an .npy member per array in a zip64 archive), at :data:`COMPRESSION_LEVEL`, for
    the arrays ``compression`` deflates (see :func:`write_trajectory`); the others are stored, as ``np.savez``
    does. ``np.load`` reads either."""
    with zipfile.ZipFile(path, mode="w", compression=zipfile.ZIP_DEFLATED, compresslevel=COMPRESSION_LEVEL,
                         allowZip64=True) as archive:
        for key, array in arrays.items():
            member: str | zipfile.ZipInfo = f"{key}.npy"  # a name: the archive's compression
            if not (compression is True or (compression == "auto" and deflates(array))):
                member = zipfile.ZipInfo(member, date_time=time.localtime()[:6])  # ZIP_STORED
                member.external_attr = 0o600 << 16  # as the archive gives a member it names
            with archive.open(member, mode="w", force_zip64=True) as file:
                np.lib.format.write_array(file, array, allow_pickle=False)


def write_table(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """A CSV file with a header of the first row's keys, one line per row (null and non-finite numbers empty)."""
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(rows[0]) if rows else [], lineterminator="\n")
    writer.writeheader()
    writer.writerows({key: "" if value is None else value for key, value in _jsonable(row).items()} for row in rows)
    with held_interrupts():
        _replace(path.with_name(path.name + ".tmp"), path, lambda temporary: temporary.write_text(text.getvalue()))


def read_trajectory(path: Path, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Every array of a trajectory.npz, ``valid`` (bool) included; a file written before there was a mask has no
    ``valid`` (then nothing says which samples are a frozen run's held state). Also optimal.npz and policy.npz.
    With ``names``, only those of them the file holds: each array is decompressed as it is read, and aac-summarize's
    figure needs three of a dozen.

    Raises
    ------
    ValueError
        Where ``path`` is no readable npz, whatever the damage (empty, cut short, not a zip, a member missing or
        corrupt): numpy and zipfile raise a dozen types (EOFError, zipfile.BadZipFile, zlib.error, KeyError, ...),
        none naming the file; this one names it, on one line, for the tools' one-line errors. A missing file is
        the FileNotFoundError it is: what its absence means is the caller's to say.
    """
    try:
        arrays = _npz_arrays(path, names)
    except FileNotFoundError:  # not damage: the callers say what a missing file means
        raise
    except Exception as error:  # noqa: BLE001 - any damage to the file, as the tools report a junk one
        raise ValueError(f"{path}: not a readable npz file ({_damage(error)})") from error
    if arrays is None:
        raise ValueError(f"{path}: not a readable npz file (not a zip archive: {os.path.getsize(path)} bytes)")
    return arrays


def _npz_arrays(path: Path, names: Sequence[str] | None) -> dict[str, np.ndarray] | None:
    """The arrays of :func:`read_trajectory`, or None where the file is no zip at all (empty, cut short before its
    directory, another file), which numpy would take for a pickle it refuses to load: no help to the reader."""
    with open(path, "rb") as handle:
        if not zipfile.is_zipfile(handle):
            return None
        handle.seek(0)
        with np.load(handle) as data:
            arrays = {key: data[key] for key in data.files if names is None or key in names}
    strays = [key for key, value in arrays.items() if not isinstance(value, np.ndarray)]  # numpy hands back bytes
    if strays:
        raise ValueError(f"{strays[0]!r} is not an .npy array")
    return arrays


def _damage(error: Exception) -> str:
    """``one_line(error)``, its type named with its module where it is not a builtin: zlib's is ``error`` alone."""
    module = type(error).__module__
    return one_line(error) if module == "builtins" else f"{module}.{one_line(error)}"
