"""The Hydra app behind ``aac-run`` and ``python -m aac_torch``: compose -> build -> simulate -> write.

Exit codes of a single run: 0 ok, 2 a config error (one line on stderr naming the key), 3 diverged, 130 interrupted.
A config that does not compose (an unknown key, a value of the wrong type for its schema in config_schema.py, a missing
group option) is a config error too, and stops a sweep before its jobs run (Hydra's basic sweeper composes them all
first); HYDRA_FULL_ERROR=1 shows Hydra's own report and traceback instead.
In a sweep (-m) a failing job is reported, its metrics.json says why, and the sweep goes on; an interrupted one (Ctrl-C,
SIGTERM) stops the sweep, exit 130. The app returns the
objective of a sweeper (e.g. optuna): the ``objective`` node picks the metric and how the batch is reduced.
"""

from __future__ import annotations

from aac_torch import launch  # first: its start is the import phase's, where the launcher did not start earlier

import argparse
import contextlib
import json
import logging
import os
import signal
import sys
import time
import traceback
import zlib
from importlib.resources import files
from pathlib import Path
from typing import Any

import hydra
import yaml
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import CompactHydraException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

import aac_torch as aac
from aac_torch.composition import CONFIG_MODULE, composition_error, expose_launcher, hydra_reports_its_failures
from aac_torch.errors import OneLineParser, one_line
from aac_torch.experiment import build_settings
from aac_torch.interrupts import interrupt_on_signals, interrupts_kept, sweep_job
from aac_torch.outputs.records import write_metrics
from aac_torch.run_dir import FolderInUse
from aac_torch.runner import CHECKPOINT, OUTPUTS_FAILED
from aac_torch.sweep_children import blocked_in_children, wait_for_children
from aac_torch.sweep_folders import BASIC_SWEEPER, subdir_collision  # a sweeper that leaves nothing at exit
from aac_torch.timings import Timings, table
from aac_torch.torch_settings import set_threads

log = logging.getLogger("aac_torch")
EXIT_CODES = {"ok": 0, "error": 1, "config error": 2, "diverged": 3, "interrupted": 130}  # docs/cli.md's table
LOG_FILE = "cli.log"  # Hydra's job log (hydra.job.name is this module's), where an unexpected error's traceback goes
# per job this process started (a ValueError before the first is Hydra's, composing the overrides): whether it ran
# under Hydra's basic sweeper and a launcher that runs jobs here and leaves nothing at exit (nothing_left_at_exit)
_JOBS_STARTED: list[bool] = []
_LAUNCHERS_HERE = ("hydra._internal.core_plugins.basic_launcher.BasicLauncher",  # one job after another
                   "hydra_plugins.aac_batched_launcher.batched_launcher.BatchedLauncher")  # aac_torch.sweep_launch
TIMINGS_FLAG = "--timings"  # aac-run --timings: the phases' table on stderr at the end (taken out before Hydra)
_TIMINGS: dict[str, Any] = {"show": False, "first": None, "mains": 0}  # the flag; the timings the first job takes
_TOLD_FIGURES: list[bool] = []  # a sweep's jobs draw no figures: said once a process
_DRAWING: dict[str, Any] = {}  # a single run's figures' process, forked before Hydra composes (runner.drawing_process)


def _summary(metrics: dict, output_dir: Path) -> str:
    def fmt(values, digits=4):
        return ", ".join(f"{v:.{digits}g}" for v in values[:4]) + (", ..." if len(values) > 4 else "")

    parts = [f"status {metrics['status']}", f"t_final {metrics['t_final']:.4g} s",
             f"wall {metrics['wall_time_s']:.3g} s", f"nfe {metrics['nfe']}"]
    if "final_state_error" in metrics:
        parts += [f"final_state_error [{fmt(metrics['final_state_error'])}]",
                  f"theta_hat (run 0) [{fmt(metrics['theta_hat'][0], 6)}]",
                  f"cost [{fmt(metrics['cost'])}]"]
    summary = metrics.get("summary")
    if summary and summary["runs"] > 1:
        parts.append(f"success {summary['successes']}/{summary['runs']} "
                     f"({summary['success_metric']} < {summary['success_tolerance']:g})")
        errors = summary.get("final_state_error") or {}
        if errors.get("median") is not None:
            parts.append(f"final_state_error median {errors['median']:.4g}, p90 {errors['p90']:.4g}")
    health = metrics.get("health")
    if health:  # run 0's warnings, or how many runs of a batch have each code
        codes = [[warning.split(":", 1)[0] for warning in warnings] for warnings in health]
        if len(health) == 1 and codes[0]:
            parts.append(f"health: {len(codes[0])} warning{'s' * (len(codes[0]) > 1)} ({', '.join(codes[0])})")
        elif len(health) > 1 and any(codes):
            counts: dict[str, int] = {}
            for code in (code for run in codes for code in dict.fromkeys(run)):
                counts[code] = counts.get(code, 0) + 1
            parts.append(f"health: {sum(map(bool, codes))} of {len(codes)} runs warned ("
                         + ", ".join(f"{code} {count}" for code, count in counts.items()) + ")")
    parts += [f"note: {note.split(':', 1)[0]}" for note in metrics.get("health_notes") or []]
    if metrics.get("message"):
        parts.append(metrics["message"])
    return " | ".join(parts) + f"\noutputs: {output_dir}"


