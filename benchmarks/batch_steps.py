"""Batches against one run, with each run's own step sizes (solver.per_run: true) and with one step shared by the
batch (false), measured side by side in one process:

    python benchmarks/batch_steps.py [--repeats 3] [--cases wmr_spread,wmr_mc,ibvs_mc] [--modes true,false]
    python benchmarks/batch_steps.py --tree DIR [--repeats 3] [--cases ...]   # against another source tree

For each case and mode: the median wall time of the batch over the repeats, that of one run (the batch's run 0
alone) and their ratio; the right-hand-side evaluations; with per-run steps, the median member's accepted steps
against the same member run alone (the median member is the run whose accepted steps are the batch's median; it is
run alone from its own initial state and true parameters). Threads as aac-run sets them (threads: auto).

``--tree DIR`` times each case's batch and its one run in processes of their own, this tree's and DIR's (e.g. a
``git archive`` of an older commit, with DIR/aac_torch/conf a link to DIR/conf) alternately, with the same virtual
environment and each tree's own defaults (its solver, its per-run steps or not): ``simulate`` alone, after a 0.3 s
warm-up run. It prints both trees' medians and ratios, and this tree's batch time over DIR's, so that a batch can be
compared with the same batch on an earlier tree even where one run got faster.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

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


def built_alone(experiment: aac.Experiment, overrides: list[str], run: int) -> aac.Experiment:
    """Run ``run`` of a batch as an experiment of its own: its initial state and true parameters, everything else as
    ``overrides`` configure it."""
    alone = aac.build(aac.compose(*overrides, "output.progress=false"))
    alone.x0 = experiment.x0[run:run + 1].clone()
    theta = experiment.system.plant.theta_true
    if theta.ndim == 2:
        alone.system.plant.set_theta_true(theta[run])
    return alone


def member_alone(experiment: aac.Experiment, overrides: list[str], run: int) -> aac.Result:
    """Run ``run`` of a batch alone (:func:`built_alone`), with the threads aac-run sets."""
    alone = built_alone(experiment, overrides, run)
    set_threads(alone.config.threads, alone.state_numbers)
    return aac.run(alone)


TIMED = """
import sys, time
import aac_torch as aac
from aac_torch.torch_settings import set_threads
overrides = [*sys.argv[1:], "output.progress=false"]
cfg = aac.compose(*overrides)
experiment = aac.build(cfg)
set_threads(cfg.threads, experiment.state_numbers)
warm = aac.build(aac.compose(*overrides, "t_final=0.3"))
aac.simulate(warm.system, warm.x0, warm.t_final, warm.dt_sample, warm.solver, limits=warm.limits)
started = time.perf_counter()
aac.simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample, experiment.solver,
             limits=experiment.limits)
print(time.perf_counter() - started)
"""


def timed_in(tree: Path | None, overrides: list[str]) -> float:
    """``simulate``'s wall time of the experiment of ``overrides`` in a process of its own, on ``tree`` (None: this
    one) first on PYTHONPATH."""
    env = dict(os.environ)
    root = tree if tree is not None else Path(__file__).resolve().parents[1]
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(root), env.get("PYTHONPATH")]))
    process = subprocess.run([sys.executable, "-c", TIMED, *overrides], env=env, capture_output=True, text=True,
                             cwd=root)
    if process.returncode != 0:
        raise SystemExit(f"batch_steps: {overrides} on {root} exited {process.returncode}:\n{process.stderr[-2000:]}")
    return float(process.stdout.split()[-1])


def against(tree: Path, cases: list[str], repeats: int) -> None:
    print(f"| case | B | tree | batch median (s) | one run median (s) | ratio | batch / {tree}'s |")
    print("|---|---|---|---|---|---|---|")
    for name in cases:
        batch_overrides, alone_overrides = CASES[name]
        times: dict[Path | None, tuple[list[float], list[float]]] = {None: ([], []), tree: ([], [])}
        for _ in range(repeats):  # the trees alternate: the machine's drift hits both
            for root, (walls, ones) in times.items():
                walls.append(timed_in(root, batch_overrides))
                ones.append(timed_in(root, alone_overrides))
        theirs = statistics.median(times[tree][0])
        batch = aac.build(aac.compose(*batch_overrides)).x0.shape[0]
        for root, (walls, ones) in times.items():
            wall, one = statistics.median(walls), statistics.median(ones)
            print(f"| {name} | {batch} | {root or 'this tree'} | {wall:.2f} | {one:.3f} | {wall / one:.1f} | "
                  f"{wall / theirs:.2f} |", flush=True)
    print(f"load average at end {os.getloadavg()[0]:.1f}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--modes", default="true,false", help="the values of solver.per_run to measure")
    parser.add_argument("--tree", type=Path, help="another source tree to time the same cases on, alternately")
    args = parser.parse_args(argv)
    print(f"nproc {os.cpu_count()} | torch {torch.__version__} | load average at start {os.getloadavg()[0]:.1f}")
    if args.tree is not None:
        if not (args.tree / "aac_torch" / "conf").is_dir():
            raise SystemExit(f"batch_steps: --tree {args.tree} needs {args.tree}/aac_torch/conf (a link to its conf/)")
        against(args.tree, args.cases.split(","), args.repeats)
        return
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
