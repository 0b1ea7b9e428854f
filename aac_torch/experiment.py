"""From a composed config to the objects of one experiment: :func:`build` -> :class:`Experiment`.

Knows the config layout but neither Hydra's runtime nor files: :func:`aac_torch.run` runs what it builds. The config
keys are known here only: each module raises on its own argument names, and :func:`build_node` adds the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import torch
from hydra.errors import InstantiationException
from hydra.utils import get_object, instantiate
from omegaconf import DictConfig, OmegaConf

from aac_torch.closed_loop import ClosedLoop
from aac_torch.divergence import Limits
from aac_torch.errors import ConfigError
from aac_torch.monte_carlo import BatchSpec
from aac_torch.outputs.settings import OutputSettings
from aac_torch.plants.camera import PinholeCamera
from aac_torch.simulation import SolverSettings
from aac_torch.torch_settings import default_dtype

DTYPES = {"float64": torch.float64, "float32": torch.float32}


@dataclass
class Experiment:
    """Everything :func:`aac_torch.run` needs for one experiment: the closed loop, where its B runs start, the
    horizon, the solver and the settings of the outputs. :func:`build` makes one from a composed config; one made by
    hand takes every setting's default from its class.

    Parameters
    ----------
    system : ClosedLoop
        Plant, basis, cost, critic, actor, estimator and probe as one continuous-time system.
    x0 : torch.Tensor
        Initial states, (B, n).
    t_final : float
        Horizon (s).
    dt_sample : float
        Interval of the samples (s).
    solver, limits, batch, output
        The settings of the integration, of divergence, of the batch's draws and success, and of the run folder.
    camera : PinholeCamera or None
        The camera of an image-based experiment (pixels in the metrics and figures).
    dtype : torch.dtype
        The default dtype while the experiment is built and run (torch's own is restored after).
    config : DictConfig or None
        The composed config it was built from, written beside its outputs.
    """

    system: ClosedLoop
    x0: torch.Tensor
    t_final: float
    dt_sample: float
    solver: SolverSettings = field(default_factory=SolverSettings)
    limits: Limits = field(default_factory=Limits)
    batch: BatchSpec = field(default_factory=BatchSpec)
    output: OutputSettings = field(default_factory=OutputSettings)
    camera: PinholeCamera | None = None
    dtype: torch.dtype = torch.float64
    config: DictConfig | None = None

    def __post_init__(self):
        if isinstance(self.t_final, bool) or not isinstance(self.t_final, (int, float)) \
                or not 0 < self.t_final < math.inf:
            raise ConfigError("t_final", "a positive, finite horizon in seconds", self.t_final)
        if isinstance(self.dt_sample, bool) or not isinstance(self.dt_sample, (int, float)) \
                or not 0 < self.dt_sample <= self.t_final:
            raise ConfigError("dt_sample", f"a sampling interval in (0, t_final = {self.t_final}]", self.dt_sample)

    @property
    def state_numbers(self) -> int:
        """How many numbers the batched ODE state holds (what torch's thread count should scale with)."""
        return self.x0.shape[0] * self.system.state_size


def build_node(cfg: DictConfig, key: str, **kwargs: Any) -> Any:
    """hydra.utils.instantiate on the node at (dotted) ``key``, turning the failures a user can cause into a
    ConfigError on that key."""
    node = OmegaConf.select(cfg, key)
    if node is None or "_target_" not in node:
        raise ConfigError(key, "a config node with a _target_", None if node is None else OmegaConf.to_container(node))
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as error:
        cause = error.__cause__
        if isinstance(cause, ConfigError):
            # on the module's own argument, so on key.<argument>; but an argument injected here that the node does
            # not hold comes from elsewhere and keeps its name (the critic's basis is the node ``basis``; the cost's
            # Q, built from cost.Q, is the node's own)
            argument = cause.key.split(".", 1)[0]
            injected = argument in kwargs and argument not in node
            raise (cause if injected else cause.within(key)) from None
        if isinstance(cause, TypeError):  # an unknown or missing argument of the target
            raise ConfigError(key, f"arguments accepted by {node._target_}", str(cause).split(": ", 1)[-1]) from None
        raise ConfigError(key, "an importable _target_ and valid arguments", str(error).splitlines()[0]) from None


def _container(value: Any) -> Any:
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


def _state(cfg: DictConfig, key: str, size: int, camera: PinholeCamera | None) -> torch.Tensor:
    """x0 or x_d: given directly, or as image points in pixels (``<key>_pixels``) through the camera."""
    pixels = cfg.get(f"{key}_pixels")
    if pixels is None:
        return _vector(cfg, key, size)
    if cfg.get(key) is not None:
        raise ConfigError(key, f"null when {key}_pixels is given (one of the two)", _container(cfg.get(key)))
    if camera is None:
        raise ConfigError("camera", f"a camera model to read {key}_pixels", None)
    try:
        points = torch.as_tensor(_container(pixels), dtype=torch.get_default_dtype())
    except (TypeError, ValueError):
        points = torch.empty(0)
    if points.shape != (size // 2, 2):
        raise ConfigError(f"{key}_pixels", f"{size // 2} points as [u, v] pixel pairs", _container(pixels))
    outside = ~camera.inside_image(points)
    if outside.any():
        raise ConfigError(f"{key}_pixels", f"points inside the {camera.image_size[0]:g} x {camera.image_size[1]:g} "
                          "image", points[outside].tolist())
    return camera.features_from_pixels(points)


def build_settings(cls: type, cfg: DictConfig, key: str) -> Any:
    """The settings object of the node at ``key`` (a dataclass such as SolverSettings), its errors on that key."""
    values = _container(OmegaConf.select(cfg, key)) or {}
    if not isinstance(values, dict):
        raise ConfigError(key, f"a config node of {cls.__name__}'s keys", values)
    try:
        return cls(**values)
    except ConfigError as error:
        raise error.within(key) from None
    except TypeError as error:  # an unknown key of a node without a schema (a user's own option)
        known = [item.name for item in fields(cls)]
        raise ConfigError(key, f"keys among {known}", str(error).split(": ", 1)[-1]) from None


def _integer(cfg: DictConfig, key: str, minimum: int | None = None) -> int:
    value = OmegaConf.select(cfg, key)
    if isinstance(value, bool) or not isinstance(value, int) or (minimum is not None and value < minimum):
        expected = "an integer" + ("" if minimum is None else f" >= {minimum}")
        raise ConfigError(key, expected, value)
    return value


def _vector(cfg: DictConfig, key: str, size: int) -> torch.Tensor:
    value = OmegaConf.select(cfg, key)
    try:
        vector = torch.as_tensor(_container(value), dtype=torch.get_default_dtype())
    except (TypeError, ValueError):
        raise ConfigError(key, f"a list of {size} numbers", value) from None
    if vector.shape != (size,) or not torch.isfinite(vector).all():
        raise ConfigError(key, f"a list of {size} finite numbers (the plant has {size} states)", _container(value))
    return vector


def _device(cfg: DictConfig) -> torch.device:
    try:
        device = torch.device(cfg.device)
    except (RuntimeError, TypeError):
        raise ConfigError("device", "cpu, cuda or cuda:<index>", cfg.device) from None
    if device.type == "cuda" and not (torch.cuda.is_available()
                                      and (device.index or 0) < torch.cuda.device_count()):
        raise ConfigError("device", "cpu, or a cuda device that this machine has", cfg.device)
    if device.type not in ("cpu", "cuda"):
        raise ConfigError("device", "cpu, cuda or cuda:<index>", cfg.device)
    return device


def _check_in_the_loop(system: ClosedLoop, x0: torch.Tensor) -> None:
    """The probe and the policy evaluated once at t = 0, so that what they can check only against the plant (its
    inputs, its kind) fails here, on their config keys, and not in the first step of the run."""
    t = x0.new_zeros(())
    try:
        system.probe(t, 1, system.plant.m)
    except ConfigError as error:
        raise error.within("probing") from None
    if system.policy is None:
        return
    try:
        system.policy(t, x0, x0 - system.x_desired, system.plant.initial_hidden(x0), system.plant)
    except ConfigError as error:
        raise error.within("controller.policy") from None
    except TypeError as error:  # e.g. a baseline for another kind of plant
        raise ConfigError("controller.policy", "a policy for this plant", str(error)) from None


def build(cfg: DictConfig) -> Experiment:
    """Every object of one experiment, from a composed config (:func:`aac_torch.compose`).

    Leaves torch's global state as it found it: the default dtype is ``cfg.dtype`` only while building, every random
    draw uses a generator of its own (seeded from ``seed`` and ``batch.seed``), and the thread count is the CLI's.
    A value that cannot be used raises a :class:`ConfigError` on its config key.
    """
    if cfg.dtype not in DTYPES:
        raise ConfigError("dtype", f"one of {list(DTYPES)}", cfg.dtype)
    dtype = DTYPES[cfg.dtype]
    with default_dtype(dtype):
        return _build(cfg, dtype)


def _build(cfg: DictConfig, dtype: torch.dtype) -> Experiment:
    _integer(cfg, "seed")
    batch = build_settings(BatchSpec, cfg, "batch")
    device = _device(cfg)
    plant = build_node(cfg, "plant")
    basis = build_node(cfg, "basis", n_inputs=plant.n)
    # Q(xbar) from a user's node: a class (e.g. an nn.Module) is built with its keys, a function is bound to them
    state_cost, built = OmegaConf.select(cfg, "cost.Q"), {}
    if OmegaConf.is_dict(state_cost) and "_target_" in state_cost:
        try:
            function = not isinstance(get_object(state_cost._target_), type)
        except Exception:  # noqa: BLE001 - build_node names the key of a bad _target_
            function = False
        built["Q"] = build_node(cfg, "cost.Q", _partial_=function)
    cost = build_node(cfg, "cost", n=plant.n, m=plant.m, **built)
    critic = build_node(cfg, "critic", basis=basis)
    actor = build_node(cfg, "actor", basis=basis, R=cost.R)
    estimator = build_node(cfg, "estimator", n_params=plant.p)
    probe = build_node(cfg, "probing")
    policy = build_node(cfg, "controller.policy") if cfg.controller.get("policy") is not None else None
    camera = build_node(cfg, "camera") if cfg.get("camera") is not None else None
    x0 = _state(cfg, "x0", plant.n, camera)
    x_d = _state(cfg, "x_d", plant.n, camera)
    system = ClosedLoop(plant, basis, cost, critic, actor, estimator, probe, x_d, policy=policy)
    _check_in_the_loop(system, x0[None])
    try:  # the spread and the theta ranges meet the plant's sizes here
        batch_x0, batch_theta = batch.draw(x0, plant.theta_true)
    except ConfigError as error:
        raise error.within("batch") from None
    if batch_theta is not None:
        plant.set_theta_true(batch_theta)
    return Experiment(system=system.to(device), x0=batch_x0.to(device), t_final=cfg.t_final,
                      dt_sample=cfg.dt_sample, solver=build_settings(SolverSettings, cfg, "solver"),
                      limits=build_settings(Limits, cfg, "limits"), batch=batch,
                      output=build_settings(OutputSettings, cfg, "output"), camera=camera, dtype=dtype, config=cfg)
