"""aac_torch: adaptive actor-critic optimal regulation of drift-free uncertain nonlinear systems.

The public face, as ``import aac_torch as aac``::

    cfg = aac.compose("experiment=ibvs_paper", "t_final=2")   # the packaged configs, with overrides
    result = aac.run(aac.build(cfg))                           # writes nothing unless output_dir= is given
    result.metrics["status"], result.trajectory["x"]           # metrics.json and trajectory.npz, in memory

and the building blocks a researcher assembles or subclasses: plants, bases, the learning laws, probes, the closed
loop and :func:`simulate`. Importing the package registers the config schemas with Hydra (so ``compose`` and Hydra's
own ``initialize``/``compose`` find them) and changes no torch setting.
"""

from aac_torch import config_schema as _config_schema
from aac_torch import run_dir as _run_dir
from aac_torch.baselines import ClassicIBVS
from aac_torch.bases import Basis, CentredBasis, MLPBasis, PolynomialBasis, RBFBasis
from aac_torch.closed_loop import ClosedLoop, Policy, State
from aac_torch.compose import CompositionError, compose
from aac_torch.divergence import Limits
from aac_torch.errors import ConfigError
from aac_torch.experiment import Experiment, build
from aac_torch.learning import Actor, ConcurrentLearningEstimator, Cost, Critic, HistoryStack
from aac_torch.monte_carlo import BatchSpec
from aac_torch.objective import Objective
from aac_torch.outputs.settings import OutputSettings
from aac_torch.plants import DriftFreePlant, ImageBasedVisualServo, LinearDriftFree, PinholeCamera, WheeledMobileRobot
from aac_torch.probing import NoProbe, PaperProbe, Probe, SinesProbe
from aac_torch.runner import Result, load_run, run
from aac_torch.simulation import SimulationResult, SolverSettings, simulate

_config_schema.register()
_run_dir.register()

__version__ = "0.1.0"

__all__ = [
    # configs and runs
    "compose", "build", "run", "load_run", "Experiment", "Result", "ConfigError", "CompositionError",
    # plants
    "DriftFreePlant", "WheeledMobileRobot", "ImageBasedVisualServo", "LinearDriftFree", "PinholeCamera",
    # bases
    "Basis", "CentredBasis", "PolynomialBasis", "RBFBasis", "MLPBasis",
    # learning
    "Cost", "Critic", "Actor", "ConcurrentLearningEstimator", "HistoryStack",
    # probes and baselines
    "Probe", "PaperProbe", "SinesProbe", "NoProbe", "Policy", "ClassicIBVS",
    # the closed loop and its integration
    "ClosedLoop", "State", "simulate", "SimulationResult", "SolverSettings", "Limits", "BatchSpec",
    "OutputSettings", "Objective",
]
