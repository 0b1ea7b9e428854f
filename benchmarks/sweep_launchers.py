"""A gain sweep with hydra/launcher=batched beside the basic launcher and one job, end to end, in one run:

    python benchmarks/sweep_launchers.py [--repeats 3] [--points 64] [--basic-points] [--against TREE]
                                         [--sweep KEY=V1,V2,...] [overrides ...]

Each case is a fresh ``python -m aac_torch`` process timed from start to exit (imports, composition, every job's
integration and outputs), the cases interleaved repeat by repeat so that a noisy machine's load falls on all of
them; medians, and each median over that of one job (the default run, ``aac-run`` with the overrides). The sweeps:
the 3 x 3 grid ``critic.gamma_c=5,10,20 actor.gamma_a2=5,10.9,20`` with the batched and the basic launchers, and a
``--points``-point grid (gamma_c x gamma_a2, evenly spaced, both axes sqrt(points) long) with the batched launcher
(with the basic one too under ``--basic-points``: minutes). Extra overrides (``output.figures=false``) go to every
case. ``--against TREE`` times every case also with another checkout of aac_torch first on PYTHONPATH (the tree
before a change, say), interleaved with this one's, each tree's ratios over its own one job. ``--sweep`` (repeatable)
adds a sweep of one's own, with both launchers (``--sweep cost.R=0.5,1,2,4``: a sweep over the cost's weights).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SWEEP_3X3 = ["critic.gamma_c=5,10,20", "actor.gamma_a2=5,10.9,20"]


def grid(points: int) -> list[str]:
    side = max(2, round(math.sqrt(points)))
    gains = [f"{5 + 15 * i / (side - 1):.4g}" for i in range(side)]
    return [f"critic.gamma_c={','.join(gains)}", f"actor.gamma_a2={','.join(gains)}"]


def timed(arguments: list[str], folder: Path, tree: str | None = None) -> float:
    environment = {**os.environ, "PYTHONWARNINGS": "ignore"}
    if tree is not None:
        environment["PYTHONPATH"] = os.pathsep.join([tree, *filter(None, [os.environ.get("PYTHONPATH")])])
    started = time.perf_counter()
    process = subprocess.run([sys.executable, "-m", "aac_torch", *arguments], cwd=folder, capture_output=True,
                             text=True, env=environment)
    elapsed = time.perf_counter() - started
    if process.returncode != 0:
        raise SystemExit(f"{' '.join(arguments)}: exit {process.returncode}\n{process.stderr[-2000:]}")
    return elapsed


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--points", type=int, default=64)
    parser.add_argument("--basic-points", action="store_true", help="the --points sweep with the basic launcher too")
    parser.add_argument("--against", metavar="TREE", help="another checkout, timed beside this one")
    parser.add_argument("--sweep", action="append", default=[], metavar="KEY=V1,V2,...",
                        help="a sweep of one's own, with both launchers (repeatable: its keys' grid)")
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args(argv)
    large = grid(args.points)
    jobs = len(large[0].split(",")) * len(large[1].split(","))
    cases = {"one job (aac-run)": [],
             "3 x 3 sweep, batched": ["-m", "hydra/launcher=batched", *SWEEP_3X3],
             "3 x 3 sweep, basic": ["-m", *SWEEP_3X3],
             f"{jobs}-point sweep, batched": ["-m", "hydra/launcher=batched", *large]}
    if args.basic_points:
        cases[f"{jobs}-point sweep, basic"] = ["-m", *large]
    if args.sweep:
        cases[f"{' '.join(args.sweep)}, batched"] = ["-m", "hydra/launcher=batched", *args.sweep]
        cases[f"{' '.join(args.sweep)}, basic"] = ["-m", *args.sweep]
    trees = {"this tree": None, **({args.against: str(Path(args.against).resolve())} if args.against else {})}
    times = {(tree, name): [] for tree in trees for name in cases}
    with tempfile.TemporaryDirectory() as scratch:
        for repeat in range(args.repeats):
            for index, (name, arguments) in enumerate(cases.items()):
                for number, (tree, path) in enumerate(trees.items()):
                    folder = Path(scratch) / f"{repeat}_{index}_{number}"
                    folder.mkdir()
                    times[tree, name].append(timed([*arguments, *args.overrides], folder, path))
                    print(f"  repeat {repeat + 1}, {tree}, {name}: {times[tree, name][-1]:.2f} s", file=sys.stderr)
    print(f"nproc {os.cpu_count()} | python {sys.version.split()[0]} | overrides {' '.join(args.overrides) or '-'}"
          f" | {args.repeats} repeats, medians")
    print("| tree | case | jobs | end to end (s) | / one job |")
    print("|---|---|---|---|---|")
    for tree in trees:
        one = statistics.median(times[tree, "one job (aac-run)"])
        for name, arguments in cases.items():
            count = 1 if not arguments else math.prod(len(item.split("=", 1)[1].split(",")) for item in arguments
                                                       if "=" in item and "," in item)
            median = statistics.median(times[tree, name])
            print(f"| {tree} | {name} | {count} | {median:.2f} | {median / one:.2f} |")


if __name__ == "__main__":
    main()
