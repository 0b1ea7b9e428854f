"""Set-up time, wall time and peak memory of whole ``aac-run`` processes against the horizon: a long run must start at
once, cost time in proportion to its horizon, and keep memory flat.

    python benchmarks/long_run_memory.py [--horizons 100,1000,10000] [overrides ...]

For each horizon, first in this process: the time from calling ``aac.run`` to the end of the first segment (0.1 s of
simulated time: what a user waits before anything moves), whatever the horizon. Then the real CLI (TensorBoard,
metrics.json, trajectory.npz and figures included) in its own process under a fresh folder: its peak resident set
(ru_maxrss), its wall time, the wall time per simulated second, and how many samples trajectory.npz kept
(output.max_samples bounds them; TensorBoard is streamed to disk sample by sample).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MEASURE = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=False); "
           "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")


class _FirstSegment:
    """A progress object that stops the run at its first update and remembers when that came."""

    def update(self, seconds):
        self.at = time.perf_counter()
        raise KeyboardInterrupt


def time_to_first_segment(overrides: list[str], horizon: float) -> float:
    import aac_torch as aac  # noqa: PLC0415 - only here: the CLI runs below import it in their own processes

    experiment = aac.build(aac.compose(*overrides, f"t_final={horizon:g}"))
    progress = _FirstSegment()
    started = time.perf_counter()
    aac.run(experiment, progress=progress)
    return progress.at - started


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", default="100,1000,10000")
    parser.add_argument("overrides", nargs="*", default=["experiment=wmr_paper"])
    args = parser.parse_args(argv)
    print("| t_final (s) | to the first segment (s) | peak RSS (MiB) | wall (s) | wall per simulated s (ms) | "
          "samples in trajectory.npz | status | overrides |")
    print("|---|---|---|---|---|---|---|---|")
    for horizon in [float(h) for h in args.horizons.split(",")]:
        first = time_to_first_segment(args.overrides, horizon)
        with tempfile.TemporaryDirectory() as folder:
            command = [sys.executable, "-m", "aac_torch", *args.overrides, f"t_final={horizon:g}",
                       f"hydra.run.dir={folder}/run", "output.progress=false"]
            started = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", MEASURE, *command], capture_output=True, text=True)
            wall = time.perf_counter() - started
            peak_kib = int(out.stdout.strip().splitlines()[-1])
            run = Path(folder) / "run"
            status = json.loads((run / "metrics.json").read_text())["status"] if (run / "metrics.json").exists() \
                else f"no metrics.json: {out.stderr.strip()[-200:]}"
            samples = np.load(run / "trajectory.npz")["t"].size if (run / "trajectory.npz").exists() else 0
        print(f"| {horizon:g} | {first:.3f} | {peak_kib / 1024:.0f} | {wall:.1f} | {1000 * wall / horizon:.1f} | "
              f"{samples} | {status} | {' '.join(args.overrides)} |", flush=True)


if __name__ == "__main__":
    main()
