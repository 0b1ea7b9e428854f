"""Structured config schemas, generated from the signatures of the classes they configure.

A default is written once: in the constructor of the class a node builds (a plant, a basis, the critic, the solver's
:class:`~aac_torch.simulation.SolverSettings`, ...), or, for the top-level keys, in :class:`Config` below. This
module turns each signature into a dataclass (a field per argument, its type and default) and stores it in Hydra's
ConfigStore as ``schema/<group>/<name>``. Each yaml option names its schema first in its own defaults list (Hydra's
pattern of a schema kept in another config group), e.g. conf/plant/wmr.yaml::

    defaults:
      - /schema/plant/wmr@_here_
      - _self_

so an unknown key (``critic.gama_c=1``, a typo in a yaml file) or a value of the wrong type (``t_final=abc``) fails
when Hydra composes the config, with OmegaConf's message naming the key, before anything is built. The yaml options
add only what is not a default: links such as ``seed: ${seed}``, or an option's own values (conf/basis/wmr_paper.yaml).

Types: an argument annotated ``float``, ``int``, ``str`` (or one of those ``| None``) is a typed field; a ``bool``
is untyped (OmegaConf's bool took ``2`` and ``yes`` for true) and checked to be true or false when the node is built
(:func:`check_flags`); anything else (a number or a list, a node with its own ``_target_``) is ``Any``, and the
class checks it when it is built and names its argument (the builder adds the key). An option without a schema (a user's own, through
--config-dir) composes unchecked. Importing ``aac_torch`` registers the schemas.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import inspect
from dataclasses import dataclass, field
from typing import Any, Iterable, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

from aac_torch.baselines import ClassicIBVS
from aac_torch.bases import MLPBasis, PolynomialBasis, RBFBasis
from aac_torch.divergence import Limits
from aac_torch.errors import ConfigError
from aac_torch.evaluation import EvaluateSettings
from aac_torch.learning import Actor, ConcurrentLearningEstimator, Cost, Critic
from aac_torch.learning.extrapolation import AroundStatePoints, BellmanExtrapolation, BoxPoints, GridPoints
from aac_torch.monte_carlo import BatchSpec
from aac_torch.objective import Objective
from aac_torch.optimal import OptimalSettings
from aac_torch.outputs.settings import OutputSettings
from aac_torch.perturbations import Actuator, BandLimitedNoise, ConstantSignal, Disturbance, SinesSignal, StepSignal
from aac_torch.plants import ImageBasedVisualServo, LinearDriftFree, PinholeCamera, WheeledMobileRobot
from aac_torch.probing import NoProbe, PaperProbe, SinesProbe
from aac_torch.simulation import SolverSettings

_SCALARS = {"float": float, "int": int, "bool": bool, "str": str}
_TYPES = {**_SCALARS, **{f"{name} | None": Optional[kind] for name, kind in _SCALARS.items()},
          **{f"Optional[{name}]": Optional[kind] for name, kind in _SCALARS.items()}}


def _field_type(annotation: Any) -> Any:
    """The schema's type for an argument's annotation (a string under ``from __future__ import annotations``)."""
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    return _TYPES.get(text.replace("typing.", ""), Any)


_FLAGS = (bool, Optional[bool])  # left untyped in a schema: OmegaConf's bool takes 2, "yes" and "on" for true


def _plain(value: Any) -> Any:
    """A default as OmegaConf holds it: tuples become lists."""
    if isinstance(value, (tuple, list)):
        return [_plain(item) for item in value]
    return value


def target_path(cls: type) -> str:
    """The path of ``cls`` in its subpackage's public names: ``aac_torch.plants.WheeledMobileRobot`` rather than
    ``aac_torch.plants.wmr.WheeledMobileRobot`` (never the top level, which is still importing when this runs)."""
    module = cls.__module__
    while module.count(".") > 1:
        parent = module.rpartition(".")[0]
        if getattr(importlib.import_module(parent), cls.__name__, None) is not cls:
            break
        module = parent
    return f"{module}.{cls.__name__}"


def _arguments(cls: type) -> Iterable[tuple[str, Any, Any]]:
    """(name, annotation, default) of every constructor argument; a dataclass field's factory is called."""
    if dataclasses.is_dataclass(cls):
        for item in dataclasses.fields(cls):
            if not item.init:
                continue
            if item.default_factory is not dataclasses.MISSING:
                default = item.default_factory()
            else:
                default = MISSING if item.default is dataclasses.MISSING else item.default
            yield item.name, item.type, default
        return
    for parameter in inspect.signature(cls).parameters.values():
        if parameter.kind in (parameter.VAR_POSITIONAL, parameter.VAR_KEYWORD):
            continue
        default = MISSING if parameter.default is parameter.empty else parameter.default
        yield parameter.name, parameter.annotation, default


