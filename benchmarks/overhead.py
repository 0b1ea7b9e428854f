"""The per-run overhead of ``aac-run``: a short run and the default paper run, end to end, and their phases.

    python benchmarks/overhead.py                    # 5 of each: aac-run t_final=0.1, and aac-run (20 s, WMR)
    python benchmarks/overhead.py --runs 9
    python benchmarks/overhead.py --tree /tmp/main   # also another source tree, interleaved with this one
    python benchmarks/overhead.py --case aac-run --case "aac-run batch.size=1024"   # a 1024-run batch beside one run

Each run is a fresh process, ``python -m aac_torch`` (what ``aac-run`` starts) in a temporary folder, timed from
outside (start to exit: the "end to end" figure); its metrics.json's ``timings`` (docs/cli.md#timings) gives the
phases. "outside" is end to end less the timings' total: the interpreter's start and exit. The runs of the cases (and
of the trees) are interleaved, A B A B ..., so that the load of a shared machine falls on every one alike. Medians
over the runs; "outputs / simulate" is the median over the runs of (figures + tensorboard) / simulate.

``--tree DIR`` runs another checkout (e.g. ``git archive main``) with DIR first on PYTHONPATH, so with the same
virtual environment; DIR/aac_torch/conf must exist (a link to DIR/conf, as an installed package has it). A tree whose
metrics.json has no ``timings`` (before they existed) shows its end-to-end time only.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = {"aac-run t_final=0.1": ["t_final=0.1"], "aac-run": [],
         # the batches of issue 13 (asked for by --case); the spread batch's runaways make it exit 3 ("diverged")
         "aac-run batch.size=1024": ["batch.size=1024"],
         "aac-run batch=monte_carlo batch.size=1024": ["batch=monte_carlo", "batch.size=1024"],
         "aac-run experiment=ibvs_paper": ["experiment=ibvs_paper"],
         "aac-run experiment=ibvs_paper batch=monte_carlo": ["experiment=ibvs_paper", "batch=monte_carlo"]}
DEFAULT_CASES = ("aac-run t_final=0.1", "aac-run")
DIVERGED = 3  # aac_torch.cli.EXIT_CODES["diverged"]: the run ended "diverged", every output written
PHASES = ("import", "compose", "build", "simulate", "metrics", "tensorboard", "figures", "writing", "total")


def one_run(overrides: list[str], tree: Path | None, extra: list[str]) -> dict:
    """One process end to end: its wall time, exit status and metrics.json's timings."""
    with tempfile.TemporaryDirectory(prefix="aac_overhead_") as folder:
        env = dict(os.environ)
        if tree is not None:
            env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(tree), env.get("PYTHONPATH")]))
        command = [sys.executable, "-m", "aac_torch", f"hydra.run.dir={folder}/run", *overrides, *extra]
        started = time.perf_counter()
        process = subprocess.run(command, cwd=folder, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - started
        if process.returncode not in (0, DIVERGED):
            raise SystemExit(f"overhead: {' '.join(command)} exited {process.returncode}:\n{process.stderr[-2000:]}")
        metrics = json.loads((Path(folder) / "run" / "metrics.json").read_text())
    return {"end_to_end": wall, "timings": metrics.get("timings") or {}, "wall_time_s": metrics["wall_time_s"]}


def summary(runs: list[dict]) -> dict:
    """Medians over the runs: end to end, outside, each phase, and (figures + tensorboard) / simulate."""
    median = statistics.median
    result = {"end_to_end": median(run["end_to_end"] for run in runs)}
    timed = [run["timings"] for run in runs if run["timings"]]
    if timed:
        for phase in PHASES:
            if all(phase in timings for timings in timed):
                result[phase] = median(timings[phase] for timings in timed)
        result["outside"] = median(run["end_to_end"] - run["timings"]["total"] for run in runs)
        ratios = [(timings.get("figures", 0.0) + timings.get("tensorboard", 0.0)) / timings["simulate"]
                  for timings in timed if timings.get("simulate")]
        if ratios:
            result["outputs / simulate"] = median(ratios)
    return result


def report(results: dict[tuple[str, str], list[dict]]) -> str:
    rows = [f"{len(next(iter(results.values())))} runs of each; medians (s)", ""]
    columns = list(results)
    names = ["end_to_end", "outside", *PHASES, "outputs / simulate"]
    summaries = {column: summary(results[column]) for column in columns}
    header = ["", *(f"{case} [{tree}]" for case, tree in columns)]
    table = [header, ["---"] * len(header)]
    for name in names:
        if any(name in summaries[column] for column in columns):
            cells = [f"{summaries[column][name]:.3f}" if name in summaries[column] else "" for column in columns]
            table.append([name, *cells])
    rows += ["| " + " | ".join(row) + " |" for row in table]
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="runs of each case (and tree); the medians are over them")
    parser.add_argument("--tree", action="append", type=Path, default=[],
                        help="another source tree to run beside this one (repeatable)")
    parser.add_argument("--case", action="append", choices=list(CASES), help="only these cases (repeatable)")
    parser.add_argument("extra", nargs="*", help="overrides added to every run, e.g. output.figures=false")
    args = parser.parse_args()
    if args.runs < 1:
        parser.error(f"--runs: expected a positive count, got {args.runs}")
    for tree in args.tree:
        if not (tree / "aac_torch" / "conf").exists():
            parser.error(f"--tree: expected a source tree with aac_torch/conf (a link to conf/), got {tree}")
    trees = {"this tree": None, **{str(tree): tree.resolve() for tree in args.tree}}
    cases = {name: CASES[name] for name in (args.case or DEFAULT_CASES)}
    results: dict[tuple[str, str], list[dict]] = {(case, tree): [] for case in cases for tree in trees}
    print(f"# {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}; extra overrides: {' '.join(args.extra) or 'none'}", flush=True)
    for index in range(args.runs):
        for case, overrides in cases.items():
            for tree_name, tree in trees.items():
                run = one_run(overrides, tree, args.extra)
                results[(case, tree_name)].append(run)
                print(f"run {index + 1}/{args.runs} {case} [{tree_name}]: {run['end_to_end']:.3f} s end to end",
                      file=sys.stderr, flush=True)
    print(report(results))


if __name__ == "__main__":
    main()
