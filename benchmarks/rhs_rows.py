"""What one evaluation of the closed loop's right-hand side costs on R rows of a batch, as the per-run solver
evaluates it (``simulation._RowRates``: the rows' per-run parameters gathered, the stack's sums of those rows):

    python benchmarks/rhs_rows.py [--rows 1,10,60,200,1024] [overrides ...]

Median of 7 timings of 50 evaluations each, at the initial state of a batch of the largest R (default: the WMR
paper run, its default spread). The fixed cost (the smallest R) against the cost per row says how much a step of a
few stiff runs costs beside a step of the whole batch.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

import aac_torch as aac
from aac_torch.simulation import RunState, _RowRates


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", default="1,10,60,200,1024")
    args, overrides = parser.parse_known_args(argv)
    counts = [int(r) for r in args.rows.split(",")]
    experiment = aac.build(aac.compose(*overrides, f"batch.size={max(counts)}"))
    torch.set_default_dtype(experiment.dtype)
    system = experiment.system
    print(f"torch {torch.__version__} | threads {torch.get_num_threads()} | {' '.join(overrides) or 'wmr_paper'}")
    print("| rows | us per evaluation |")
    print("|---|---|")
    with torch.inference_mode():
        run = RunState.start(system, max(counts), experiment.x0.device)
        state = system.initial_state(experiment.x0)
        rates = _RowRates(system, run)
        for count in counts:
            runs = torch.arange(count)
            parts = tuple(part[:count] for part in state)
            t = torch.full((count,), 0.5, dtype=torch.float64)
            for _ in range(20):
                rates(t, parts, runs)
            timings = []
            for _ in range(7):
                started = time.perf_counter()
                for _ in range(50):
                    rates(t, parts, runs)
                timings.append((time.perf_counter() - started) / 50)
            print(f"| {count} | {statistics.median(timings) * 1e6:.0f} |")


if __name__ == "__main__":
    main()
