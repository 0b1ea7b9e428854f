"""Experiments that differ only in numbers, integrated as one batch: the core of a vectorised sweep.

Two experiments can share one integration where every object they are built of is the same but for values that a
batch holds per run: the initial state, the plant's true parameters, the laws' per-run settings
(:class:`~aac_torch.per_run.PerRunSettings`: gains, bounds, initial weights, theta_hat(0)) and the noise
realisations of the perturbations. :func:`structure` is what must be equal, read off the built objects, so that a
user's plant or basis is judged like the packaged ones and a key the config does not use (a seed that no random part
reads) splits nothing. :func:`merge` makes the batch, :func:`split` gives each experiment its own run back, and
:func:`run_together` runs several experiments as :func:`aac_torch.run` runs one.

Each run of a merged batch is the run of its experiment alone, to rounding: with per-run step sizes
(``solver.per_run``, the default) or a fixed-step method, a run's steps are its own. An experiment runs alone where a
shared step would couple the runs (``solver.per_run: false``, ``solver.compile``), where it is a batch or a grid
itself, or where it writes checkpoints (a checkpoint is of one integration): :func:`alone_because` says why.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import torch
from torch import nn

from aac_torch.errors import ConfigError
from aac_torch.experiment import Experiment
from aac_torch.perturbations import Signal
from aac_torch.plants.base import DriftFreePlant
from aac_torch.simulation import FIXED_STEP_SOLVERS, SimulationResult, State, divergence_message, simulate
from aac_torch.torch_settings import default_dtype

_MODULE_INTERNALS = frozenset(vars(nn.Module())) | {"_per_run_values"}
# the Experiment's fields that only the writing of a run's own outputs reads: each experiment of a batch keeps its own
_OWN_FIELDS = {"system", "x0", "config", "batch", "output", "evaluate", "optimal", "camera"}
_DEPTH = 6  # how deep plain objects held by a module are compared, before they count as distinct


def _canonical(value: Any, depth: int = 0) -> Any:
    """A hashable stand-in for ``value`` that is equal for equal settings built twice: numbers, strings, tensors by
    dtype, shape and contents, containers and dataclasses by their items, functions by name with what their closures
    and defaults hold, methods with what they are bound to, other objects by type and attributes; anything else, or
    anything deeper than :data:`_DEPTH`, by identity (which only splits a batch, never joins what differs)."""
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes)):
        return value
    if isinstance(value, (torch.dtype, torch.device)):
        return str(value)
    if isinstance(value, torch.Tensor):
        array = value.detach().cpu().contiguous().numpy()
        return "tensor", str(value.dtype), tuple(value.shape), hashlib.sha1(array.tobytes()).hexdigest()
    if isinstance(value, np.ndarray):
        return "array", str(value.dtype), value.shape, hashlib.sha1(np.ascontiguousarray(value).tobytes()).hexdigest()
    if isinstance(value, (list, tuple)):
        return tuple(_canonical(item, depth + 1) for item in value)
    if isinstance(value, dict):
        return tuple(sorted((str(key), _canonical(item, depth + 1)) for key, item in value.items()))
    if isinstance(value, (set, frozenset)):
        return tuple(sorted(str(_canonical(item, depth + 1)) for item in value))
    if isinstance(value, type):
        return "type", value.__module__, value.__qualname__
    if isinstance(value, types.MethodType):  # the function and what it is bound to
        return "method", _canonical(value.__func__, depth + 1), _canonical(value.__self__, depth + 1)
    if isinstance(value, types.FunctionType):  # by name, with what a closure or a default holds
        cells = tuple(cell.cell_contents for cell in value.__closure__ or ())
        return ("function", value.__module__, value.__qualname__, _canonical(value.__defaults__, depth + 1),
                _canonical(value.__kwdefaults__, depth + 1), _canonical(cells, depth + 1))
    if isinstance(value, types.BuiltinFunctionType):
        return "builtin", getattr(value, "__module__", None), value.__qualname__
    if isinstance(value, functools.partial):
        return "partial", _canonical(value.func, depth + 1), _canonical(value.args, depth + 1), \
            _canonical(value.keywords, depth + 1)
    if depth < _DEPTH and dataclasses.is_dataclass(value):
        return ("dataclass", type(value).__qualname__,
                tuple((item.name, _canonical(getattr(value, item.name), depth + 1))
                      for item in dataclasses.fields(value)))
    if depth < _DEPTH and isinstance(value, nn.Module):
        return "module", type(value).__qualname__, _module_structure(value, depth + 1)
    if depth < _DEPTH and hasattr(value, "__dict__"):
        return "object", type(value).__module__, type(value).__qualname__, _canonical(vars(value), depth + 1)
    return "id", id(value)


def _per_run_names(module: nn.Module) -> set[str]:
    """The attributes of ``module`` that a batch holds per run (their values may differ, not their shapes)."""
    names = set(getattr(module, "per_run_settings", ()))
    if isinstance(module, Signal):
        names |= set(module.per_run)
    if isinstance(module, DriftFreePlant):
        names.add("theta_true")
    return names


def _shape(value: Any) -> Any:
    """What a per-run value must share across a batch: a tensor's dtype and shape, a number's kind."""
    if isinstance(value, torch.Tensor):
        return "tensor", str(value.dtype), tuple(value.shape)
    return "number" if isinstance(value, (int, float)) and not isinstance(value, bool) else _canonical(value)


def _module_structure(module: nn.Module, depth: int = 0) -> tuple:
    """One module's own settings (not its children's), per-run ones by shape only."""
    per_run = _per_run_names(module)
    items = []
    attributes = {**{k: v for k, v in vars(module).items() if k not in _MODULE_INTERNALS},
                  **module._buffers, **module._parameters}
    for name, value in sorted(attributes.items()):
        items.append((name, ("per-run", _shape(value)) if name in per_run else _canonical(value, depth + 1)))
    return type(module).__module__, type(module).__qualname__, tuple(items)


def structure(experiment: Experiment) -> tuple:
    """What experiments must share to be integrated as one batch: every module of the closed loop with its settings
    (per-run ones by shape), the horizon, sampling, solver, limits, dtype and the samples kept. Equal structures
    batch; :func:`differences` names where two differ."""
    modules = tuple((name, _module_structure(module)) for name, module in experiment.system.named_modules())
    others = tuple((item.name, _canonical(getattr(experiment, item.name)))
                   for item in dataclasses.fields(experiment) if item.name not in _OWN_FIELDS)
    return modules, others, ("x0", tuple(experiment.x0.shape[1:])), \
        ("output.max_samples", experiment.output.max_samples)


# why a setting keeps experiments that differ in it apart, by its name (the others: "not a per-run value")
ONE_FOR_THE_BATCH = {
    "stack_size": "the history stack's size is the batch's",
    "dt_stack": "the stack's recording instants are the batch's",
    "derivative": "the stack's sample instants are the batch's",
    "derivative_step": "the stack's sample instants are the batch's",
    "t_final": "the horizon is the batch's",
    "dt_sample": "the sample grid is the batch's",
    "solver": "one solver and one tolerance for the batch",
    "limits": "the divergence limits are checked for the batch at once",
    "dtype": "one dtype for the batch",
    "x_desired": "the goal x_d is the batch's",
    "output.max_samples": "the samples kept are the batch's",
    "components": "a noise's count of cosines is the batch's (it is the shape of each run's draws)",
    # by the module's name and the setting's, where the setting's name alone says too little
    "points.count": "the extrapolation's points are the batch's, one set for every run",
    "points.offsets": "the extrapolation's points are the batch's, one set for every run",
}


def differences(first: tuple, second: tuple) -> list[tuple[str, str]]:
    """Where two :func:`structure` values differ, and why that keeps them apart: (place, reason) for each module
    (``system.<path>``, ``system`` for the loop itself) and setting, or field of the experiment, that differs."""
    modules_a, others_a, *rest_a = first
    modules_b, others_b, *rest_b = second
    names_a, names_b = [name for name, _ in modules_a], [name for name, _ in modules_b]
    if names_a != names_b:
        return [(", ".join(f"system.{name}" for name in sorted(set(names_a) ^ set(names_b))),
                 "modules that the other has not")]
    found = []
    for (name, (_, type_a, items_a)), (_, (_, type_b, items_b)) in zip(modules_a, modules_b):
        where = f"system.{name}" if name else "system"
        if type_a != type_b:
            found.append((where, f"{type_a} against {type_b}"))
            continue
        keys_a, keys_b = dict(items_a), dict(items_b)
        for key in sorted(set(keys_a) | set(keys_b)):
            if keys_a.get(key) != keys_b.get(key):
                per_run = isinstance(keys_a.get(key), tuple) and keys_a[key][:1] == ("per-run",)
                reason = ONE_FOR_THE_BATCH.get(f"{name.rsplit('.', 1)[-1]}.{key}",
                                               ONE_FOR_THE_BATCH.get(key, "not a per-run value"))
                found.append((f"{where}.{key}", "a per-run value of another shape" if per_run else reason))
    found += [(name, ONE_FOR_THE_BATCH.get(name, "not a per-run value"))
              for (name, value_a), (_, value_b) in zip(others_a + tuple(rest_a), others_b + tuple(rest_b))
              if value_a != value_b]
    return found


def _described(found: list[tuple[str, str]], most: int = 3) -> str:
    """The first few places of :func:`differences`, each reason said once."""
    reasons: dict[str, list[str]] = {}
    for place, reason in found[:most]:
        reasons.setdefault(reason, []).append(place)
    text = "; ".join(f"{', '.join(places)} ({reason})" for reason, places in reasons.items())
    return text + (f"; and {len(found) - most} more" if len(found) > most else "")


def alone_because(experiment: Experiment) -> str | None:
    """Why ``experiment`` cannot share an integration with others (None: it can)."""
    solver = experiment.solver
    if experiment.x0.shape[0] != 1:
        return f"it is a batch of {experiment.x0.shape[0]} runs itself (batch.size)"
    if experiment.grid is not None:
        return "it is a grid itself (batch.grid)"
    if experiment.output.checkpoint_every is not None:
        return "it writes checkpoints (output.checkpoint_every), which are of one integration"
    if solver.method not in FIXED_STEP_SOLVERS and not (solver.carried and solver.per_run and not solver.compile):
        return ("its runs would share one step size (solver.per_run: false, solver.continued: false or "
                "solver.compile: true), so the others' steps would change its run")
    return None


@dataclass
class Group:
    """Experiments (by their index in the list given to :func:`groups`) that share one integration, or one that
    runs alone and why (``alone``); ``apart`` says what kept this group from the group it is closest to."""

    members: list[int]
    alone: str | None = None
    apart: str | None = None


def groups(experiments: Sequence[Experiment]) -> list[Group]:
    """The experiments in groups that can each be one batch, in the order of their first member; an experiment that
    :func:`alone_because` keeps apart is a group of its own."""
    found: list[Group] = []
    keys: dict[tuple, Group] = {}
    for index, experiment in enumerate(experiments):
        reason = alone_because(experiment)
        if reason is not None:
            found.append(Group([index], alone=reason))
            continue
        key = structure(experiment)
        if key in keys:
            keys[key].members.append(index)
            continue
        apart = None
        if keys:  # against the group it is closest to: what kept them apart
            apart = _described(min((differences(known, key) for known in keys), key=len))
        keys[key] = group = Group([index], apart=apart)
        found.append(group)
    return found


def _equal(values: list[Any]) -> bool:
    first = values[0]
    if isinstance(first, torch.Tensor):
        return all(torch.equal(first, value) for value in values[1:])
    return all(value == first for value in values[1:])


def _stacked(values: list[Any], like: torch.Tensor) -> torch.Tensor:
    """One value per run: numbers as (B,), tensors stacked (B, ...), on the device and in the dtype of ``like``."""
    if not isinstance(values[0], torch.Tensor):
        return torch.tensor([float(value) for value in values], dtype=like.dtype, device=like.device)
    return torch.stack(values)


def merge(experiments: Sequence[Experiment]) -> Experiment:
    """One experiment whose run b is ``experiments[b]``'s single run: the first one's objects, with every per-run
    value that differs between them set per run. The experiments must have equal :func:`structure` and be single
    runs (:func:`alone_because` None); they are left unchanged."""
    base = experiments[0]
    merged = copy.deepcopy(base, memo={id(base.config): base.config})  # the config shared, not copied
    merged.x0 = torch.cat([experiment.x0 for experiment in experiments])
    own = [dict(experiment.system.named_modules()) for experiment in experiments]
    for name, module in merged.system.named_modules():
        for setting in sorted(_per_run_names(module)):
            values = [getattr(modules[name], setting) for modules in own]
            if isinstance(module, Signal) and setting in module.per_run:  # each single run's own draw, always
                module._buffers[setting] = torch.cat(values)
            elif isinstance(module, DriftFreePlant) and setting == "theta_true":
                if not _equal(values):
                    module.set_theta_true(torch.cat([value.reshape(1, -1) for value in values]))
            elif not _equal(values):
                module.set_per_run(setting, _stacked(values, merged.x0))
    merged.batch = dataclasses.replace(base.batch, size=len(experiments))
    return merged


def split(result: SimulationResult, run: int) -> SimulationResult:
    """The result of run ``run`` of a batch, as the batch of that one run: its samples, final state, status,
    divergence, stack and steps. The counts and the wall time stay the batch's (``nfe``, ``wall_time_s``)."""
    one = slice(run, run + 1)
    samples = {key: value if key == "t" else value[one] for key, value in result.samples.items()}
    status = result.run_status[run] if result.run_status else result.status
    divergence = [dict(event, run=0) for event in result.divergence if event["run"] == run]
    message = result.message if status == "interrupted" else divergence_message(divergence)
    return dataclasses.replace(
        result, samples=samples, final_state=State(*(part[one] for part in result.final_state)), status=status,
        message=message, run_status=[status], divergence=divergence,
        stack=None if result.stack is None else result.stack.select(torch.tensor([run])),
        accepted_steps=None if result.accepted_steps is None else [result.accepted_steps[run]], checkpoint=None)