def _overrides(task_overrides) -> dict[str, Any]:
    """The run's command-line overrides as key -> value, typed as Hydra parses them (seed=1 is the int 1)."""
    parsed = OverridesParser.create().parse_overrides([str(item) for item in task_overrides])
    return {override.get_key_element(): override.value() for override in parsed}


def _record_failure(output_dir: Path, message: str, status: str = "error") -> None:
    """A job that raised (or was interrupted before its run): its metrics.json (kept, if it had written one) gets
    the status and the message, so that it tells what finished. Best effort: a folder that cannot be written (the
    cause, maybe) leaves the message on stderr alone."""
    path = output_dir / "metrics.json"
    try:
        metrics = json.loads(path.read_text())
    except (OSError, ValueError):
        metrics = {}
    metrics.update(status=status, message=message)
    with contextlib.suppress(OSError):
        output_dir.mkdir(parents=True, exist_ok=True)
        write_metrics(path, metrics)


def _cause(output_dir: Path, error: BaseException) -> str:
    """The error in one line; for one raised as the run wrote its outputs, the run's own account from its
    metrics.json, which says what the integration reached (the CLI's record would replace it)."""
    try:
        message = json.loads((output_dir / "metrics.json").read_text()).get("message")
    except (OSError, ValueError, AttributeError):
        message = None
    return message if isinstance(message, str) and message.startswith(OUTPUTS_FAILED) else one_line(error)


def _log_traceback(output_dir: Path) -> Path:
    """The exception being handled, with its traceback, into the job's log file only (Hydra's ``cli.log`` in the
    run folder; the console gets one line); where Hydra's job logging is off, into ``cli.log`` by hand."""
    record = log.makeRecord(log.name, logging.ERROR, __file__, 0, "unexpected error", None, sys.exc_info())
    files = [handler for handler in logging.getLogger().handlers if isinstance(handler, logging.FileHandler)]
    for handler in files:
        handler.handle(record)
    if files:
        return Path(files[0].baseFilename)
    return _traceback_into(output_dir, sys.exc_info()[1]) or output_dir / LOG_FILE


def _failed(cfg: DictConfig, output_dir: Path, in_sweep: bool, message: str, code: int, recorded: bool = True) -> float:
    """The one place a job's failure goes: metrics.json says why (where ``recorded``: not in a folder another run
    writes); a single run prints one line and exits with ``code``; a sweep's job logs it and returns the objective's
    penalty, and the sweep goes on."""
    if recorded:
        _record_failure(output_dir, message)
    if not in_sweep:
        print(f"aac-run: {message}", file=sys.stderr)
        sys.exit(code)
    log.error("job failed: %s", message)
    return _penalty(cfg)


class _Record:
    """Hydra's record of a job (``.hydra/``'s files, compressed) as Hydra wrote it when the job started, to put back
    where a later writer overwrote it: a run refused the folder (:class:`~aac_torch.run_dir.FolderInUse`), or a
    later job of the sweep whose subdir resolved alike (:func:`_claim_job_folder`). Hydra writes a job's record
    before the job can tell."""

    def __init__(self, folder: Path | None):
        self.folder = folder
        self.files = {} if folder is None or not folder.is_dir() else {
            path.name: zlib.compress(path.read_bytes()) for path in folder.iterdir() if path.is_file()}

    def put_back(self) -> None:
        for name, data in self.files.items():
            path, text = self.folder / name, zlib.decompress(data)
            with contextlib.suppress(OSError):  # a folder removed meanwhile: nothing to put back into
                if path.read_bytes() != text:
                    path.write_bytes(text)


def _penalty(cfg: DictConfig) -> float:
    try:
        return build_settings(aac.Objective, cfg, "objective").penalty
    except aac.ConfigError:  # the objective node is what failed: the default penalty (a sweeper cannot be told NaN)
        return aac.Objective().penalty


def _handed_over(hydra_config: Any) -> tuple[Any, Any] | None:
    """The job's experiment and its run of a batch, where ``hydra/launcher=batched`` integrated it with others
    (aac_torch/sweep_launch.py, imported only by that launcher); None otherwise."""
    launcher = sys.modules.get("aac_torch.sweep_launch")
    return None if launcher is None else launcher.take(hydra_config.job.get("num"))


