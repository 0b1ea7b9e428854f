"""Where a batch's wall time goes, piece by piece, beside one run of it alone:

    python benchmarks/batch_time.py [--repeats 2] [overrides ...]      # default: batch.size=1024 (the default spread)
    python benchmarks/batch_time.py experiment=ibvs_paper batch=monte_carlo

The batch is simulated (``aac.simulate``, as benchmarks/batch_steps.py times it) with timers around the pieces of the
per-run solver's loop: the right-hand side's evaluations, by how many rows they take (a few stiff runs, or most of the
batch); the stepper's own work per step attempt (stages' combinations, error norm, step-size rule, bookkeeping); its
dense output at the requested times; the segment ends each run settles (divergence check, the stack's candidate and
offer); the samples' evaluation; and the rest (windows, restarts, the sample store). Each piece's time is exclusive
(without the pieces it calls). The timers add about a microsecond per call; the instrumented wall is printed beside
the plain one (median of ``--repeats`` runs; one run's of three or more: the batch's run 0 alone, the same config
without its ``batch`` overrides).

Each piece is also given in units of one run's wall time: what it adds to the ratio of the batch to one run.
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
import time

import torch

import aac_torch as aac
from aac_torch import simulation, stepper
from aac_torch.torch_settings import set_threads

# (label, owner, method): the pieces, timed exclusive of one another
PIECES = [("evaluations", simulation._RowRates, "__call__"),
          ("stepper: step attempts", stepper.AdaptiveStepper, "step"),
          ("stepper: dense output", stepper.AdaptiveStepper, "emit"),
          ("stepper: segment ends", stepper.AdaptiveStepper, "_settle_ends"),
          ("segment ends: check, stack", simulation._Simulation, "settle_runs"),
          ("samples", simulation._Simulation, "sampled"),
          ("the rest (windows, restarts, store)", simulation, "simulate")]


def _buckets(batch: int) -> list[tuple[str, int]]:
    """Row-count classes of the evaluations: (name, the fewest rows in it), largest first."""
    most = max(2, (3 * batch) // 4)
    return [(f">= {most} rows", most), (f"2 to {most - 1} rows", 2), ("1 row", 1)]


class Timers:
    """Exclusive wall time and calls per piece, and the evaluations' split by row count."""

    def __init__(self, batch: int):
        self.total, self.calls = collections.Counter(), collections.Counter()
        self.buckets = _buckets(batch)
        self.stack: list[str] = []
        self.undo: list[tuple[object, str, object]] = []

    def wrap(self, label: str, owner: object, name: str) -> None:
        original = getattr(owner, name)

        def timed(*args, **kwargs):
            key = label
            if label == "evaluations":  # _RowRates(t, parts, runs): by the rows it takes
                rows = len(args[3])
                key = f"evaluations, {next(name for name, fewest in self.buckets if rows >= fewest)}"
            self.stack.append(key)
            started = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                spent = time.perf_counter() - started
                self.stack.pop()
                self.total[key] += spent
                self.calls[key] += 1
                if self.stack:
                    self.total[self.stack[-1]] -= spent

        self.undo.append((owner, name, original))
        setattr(owner, name, timed)

    def restore(self) -> None:
        for owner, name, original in reversed(self.undo):
            setattr(owner, name, original)


def simulated(experiment: aac.Experiment) -> tuple[aac.SimulationResult, float]:
    started = time.perf_counter()
    result = simulation.simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                                 experiment.solver, limits=experiment.limits)  # looked up here: timed
    return result, time.perf_counter() - started


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("overrides", nargs="*", default=["batch.size=1024"])
    args = parser.parse_args(argv)
    cfg = aac.compose(*args.overrides, "output.progress=false")
    built = aac.build(cfg)
    set_threads(cfg.threads, built.state_numbers)
    # one run: the same config without its batch, from the batch's run 0 (its state and true parameters)
    alone_cfg = aac.compose(*(o for o in args.overrides if not o.startswith("batch")), "output.progress=false")
    warm = aac.build(aac.compose(*args.overrides, "t_final=0.3", "output.progress=false"))
    simulated(warm)

    def one_run() -> float:
        alone = aac.build(alone_cfg)
        alone.x0 = built.x0[:1].clone()
        theta = built.system.plant.theta_true
        if theta.ndim == 2:
            alone.system.plant.set_theta_true(theta[0])
        return simulated(alone)[1]

    batch_walls = [simulated(aac.build(cfg))[1] for _ in range(args.repeats)]
    one = statistics.median(one_run() for _ in range(max(3, args.repeats)))
    batch = len(built.x0)
    timers = Timers(batch)
    for label, owner, name in PIECES:
        timers.wrap(label, owner, name)
    try:
        result, instrumented = simulated(aac.build(cfg))
    finally:
        timers.restore()
    wall = statistics.median(batch_walls)
    print(f"{' '.join(args.overrides)}: B = {batch}, nfe {result.nfe}, {result.run_status.count('diverged')} diverged"
          f" | threads {torch.get_num_threads()} | torch {torch.__version__}")
    print(f"batch {wall:.2f} s (median of {args.repeats}; instrumented {instrumented:.2f} s), one run {one:.3f} s: "
          f"{wall / one:.1f}x\n")
    print("| piece | calls | time (s) | share | ms a call | in one-run times |")
    print("|---|---|---|---|---|---|")
    keys = [f"evaluations, {name}" for name, _ in timers.buckets] + [label for label, _, _ in PIECES[1:]]
    for key in keys:
        calls, spent = timers.calls[key], timers.total[key]
        if not calls:
            continue
        print(f"| {key} | {calls} | {spent:.3f} | {spent / instrumented:.0%} | {spent / calls * 1e3:.3f} | "
              f"{spent / one:.1f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