def _experiments(experiments: Sequence[Experiment]) -> list[Experiment]:
    """``experiments`` as a list, each checked to be an Experiment (a None among them had failed in the grouping)."""
    experiments = list(experiments)
    for index, experiment in enumerate(experiments):
        if not isinstance(experiment, Experiment):
            raise ConfigError(f"experiments[{index}]", "an Experiment (aac.build(cfg) makes one)",
                              type(experiment).__name__)
    return experiments


def simulate_together(experiments: Sequence[Experiment], progress: Any = None) -> list[SimulationResult | None]:
    """Integrate experiments of equal :func:`structure` as one batch (:func:`merge`) and return each one's result
    (:func:`split`); None for a run that diverged, which must be run alone to give what it gives alone (a single run
    stops where it diverges; a batch holds its state and goes on)."""
    experiments = _experiments(experiments)
    if len(experiments) == 0:
        raise ConfigError("experiments", "at least one experiment to integrate", [])
    merged = merge(experiments)
    with default_dtype(merged.dtype), torch.random.fork_rng(devices=[]):
        result = simulate(merged.system, merged.x0, merged.t_final, merged.dt_sample, merged.solver,
                          progress=progress, limits=merged.limits, max_samples=merged.output.max_samples)
    ones = [split(result, run) for run in range(len(experiments))]
    return [None if one.status == "diverged" else one for one in ones]


