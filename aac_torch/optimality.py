"""How optimal a finished run is: what learning cost (J), what the learned policy costs (J_policy) and the optimum (J*).

:func:`assess` reads a run's result and its experiment's ``evaluate`` and ``optimal`` settings; it rolls out each
run's final policy (:mod:`aac_torch.evaluation`) and solves for J* (:mod:`aac_torch.optimal`) from the run's x0 and
from ``evaluate.x0``, each run with its own true theta, over the run's horizon. The metrics.json keys it gives are
listed in docs/optimality.md. A J* that cannot be computed (the extra not installed, a plant with a hidden true
state, IPOPT not converging) is null, and ``optimal.status`` / ``optimal.message`` say why; the run never fails for it.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import torch

from aac_torch.errors import ConfigError
from aac_torch.evaluation import rollout
from aac_torch.experiment import Experiment
from aac_torch.optimal import OptimalSolution, SolverUnavailable, casadi_module, solve_optimal
from aac_torch.simulation import SimulationResult

METHOD = "Hermite-Simpson collocation on a geometric grid, IPOPT (CasADi) with a limited-memory Hessian"


@dataclass
class Assessment:
    """metrics.json's optimality keys, and the trajectories for optimal.npz and the figure (run-major lists)."""

    metrics: dict[str, Any]
    optimal: list[OptimalSolution | None] = field(default_factory=list)  # per run, from its x0
    policy: dict[str, np.ndarray] | None = None  # the rollouts from each run's x0: t (T,), x (B, T, n), u (B, T, m)


def _gap(cost: float | None, optimum: float | None) -> float | None:
    return None if cost is None or optimum is None or not optimum > 0 else cost / optimum - 1


def _final_costs(result: SimulationResult) -> list[float | None]:
    """Each row's J at the end, None for a row that did not end ok (a frozen run's J is not its horizon's)."""
    values = result.samples["J"][:, -1].tolist()
    return [value if status == "ok" else None for value, status in zip(values, result.run_status)]


