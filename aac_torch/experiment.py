"""From a composed config to the objects of one experiment: :func:`build` -> :class:`Experiment`.

Knows the config layout but neither Hydra's runtime nor files: :func:`aac_torch.run` runs what it builds. The config
keys are known here only: each module raises on its own argument names, and :func:`build_node` adds the key.
"""

from __future__ import annotations

import inspect
import logging
import math
import re
from dataclasses import dataclass, field, fields
from typing import Any, Callable

import torch
from hydra.errors import InstantiationException
from hydra.utils import get_object, instantiate
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigAttributeError, ConfigKeyError

from aac_torch import memory
from aac_torch.bases.base import Basis
from aac_torch.bases.polynomial import PolynomialBasis
from aac_torch.closed_loop import ClosedLoop, check_output, check_probe, on_grid
from aac_torch.divergence import Limits
from aac_torch.config_schema import check_flags
from aac_torch.config_values import as_numbers
from aac_torch.errors import ConfigError, check_seed, dtype_name
from aac_torch.grid import Grid, apply_grid
from aac_torch.learning.critic import check_vanishes_at_goal
from aac_torch.learning.extrapolation import BellmanExtrapolation, ExtrapolationPoints
from aac_torch.evaluation import EvaluateSettings
from aac_torch.monte_carlo import BatchSpec
from aac_torch.objective import Objective
from aac_torch.optimal import OptimalSettings
from aac_torch.outputs.settings import OutputSettings
from aac_torch.perturbations import Actuator, Signal
from aac_torch.plants.base import DriftFreePlant
from aac_torch.plants.camera import PinholeCamera
from aac_torch.simulation import FIXED_STEP_SOLVERS, MAX_SAMPLE_TIMES, SolverSettings, check_finest, is_adaptive
from aac_torch.torch_settings import default_dtype

DTYPES = {"float64": torch.float64, "float32": torch.float32}

# The run's memory, estimated before its batch exists (memory.require refuses what cannot fit). The solver holds
# about this many copies of the batch's state at once: the 13 stages of an 8th-order Dormand-Prince step (dopri5
# has 7), the state, its error estimate and interpolation, the laws' temporaries and the window's kept ends
SOLVER_STATE_COPIES = 24
# the kept samples exist twice at the end of a run: the store's chunks and their concatenation for the outputs
KEPT_SAMPLE_COPIES = 2