@hydra.main(version_base=None, config_path=f"pkg://{CONFIG_MODULE}", config_name="config")
def _app(cfg: DictConfig) -> float:
    """Run one experiment. Returns the objective (by default the median cost J over the batch) for a sweeper; a job
    that fails or diverges returns ``objective.penalty`` and, in a sweep, lets the others go on."""
    hydra_config = HydraConfig.get()
    _JOBS_STARTED.append(hydra_config.launcher.get("_target_") in _LAUNCHERS_HERE
                         and hydra_config.sweeper.get("_target_") == BASIC_SWEEPER)
    output_dir = Path(hydra_config.runtime.output_dir)
    in_sweep = hydra_config.mode == RunMode.MULTIRUN
    interrupt_on_signals()  # a job of a launcher's own process, too
    record = _Record(output_dir / hydra_config.output_subdir if hydra_config.output_subdir else None)
    if in_sweep:
        _claim_job_folder(hydra_config, output_dir, record)
    timings = _job_timings(single=not in_sweep)
    try:
        with interrupts_kept():  # an interrupt that a library made an error of its own is one still
            with timings.phase("build"):
                objective = build_settings(aac.Objective, cfg, "objective")  # a bad node fails before the run
                experiment, simulated = _handed_over(hydra_config) or (aac.build(cfg), None)
                if in_sweep:  # output.figures: auto draws none for a sweep's jobs (aac-figures draws them later)
                    experiment.output = _sweep_output(experiment.output, output_dir)
                set_threads(cfg.threads, experiment.state_numbers)  # a process setting: the CLI's, not the library's
            try:
                result = aac.run(experiment, output_dir, hparams=_overrides(hydra_config.overrides.task),
                                 timings=timings, simulated=simulated,
                                 drawing=None if in_sweep else _DRAWING.pop("process", None))
            finally:  # a run that had the folder: Hydra's record of it is its own (not a refused run's, below)
                record.put_back()
            try:
                value = objective.value(result.metrics)
            except aac.ConfigError as error:
                raise error.within("objective") from None
    except KeyboardInterrupt:  # before the integration started or while the outputs were written: recorded, then out
        if not (output_dir / "metrics.json").exists():
            how = "goes on" if (output_dir / CHECKPOINT).is_file() else "starts it over"  # (runner.resumable)
            _record_failure(output_dir, f"interrupted before metrics.json was written; aac-run resume={output_dir} "
                                        f"{how}", status="interrupted")
        raise
    except FolderInUse as error:  # another run writes the folder: nothing of this one goes there
        key = "hydra.sweep.subdir" if in_sweep else "hydra.run.dir"
        return _failed(cfg, output_dir, in_sweep, f"config error: {aac.ConfigError(key, error.expected, error.got)}",
                       EXIT_CODES["config error"], recorded=False)
    except aac.ConfigError as error:
        return _failed(cfg, output_dir, in_sweep, f"config error: {error}", EXIT_CODES["config error"])
    except OmegaConfBaseException as error:  # a value read as the job is built, e.g. ${bogus}, that does not resolve
        unresolved = aac.ConfigError(_unresolved_key(cfg, error), "a value that resolves", one_line(error))
        return _failed(cfg, output_dir, in_sweep, f"config error: {unresolved}", EXIT_CODES["config error"])
    except Exception as error:  # noqa: BLE001 - a bug: one line here, the traceback in the job's log
        where = _log_traceback(output_dir)
        return _failed(cfg, output_dir, in_sweep, f"error: {_cause(output_dir, error)} (traceback in {where})",
                       EXIT_CODES["error"])
    if in_sweep:
        log.info(_summary(result.metrics, output_dir))
        _show_timings(result.metrics)
        if result.metrics["status"] == "interrupted":  # Ctrl-C or SIGTERM stops the sweep, not only this job
            log.error("interrupted: the sweep stops at job %s; the jobs after it are not run",
                      hydra_config.job.get("num", "?"))
            raise KeyboardInterrupt
    else:
        _finish(result.metrics, output_dir)
    return value


_JOB_FOLDERS: dict[Path, tuple[Any, _Record]] = {}  # a sweep's job folders: the job's number and record


def _claim_job_folder(hydra_config: Any, output_dir: Path, record: _Record) -> None:
    """A sweep's job needs a folder of its own. Where ``hydra.sweep.subdir`` resolves alike for two jobs of this
    process (an interpolation of a value the sweep does not change, such as ``${seed}``), the later one stops the
    sweep with a config error before it runs: the earlier job's outputs stay, and its record (``.hydra/``), which
    Hydra has overwritten with the later job's before the job starts, is put back. (A constant subdir is refused
    before the sweep starts: :func:`_check_job_folders`.)"""
    folder = output_dir.resolve()
    number = hydra_config.job.get("num")
    earlier = _JOB_FOLDERS.get(folder)
    if earlier is not None:
        first, kept = earlier
        kept.put_back()
        _exit_config_error(f"hydra.sweep.subdir: expected a folder name that differs per job, such as "
                           f"${{hydra.job.num}}, got {folder.name!r} for jobs {first} and {number}: the sweep stops "
                           f"at job {number}, job {first}'s outputs kept")
    _JOB_FOLDERS[folder] = (number, record)


