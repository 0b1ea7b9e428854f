"""Peak memory of whole ``aac-run`` processes against the horizon: a long run must keep memory flat.

    python benchmarks/long_run_memory.py [--horizons 20,100,1000] [overrides ...]

Each horizon runs the real CLI (TensorBoard, metrics.json, trajectory.npz and figures included) in its own process
under a fresh folder and reports that process's peak resident set (ru_maxrss), its wall time, and how many samples
trajectory.npz kept (output.max_samples bounds them; TensorBoard is streamed to disk sample by sample).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MEASURE = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=False); "
           "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", default="20,100,1000")
    parser.add_argument("overrides", nargs="*", default=["experiment=wmr_paper"])
    args = parser.parse_args(argv)
    print(f"| t_final (s) | peak RSS (MiB) | wall (s) | samples in trajectory.npz | status | overrides |")
    print("|---|---|---|---|---|---|")
    for horizon in [float(h) for h in args.horizons.split(",")]:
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
        print(f"| {horizon:g} | {peak_kib / 1024:.0f} | {wall:.1f} | {samples} | {status} | {' '.join(args.overrides)} |",
              flush=True)


if __name__ == "__main__":
    main()
