"""Structured config schemas: the keys of every node in conf/ and their types, stored in Hydra's ConfigStore.

Each yaml option names its schema first in its own defaults list (Hydra's pattern of a schema kept in another config
group), e.g. conf/plant/wmr.yaml::

    defaults:
      - /schema/plant/wmr@_here_
      - _self_

so an unknown key (``critic.gama_c=1``, a typo in a yaml file) or a value of the wrong type (``t_final=abc``) fails
when Hydra composes the config, with OmegaConf's message naming the key. The defaults mirror the yaml files. A key
that takes several shapes (a number, a list or a nested list; a node with its own ``_target_``) is ``Any``: the module
it configures checks it when it is built, and names the key if it is wrong. An option without a schema (a user's own,
through --config-dir) composes unchecked.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import II, MISSING


# --- plant ----------------------------------------------------------------------------------------------------------

@dataclass
class WheeledMobileRobotConf:
    """plant=wmr: the unicycle, theta = (a, b)."""

    _target_: str = "aac_torch.plants.WheeledMobileRobot"
    a: float = 1.5
    b: float = 1.0


@dataclass
class ImageBasedVisualServoConf:
    """plant=ibvs: N image points, theta = inverse depth."""

    _target_: str = "aac_torch.plants.ImageBasedVisualServo"
    n_points: int = 4
    inverse_depth: Any = 0.5  # one number or one per point
    depth_model: str = "constant"
    per_point_depth: bool = False


@dataclass
class LinearDriftFreeConf:
    """plant=linear: xdot = theta B0 u."""

    _target_: str = "aac_torch.plants.LinearDriftFree"
    B0: List[List[float]] = field(default_factory=lambda: [[1.0, 0.0], [0.5, 1.0]])
    theta: float = 2.0


# --- basis ----------------------------------------------------------------------------------------------------------

@dataclass
class PolynomialBasisConf:
    """basis=polynomial (and wmr_paper, which extends it): monomials by total degree, or explicit terms."""

    _target_: str = "aac_torch.bases.PolynomialBasis"
    degrees: Optional[List[int]] = field(default_factory=lambda: [2])
    terms: Optional[List[Any]] = None  # "x1x2" strings or exponent lists


@dataclass
class RBFBasisConf:
    """basis=rbf: centred Gaussian features."""

    _target_: str = "aac_torch.bases.RBFBasis"
    layout: str = "random"
    n_centres: int = 40
    counts: Any = 3  # a number or a list of n; likewise low, high, width and scale
    low: Any = -1.0
    high: Any = 1.0
    width: Any = 1.0
    symmetric: bool = True
    seed: int = II("seed")
    scale: Any = 4.0
    calibrate: bool = True


@dataclass
class MLPBasisConf:
    """basis=mlp: the centred last hidden layer of a fixed random network."""

    _target_: str = "aac_torch.bases.MLPBasis"
    hidden: List[int] = field(default_factory=lambda: [64])
    activation: str = "softplus"
    seed: int = II("seed")
    scale: Any = 3.0  # a number or a list of n
    weight_std: float = 1.0
    bias_std: float = 1.0
    calibrate: bool = True


# --- probing --------------------------------------------------------------------------------------------------------

@dataclass
class PaperProbeConf:
    """probing=paper: the paper's decaying signal on every input."""

    _target_: str = "aac_torch.probing.PaperProbe"
    amplitude: float = 0.01
    decay: float = 1.0


@dataclass
class SinesProbeConf:
    """probing=sines: sums of sinusoids; each table a number, a list or a nested list (a row per input)."""

    _target_: str = "aac_torch.probing.SinesProbe"
    amplitudes: Any = 0.1
    frequencies: Any = field(default_factory=lambda: [1.0, 2.3, 3.7])
    phases: Any = 0.0
    decay: float = 0.0
    t_off: Optional[float] = None


@dataclass
class NoProbeConf:
    """probing=none: no exploration signal."""

    _target_: str = "aac_torch.probing.NoProbe"


# --- estimator ------------------------------------------------------------------------------------------------------

@dataclass
class ConcurrentLearningConf:
    """estimator=concurrent_learning: gains, history stack, derivative estimate and projection box."""

    _target_: str = "aac_torch.learning.ConcurrentLearningEstimator"
    gamma_theta: float = 0.01
    k_cl: float = 50.0
    sigma2: float = 0.01
    theta_hat0: Any = 1.0  # a number for every parameter or a list of p; likewise theta_min and theta_max
    theta_min: Any = 0.1
    theta_max: Any = 10.0
    projection_band: float = 0.01
    stack_size: int = 20
    dt_stack: float = 0.1
    derivative: str = "central"
    derivative_step: float = 1.0e-3
    fe_threshold: float = 1.0e-3


# --- solver ---------------------------------------------------------------------------------------------------------

@dataclass
class SolverConf:
    """solver=dopri5, dopri8, rk4: a torchdiffeq method, its tolerances and options."""

    method: str = "dopri5"
    rtol: float = 1.0e-7
    atol: float = 1.0e-9
    # empty here: a dict merges key by key, and an adaptive method's max_num_steps must not reach rk4's options
    options: Dict[str, Any] = field(default_factory=dict)
    continued: bool = True
    compile: bool = False


# --- controller -----------------------------------------------------------------------------------------------------

@dataclass
class ControllerConf:
    """controller=aac: the actor's policy (no policy node), or any policy node with a _target_."""

    name: str = "aac"
    policy: Any = None