def nothing_left_at_exit() -> bool:
    """Whether the sweep of this process has nothing left to finish at the interpreter's exit, so that ``aac-run -m``
    may skip that exit as a single run does: every job it started ran here under Hydra's basic sweeper and its basic
    launcher or ours, and every batched launch ran its jobs here (:func:`aac_torch.sweep_launch.launched_here`: no
    submitit executor). An optuna sweeper's storage, or joblib's and submitit's workers, may have something left."""
    batched = sys.modules.get("aac_torch.sweep_launch")  # imported by the batched launcher only
    launches = batched.launched_here() if batched is not None else []
    return bool(_JOBS_STARTED or launches) and all(_JOBS_STARTED) and all(launches)


def _sweep_output(settings: aac.OutputSettings, output_dir: Path) -> aac.OutputSettings:
    """A sweep job's output settings: ``figures: auto`` false. The first job of a process that leaves its figures
    out says so, once, and how to draw them."""
    resolved = settings.in_sweep()
    if resolved.figures is not settings.figures and not _TOLD_FIGURES:
        _TOLD_FIGURES.append(True)
        log.info("figures: none drawn for the jobs of a sweep (output.figures=auto); aac-figures %s draws them, "
                 "output.figures=true draws them as the jobs run", output_dir.parent)
    return resolved


def _unresolved_key(cfg: DictConfig, error: OmegaConfBaseException) -> str:
    """The key of an OmegaConf error raised while the job was built; where it names none (an interpolation read
    through Hydra's instantiate), the first key of the config that does not resolve."""
    if error.full_key:
        return error.full_key
    try:
        OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as found:
        return found.full_key or "config"
    return "config"


def _job_timings(single: bool) -> Timings:
    """The timings a job goes on with: a single run's, with the import and compose phases main timed (from the
    launcher's start); a sweep's job's, started now (its import and compose are the sweep's, not its own)."""
    started, _TIMINGS["first"] = _TIMINGS["first"], None  # main's, for its first job only
    if not single or started is None:
        return Timings()
    timings, entered = started
    timings.add("compose", time.perf_counter() - entered)
    return timings


def _start_timings() -> None:
    """At main's start: the import phase, from the launcher's start (or this module's import, without the
    launcher); a second main in the same process (a test's) has imported nothing and starts now."""
    now = time.perf_counter()
    started = now if _TIMINGS["mains"] else launch.STARTED
    _TIMINGS["mains"] += 1
    timings = Timings(started)
    if started < now:
        timings.add("import", now - started)
    _TIMINGS["first"] = (timings, now)


def _show_timings(metrics: dict) -> None:
    if _TIMINGS["show"] and metrics.get("timings"):
        print(table(metrics["timings"]), file=sys.stderr, flush=True)


def _config_dirs(arguments: list[str]) -> list[Path]:
    """The folders given with --config-dir / -cd (as ``-cd X``, ``--config-dir=X`` or ``-cd=X``)."""
    found = []
    for index, argument in enumerate(arguments):
        flag, equals, value = argument.partition("=")
        if flag in ("--config-dir", "-cd"):
            if equals:
                found.append(Path(value))
            elif index + 1 < len(arguments):
                found.append(Path(arguments[index + 1]))
    return found


def _groups(folders: list[Any]) -> dict[str, list[str]]:
    """group -> options of the config folders (packaged ones first), from their yaml files."""
    groups: dict[str, set[str]] = {}

    def walk(folder: Any, prefix: str) -> None:  # a group's folder may hold groups of its own (learning/points)
        for group in folder.iterdir():
            if group.is_dir() and not group.name.startswith(("_", ".")):
                options = {item.name[:-5] for item in group.iterdir() if item.name.endswith(".yaml")}
                if options:
                    groups.setdefault(prefix + group.name, set()).update(options)
                walk(group, f"{prefix}{group.name}/")

    for folder in folders:
        if folder.is_dir():
            walk(folder, "")
    return {group: sorted(options) for group, options in sorted(groups.items())}


def help_text(arguments: list[str]) -> str:
    """``aac-run --help``: the config groups a user picks from (the packaged ones and those of --config-dir)."""
    groups = _groups([files(CONFIG_MODULE), *_config_dirs(arguments)])
    width = max(map(len, groups))
    lines = ["aac-run: continuous-time adaptive actor-critic experiments (aac_torch).", "",
             "Usage: aac-run [group=option ...] [key=value ...]       one run, in runs/<date>/<time>/",
             "       aac-run -m key=a,b,c [group=x,y ...]            a sweep, in runs/multirun/<date_time>/",
             "       aac-run resume=RUN_FOLDER                       an interrupted run goes on from its checkpoint",
             "",
             "Config groups (group=option):"]
    lines += [f"  {group:<{width}}  {', '.join(options)}" for group, options in groups.items()]
    lines += ["", "Launchers and sweepers: hydra/launcher=batched | joblib | submitit_local | submitit_slurm, "
              "hydra/sweeper=optuna (with aac_torch[sweeps])",
              "Every key and its default: docs/configuration.md. The composed config: aac-run --cfg job [overrides]",
              "Your own options: aac-run --config-dir DIR (DIR/<group>/<name>.yaml). Hydra's flags: aac-run "
              "--hydra-help",
              "Exit codes: 0 ok, 2 config error, 3 diverged, 130 interrupted."]
    return "\n".join(lines)