# each field of an Experiment that has a class, and what is expected there
_FIELD_KINDS = [("system", ClosedLoop, "a ClosedLoop"), ("x0", torch.Tensor, "a tensor of initial states (B, n)"),
                ("solver", SolverSettings, "a SolverSettings"), ("limits", Limits, "a Limits"),
                ("batch", BatchSpec, "a BatchSpec"), ("output", OutputSettings, "an OutputSettings"),
                ("evaluate", EvaluateSettings, "an EvaluateSettings"),
                ("optimal", OptimalSettings, "an OptimalSettings"),
                ("camera", (PinholeCamera, type(None)), "a PinholeCamera, or None"),
                ("dtype", torch.dtype, "a torch.dtype"), ("config", (DictConfig, type(None)), "a DictConfig, or None"),
                ("grid", (Grid, type(None)), "a Grid, or None")]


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
    evaluate, optimal
        The rollouts of the learned policy and the optimal-control solve after the run (docs/optimality.md).
    camera : PinholeCamera or None
        The camera of an image-based experiment (pixels in the metrics and figures).
    dtype : torch.dtype
        The default dtype while the experiment is built and run (torch's own is restored after).
    config : DictConfig or None
        The composed config it was built from, written beside its outputs.
    grid : Grid or None
        The grid whose points the runs are (``batch.grid``, :func:`aac_torch.grid.apply_grid`): grid.csv and the
        maps; None for any other batch.
    """

    system: ClosedLoop
    x0: torch.Tensor
    t_final: float
    dt_sample: float
    solver: SolverSettings = field(default_factory=SolverSettings)
    limits: Limits = field(default_factory=Limits)
    batch: BatchSpec = field(default_factory=BatchSpec)
    output: OutputSettings = field(default_factory=OutputSettings)
    evaluate: EvaluateSettings = field(default_factory=EvaluateSettings)
    optimal: OptimalSettings = field(default_factory=OptimalSettings)
    camera: PinholeCamera | None = None
    dtype: torch.dtype = torch.float64
    config: DictConfig | None = None
    grid: Grid | None = None

    def __post_init__(self):
        for name, kind, what in _FIELD_KINDS:  # a wrong one had failed deep inside the run (output=None)
            value = getattr(self, name)
            if not isinstance(value, kind):
                raise ConfigError(name, what, type(value).__name__)
        check_horizon(self.t_final, self.dt_sample, self.system.estimator.dt_stack)
        step = (self.solver.options or {}).get("step_size")
        if self.solver.method in FIXED_STEP_SOLVERS and not self.t_final / MAX_SAMPLE_TIMES <= step <= self.t_final:
            raise ConfigError("solver.options.step_size", f"a step in [t_final / {MAX_SAMPLE_TIMES:.0e}, t_final] = "
                              f"[{self.t_final / MAX_SAMPLE_TIMES:.3g}, {self.t_final:g}] s", step)
        # below a tenth of the dtype's resolution the error estimates are rounding, and the steps shrink with the
        # tolerance instead: dopri8's 1e-9 in float32 took 157k evaluations for 0.3 s of WMR, 1e-7 took 2137
        # and dopri5's 1e-7 311 (float64: 343)
        resolution, name = torch.finfo(self.dtype).eps, dtype_name(self.dtype)
        if is_adaptive(self.solver.method) and self.solver.rtol < resolution / 10:
            wider = ", or dtype=float64" if self.dtype != torch.float64 else ""
            raise ConfigError("solver.rtol", f"a relative tolerance of at least {resolution / 10:.2g} (a tenth of "
                              f"{name}'s resolution, {resolution:.2g}){wider}", self.solver.rtol)
        # the error norm squares error / (atol + rtol |y|): below sqrt(tiny) an error on a part at 0 overflows it, and
        # the run stalled at its first step as "non-finite" (solver.atol=1e-300)
        smallest = math.sqrt(torch.finfo(self.dtype).tiny)
        if is_adaptive(self.solver.method) and self.solver.atol < smallest:
            raise ConfigError("solver.atol", f"an absolute tolerance of at least {smallest:.2g} (the error norm "
                              f"squares error / atol: {name} overflows below it)", self.solver.atol)

    @property
    def state_numbers(self) -> int:
        """How many numbers the batched ODE state holds (what torch's thread count should scale with)."""
        return self.x0.shape[0] * self.system.state_size


def check_horizon(t_final: object, dt_sample: object, dt_stack: float | None = None) -> None:
    """Raise a ConfigError on ``t_final`` or ``dt_sample`` (or ``estimator.dt_stack``) unless the horizon is
    positive and finite and its grids of sample times (and of the history stack's segments) have between one and
    :data:`MAX_SAMPLE_TIMES` points, no finer than ``simulation.MIN_DT_SAMPLE``: a grid of 10^13 times would allocate or
    loop for ever."""
    if isinstance(t_final, bool) or not isinstance(t_final, (int, float)) or not 0 < t_final < math.inf:
        raise ConfigError("t_final", "a positive, finite horizon in seconds", t_final)
    if isinstance(dt_sample, bool) or not isinstance(dt_sample, (int, float)) or not 0 < dt_sample <= t_final:
        raise ConfigError("dt_sample", f"a sampling interval in (0, t_final = {t_final}]", dt_sample)
    if not on_grid(t_final, dt_sample):  # the samples stopped short of t_final, and the metrics with them
        raise ConfigError("dt_sample", f"a sampling interval that divides t_final = {t_final:g} s (the last sample, "
                          "where metrics.json's figures are taken, is at t_final)", dt_sample)
    check_finest(t_final, dt_sample)
    if dt_stack is not None and t_final / dt_stack > MAX_SAMPLE_TIMES:
        raise ConfigError("estimator.dt_stack", f"a stack interval of at least {t_final / MAX_SAMPLE_TIMES:.3g} s "
                          f"(at most {MAX_SAMPLE_TIMES:.0e} segments in t_final = {t_final:g} s)", dt_stack)


def _first_line(error: BaseException) -> str:
    """An exception as one line: its type and the first line of its message."""
    lines = str(error).strip().splitlines()
    return f"{type(error).__name__}: {lines[0]}" if lines else type(error).__name__


def _innermost(error: BaseException) -> BaseException:
    """The exception under hydra's chain of InstantiationExceptions (one per nested _target_)."""
    while isinstance(error, InstantiationException) and error.__cause__ is not None:
        error = error.__cause__
    return error


# the words of Python's TypeError for arguments that do not bind (a signature of **kwargs binds anything)
_ARGUMENT_ERROR = re.compile(r"unexpected keyword argument|missing \d+ required|takes \d+ positional|"
                             r"takes no arguments|multiple values for argument")


def _object(target: str) -> Any:
    """``hydra.utils.get_object(target)`` without its ERROR log of a target that does not import: three lines on
    stderr before the one-line error that the builder gives (cost.Q={_target_:bogus.x})."""
    logger = logging.getLogger("hydra.utils")
    disabled, logger.disabled = logger.disabled, True
    try:
        return get_object(target)
    finally:
        logger.disabled = disabled


def _binds(target: str, node: DictConfig, kwargs: dict) -> bool:
    """Whether the node's keys and ``kwargs`` bind to the signature of ``target`` (else a TypeError raised while
    calling it is about its arguments, not from inside it)."""
    try:
        function = _object(target)
        keys = {key for key in node if not str(key).startswith("_")} | set(kwargs)
        inspect.signature(function).bind(**{key: None for key in keys})
    except TypeError:
        return False
    except Exception:  # noqa: BLE001 - no signature to read (a builtin): keep the TypeError's own words
        return False
    return True


def build_node(cfg: DictConfig, key: str, **kwargs: Any) -> Any:
    """hydra.utils.instantiate on the node at (dotted) ``key``, turning the failures a user can cause into a
    ConfigError on that key: a ``_target_`` that cannot be imported on ``key._target_`` (with the import's reason),
    a module's own ConfigError on ``key.<argument>``, any other exception of the target's constructor on ``key``
    with its type and first line."""
    node = OmegaConf.select(cfg, key)
    if not OmegaConf.is_dict(node) or "_target_" not in node:  # null, a number, a string, or a node without one
        raise ConfigError(key, "a config node with a _target_",
                          OmegaConf.to_container(node) if OmegaConf.is_config(node) else node)
    check_flags(node, key)
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as error:
        cause = _innermost(error)
        if isinstance(cause, ConfigError):
            # on the module's own argument, so on key.<argument>; but an argument injected here that the node does
            # not hold comes from elsewhere and keeps its name (the critic's basis is the node ``basis``; the cost's
            # Q, built from cost.Q, is the node's own)
            argument = cause.key.split(".", 1)[0]
            injected = argument in kwargs and argument not in node
            raise (cause if injected else cause.within(key)) from None
        message = str(error).strip()
        if message.startswith("Error locating target") or message.startswith("Expected a callable target"):
            if cause is error:
                reason = "it is not callable"
            else:  # hydra's ImportError: "Error loading 'x':", then the import's error and a hint, one a line
                reason = " ".join(line.strip() for line in str(cause).strip().splitlines()[1:]) or _first_line(cause)
            raise ConfigError(f"{key}._target_", f"an importable _target_, module.Name ({reason})",
                              node._target_) from None
        if cause is error:  # hydra's own complaint, no exception under it
            raise ConfigError(key, "a node hydra can instantiate", message.splitlines()[0]) from None
        arguments = isinstance(cause, TypeError) and (_ARGUMENT_ERROR.search(str(cause)) is not None
                                                      or not _binds(node._target_, node, kwargs))
        if arguments:  # an unknown or missing argument of the target
            raise ConfigError(key, f"arguments accepted by {node._target_}", str(cause).split(": ", 1)[-1]) from None
        raise ConfigError(key, f"arguments {node._target_} can be built with (its constructor raised)",
                          _first_line(cause)) from None


def _contract(key: str, node: DictConfig | None, check: Callable[[], None]) -> None:
    """Run a built object's contract ``check``: its ConfigError, on the name of one of its attributes or methods,
    goes on ``key.<name>`` where the node holds that name (a size given in the config), else on ``key._target_``
    (the user's class breaks its contract), naming what broke."""
    try:
        check()
    except ConfigError as error:
        name = error.key.split(".", 1)[0]
        if node is not None and name in node:
            raise error.within(key) from None
        raise ConfigError(f"{key}._target_", f"{name}: {error.expected}", error.got) from None


def _instance_of(value: Any, cls: type, key: str, what: str) -> None:
    if not isinstance(value, cls):
        node_target = type(value).__module__ + "." + type(value).__qualname__
        raise ConfigError(f"{key}._target_", f"{what} (a subclass of {cls.__module__}.{cls.__qualname__})",
                          node_target)


def _container(value: Any) -> Any:
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


def _state(cfg: DictConfig, key: str, plant: DriftFreePlant, camera: PinholeCamera | None) -> torch.Tensor:
    """x0 or x_d: given directly, or as image points in pixels (``<key>_pixels``) through the camera."""
    pixels, size = cfg.get(f"{key}_pixels"), plant.n
    if pixels is None:
        return _vector(cfg, key, size)
    if cfg.get(key) is not None:
        raise ConfigError(key, f"null when {key}_pixels is given (one of the two)", _container(cfg.get(key)))
    if camera is None:
        raise ConfigError("camera", f"a camera model to read {key}_pixels", None)
    points = as_numbers(_container(pixels))
    points = torch.empty(0) if points is None else points
    if points.shape != (size // 2, 2):
        if not hasattr(plant, "interaction"):  # experiment=ibvs_paper plant=wmr, say: no image points for its states
            raise ConfigError(f"{key}_pixels", f"null for a plant that is not an image-based visual servo (give "
                              f"{key}, its {size} states)", _container(pixels))
        raise ConfigError(f"{key}_pixels", f"{size // 2} points as [u, v] pixel pairs", _container(pixels))
    outside = ~camera.inside_image(points)
    if outside.any():
        raise ConfigError(f"{key}_pixels", f"points inside the {camera.image_size[0]:g} x {camera.image_size[1]:g} "
                          "image", points[outside].tolist())
    return camera.features_from_pixels(points)


def build_settings(cls: type, cfg: DictConfig, key: str) -> Any:
    """The settings object of the node at ``key`` (a dataclass such as SolverSettings), its errors on that key."""
    node = OmegaConf.select(cfg, key)
    check_flags(node, key)
    values = _container(node) or {}
    if not isinstance(values, dict):
        raise ConfigError(key, f"a config node of {cls.__name__}'s keys", values)
    try:
        return cls(**values)
    except ConfigError as error:
        raise error.within(key) from None
    except TypeError as error:  # an unknown key of a node without a schema (a user's own option)
        known = [item.name for item in fields(cls)]
        raise ConfigError(key, f"keys among {known}", str(error).split(": ", 1)[-1]) from None


def _vector(cfg: DictConfig, key: str, size: int) -> torch.Tensor:
    value = OmegaConf.select(cfg, key)
    vector = as_numbers(_container(value))
    if vector is None:
        raise ConfigError(key, f"a list of {size} numbers", _container(value))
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


def _function_node(cfg: DictConfig, key: str) -> Any:
    """The object of a node with a ``_target_`` at ``key`` (cost.Q, cost.optimal_value): a class is built with the
    node's keys, a function bound to them (``_partial_``), to be called later with xbar."""
    node = OmegaConf.select(cfg, key)
    try:
        function = not isinstance(_object(node._target_), type)
    except Exception:  # noqa: BLE001 - build_node names the key of a bad (or missing) _target_
        function = False
    return build_node(cfg, key, _partial_=function)


def _check_in_the_loop(system: ClosedLoop, x0: torch.Tensor) -> None:
    """The probe and the policy evaluated at t = 0 on the initial states x0 (B, n), so that what they can check only
    against the plant (its inputs, its kind) fails here, on their config keys, and not in the first step of the run:
    each must give a finite (B, m), the probe for a 0-d t and for one time per row (B,) alike."""
    t, batch, m = x0.new_zeros(()), x0.shape[0], system.plant.m
    check_probe(system.probe, x0, m, "probing")
    with torch.no_grad():
        if system.policy is None:
            return
        check_plant = getattr(system.policy, "check_plant", None)
        if check_plant is not None:  # a baseline for one kind of plant says which, before it is evaluated
            try:
                check_plant(system.plant)
            except ConfigError as error:
                raise ConfigError("controller.policy", error.expected, error.got) from None
        try:
            u = system.policy(t, x0, x0 - system.x_desired, system.plant.initial_hidden(x0), system.plant)
        except ConfigError as error:
            raise error.within("controller.policy") from None
        except Exception as error:  # noqa: BLE001 - e.g. a baseline for another kind of plant, or a user's bug
            raise ConfigError("controller.policy", "a policy forward(t, x, xbar, hidden, plant) -> (B, m) for "
                              "this plant", _first_line(error)) from None
        check_output(u, (batch, m), "controller.policy", f"a control of shape (B, m) = {(batch, m)} at t = 0, finite")


def _check_value_basis(node: DictConfig, basis: Basis) -> None:
    """The critic's check that the features vanish with their Jacobian at the goal (:func:`check_vanishes_at_goal`),
    on the key that sets the polynomial basis's features: its ``terms``, or its ``degrees`` (a term of degree 0 or 1
    never vanishes so); on ``basis`` for any other."""
    try:
        check_vanishes_at_goal(basis)
    except ConfigError as error:
        key = "basis"
        if isinstance(basis, PolynomialBasis):
            key = "basis.terms" if node.get("terms") is not None else "basis.degrees"
        raise ConfigError(key, error.expected, error.got) from None


def _check_extrapolation(system: ClosedLoop, x0: torch.Tensor, key: str, value: Any) -> None:
    """The extrapolation's Bellman errors, regressors and excitation at its points, at the initial states x0 (B, n):
    finite, or a ConfigError on ``key`` and its ``value`` (points so far out that the basis overflows there, e.g. a
    radius of 1e100, had failed the first sample with a LinAlgError)."""
    with torch.no_grad():
        state = system.initial_state(x0)
        points = system.point_signals(state)
        excitation = system.extrapolation.excitation(points)
    if not (torch.isfinite(points.omega).all() and torch.isfinite(points.delta).all()
            and torch.isfinite(excitation).all()):
        raise ConfigError(key, "extrapolation points at which the Bellman error, its regressor omega and their "
                          "excitation are finite at the start (they overflow there: points nearer the goal)", value)


def _build_around(cfg: DictConfig, key: str, **built: Any) -> Any:
    """:func:`build_node` on ``key`` with some of its child nodes already built (``built``: name -> object): they
    replace those nodes, which an object cannot merge into when the node is typed."""
    own = OmegaConf.to_container(OmegaConf.select(cfg, key), resolve=True)
    for name in built:
        own.pop(name, None)
    return build_node(OmegaConf.create({key: own}), key, **built)


def _accepted(cfg: DictConfig, key: str, offered: dict[str, Any]) -> dict[str, Any]:
    """The arguments of ``offered`` that the node's ``_target_`` names (all of them for a **kwargs signature, or
    where the target cannot be read: build_node then names what is wrong)."""
    try:
        parameters = inspect.signature(_object(OmegaConf.select(cfg, key)._target_)).parameters
    except Exception:  # noqa: BLE001 - a bad _target_ is build_node's to name
        return offered
    if any(p.kind is p.VAR_KEYWORD for p in parameters.values()):
        return offered
    return {name: value for name, value in offered.items() if name in parameters}


def _signal(cfg: DictConfig, key: str, size: int, batch_size: int, stream: str) -> Signal:
    """The signal at ``key``, built with its ``size`` and, where it takes them, the batch's size and the name of its
    stream of draws; checked to give a finite (B, size) at t = 0."""
    signal = build_node(cfg, key, **_accepted(cfg, key, {"size": size, "batch_size": batch_size, "stream": stream}))
    _instance_of(signal, Signal, key, "a signal")
    node = OmegaConf.select(cfg, key)
    _contract(key, node, lambda: signal.check_contract(torch.zeros(()), batch_size))
    return signal


def _perturbations(cfg: DictConfig, plant: DriftFreePlant, batch_size: int) -> dict[str, Any]:
    """The disturbance, measurement noise and actuator of the config (each None for its ``none``)."""
    built: dict[str, Any] = {"disturbance": None, "measurement": None, "actuator": None}
    node = OmegaConf.select(cfg, "disturbance")
    if node is not None and "_target_" in node:
        size = plant.n if node.get("channel") == "state" else plant.m
        signal = _signal(cfg, "disturbance.signal", size, batch_size, "disturbance")
        built["disturbance"] = _build_around(cfg, "disturbance", signal=signal)
    node = OmegaConf.select(cfg, "measurement")
    if node is not None and "_target_" in node:
        built["measurement"] = _signal(cfg, "measurement", plant.n, batch_size, "measurement")
    node = OmegaConf.select(cfg, "actuator")
    if node is not None and "_target_" in node:
        built["actuator"] = build_node(cfg, "actuator", m=plant.m)
        _instance_of(built["actuator"], Actuator, "actuator", "an actuator")
    return built


def _extrapolation(cfg: DictConfig, plant: DriftFreePlant, basis: Basis, critic: Any, x0: torch.Tensor,
                   x_d: torch.Tensor) -> BellmanExtrapolation | None:
    """The laws of ``learning`` where the node has a ``_target_`` (learning=extrapolated), with its points built
    for the plant (``n``) and the nominal start (``reach`` = max_i |x0_i - x_d_i|); None for the paper's laws."""
    node = OmegaConf.select(cfg, "learning")
    if node is None or "_target_" not in node:
        return None
    points = build_node(cfg, "learning.points", n=plant.n, reach=float((x0 - x_d).abs().max()))
    _instance_of(points, ExtrapolationPoints, "learning.points", "extrapolation points")
    _contract("learning.points", node.points, lambda: points.check_contract(plant.n, x0.expand(2, plant.n), x_d))
    extrapolation = _build_around(cfg, "learning", points=points)
    _instance_of(extrapolation, BellmanExtrapolation, "learning", "Bellman-error extrapolation laws")
    try:
        extrapolation.check_critic(critic.c2, basis.n_features)
    except ConfigError as error:
        raise error.within("learning") from None
    return extrapolation


def _run_memory(system: ClosedLoop, x0: torch.Tensor, t_final: float, dt_sample: float,
                output: OutputSettings) -> dict[str, tuple[float, object]]:
    """One run's memory in bytes (a batch of B takes B times as much), in parts, each with the config key (and
    its value) that sizes it most:

    - ``basis``: the run's ODE state (``ClosedLoop.state_size`` numbers, N^2 of them Gamma's) times
      :data:`SOLVER_STATE_COPIES` and the laws' per-row temporaries (phi' and phi' g, again at each extrapolation
      point of ``learning=extrapolated``);
    - ``estimator.stack_size``: the history stack (a huge one was blamed on the basis);
    - ``dt_sample``: one history-stack segment's sample instants, which the solver returns and the samples'
      evaluation reads at once (a window keeps at least one segment whatever its cap);
    - ``output.max_samples`` (or ``dt_sample`` when the run has fewer sample times): the kept samples,
      :data:`KEPT_SAMPLE_COPIES` times (the store keeps at most ``max_samples``, decimating a longer run).

    Nothing is allocated: the sizes come from the plant, the basis, the estimator and one evaluation of the plant's
    own signals at x0 (1, n)."""
    plant, n_features, estimator = system.plant, system.basis.n_features, system.estimator
    bytes_per_number = torch.finfo(x0.dtype).bits // 8
    state = system.state_size
    stack = estimator.stack_size * (plant.n * plant.p + plant.n) + plant.p * plant.p
    temporaries = 4 * n_features * (plant.n + plant.m)
    if system.extrapolation is not None:  # the laws' temporaries again at every extrapolation point
        temporaries *= 1 + system.extrapolation.points.count
    with torch.no_grad():
        extra = sum(value[0].numel() for value in plant.extra_signals(x0, plant.initial_hidden(x0)).values())
    per_sample = 2 * plant.n + 3 * plant.m + 2 * n_features + 2 * plant.p + 4 + extra
    sample_times = int(t_final / dt_sample) + 1
    per_segment = int(min(estimator.dt_stack, t_final) / dt_sample) + 2 + len(estimator.sample_offsets())
    kept = min(sample_times, output.max_samples)
    kept_key, kept_got = ("output.max_samples", output.max_samples) if sample_times > output.max_samples \
        else ("dt_sample", dt_sample)
    parts = {"basis": ((state * SOLVER_STATE_COPIES + temporaries) * bytes_per_number, f"{n_features} features"),
             "estimator.stack_size": (stack * bytes_per_number, estimator.stack_size),
             "dt_sample": (per_segment * (state + per_sample + temporaries) * bytes_per_number, dt_sample)}
    kept_bytes = kept * per_sample * KEPT_SAMPLE_COPIES * bytes_per_number
    parts[kept_key] = (parts.get(kept_key, (0, None))[0] + kept_bytes, kept_got)
    return parts


def _require_memory(parts: dict[str, tuple[float, object]], batch_size: int, device: torch.device,
                    batch_key: tuple[str, object] | None = None) -> None:
    """Refuse a run whose estimated memory (:func:`_run_memory`, per run) exceeds what the device has: on
    ``batch.size`` (or ``batch_key``, the key and value that set the size: a grid's) where one run alone would fit,
    else on the key of one run's largest part."""
    per_run = sum(size for size, _ in parts.values())
    available = memory.available_bytes(device)
    if available is None or batch_size * per_run <= available:
        return
    if batch_size > 1 and per_run <= available:
        key, got = batch_key or ("batch.size", batch_size)
    else:
        key = max(parts, key=lambda part: parts[part][0])
        got = parts[key][1]
    memory.require(batch_size * per_run, key, got, device=device)


_PLAIN_INTERPOLATION = re.compile(r"^\$\{([\w.]+)\}$")  # ${theta_range}: another key's value, whole


def _set_on(cfg: DictConfig, key: str) -> str:
    """The key whose value ``key`` holds: ``key`` itself, or where its value is another key's whole
    (``batch.theta: ${theta_range}``), that key, followed through such links. For an error on what the value is,
    not on the key's being set (``batch.theta`` with a grid is one on batch.theta)."""
    seen = set()
    while key not in seen:
        seen.add(key)
        parent, _, name = key.rpartition(".")
        node = OmegaConf.select(cfg, parent) if parent else cfg
        if not OmegaConf.is_dict(node) or name not in node or not OmegaConf.is_interpolation(node, name):
            break
        link = _PLAIN_INTERPOLATION.match(str(OmegaConf.to_container(node, resolve=False)[name]))
        if link is None:
            break
        key = link.group(1)
    return key


def build(cfg: DictConfig) -> Experiment:
    """Every object of one experiment, from a composed config (:func:`aac_torch.compose`).

    Leaves torch's global state as it found it: the default dtype is ``cfg.dtype`` only while building, every random
    draw uses a generator of its own (seeded from ``seed`` and ``batch.seed``), and the thread count is the CLI's.
    A value that cannot be used raises a :class:`ConfigError` on its config key.
    """
    if not isinstance(cfg, DictConfig):
        raise ConfigError("cfg", "a composed config (aac.compose(...))", type(cfg).__name__)
    try:
        if cfg.dtype not in DTYPES:
            raise ConfigError("dtype", f"one of {list(DTYPES)}", cfg.dtype)
        dtype = DTYPES[cfg.dtype]
        with default_dtype(dtype):
            return _build(cfg, dtype)
    except (ConfigAttributeError, ConfigKeyError) as error:  # a key taken out of a composed config by hand
        raise ConfigError(error.full_key or str(error.key), "a value: the config has none (aac.compose gives every "
                          "key)") from None


def _build(cfg: DictConfig, dtype: torch.dtype) -> Experiment:
    check_seed(OmegaConf.select(cfg, "seed"))
    batch = build_settings(BatchSpec, cfg, "batch")
    device = _device(cfg)
    output = build_settings(OutputSettings, cfg, "output")
    evaluate = build_settings(EvaluateSettings, cfg, "evaluate")
    optimal = build_settings(OptimalSettings, cfg, "optimal")
    camera = build_node(cfg, "camera") if cfg.get("camera") is not None else None
    plant = build_node(cfg, "plant")
    _instance_of(plant, DriftFreePlant, "plant", "a plant")
    _contract("plant", cfg.plant, plant.check_sizes)
    x0 = _state(cfg, "x0", plant, camera)
    x_d = _state(cfg, "x_d", plant, camera)
    try:
        evaluate.starts(plant.n)
    except ConfigError as error:
        raise error.within("evaluate") from None
    # two rows: a method that drops or fixes the batch dimension shows
    rows = x0.expand(2, plant.n)
    _contract("plant", cfg.plant, lambda: plant.check_contract(rows))
    basis = build_node(cfg, "basis", n_inputs=plant.n)
    _instance_of(basis, Basis, "basis", "a basis of features")
    _contract("basis", cfg.basis, lambda: basis.check_contract(plant.n, rows - x_d))
    _check_value_basis(cfg.basis, basis)
    # Q and V* from a user's node: a class (e.g. an nn.Module) is built with its keys, a function is bound to them
    built = {key: _function_node(cfg, f"cost.{key}") for key in ("Q", "optimal_value")
             if OmegaConf.is_dict(OmegaConf.select(cfg, f"cost.{key}"))}
    cost = build_node(cfg, "cost", n=plant.n, m=plant.m, p=plant.p, **built)
    known = cost.optimal_value
    if isinstance(known, torch.Tensor) and known.shape != (basis.n_features,):
        raise ConfigError("cost.optimal_value", f"{basis.n_features} weights, one per feature of the basis, or a "
                          "function V*(xbar)", known.tolist())
    critic = build_node(cfg, "critic", basis=basis)
    actor = build_node(cfg, "actor", basis=basis, R=cost.R)
    estimator = build_node(cfg, "estimator", n_params=plant.p)
    probe = build_node(cfg, "probing")
    controller = OmegaConf.select(cfg, "controller")
    if not OmegaConf.is_dict(controller):  # a node of controller/'s options, or one edited by hand to something else
        raise ConfigError("controller", "a config node with policy and sample_period (controller=aac, e.g.)",
                          _container(controller))
    policy = build_node(cfg, "controller.policy") if controller.get("policy") is not None else None
    extrapolation = _extrapolation(cfg, plant, basis, critic, x0, x_d)
    perturbations = _perturbations(cfg, plant, batch.size)
    try:
        system = ClosedLoop(plant, basis, cost, critic, actor, estimator, probe, x_d, policy=policy,
                            extrapolation=extrapolation, **perturbations,
                            sample_period=controller.get("sample_period"))
    except ConfigError as error:  # its sample_period, the controller's; its parts' sizes are checked above already
        raise (error.within("controller") if error.key == "sample_period" else error) from None
    _check_in_the_loop(system, rows)
    if extrapolation is not None:
        points = cfg.learning.points
        _check_extrapolation(system, rows, *(("learning.points.radius", _container(points.radius))
                                             if "radius" in points else ("learning.points", _container(points))))
    t_final, dt_sample = cfg.t_final, cfg.dt_sample
    check_horizon(t_final, dt_sample, estimator.dt_stack)
    if optimal.long_horizon is not None and not optimal.long_horizon > t_final:
        raise ConfigError("optimal.long_horizon", f"a horizon longer than t_final = {t_final:g} s (the infinite-"
                          "horizon approximation), or null", optimal.long_horizon)
    # before the batch's draws and states exist: a run that cannot fit is refused, not killed
    _require_memory(_run_memory(system, x0[None], t_final, dt_sample, output), batch.size, device,
                    None if batch.grid is None else ("batch.grid", f"{batch.size} points"))
    try:  # the spread and the theta ranges meet the plant's sizes here
        batch_x0, batch_theta = batch.draw(x0, plant.theta_true)
    except ConfigError as error:  # on the key the ranges were set on: theta_range, not batch.theta: ${theta_range}
        raise ConfigError(_set_on(cfg, f"batch.{error.key}"), error.expected, error.got) from None
    if batch_theta is not None:
        plant.set_theta_true(batch_theta)
    experiment = Experiment(system=system.to(device), x0=batch_x0.to(device), t_final=t_final, dt_sample=dt_sample,
                            solver=build_settings(SolverSettings, cfg, "solver"),
                            limits=build_settings(Limits, cfg, "limits"), batch=batch, output=output,
                            evaluate=evaluate, optimal=optimal, camera=camera,
                            dtype=dtype, config=cfg)
    if batch.grid is not None:  # every run at the nominal point so far: the axes move each to its own
        try:
            experiment.grid = apply_grid(batch.grid, experiment)
        except ConfigError as error:
            raise error.within("batch") from None
    if OmegaConf.select(cfg, "objective") is not None:  # a misspelt metric fails now, not after the run
        try:
            build_settings(Objective, cfg, "objective").check_experiment(experiment)
        except ConfigError as error:
            raise (error if error.key.startswith("objective.") else error.within("objective")) from None
    return experiment
