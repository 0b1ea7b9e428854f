"""``aac-summarize FOLDER [FOLDER ...]`` (``python -m aac_torch.summarize``): the jobs of sweeps, run folders and
folders of runs in one table, aggregated over seeds, and figures.

The job table (summary.csv, summary.md, printed without ``--group-by``) has a row per job folder: its overrides,
status, final_state_error, theta_error, cost and wall time (per-run figures as the median over the batch; error_ratio
too when a job is IBVS; success_rate, from metrics.json's summary, when a job is a batch), and the message of a job
that failed. A job without a readable metrics.json is a row all the same. The figure (xbar_norms.png) overlays the
norm of xbar over time of run 0 of every job, coloured by one swept key, up to where run 0 froze if it diverged.

The aggregate table (aggregate.csv or ``--csv PATH``, aggregate.md beside it, always printed) has a row per value of
the ``--group-by`` keys (by default the swept keys but the seeds) and, per metric, the number of runs, their mean,
standard deviation, median and the 95 % t-interval of the mean, over every run that ended ok of every job in the group
(a batch of B runs gives B values). Its figure (``<metric>_by_<key>.png`` beside the CSV, ``--plot METRIC:KEY``) draws
the mean of one metric against one key with that interval as error bars.
"""

from __future__ import annotations

import csv
import functools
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
from hydra.core.override_parser.overrides_parser import OverridesParser  # noqa: E402
from hydra.errors import OverrideParseException  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from omegaconf.errors import OmegaConfBaseException  # noqa: E402

from aac_torch.errors import OneLineParser, one_line  # noqa: E402
from aac_torch.outputs.records import read_trajectory, write_whole  # noqa: E402

METRICS = ["final_state_error", "theta_error", "cost", "wall_time_s"]
IBVS_METRICS = ["error_ratio"]
LEGEND_ENTRIES = 10  # more swept values than this get a colour bar
FILES = {"csv": "summary.csv", "markdown": "summary.md", "figure": "xbar_norms.png"}
AGGREGATE = "aggregate.csv"                    # in the first folder, unless --csv says where
SEED_KEYS = ("seed", "batch.seed")             # what the default grouping aggregates over
STATISTICS = ("n", "mean", "std", "median", "ci_low", "ci_high")
# Student's t quantile at 0.975 for 1..30 degrees of freedom (scipy.stats.t.ppf); beyond, the Cornish-Fisher series
T_975 = (12.706205, 4.302653, 3.182446, 2.776445, 2.570582, 2.446912, 2.364624, 2.306004, 2.262157, 2.228139,
         2.200985, 2.178813, 2.160369, 2.144787, 2.131450, 2.119905, 2.109816, 2.100922, 2.093024, 2.085963,
         2.079614, 2.073873, 2.068658, 2.063899, 2.059539, 2.055529, 2.051831, 2.048407, 2.045230, 2.042272)


class NotASweep(ValueError):
    """The folder given holds no job: not a sweep, a run or a folder of runs."""


class UnknownName(ValueError):
    """A metric or a key given on the command line that no job has."""