@dataclass
class ClassicIBVSConf:
    """The classic pseudo-inverse IBVS law of controller=classic_ibvs."""

    _target_: str = "aac_torch.baselines.ClassicIBVS"
    gain: float = 0.5
    depth: str = "true"
    inverse_depth: Any = 0.5  # one number or one per point


@dataclass
class ClassicIBVSControllerConf:
    """controller=classic_ibvs: the baseline law, the learning frozen."""

    name: str = "classic_ibvs"
    policy: ClassicIBVSConf = field(default_factory=ClassicIBVSConf)


# --- batch ----------------------------------------------------------------------------------------------------------

@dataclass
class SuccessConf:
    """batch.success: the metric and tolerance below which a run counts as a success."""

    metric: str = "final_state_error"
    tolerance: float = 0.1


@dataclass
class BatchConf:
    """batch=single (and monte_carlo, which extends it): the B runs and how they differ."""

    size: int = 1
    seed: int = II("seed")
    nominal_first: bool = True
    x0: str = "box"
    spread: Any = 0.1  # a number or a list of n
    theta: Any = None  # per-component [low, high], e.g. ${theta_range}
    success: SuccessConf = field(default_factory=SuccessConf)


# --- the top-level nodes --------------------------------------------------------------------------------------------

@dataclass
class CameraConf:
    """camera: the pinhole model of image-based experiments."""

    _target_: str = "aac_torch.plants.PinholeCamera"
    focal_length: Any = 800.0  # one number or (fx, fy)
    principal_point: List[float] = field(default_factory=lambda: [500.0, 500.0])
    image_size: List[float] = field(default_factory=lambda: [1000.0, 1000.0])


@dataclass
class CostConf:
    """cost: r = Q(xbar) + u^T R u; Q a number, a list, a nested list or a node with a _target_, R a matrix form."""

    _target_: str = "aac_torch.learning.Cost"
    Q: Any = 1.0
    R: Any = 1.0


@dataclass
class CriticConf:
    """critic: the value-function weights Wc and their least-squares gain Gamma."""

    _target_: str = "aac_torch.learning.Critic"
    gamma_c: float = 1.0
    c1: float = 1.0
    c2: float = 100.0
    gamma: Optional[float] = None
    initial_weights: Any = 0.0  # a number for every weight or a list of basis size
    weight_bound: float = 1.0e4


@dataclass
class ActorConf:
    """actor: the policy weights Wa."""

    _target_: str = "aac_torch.learning.Actor"
    gamma_a: float = 0.01
    gamma_a2: float = 1.0
    initial_weights: Any = 0.0
    weight_bound: float = 1.0e4


@dataclass
class LimitsConf:
    """limits: the norms beyond which a run diverges."""

    state: float = 1.0e6
    weights: float = 1.0e6
    theta_hat: float = 1.0e6
    error_ratio: float = 5.0


@dataclass
class OutputConf:
    """output: what a run writes besides metrics.json and trajectory.npz."""

    tensorboard: bool = True
    figures: bool = True
    progress: Any = "auto"  # true, false or auto
    tb_every: int = 1
    histogram_every: int = 100
    max_samples: int = 10001


@dataclass
class ObjectiveConf:
    """objective: what the app returns to a sweeper."""

    metric: str = "cost"
    reduce: str = "median"
    penalty: float = 1.0e6


@dataclass
class Config:
    """The primary config (conf/config.yaml). The group nodes are typed by their options' own schemas."""

    plant: Any = MISSING
    basis: Any = MISSING
    probing: Any = MISSING
    estimator: Any = MISSING
    solver: Any = MISSING
    controller: Any = MISSING
    batch: Any = MISSING
    seed: int = 0
    dtype: str = "float64"
    device: str = "cpu"
    threads: Any = "auto"  # auto or an integer >= 0 (checked when built)
    t_final: float = 20.0
    dt_sample: float = 0.01
    x0: Any = MISSING  # a list of n, or null beside x0_pixels
    x_d: Any = MISSING
    camera: Optional[CameraConf] = None
    x0_pixels: Any = None
    x_d_pixels: Any = None
    theta_range: Any = None
    cost: CostConf = field(default_factory=CostConf)
    critic: CriticConf = field(default_factory=CriticConf)
    actor: ActorConf = field(default_factory=ActorConf)
    limits: LimitsConf = field(default_factory=LimitsConf)
    output: OutputConf = field(default_factory=OutputConf)
    objective: ObjectiveConf = field(default_factory=ObjectiveConf)


SCHEMAS = {  # ConfigStore group -> name -> schema; wmr_paper.yaml and monte_carlo.yaml extend an option that has one
    "schema": {"config": Config},
    "schema/plant": {"wmr": WheeledMobileRobotConf, "ibvs": ImageBasedVisualServoConf, "linear": LinearDriftFreeConf},
    "schema/basis": {"polynomial": PolynomialBasisConf, "rbf": RBFBasisConf, "mlp": MLPBasisConf},
    "schema/probing": {"paper": PaperProbeConf, "sines": SinesProbeConf, "none": NoProbeConf},
    "schema/estimator": {"concurrent_learning": ConcurrentLearningConf},
    "schema/solver": {"torchdiffeq": SolverConf},
    "schema/controller": {"aac": ControllerConf, "classic_ibvs": ClassicIBVSControllerConf},
    "schema/batch": {"single": BatchConf},
}


def register() -> None:
    """Store every schema in Hydra's ConfigStore, as ``schema/<group>/<name>``. Call before composing conf/."""
    store = ConfigStore.instance()
    for group, schemas in SCHEMAS.items():
        for name, node in schemas.items():
            store.store(group=group, name=name, node=node)