def schema(cls: type, *, injected: Iterable[str] = (), target: bool = True, name: str | None = None) -> type:
    """The structured config of ``cls``: a dataclass named ``<cls>Conf`` with a field per constructor argument,
    except those in ``injected`` (the builder passes them: a basis gets ``n_inputs`` from the plant), and a
    ``_target_`` first when ``target`` (the node is built with ``hydra.utils.instantiate``)."""
    skipped = set(injected)
    fields: list[tuple[str, Any, Any]] = []
    flags: dict[str, bool] = {}  # a bool argument -> whether it may be null: the builder checks them (check_flags)
    if target:
        fields.append(("_target_", str, field(default=target_path(cls))))
    for argument, annotation, default in _arguments(cls):
        if argument in skipped:
            continue
        if dataclasses.is_dataclass(default) and not isinstance(default, type):  # a nested settings object
            nested = schema(type(default), target=False)
            fields.append((argument, nested, field(default_factory=nested)))
            continue
        default = _plain(default)
        kind = _field_type(annotation)
        if default is None and kind is not Any:
            kind = Optional[kind]
        if kind in _FLAGS:
            flags[argument], kind = kind is not bool, Any
        spec = field(default_factory=lambda value=default: copy.deepcopy(value)) \
            if isinstance(default, (list, dict)) else field(default=default)
        fields.append((argument, kind, spec))
    made = dataclasses.make_dataclass(name or f"{cls.__name__}Conf", fields)
    made.__doc__ = f"The config node of :class:`{target_path(cls)}` (generated from its signature)."
    made.__aac_class__ = cls
    made.__aac_flags__ = flags
    return made


def check_flags(node: Any, key: str) -> None:
    """A ConfigError on ``key.<flag>`` unless each bool argument of the node's schema (and of its nested settings)
    is true or false (or null where it may be): the schemas leave them untyped, since OmegaConf's bool made
    ``basis.symmetric=2`` and ``output.tensorboard=yes`` true without a word."""
    if not OmegaConf.is_dict(node):
        return
    for name, nullable in getattr(OmegaConf.get_type(node), "__aac_flags__", {}).items():
        value = node.get(name)
        if not (isinstance(value, bool) or (value is None and nullable)):
            raise ConfigError(f"{key}.{name}", "true or false" + (", or null" if nullable else ""),
                              "null" if value is None else value)
    for name, child in node.items():
        if OmegaConf.is_dict(child):
            check_flags(child, f"{key}.{name}")


# --- the groups' options ------------------------------------------------------------------------------------------

_LABEL = "A label of the controller, kept in the run's recorded config."
_SAMPLE_PERIOD = ("Sampled-data control with zero-order hold: every sample_period s the controller measures and "
                  "applies a new control, held in between (the learning laws see the held values); null: "
                  "continuous-time. It must divide estimator.dt_stack or be a multiple of it.")


@dataclass
class ControllerConf:
    """controller=aac: the actor's policy (no policy node), or any policy node with a _target_."""

    name: str = field(default="aac", metadata={"doc": _LABEL})
    policy: Any = field(default=None, metadata={"doc": "A fixed feedback law (a node with a _target_, an "
                                                       "aac_torch.Policy) that replaces the actor; null: the actor."})
    sample_period: Optional[float] = field(default=None, metadata={"doc": _SAMPLE_PERIOD})


ClassicIBVSConf = schema(ClassicIBVS)


