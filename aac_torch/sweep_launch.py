"""The work of ``hydra/launcher=batched`` (hydra_plugins/aac_batched_launcher): a sweep's jobs, grouped by
:func:`aac_torch.batched.groups`, each group one batched integration, then every job written by Hydra's ``run_job``
and the CLI's own task function, as the basic launcher writes them.

For each job, in order: its config is composed and its experiment built (a job that fails to build runs alone and
reports its error as it would under the basic launcher). Each group of two or more jobs is integrated at once
(in parts of ``hydra.launcher.max_runs``); then each of its jobs goes through ``run_job`` with its experiment and its
run of the batch handed over (:func:`take`), so the task function makes only the metrics and the outputs. A job whose
run diverged in the batch is run again alone (a single run stops where it diverges). Ctrl-C or SIGTERM during a
group's integration leaves every job of the group written with its partial outputs and status ``interrupted``, and
no later group starts.
"""

from __future__ import annotations

import copy
import logging
import time
from pathlib import Path
from typing import Any, Sequence

from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, configure_log, filter_overrides, run_job, setup_globals
from omegaconf import DictConfig, open_dict, read_write

from aac_torch import batched
from aac_torch.cli import BASIC_SWEEPER
from aac_torch.experiment import Experiment, build
from aac_torch.runner import progress_bar
from aac_torch.simulation import SimulationResult
from aac_torch.torch_settings import set_threads

log = logging.getLogger(__name__)

# job number -> (its experiment, its run of a batch): what the launcher hands to the task function of that job
_HANDED: dict[int, tuple[Experiment, SimulationResult | None]] = {}


def take(job_number: Any) -> tuple[Experiment, SimulationResult | None] | None:
    """What the batched launcher has for job ``job_number``, once: its experiment and its run of a batch (None for a
    job that runs alone); None under another launcher, or for a job that did not build (its task builds it and
    reports the error)."""
    return _HANDED.pop(job_number, None) if isinstance(job_number, int) else None


def _task_config(sweep_config: DictConfig) -> DictConfig:
    """The job's config as its task function sees it: without the ``hydra`` node (as Hydra's run_job makes it).
    That node, half of the config, is left out of the copy instead of copied and deleted."""
    task = copy.deepcopy(sweep_config, memo={id(sweep_config._get_node("hydra")): DictConfig({})})
    with read_write(task), open_dict(task):
        del task["hydra"]
    return task


def _built(sweep_config: DictConfig) -> Experiment | None:
    """The job's experiment, or None where it does not build (its job, run alone, reports why)."""
    hydra_config = HydraConfig.instance()
    # interpolations of ${hydra:...} resolve as in its job: what set_config gives them, without its copy of the node
    previous, hydra_config.cfg = hydra_config.cfg, sweep_config
    try:
        return build(_task_config(sweep_config))
    except Exception:  # noqa: BLE001 - the job's own run gives the error its one line and its exit status
        return None
    finally:
        hydra_config.cfg = previous


def _label(numbers: Sequence[int]) -> str:
    return ", ".join(f"#{number}" for number in numbers)


def _plan(found: list[batched.Group], numbers: list[int], overrides: list[list[str]]) -> None:
    """What will be integrated together, and why the others run apart, in the sweep's log."""
    for group in found:
        jobs = [numbers[member] for member in group.members]
        if group.alone is not None:
            log.info("\t%s runs alone: %s", _label(jobs), group.alone)
        elif len(jobs) > 1:
            log.info("\t%s: one batched integration of %d runs", _label(jobs), len(jobs))
        if group.apart is not None:
            log.info("\t%s (%s) apart from the group closest to it: it differs in %s", _label(jobs),
                     " ".join(filter_overrides(overrides[group.members[0]])), group.apart)


_launched_here: list[bool] = []  # per launch of this process: its jobs ran here, under Hydra's basic sweeper


def launched_here() -> list[bool]:
    """Per launch of the batched launcher in this process: whether it ran its jobs here (no submitit executor)
    under Hydra's basic sweeper, leaving nothing to finish at the interpreter's exit (an optuna sweeper's storage or
    submitit's workers may have); :func:`aac_torch.cli.nothing_left_at_exit` reads it."""
    return list(_launched_here)


