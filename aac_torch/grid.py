"""A regular grid over one or two per-run quantities (``batch.grid``), integrated as one batch: a robustness map.

Each axis names a per-run quantity by a key, ``<prefix>.<component>``: ``x0.<i>`` (a component of the initial
state) or ``theta.<j>`` (a component of the true parameters). The B = n1 n2 runs are the grid's points, row-major
(the first axis slowest: run r = i1 n2 + i2); what no axis names keeps the experiment's own value, which is also
the nominal point marked on the maps. The prefixes live in :data:`GRID_TARGETS`, a registry that a module with
per-run quantities of its own (a noise amplitude, a disturbance) extends with :func:`register_grid_target`.

A key of the config that is one value for the whole batch (a gain: the laws hold one scalar for every run) cannot be
a grid axis; a multirun sweeps it (docs/sweeps.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import torch
from omegaconf import OmegaConf

from aac_torch.errors import ConfigError, check_count

if TYPE_CHECKING:  # the experiment imports this module
    from aac_torch.experiment import Experiment

MAX_AXES = 2  # a map has two dimensions
# the per-run metrics of grid.csv and of the maps, after the axis values (those a run has; success is computed)
TABLE_METRICS = ("final_state_error", "error_ratio", "cost", "theta_error")


def _finite(value: object) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)


@dataclass(frozen=True)
class GridAxis:
    """One axis of a grid: a per-run quantity and its values, ``low`` to ``high`` in ``points`` even steps, or
    ``values`` as given.

    Parameters
    ----------
    key : str
        The quantity, ``<prefix>.<component>`` of a registered prefix (:data:`GRID_TARGETS`): ``x0.<i>``, the
        initial state's component i (from 0); ``theta.<j>``, the true parameters' component j.
    low, high : float, optional
        The ends of an even axis, low < high (both included).
    points : int, optional
        How many values an even axis has, at least 2.
    values : Sequence[float], optional
        The axis's values instead (at least 2, increasing): an uneven or logarithmic axis.
    """

    key: str
    low: float | None = None
    high: float | None = None
    points: int | None = None
    values: Sequence[float] | None = None

    def __post_init__(self):
        if not isinstance(self.key, str) or not self.key:
            raise ConfigError("key", "a per-run quantity such as x0.0 or theta.1", self.key)
        if self.values is not None:
            given = [name for name in ("low", "high", "points") if getattr(self, name) is not None]
            if given:
                raise ConfigError(given[0], "null beside values (an axis has values, or low, high and points)",
                                  getattr(self, given[0]))
            values = list(self.values) if isinstance(self.values, (list, tuple)) else None
            if values is None or len(values) < 2 or not all(_finite(v) for v in values) \
                    or any(b <= a for a, b in zip(values, values[1:])):
                raise ConfigError("values", "a list of at least 2 increasing finite numbers", self.values)
            object.__setattr__(self, "values", tuple(float(v) for v in values))
            return
        for name in ("low", "high"):
            if not _finite(getattr(self, name)):
                raise ConfigError(name, "a finite number (or the axis's values instead)", getattr(self, name))
        if not self.low < self.high:
            raise ConfigError("high", f"a value above low = {self.low}", self.high)
        if self.points is None:
            raise ConfigError("points", "an integer in [2, 2147483647] (how many values from low to high)", None)
        object.__setattr__(self, "points", check_count("points", self.points, minimum=2))

    @property
    def size(self) -> int:
        """How many values the axis has."""
        return len(self.values) if self.values is not None else self.points

    def grid_values(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """The axis's values, (size,)."""
        if self.values is not None:
            return torch.tensor(self.values, dtype=dtype)
        return torch.linspace(self.low, self.high, self.points, dtype=dtype)


