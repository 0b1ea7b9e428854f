"""``hydra/launcher=batched``: the launcher's config and its Hydra plugin class; the work is in
:mod:`aac_torch.sweep_launch`, imported when a sweep launches (Hydra imports this module on every start)."""

# no `from __future__ import annotations`: Hydra executes this module before it is in sys.modules, where
# dataclasses cannot resolve string annotations
import copy
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple

from hydra.core.config_store import ConfigStore
from hydra.core.utils import JobReturn
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf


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
    """Compose a sweep's jobs once each, and most of them from the sweep's own config or a neighbour's.

    Hydra's sweepers compose every job of a batch to validate it (Sweeper.validate_batch_is_legal) and the launcher
    composes it again, about 0.15 s a job, nearly all of it the defaults list and the merge of the config files. So
    the first composition of a job is kept for the second request of its overrides. A job whose overrides are all
    plain values (``critic.gamma_c=5``: no group, no ``hydra.*`` key, no ``+`` or ``~``), of a sweep whose own
    command line sweeps or sets only plain values, is the sweep's config (composed by Hydra already, the swept keys
    at their defaults) with the job's values set as Hydra sets them, its ``hydra.overrides.task`` and
    ``hydra.job.override_dirname`` made as Hydra makes them; else a job whose overrides differ from an earlier job's
    only in the values of the same plain keys is that job's config so changed. Anything else (and any value that
    does not fit its key) is composed by Hydra."""
    loader = hydra_context.config_loader
    compose = loader.load_sweep_config
    if getattr(compose, "composes_once", False):
        return
    kept: Dict[Any, DictConfig] = {}
    neighbours: Dict[Any, DictConfig] = {}
    plain_sweeps: Dict[int, Optional[set]] = {}

    def load_sweep_config(master_config: DictConfig, sweep_overrides: List[str]) -> DictConfig:
        key = (id(master_config), tuple(sweep_overrides))
        if key in kept:
            return kept.pop(key)
        split = _values(master_config, sweep_overrides)
        like = None if split is None else (id(master_config), split[0], tuple(o.key_or_group for o in split[1]))
        composed = None
        if split is not None and not split[0]:
            if id(master_config) not in plain_sweeps:
                plain_sweeps[id(master_config)] = _plain_sweep(master_config)
            swept = plain_sweeps[id(master_config)]
            if swept is not None and swept <= {override.key_or_group for override in split[1]}:
                composed = _from_neighbour(master_config, master_config, *split[1:])
        if composed is None and like in neighbours:
            composed = _from_neighbour(neighbours[like], master_config, *split[1:])
        if composed is None:
            composed = compose(master_config, sweep_overrides)
            if like is not None:
                neighbours.setdefault(like, composed)
        kept[key] = composed
        return composed

    load_sweep_config.composes_once = True  # type: ignore[attr-defined]
    loader.load_sweep_config = load_sweep_config  # type: ignore[method-assign]


def _plain(override: Any, choices: set) -> bool:
    """A value of an existing key of the config (or a sweep over such values), not a group: what Hydra applies to
    the composed config without changing its defaults list."""
    from hydra.core.override_parser.types import OverrideType  # noqa: PLC0415

    key = override.key_or_group
    return (override.type == OverrideType.CHANGE and override.package is None and not override.is_hydra_override()
            and "/" not in key and key not in choices)


def _choices(master_config: DictConfig) -> set:
    return set(master_config.hydra.runtime.get("choices", {}) or {})


def _values(master_config: DictConfig, sweep_overrides: List[str]) -> Optional[Tuple[Tuple[str, ...], list, list]]:
    """(the overrides that are not plain values, the plain value overrides, all of them parsed) of a job, or None
    where they do not parse. A plain value override changes an existing key of the config, not a group
    (``hydra.runtime.choices``)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser  # noqa: PLC0415

    try:
        parsed = OverridesParser.create().parse_overrides(list(sweep_overrides))
    except Exception:  # noqa: BLE001 - Hydra's own composition reports it
        return None
    choices = _choices(master_config)
    fixed, values = [], []
    for override in parsed:
        plain = _plain(override, choices) and not override.is_sweep_override()
        (values if plain else fixed).append(override if plain else override.input_line)
    return tuple(fixed), values, parsed


def _plain_sweep(master_config: DictConfig) -> Optional[set]:
    """The keys the sweep's command line sets or sweeps, where all are plain (:func:`_plain`) and no config group was
    left missing (a sweep's config skips a missing group that its jobs' compositions report); else None."""
    from hydra.core.override_parser.overrides_parser import OverridesParser  # noqa: PLC0415

    choices = master_config.hydra.runtime.get("choices", {}) or {}
    try:
        parsed = OverridesParser.create().parse_overrides(list(master_config.hydra.overrides.task))
    except Exception:  # noqa: BLE001 - Hydra's own composition reports it
        return None
    if any(str(choice) == "???" for choice in choices.values()) \
            or not all(_plain(override, set(choices)) for override in parsed):
        return None
    return {override.key_or_group for override in parsed}


def _from_neighbour(neighbour: DictConfig, master_config: DictConfig, values: list,
                    parsed: list) -> Optional[DictConfig]:
    """The config of a job whose plain values alone differ from those of ``neighbour``'s job (or of the sweep's
    config); None where a value does not fit its key or Hydra's helper for the job's folder name is not where this
    Hydra keeps it: then Hydra composes (and reports the error)."""
    try:
        from hydra._internal.config_loader_impl import get_overrides_dirname  # noqa: PLC0415
    except ImportError:
        return None
    from omegaconf.errors import OmegaConfBaseException  # noqa: PLC0415

    composed = copy.deepcopy(neighbour)
    # a neighbour that ran as a job (in an optuna sweep's earlier round) has its hydra node read-only
    # (HydraConfig.set_config): the copy's is writable, as Hydra's loader leaves a config it composes
    OmegaConf.set_readonly(composed.hydra, False)
    try:
        for override in values:  # as Hydra's ConfigLoaderImpl._apply_overrides_to_config sets a changed key
            OmegaConf.update(composed, override.key_or_group, override.value(), merge=True)
    except OmegaConfBaseException:
        return None
    task = [override for override in parsed if not override.is_hydra_override()]
    composed.hydra.overrides.task = [override.input_line for override in task]
    dirname = composed.hydra.job.config.override_dirname
    composed.hydra.job.override_dirname = get_overrides_dirname(
        overrides=task, kv_sep=dirname.kv_sep, item_sep=dirname.item_sep, exclude_keys=dirname.exclude_keys)
    OmegaConf.copy_cache(from_config=master_config, to_config=composed)
    return composed
