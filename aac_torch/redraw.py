"""A finished run's figures, drawn from its folder: :func:`draw_figures` and ``aac-figures FOLDER ...``.

The jobs of a sweep draw no figures by default (``output.figures: auto``): eight PNGs a job cost several times the
job's integration, and a sweep is compared by ``aac-summarize``. This draws them afterwards, from what the run folder
holds (its recorded config, trajectory.npz, optimal.npz and policy.npz, metrics.json for a grid's maps): the same
files, pixel for pixel, that the run would have drawn with ``output.figures=true``, and the same images in its
TensorBoard events.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Sequence

from aac_torch.errors import ConfigError, OneLineParser, one_line
from aac_torch.experiment import build
from aac_torch.outputs.records import read_trajectory
from aac_torch.run_dir import FolderInUse, written_by_this_run
from aac_torch.runner import POLICY, load_run, write_run_figures
from aac_torch.summarize import NotASweep, find_jobs
from aac_torch.torch_settings import default_dtype


def draw_figures(path: str | Path, *, tensorboard: bool = True) -> list[Path]:
    """Draw the figures of the run folder ``path`` into its figures/ (replacing any there), as the run would have
    drawn them (in its ``output.figure_format``); with ``tensorboard``, also as images in its tb/ events, where it
    has them. Returns the files written.

    Raises
    ------
    FileNotFoundError
        Where ``path`` is not a run folder, or lacks what the figures are drawn from: metrics.json, the recorded
        config (.hydra/config.yaml) or trajectory.npz (a run that failed before its first sample has none).
    ValueError
        Where trajectory.npz, optimal.npz or policy.npz does not read (empty, cut short, damaged) or lacks an array
        the figures draw: on the file.
    ConfigError
        Where the recorded config no longer builds (on its key).
    FolderInUse
        Where a run is writing the folder now (its lock, :func:`aac_torch.run_dir.written_by_this_run`): nothing is
        drawn there.
    """
    folder = Path(path)
    if not folder.is_dir():  # the lock would make it: load_run says what is missing
        return _draw_figures(folder, tensorboard)
    try:
        with written_by_this_run(folder):
            return _draw_figures(folder, tensorboard)
    except FolderInUse:  # not the run's "output_dir" wording: this one asked to draw
        raise FolderInUse("path", "a run folder that no run is writing now (one is: wait for it to end)",
                          str(folder)) from None


def _draw_figures(folder: Path, tensorboard: bool) -> list[Path]:
    result = load_run(folder)
    if result.config is None:
        raise FileNotFoundError(f"{folder}: no .hydra/config.yaml, the run's config (its plant's names and units)")
    if not result.trajectory:
        raise FileNotFoundError(f"{folder}: no trajectory.npz to draw (the run stopped before its first sample)")
    experiment = build(result.config)
    optimal, policy = (read_trajectory(folder / name) if (folder / name).is_file() else None
                       for name in ("optimal.npz", POLICY))
    with default_dtype(experiment.dtype):
        try:
            written = write_run_figures(experiment, folder, result.trajectory, result.metrics, optimal, policy)
        except KeyError as error:  # an npz that reads but lacks an array the figures draw (cut down by hand)
            lacking = _lacking(error, {"trajectory.npz": result.trajectory, "optimal.npz": optimal, POLICY: policy})
            if lacking is None:
                raise
            raise ValueError(f"{folder / lacking}: no array {error.args[0]!r}, which the figures draw") from error
    if tensorboard and (folder / "tb").is_dir():
        from aac_torch.outputs.tensorboard import add_figure_images  # noqa: PLC0415 - TensorBoard imports slowly

        add_figure_images(folder / "tb", folder / "figures", round(float(result.metrics.get("t_final") or 0) * 1000))
    return written


def _lacking(error: KeyError, files: dict[str, dict | None]) -> str | None:
    """The first of ``files`` (name: its arrays, None where the folder has none) without the array that ``error``
    looked up: the file to name, rather than a bare ``KeyError: 'xbar'``; None where each of them has it."""
    key = error.args[0] if len(error.args) == 1 else None
    if not isinstance(key, str):
        return None
    return next((name for name, arrays in files.items() if arrays is not None and key not in arrays), None)


def run_folders(path: str | Path) -> list[Path]:
    """The run folders of ``path``: itself where it is one, else its jobs (a sweep's, or the runs under a folder
    of runs), in job order, as :func:`aac_torch.summarize.find_jobs` finds them."""
    folder = Path(path)
    if (folder / "metrics.json").is_file():
        return [folder]
    return [job.folder for job in find_jobs(folder)]


def _message(folder: Path, error: Exception) -> str:
    """What went wrong in ``folder``, on one line: the error's own text where it names the folder or its file (what
    the folder lacks, an npz that does not read: :func:`aac_torch.outputs.records.read_trajectory`), else the folder
    and the error's type and first line."""
    text = str(error).strip()
    return text.splitlines()[0] if text.startswith(str(folder)) else f"{folder}: {one_line(error)}"


def _failed_before_samples(folder: Path) -> str | None:
    """The message of a run whose metrics.json says it failed (``status: error``) and that has no trajectory.npz;
    None for any other folder (whatever it lacks is :func:`draw_figures`'s to report)."""
    if (folder / "trajectory.npz").exists():
        return None
    try:
        metrics = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(metrics, dict) or metrics.get("status") != "error":
        return None
    return str(metrics.get("message") or "no message")


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(prog="aac-figures", description="Draw the figures of finished runs from their folders "
                           "(a sweep's jobs draw none by default: output.figures=auto).")
    parser.add_argument("folders", type=Path, nargs="+", metavar="FOLDER",
                        help="a run's folder, a sweep's (runs/multirun/<date_time>) or a folder of runs")
    parser.add_argument("--no-tensorboard", action="store_true", help="leave tb/ as it is (no images added)")
    args = parser.parse_args(argv)
    try:
        folders = [run for folder in args.folders for run in run_folders(folder)]
    except NotASweep as error:
        print(f"aac-figures: {error}", file=sys.stderr)
        return 2
    failed = 0
    for folder in folders:
        failure = _failed_before_samples(folder)
        if failure is not None:  # a sweep's job that failed (a config error, say): nothing to draw, and no fault
            print(f"{folder}: no figures, the run failed before its first sample: {failure}")
            continue
        try:
            written = draw_figures(folder, tensorboard=not args.no_tensorboard)
        except FolderInUse:  # a run, or another aac-figures, writes it: its figures would be stale, or torn
            message = f"{folder}: a run is writing it now: no figures drawn (wait for it to end)"
        except ConfigError as error:
            message = f"{folder}: config error: {error}"
        except (OSError, ValueError) as error:  # a file missing or unreadable (damaged npz, metrics.json), a figure
            message = _message(folder, error)
        else:
            print(f"{folder}: {len(written)} figures")
            continue
        failed += 1
        print(f"aac-figures: {message}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
