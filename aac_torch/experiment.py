"""From a composed config to the objects of one experiment, and the run itself: build -> simulate -> write.

Knows the config layout but not Hydra's runtime: `cli.py` hands it a config and an output folder.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import torch
from hydra.errors import InstantiationException
from hydra.utils import get_object, instantiate
from omegaconf import DictConfig, OmegaConf

from aac_torch.closed_loop import ClosedLoop
from aac_torch.divergence import Limits
from aac_torch.errors import ConfigError
from aac_torch.metrics import run_metrics
from aac_torch.monte_carlo import BatchSpec
from aac_torch.outputs.figures import write_figures
from aac_torch.outputs.records import write_metrics, write_trajectory
from aac_torch.outputs.tensorboard import TensorBoardLogger
from aac_torch.plants.camera import PinholeCamera
from aac_torch.simulation import SimulationResult, SolverSettings, simulate

log = logging.getLogger(__name__)

DTYPES = {"float64": torch.float64, "float32": torch.float32}
DEFAULT_THREADS = torch.get_num_threads()  # torch's own choice, before any run changes it
AUTO_THREADS_STATE = 16384  # threads: auto uses all of torch's threads for a batched state of at least this many numbers


@dataclass
class Experiment:
    system: ClosedLoop
    x0: torch.Tensor  # (B, n)
    t_final: float
    dt_sample: float
    solver: SolverSettings
    camera: PinholeCamera | None = None
    limits: Limits = Limits()
    batch: BatchSpec = field(default_factory=BatchSpec)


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
            raise cause from None
        if isinstance(cause, TypeError):  # an unknown or missing argument of the target
            raise ConfigError(key, f"arguments accepted by {node._target_}", str(cause).split(": ", 1)[-1]) from None
        raise ConfigError(key, "an importable _target_ and valid arguments", str(error).splitlines()[0]) from None


def _container(value: Any) -> Any:
    return OmegaConf.to_container(value) if OmegaConf.is_config(value) else value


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


def _batch(node: DictConfig) -> BatchSpec:
    """The ``batch`` node as a :class:`BatchSpec` (which checks its values)."""
    success = node.get("success") or {}
    return BatchSpec(size=node.get("size", 1), seed=node.get("seed", 0), nominal_first=node.get("nominal_first", True),
                     x0=node.get("x0", "box"), spread=_container(node.get("spread", 0.1)),
                     theta=_container(node.get("theta")), success_metric=success.get("metric", "final_state_error"),
                     success_tolerance=success.get("tolerance", 0.1))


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


def _limits(cfg: DictConfig) -> Limits:
    known = Limits.__dataclass_fields__
    for key, value in cfg.limits.items():
        if key not in known:
            raise ConfigError(f"limits.{key}", f"a key among {list(known)}", key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"limits.{key}", "a number", value)
    return Limits(**{key: float(value) for key, value in cfg.limits.items()})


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


def _set_threads(cfg: DictConfig, state_size: int) -> None:
    """torch's intra-op threads: ``threads`` if a number (0: torch's default), or ``auto``: one thread for a state of
    fewer than AUTO_THREADS_STATE numbers, where the ops are too small for threads to pay (the WMR paper run: 1.29 s
    with one, 1.37 s with two on 2 idle cores), and all of torch's for a large batch (the 1024-run WMR batch, 55k
    numbers: 12.7 -> 10.5 s; the 256-run IBVS batch, 353k: 21.3 -> 15.6 s)."""
    threads = cfg.get("threads")
    if threads == "auto":
        threads = 1 if state_size < AUTO_THREADS_STATE else 0
    elif isinstance(threads, bool) or not isinstance(threads, int) or threads < 0:
        raise ConfigError("threads", "auto or an integer >= 0", threads)
    torch.set_num_threads(threads or DEFAULT_THREADS)


def build(cfg: DictConfig) -> Experiment:
    """Every object of one run, from the composed config."""
    if cfg.dtype not in DTYPES:
        raise ConfigError("dtype", f"one of {list(DTYPES)}", cfg.dtype)
    torch.set_default_dtype(DTYPES[cfg.dtype])
    torch.manual_seed(_integer(cfg, "seed"))
    batch = _batch(cfg.batch)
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
    solver = SolverSettings(method=cfg.solver.method, rtol=float(cfg.solver.rtol), atol=float(cfg.solver.atol),
                            options=OmegaConf.to_container(cfg.solver.options) if cfg.solver.options else {},
                            continued=cfg.solver.get("continued", True), compile=cfg.solver.get("compile", False))
    system = ClosedLoop(plant, basis, cost, critic, actor, estimator, probe, x_d, policy=policy)
    _set_threads(cfg, batch.size * system.state_size)
    batch_x0, batch_theta = batch.draw(x0, plant.theta_true)
    if batch_theta is not None:
        plant.set_theta_true(batch_theta)
    return Experiment(system=system.to(device), x0=batch_x0.to(device), t_final=float(cfg.t_final),
                      dt_sample=float(cfg.dt_sample), solver=solver, camera=camera,
                      limits=_limits(cfg), batch=batch)


def run(cfg: DictConfig, output_dir: Path, progress: Any = None,
        overrides: Mapping[str, Any] | None = None) -> tuple[dict, SimulationResult]:
    """Build, simulate while logging to TensorBoard, then write metrics.json, trajectory.npz and figures/.
    ``overrides`` (key -> value: the run's command-line overrides) go with the final metrics to TensorBoard HParams."""
    experiment = build(cfg)
    output_dir.mkdir(parents=True, exist_ok=True)
    callbacks = []
    tensorboard = None
    if cfg.output.tensorboard:
        tensorboard = TensorBoardLogger(output_dir / "tb", every=_integer(cfg, "output.tb_every", minimum=1),
                                        histogram_every=_integer(cfg, "output.histogram_every", minimum=1))
        tensorboard.add_config(OmegaConf.to_yaml(cfg, resolve=True))
        callbacks.append(tensorboard)
    try:
        result = simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                          experiment.solver, callbacks=callbacks, progress=progress, limits=experiment.limits,
                          max_samples=_integer(cfg, "output.max_samples", minimum=3))
        metrics = run_metrics(result, experiment.system, experiment.camera, experiment.batch)
        write_metrics(output_dir / "metrics.json", metrics)
        if tensorboard is not None:
            tensorboard.add_hparams(overrides or {}, metrics)
    finally:
        if tensorboard is not None:
            tensorboard.close()
    if result.samples:
        write_trajectory(output_dir / "trajectory.npz", result.samples)
        if cfg.output.figures:
            write_figures(output_dir / "figures", result.samples, experiment.system, experiment.camera)
    return metrics, result