def parse_axes(axes: object) -> tuple[GridAxis, ...]:
    """``batch.grid`` (a list of one or two axes, each a GridAxis or a dict of its keys) as GridAxis objects; a
    ConfigError on ``grid`` or on ``grid[k].<key>``."""
    if OmegaConf.is_config(axes):
        axes = OmegaConf.to_container(axes, resolve=True)
    if not isinstance(axes, (list, tuple)) or not 1 <= len(axes) <= MAX_AXES:
        raise ConfigError("grid", f"a list of 1 to {MAX_AXES} axes, each {{key, low, high, points}} or "
                          "{key, values}", axes)
    known = ["key", "low", "high", "points", "values"]
    parsed = []
    for k, axis in enumerate(axes):
        if isinstance(axis, GridAxis):
            parsed.append(axis)
            continue
        if not isinstance(axis, Mapping):
            raise ConfigError(f"grid[{k}]", "an axis {key, low, high, points} or {key, values}", axis)
        unknown = sorted(set(axis) - set(known))
        if unknown:
            raise ConfigError(f"grid[{k}]", f"keys among {known}", unknown)
        try:
            parsed.append(GridAxis(**axis))
        except ConfigError as error:
            raise error.within(f"grid[{k}]") from None
        except TypeError:  # no key
            raise ConfigError(f"grid[{k}].key", "a per-run quantity such as x0.0 or theta.1", None) from None
    keys = [axis.key for axis in parsed]
    if len(set(keys)) != len(keys):
        raise ConfigError("grid", "axes over different quantities", keys)
    return tuple(parsed)


# --- the registry of per-run quantities -------------------------------------------------------------------------

@dataclass(frozen=True)
class GridTarget:
    """How the runs of a built experiment take their own values of one kind of quantity (a key prefix).

    Each function gets the experiment and the key's component (the text after ``<prefix>.``, None for a key that is
    the prefix alone), and raises a ConfigError on ``key`` for a component it does not have.

    Parameters
    ----------
    nominal : callable (experiment, component) -> float
        The experiment's own value, before any axis is applied: the nominal point.
    apply : callable (experiment, component, values) -> None
        Give run r the value ``values[r]`` ((B,), on the experiment's device).
    label : callable (experiment, component) -> (str, str or None)
        The quantity's name (mathtext without $) and unit (None: none) for the maps' axes.
    indexed : bool
        Whether its keys name a component, ``<prefix>.<i>`` (x0, theta), or are the prefix alone (a noise's std).
    """

    nominal: Callable[[Experiment, str | None], float]
    apply: Callable[[Experiment, str | None, torch.Tensor], None]
    label: Callable[[Experiment, str | None], tuple[str, str | None]]
    indexed: bool = True


GRID_TARGETS: dict[str, GridTarget] = {}


def register_grid_target(prefix: str, target: GridTarget) -> None:
    """Make ``<prefix>`` and ``<prefix>.<component>`` keys of ``batch.grid`` (a module's per-run quantity)."""
    GRID_TARGETS[prefix] = target


def _index(component: str | None, size: int, prefix: str, what: str) -> int:
    if component is None or not component.isdigit() or not int(component) < size:
        got = prefix if component is None else f"{prefix}.{component}"
        raise ConfigError("key", f"{prefix}.<i> with i from 0 to {size - 1} (the plant has {size} {what})", got)
    return int(component)


def _x0_index(experiment: Experiment, component: str | None) -> int:
    return _index(component, experiment.system.plant.n, "x0", "states")


def _theta_index(experiment: Experiment, component: str | None) -> int:
    return _index(component, experiment.system.plant.p, "theta", "parameters")


def _set_x0(experiment: Experiment, component: str | None, values: torch.Tensor) -> None:
    x0 = experiment.x0.clone()  # the batch's draw may share storage with the config's x0
    x0[:, _x0_index(experiment, component)] = values
    experiment.x0 = x0


def _set_theta(experiment: Experiment, component: str | None, values: torch.Tensor) -> None:
    plant = experiment.system.plant
    theta = plant.theta_true.expand(experiment.x0.shape[0], plant.p).clone()
    theta[:, _theta_index(experiment, component)] = values
    plant.set_theta_true(theta)


def _label(kind: str, index: Callable[[Experiment, str | None], int], template: str) -> Callable:
    """The plant's name (in ``template``) and unit of the component of its states or parameters (``kind``)."""
    def label(experiment: Experiment, component: str | None) -> tuple[str, str | None]:
        from aac_torch.outputs.figures import names_and_units  # noqa: PLC0415 - matplotlib imports slowly

        names, units = names_and_units(experiment.system.plant, kind)
        i = index(experiment, component)
        return template.format(names[i]), units[i]

    return label


