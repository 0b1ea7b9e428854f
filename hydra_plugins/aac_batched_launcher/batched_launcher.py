"""``hydra/launcher=batched``: the launcher's config and its Hydra plugin class; the work is in
:mod:`aac_torch.sweep_launch`, imported when a sweep launches (Hydra imports this module on every start)."""

# no `from __future__ import annotations`: Hydra executes this module before it is in sys.modules, where
# dataclasses cannot resolve string annotations
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence

from hydra.core.config_store import ConfigStore
from hydra.core.utils import JobReturn
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig


@dataclass
class BatchedLauncherConf:
    """The settings of ``hydra/launcher=batched`` (``hydra.launcher.<key>``)."""

    _target_: str = "hydra_plugins.aac_batched_launcher.batched_launcher.BatchedLauncher"
    # the most jobs one integration holds; a larger group is integrated in parts of this many
    max_runs: int = 256
    # null: every group in this process; slurm or local: each group one submitit job (aac_torch[sweeps])
    executor: Optional[str] = None
    # the submitit executor's parameters, e.g. timeout_min, mem_gb, cpus_per_task, slurm_partition
    submitit: Dict[str, Any] = field(default_factory=dict)


ConfigStore.instance().store(group="hydra/launcher", name="batched", node=BatchedLauncherConf,
                             provider="aac_torch")


class BatchedLauncher(Launcher):
    """Runs a sweep's jobs in this process, those that differ only in per-run values as one batched integration,
    and writes every job's folder as Hydra's basic launcher would."""

    def __init__(self, max_runs: int = 256, executor: Optional[str] = None,
                 submitit: Optional[Dict[str, Any]] = None) -> None:
        super().__init__()
        if executor not in (None, "slurm", "local"):
            raise ValueError(f"hydra.launcher.executor: expected null, slurm or local, got {executor!r}")
        self.max_runs, self.executor = max_runs, executor
        self.submitit = {key: value for key, value in (submitit or {}).items()}
        self.config: Optional[DictConfig] = None
        self.task_function: Optional[TaskFunction] = None
        self.hydra_context: Optional[HydraContext] = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function
        _compose_once(hydra_context)

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from aac_torch.sweep_launch import launch  # noqa: PLC0415 - torch and the framework, only for a sweep

        return launch(self, job_overrides, initial_job_idx)

    def __repr__(self) -> str:
        return f"BatchedLauncher(max_runs={self.max_runs}, executor={self.executor})"


def _compose_once(hydra_context: HydraContext) -> None:
    """Serve the launcher's composition of a job from the sweeper's: Hydra's sweepers compose every job of a batch
    to validate it (Sweeper.validate_batch_is_legal) and the launcher composes it again, about 0.12 s a job. The
    first composition of a job's overrides is kept and handed to the second request for them, then forgotten."""
    loader = hydra_context.config_loader
    compose = loader.load_sweep_config
    if getattr(compose, "composes_once", False):
        return
    kept: dict = {}

    def load_sweep_config(master_config: DictConfig, sweep_overrides: List[str]) -> DictConfig:
        key = (id(master_config), tuple(sweep_overrides))
        if key in kept:
            return kept.pop(key)
        composed = compose(master_config, sweep_overrides)
        kept[key] = composed
        return composed

    load_sweep_config.composes_once = True  # type: ignore[attr-defined]
    loader.load_sweep_config = load_sweep_config  # type: ignore[method-assign]
