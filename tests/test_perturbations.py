"""Disturbances, measurement noise and actuators (aac_torch/perturbations.py): the noise's statistics, the laws that
see them, their seeds, and their errors on their keys."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch

import aac_torch as aac
from aac_torch.closed_loop import Held
from aac_torch.perturbations import Actuator, BandLimitedNoise, ConstantSignal, Disturbance, StepSignal, stream_seed
from aac_torch.simulation import simulate

QUICK = ("output.figures=false", "output.tensorboard=false", "output.progress=false")


def test_band_limited_noise_has_the_variance_and_autocorrelation_it_claims():
    """Over many realisations, E[n(t) n(t + tau)] = std^2 sin(W tau) / (W tau) for frequencies uniform in (0, W):
    the variance std^2 at tau = 0 and the bandwidth W in the correlation's first zero, at tau = pi / W."""
    std, bandwidth, runs = 0.3, 20.0, 4000
    noise = BandLimitedNoise(size=2, batch_size=runs, std=std, bandwidth=bandwidth, components=16, seed=5)
    assert float(noise.frequencies.max()) <= bandwidth and float(noise.frequencies.min()) >= 0
    t = torch.tensor(1.7, dtype=torch.float64)
    for tau in (0.0, 0.05, math.pi / bandwidth, 0.3):
        product = noise(t, runs) * noise(t + tau, runs)
        expected = std ** 2 * (1.0 if tau == 0 else math.sin(bandwidth * tau) / (bandwidth * tau))
        # the ensemble mean of 8000 products: its standard error is at most std^2 sqrt(2 / 8000) = 0.0014
        assert abs(float(product.mean()) - expected) < 4 * std ** 2 * math.sqrt(2 / (2 * runs)), tau


def test_noise_is_seeded_per_run_and_per_stream():
    def draw(**keys):
        arguments = {"size": 3, "batch_size": 4, "seed": 1, "stream": "measurement"} | keys
        return BandLimitedNoise(**arguments)(torch.tensor(0.4), arguments["batch_size"])

    assert torch.equal(draw(), draw())
    assert not torch.equal(draw(), draw(seed=2))
    assert not torch.equal(draw(), draw(stream="disturbance"))
    assert torch.equal(draw()[:1], draw(batch_size=1))  # run 0 alone is run 0 of a batch
    assert len({float(row[0]) for row in draw()}) == 4  # every run its own realisation
    assert stream_seed(1, "measurement") != stream_seed(1, "disturbance")


def _loop(**perturbations):
    experiment = aac.build(aac.compose(*QUICK))
    system = experiment.system
    for name, module in perturbations.items():
        setattr(system, name, module)
    return experiment, system


def test_the_controller_sees_the_measured_state_and_the_cost_the_true_one():
    offset = [0.2, -0.1, 0.05]
    _, noisy = _loop(measurement=ConstantSignal(3, offset))
    _, clean = _loop()
    state = clean.initial_state(torch.tensor([[2.0, 2.0, 0.7]], dtype=torch.float64))
    moved = state._replace(x=state.x + torch.tensor(offset, dtype=torch.float64))
    t = torch.tensor(0.3, dtype=torch.float64)
    seen, reference = noisy.signals(t, state), clean.signals(t, moved)
    torch.testing.assert_close(seen.u_hat, reference.u_hat, rtol=0, atol=1e-14)  # the control of y = x + n
    torch.testing.assert_close(seen.delta, reference.delta, rtol=0, atol=1e-14)
    # the plant moves from the true state, and J counts the true error
    torch.testing.assert_close(seen.xdot, clean.plant.true_derivative(t, state.x, seen.u), rtol=0, atol=1e-14)
    rates = noisy.rates(t, state, noisy.new_stack(1))
    torch.testing.assert_close(rates[5], clean.cost(state.x - clean.x_desired, seen.u), rtol=0, atol=1e-14)


@pytest.mark.parametrize("channel", ["input", "state"])
def test_a_disturbance_acts_on_its_channel(channel):
    size = 2 if channel == "input" else 3
    d = torch.tensor([0.3, -0.2, 0.1][:size], dtype=torch.float64)
    _, disturbed = _loop(disturbance=Disturbance(StepSignal(size, d.tolist(), time=1.0), channel))
    state = disturbed.initial_state(torch.tensor([[2.0, 2.0, 0.7]], dtype=torch.float64))
    before, after = (disturbed.signals(torch.tensor(t, dtype=torch.float64), state) for t in (0.5, 1.5))
    g = disturbed.plant.gain(state.x, disturbed.plant.theta_rows(1))[0]
    torch.testing.assert_close(before.xdot[0], g @ before.u[0], rtol=0, atol=1e-14)
    expected = g @ (after.u[0] + d) if channel == "input" else g @ after.u[0] + d
    torch.testing.assert_close(after.xdot[0], expected, rtol=0, atol=1e-14)


@pytest.mark.parametrize("overrides", [[], ["disturbance=noise"], ["disturbance=sines", "disturbance.channel=state"],
                                       ["measurement=noise", "actuator=clip"], ["experiment=ibvs_paper"]])
