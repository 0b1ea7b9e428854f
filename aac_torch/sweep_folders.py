"""Whether a sweep's jobs get folders of their own: ``hydra.sweep.subdir`` read against the keys the sweep varies,
before any job runs, whichever launcher runs the jobs (in this process, joblib's workers, submitit's).

A job's folder is ``hydra.sweep.dir/hydra.sweep.subdir``, the subdir resolved per job. It differs per job where it
depends on ``hydra.job.num`` or ``hydra.job.id``; otherwise it depends on the config keys it interpolates (and
those keys' own interpolations, followed), ``hydra.job.override_dirname`` (the job's overrides but its
``exclude_keys``) and ``hydra.runtime.choices.<group>``. Under Hydra's basic sweeper, the jobs are every
combination of the swept values, so two of them share a folder wherever a swept key with two or more values is not
among those the subdir depends on (the jobs that differ only in that key), or a key it depends on sweeps one value
twice. Under another sweeper (optuna), which picks the values as it goes, only a subdir that depends on none of the
swept keys is sure to collide.

What cannot be read this way (a resolver such as ``${now:...}``, a relative interpolation, a glob sweep, a swept
Hydra group) is left to the jobs: the launchers that run jobs in this process also stop at a job whose folder an
earlier job of the sweep took (``aac_torch.cli``).
"""

from __future__ import annotations

import math
import re
from typing import Any

from hydra.core.override_parser.overrides_parser import OverridesParser

BASIC_SWEEPER = "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"  # hydra/sweeper=basic's target (cli too)
UNIQUE_PER_JOB = ("hydra.job.num", "hydra.job.id")
_INTERPOLATION = re.compile(r"\$\{([^{}]*)\}")


class Unreadable(Exception):
    """The subdir depends on something this module cannot follow: the jobs' own check is left to decide."""


def subdir_collision(config: dict[str, Any], overrides: list[str]) -> str | None:
    """Why two jobs of the sweep would write one folder, or None where every job gets its own (or where that cannot
    be read from the config: see the module's docstring).

    Parameters
    ----------
    config : dict
        The sweep's composed config with Hydra's node ``hydra``, its interpolations unresolved
        (``OmegaConf.to_container(aac.compose(..., return_hydra_config=True), resolve=False)``).
    overrides : list of str
        The command line's overrides, sweeps such as ``seed=0,1`` and ``critic.gamma_c=range(3)`` included.
    """
    try:
        sweeps = _swept_values(config, overrides)
        if not sweeps:
            return None
        subdir = _lookup(config, "hydra.sweep.subdir")
        if not isinstance(subdir, str):
            return None
        depends = _dependencies(config, subdir, set(sweeps))
    except Unreadable:
        return None
    basic = _lookup(config, "hydra.sweeper._target_") == BASIC_SWEEPER
    if depends is None or (basic and math.prod(len(values) for values in sweeps.values()) < 2):
        return None  # hydra.job.num or hydra.job.id; a sweep of one job
    got = f"expected a folder name that differs per job, such as ${{hydra.job.num}}, got {subdir!r}"
    free = [key for key in sweeps if key not in depends]
    if len(free) == len(sweeps):
        return f"{got}, which depends on none of the swept keys ({', '.join(sweeps)}): every job would write one folder"
    if not basic:
        return None  # its values are picked as it goes: the jobs' own check is left
    free = [key for key in free if len(sweeps[key]) > 1]
    if free:
        return (f"{got}, which does not depend on {free[0]}: the jobs that differ only in {free[0]} would write "
                f"one folder")
    twice = [key for key in sweeps if key in depends and len(set(sweeps[key])) < len(sweeps[key])]
    if twice:
        return f"{got}, and {twice[0]} sweeps one value twice: those two jobs would write one folder"
    return None


def _swept_values(config: dict[str, Any], overrides: list[str]) -> dict[str, list[str]]:
    """Each swept key, as the override names it, and its values in order: the command line's sweeps over those of
    ``hydra.sweeper.params``."""
    params = _lookup(config, "hydra.sweeper.params") or {}
    if _lookup(config, "hydra.sweeper._target_") != BASIC_SWEEPER:  # e.g. optuna's search space: the keys alone
        given = {override.key_or_group for override in _parsed(overrides) if override.is_sweep_override()}
        return {key: [] for key in [*params, *sorted(given - set(params))]}
    lines = [f"{key}={value}" for key, value in params.items()] + list(overrides)
    sweeps: dict[str, list[str]] = {}
    for override in _parsed(lines):
        key = override.key_or_group
        if not override.is_sweep_override():
            sweeps.pop(key, None)  # a later plain value replaces a sweep of the params
            continue
        if key.startswith("hydra"):
            raise Unreadable(key)  # a swept Hydra group or setting
        try:
            sweeps[key] = list(override.sweep_string_iterator())
        except Exception as error:  # noqa: BLE001 - glob(), which needs Hydra's config loader
            raise Unreadable(key) from error
    return sweeps


def _parsed(lines: list[str]):
    try:
        return OverridesParser.create().parse_overrides(lines)
    except Exception as error:  # noqa: BLE001 - Hydra reports an override it cannot parse, with its own words
        raise Unreadable(lines) from error


def _dependencies(config: dict[str, Any], text: str, sweeps: set[str], seen: frozenset[str] = frozenset()
                  ) -> set[str] | None:
    """The swept keys that ``text``'s interpolations depend on, followed through the config; None where they
    depend on a key unique to each job."""
    depends: set[str] = set()
    for reference in _INTERPOLATION.findall(text):
        key = reference.strip()
        if ":" in key or key.startswith(".") or "$" in key:
            raise Unreadable(key)  # a resolver, a relative key, a nested interpolation
        if key in UNIQUE_PER_JOB:
            return None
        if key == "hydra.job.override_dirname":
            excluded = set(_lookup(config, "hydra.job.config.override_dirname.exclude_keys") or [])
            depends |= sweeps - excluded
            continue
        if key.startswith("hydra.runtime.choices."):
            depends |= {key.removeprefix("hydra.runtime.choices.")} & sweeps
            continue
        depends |= {swept for swept in sweeps if _within(key, _package(config, swept))}
        value = _lookup(config, key)
        if isinstance(value, str) and key not in seen:  # its own interpolations, followed
            inner = _dependencies(config, value, sweeps, seen | {key})
            if inner is None:
                return None
            depends |= inner
    return depends


def _package(config: dict[str, Any], swept: str) -> str:
    """Where a swept key's values go in the config: the key itself, or a config group's package. A group whose
    options are not under a node of its name (``experiment``, ``_global_``) may set any key: its package is the
    whole config (""), which every key is within."""
    choices = _lookup(config, "hydra.runtime.choices") or {}
    if swept not in choices:
        return swept
    node = swept.replace("/", ".")
    return node if _lookup(config, node) is not None else ""


def _within(key: str, package: str) -> bool:
    """Whether a key and a package overlap: one of them holds the other (a whole node interpolated as a string, too)."""
    if key.startswith("hydra."):
        return False
    return package == "" or key == package or key.startswith(f"{package}.") or package.startswith(f"{key}.")


def _lookup(config: dict[str, Any], key: str) -> Any:
    node: Any = config
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node
