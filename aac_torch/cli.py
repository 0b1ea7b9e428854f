"""The Hydra app behind ``aac-run`` and ``python -m aac_torch``: compose -> build -> simulate -> write.

Exit codes of a single run: 0 ok, 2 a config error (one line on stderr naming the key), 3 diverged, 130 interrupted.
A config that does not compose (an unknown key, a value of the wrong type for its schema in config_schema.py, a missing
group option) is a config error too, and stops a sweep before its jobs run (Hydra's basic sweeper composes them all
first); HYDRA_FULL_ERROR=1 shows Hydra's own report and traceback instead.
In a sweep (-m) a failing job is reported, its metrics.json says why, and the sweep goes on. The app returns the
objective of a sweeper (e.g. optuna): the ``objective`` node picks the metric and how the batch is reduced.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import signal
import statistics
import sys
import threading
import traceback
from pathlib import Path
from typing import Any

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import CompactHydraException, MissingConfigException, OverrideParseException
from hydra.types import RunMode
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException
from tqdm import tqdm

from aac_torch.config_schema import register as register_schemas
from aac_torch.errors import ConfigError
from aac_torch.experiment import run
from aac_torch.run_dir import register as register_run_dir_resolver
from aac_torch.outputs.records import write_metrics

log = logging.getLogger("aac_torch")
CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")
register_run_dir_resolver()
register_schemas()  # the yaml files name them in their defaults lists: importing CONFIG_DIR to compose gets them
EXIT_CODES = {"ok": 0, "diverged": 3, "interrupted": 130}
REDUCTIONS = {"median": statistics.median, "mean": statistics.fmean, "min": min, "max": max}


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
    if metrics.get("message"):
        parts.append(metrics["message"])
    return " | ".join(parts) + f"\noutputs: {output_dir}"


def _interrupt_on_sigterm() -> None:
    """SIGTERM (a scheduler's kill, a timeout) ends a run like Ctrl-C: cleanly, with its partial outputs."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():  # a launcher may run jobs in threads
        signal.signal(signal.SIGTERM, handler)


def _progress_enabled(setting) -> bool:
    if isinstance(setting, str) and setting == "auto":
        return sys.stderr.isatty()
    return bool(setting)


def _overrides(task_overrides) -> dict[str, Any]:
    """The run's command-line overrides as key -> value, typed as Hydra parses them (seed=1 is the int 1)."""
    parsed = OverridesParser.create().parse_overrides([str(item) for item in task_overrides])
    return {override.get_key_element(): override.value() for override in parsed}


def _objective_settings(cfg: DictConfig) -> tuple[str, Any, float]:
    """(metric, reduction, penalty) of the ``objective`` node."""
    node = cfg.get("objective") or {}
    metric, reduce, penalty = node.get("metric", "cost"), node.get("reduce", "median"), node.get("penalty", 1.0e6)
    if not isinstance(metric, str):
        raise ConfigError("objective.metric", "the name of a numeric key of metrics.json, e.g. cost", metric)
    if reduce not in REDUCTIONS:
        raise ConfigError("objective.reduce", f"one of {list(REDUCTIONS)}", reduce)
    if not isinstance(penalty, (int, float)) or isinstance(penalty, bool) or not math.isfinite(penalty):
        raise ConfigError("objective.penalty", "a finite number (optuna's sweeper rejects NaN)", penalty)
    return metric, REDUCTIONS[reduce], float(penalty)


def _penalty(cfg: DictConfig) -> float:
    try:
        return _objective_settings(cfg)[2]
    except ConfigError:
        return math.nan


def _objective(cfg: DictConfig, metrics: dict) -> float:
    """The configured metric, reduced over the batch; the penalty for a run that is not ok or a missing or
    non-finite value."""
    metric, reduce, penalty = _objective_settings(cfg)
    if metrics["status"] != "ok":
        return penalty
    value = metrics.get(metric)
    numbers = value if isinstance(value, list) else [value]
    if metric not in metrics or not numbers or not all(
            item is None or (isinstance(item, (int, float)) and not isinstance(item, bool)) for item in numbers):
        raise ConfigError("objective.metric", "a numeric key of metrics.json, e.g. cost or final_state_error", metric)
    if any(item is None for item in numbers):
        return penalty
    result = float(reduce(numbers))
    return result if math.isfinite(result) else penalty


def _record_failure(output_dir: Path, message: str, trace: str | None = None) -> None:
    """A sweep job that raised: its metrics.json (kept, if it had written one) gets status "error" and the message,
    so the sweep's summary shows the job and why; an unexpected error leaves its traceback in error.txt."""
    output_dir.mkdir(parents=True, exist_ok=True)
    if trace is not None:
        (output_dir / "error.txt").write_text(trace)
    path = output_dir / "metrics.json"
    try:
        metrics = json.loads(path.read_text())
    except (OSError, ValueError):
        metrics = {}
    metrics.update(status="error", message=message)
    write_metrics(path, metrics)


def _composition_error(error: CompactHydraException) -> str:
    """Hydra's report of a config that did not compose, on one line that starts with the key."""
    if isinstance(error, OverrideParseException):
        return f"{error.override}: {str(error).splitlines()[0]}"
    if isinstance(error, MissingConfigException) and error.missing_cfg_file and error.options is not None:
        group = error.missing_cfg_file.rpartition("/")[0] or error.missing_cfg_file
        return f"{group}: Could not find '{error.missing_cfg_file}' (options: {', '.join(error.options)})"
    cause = error.__cause__ or error.__context__  # a yaml that does not fit its schema comes as the context
    if isinstance(cause, OmegaConfBaseException) and cause.full_key:
        where = re.match(r"In '([^']+)'", str(error))  # the yaml file that brought the key, if it was one
        reason = str(cause).splitlines()[0]  # the lines below repeat the key and name the schema's class
        return f"{cause.full_key}: {reason}" + (f" (in {where.group(1)}.yaml)" if where else "")
    return " ".join(line.strip() for line in str(error).splitlines() if line.strip())


@hydra.main(version_base=None, config_path=CONFIG_DIR, config_name="config")
def _app(cfg: DictConfig) -> float:
    """Run one experiment. Returns the objective (by default the median cost J over the batch) for a sweeper; a job
    that fails or diverges returns ``objective.penalty`` and, in a sweep, lets the others go on."""
    hydra_config = HydraConfig.get()
    output_dir = Path(hydra_config.runtime.output_dir)
    in_sweep = hydra_config.mode == RunMode.MULTIRUN
    _interrupt_on_sigterm()
    progress = tqdm(total=float(cfg.t_final), unit="s", desc="simulated", leave=False,
                    disable=not _progress_enabled(cfg.output.progress),
                    bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s [{elapsed}<{remaining}]")
    try:
        _objective_settings(cfg)  # a bad objective node fails before the run, not after it
        metrics, _ = run(cfg, output_dir, progress=progress, overrides=_overrides(hydra_config.overrides.task))
        objective = _objective(cfg, metrics)
    except ConfigError as error:
        progress.close()
        if not in_sweep:
            print(f"aac-run: config error: {error}", file=sys.stderr)
            sys.exit(2)
        log.error("config error: %s", error)
        _record_failure(output_dir, f"config error: {error}")
        return _penalty(cfg)
    except Exception as error:  # noqa: BLE001 - a bug in one job of a sweep must not stop the others
        progress.close()
        if not in_sweep:
            raise
        message = f"{type(error).__name__}: {error}".strip().splitlines()[0]
        log.error("job failed: %s (traceback in %s)", message, output_dir / "error.txt")
        _record_failure(output_dir, message, traceback.format_exc())
        return _penalty(cfg)
    progress.close()
    text = _summary(metrics, output_dir)
    if in_sweep:
        log.info(text)
    else:
        try:
            print(text, flush=True)
        except BrokenPipeError:  # `aac-run | head`: the reader left; the outputs are written already
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # as the Python docs advise
    if metrics["status"] != "ok" and not in_sweep:
        sys.exit(EXIT_CODES[metrics["status"]])
    return objective


def main() -> None:
    """``aac-run``: the Hydra app, with a config that does not compose reported like any config error."""
    if os.environ.get("HYDRA_FULL_ERROR") == "1":  # the debug switch: Hydra's own report and traceback
        _app()
        return
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra then raises, instead of printing its report and exiting with 1
    try:
        _app()
    except CompactHydraException as error:
        print(f"aac-run: config error: {_composition_error(error)}", file=sys.stderr)
        sys.exit(2)
    finally:
        del os.environ["HYDRA_FULL_ERROR"]


if __name__ == "__main__":
    main()
