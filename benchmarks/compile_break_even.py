"""When ``solver.compile=true`` pays for itself: eager and compiled runs side by side, the compiler's cache cold.

    python benchmarks/compile_break_even.py [--repeats 3] [overrides ...]     # default: the WMR paper run

In one process, with torch's inductor cache in a fresh temporary folder (a cold cache, as on a new machine or after
an upgrade of torch): the eager run, timed ``--repeats`` times; the first compiled run (which compiles); the compiled
run again, timed ``--repeats`` times (compiled code in memory). Then a second process with the same, now warm, disk
cache times its first compiled run (what a later ``aac-run solver.compile=true`` pays). The simulation alone is
timed (``aac.run`` without outputs), medians. The break-even is the number of runs of one process after which the
compiled ones have cost less in all: n >= (first - compiled) / (eager - compiled).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

SCRIPT = """
import json, sys, time
import aac_torch as aac
from aac_torch.torch_settings import set_threads
overrides, repeats = json.loads(sys.argv[1]), int(sys.argv[2])
def timed(extra):
    experiment = aac.build(aac.compose(*overrides, *extra))
    set_threads(experiment.config.threads, experiment.state_numbers)
    started = time.perf_counter()
    aac.run(experiment)
    return time.perf_counter() - started
times = {"first compiled": timed(["solver.compile=true"])}
times["eager"] = [timed([]) for _ in range(repeats)] if repeats else []
times["compiled"] = [timed(["solver.compile=true"]) for _ in range(repeats)] if repeats else []
print(json.dumps(times))
"""


def child(overrides: list[str], repeats: int, cache: str) -> dict:
    process = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(overrides), str(repeats)], capture_output=True,
                             text=True, env={**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache})
    if process.returncode != 0:
        raise SystemExit(process.stderr[-2000:])
    return json.loads(process.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args(argv)
    overrides = args.overrides or ["experiment=wmr_paper"]
    with tempfile.TemporaryDirectory() as cache:
        started = time.perf_counter()
        cold = child(overrides, args.repeats, cache)
        warm = child(overrides, 0, cache)
        total = time.perf_counter() - started
    eager, compiled = statistics.median(cold["eager"]), statistics.median(cold["compiled"])
    print(f"overrides {' '.join(overrides)} | nproc {os.cpu_count()} | {args.repeats} repeats, medians | "
          f"{total:.0f} s in all")
    print("| run | simulation (s) |")
    print("|---|---|")
    print(f"| eager | {eager:.3g} |")
    print(f"| compiled, first run, cold cache | {cold['first compiled']:.3g} |")
    print(f"| compiled, first run of a later process, warm cache | {warm['first compiled']:.3g} |")
    print(f"| compiled, later runs | {compiled:.3g} |")
    for name, first in (("cold", cold["first compiled"]), ("warm", warm["first compiled"])):
        if eager > compiled:
            print(f"break-even, {name} cache: {(first - compiled) / (eager - compiled):.1f} runs of one process")
        else:
            print(f"break-even, {name} cache: never (compiled runs are not faster)")


if __name__ == "__main__":
    main()
