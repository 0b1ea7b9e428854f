"""Where a batch's step iterations go: each run's step attempts per call of the stepper, and what other schedules
would take.

    python benchmarks/batch_iterations.py [overrides ...]      # default: batch.size=1024 (the default spread)

The per-run solver steps every run of a batch together, one iteration per step attempt, through a window of
segments per call (one segment at a time while the stacks fill), each run settling its own segment ends inside the
call; the runs meet at each call's end, so a batch takes, per call, the attempts of its slowest run there. This
prints that count, measured (the sum over calls of the largest attempts), beside what the same attempts would cost
scheduled otherwise: without the runs that diverged, for the median run alone, and fully asynchronous (the most
attempts of any one run, as if one window held the whole horizon). Each iteration costs about the same whatever its
rows (a few ms, the evaluations' Python and dispatch overhead), so these counts are the wall time's shape.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import torch

import aac_torch as aac
from aac_torch import stepper
from aac_torch.torch_settings import set_threads


def attempts_per_segment(overrides: list[str]) -> tuple[np.ndarray, np.ndarray, list[tuple[int, float]]]:
    """(calls, B) step attempts of each run in each call of the stepper, the (B,) mask of diverged runs, and each
    call's (segments, wall seconds)."""
    deltas, calls = [], []
    original = stepper.AdaptiveStepper.advance_through

    def counted(self, times, *args, **kwargs):
        before = self.accepted + self.rejected
        started = time.perf_counter()
        out = original(self, times, *args, **kwargs)
        ends = kwargs.get("ends", args[2] if len(args) > 2 else ())
        calls.append((max(len(ends), 1), time.perf_counter() - started))
        deltas.append((self.accepted + self.rejected - before).numpy().copy())
        return out

    stepper.AdaptiveStepper.advance_through = counted
    try:
        cfg = aac.compose(*overrides, "output.progress=false")
        experiment = aac.build(cfg)
        set_threads(cfg.threads, experiment.state_numbers)
        result = aac.run(experiment)
    finally:
        stepper.AdaptiveStepper.advance_through = original
    return np.stack(deltas), np.array([status == "diverged" for status in result.metrics["run_status"]]), calls


def main(argv: list[str]) -> None:
    overrides = argv or ["batch.size=1024"]
    attempts, diverged, calls = attempts_per_segment(overrides)
    print(f"aac-run {' '.join(overrides)}: {attempts.shape[0]} solver calls, {attempts.shape[1]} runs, "
          f"{int(diverged.sum())} diverged | torch {torch.__version__}")
    print("| schedule | step iterations |")
    print("|---|---|")
    print(f"| measured: the slowest run of each call | {int(attempts.max(axis=1).sum())} |")
    single = np.array([segments == 1 for segments, _ in calls])
    if single.any() and not single.all():
        print(f"| of which in calls of one segment (stacks filling) | {int(attempts[single].max(axis=1).sum())} "
              f"(wall {sum(wall for (_, wall), one in zip(calls, single) if one):.2f} s, "
              f"of {sum(wall for _, wall in calls):.2f} s in the stepper) |")
    if diverged.any() and not diverged.all():
        print(f"| the same without the diverged runs | {int(attempts[:, ~diverged].max(axis=1).sum())} |")
    print(f"| the median run alone | {int(np.median(attempts.sum(axis=0)))} |")
    print(f"| fully asynchronous: the run with the most attempts | {int(attempts.sum(axis=0).max())} |")


if __name__ == "__main__":
    main(sys.argv[1:])
