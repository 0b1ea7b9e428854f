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
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from batch_steps import built_alone  # noqa: E402 - a run of a batch as an experiment of its own
from per_evaluation import Timers, patch  # noqa: E402 - the exclusive timers of a run alone's pieces

import aac_torch as aac  # noqa: E402
from aac_torch import simulation, stepper  # noqa: E402
from aac_torch.torch_settings import set_threads  # noqa: E402

REST = "the rest (windows, restarts, store)"
# (label, owner, method): the pieces, timed exclusive of one another
PIECES = [("evaluations", simulation._RowRates, "__call__"),
          ("stepper: step attempts", stepper.AdaptiveStepper, "step"),
          ("stepper: dense output", stepper.AdaptiveStepper, "emit"),
          ("stepper: segment ends", stepper.AdaptiveStepper, "_settle_ends"),
          ("segment ends: check, stack", simulation._Simulation, "settle_runs"),
          ("samples", simulation._Simulation, "sampled")]


def _buckets(batch: int) -> list[tuple[str, int]]:
    """Row-count classes of the evaluations: (name, the fewest rows in it), largest first."""
    most = max(2, (3 * batch) // 4)
    return [(f"evaluations, >= {most} rows", most), (f"evaluations, 2 to {most - 1} rows", 2),
            ("evaluations, 1 row", 1)]


def simulated(experiment: aac.Experiment) -> tuple[aac.SimulationResult, float]:
    started = time.perf_counter()
    result = aac.simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                          experiment.solver, limits=experiment.limits)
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
    alone_overrides = [o for o in args.overrides if not o.startswith("batch")]
    warm = aac.build(aac.compose(*args.overrides, "t_final=0.3", "output.progress=false"))
    simulated(warm)

    batch_walls = [simulated(aac.build(cfg))[1] for _ in range(args.repeats)]
    one = statistics.median(simulated(built_alone(built, alone_overrides, 0))[1] for _ in range(max(3, args.repeats)))
    batch = len(built.x0)
    buckets = _buckets(batch)

    def evaluation(rates, t, parts, runs) -> str:  # _RowRates(t, parts, runs): by the rows it takes
        return next(label for label, fewest in buckets if len(runs) >= fewest)

    timers, undo = Timers(), []
    for label, owner, name in PIECES:
        patch(owner, name, evaluation if label == "evaluations" else label, timers, undo)
    try:
        experiment = aac.build(cfg)
        timers.stack.append(REST)
        timers.last = time.perf_counter()
        result, instrumented = simulated(experiment)
        timers._charge()
        timers.stack.pop()
        timers.calls[REST] += 1
    finally:
        for owner, name, original in reversed(undo):
            setattr(owner, name, original)
    wall = statistics.median(batch_walls)
    print(f"{' '.join(args.overrides)}: B = {batch}, nfe {result.nfe}, {result.run_status.count('diverged')} diverged"
          f" | threads {torch.get_num_threads()} | torch {torch.__version__}")
    print(f"batch {wall:.2f} s (median of {args.repeats}; instrumented {instrumented:.2f} s), one run {one:.3f} s: "
          f"{wall / one:.1f}x\n")
    print("| piece | calls | time (s) | share | ms a call | in one-run times |")
    print("|---|---|---|---|---|---|")
    for key in [label for label, _ in buckets] + [label for label, _, _ in PIECES[1:]] + [REST]:
        calls, spent = timers.calls[key], timers.total.get(key, 0.0)
        if not calls:
            continue
        print(f"| {key} | {calls} | {spent:.3f} | {spent / instrumented:.0%} | {spent / calls * 1e3:.3f} | "
              f"{spent / one:.1f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
