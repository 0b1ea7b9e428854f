"""Evaluations batched for speed give what the one-at-a-time definitions give: the sampling (one ``signals()`` call
for every sample time of a segment) and the divergence check (reasons looked up for the bad runs only)."""

import pytest
import torch

from aac_torch.bases import PolynomialBasis
from aac_torch.closed_loop import ClosedLoop, State
from aac_torch.divergence import Limits
from aac_torch.learning import Actor, ConcurrentLearningEstimator, Cost, Critic
from aac_torch.plants import ImageBasedVisualServo, WheeledMobileRobot
from aac_torch.probing import PaperProbe, SinesProbe
from aac_torch.simulation import sample, stacked


def loop(plant, probe):
    basis = PolynomialBasis(plant.n, degrees=[2])
    cost = Cost(plant.n, plant.m, Q=1.0, R=[1.0] * plant.m)
    return ClosedLoop(plant, basis, cost, Critic(basis, gamma_c=1.0, c1=1.0, c2=10.0, initial_weights=0.5),
                      Actor(basis, cost.R, gamma_a=0.1, gamma_a2=1.0, initial_weights=0.4),
                      ConcurrentLearningEstimator(plant.p, gamma_theta=1.0, k_cl=1.0, sigma2=0.0, theta_hat0=0.7,
                                                  theta_min=1e-2, theta_max=1e2, stack_size=3),
                      probe, torch.zeros(plant.n))


def states_of(system, batch, steps, generator):
    """``steps`` different states of ``batch`` runs, as the solver returns them: a list of State (B, ...)."""
    plant = system.plant
    base = system.initial_state(0.3 * torch.randn(batch, plant.n, generator=generator))
    states = []
    for s in range(steps):
        noise = lambda *shape: 0.1 * torch.randn(batch, *shape, generator=generator)  # noqa: E731
        hidden = base.hidden + noise(base.hidden.shape[-1]).abs() if base.hidden.shape[-1] else base.hidden
        states.append(State(base.x + noise(plant.n), base.Wc + noise(base.Wc.shape[-1]),
                            base.Wa + noise(base.Wa.shape[-1]), base.Gamma, base.theta_hat + noise(plant.p).abs(),
                            base.J + s, hidden))
    return states


def sample_one_time_at_a_time(system, times, states, lambda_min):
    """The definition: signals() at each sample time, stacked along dim 1 (the loop sample() replaced)."""
    rows = {}
    for t, state in zip(times, states):
        s = system.signals(t, state)
        values = {"x": state.x, "xbar": s.xbar, "u": s.u, "u_hat": s.u_hat, "probe": s.u - s.u_hat,
                  "Wc": state.Wc, "Wa": state.Wa, "theta_hat": state.theta_hat, "value": s.value,
                  "bellman_error": s.delta, "J": state.J, "lambda_min": lambda_min,
                  "theta_true": system.plant.true_parameters(state.x, state.hidden),
                  **system.plant.extra_signals(state.x, state.hidden)}
        for key, value in values.items():
            rows.setdefault(key, []).append(value)
    out = {key: torch.stack(value, dim=1) for key, value in rows.items()}
    out["t"] = times
    return out


SYSTEMS = {
    "wmr_paper_probe": lambda: loop(WheeledMobileRobot(), PaperProbe(amplitude=0.3)),
    "ibvs_rigid_sines": lambda: loop(ImageBasedVisualServo(n_points=3, inverse_depth=[0.5, 0.4, 0.6],
                                                           depth_model="rigid", per_point_depth=True),
                                     SinesProbe([[0.2, 0.1]] * 6, [[1.0, 2.5]] * 6, 0.3, t_off=0.05)),
}


@pytest.mark.parametrize("name", list(SYSTEMS))
@pytest.mark.parametrize("batch, steps", [(1, 1), (1, 7), (4, 7)])
def test_sample_equals_signals_at_each_time(name, batch, steps):
    system = SYSTEMS[name]()
    generator = torch.Generator().manual_seed(batch * 10 + steps)
    states = states_of(system, batch, steps, generator)
    times = torch.linspace(0.0, 0.1, steps)
    lambda_min = system.new_stack(batch).lambda_min
    got = sample(system, times, stacked(states), lambda_min[:, None])
    expected = sample_one_time_at_a_time(system, times, states, lambda_min)
    assert list(got) == list(expected)  # the same keys in the same order
    for key, value in expected.items():
        assert got[key].shape == value.shape and got[key].dtype == value.dtype, key
        torch.testing.assert_close(got[key], value, rtol=1e-13, atol=1e-16, msg=key)
    assert got["probe"].abs().max() > 0  # the probe was on at some sample, so its time per row was exercised


def test_sample_of_no_times_has_only_the_times():
    system = SYSTEMS["wmr_paper_probe"]()
    empty = State(*[torch.zeros(0)] * len(State._fields))
    assert list(sample(system, torch.zeros(0), empty, system.new_stack(2).lambda_min[:, None])) == ["t"]


