"""aac_torch: adaptive actor-critic optimal regulation of drift-free uncertain nonlinear systems.

The public face, as ``import aac_torch as aac``::

    cfg = aac.compose("experiment=ibvs_paper", "t_final=2")   # the packaged configs, with overrides
    result = aac.run(aac.build(cfg))                           # writes nothing unless output_dir= is given
    result.metrics["status"], result.trajectory["x"]           # metrics.json and trajectory.npz, in memory

and the building blocks a researcher assembles or subclasses: plants, bases, the learning laws, probes, the closed
loop and :func:`simulate`. Each name is imported when first used. The config schemas are registered with Hydra when
the packaged configs are (``aac_torch.conf``: by ``compose``, ``aac-run`` or Hydra's own
``initialize_config_module("aac_torch.conf")``); nothing changes a torch setting.
"""

from __future__ import annotations

import importlib
from typing import Any

# public name -> the module that defines it; imported on first use, so that `import aac_torch` (and the aac-run
# launcher, which must answer Ctrl-C from its first instant) stays cheap until something is used
_HOMES = {
    "compose": "composition", "CompositionError": "composition", "build": "experiment", "Experiment": "experiment",
    "run": "runner", "load_run": "runner", "draw_figures": "redraw", "Result": "runner", "resume": "runner",
    "resumable": "runner",
    "Checkpoint": "checkpoint", "ConfigError": "errors",
    "DriftFreePlant": "plants", "WheeledMobileRobot": "plants", "ImageBasedVisualServo": "plants",
    "LinearDriftFree": "plants", "PinholeCamera": "plants",
    "Basis": "bases", "CentredBasis": "bases", "PolynomialBasis": "bases", "RBFBasis": "bases", "MLPBasis": "bases",
    "Cost": "learning", "Critic": "learning", "Actor": "learning", "ConcurrentLearningEstimator": "learning",
    "HistoryStack": "learning", "BellmanExtrapolation": "learning", "ExtrapolationPoints": "learning",
    "BoxPoints": "learning", "GridPoints": "learning", "AroundStatePoints": "learning",
    "Probe": "probing", "PaperProbe": "probing", "SinesProbe": "probing", "NoProbe": "probing",
    "Policy": "closed_loop", "ClassicIBVS": "baselines", "ClosedLoop": "closed_loop", "State": "closed_loop",
    "simulate": "simulation", "SimulationResult": "simulation", "SolverSettings": "simulation",
    "RunState": "simulation", "SolverStalled": "stepper", "Limits": "divergence", "BatchSpec": "monte_carlo",
    "OutputSettings": "outputs.settings", "Objective": "objective",
    "grid_table": "grid", "GridAxis": "grid", "GridTarget": "grid", "register_grid_target": "grid",
    "EvaluateSettings": "evaluation", "FrozenActor": "evaluation", "rollout": "evaluation",
    "OptimalSettings": "optimal", "OptimalSolution": "optimal", "solve_optimal": "optimal",
    "SolverUnavailable": "optimal", "assess": "optimality", "Assessment": "optimality",
    "run_together": "batched", "simulate_together": "batched", "PerRunSettings": "per_run",
}


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'aac_torch' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"aac_torch.{home}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


__version__ = "0.1.0"

__all__ = [
    # configs and runs
    "compose", "build", "run", "load_run", "draw_figures", "resume", "resumable", "Checkpoint", "Experiment", "Result",
    "ConfigError", "CompositionError",
    # plants
    "DriftFreePlant", "WheeledMobileRobot", "ImageBasedVisualServo", "LinearDriftFree", "PinholeCamera",
    # bases
    "Basis", "CentredBasis", "PolynomialBasis", "RBFBasis", "MLPBasis",
    # learning
    "Cost", "Critic", "Actor", "ConcurrentLearningEstimator", "HistoryStack", "BellmanExtrapolation",
    "ExtrapolationPoints", "BoxPoints", "GridPoints", "AroundStatePoints",
    # probes and baselines
    "Probe", "PaperProbe", "SinesProbe", "NoProbe", "Policy", "ClassicIBVS",
    # the closed loop and its integration
    "ClosedLoop", "State", "simulate", "SimulationResult", "SolverSettings", "RunState", "SolverStalled", "Limits",
    "BatchSpec", "OutputSettings", "Objective",
    # grids over per-run quantities (batch.grid)
    "grid_table", "GridAxis", "GridTarget", "register_grid_target",
    # how optimal a run is: the learned policy alone and the optimum (docs/optimality.md)
    "EvaluateSettings", "FrozenActor", "rollout", "OptimalSettings", "OptimalSolution", "solve_optimal",
    "SolverUnavailable", "assess", "Assessment",
    # experiments that differ only in per-run values as one batched integration (hydra/launcher=batched)
    "run_together", "simulate_together", "PerRunSettings",
]