@dataclass
class Job:
    folder: Path
    name: str                                               # the folder, relative to the sweep's
    overrides: list[str]
    metrics: dict[str, Any] = field(default_factory=dict)
    status: str = "missing"
    message: str = ""
    records: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)  # .hydra/*.yaml, once read

    @property
    def values(self) -> dict[str, str]:
        """key -> value of each override, as given on the command line."""
        pairs = (override.split("=", 1) for override in self.overrides)
        return {pair[0].lstrip("+~"): pair[1] if len(pair) > 1 else "" for pair in pairs}

    @property
    def is_ibvs(self) -> bool:
        return "final_pixel_error" in self.metrics   # only image-based runs have a camera

    def _recorded(self, name: str) -> Any:
        """The job's .hydra/<name>, loaded once; None where it is missing or unreadable."""
        if name not in self.records:
            try:
                self.records[name] = OmegaConf.load(self.folder / ".hydra" / name)
            except Exception:  # noqa: BLE001 - missing or damaged: the key is looked up elsewhere
                self.records[name] = None
        return self.records[name]

    def value(self, key: str) -> str | None:
        """The job's value of ``key`` as text: its override, else the config group option Hydra picked
        (``basis``: ``rbf``), else the setting in its composed config (``critic.gamma_c``, ``x0``); None where it has
        none. Numbers read the same however they were written (``5`` and ``5.0`` are ``5``), and so do lists and dicts
        (``[1,0.5]`` on the command line and ``[1.0, 0.5]`` in the config are ``[1, 0.5]``: :func:`_same_value`)."""
        if key in self.values:
            return _same_value(_parsed(self.values[key]))
        hydra = self._recorded("hydra.yaml")
        choice = OmegaConf.select(hydra, f"hydra.runtime.choices.{key}", default=None) if hydra is not None else None
        if choice is not None:
            return str(choice)
        config = self._recorded("config.yaml")
        setting = OmegaConf.select(config, key, default=None, throw_on_resolution_failure=False) \
            if config is not None else None
        if setting is None:
            return None
        return _same_value(_container(setting) if OmegaConf.is_config(setting) else setting)

    def run_values(self, metric: str) -> list[float]:
        """The finite values of ``metric`` of the job's runs that ended ok (one for a per-job number such as
        wall_time_s or success_rate, kept when some run ended ok)."""
        value = (self.metrics.get("summary") or {}).get(metric) if metric == "success_rate" \
            else self.metrics.get(metric)
        status = self.metrics.get("run_status")
        values = value if isinstance(value, list) else [value]
        if isinstance(status, list) and len(status) == len(values) and isinstance(value, list):
            values = [item for item, run in zip(values, status) if run == "ok"]
        elif self.status != "ok" and not (isinstance(status, list) and "ok" in status):
            values = []
        return [float(item) for item in values if _is_number(item) and math.isfinite(item)]


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _same_number(text: str) -> str:
    """``text``, with a number written once way: 5, 5.0 and 5e0 are ``5``, 0.10 is ``0.1``; and a boolean so,
    ``False`` (a config's, as text) and ``false`` (the command line's) are ``false``."""
    if text.lower() in ("true", "false"):
        return text.lower()
    try:
        number = float(text)
    except (TypeError, ValueError):
        return text
    if not math.isfinite(number) or text.strip().lower() in ("nan", "inf", "-inf", "+inf", "infinity"):
        return text
    return str(int(number)) if number.is_integer() and abs(number) < 1e16 else repr(number)


def _same_value(value: Any) -> str:
    """A setting as text, one way for one value: a number as :func:`_same_number` writes it, a list as ``[1, 0.5]``
    and a dict as ``{a: 1, b: 2}`` (its keys sorted: two dicts that are equal read the same), their items alike."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{key}: {_same_value(value[key])}" for key in sorted(value, key=str)) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_same_value(item) for item in value) + "]"
    if isinstance(value, bool):  # the config's False and the command line's false
        return "true" if value else "false"
    return "null" if value is None else _same_number(str(value))


def _parsed(text: str) -> Any:
    """An override's value: a list or a dict (``[1,0.5]``, ``{a:1}``) as Hydra reads it, anything else (or what does
    not parse) the text itself, as it was given."""
    if not text.startswith(("[", "{")):
        return text
    try:
        return OverridesParser.create().parse_override(f"key={text}").value()
    except OverrideParseException:
        return text


def _container(setting: Any) -> Any:
    """A list or dict of the config as Python's, its interpolations resolved (as they are where it is read; left as
    written where one does not resolve)."""
    try:
        return OmegaConf.to_container(setting, resolve=True)
    except OmegaConfBaseException:
        return OmegaConf.to_container(setting, resolve=False)


def _natural(text: str) -> list:
    """Sort key that puts job 2 before job 10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def _read_job(folder: Path, sweep: Path) -> Job:
    """The job of ``folder``: its overrides (none for a run of aac.run, which records no overrides.yaml), status,
    metrics and message."""
    job = Job(folder=folder, name=folder.relative_to(sweep).as_posix(), overrides=[])
    overrides = folder / ".hydra" / "overrides.yaml"
    try:
        job.overrides = [str(item) for item in OmegaConf.load(overrides) or []] if overrides.exists() else []
    except Exception as error:  # noqa: BLE001 - any damage to the file: the row says so
        job.status, job.message = "unreadable", f".hydra/overrides.yaml: {error}".splitlines()[0]
        return job
    path = folder / "metrics.json"
    if not path.exists():
        job.message = "no metrics.json: the job is running, was killed, or could not start"
        return job
    try:
        metrics = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        job.status, job.message = "unreadable", f"metrics.json: {error}"
        return job
    if not isinstance(metrics, dict):  # JSON, but not what a run writes
        job.status = "unreadable"
        job.message = f"metrics.json: an object of metrics expected, got a {type(metrics).__name__}"
        return job
    job.metrics = metrics
    job.status = str(job.metrics.get("status", "unknown"))
    job.message = job.metrics.get("message") or ""
    return job