def _trajectory(samples: dict[str, torch.Tensor], row: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (samples["t"].cpu().numpy(), samples["x"][row].cpu().numpy(), samples["u"][row].cpu().numpy())


def assess(experiment, result: SimulationResult, warn: Callable[[str], None] | None = None) -> Assessment:
    """J_policy and J* of a finished run (see the module's docstring); ``warn`` gets the one line that says why J*
    was not computed where it was asked for (stderr by default)."""
    if not isinstance(experiment, Experiment):
        raise ConfigError("experiment", "an Experiment", type(experiment).__name__)
    if not isinstance(result, SimulationResult):  # aac.run's Result holds one: its .simulation
        raise ConfigError("result", "a SimulationResult (aac.simulate's, or a Result's .simulation)",
                          type(result).__name__)
    warn = warn or (lambda line: print(line, file=sys.stderr))
    system, samples = experiment.system, result.samples
    if not samples or result.status == "interrupted":  # no horizon to compare over
        reason = "the run was interrupted" if samples else "the run has no samples"
        return Assessment({"J_policy": None, "evaluate": {"status": "skipped", "message": reason},
                           "optimal": {"status": "skipped", "message": f"J* not computed: {reason}"},
                           "optimal_cost": None, "optimality_gap": None, "policy_optimality_gap": None,
                           "optimal_cost_infinite": None})
    runs, n = samples["x"].shape[0], system.plant.n
    horizon = float(samples["t"][-1])
    final = {key: samples[key][:, -1] for key in ("x", "Wa", "theta_hat")}
    learned = _final_costs(result)
    metrics: dict[str, Any] = {}
    extra = experiment.evaluate.starts(n).to(samples["x"])  # (E, n)
    starts = torch.cat([samples["x"][:, :1], extra[None].expand(runs, -1, -1)], dim=1)  # (B, 1 + E, n)
    policy_costs: list[list[float | None]] | None = None
    guesses = [[_trajectory(samples, b)] + [None] * extra.shape[0] for b in range(runs)]
    assessment = Assessment(metrics)
    if experiment.evaluate.enabled:
        rolled = rollout(experiment, final["Wa"], final["theta_hat"], starts.reshape(-1, n), horizon)
        costs = _final_costs(rolled)
        policy_costs = [costs[b * starts.shape[1]:(b + 1) * starts.shape[1]] for b in range(runs)]
        guesses = [[_trajectory(rolled.samples, b * starts.shape[1] + e) for e in range(starts.shape[1])]
                   for b in range(runs)]
        first = torch.arange(runs) * starts.shape[1]
        assessment.policy = {"t": rolled.samples["t"].cpu().numpy(), "x": rolled.samples["x"][first].cpu().numpy(),
                             "u": rolled.samples["u"][first].cpu().numpy()}
    metrics["J_policy"] = None if policy_costs is None else [row[0] for row in policy_costs]
    metrics["evaluate"] = {"status": "ok" if policy_costs is not None else "disabled", "x0": extra.tolist(),
                           "J_policy": None if policy_costs is None or not len(extra) else
                           [row[1:] for row in policy_costs]}
    optimal = _optimal(experiment, starts, horizon, guesses, warn)
    metrics["optimal"] = optimal["record"]
    solutions = optimal["solutions"]
    optimum = None if solutions is None else [[None if s is None else s.cost for s in row] for row in solutions]
    metrics["optimal_cost"] = None if optimum is None else [row[0] for row in optimum]
    metrics["optimality_gap"] = None if optimum is None else [_gap(j, row[0]) for j, row in zip(learned, optimum)]
    metrics["policy_optimality_gap"] = None if optimum is None or policy_costs is None else \
        [_gap(p[0], o[0]) for p, o in zip(policy_costs, optimum)]
    metrics["optimal_cost_infinite"] = optimal["infinite"]
    if len(extra):
        metrics["evaluate"]["optimal_cost"] = None if optimum is None else [row[1:] for row in optimum]
        metrics["evaluate"]["policy_optimality_gap"] = None if optimum is None or policy_costs is None else \
            [[_gap(p, o) for p, o in zip(p_row[1:], o_row[1:])] for p_row, o_row in zip(policy_costs, optimum)]
    assessment.optimal = [] if solutions is None else [row[0] for row in solutions]
    return assessment


def _optimal(experiment, starts: torch.Tensor, horizon: float, guesses: list, warn: Callable[[str], None]) -> dict:
    """J* from every start of every run, {solutions: (B, 1 + E) OptimalSolution or None, infinite: per run or
    None, record: metrics.json's ``optimal``}."""
    settings, system = experiment.optimal, experiment.system
    record: dict[str, Any] = {"status": "disabled", "message": "optimal.enabled is false: J* not computed"}
    out: dict[str, Any] = {"solutions": None, "infinite": None, "record": record}
    if not settings.enabled:
        return out
    if system.plant.hidden_dim:
        record.update(status="skipped", message=f"J* not computed: {type(system.plant).__name__} has a hidden true "
                      "state (the simulated truth is not xdot = g(x, theta) u)")
        warn(f"aac_torch: {record['message']}")
        return out
    try:
        casadi = casadi_module()
    except SolverUnavailable as error:
        record.update(status="unavailable", message=str(error))
        warn(f"aac_torch: {error}")
        return out
    runs = starts.shape[0]
    theta = system.plant.theta_rows(runs)

    def solve(start: torch.Tensor, b: int, guess: Any, span: float) -> OptimalSolution:
        """From the guess; where IPOPT fails from it (its limited-memory Hessian can stall near a learned
        trajectory), again from rest (x = x0, u = 0), the solve times added. The cost is run b's (its R and Q)."""
        with system.for_runs(torch.tensor([b], device=start.device)):
            first = solve_optimal(system.plant, system.cost, system.x_desired, start, theta[b], span, settings, guess)
            if first.ok or guess is None:
                return first
            again = solve_optimal(system.plant, system.cost, system.x_desired, start, theta[b], span, settings)
        again.solve_time_s += first.solve_time_s
        again.iterations += first.iterations
        again.status = f"{again.status} (from rest, after {first.status} from the learned trajectory)"
        return again

    solutions = [[solve(starts[b, e], b, guesses[b][e], horizon) for e in range(starts.shape[1])]
                 for b in range(runs)]
    every = [s for row in solutions for s in row]
    failed = [s.status for s in every if not s.ok]
    record.update(status="ok" if not failed else "failed",
                  message="" if not failed else f"IPOPT did not converge on {len(failed)} of {len(every)} solves "
                                                f"({sorted(set(failed))}): their J* is null",
                  method=METHOD, casadi=casadi.__version__, horizon=horizon, intervals=settings.intervals,
                  grading=settings.grading, long_horizon=settings.long_horizon,
                  solve_time_s=sum(s.solve_time_s for s in every), iterations=[s.iterations for s in every])
    if failed:
        warn(f"aac_torch: {record['message']}")
    if settings.long_horizon is not None:
        infinite = [solve(starts[b, 0], b, guesses[b][0], settings.long_horizon) for b in range(runs)]
        record["solve_time_s"] += sum(s.solve_time_s for s in infinite)
        out["infinite"] = [s.cost for s in infinite]
    out["solutions"] = solutions
    return out