def reasons_one_run_at_a_time(limits, samples):
    """The definition the vectorised check replaced: every run's quantities at its first bad sample."""
    batch, steps = samples["x"].shape[:2]
    problems = {}
    for key, value in samples.items():
        if key != "t":
            problems[f"non-finite {key}"] = ~torch.isfinite(value.reshape(batch, steps, -1)).all(dim=-1)
    for key, bound in (("x", limits.state), ("Wc", limits.weights), ("Wa", limits.weights),
                       ("theta_hat", limits.theta_hat)):
        problems[f"|{key}| > {bound:g}"] = samples[key].norm(dim=-1) > bound
    bad = torch.stack(list(problems.values())).any(dim=0)
    first = bad.float().argmax(dim=1)
    return bad, [[name for name, mask in problems.items() if mask[run, first[run]]] for run in range(batch)]


def sane_samples(batch: int, steps: int, seed: int) -> tuple[dict, torch.Generator]:
    """Samples of the quantities the limits bound, all well within them, and the generator for more."""
    generator = torch.Generator().manual_seed(seed)
    samples = {"t": torch.arange(steps) * 0.01, "x": torch.randn(batch, steps, 3, generator=generator),
               "Wc": torch.randn(batch, steps, 6, generator=generator),
               "Wa": torch.randn(batch, steps, 6, generator=generator),
               "theta_hat": torch.rand(batch, steps, 2, generator=generator) + 0.5}
    return samples, generator


def test_limits_flag_exactly_the_bad_runs_with_their_reasons():
    batch, steps = 6, 5
    samples, generator = sane_samples(batch, steps, seed=0)
    samples["value"] = torch.randn(batch, steps, generator=generator)
    samples["Wc"][1, 2, 4] = float("nan")  # run 1: non-finite Wc from sample 2
    samples["Wc"][1, 3:] = float("inf")
    samples["x"][3, 1] = 50.0  # run 3: |x| beyond the bound at samples 1 and 3, theta_hat non-finite at 3
    samples["x"][3, 3] = 50.0
    samples["theta_hat"][3, 3, 0] = float("inf")
    samples["Wa"][4, 4] = 20.0  # run 4: two reasons at its first bad sample, the last one
    samples["value"][4, 4] = float("-inf")
    limits = Limits(state=10.0, weights=10.0, theta_hat=10.0)
    bad, reasons = limits.check(samples)
    expected_bad, expected_reasons = reasons_one_run_at_a_time(limits, samples)
    assert torch.equal(bad, expected_bad) and reasons == expected_reasons
    assert torch.nonzero(bad.any(dim=1)).flatten().tolist() == [1, 3, 4]
    assert reasons == [[], ["non-finite Wc"], [], ["|x| > 10"], ["non-finite value", "|Wa| > 10"], []]
    assert bad[1].tolist() == [False, False, True, True, True] and bad[3].tolist() == [False, True, False, True, False]


@pytest.mark.parametrize("initial_error", [None, torch.tensor([0.0, 1.0, 1.0, 1.0, 1.0, 2.0])])
def test_exceeded_is_the_mask_of_check(initial_error):
    """Limits.exceeded, the tensor-only test the simulation runs at every sample, flags what check() flags."""
    batch, steps = 6, 5
    samples, generator = sane_samples(batch, steps, seed=1)
    samples["Gamma"] = torch.randn(batch, steps, 6, 6, generator=generator)
    samples["hidden"] = torch.zeros(batch, steps, 0)
    samples["xbar"] = samples["x"] - 0.1
    samples["Wc"][1, 2, 4] = float("nan")  # non-finite in a bounded part
    samples["Gamma"][2, 3, 1, 1] = float("inf")  # non-finite in an unbounded part
    samples["x"][3, 1] = 50.0  # beyond the state bound
    samples["xbar"][5, 4] = 7.0  # |xbar| 12.1, beyond 5 |xbar(0)| = 10 with run 5's initial error 2
    samples["xbar"][0, 0] = 1e3  # run 0 starts at the goal: no error_ratio bound
    limits = Limits(state=10.0, weights=10.0, theta_hat=10.0, error_ratio=5.0)
    bad, _ = limits.check(samples, initial_error)
    assert torch.equal(limits.exceeded(samples, initial_error), bad)
    assert bad.any(dim=1).tolist() == [False, True, True, True, False, initial_error is not None]


def test_limits_of_a_sane_batch_give_no_reasons():
    samples = {"t": torch.zeros(3), "x": torch.ones(1024, 3, 3), "Wc": torch.ones(1024, 3, 6),
               "Wa": torch.ones(1024, 3, 6), "theta_hat": torch.ones(1024, 3, 2)}
    bad, reasons = Limits().check(samples)
    assert not bad.any() and bad.shape == (1024, 3) and reasons == [[]] * 1024
