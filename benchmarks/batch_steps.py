"""Batches against one run, with each run's own step sizes (solver.per_run: true) and with one step shared by the
batch (false), measured side by side in one process:

    python benchmarks/batch_steps.py [--repeats 3] [--cases wmr_spread,wmr_mc,ibvs_mc] [--modes true,false]

For each case and mode: the median wall time of the batch over the repeats, that of one run (the batch's run 0
alone) and their ratio; the right-hand-side evaluations; with per-run steps, the median member's accepted steps
against the same member run alone (the median member is the run whose accepted steps are the batch's median; it is
run alone from its own initial state and true parameters). Threads as aac-run sets them (threads: auto).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

import aac_torch as aac
from aac_torch.torch_settings import set_threads

CASES = {  # name -> (overrides of the batch, overrides of the run alone)
    "wmr_spread": (["batch.size=1024"], []),  # the default spread 0.1: some members turn stiff, then run away
    "wmr_mc": (["batch=monte_carlo", "batch.size=1024"], []),
    "ibvs_mc": (["experiment=ibvs_paper", "batch=monte_carlo"], ["experiment=ibvs_paper"]),
}


def timed(overrides: list[str]) -> tuple[aac.Result, float, aac.Experiment]:
    cfg = aac.compose(*overrides, "output.progress=false")
    experiment = aac.build(cfg)
    set_threads(cfg.threads, experiment.state_numbers)
    started = time.perf_counter()
    result = aac.run(experiment)
    return result, time.perf_counter() - started, experiment


def member_alone(experiment: aac.Experiment, overrides: list[str], run: int) -> aac.Result:
    """Run ``run`` of a batch alone: its initial state and true parameters, everything else as configured."""
    cfg = aac.compose(*overrides, "output.progress=false")
    alone = aac.build(cfg)
    alone.x0 = experiment.x0[run:run + 1].clone()
    theta = experiment.system.plant.theta_true
    if theta.ndim == 2:
        alone.system.plant.set_theta_true(theta[run])
    set_threads(cfg.threads, alone.state_numbers)
    return aac.run(alone)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--modes", default="true,false", help="the values of solver.per_run to measure")
    args = parser.parse_args(argv)
    print(f"nproc {os.cpu_count()} | torch {torch.__version__} | load average at start {os.getloadavg()[0]:.1f}")
    print("| case | solver.per_run | B | batch wall median (s) | one run median (s) | ratio | nfe batch | nfe one | "
          "successes | median member's steps: batch / alone |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.cases.split(","):
        batch_overrides, alone_overrides = CASES[name]
        for per_run in args.modes.split(","):
            mode = [f"solver.per_run={per_run}"]
            walls, ones = [], []
            for _ in range(args.repeats):  # batch and one run interleaved: the machine's drift hits both
                result, wall, experiment = timed(batch_overrides + mode)
                one, one_wall, _ = timed(alone_overrides + mode)
                walls.append(wall)
                ones.append(one_wall)
            steps = result.metrics["accepted_steps"]
            member = "-"
            if steps is not None:
                median = statistics.median_low(steps)
                run = steps.index(median)
                alone = member_alone(experiment, alone_overrides + mode, run)
                member = f"{median} / {alone.metrics['accepted_steps'][0]} (run {run})"
            summary = result.metrics["summary"]
            print(f"| {name} | {per_run} | {len(result.metrics['run_status'])} | {statistics.median(walls):.2f} | "
                  f"{statistics.median(ones):.2f} | {statistics.median(walls) / statistics.median(ones):.1f} | "
                  f"{result.metrics['nfe']} | {one.metrics['nfe']} | {summary['successes']}/{summary['runs']} | "
                  f"{member} |", flush=True)
    print(f"load average at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