@dataclass
class ClassicIBVSControllerConf:
    """controller=classic_ibvs: the baseline law, the learning frozen."""

    name: str = field(default="classic_ibvs", metadata={"doc": _LABEL})
    policy: ClassicIBVSConf = field(default_factory=ClassicIBVSConf,  # type: ignore[valid-type]
                                    metadata={"doc": "The classic IBVS law, which replaces the actor."})
    sample_period: Optional[float] = field(default=None, metadata={"doc": _SAMPLE_PERIOD})


@dataclass
class PaperLearningConf:
    """learning=aac: the paper's critic and actor laws (the ``critic`` and ``actor`` nodes' gains)."""

    name: str = field(default="aac", metadata={"doc": "A label of the learning method, kept in the run's recorded "
                                                      "config."})


def _none_option(group: str, what: str) -> type:
    """The ``none`` option of a perturbation group: a label, nothing built (the paper's ideal world)."""
    made = dataclasses.make_dataclass(f"No{group.title()}Conf", [
        ("name", str, field(default="none", metadata={"doc": f"A label: no {what}, as in the paper."}))])
    made.__doc__ = f"{group}=none: no {what}."
    return made


SIGNAL_INJECTED = ["size", "batch_size", "stream"]  # what the builder passes a signal (perturbations.Signal)


def _disturbance(signal: type) -> type:
    """The schema of a disturbance option: Disturbance's keys, with its ``signal`` node typed by the signal's."""
    node = schema(signal, injected=SIGNAL_INJECTED)
    made = dataclasses.make_dataclass(f"{signal.__name__}DisturbanceConf", [
        ("_target_", str, field(default=target_path(Disturbance))),
        ("channel", str, field(default="input", metadata={"doc": "Where d(t) acts: ``input`` (xdot = g (u + d)) or "
                                                                 "``state`` (xdot = g u + d)."})),
        ("signal", node, field(default_factory=node, metadata={"doc": f"d(t): a {signal.__name__}."}))])
    made.__doc__ = f"The config node of :class:`{target_path(Disturbance)}` with a {signal.__name__}."
    made.__aac_class__ = Disturbance
    return made


SCHEMAS: dict[str, dict[str, type]] = {  # group -> option -> schema; options that extend another share its schema
    "plant": {"wmr": schema(WheeledMobileRobot), "ibvs": schema(ImageBasedVisualServo),
              "linear": schema(LinearDriftFree)},
    "basis": {"polynomial": schema(PolynomialBasis, injected=["n_inputs"]),
              "rbf": schema(RBFBasis, injected=["n_inputs"]), "mlp": schema(MLPBasis, injected=["n_inputs"])},
    "probing": {"paper": schema(PaperProbe), "sines": schema(SinesProbe), "none": schema(NoProbe)},
    "estimator": {"concurrent_learning": schema(ConcurrentLearningEstimator, injected=["n_params"])},
    "solver": {"torchdiffeq": schema(SolverSettings, target=False)},
    "controller": {"aac": ControllerConf, "classic_ibvs": ClassicIBVSControllerConf},
    "learning": {"aac": PaperLearningConf, "extrapolated": schema(BellmanExtrapolation)},
    "disturbance": {"none": _none_option("disturbance", "disturbance"), "constant": _disturbance(ConstantSignal),
                    "step": _disturbance(StepSignal), "sines": _disturbance(SinesSignal),
                    "noise": _disturbance(BandLimitedNoise)},
    "measurement": {"none": _none_option("measurement", "measurement noise"),
                    "noise": schema(BandLimitedNoise, injected=SIGNAL_INJECTED)},
    "actuator": {"none": _none_option("actuator", "input bound"), "clip": schema(Actuator, injected=["m"])},
    "learning/points": {"box": schema(BoxPoints, injected=["n", "reach"]),
                        "grid": schema(GridPoints, injected=["n", "reach"]),
                        "around_state": schema(AroundStatePoints, injected=["n", "reach"])},
    "batch": {"single": schema(BatchSpec, target=False)},
}

# --- the top-level nodes ------------------------------------------------------------------------------------------