def _nominal_x0(experiment: Experiment, component: str | None) -> float:
    return float(experiment.x0[0, _x0_index(experiment, component)])


def _nominal_theta(experiment: Experiment, component: str | None) -> float:
    plant = experiment.system.plant  # (p,), or (B, p) every row the plant's own before the grid is applied
    return float(plant.theta_true.reshape(-1, plant.p)[0, _theta_index(experiment, component)])


register_grid_target("x0", GridTarget(nominal=_nominal_x0, apply=_set_x0, label=_label("state", _x0_index, "{}(0)")))
register_grid_target("theta", GridTarget(nominal=_nominal_theta, apply=_set_theta,
                                         label=_label("param", _theta_index, "{}")))


def _noise(experiment: Experiment, prefix: str) -> Any:
    """The band-limited noise of ``prefix`` (measurement, or the disturbance's signal), whose std is per run."""
    from aac_torch.perturbations import BandLimitedNoise  # noqa: PLC0415 - only a noise axis needs it

    system = experiment.system
    noise = system.measurement if prefix == "measurement" else getattr(system.disturbance, "signal", None)
    if not isinstance(noise, BandLimitedNoise):
        option = "measurement=noise" if prefix == "measurement" else "disturbance=noise"
        raise ConfigError("key", f"{option} for a {prefix}.std axis (its std is per run)", f"{prefix}.std")
    return noise


def _noise_target(prefix: str) -> GridTarget:
    """The std of a band-limited noise as a grid axis: each run its own noise level (one for all its channels)."""

    def checked(experiment: Experiment, component: str | None) -> Any:
        if component is not None:
            raise ConfigError("key", f"{prefix}.std (one noise level per run, for all its channels)",
                              f"{prefix}.std.{component}")
        return _noise(experiment, prefix)

    def nominal(experiment: Experiment, component: str | None) -> float:
        return float(checked(experiment, component).std[0])

    def apply(experiment: Experiment, component: str | None, values: torch.Tensor) -> None:
        noise = checked(experiment, component)
        if not bool((values >= 0).all()):  # the noise's own check (std >= 0), on the axis's values
            raise ConfigError("values", "noise levels (std) of at least 0", values[~(values >= 0)][:3])
        noise.std = values.to(noise.std).clone()

    def label(experiment: Experiment, component: str | None) -> tuple[str, str | None]:
        checked(experiment, component)
        return rf"\sigma_{{{prefix}}}", None

    return GridTarget(nominal=nominal, apply=apply, label=label, indexed=False)


for _prefix in ("measurement", "disturbance"):  # the noise level: measurement.std, disturbance.std
    register_grid_target(f"{_prefix}.std", _noise_target(_prefix))


def _target(key: str, config: Any) -> tuple[GridTarget, str | None]:
    """The registered target of ``key`` and its component; a ConfigError on ``key`` saying why it is none."""
    for prefix, target in GRID_TARGETS.items():
        if key == prefix or key.startswith(prefix + "."):
            return target, key[len(prefix) + 1:] or None
    batchable = ", ".join(f"{prefix}.<i>" if target.indexed else prefix for prefix, target in GRID_TARGETS.items())
    try:
        in_config = config is not None and OmegaConf.select(config, key, default=None) is not None
    except Exception:  # noqa: BLE001 - not even a key's syntax (a.., a[): no key of the config
        in_config = False
    if in_config and key.startswith("plant."):  # the plant's true parameters are theta's components
        raise ConfigError("key", f"a per-run quantity ({batchable}); the plant's true parameters are theta.<j> "
                          f"axes, its other settings one value for the whole batch", key)
    if in_config:
        raise ConfigError("key", f"a per-run quantity ({batchable}); {key} is one value for the whole batch (the "
                          f"laws hold one for every run): sweep it with a multirun, aac-run -m {key}=...", key)
    raise ConfigError("key", f"a per-run quantity ({batchable})", key)