def launch(launcher: Any, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
    """Hydra's Launcher.launch for ``hydra/launcher=batched``; the returns are in the order of ``job_overrides``.
    With ``hydra.launcher.executor`` each group (or part of one) is a submitit job, on SLURM or local processes."""
    setup_globals()
    config, context = launcher.config, launcher.hydra_context
    _launched_here.append(launcher.executor is None and config.hydra.sweeper.get("_target_") == BASIC_SWEEPER)
    configure_log(config.hydra.hydra_logging, config.hydra.verbose)
    sweep_dir = Path(str(config.hydra.sweep.dir))
    sweep_dir.mkdir(parents=True, exist_ok=True)
    where = "locally" if launcher.executor is None else f"as submitit '{launcher.executor}' jobs"
    log.info("Launching %d jobs %s, batched", len(job_overrides), where)
    numbers = [initial_job_idx + index for index in range(len(job_overrides))]
    overrides = [list(item) for item in job_overrides]
    sweep_configs = []
    for number, items in zip(numbers, overrides):
        log.info("\t#%d : %s", number, " ".join(filter_overrides(items)))
        sweep_config = context.config_loader.load_sweep_config(config, items)
        with open_dict(sweep_config):
            sweep_config.hydra.job.id = number
            sweep_config.hydra.job.num = number
        sweep_configs.append(sweep_config)
    experiments = [_built(sweep_config) for sweep_config in sweep_configs]
    buildable = [index for index, experiment in enumerate(experiments) if experiment is not None]
    found = [batched.Group([buildable[member] for member in group.members], group.alone, group.apart)
             for group in batched.groups([experiments[index] for index in buildable])]
    found += [batched.Group([index], alone="it does not build") for index, experiment in enumerate(experiments)
              if experiment is None]
    _plan(found, numbers, overrides)
    size = max(1, int(launcher.max_runs))
    units = [group.members[start:start + size] for group in sorted(found, key=lambda item: item.members[0])
             for start in range(0, len(group.members), size)]
    if launcher.executor is None:  # one unit after the other, here
        done = (_run_unit(context, launcher.task_function, [sweep_configs[i] for i in unit],
                          [experiments[i] for i in unit]) for unit in units)
    else:
        done = _submitted(launcher, sweep_dir, units, sweep_configs)
    returns: list[JobReturn | None] = [None] * len(job_overrides)
    for unit, values in zip(units, done):
        for index, value in zip(unit, values):
            returns[index] = value
    return returns


def _run_unit(context: Any, task_function: Any, sweep_configs: list[DictConfig],
              experiments: list[Experiment | None]) -> list[JobReturn]:
    """Jobs of one group (or one job alone): their batched integration, then each job through ``run_job``."""
    numbers = [int(sweep_config.hydra.job.num) for sweep_config in sweep_configs]

    def write(index: int, simulated: SimulationResult | None) -> JobReturn:
        if experiments[index] is not None:
            _HANDED[numbers[index]] = (experiments[index], simulated)
        try:
            return run_job(hydra_context=context, task_function=task_function, config=sweep_configs[index],
                           job_dir_key="hydra.sweep.dir", job_subdir_key="hydra.sweep.subdir")
        finally:
            _HANDED.pop(numbers[index], None)
            configure_log(sweep_configs[index].hydra.hydra_logging, sweep_configs[index].hydra.verbose)

    if len(sweep_configs) == 1:
        return [write(0, None)]
    started = time.perf_counter()
    set_threads(experiments[0].config.threads, sum(experiment.state_numbers for experiment in experiments))
    bar = progress_bar(experiments[0].output.progress, experiments[0].t_final)
    try:
        results = batched.simulate_together(experiments, progress=bar)
    finally:
        bar.close()
    log.info("%s integrated as one batch in %.3g s", _label(numbers), time.perf_counter() - started)
    done, interrupted = [], None
    for index, result in enumerate(results):
        try:
            done.append(write(index, result))  # None for a run that diverged: its job runs alone
        except KeyboardInterrupt as error:  # the batch was interrupted: every job of it is written first
            interrupted = error
    if interrupted is not None:
        raise interrupted
    return done


def _remote_unit(context: Any, task_function: Any, sweep_configs: list[DictConfig],
                 singleton_state: dict) -> list[JobReturn]:
    """A unit as a submitit job: Hydra's state as in the sweep's process, the experiments built again there."""
    Singleton.set_state(singleton_state)
    setup_globals()
    return _run_unit(context, task_function, sweep_configs, [_built(sweep_config) for sweep_config in sweep_configs])


def _submitted(launcher: Any, sweep_dir: Path, units: list[list[int]],
               sweep_configs: list[DictConfig]) -> list[list[JobReturn]]:
    """Each unit as one job of a submitit executor (``hydra.launcher.executor``: slurm or local), with
    ``hydra.launcher.submitit`` as its parameters; their returns once all have ended."""
    import submitit  # noqa: PLC0415 - aac_torch[sweeps]; only a sweep sent out needs it

    executor = submitit.AutoExecutor(folder=str(sweep_dir / ".submitit" / "%j"), cluster=launcher.executor)
    executor.update_parameters(**dict(launcher.submitit or {}))
    state = Singleton.get_state()
    jobs = executor.map_array(_remote_unit, [launcher.hydra_context] * len(units),
                              [launcher.task_function] * len(units),
                              [[sweep_configs[i] for i in unit] for unit in units], [state] * len(units))
    log.info("submitted %d submitit jobs, one per group: %s", len(jobs), ", ".join(job.job_id for job in jobs))
    return [job.results()[0] for job in jobs]
