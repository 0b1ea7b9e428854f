"""``aac-summarize <sweep dir>`` (``python -m aac_torch.summarize``): every job of a sweep in one table and one figure.

The table (summary.csv, summary.md, also printed) has a row per job folder: its overrides, status, final_state_error,
theta_error, cost and wall time (per-run figures as the median over the batch; error_ratio too when a job is IBVS;
success_rate, from metrics.json's summary, when a job is a batch), and the message of a job that failed. A job without
a readable metrics.json is a row all the same. The figure (xbar_norms.png) overlays the norm of xbar over time of run
0 of every job, coloured by one swept key, up to where run 0 froze if it diverged.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import re
import statistics
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.lines  # noqa: E402
import matplotlib.ticker  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

METRICS = ["final_state_error", "theta_error", "cost", "wall_time_s"]
IBVS_METRICS = ["error_ratio"]
LEGEND_ENTRIES = 10  # more swept values than this get a colour bar
FILES = {"csv": "summary.csv", "markdown": "summary.md", "figure": "xbar_norms.png"}


class NotASweep(ValueError):
    """The folder given is not a sweep's folder."""


@dataclass
class Job:
    folder: Path
    name: str                                               # the folder, relative to the sweep's
    overrides: list[str]
    metrics: dict[str, Any] = field(default_factory=dict)
    status: str = "missing"
    message: str = ""

    @property
    def values(self) -> dict[str, str]:
        """key -> value of each override, as given on the command line."""
        pairs = (override.split("=", 1) for override in self.overrides)
        return {pair[0].lstrip("+~"): pair[1] if len(pair) > 1 else "" for pair in pairs}

    @property
    def is_ibvs(self) -> bool:
        return "final_pixel_error" in self.metrics   # only image-based runs have a camera


