"""Wall time of ONE evaluation of the closed loop's right-hand side, and of one ``sample()`` of 100 times.

    PYTHONPATH=. .venv/bin/python benchmarks/rhs_eval.py [--calls 2000] [--experiments wmr_paper,ibvs_paper] [overrides]

For each paper experiment (built by ``aac_torch.experiment.build`` from the composed Hydra config, threads: 1 as
configured) a fixed state is made (:func:`synthetic_state`: weights away from zero, a full history stack with finite
excitation); at it and a 0-d time, ``system(t, state)`` is timed call by call and the median reported, and
``sample()`` of 100 sample times (the same state at each) is timed 20 times (median).
Also printed: a checksum of one evaluation's rates and of the samples; ``--save FILE`` stores both (torch.save) and
``--compare FILE`` prints the largest relative difference from a stored file, to compare two trees for equal results.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch


def compose(overrides):
    import aac_torch as aac

    return aac.compose(*overrides)


def synthetic_state(system, x0: torch.Tensor) -> tuple:
    """A fixed state away from the goal with non-trivial weights, and a full history stack (finite excitation), as
    (state, stack):
    the same on every tree (no integration, whose solver others change), so the results can be compared."""

    state = system.initial_state(x0)
    plant, b = system.plant, x0.shape[0]
    stack = system.new_stack(b)
    n, m = plant.n, plant.m
    k = torch.arange(system.basis.n_features, dtype=x0.dtype)
    t = torch.tensor(0.0, dtype=x0.dtype)
    for j in range(system.estimator.stack_size):
        xj = x0 + 0.05 * torch.sin(j + torch.arange(n, dtype=x0.dtype))
        uj = (0.3 * torch.cos(0.7 * j + torch.arange(m, dtype=x0.dtype))).expand(b, m)
        regressor, drift = plant.lip_regressor(xj, uj)
        stack.offer(regressor, plant.true_derivative(t, xj, uj, plant.initial_hidden(xj)) - drift, 0.1 * j)
    x = x0 + 0.1 * torch.cos(torch.arange(n, dtype=x0.dtype))
    wc = (1.0 + 0.1 * k).expand(b, -1).clone()
    gamma = state.Gamma * 0.5 + 0.01
    return (x, wc, 0.9 * wc, gamma, state.theta_hat * 1.05, state.J + 0.3, plant.initial_hidden(x)), stack


def measure(experiment_name: str, calls: int, overrides: list[str]) -> dict:
    from aac_torch.experiment import build
    from aac_torch.closed_loop import State
    from aac_torch.simulation import sample, stacked

    from aac_torch.torch_settings import set_threads

    cfg = compose([f"experiment={experiment_name}", *overrides])
    e = build(cfg)
    set_threads(cfg.threads, e.state_numbers)  # as aac-run sets them
    torch.set_default_dtype(e.dtype)
    system = e.system
    state, stack = synthetic_state(system, e.x0)
    t = torch.tensor(2.53, dtype=e.x0.dtype)
    with torch.no_grad():
        for _ in range(50):
            rates = system.rates(t, State(*state), stack)
        per_call = []
        for _ in range(calls):
            started = time.perf_counter()
            system.rates(t, State(*state), stack)
            per_call.append(time.perf_counter() - started)
        times = torch.linspace(2.41, 2.5, 100, dtype=e.x0.dtype)
        states = stacked([State(*state)] * 100)
        samples = sample(system, times, states, stack.lambda_min[:, None])
        per_sample = []
        for _ in range(20):
            started = time.perf_counter()
            sample(system, times, states, stack.lambda_min[:, None])
            per_sample.append(time.perf_counter() - started)
    reference = {"rates": [r.clone() for r in rates], "samples": {k: v.clone() for k, v in samples.items()}}
    checksum_rates = sum(float(r.double().abs().sum()) for r in rates)
    checksum_samples = sum(float(v.double().abs().sum()) for k, v in samples.items())
    return {"experiment": experiment_name, "B": e.x0.shape[0], "eval_us": statistics.median(per_call) * 1e6,
            "sample_ms": statistics.median(per_sample) * 1e3, "checksum_rates": checksum_rates,
            "checksum_samples": checksum_samples, "lambda_min": stack.lambda_min.tolist(), "reference": reference}


def largest_relative_difference(new: dict, old: dict) -> float:
    pairs = list(zip(new["rates"], old["rates"])) + [(new["samples"][k], old["samples"][k]) for k in old["samples"]]
    assert set(new["samples"]) == set(old["samples"]), (sorted(new["samples"]), sorted(old["samples"]))
    worst = 0.0
    for a, b in pairs:
        assert a.shape == b.shape, (a.shape, b.shape)
        if a.numel():
            worst = max(worst, float((a - b).abs().max() / b.abs().max().clamp(min=1e-300)))
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--experiments", default="wmr_paper,ibvs_paper")
    parser.add_argument("overrides", nargs="*", help="further Hydra overrides, e.g. batch.size=64")
    parser.add_argument("--save", help="store the rates and samples of each experiment in this file")
    parser.add_argument("--compare", help="print the largest relative difference from a --save file")
    args = parser.parse_args()
    stored, old = {}, torch.load(args.compare) if args.compare else None
    print(f"torch {torch.__version__}, load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    for name in args.experiments.split(","):
        r = measure(name, args.calls, args.overrides)
        print(f"{r['experiment']:11s} B={r['B']}  one evaluation median {r['eval_us']:7.1f} us  "
              f"sample() of 100 times median {r['sample_ms']:7.2f} ms  "
              f"checksums rates {r['checksum_rates']:.15g} samples {r['checksum_samples']:.15g}  "
              f"stack lambda_min[0] {r['lambda_min'][0]:.6g}")
        stored[name] = r["reference"]
        if old is not None:
            print(f"{'':11s} largest difference from {args.compare}, relative to each tensor's largest entry: "
                  f"{largest_relative_difference(r['reference'], old[name]):.2e}")
    if args.save:
        torch.save(stored, args.save)
    print(f"torch threads {torch.get_num_threads()}, load average after "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
