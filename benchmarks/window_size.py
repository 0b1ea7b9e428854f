"""What a batch's window size costs and saves: the wall time, evaluations and peak RSS of one batch under several
caps of a window (``simulation._WINDOW_NUMBERS``, ``_WINDOW_SEGMENTS``), each in a process of its own so that its
peak RSS is its own:

    python benchmarks/window_size.py [--caps 25:64,25:256,26:256] [--repeats 2] [overrides ...]

A cap ``N:S`` is 2^N numbers of output and S segments; the default overrides are the default spread batch
(``batch.size=1024``). The caps alternate over the repeats, so the machine's drift hits each alike; the wall time is
the median of the repeats.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

ONE = """
import json, resource, sys, time
import aac_torch as aac
from aac_torch import simulation
from aac_torch.torch_settings import set_threads
numbers, segments, overrides = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
simulation._WINDOW_NUMBERS, simulation._WINDOW_SEGMENTS = 2 ** numbers, segments
cfg = aac.compose(*overrides, "output.progress=false")
experiment = aac.build(cfg)
set_threads(cfg.threads, experiment.state_numbers)
started = time.perf_counter()
result = aac.run(experiment)
print(json.dumps({"wall": time.perf_counter() - started, "nfe": result.metrics["nfe"],
                  "rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--caps", default="25:64,25:256,26:256")
    parser.add_argument("--repeats", type=int, default=2)
    args, overrides = parser.parse_known_args(argv)
    overrides = overrides or ["batch.size=1024"]
    caps = [tuple(int(part) for part in cap.split(":")) for cap in args.caps.split(",")]
    print(f"nproc {os.cpu_count()} | {' '.join(overrides)} | load average at start {os.getloadavg()[0]:.1f}")
    runs = {cap: [] for cap in caps}
    for _ in range(args.repeats):
        for numbers, segments in caps:
            out = subprocess.run([sys.executable, "-c", ONE, str(numbers), str(segments), *overrides],
                                 capture_output=True, text=True, check=True)
            runs[numbers, segments].append(json.loads(out.stdout.strip().splitlines()[-1]))
    print("| window cap | batch wall median (s) | evaluations | peak RSS (MiB) |")
    print("|---|---|---|---|")
    for (numbers, segments), results in runs.items():
        print(f"| 2^{numbers} numbers, {segments} segments | {statistics.median(r['wall'] for r in results):.2f} | "
              f"{results[-1]['nfe']} | {max(r['rss'] for r in results):.0f} |")
    print(f"load average at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
