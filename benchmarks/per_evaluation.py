"""Where an eager paper run's time goes, per evaluation of the right-hand side.

    .venv/bin/python benchmarks/per_evaluation.py [--experiments wmr_paper,ibvs_paper] [--repeats 3]

For each experiment one real run (``aac_torch.simulation.simulate``, as benchmarks/bench.py times it) is made with
timers around the pieces of the loop: the plant's g and regressor, the basis' phi and Jacobian, the probe, the cost,
the critic's, actor's and estimator's laws (the estimator's with its stack term), the rest of the closed loop's
``rates``/``signals``, the flattening of the state for the stepper, the stepper's own work per step (stages'
combinations, error norm, step-size rule, accept bookkeeping), its dense output and sample recording, the segment
ends (divergence check, the stack's candidate and offer, restarts) and the samples' evaluation. Each piece's time is
exclusive (its own, without the pieces it calls), summed over the run and divided by the run's nfe; the timers add
about a microsecond per call, charged to the pieces that call them, so the instrumented total is above the plain
run's (also printed: medians of ``--repeats`` plain runs).
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
import time
from pathlib import Path
from typing import Callable

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy_reference as ref  # noqa: E402

from aac_torch import closed_loop, integration, simulation, stepper  # noqa: E402
from aac_torch.learning import cost  # noqa: E402
from aac_torch.simulation import simulate  # noqa: E402


class Timers:
    """Exclusive wall time and calls per label: the time since the last event goes to the label on top of the stack.
    A label may be a function of the call's arguments (benchmarks/batch_time.py: an evaluation by its rows)."""

    def __init__(self):
        self.total: dict[str, float] = {}
        self.calls: collections.Counter[str] = collections.Counter()
        self.stack: list[str] = []
        self.last = time.perf_counter()

    def _charge(self) -> None:
        now = time.perf_counter()
        if self.stack:
            self.total[self.stack[-1]] = self.total.get(self.stack[-1], 0.0) + now - self.last
        self.last = now

    def wrap(self, label: str | Callable[..., str], function):
        def timed(*args, **kwargs):
            self._charge()
            key = label(*args, **kwargs) if callable(label) else label
            self.calls[key] += 1
            self.stack.append(key)
            try:
                return function(*args, **kwargs)
            finally:
                self._charge()
                self.stack.pop()
        return timed


def patch(owner, name: str, label: str | Callable[..., str], timers: Timers, undo: list) -> None:
    original = getattr(owner, name)
    undo.append((owner, name, original))
    setattr(owner, name, timers.wrap(label, original))


# (owner, attribute, label): classes are patched on the class, so every instance's calls are timed
def pieces(system) -> list[tuple[object, str, str]]:
    plant, basis = system.plant, system.basis
    return [
        (type(plant), "regressor", "plant: regressor Y(x)"),
        (type(plant), "gain", "plant: g(x, theta) and g u"),
        (type(plant), "true_derivative", "plant: g(x, theta) and g u"),
        (type(plant), "hidden_derivative", "plant: g(x, theta) and g u"),
        (type(basis), "features_and_jacobian", "basis: phi and Jacobian"),
        (type(basis), "jacobian", "basis: phi and Jacobian"),  # the rates' phi' alone
        (type(system.probe), "added_to", "probe"),  # u_hat + the probe: the closed loop calls no forward of its own
        (type(system.cost), "forward", "cost r(xbar, u)"),
        (cost.Cost, "state_cost", "cost r(xbar, u)"),  # the closed loop's split r: Q(xbar) once, u^T R u twice
        (cost.Cost, "control_cost", "cost r(xbar, u)"),
        (type(system.critic), "rates", "critic law (eq:wCHatUpdate, eq:GammaUpdate)"),
        (type(system.actor), "control", "actor: u_hat"),
        (type(system.actor), "rate", "actor law (eq:wAHatUpdate)"),
        (type(system.estimator), "rate", "estimator law with stack term (eq:thetaHatDot)"),
        (closed_loop.ClosedLoop, "rates", "closed loop: signals, Bellman error, rest of rates"),
        (simulation._RowRates, "__call__", "closed loop: signals, Bellman error, rest of rates"),
        (integration.PerRunSolver, "_flat", "stepper: state flattened / split into parts"),
        (integration.PerRunSolver, "_parts", "stepper: state flattened / split into parts"),
        (stepper.AdaptiveStepper, "advance_through", "stepper: per-step Python and bookkeeping"),
        (stepper.AdaptiveStepper, "step", "stepper: per-step Python and bookkeeping"),
        (stepper.AdaptiveStepper, "_advance_alone", "stepper: per-step Python and bookkeeping"),
        (stepper.AdaptiveStepper, "emit", "stepper: dense output and sample recording"),
        (stepper.AdaptiveStepper, "_emit_alone", "stepper: dense output and sample recording"),
        (stepper.AdaptiveStepper, "dense_alone", "stepper: dense output and sample recording"),
        (stepper.AdaptiveStepper, "_dense", "stepper: dense output and sample recording"),
        (simulation._Simulation, "settle", "segment ends: divergence check, stack candidate and offer, restarts"),
        (simulation._Simulation, "run_through", "segment ends: divergence check, stack candidate and offer, restarts"),
        (simulation._SampleBuffer, "flush", "sampling: the samples' evaluation (every 0.01 s)"),
    ]


