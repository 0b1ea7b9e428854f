"""Where a batch's step iterations go: each run's step attempts per segment, and what other schedules would take.

    python benchmarks/batch_iterations.py [overrides ...]      # default: batch.size=1024 (the default spread)

The per-run solver steps every run of a batch together, one iteration per step attempt, and the runs meet at every
stack recording (a segment's end), so a batch takes, per segment, the attempts of its slowest run there. (Counted per call
of the stepper: a window of segments, one segment where some run's stack changes at every recording, as in the
default 1024-run batch.) This prints that count, measured (the sum over calls of the largest attempts), beside what
the same attempts would cost
scheduled otherwise: without the runs that diverged; fully asynchronous (the most attempts of any one run); and
asynchronous with the runs at most ``lag`` segments apart (a simulation of that schedule over the measured counts).
Each iteration costs about the same whatever its rows (a few ms, the evaluations' Python and dispatch overhead), so
these counts are the wall time's shape.
"""

from __future__ import annotations

import sys

import numpy as np
import torch

import aac_torch as aac
from aac_torch import stepper
from aac_torch.torch_settings import set_threads


def attempts_per_segment(overrides: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(calls, B) step attempts of each run in each call of the stepper, and the (B,) mask of diverged runs."""
    deltas = []
    original = stepper.AdaptiveStepper.advance_through

    def counted(self, *args, **kwargs):
        before = self.accepted + self.rejected
        out = original(self, *args, **kwargs)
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
    return np.stack(deltas), np.array([status == "diverged" for status in result.metrics["run_status"]])


def lagged(attempts: np.ndarray, lag: int) -> tuple[int, int]:
    """(iterations, iterations at which some run ends a segment) of an asynchronous schedule: every run steps while
    it is fewer than ``lag`` segments ahead of the slowest, and moves to its next segment when its attempts there are
    done."""
    segments, runs = attempts.shape
    segment, left, iterations, ends = np.zeros(runs, int), attempts[0].copy(), 0, 0
    while (segment < segments).any():
        stepping = (segment < segments) & (segment < segment.min() + lag) & (left > 0)
        iterations += bool(stepping.any())
        left[stepping] -= 1
        ended = False
        while True:
            done = (segment < segments) & (left <= 0) & (segment < segment.min() + lag)
            if not done.any():
                break
            ended = True
            segment[done] += 1
            ahead = done & (segment < segments)
            left[ahead] = attempts[segment[ahead], np.nonzero(ahead)[0]]
        ends += ended
    return iterations, ends


def main(argv: list[str]) -> None:
    overrides = argv or ["batch.size=1024"]
    attempts, diverged = attempts_per_segment(overrides)
    print(f"aac-run {' '.join(overrides)}: {attempts.shape[0]} solver calls, {attempts.shape[1]} runs, "
          f"{int(diverged.sum())} diverged | torch {torch.__version__}")
    print("| schedule | step iterations | of which some run ends a segment |")
    print("|---|---|---|")
    print(f"| measured: the slowest run of each segment | {int(attempts.max(axis=1).sum())} | |")
    if diverged.any() and not diverged.all():
        print(f"| the same without the diverged runs | {int(attempts[:, ~diverged].max(axis=1).sum())} | |")
    print(f"| the median run alone | {int(np.median(attempts.sum(axis=0)))} | |")
    print(f"| fully asynchronous: the run with the most attempts | {int(attempts.sum(axis=0).max())} | |")
    for lag in (4, 16, 64):
        iterations, ends = lagged(attempts, lag)
        print(f"| asynchronous, runs at most {lag} segments apart | {iterations} | {ends} |")


if __name__ == "__main__":
    main(sys.argv[1:])
