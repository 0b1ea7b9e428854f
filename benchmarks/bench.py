"""The framework beside the NumPy/SciPy reference (benchmarks/numpy_reference.py), on the paper experiments.

    python benchmarks/bench.py            # the full table (slow: the batches take many minutes)
    python benchmarks/bench.py --quick    # a smoke run: 2 s horizons, small batches, one repeat

For each case both sides run the same problem (every number read from the framework's composed config): first one
run each, whose final states (x, Wc, Wa, theta_hat) must agree to 1e-4 over the runs that finished ok (both sides
must have frozen the same runaways, limits.error_ratio); then the timed repeats, framework and NumPy
interleaved (ABAB...) so that the load of a noisy machine falls on both. Times are of the simulation alone
(``aac_torch.simulation.simulate`` and ``numpy_reference.simulate``, both sampling every dt_sample; no TensorBoard,
no figures, no config composition). Medians over the repeats; the ratio is framework / NumPy of the medians.

The compiled cases (``solver.compile=true``) compile during their first run, which the "first run" column shows; it
is then not one of the timed repeats, and no memory figure is given (the process holds the compiler's memory from
then on, above anything a run adds). The compiled code is cached on disk (torch's inductor cache), so the first run
of a later process compiles faster than that of the first one.

Wall time on a shared, noisy machine is stretched by other processes; the process CPU time (time.process_time, all
threads of this process) is given beside it and is the steadier figure there.

Memory: "peak RSS" is the peak resident set size of this process DURING one run minus its resident size just before
it (the kernel's high-water mark VmHWM, reset with /proc/self/clear_refs before the run), so it counts every
allocation of the run (torch's and NumPy's alike) and none of the imports, models or earlier runs.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy_reference as ref  # noqa: E402

from aac_torch.simulation import simulate  # noqa: E402

TOLERANCE = 1e-4

CASES = [  # name, overrides, repeats (full), overrides and repeats for --quick
    ("WMR, 1 run", ["experiment=wmr_paper"], 5, ["experiment=wmr_paper", "t_final=2"], 1),
    ("IBVS constant depth, 1 run", ["experiment=ibvs_paper"], 5, ["experiment=ibvs_paper", "t_final=2"], 1),
    # Monte Carlo (conf/batch/monte_carlo.yaml): x0 in a box of half-width 0.05 (WMR) / 0.02 (IBVS) and the true
    # parameters drawn from the experiment's theta_range; runs that run away (limits.error_ratio) are frozen on both
    # sides
    ("WMR, batch of {B}", ["experiment=wmr_paper", "batch=monte_carlo", "batch.size=1024"], 1,
     ["experiment=wmr_paper", "batch=monte_carlo", "batch.size=16", "t_final=2"], 1),
    ("IBVS constant depth, batch of {B}", ["experiment=ibvs_paper", "batch=monte_carlo", "batch.size=256"], 1,
     ["experiment=ibvs_paper", "batch=monte_carlo", "batch.size=8", "t_final=2"], 1),
    # solver.compile: every solver step, and the rest of a segment's tensor work, one compiled graph; the first run
    # compiles (its time is the "first run" column) and is not one of the timed repeats
    ("WMR, 1 run, compiled", ["experiment=wmr_paper", "solver.compile=true"], 5,
     ["experiment=wmr_paper", "t_final=2", "solver.compile=true"], 1),
    ("IBVS constant depth, 1 run, compiled", ["experiment=ibvs_paper", "solver.compile=true"], 5,
     ["experiment=ibvs_paper", "t_final=2", "solver.compile=true"], 1),
    ("WMR, batch of {B}, compiled", ["experiment=wmr_paper", "batch=monte_carlo", "batch.size=1024",
                                     "solver.compile=true"], 1,
     ["experiment=wmr_paper", "batch=monte_carlo", "batch.size=16", "t_final=2", "solver.compile=true"], 1),
    ("IBVS constant depth, batch of {B}, compiled", ["experiment=ibvs_paper", "batch=monte_carlo", "batch.size=256",
                                                     "solver.compile=true"], 1,
     ["experiment=ibvs_paper", "batch=monte_carlo", "batch.size=8", "t_final=2", "solver.compile=true"], 1),
]


def _status() -> dict:
    with open("/proc/self/status") as f:
        return {k: int(v.split()[0]) for k, v in (line.split(":", 1) for line in f) if k in ("VmHWM", "VmRSS")}


def measured(run):
    """(result, wall seconds, process CPU seconds, peak RSS increase in MiB) of run()."""
    gc.collect()
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # reset VmHWM to the current RSS
        before = _status()["VmRSS"]
    except OSError:
        before = None
    started, cpu = time.perf_counter(), time.process_time()
    result = run()
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu
    peak = (_status()["VmHWM"] - before) / 1024 if before is not None else float("nan")
    return result, wall, cpu, peak


def machine() -> str:
    model = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
                 platform.processor())
    import scipy

    return (f"nproc {os.cpu_count()} | CPU {model} | torch {torch.__version__} | "
            f"numpy {np.__version__} | scipy {scipy.__version__} | python {platform.python_version()} | "
            f"load average at start {os.getloadavg()[0]:.1f}")


def run_case(name, overrides, repeats):
    prob, experiment = ref.problem_from_overrides(overrides)
    name = name.format(B=prob.batch)
    print(f"  torch threads during the runs: {torch.get_num_threads()}")
    run_framework = lambda: simulate(experiment.system, experiment.x0, experiment.t_final,  # noqa: E731
                                     experiment.dt_sample, experiment.solver, limits=experiment.limits)
    run_numpy = lambda: ref.simulate(prob)  # noqa: E731
    # agreement first (these runs also give the memory figures and count as the first repeat)
    fw, fw_wall, fw_cpu, fw_mem = measured(run_framework)
    np_res, np_wall, np_cpu, np_mem = measured(run_numpy)
    frozen = [i for i, status in enumerate(fw.run_status) if status != "ok"]
    if fw.status not in ("ok", "diverged") or len(frozen) == len(fw.run_status):
        raise RuntimeError(f"{name}: the framework run ended {fw.status}: {fw.message}")
    if sorted(np.flatnonzero(~np_res.active).tolist()) != frozen:
        raise AssertionError(f"{name}: the framework froze runs {frozen}, NumPy {np.flatnonzero(~np_res.active)}")
    ok = [i for i, status in enumerate(fw.run_status) if status == "ok"]  # a frozen runaway is compared as run away
    diffs = ref.max_differences({k: v[ok] for k, v in np_res.final.items()},
                                {k: v[ok] for k, v in ref.framework_final(fw).items()})
    worst = max(diffs.values())
    if not worst <= TOLERANCE:
        raise AssertionError(f"{name}: final states differ by {diffs} (tolerance {TOLERANCE})")
    first_wall = fw_wall
    compiles = experiment.solver.compile
    if compiles:  # the first run compiled: it is no repeat, and the process holds the compiler's memory after it
        fw_mem = float("nan")
        fw_walls, np_walls, fw_cpus, np_cpus, extra = [], [], [], [], repeats
    else:
        fw_walls, np_walls, fw_cpus, np_cpus, extra = [fw_wall], [np_wall], [fw_cpu], [np_cpu], repeats - 1
    for _ in range(extra):
        _, wall, cpu, mem = measured(run_framework)
        fw_walls.append(wall), fw_cpus.append(cpu)
        _, wall, cpu, _ = measured(run_numpy)
        np_walls.append(wall), np_cpus.append(cpu)
    fw_med, np_med = statistics.median(fw_walls), statistics.median(np_walls)
    fw_cpu, np_cpu = statistics.median(fw_cpus), statistics.median(np_cpus)
    segments = np_res.segments
    row = dict(case=name, B=prob.batch, frozen=len(frozen), t_final=prob.t_final, repeats=repeats, first=first_wall,
               fw=fw_med, np=np_med,
               ratio=fw_med / np_med, fw_cpu=fw_cpu, np_cpu=np_cpu, cpu_ratio=fw_cpu / np_cpu, fw_nfe=fw.nfe, np_nfe=np_res.nfe, segments=segments,
               fw_us=1e6 * fw_med / fw.nfe, np_us=1e6 * np_med / np_res.nfe, fw_mem=fw_mem, np_mem=np_mem,
               diff=worst, fw_walls=fw_walls, np_walls=np_walls)
    print(f"  {name}: framework {', '.join(f'{w:.3g}' for w in fw_walls)} s (CPU {', '.join(f'{c:.3g}' for c in fw_cpus)}) "
          f"| numpy {', '.join(f'{w:.3g}' for w in np_walls)} s (CPU {', '.join(f'{c:.3g}' for c in np_cpus)}) "
          f"| max |diff| {worst:.1e} {({k: f'{v:.1e}' for k, v in diffs.items()})}", flush=True)
    return row


def tight_difference(overrides) -> float:
    """Max abs difference of the final x, Wc, Wa, theta_hat between the default tolerances and rtol = atol = 1e-10."""
    finals = []
    for extra in ([], ["solver.rtol=1e-10", "solver.atol=1e-10"]):
        _, experiment = ref.problem_from_overrides(overrides + extra)
        result = simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                          experiment.solver, limits=experiment.limits)
        finals.append(ref.framework_final(result))
    return max(float((finals[0][k] - finals[1][k]).abs().max()) for k in ref.FINAL_KEYS)


def table(rows) -> str:
    head = ("| case | B | frozen runs | t_final (s) | repeats | framework first run (s) | framework median (s) | "
            "NumPy median (s) | "
            "ratio fw/NumPy | CPU fw (s) | CPU NumPy (s) | CPU ratio | nfe fw | nfe NumPy | NumPy solver starts | "
            "us per nfe fw (all-in) | us per nfe NumPy (all-in) | peak RSS fw (MiB) | peak RSS NumPy (MiB) | "
            "max abs diff fw - NumPy (final x, Wc, Wa, theta_hat) | max abs diff default - 1e-10 tolerances |")
    sep = "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"
    lines = [head, sep]
    for r in rows:
        tight = "-" if r.get("tight") is None else f"{r['tight']:.1e}"
        fw_mem = "-" if math.isnan(r["fw_mem"]) else f"{r['fw_mem']:.0f}"
        lines.append(f"| {r['case']} | {r['B']} | {r['frozen']} | {r['t_final']:g} | {r['repeats']} | "
                     f"{r['first']:.3g} | {r['fw']:.3g} | "
                     f"{r['np']:.3g} | {r['ratio']:.3g} | {r['fw_cpu']:.3g} | {r['np_cpu']:.3g} | "
                     f"{r['cpu_ratio']:.3g} | {r['fw_nfe']} | {r['np_nfe']} | {r['segments']} | {r['fw_us']:.0f} | "
                     f"{r['np_us']:.0f} | {fw_mem} | {r['np_mem']:.0f} | {r['diff']:.1e} | {tight} |")
    kind = lambda r: (r["case"].split(",")[0], r["case"].endswith("compiled"))  # noqa: E731
    singles = {kind(r): r for r in rows if r["B"] == 1}
    for r in rows:
        single = singles.get(kind(r))
        if r["B"] > 1 and single is not None:
            lines.append(f"\n{r['case']}: {r['fw'] / single['fw']:.3g}x the time of one run "
                         f"(per-run throughput {r['B'] * single['fw'] / r['fw']:.3g}x)")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a smoke run: 2 s horizons, small batches, 1 repeat")
    parser.add_argument("--cases", default="", help=f"comma-separated case numbers (1-{len(CASES)}) to run; "
                        "default all")
    parser.add_argument("--threads", type=int, default=None, help="the framework's config key threads=N for every "
                        "case (0: torch's default); unset: the config's default")
    args = parser.parse_args(argv)
    chosen = {int(c) for c in args.cases.split(",") if c} or set(range(1, len(CASES) + 1))
    print(machine())
    print(f"command: python benchmarks/bench.py {' '.join(argv if argv is not None else sys.argv[1:])}".rstrip())
    rows = []
    for number, (name, overrides, repeats, quick_overrides, quick_repeats) in enumerate(CASES, start=1):
        if number not in chosen:
            continue
        if args.quick:
            overrides, repeats = quick_overrides, quick_repeats
        if args.threads is not None:
            overrides = overrides + [f"threads={args.threads}"]
        print(f"case {number}: {name.replace('{B}', 'B')} ({' '.join(overrides)})", flush=True)
        rows.append(run_case(name, overrides, repeats))
        if rows[-1]["B"] == 1:
            rows[-1]["tight"] = tight_difference(overrides)
            print(f"  default vs rtol = atol = 1e-10: max |diff| {rows[-1]['tight']:.1e}", flush=True)
    print()
    print(table(rows))
    print(f"\nload average at end {os.getloadavg()[0]:.1f}")
    return rows


if __name__ == "__main__":
    main()