def _finish(metrics: dict, output_dir: Path) -> None:
    """Print a single run's summary line (and, with --timings, its phases' table on stderr) and exit with its
    status's code where it did not end well."""
    try:
        print(_summary(metrics, output_dir), flush=True)
    except BrokenPipeError:  # `aac-run | head`: the reader left; the outputs are written already
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # as the Python docs advise
    _show_timings(metrics)
    if metrics["status"] != "ok":
        sys.exit(EXIT_CODES[metrics["status"]])


def _resume(arguments: list[str]) -> None:
    """``aac-run resume=<run folder>``: go on with an interrupted run, as it was configured, in its folder."""
    folders = [argument.partition("=")[2] for argument in arguments if argument.startswith("resume=")]
    others = [argument for argument in arguments if not argument.startswith("resume=")]
    if len(folders) != 1 or others or not folders[0]:
        _exit_config_error("resume: one run folder, and no other argument (a run goes on as it was configured); "
                           f"got {' '.join(arguments)}")
    folder = Path(folders[0])
    timings, _ = _TIMINGS["first"] or (Timings(), None)
    _TIMINGS["first"] = None
    try:
        with interrupts_kept(), timings.phase("build"):  # an interrupt that a library made an error is one still
            experiment, checkpoint, hparams = aac.resumable(folder)
    except aac.ConfigError as error:  # the run's config no longer builds
        _exit_config_error(f"resume: {folder / '.hydra' / 'config.yaml'}: {error}")
    except (OSError, ValueError) as error:  # no run folder, no checkpoint, a file that is not one
        _exit_config_error(f"resume: {error}")
    except (yaml.YAMLError, OmegaConfBaseException) as error:  # a damaged .hydra/config.yaml or overrides.yaml
        _exit_config_error(f"resume: {folder / '.hydra'}: {one_line(error)}")
    set_threads(experiment.config.threads, experiment.state_numbers)
    try:
        with interrupts_kept():
            result = aac.run(experiment, folder, hparams=hparams, resume=checkpoint, timings=timings)
    except FolderInUse as error:  # the run goes on still, in another process: nothing of this one goes there
        _exit_config_error(str(aac.ConfigError("resume", error.expected, error.got)))
    except aac.ConfigError as error:  # a checkpoint that is not of this experiment (its sizes, its time)
        _failed(experiment.config, folder, False, f"config error: {error}", EXIT_CODES["config error"])
    except Exception as error:  # noqa: BLE001 - as in a run: one line, the traceback in the folder's cli.log
        _failed(experiment.config, folder, False,
                f"error: {_cause(folder, error)} (traceback in {_log_traceback(folder)})", EXIT_CODES["error"])
    _finish(result.metrics, folder)


def main() -> None:
    """``aac-run``: the Hydra app, with a config that does not compose reported like any config error; or, with
    ``resume=<run folder>``, an interrupted run taken up again."""
    _start_timings()
    expose_launcher()
    arguments = sys.argv[1:]
    _TIMINGS["show"] = TIMINGS_FLAG in arguments
    if _TIMINGS["show"]:  # ours, not Hydra's
        arguments = [argument for argument in arguments if argument != TIMINGS_FLAG]
        sys.argv = [sys.argv[0], *arguments]
    if "--help" in arguments or "-h" in arguments:
        print(help_text(arguments))
        return
    if any(argument.startswith("resume=") for argument in arguments):
        _resume(arguments)
        return
    if os.environ.get("HYDRA_FULL_ERROR") == "1":  # the debug switch: Hydra's own report and traceback
        _job_app()
        return
    # -m anywhere: Hydra's argparse takes overrides after it only (`aac-run t_final=1 -m seed=0,1` was a usage error)
    flags = [argument for argument in arguments if argument in ("-m", "--multirun")]
    if flags:
        _check_job_folders(arguments)
    else:
        _check_shown_package(arguments)
    sys.argv = [sys.argv[0], *flags, *(argument for argument in arguments if argument not in flags)]
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra then raises, instead of printing its report and exiting with 1
    drawing = None
    # a single run: its figures' process imports matplotlib while Hydra composes and the run goes (not where the
    # command line turns the figures off; a config file that does is found later, and the process then ended)
    if not flags and not {"output.figures=false", "output.figures=False"} & set(arguments):
        from aac_torch.runner import drawing_process  # noqa: PLC0415 - with the app's modules, imported already

        drawing = _DRAWING["process"] = drawing_process()
    try:
        # the figures' process ended, used or not; an interrupt that Hydra or OmegaConf made an error is one still
        with interrupts_kept(), hydra_reports_its_failures(), _composed_once(arguments), _one_line_usage(), \
                drawing or contextlib.nullcontext(), _children_start_blocked(arguments):
            _job_app()
    except CompactHydraException as error:
        _exit_config_error(composition_error(error))
    except yaml.YAMLError as error:  # a malformed yaml file of --config-dir
        _exit_config_error(f"a yaml file: {' '.join(str(error).split())}")
    except ValueError as error:  # e.g. experiment=null, where ~experiment removes a group
        cause = error.__cause__ or error.__context__
        if isinstance(cause, OSError):  # logging's "Unable to configure handler 'file'": a folder it cannot write
            _folder_not_written(cause, arguments)
        if _JOBS_STARTED:
            raise
        _exit_config_error(f"overrides: {str(error).splitlines()[0]}")
    except OSError as error:
        _folder_not_written(error, arguments)
    finally:
        del os.environ["HYDRA_FULL_ERROR"]