CameraConf = schema(PinholeCamera)
CostConf = schema(Cost, injected=["n", "m", "p"])
CriticConf = schema(Critic, injected=["basis"])
ActorConf = schema(Actor, injected=["basis", "R"])
LimitsConf = schema(Limits, target=False)
OutputConf = schema(OutputSettings, target=False)
ObjectiveConf = schema(Objective, target=False)
EvaluateConf = schema(EvaluateSettings, target=False)
OptimalConf = schema(OptimalSettings, target=False)


def _key(default: Any, doc: str) -> Any:
    """A top-level key's default and its one-line description (docs/configuration.md shows it)."""
    return field(default=default, metadata={"doc": doc})


@dataclass
class Config:
    """The primary config (conf/config.yaml): the top-level keys and their defaults, written here once. The group
    nodes are typed by their options' own schemas."""

    plant: Any = MISSING
    basis: Any = MISSING
    probing: Any = MISSING
    estimator: Any = MISSING
    solver: Any = MISSING
    controller: Any = MISSING
    learning: Any = MISSING
    disturbance: Any = MISSING
    measurement: Any = MISSING
    actuator: Any = MISSING
    batch: Any = MISSING
    seed: int = _key(0, "The seed of the batch draws and of the random bases (their seed: ${seed}).")
    dtype: str = _key("float64", "float64 or float32: the dtype of every tensor of the run.")
    device: str = _key("cpu", "cpu, cuda or cuda:<index>.")
    threads: Any = _key("auto", "torch's intra-op threads, a process setting of the CLI (the library leaves them "
                                "alone): auto (one for a small state, torch's default for a batched state of 16k "
                                "numbers or more), or N (0: torch's default).")
    t_final: float = _key(20.0, "Horizon (s).")
    dt_sample: float = _key(0.01, "Interval of the samples of trajectory.npz and TensorBoard (s); it divides t_final.")
    x0: Any = _key(MISSING, "Initial state, a list of n numbers; or null beside x0_pixels.")
    x_d: Any = _key(MISSING, "Desired state, a list of n numbers; or null beside x_d_pixels.")
    camera: Optional[CameraConf] = _key(  # type: ignore[valid-type]
        None, "The camera model of image-based experiments: then x0_pixels and x_d_pixels may replace x0 and x_d.")
    x0_pixels: Any = _key(None, "Initial image points, (N, 2) pixels, read through the camera.")
    x_d_pixels: Any = _key(None, "Desired image points, (N, 2) pixels, read through the camera.")
    theta_range: Any = _key(None, "Per-component [low, high] of the true parameters, which batch=monte_carlo "
                                  "draws from.")
    cost: CostConf = field(default_factory=CostConf)  # type: ignore[valid-type]
    critic: CriticConf = field(default_factory=CriticConf)  # type: ignore[valid-type]
    actor: ActorConf = field(default_factory=ActorConf)  # type: ignore[valid-type]
    limits: LimitsConf = field(default_factory=LimitsConf)  # type: ignore[valid-type]
    output: OutputConf = field(default_factory=OutputConf)  # type: ignore[valid-type]
    objective: ObjectiveConf = field(default_factory=ObjectiveConf)  # type: ignore[valid-type]
    evaluate: EvaluateConf = field(default_factory=EvaluateConf)  # type: ignore[valid-type]
    optimal: OptimalConf = field(default_factory=OptimalConf)  # type: ignore[valid-type]


NODES = {"cost": CostConf, "critic": CriticConf, "actor": ActorConf, "camera": CameraConf, "limits": LimitsConf,
         "output": OutputConf, "objective": ObjectiveConf, "evaluate": EvaluateConf,
         "optimal": OptimalConf}  # the top-level nodes that are not config groups


def register() -> None:
    """Store every schema in Hydra's ConfigStore, as ``schema/<group>/<name>`` (and ``schema/config``)."""
    store = ConfigStore.instance()
    store.store(group="schema", name="config", node=Config)
    for group, options in SCHEMAS.items():
        for name, node in options.items():
            store.store(group=f"schema/{group}", name=name, node=node)