def test_the_samples_signals_without_the_plant_s_rates_are_the_same(overrides):
    """What the samples read of ``signals`` (dynamics=False: no plant rates, no phi'^T Wc) is the same, bit for bit,
    as with them: the disturbance included, at a time per row as the vectorised sampling gives."""
    experiment = aac.build(aac.compose(*overrides, "batch=monte_carlo", "batch.size=4", *QUICK))
    system = experiment.system
    state = system.initial_state(experiment.x0)
    t = torch.tensor([0.0, 0.3, 1.1, 2.5], dtype=state.x.dtype)
    full, light = system.signals(t, state), system.signals(t, state, dynamics=False)
    assert light.xdot is None and light.hidden_rate is None and light.value_gradient is None
    for name in ("xbar", "u_hat", "u", "value", "delta", "w", "true_xbar", "measured", "disturbance"):
        first, second = getattr(full, name), getattr(light, name)
        assert (first is None) == (second is None), name
        if first is not None:
            assert torch.equal(first, second), name
    assert (full.disturbance is not None) == any(key.startswith("disturbance=") for key in overrides)


def test_an_actuator_bounds_what_the_plant_the_cost_and_the_stack_get():
    command = torch.tensor([[3.0, -0.2], [-5.0, 4.0]], dtype=torch.float64)
    clip = Actuator(2, [1.0, 2.0], "clip")(command)
    assert clip.tolist() == [[1.0, -0.2], [-1.0, 2.0]]
    smooth = Actuator(2, [1.0, 2.0], "smooth")(command)
    torch.testing.assert_close(smooth, torch.tensor([1.0, 2.0]) * torch.tanh(command / torch.tensor([1.0, 2.0])))
    result = aac.run(aac.build(aac.compose("actuator=clip", "actuator.bound=[5, 2]", "t_final=1", *QUICK)))
    u = torch.as_tensor(result.trajectory["u"])
    assert (u.abs() <= torch.tensor([5.0, 2.0]) + 1e-12).all() and (u.abs().amax(dim=(0, 1)) > 1.9).all()


@functools.cache
def _ideal_final_state():
    return aac.run(aac.build(aac.compose("t_final=2", *QUICK))).simulation.final_state


@pytest.mark.parametrize("overrides", [
    ("measurement=noise", "measurement.std=0"), ("disturbance=constant", "disturbance.signal.value=0"),
    ("actuator=smooth", "actuator.bound=1e9"),
])
def test_a_perturbation_that_does_nothing_gives_the_ideal_run(overrides):
    ideal = _ideal_final_state()
    perturbed = aac.run(aac.build(aac.compose("t_final=2", *QUICK, *overrides))).simulation.final_state
    for part, reference in zip(perturbed, ideal):
        torch.testing.assert_close(part, reference, rtol=1e-9, atol=1e-9)