def _folder_not_written(error: OSError, arguments: list[str]) -> None:
    """Hydra could not make or write the run (or sweep) folder (its cli.log, too: an existing folder that is
    read-only), or a later job's of a sweep (a job's own errors are its metrics.json's): that job's name, e.g. one
    of its override values, too long for a file. A config error on the folder's key; any other error goes up."""
    multirun = bool({"-m", "--multirun"} & set(arguments))
    if _JOBS_STARTED and not (multirun and error.filename is not None):
        raise error
    key = "hydra.sweep.subdir" if _JOBS_STARTED else "hydra.sweep.dir" if multirun else "hydra.run.dir"
    _exit_config_error(f"{key}: expected a folder that can be made and written, got {error.filename!r} "
                       f"({error.strerror or one_line(error)})")


def _job(cfg: DictConfig) -> float:
    """The task function of every run and job: :func:`_app`'s, within :func:`~aac_torch.interrupts.sweep_job`, so
    that a joblib worker whose job was interrupted stops once the job's outputs are written, instead of being killed
    by loky while it writes them or taking the next job."""
    with sweep_job():
        return _app.__wrapped__(cfg)


_job_app = hydra.main(version_base=None, config_path=f"pkg://{CONFIG_MODULE}", config_name="config")(_job)
# the launchers that run a sweep's jobs in children of this process, and the signals that those start with blocked
# (sweep_children.blocked_in_children); submitit's controllers keep SIGTERM, which they forward to their jobs
_CHILD_LAUNCHERS = {"joblib": (signal.SIGINT, signal.SIGTERM), "submitit_local": (signal.SIGINT,)}
# joblib's (loky's) and submitit's errors for a job whose process ended without its result, by name (neither package
# is imported here): killed from outside, by the kernel's OOM killer or a time limit, say
_DIED = ("TerminatedWorkerError", "BrokenProcessPool", "UncompletedJobError")


def _children_start_blocked(arguments: list[str]) -> contextlib.AbstractContextManager:
    """A sweep with ``hydra/launcher=joblib`` or ``submitit_local`` on its command line starts its workers with
    Ctrl-C (and SIGTERM) blocked until they can answer it (:func:`~aac_torch.sweep_children.blocked_in_children`). A
    launcher that a config file picks is not seen here: its workers start as before."""
    if not {"-m", "--multirun"} & set(arguments):
        return contextlib.nullcontext()
    chosen = [value for key, _, value in (argument.partition("=") for argument in arguments)
              if key.lstrip("+") == "hydra/launcher" and value in _CHILD_LAUNCHERS]
    if not chosen:
        return contextlib.nullcontext()
    if chosen[-1] == "joblib":
        _quiet_resource_trackers()
        _start_resource_tracker()
    return blocked_in_children(_CHILD_LAUNCHERS[chosen[-1]])


def _start_resource_tracker() -> None:
    """multiprocessing's resource tracker, started before the signals are blocked for joblib's workers: loky starts
    it as it spawns the first worker, and its start unblocks SIGINT and SIGTERM in the thread that starts it (Python
    3.11's ``resource_tracker.ensure_running`` unblocks them where it meant to restore the mask), so that the workers
    started with neither blocked (measured: an idle worker killed by a Ctrl-C, and loky then the others)."""
    from multiprocessing import resource_tracker  # noqa: PLC0415 - a sweep with joblib's workers only

    resource_tracker.ensure_running()