def _natural(text: str) -> list:
    """Sort key that puts job 2 before job 10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def _read_job(folder: Path, sweep: Path) -> Job:
    job = Job(folder=folder, name=folder.relative_to(sweep).as_posix(), overrides=[])
    try:
        job.overrides = [str(item) for item in OmegaConf.load(folder / ".hydra" / "overrides.yaml") or []]
    except Exception as error:  # noqa: BLE001 - any damage to the file: the row says so
        job.status, job.message = "unreadable", f".hydra/overrides.yaml: {error}".splitlines()[0]
        return job
    path = folder / "metrics.json"
    if not path.exists():
        job.message = "no metrics.json: the job is running, was killed, or could not start"
        return job
    try:
        job.metrics = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        job.status, job.message = "unreadable", f"metrics.json: {error}"
        return job
    job.status = str(job.metrics.get("status", "unknown"))
    job.message = job.metrics.get("message") or ""
    return job


def _is_job(folder: Path) -> bool:
    return (folder / ".hydra" / "overrides.yaml").is_file()


def _job_folders(sweep: Path) -> list[Path]:
    """Folders under the sweep holding .hydra/overrides.yaml. A value with a "/" nests a job's folder, so the walk
    goes down until it meets a job, never into one, nor into hidden folders (.submitit) or another sweep."""
    found, pending = [], [sweep]
    while pending:
        folder = pending.pop()
        for child in folder.iterdir():
            if not child.is_dir() or child.name.startswith("."):
                continue
            if _is_job(child):
                found.append(child)
            elif not (child / "multirun.yaml").exists():
                pending.append(child)
    return sorted(found, key=lambda job: _natural(job.relative_to(sweep).as_posix()))


def find_jobs(sweep: Path) -> list[Job]:
    """Every job of a sweep, in job order. Raises NotASweep for a folder that is not one: a sweep holds Hydra's
    multirun.yaml (the basic sweeper's) or job folders (every sweeper's)."""
    if not sweep.is_dir():
        raise NotASweep(f"{sweep}: no such folder")
    if (sweep / ".hydra").is_dir():
        raise NotASweep(f"{sweep}: one run's folder (it holds .hydra/), not a sweep: give the folder above it")
    if not (sweep / "multirun.yaml").exists() and not any(_is_job(child) for child in sweep.iterdir()):
        raise NotASweep(f"{sweep}: not a sweep folder (expected Hydra's multirun.yaml or job folders with "
                        ".hydra/overrides.yaml in it)")
    return [_read_job(folder, sweep) for folder in _job_folders(sweep)]


def swept_keys(jobs: Sequence[Job]) -> list[str]:
    """The override keys whose value differs between jobs (or that some job lacks), in command-line order. A job
    whose overrides could not be read has no say."""
    jobs = [job for job in jobs if job.overrides]
    keys: list[str] = []
    for job in jobs:
        keys += [key for key in job.values if key not in keys]
    return [key for key in keys if len({job.values.get(key) for job in jobs}) > 1]


def colour_key(keys: Sequence[str]) -> str | None:
    """The key that colours the figure: the first swept key that is not the seed, else the seed."""
    return next((key for key in keys if key != "seed"), keys[0] if keys else None)


def _median(value: Any) -> float | None:
    """A number, or the median of the finite numbers of a per-run list (None when there are none)."""
    values = value if isinstance(value, list) else [value]
    finite = [float(item) for item in values if isinstance(item, (int, float)) and not isinstance(item, bool)
              and math.isfinite(item)]
    return statistics.median(finite) if finite else None


def table(jobs: Sequence[Job]) -> tuple[list[str], list[dict[str, Any]]]:
    """(columns, rows): job, overrides, one column per swept key, status, runs, the metrics, message."""
    keys = swept_keys(jobs)
    metrics = METRICS + (IBVS_METRICS if any(job.is_ibvs for job in jobs) else [])
    batches = any((job.metrics.get("batch_size") or 1) > 1 for job in jobs)
    columns = ["job", "overrides", *keys, "status", "runs", *(["success_rate"] if batches else []), *metrics,
               "message"]
    rows = []
    for job in jobs:
        row: dict[str, Any] = {"job": job.name, "overrides": " ".join(job.overrides), "status": job.status,
                               "runs": job.metrics.get("batch_size"), "message": job.message,
                               "success_rate": (job.metrics.get("summary") or {}).get("success_rate")}
        row.update({key: job.values.get(key, "") for key in keys})
        row.update({key: _median(job.metrics.get(key)) for key in metrics})
        rows.append(row)
    return columns, rows


def to_csv(columns: Sequence[str], rows: Sequence[dict]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    writer.writerows({key: "" if row.get(key) is None else row[key] for key in columns} for row in rows)
    return buffer.getvalue()


def to_markdown(sweep: Path, jobs: Sequence[Job], columns: Sequence[str], rows: Sequence[dict]) -> str:
    """The table without the overrides column: the swept keys have columns, the overrides common to every job are
    listed above it."""
    keys = set(swept_keys(jobs))
    common = [override for override in (jobs[0].overrides if jobs else []) if override.split("=", 1)[0].lstrip("+~")
              not in keys]
    shown = [column for column in columns if column != "overrides"]

    def cell(value: Any, swept: bool) -> str:
        if value is None:
            return ""
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        if swept and len(text) > 8:  # a sampler's full-precision gain: four digits read better (the CSV keeps all)
            try:
                text = f"{float(text):.4g}"
            except ValueError:
                pass
        return text.replace("|", "\\|").replace("\n", " ")

    counts = ", ".join(f"{count} {status}" for status, count in Counter(job.status for job in jobs).items())
    lines = [f"# Sweep {sweep}", "", f"{len(jobs)} jobs" + (f": {counts}" if jobs else ""),
             f"common overrides: {' '.join(common) if common else '(none)'}", "",
             "| " + " | ".join(shown) + " |", "|" + "|".join("---" for _ in shown) + "|"]
    lines += ["| " + " | ".join(cell(row.get(column), column in keys) for column in shown) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _colours(values: Sequence[str]) -> tuple[dict[str, Any], Any]:
    """value -> colour, and the ScalarMappable for a colour bar when there are too many values for a legend (None
    otherwise). Numbers take places on viridis in their order (log-spaced when they span a decade), names a cycle
    in job order."""
    distinct = list(dict.fromkeys(values))
    try:
        numbers = {value: float(value) for value in distinct}
    except ValueError:
        cycle = plt.get_cmap("tab10")
        return {value: cycle(i % 10) for i, value in enumerate(distinct)}, None
    distinct.sort(key=numbers.get)
    cmap = plt.get_cmap("viridis")
    if len(distinct) <= LEGEND_ENTRIES:
        return {value: cmap(0.9 * i / max(len(distinct) - 1, 1)) for i, value in enumerate(distinct)}, None
    low, high = numbers[distinct[0]], numbers[distinct[-1]]
    norm = (matplotlib.colors.LogNorm(low, high) if low > 0 and high / low >= 10
            else matplotlib.colors.Normalize(low, high))
    return {value: cmap(norm(number)) for value, number in numbers.items()}, \
        matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)


def plot_xbar_norms(jobs: Sequence[Job], path: Path) -> int:
    """One line per job with a trajectory.npz: the norm of xbar of run 0 over time, coloured by :func:`colour_key`
    (jobs that share its value, e.g. seeds, share a colour), dashed when the job is not ok. Returns the lines drawn."""
    keys = swept_keys(jobs)
    key = colour_key(keys)
    lines = []
    for job in jobs:
        try:
            with np.load(job.folder / "trajectory.npz") as data:
                norm = np.linalg.norm(data["xbar"][0], axis=-1)
                if "valid" in data.files:  # a frozen run 0 stops where it froze
                    norm = np.where(data["valid"][0], norm, np.nan)
                lines.append((job, data["t"], norm))
        except (OSError, KeyError, ValueError, IndexError):
            continue  # missing or unreadable: the table says what happened to the job
    value_of = {job.name: job.values.get(key, "") if key else "" for job, _, _ in lines}
    colours, mappable = _colours(list(value_of.values()))
    figure, axes = plt.subplots(figsize=(8, 5))
    for job, t, norm in lines:
        axes.semilogy(t, norm, color=colours[value_of[job.name]], lw=1.2, ls="-" if job.status == "ok" else "--")
    title = "norm of xbar, run 0 of every job"
    if key is not None:
        others = [other for other in keys if other != key]
        named = ", ".join(others) if len(", ".join(others)) <= 40 else f"the other {len(others)} swept keys"
        title += f"\ncoloured by {key}" + (f"; jobs that differ only in {named} share a colour" if others else "")
    if any(job.status != "ok" for job, _, _ in lines):
        title += "; dashed: not ok"
    axes.set(xlabel="t (s)", ylabel=r"$\|\bar{x}\|$", title=title)
    axes.grid(True, which="both", alpha=0.3)
    if mappable is not None:
        bar = figure.colorbar(mappable, ax=axes, label=key)
        for axis_format in (bar.ax.yaxis.set_major_formatter, bar.ax.yaxis.set_minor_formatter):
            axis_format(matplotlib.ticker.FormatStrFormatter("%.3g"))
    elif key is not None and lines:
        handles = [matplotlib.lines.Line2D([], [], color=colour, lw=1.2) for colour in colours.values()]
        axes.legend(handles, [f"{key}={value}" for value in colours], fontsize="small")
    figure.tight_layout()
    figure.savefig(path, dpi=150)
    plt.close(figure)
    return len(lines)


def summarize(sweep: Path) -> dict[str, Any]:
    """Write the table and the figure into the sweep's folder; returns the jobs, the Markdown text and the paths."""
    jobs = find_jobs(sweep)
    columns, rows = table(jobs)
    markdown = to_markdown(sweep, jobs, columns, rows)
    paths = {name: sweep / file for name, file in FILES.items()}
    paths["csv"].write_text(to_csv(columns, rows))
    paths["markdown"].write_text(markdown)
    plot_xbar_norms(jobs, paths["figure"])
    return {"jobs": jobs, "columns": columns, "rows": rows, "markdown": markdown, "paths": paths}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aac-summarize", description="One table and one figure of every job of a "
                                     "sweep (aac-run -m ...), written into the sweep's folder.")
    parser.add_argument("sweep", type=Path, help="a sweep's folder, e.g. runs/multirun/2026-01-01_12-00-00")
    args = parser.parse_args(argv)
    try:
        result = summarize(args.sweep)
    except NotASweep as error:
        print(f"aac-summarize: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # e.g. a sweep folder we may read but not write
        print(f"aac-summarize: {error.filename or args.sweep}: {error.strerror or error}", file=sys.stderr)
        return 1
    print(result["markdown"])
    print("wrote " + ", ".join(str(path) for path in result["paths"].values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
