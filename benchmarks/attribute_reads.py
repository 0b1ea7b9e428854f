"""The parts the right-hand side reads, found on their classes (aac_torch/module_parts.py), against nn.Module's own
look-up, side by side in one process:

    python benchmarks/attribute_reads.py [--repeats 7] [--experiments wmr_paper,ibvs_paper]

For each experiment: the paper run's ``simulate`` with every :class:`~aac_torch.module_parts.Part` in place and with
every one taken off its class (each read then goes through ``nn.Module.__getattr__``), interleaved repeat by repeat;
the medians, their ratio, the reads that reach ``nn.Module.__getattr__`` per evaluation in each mode, and a check
that both modes give the same final state, bit for bit.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import time

import torch
from torch import nn

import aac_torch as aac
from aac_torch.module_parts import Part
from aac_torch.torch_settings import set_threads


@contextlib.contextmanager
def without_parts(system: nn.Module):
    """Inside the block, no Part on the classes of ``system``'s modules."""
    taken = {}
    for module in system.modules():
        for cls in type(module).__mro__:
            for name, value in list(vars(cls).items()):
                if isinstance(value, Part):
                    taken[cls, name] = value
                    delattr(cls, name)
    try:
        yield
    finally:
        for (cls, name), value in taken.items():
            setattr(cls, name, value)


def reads_per_evaluation(experiment: aac.Experiment) -> float:
    """Calls of nn.Module.__getattr__ per right-hand-side evaluation of one run."""
    original, count = nn.Module.__getattr__, [0]

    def counted(module, name):
        count[0] += 1
        return original(module, name)

    nn.Module.__getattr__ = counted
    try:
        result = simulated(experiment)[0]
    finally:
        nn.Module.__getattr__ = original
    return count[0] / result.nfe


def simulated(experiment: aac.Experiment) -> tuple[aac.SimulationResult, float]:
    started = time.perf_counter()
    result = aac.simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                          experiment.solver)
    return result, time.perf_counter() - started


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--experiments", default="wmr_paper,ibvs_paper")
    args = parser.parse_args(argv)
    print(f"nproc {os.cpu_count()} | torch {torch.__version__} | load average at start {os.getloadavg()[0]:.1f}")
    print("| experiment | with Parts (s) | without (s) | with / without | nn.Module.__getattr__ reads per "
          "evaluation, with / without | final states equal |")
    print("|---|---|---|---|---|---|")
    for name in args.experiments.split(","):
        cfg = aac.compose(f"experiment={name}", "output.progress=false")
        experiment = aac.build(cfg)
        set_threads(cfg.threads, experiment.state_numbers)
        times = {"with": [], "without": []}
        for _ in range(args.repeats):
            with_parts, seconds = simulated(experiment)
            times["with"].append(seconds)
            with without_parts(experiment.system):
                plain, seconds = simulated(experiment)
            times["without"].append(seconds)
        equal = all(torch.equal(a, b) for a, b in zip(with_parts.final_state, plain.final_state) if a is not None)
        reads = reads_per_evaluation(experiment)
        with without_parts(experiment.system):
            plain_reads = reads_per_evaluation(experiment)
        medians = {mode: statistics.median(values) for mode, values in times.items()}
        print(f"| {name} | {medians['with']:.4f} | {medians['without']:.4f} | "
              f"{medians['with'] / medians['without']:.3f} | {reads:.1f} / {plain_reads:.1f} | {equal} |")
    print(f"load average at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