def _quiet_resource_trackers() -> None:
    """The resource trackers that joblib starts (processes of their own, with this one's -W options) warn of nothing
    at the sweep's end: where a worker was killed, loky kills the others, whose semaphores (tqdm's lock, one each)
    the trackers then unlink, as they should, with two lines of "leaked semaphore objects" warnings on stderr after
    aac-run's one line. (An interrupted sweep's workers unlink their own: sweep_children.release_semaphores.)"""
    quiet = "ignore:resource_tracker:UserWarning"
    if quiet not in sys.warnoptions:
        sys.warnoptions.append(quiet)


def report_unexpected(error: Exception) -> int:
    """An error that came out of Hydra's run and that no job reported itself (a job's own are its metrics.json's):
    a launcher's or a sweeper's. One line on stderr, its traceback into the sweep's (or the run's) folder's cli.log;
    returns the exit status, 1. Where a job's process died (a joblib worker, a submitit job: killed from outside, by
    the OOM killer or a time limit, say), the line says so and names the jobs left without a metrics.json, once
    submitit's other jobs have ended (loky kills joblib's other workers itself)."""
    died = any(kind.__name__ in _DIED for kind in type(error).__mro__)
    if died:
        wait_for_children()
    folder = _hydra_folder(error)
    log_file = _traceback_into(folder, error)
    where = f"traceback in {log_file}" if log_file else "HYDRA_FULL_ERROR=1 shows its traceback"
    if not died:
        print(f"aac-run: error: {one_line(error)} ({where})", file=sys.stderr)
        return EXIT_CODES["error"]
    missing = [] if folder is None else sorted(
        str(record.parent.relative_to(folder)) for record in folder.rglob(".hydra")
        if record.parent != folder and not (record.parent / "metrics.json").exists())
    them = "them" if len(missing) > 1 else "it"
    jobs = (f" No metrics.json in {', '.join(map(repr, missing))}: aac-summarize lists {them} as missing; run {them} "
            f"again, or aac-run resume=<its folder> where it kept a checkpoint.pt" if missing else "")
    print(f"aac-run: a job's process died before it ended ({type(error).__name__}; killed from outside: out of "
          f"memory, a time limit?); the sweep stops.{jobs} ({where})", file=sys.stderr)
    return EXIT_CODES["error"]


def _hydra_folder(error: BaseException) -> Path | None:
    """The sweep's folder, ``hydra.sweep.dir`` of the config that Hydra's multirun call in ``error``'s traceback
    composed (a sweep's own process has no Hydra config set), or the single run's; None before there is one."""
    try:
        for frame, _ in traceback.walk_tb(error.__traceback__):
            if frame.f_code.co_name == "multirun" and frame.f_globals.get("__name__") == "hydra._internal.hydra":
                return Path(str(frame.f_locals["cfg"].hydra.sweep.dir))  # resolved once: the folder claimed
        return Path(HydraConfig.get().runtime.output_dir) if HydraConfig.initialized() else None
    except Exception:  # noqa: BLE001 - a folder that does not resolve: none to write to
        return None


def _traceback_into(folder: Path | None, error: BaseException) -> Path | None:
    """``error``'s traceback appended to ``folder``'s cli.log; None where there is no such folder or it refuses."""
    if folder is None or not folder.is_dir():
        return None
    path = folder / LOG_FILE
    try:
        with open(path, "a") as handle:
            handle.write("".join(traceback.format_exception(type(error), error, error.__traceback__)))
    except OSError:
        return None
    return path


CONFIG_FLAGS = ("--config-dir", "-cd", "--config-path", "-cp", "--config-name", "-cn")


def single_composition(arguments: list[str]) -> bool:
    """Whether a run's (or a sweep's) config may be composed once instead of twice. Hydra composes it first only to
    read ``hydra.mode`` (a config may ask for a sweep), then again for the run or the sweep (about 0.2 s each). No
    packaged config sets ``hydra.mode`` (tests/test_overhead.py checks), so the first is skipped where the command
    line does not set ``hydra.mode`` or bring configs of its own (--config-dir and the like), which might. With or
    without -m, Hydra then goes on as it does for a config that sets no mode."""
    return not any("hydra.mode" in argument or argument.split("=", 1)[0] in CONFIG_FLAGS for argument in arguments)


@contextlib.contextmanager
def _one_line_usage():
    """Within the block, a flag that Hydra's own parser refuses (``--bogus``, ``--cfg bogus``) is one line and exit
    2, as the other tools' are (:class:`~aac_torch.errors.OneLineParser`): Hydra's argparse printed its usage first,
    eight lines."""
    original = argparse.ArgumentParser.error
    argparse.ArgumentParser.error = OneLineParser.error
    try:
        yield
    finally:
        argparse.ArgumentParser.error = original