def _is_job(folder: Path) -> bool:
    """A job of a sweep or a run of aac-run (.hydra/overrides.yaml, written as it starts), or a run of the Python
    API's aac.run, which records .hydra/config.yaml alone (and metrics.json when it ends)."""
    hydra = folder / ".hydra"
    return (hydra / "overrides.yaml").is_file() or ((hydra / "config.yaml").is_file()
                                                    and (folder / "metrics.json").is_file())


JOB_DEPTH = 6  # folder levels below the one given where jobs are looked for (runs/<date>/<time> is 2)


def _job_folders(sweep: Path) -> list[Path]:
    """Folders under the sweep that are jobs (:func:`_is_job`). A value with a "/" nests a job's folder, so the walk
    goes down until it meets a job, never into one, nor into hidden folders (.submitit) or another sweep, and at most
    :data:`JOB_DEPTH` levels (a folder that is no sweep, /usr say, is not walked whole)."""
    found, pending = [], [(sweep, 1)]
    while pending:
        folder, depth = pending.pop()
        for child in folder.iterdir():
            if not child.is_dir() or child.name.startswith("."):
                continue
            if _is_job(child):
                found.append(child)
            elif depth < JOB_DEPTH and not (child / "multirun.yaml").exists():
                pending.append((child, depth + 1))
    return sorted(found, key=lambda job: _natural(job.relative_to(sweep).as_posix()))


def find_jobs(sweep: Path) -> list[Job]:
    """Every job of a folder, in job order: a sweep's (it holds Hydra's multirun.yaml or job folders), a single
    run's (aac-run's or aac.run's, :func:`_is_job`: one job, named after the folder), or any folder with run folders
    under it (``runs/`` or ``runs/<date>``: single runs; sweeps inside it are not entered). Raises NotASweep for a
    folder that is none of these."""
    if not sweep.is_dir():
        raise NotASweep(f"{sweep}: no such folder")
    if _is_job(sweep):
        return [_read_job(sweep, sweep.parent)]
    folders = _job_folders(sweep)
    if not (sweep / "multirun.yaml").exists() and not folders:
        raise NotASweep(f"{sweep}: not a sweep folder (expected Hydra's multirun.yaml, job folders with "
                        f".hydra/overrides.yaml, or run folders under it, within {JOB_DEPTH} levels)")
    return [_read_job(folder, sweep) for folder in folders]