# --- a built experiment's grid ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Grid:
    """The grid of a built experiment: its axes, their values, labels and units, and the nominal point (the
    experiment's own values of the axes' quantities). ``as_metrics`` is metrics.json's ``grid``."""

    axes: tuple[GridAxis, ...]
    values: tuple[tuple[float, ...], ...]
    nominal: tuple[float, ...]
    labels: tuple[str, ...]
    units: tuple[str | None, ...]

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(values) for values in self.values)

    def points(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """Every run's axis values, (B, axes), row-major: the first axis slowest."""
        axes = [torch.tensor(values, dtype=dtype) for values in self.values]
        return torch.stack([mesh.reshape(-1) for mesh in torch.meshgrid(*axes, indexing="ij")], dim=-1)

    def as_metrics(self) -> dict[str, Any]:
        return {"shape": list(self.shape),
                "axes": [{"key": axis.key, "label": label, "unit": unit, "values": list(values), "nominal": nominal}
                         for axis, values, nominal, label, unit in zip(self.axes, self.values, self.nominal,
                                                                        self.labels, self.units)]}


def apply_grid(axes: Sequence[GridAxis], experiment: Experiment) -> Grid:
    """Give the B runs of ``experiment`` (built with B = the product of the axes' sizes, every run at the nominal
    point) their grid points, and return the :class:`Grid`. A ConfigError on ``grid[k].key`` for a key that is not
    a registered per-run quantity of this experiment (``experiment.config`` tells a gain from a typo)."""
    targets = []
    for k, axis in enumerate(axes):
        try:
            target, component = _target(axis.key, experiment.config)
            nominal = target.nominal(experiment, component)  # checks the component, before any run changes
            label, unit = target.label(experiment, component)
        except ConfigError as error:
            raise error.within(f"grid[{k}]") from None
        targets.append((target, component, nominal, label, unit))
    grid = Grid(axes=tuple(axes), values=tuple(tuple(axis.grid_values().tolist()) for axis in axes),
                nominal=tuple(item[2] for item in targets), labels=tuple(item[3] for item in targets),
                units=tuple(item[4] for item in targets))
    points = grid.points(experiment.x0.dtype).to(experiment.x0.device)
    if points.shape[0] != experiment.x0.shape[0]:
        raise ConfigError("grid", f"a grid of the batch's {experiment.x0.shape[0]} runs", f"{points.shape[0]} points")
    for k, (target, component, *_) in enumerate(targets):
        try:
            target.apply(experiment, component, points[:, k])
        except ConfigError as error:
            # an even axis has no values of its own: a target's check of them is a lower bound (a std of at least
            # 0), which the smallest, low, fails first
            if error.key == "values" and axes[k].values is None:
                error = ConfigError("low", error.expected, axes[k].low)
            raise error.within(f"grid[{k}]") from None
    return grid


def grid_table(source: Any) -> list[dict[str, Any]]:
    """One row per grid point, in run order: ``run``, the axis values by key, ``status``, ``success`` and the
    per-run metrics of :data:`TABLE_METRICS` that the run has (grid.csv's rows).

    Parameters
    ----------
    source : Result or mapping
        A run's :class:`aac_torch.Result` (its ``metrics``) or its metrics.json as a dict, of a grid run.

    Raises
    ------
    ValueError
        Where the metrics have no ``grid`` (the run was not ``batch=grid``).
    """
    from aac_torch.metrics import run_successes  # noqa: PLC0415 - metrics imports the TensorBoard writer

    metrics = getattr(source, "metrics", source)
    grid = metrics.get("grid") if isinstance(metrics, Mapping) else None
    if grid is None:
        raise ValueError("not the metrics of a grid run (no 'grid'; run with batch=grid)")
    axes = grid["axes"]
    meshes = torch.meshgrid(*[torch.tensor(axis["values"], dtype=torch.float64) for axis in axes], indexing="ij")
    columns = {axis["key"]: mesh.reshape(-1).tolist() for axis, mesh in zip(axes, meshes)}
    summary = metrics.get("summary", {})
    success = run_successes(metrics, summary.get("success_metric", "final_state_error"),
                            summary.get("success_tolerance", 0.1))
    present = [key for key in TABLE_METRICS if key in metrics]
    rows = []
    for run, status in enumerate(metrics["run_status"]):
        row: dict[str, Any] = {"run": run, **{key: values[run] for key, values in columns.items()}}
        row.update(status=status, success=success[run], **{key: metrics[key][run] for key in present})
        rows.append(row)
    return rows