@contextlib.contextmanager
def _composed_once(arguments: list[str]):
    """Within the block, Hydra's mode lookup answers "not set" without composing the config, where
    :func:`single_composition` allows it: Hydra then runs the job as it does for a config that sets no mode."""
    from hydra._internal.hydra import Hydra  # noqa: PLC0415 - Hydra's own: imported by hydra.main already

    if not single_composition(arguments) or not callable(getattr(Hydra, "get_mode", None)):
        yield
        return
    original = Hydra.get_mode
    Hydra.get_mode = lambda self, config_name, overrides: None
    try:
        yield
    finally:
        Hydra.get_mode = original


def _check_job_folders(arguments: list[str]) -> None:
    """A sweep's ``hydra.sweep.subdir`` must differ per job, or jobs overwrite one another's files (Hydra writes a
    job's .hydra/ before the job runs, so the job cannot tell): a constant name given on the command line, and a
    subdir that does not depend on every key the sweep varies (:mod:`aac_torch.sweep_folders`), stop the sweep
    before its first job, whichever launcher it has."""
    for argument in arguments:
        key, _, value = argument.partition("=")
        if key.lstrip("+~") == "hydra.sweep.subdir" and "${" not in value:
            _exit_config_error(f"hydra.sweep.subdir: expected a folder name that differs per job, such as "
                               f"${{hydra.job.num}}, got {value!r}: every job would write that one folder")
    # every packaged subdir is of hydra.job.num (tests/test_overhead.py checks): the sweep's config is composed here
    # (about 0.13 s) only where the command line may set another
    if not any("hydra.sweep.subdir" in argument or argument.split("=", 1)[0] in CONFIG_FLAGS
               for argument in arguments):
        return
    config = _sweep_config(arguments)
    collision = None if config is None else subdir_collision(config, _overrides_given(arguments))
    if collision is not None:
        _exit_config_error(f"hydra.sweep.subdir: {collision}")


def _overrides_given(arguments: list[str]) -> list[str]:
    """The command line's overrides, without its flags (-m, --config-dir DIR and the like)."""
    overrides, words = [], iter(arguments)
    for word in words:
        if word in CONFIG_FLAGS:
            next(words, None)
        elif not word.startswith("-"):
            overrides.append(word)
    return overrides


def _sweep_config(arguments: list[str]) -> dict[str, Any] | None:
    """The config of a sweep's first job, with Hydra's node and its interpolations unresolved; None where it does
    not compose here (Hydra then reports why) or comes from a primary config of the user's (--config-name)."""
    if any(argument.partition("=")[0] in set(CONFIG_FLAGS) - {"--config-dir", "-cd"} for argument in arguments):
        return None
    try:
        first = [override.get_key_element() + "=" + next(iter(override.sweep_string_iterator()))
                 if override.is_sweep_override() else override.input_line
                 for override in OverridesParser.create().parse_overrides(_overrides_given(arguments))]
        return OmegaConf.to_container(aac.compose(*first, config_dirs=_config_dirs(arguments),
                                                  return_hydra_config=True), resolve=False)
    except Exception:  # noqa: BLE001 - an override or a config that Hydra, running the sweep, reports itself
        return None


def _check_shown_package(arguments: list[str]) -> None:
    """``aac-run --cfg job|hydra|all --package P``: P must be a node of the config shown (Hydra printed its own line
    for one that is not, without our prefix, and exited 1): of the composed config, of Hydra's node ``hydra``, or of
    both. Configs of the user's own folders and a config that does not compose are left to Hydra, which reports
    them."""
    names = {"--cfg": "cfg", "-c": "cfg", "--package": "package", "-p": "package", **dict.fromkeys(CONFIG_FLAGS, "own")}
    given, overrides, words = {}, [], iter(arguments)
    for word in words:
        flag, equals, value = word.partition("=")
        if flag in names:
            given[names[flag]] = value if equals else next(words, None)
        elif not word.startswith("-"):
            overrides.append(word)
    package, shown = given.get("package"), given.get("cfg")
    if shown not in ("job", "hydra", "all") or package in (None, "_global_") or "own" in given:
        return
    try:
        cfg = aac.compose(*overrides, return_hydra_config=shown != "job")
    except aac.ConfigError:
        return
    if shown == "hydra":
        cfg = OmegaConf.masked_copy(cfg, ["hydra"])
    *path, last = package.split(".")
    node = cfg
    for key in path:  # by the keys alone: a value is never resolved (Hydra's run folder is claimed when it is)
        try:
            node = node[key] if isinstance(node, DictConfig) and key in node.keys() else None
        except OmegaConfBaseException:  # a node of its own that is missing (???) or does not resolve
            node = None
    if not (isinstance(node, DictConfig) and last in node.keys()):
        config = "Hydra's config" if shown == "hydra" else "the composed config"
        _exit_config_error(f"--package: expected a node of {config}, such as {', '.join(sorted(cfg))}; "
                           f"got {package!r}")


def _exit_config_error(message: str) -> None:
    print(f"aac-run: config error: {message}", file=sys.stderr)
    sys.exit(EXIT_CODES["config error"])


if __name__ == "__main__":
    main()