def collect(folders: Sequence[Path]) -> list[Job]:
    """The jobs of every folder (:func:`find_jobs`), in the order given; with more than one folder each job's name
    starts with its folder's (``A/0_seed=0``; the folder's path where two share a name). A folder given twice
    counts once."""
    folders = list(dict.fromkeys(Path(folder) for folder in folders))
    found = [(folder, find_jobs(folder)) for folder in folders]
    if len(found) == 1:
        return found[0][1]
    names = [folder.name or str(folder) for folder in folders]
    labels = [name if names.count(name) == 1 else str(folder) for name, folder in zip(names, folders)]
    jobs = []
    for label, (folder, folder_jobs) in zip(labels, found):
        for job in folder_jobs:
            job.name = job.name if _is_job(folder) else f"{label}/{job.name}"
            jobs.append(job)
    return jobs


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


def to_markdown(sweep: Path | str, jobs: Sequence[Job], columns: Sequence[str], rows: Sequence[dict]) -> str:
    """The table without the overrides column: the swept keys have columns, the overrides common to every job are
    listed above it."""
    keys = set(swept_keys(jobs))
    common = [override for override in (jobs[0].overrides if jobs else []) if override.split("=", 1)[0].lstrip("+~")
              not in keys]
    shown = [column for column in columns if column != "overrides"]
    counts = ", ".join(f"{count} {status}" for status, count in Counter(job.status for job in jobs).items())
    lines = [f"# Sweep {sweep}", "", f"{len(jobs)} jobs" + (f": {counts}" if jobs else ""),
             f"common overrides: {' '.join(common) if common else '(none)'}", "",
             "| " + " | ".join(shown) + " |", "|" + "|".join("---" for _ in shown) + "|"]
    lines += ["| " + " | ".join(_cell(row.get(column), column in keys) for column in shown) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _cell(value: Any, swept: bool = False) -> str:
    """A Markdown table cell: floats to 4 digits, a swept value of more than 8 characters too (a sampler's
    full-precision gain: the CSV keeps all)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    text = f"{value:.4g}" if isinstance(value, float) else str(value)
    if swept and len(text) > 8:
        try:
            text = f"{float(text):.4g}"
        except ValueError:
            pass
    return text.replace("|", "\\|").replace("\n", " ")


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


def _short(value: str) -> str:
    """A swept value for a legend: a number in at most 4 significant digits (0.30000000000000004 -> 0.3)."""
    try:
        return f"{float(value):.4g}"
    except ValueError:
        return value


def plot_xbar_norms(jobs: Sequence[Job], path: Path, notes: list[str] | None = None) -> int:
    """One line per job with a trajectory.npz: the norm of xbar of run 0 over time, coloured by :func:`colour_key`
    (jobs that share its value, e.g. seeds, share a colour), dashed when the job is not ok. Returns the lines drawn;
    a job whose trajectory.npz is there but does not read adds a line to ``notes`` naming it (its row may say ok)."""
    keys = swept_keys(jobs)
    key = colour_key(keys)
    lines = []
    for job in jobs:
        trajectory = job.folder / "trajectory.npz"
        try:
            data = read_trajectory(trajectory, names=("t", "xbar", "valid"))
            norm = np.linalg.norm(data["xbar"][0], axis=-1)
            if "valid" in data:  # a frozen run 0 stops where it froze
                norm = np.where(data["valid"][0], norm, np.nan)
            lines.append((job, data["t"], norm))
        except FileNotFoundError:
            continue  # no samples (failed, running, killed): the table says what happened to the job
        except (OSError, KeyError, ValueError, IndexError) as error:
            if notes is not None:
                notes.append(f"note: {job.name} is left out of {Path(path).name}: {_unread(trajectory, error)}")
    value_of = {job.name: job.values.get(key, "") if key else "" for job, _, _ in lines}
    colours, mappable = _colours(list(value_of.values()))
    figure, axes = plt.subplots(figsize=(8, 5))
    for job, t, norm in lines:
        axes.semilogy(t, norm, color=colours[value_of[job.name]], lw=1.2, ls="-" if job.status == "ok" else "--")
    title = "norm of xbar, run 0 of every job"
    if key is not None:
        others = [other for other in keys if other != key]
        named = ", ".join(others) if len(", ".join(others)) <= 40 else f"the other {len(others)} swept keys"
        shared = len(set(value_of.values())) < len(value_of)  # the note only where two jobs do share a colour
        title += f"\ncoloured by {key}" + (f"; jobs that differ only in {named} share a colour"
                                           if others and shared else "")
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
        axes.legend(handles, [f"{key}={_short(value)}" for value in colours], fontsize="small")
    figure.tight_layout()
    write_whole(Path(path), functools.partial(figure.savefig, dpi=150))
    plt.close(figure)
    return len(lines)


def _unread(trajectory: Path, error: Exception) -> str:
    """Why ``trajectory`` gave no line, on one line, naming it."""
    if isinstance(error, KeyError):
        return f"{trajectory}: no array {error.args[0]!r}"
    first = str(error).strip().splitlines()[0] if str(error).strip() else ""
    return first if first.startswith(str(trajectory)) else f"{trajectory}: {one_line(error)}"


def t_quantile(df: int) -> float:
    """Student's t quantile at 0.975 with ``df`` degrees of freedom: tabulated up to 30, then the Cornish-Fisher
    series in 1/df (within 1e-6 of scipy.stats.t.ppf there)."""
    if df < 1:
        return math.nan
    if df <= len(T_975):
        return T_975[df - 1]
    z = 1.959963984540054
    return (z + (z ** 3 + z) / (4 * df) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * df ** 2)
            + (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / (384 * df ** 3))


def describe(values: Sequence[float]) -> dict[str, float]:
    """n, mean, sample standard deviation, median and the 95 % t-interval of the mean (mean +- t * std / sqrt(n),
    which assumes roughly normal values or enough of them); NaN where n is too small (std and interval need 2)."""
    n = len(values)
    mean = statistics.fmean(values) if n else math.nan
    std = statistics.stdev(values) if n > 1 else math.nan
    half = t_quantile(n - 1) * std / math.sqrt(n) if n > 1 else math.nan
    return {"n": n, "mean": mean, "std": std, "median": statistics.median(values) if n else math.nan,
            "ci_low": mean - half, "ci_high": mean + half}


def known_metrics(jobs: Sequence[Job]) -> list[str]:
    """The metrics :func:`aggregate` can take: the default ones, success_rate, and every number or list of numbers
    in some job's metrics.json."""
    found = METRICS + IBVS_METRICS + ["success_rate"]
    for job in jobs:
        for key, value in job.metrics.items():
            values = value if isinstance(value, list) else [value]
            if key not in found and values and all(_is_number(item) or item is None for item in values) \
                    and any(_is_number(item) for item in values):
                found.append(key)
    return found


def check_names(jobs: Sequence[Job], metrics: Sequence[str], keys: Sequence[str],
                plot: tuple[str, str] | None = None) -> None:
    """Raise UnknownName for a metric no job can have or a key (override, group or config setting) no job has,
    naming the option it came from: ``--metrics``, ``--group-by``, or ``--plot`` for ``plot`` = (metric, key)."""
    known = known_metrics(jobs)
    readable = [job for job in jobs if job.overrides or job.metrics]
    for metric in metrics:
        _check_metric(jobs, known, metric, "--metrics")
    for key in keys:
        _check_key(readable, key, "--group-by")
    if plot is not None:
        _check_metric(jobs, known, plot[0], "--plot")
        _check_key(readable, plot[1], "--plot")


def _check_metric(jobs: Sequence[Job], known: Sequence[str], metric: str, option: str) -> None:
    """Raise UnknownName for a metric not in ``known``, saying so where it is in metrics.json but has no number per
    run to aggregate (theta_hat and Wc: a list per run; summary: a dict)."""
    if metric in known:
        return
    if any(metric in job.metrics for job in jobs):
        raise UnknownName(f"{option}: metric {metric!r} is not a number per run in any job's metrics.json (expected "
                          f"a number or a list of numbers, one per run; known: {', '.join(known)})")
    raise UnknownName(f"{option}: unknown metric {metric!r} (known: {', '.join(known)})")


def _check_key(readable: Sequence[Job], key: str, option: str) -> None:
    """Raise UnknownName for a key none of the jobs ``readable`` has."""
    if readable and all(job.value(key) is None for job in readable):
        raise UnknownName(f"{option}: unknown key {key!r}: no job has it as an override, a config group or "
                          "a setting (e.g. basis, seed, critic.gamma_c)")


def default_group_by(jobs: Sequence[Job]) -> list[str]:
    """The swept keys but the seeds: what varies between jobs on purpose, aggregating over the rest."""
    return [key for key in swept_keys(jobs) if key not in SEED_KEYS]


def _order(text: str | None) -> tuple:
    """Sort key of a group value: numbers by value, before names in natural order; missing last."""
    if text is None:
        return (2, [])
    try:
        return (0, float(text))
    except ValueError:
        return (1, _natural(text))


def groups(jobs: Sequence[Job], keys: Sequence[str]) -> dict[tuple, list[Job]]:
    """(value of each key) -> its jobs, ordered by the values (numbers by value)."""
    found: dict[tuple, list[Job]] = {}
    for job in jobs:
        found.setdefault(tuple(job.value(key) for key in keys), []).append(job)
    return dict(sorted(found.items(), key=lambda item: [_order(value) for value in item[0]]))


def aggregate(jobs: Sequence[Job], keys: Sequence[str], metrics: Sequence[str]) -> tuple[list[str], list[dict]]:
    """(columns, rows): a row per value of ``keys`` with its job count, the count of its jobs that did not end ok,
    and per metric ``<metric>_<statistic>`` for each of :data:`STATISTICS` (:func:`describe`) over the runs that
    ended ok of its jobs."""
    columns = [*keys, "jobs", "not_ok", *(f"{metric}_{name}" for metric in metrics for name in STATISTICS)]
    rows = []
    for values, members in groups(jobs, keys).items():
        row: dict[str, Any] = dict(zip(keys, values))
        row.update(jobs=len(members), not_ok=sum(job.status != "ok" for job in members))
        for metric in metrics:
            stats = describe([value for job in members for value in job.run_values(metric)])
            row.update({f"{metric}_{name}": value for name, value in stats.items()})
        rows.append(row)
    return columns, rows


def aggregate_markdown(title: str, keys: Sequence[str], metrics: Sequence[str], rows: Sequence[dict]) -> str:
    """The aggregate table in Markdown: the group's jobs, those not ok and its runs (the most values of a metric),
    then per metric its mean, std, median and 95 % interval as [low, high] (the mean says ``(n=k)`` where that
    metric has fewer values than the group has runs)."""
    header = [*keys, "jobs", "not ok", "runs"]
    for metric in metrics:
        header += [f"{metric} mean", "std", "median", "95 % CI"]
    lines = [f"# {title}", "",
             f"grouped by {', '.join(keys) if keys else '(nothing: every job in one group)'}; over the runs that "
             "ended ok: mean, sample std, median and the 95 % t-interval of the mean", "",
             "| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for row in rows:
        runs = max((row[f"{metric}_n"] for metric in metrics), default=0)
        cells = [_cell(row.get(key), True) if row.get(key) is not None else "(none)" for key in keys]
        cells += [str(row["jobs"]), str(row["not_ok"]), str(runs)]
        for metric in metrics:
            n, low, high = row[f"{metric}_n"], row[f"{metric}_ci_low"], row[f"{metric}_ci_high"]
            mean = _cell(row[f"{metric}_mean"]) + (f" (n={n})" if n != runs else "")
            interval = f"[{low:.4g}, {high:.4g}]" if math.isfinite(low) else ""
            cells += [mean, _cell(row[f"{metric}_std"]), _cell(row[f"{metric}_median"]), interval]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_metric(jobs: Sequence[Job], metric: str, key: str, others: Sequence[str], path: Path) -> int:
    """The mean of ``metric`` against the value of ``key``, with the 95 % t-interval of the mean as error bars,
    one line per value of the ``others`` keys; a numeric key on a numeric axis (log when it spans two decades of
    positive values), names as categories. Returns the points drawn."""
    others = [other for other in others if other != key]
    by_value = groups(jobs, [key, *others])
    xs = list(dict.fromkeys(values[0] for values in by_value))
    try:
        position = {x: float(x) for x in xs}
        numeric = True
    except (TypeError, ValueError):
        position, numeric = {x: float(i) for i, x in enumerate(xs)}, False
    figure, axes = plt.subplots(figsize=(6.4, 4.2))
    series: dict[tuple, list] = {}
    for values, members in by_value.items():
        stats = describe([value for job in members for value in job.run_values(metric)])
        if stats["n"]:
            series.setdefault(values[1:], []).append((position[values[0]], stats))
    shift = 0.0 if numeric or len(series) < 2 else 0.08  # categories: the lines side by side, not on each other
    points = 0
    for i, (label, items) in enumerate(series.items()):
        x = np.array([item[0] for item in items]) + shift * (i - (len(series) - 1) / 2)
        mean = np.array([item[1]["mean"] for item in items])
        low = np.array([item[1]["ci_low"] for item in items])
        high = np.array([item[1]["ci_high"] for item in items])
        error = np.nan_to_num(np.vstack([mean - low, high - mean]))  # n = 1: no bar
        name = ", ".join(f"{other}={value}" for other, value in zip(others, label)) or None
        # categories have no order to draw a line along
        axes.errorbar(x, mean, yerr=error, marker="o", capsize=3, lw=1.2, ls="-" if numeric else "none", label=name)
        points += len(items)
    if numeric:
        positive = [value for value in position.values() if value > 0]
        if len(positive) == len(position) and positive and max(positive) / min(positive) >= 100:
            axes.set_xscale("log")
    else:
        axes.set_xticks(list(position.values()), [str(x) for x in xs])
        axes.set_xlim(-0.5, len(xs) - 0.5)
    runs = "seeds and runs" if any(key in SEED_KEYS for key in swept_keys(jobs)) else "runs"
    axes.set(xlabel=key, ylabel=metric, title=f"{metric}: mean and 95 % t-interval over {runs}")
    axes.grid(True, alpha=0.3)
    if any(label for label in series):
        axes.legend(fontsize="small")
    figure.tight_layout()
    write_whole(Path(path), functools.partial(figure.savefig, dpi=150))
    plt.close(figure)
    return points


def _plot_path(csv_path: Path, metric: str, key: str) -> Path:
    return csv_path.with_name(re.sub(r"[^A-Za-z0-9_.=-]", "_", f"{metric}_by_{key}") + ".png")


def summarize(folders: Path | Sequence[Path], group_by: Sequence[str] | None = None,
              metrics: Sequence[str] | None = None, csv_path: Path | None = None,
              plot: tuple[str, str] | None = None) -> dict[str, Any]:
    """Write the job table and its figure into the first folder, and the aggregate table (``csv_path``, by default
    aggregate.csv in the first folder; aggregate.md beside it) and the figure of ``plot`` = (metric, key) beside
    it (by default the first metric against the first grouping key, none without one); returns the jobs, the
    tables' Markdown, the paths written and the notes (a job left out of the figure, its trajectory unreadable).

    Raises
    ------
    NotASweep
        Where a folder holds no job.
    UnknownName
        Where a metric or a key (of ``group_by`` or ``plot``) is one no job has.
    """
    folders = [Path(folders)] if isinstance(folders, (str, Path)) else [Path(folder) for folder in folders]
    jobs = collect(folders)
    keys = list(default_group_by(jobs) if group_by is None else group_by)
    chosen = list(metrics or METRICS + (IBVS_METRICS if any(job.is_ibvs for job in jobs) else []))
    plot = plot or ((chosen[0], keys[0]) if keys else None)
    check_names(jobs, chosen, keys, plot)
    title = ", ".join(str(folder) for folder in folders)
    columns, rows = table(jobs)
    markdown = to_markdown(title, jobs, columns, rows)
    first = folders[0]
    paths = {name: first / file for name, file in FILES.items()}
    paths["csv"].write_text(to_csv(columns, rows))
    paths["markdown"].write_text(markdown)
    notes: list[str] = []
    plot_xbar_norms(jobs, paths["figure"], notes)
    aggregate_columns, aggregate_rows = aggregate(jobs, keys, chosen)
    aggregated = aggregate_markdown(f"Aggregate of {title}", keys, chosen, aggregate_rows)
    paths["aggregate"] = Path(csv_path) if csv_path is not None else first / AGGREGATE
    paths["aggregate"].parent.mkdir(parents=True, exist_ok=True)
    paths["aggregate"].write_text(to_csv(aggregate_columns, aggregate_rows))
    paths["aggregate_markdown"] = paths["aggregate"].with_suffix(".md")
    paths["aggregate_markdown"].write_text(aggregated)
    if plot is not None:
        paths["plot"] = _plot_path(paths["aggregate"], *plot)
        plot_metric(jobs, plot[0], plot[1], keys, paths["plot"])
    return {"jobs": jobs, "columns": columns, "rows": rows, "markdown": markdown, "aggregate_columns":
            aggregate_columns, "aggregate_rows": aggregate_rows, "aggregate_markdown": aggregated, "paths": paths,
            "notes": notes}


def _names(text: str) -> list[str]:
    return [name.strip() for name in text.split(",") if name.strip()]


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(prog="aac-summarize", description="Tables and figures of the jobs of sweeps (aac-run -m "
                           "...), run folders and folders of runs: one row per job, and their metrics aggregated over "
                           "seeds.")
    parser.add_argument("folders", type=Path, nargs="+", metavar="FOLDER",
                        help="a sweep's folder (runs/multirun/<date_time>), a run's, or a folder of runs (runs/)")
    parser.add_argument("--group-by", type=_names, metavar="KEYS", help="comma-separated override, config group "
                        "or config keys to group by (default: the swept keys but seed and batch.seed); the rest "
                        "are aggregated over")
    parser.add_argument("--metrics", type=_names, metavar="METRICS", help="comma-separated metrics of metrics.json "
                        f"(default: {','.join(METRICS)}, and error_ratio for IBVS)")
    parser.add_argument("--csv", type=Path, metavar="PATH", help=f"the aggregate CSV (default: {AGGREGATE} in the "
                        "first folder); aggregate.md and the figure go beside it")
    parser.add_argument("--plot", metavar="METRIC:KEY", help="the figure: the mean of METRIC against KEY with 95 %% "
                        "intervals (default: the first metric against the first grouping key)")
    args = parser.parse_args(argv)
    plot = None
    if args.plot is not None:
        metric, _, key = args.plot.partition(":")
        if not metric or not key:
            parser.error(f"--plot: expected METRIC:KEY, e.g. cost:critic.gamma_c, got {args.plot!r}")
        plot = (metric, key)
    try:
        result = summarize(args.folders, args.group_by, args.metrics, args.csv, plot)
    except (NotASweep, UnknownName) as error:
        print(f"aac-summarize: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # e.g. a sweep folder we may read but not write
        print(f"aac-summarize: {error.filename or args.folders[0]}: {error.strerror or error}", file=sys.stderr)
        return 1
    if args.group_by is None:
        print(result["markdown"])
    print(result["aggregate_markdown"])
    for note in result["notes"]:
        print(note)
    print("wrote " + ", ".join(str(path) for path in result["paths"].values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