ORDER = ["plant: regressor Y(x)", "plant: g(x, theta) and g u", "basis: phi and Jacobian", "probe", "cost r(xbar, u)",
         "actor: u_hat", "critic law (eq:wCHatUpdate, eq:GammaUpdate)", "actor law (eq:wAHatUpdate)",
         "estimator law with stack term (eq:thetaHatDot)", "closed loop: signals, Bellman error, rest of rates",
         "stepper: state flattened / split into parts", "stepper: per-step Python and bookkeeping",
         "stepper: dense output and sample recording",
         "segment ends: divergence check, stack candidate and offer, restarts",
         "sampling: the samples' evaluation (every 0.01 s)"]


def measure(name: str, repeats: int) -> None:
    _, e = ref.problem_from_overrides([f"experiment={name}"])
    run = lambda: simulate(e.system, e.x0, e.t_final, e.dt_sample, e.solver, limits=e.limits)  # noqa: E731
    run()
    plain = []
    for _ in range(repeats):
        started = time.perf_counter()
        result = run()
        plain.append(time.perf_counter() - started)
    timers, undo = Timers(), []
    for owner, attribute, label in pieces(e.system):
        if attribute in vars(owner) or owner is type(e.system.plant):
            patch(owner, attribute, label, timers, undo)
    try:
        started = time.perf_counter()
        timers.stack.append("simulate (the rest)")
        timers.last = started
        instrumented = run()
        timers._charge()
        timers.stack.pop()
        wall = time.perf_counter() - started
    finally:
        for owner, attribute, original in reversed(undo):
            setattr(owner, attribute, original)
    nfe = instrumented.nfe
    if nfe != result.nfe:
        raise RuntimeError(f"the instrumented run took {nfe} evaluations, the plain one {result.nfe}")
    print(f"\n{name}: nfe {nfe}; plain run median {statistics.median(plain):.3f} s over {repeats} "
          f"({1e6 * statistics.median(plain) / nfe:.0f} us per evaluation all-in); instrumented {wall:.3f} s")
    print(f"| piece | us per evaluation | share |\n|---|---|---|")
    for label in ORDER + ["simulate (the rest)"]:
        seconds = timers.total.get(label, 0.0)
        print(f"| {label} | {1e6 * seconds / nfe:.0f} | {100 * seconds / wall:.0f} % |")
    print(f"| all (instrumented) | {1e6 * wall / nfe:.0f} | 100 % |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiments", default="wmr_paper,ibvs_paper")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    for name in args.experiments.split(","):
        measure(name, args.repeats)


if __name__ == "__main__":
    main()