def run_together(experiments: Sequence[Experiment], output_dirs: Iterable[str | Path | None] | None = None,
                 hparams: Sequence[dict] | None = None) -> list[Any]:
    """Run each experiment as :func:`aac_torch.run` would, integrating those that can share an integration as one
    batch (:func:`groups`); with ``output_dirs``, each writes its own folder, as a job of a sweep: without figures
    where ``output.figures`` is auto (:func:`aac_torch.draw_figures` draws them later). A run that diverged in a
    batch is run again alone (:func:`simulate_together`). Returns the :class:`aac_torch.Result` of each, in order."""
    from aac_torch.runner import run  # noqa: PLC0415 - the runner imports this module's neighbours

    experiments = _experiments(experiments)
    folders = list(output_dirs) if output_dirs is not None else [None] * len(experiments)
    hparams = list(hparams) if hparams is not None else [{}] * len(experiments)
    for name, given in [("output_dirs", folders), ("hparams", hparams)]:
        if len(given) != len(experiments):  # before any integration, not after the first group's
            raise ConfigError(name, f"one entry per experiment ({len(experiments)})", f"{len(given)} entries")
    resolved = [Path(folder).resolve() for folder in folders if folder is not None]
    twice = next((folder for folder in resolved if resolved.count(folder) > 1), None)
    if twice is not None:  # the later run would overwrite the earlier's files, its .hydra/ record left mixed
        raise ConfigError("output_dirs", "a folder of its own for each experiment (one is given twice)", str(twice))
    results: list[Any] = [None] * len(experiments)
    for group in groups(experiments):
        members = group.members
        simulated = simulate_together([experiments[i] for i in members]) if len(members) > 1 else [None]
        for index, result in zip(members, simulated):
            job = dataclasses.replace(experiments[index], output=experiments[index].output.in_sweep())
            results[index] = run(job, folders[index], hparams=hparams[index], simulated=result)
    return results