def test_a_noisy_batch_member_takes_the_steps_it_takes_alone():
    """Each run's noise follows its rows through the per-run solver (ClosedLoop.for_runs)."""
    common = ("t_final=2", "measurement=noise", "measurement.std=0.02", "disturbance=noise", *QUICK)
    batch = aac.build(aac.compose(*common, "batch.size=3"))
    together = simulate(batch.system, batch.x0, batch.t_final, batch.dt_sample, batch.solver)
    alone = aac.build(aac.compose(*common))
    single = simulate(alone.system, alone.x0, alone.t_final, alone.dt_sample, alone.solver)
    assert single.accepted_steps == together.accepted_steps[:1]
    torch.testing.assert_close(single.final_state.x[0], together.final_state.x[0], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("override, key", [
    (("disturbance=noise", "disturbance.channel=drift"), "disturbance.channel"),
    (("disturbance=noise", "disturbance.signal.std=-1"), "disturbance.signal.std"),
    (("disturbance=sines", "disturbance.signal.amplitudes=[1, 2, 3]"), "disturbance.signal.amplitudes"),
    (("disturbance=constant", "disturbance.channel=state", "disturbance.signal.value=[1, 2]"),
     "disturbance.signal.value"),
    (("measurement=noise", "measurement.bandwidth=0"), "measurement.bandwidth"),
    (("measurement=noise", "measurement.components=0"), "measurement.components"),
    (("actuator=clip", "actuator.bound=[1, 2, 3]"), "actuator.bound"),
    (("actuator=clip", "actuator.bound=0"), "actuator.bound"),
    (("actuator=clip", "actuator.saturation=soft"), "actuator.saturation"),
])
def test_a_bad_value_is_a_config_error_on_its_key(override, key):
    with pytest.raises(aac.ConfigError) as caught:
        aac.build(aac.compose(*override))
    assert caught.value.key == key, str(caught.value)


def test_a_sampled_data_controller_holds_what_it_computed_at_each_sampling_instant():
    """u on (t_k, t_k + T] is the controller's u at t_k from the state sampled there (zero-order hold), while the
    plant moves in continuous time; the learning laws see the held measurement."""
    period = 0.02
    result = aac.run(aac.build(aac.compose("t_final=0.5", "dt_sample=0.005", f"controller.sample_period={period}",
                                           *QUICK)))
    system, trajectory = aac.build(aac.compose("t_final=0.5", *QUICK)).system, result.trajectory
    t = trajectory["t"]
    instants = [k for k, time in enumerate(t) if abs(time / period - round(time / period)) < 1e-9 and k + 4 < len(t)]
    assert len(instants) >= 20
    for k in instants:
        at = aac.State(*(torch.as_tensor(trajectory[name][:, k]) if name in trajectory else None
                         for name in aac.State._fields))._replace(Gamma=None, hidden=torch.zeros(1, 0))
        u_k = system.signals(torch.tensor(float(t[k]), dtype=torch.float64), at).u  # continuous control at t_k
        for j in range(k + 1, k + 5):  # the samples in (t_k, t_k + T]
            torch.testing.assert_close(torch.as_tensor(trajectory["u"][:, j]), u_k, rtol=0, atol=1e-12)
    assert not np.allclose(trajectory["x"][:, instants[3] + 1], trajectory["x"][:, instants[3] + 2])  # x moves


def test_between_sampling_instants_the_plant_moves_with_its_own_state_s_g():
    """xdot = g(x(t), theta) u_k: the held u_k, but the input matrix at the plant's current state, not at the held
    sample y_k (the controller's regressor Y(y_k) is not the plant's)."""
    system = aac.build(aac.compose("t_final=0.5", *QUICK)).system
    x = torch.tensor([[0.7, -0.4, 0.3]], dtype=torch.float64)
    state = system.initial_state(x)
    held = Held(y=torch.tensor([[1.5, 0.2, -0.6]], dtype=torch.float64), u=torch.tensor([[0.3, -0.8]],
                                                                                       dtype=torch.float64))
    xdot = system.signals(torch.tensor(0.1, dtype=torch.float64), state, held).xdot
    plant = system.plant
    expected = (plant.gain(x, plant.theta_rows(1)) @ held.u.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(xdot, expected, rtol=1e-14, atol=0)
    assert not torch.allclose(xdot, (plant.gain(held.y, plant.theta_rows(1)) @ held.u.unsqueeze(-1)).squeeze(-1))


def test_a_sampling_period_longer_than_the_run_holds_the_first_control_to_the_end():
    """Every period beyond t_final samples at t = 0 only, 1e300 s as 3.2 s (which sampled at every segment, since
    relative to it each time of the run was within 1e-9 of zero)."""
    runs = [aac.run(aac.build(aac.compose(f"controller.sample_period={period}", "t_final=3", *QUICK)))
            for period in ("3.2", "1e300")]
    assert runs[0].metrics["t_final"] == runs[1].metrics["t_final"]
    for key, values in runs[0].trajectory.items():
        assert np.array_equal(values, runs[1].trajectory[key], equal_nan=True), key
    held = runs[1].trajectory["u"][0]
    assert np.array_equal(held, np.broadcast_to(held[:1], held.shape))  # one control, held


def test_a_sampling_period_off_the_stack_grid_is_refused_on_its_key():
    with pytest.raises(aac.ConfigError, match="divides estimator.dt_stack") as caught:
        aac.build(aac.compose("controller.sample_period=0.03"))
    assert caught.value.key == "controller.sample_period"


@pytest.mark.parametrize("experiment", ["wmr_paper", "ibvs_paper", "linear_optimal"])
def test_every_perturbation_at_once_runs_on_every_plant(experiment):
    result = aac.run(aac.build(aac.compose(
        f"experiment={experiment}", "t_final=0.3", "batch.size=2", "measurement=noise", "disturbance=noise",
        "disturbance.channel=state", "actuator=smooth", "controller.sample_period=0.02", *QUICK)))
    assert result.metrics["status"] == "ok"
    trajectory = result.trajectory
    assert {"measurement_noise", "state_disturbance"} <= trajectory.keys()
    assert np.abs(trajectory["u"]).max() <= 1.0  # the smooth saturation's default bound
    assert not np.array_equal(trajectory["measurement_noise"][0], trajectory["measurement_noise"][1])


@pytest.mark.parametrize("controller", [["actuator=clip"], ["actuator=smooth"], ["controller.sample_period=0.05"]])
def test_the_recorded_probe_is_the_probing_signal_whatever_comes_between_u_hat_and_u(controller):
    """trajectory.npz's probe was u - u_hat: the clipping's residual (35.9 at t = 0) or the hold's once an actuator
    or a sampled-data controller stood between them. It is the probe's own signal at each sample time."""
    experiment = aac.build(aac.compose("t_final=0.5", "output.progress=false", *controller))
    trajectory = aac.run(experiment).trajectory
    t = torch.as_tensor(trajectory["t"])
    expected = experiment.system.probe(t, len(t), experiment.system.plant.m).numpy()  # (T, m), the paper's probe
    np.testing.assert_allclose(trajectory["probe"][0], expected, rtol=0, atol=1e-12)
    assert np.abs(trajectory["u"][0] - trajectory["u_hat"][0] - expected).max() > 1e-3  # what was recorded before
