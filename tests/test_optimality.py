"""How optimal a run is: J* by collocation against Riccati (finite and long horizon), the learned policy rolled out
alone, costs and known optimal values that see the plant's x and each run's theta, and the runs without CasADi."""

from __future__ import annotations

import importlib.util
import json
import sys
import textwrap

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

import aac_torch as aac
from aac_torch import batched
from aac_torch.evaluation import FrozenActor
from aac_torch.learning.cost import broadcast_theta
from aac_torch.optimal import OptimalSettings, graded_grid, solve_optimal
from aac_torch.optimality import assess

# the optimal extra is in the test extra, so CI has it; the tests of the runs without it need no CasADi
needs_casadi = pytest.mark.skipif(importlib.util.find_spec("casadi") is None, reason="needs aac_torch[optimal]")

X0 = torch.tensor([1.0, -1.0], dtype=torch.float64)


def _linear():
    plant = aac.LinearDriftFree()  # theta = 2, B0 = [[1, 0], [0.5, 1]]
    return plant, aac.Cost(2, 2, Q=[2.0, 1.0], R=[1.0, 2.0])


@needs_casadi
def test_j_star_of_a_long_horizon_is_the_riccati_value_to_1e_4():
    plant, cost = _linear()
    p = plant.optimal_value_matrix(cost.Q, cost.R)
    exact = float(X0 @ p @ X0)
    # the slower closed-loop pole is 1.31/s: over 20 s the tail left is e^-52 of J*
    solution = solve_optimal(plant, cost, torch.zeros(2), X0, plant.theta_true, 20.0,
                             OptimalSettings(intervals=40, grading=20.0))
    assert solution.ok, solution.status
    assert abs(solution.cost / exact - 1) < 1e-4
    assert solution.x.shape == (81, 2) and solution.u.shape == (81, 2) and np.all(np.diff(solution.t) > 0)
    # u* = -R^-1 B^T P x at t = 0: the controls converge less tightly than the cost, which is flat (second order)
    # in their error at the optimum
    b = plant.theta_true * plant.B0
    np.testing.assert_allclose(solution.u[0], (-torch.linalg.solve(cost.R, b.T @ p @ X0)).numpy(), atol=5e-3)


@needs_casadi
def test_j_star_of_a_finite_horizon_is_the_differential_riccati_value():
    """-dP/dt = Q - P B R^-1 B^T P, P(T) = 0 (A = 0, free final state): J*_T(x0) = x0^T P(0) x0."""
    plant, cost = _linear()
    b = (plant.theta_true * plant.B0).numpy()
    q, m = cost.Q.numpy(), b @ np.linalg.solve(cost.R.numpy(), b.T)
    horizon = 1.0
    backwards = solve_ivp(lambda s, y: (q - y.reshape(2, 2) @ m @ y.reshape(2, 2)).ravel(), (0.0, horizon),
                          np.zeros(4), rtol=1e-12, atol=1e-14)  # in s = T - t
    exact = float(X0.numpy() @ backwards.y[:, -1].reshape(2, 2) @ X0.numpy())
    solution = solve_optimal(plant, cost, torch.zeros(2), X0, plant.theta_true, horizon,
                             OptimalSettings(intervals=20, grading=1.0))
    assert solution.ok, solution.status
    assert abs(solution.cost / exact - 1) < 1e-4
    # the finite horizon costs less than the infinite one (the state is left where it is at T)
    assert exact < float(X0 @ plant.optimal_value_matrix(cost.Q, cost.R) @ X0)


def test_the_graded_grid_covers_the_horizon_with_the_asked_ratio():
    lengths = graded_grid(10.0, 7, 20.0)
    assert lengths.sum() == pytest.approx(10.0, rel=1e-14)
    assert lengths[-1] / lengths[0] == pytest.approx(20.0, rel=1e-12)
    assert np.all(np.diff(lengths) > 0)
    np.testing.assert_allclose(graded_grid(1.0, 4, 1.0), 0.25)


def test_theta_broadcasts_over_runs_rows_and_points():
    theta = torch.tensor([[1.0, 2.0], [3.0, 4.0]])  # two runs
    assert broadcast_theta(theta, torch.zeros(2, 5)).tolist() == theta.tolist()
    rows = broadcast_theta(theta, torch.zeros(6, 5))  # 3 rows per run, run-major
    assert rows[:3].tolist() == [[1.0, 2.0]] * 3 and rows[3:].tolist() == [[3.0, 4.0]] * 3
    points = broadcast_theta(theta, torch.zeros(2, 4, 5))  # 4 extra points x_k per run
    assert points.shape == (2, 4, 2) and points[1, 3].tolist() == [3.0, 4.0]
    assert broadcast_theta(torch.tensor([7.0]), torch.zeros(3, 2, 5)).shape == (3, 2, 1)
    with pytest.raises(ValueError):
        broadcast_theta(theta, torch.zeros(3, 5))


def test_a_cost_receives_what_its_signature_asks_for():
    seen = {}

    def q(xbar, theta):
        seen["theta"] = theta
        return theta[..., 0] * (xbar ** 2).sum(dim=-1)

    cost = aac.Cost(2, 1, Q=q, p=1)
    assert cost.sees_plant == ("theta",)
    xbar = torch.tensor([[1.0, 1.0], [1.0, 0.0]])
    torch.testing.assert_close(cost(xbar, torch.zeros(2, 1), theta=torch.tensor([[2.0], [5.0]])),
                               torch.tensor([4.0, 5.0]))
    assert aac.Cost(2, 1, Q=lambda xbar, **plant: (xbar ** 2).sum(-1)).sees_plant == ("x", "theta")
    assert aac.Cost(2, 1, Q=lambda xbar: (xbar ** 2).sum(-1)).sees_plant == ()


def test_the_frozen_actor_is_the_actor_law_with_its_weights():
    experiment = aac.build(aac.compose("experiment=wmr_paper", "batch=monte_carlo", "batch.size=2"))
    system = experiment.system
    weights = torch.randn(2, system.basis.n_features, generator=torch.Generator().manual_seed(1))
    theta_hat = torch.tensor([[1.2, 0.8], [1.6, 1.1]])
    x = experiment.x0
    xbar = x - system.x_desired
    _, jacobian = system.basis.features_and_jacobian(xbar)
    expected = system.actor.control(weights, jacobian @ system.plant.gain(x, theta_hat))
    policy = FrozenActor(system, weights, theta_hat)
    torch.testing.assert_close(policy(torch.zeros(()), x, xbar, None, system.plant), expected)
    # three rows per run, run-major (the sampling's layout): each row gets its run's weights
    rows = x.repeat_interleave(3, dim=0)
    torch.testing.assert_close(policy(torch.zeros(()), rows, rows - system.x_desired, None, system.plant),
                               expected.repeat_interleave(3, dim=0))


USER_MODULE = '''
"""A drift-free plant whose optimal value is known: xdot = g(x, theta) u, g = diag(theta1 c(x), theta2),
c(x) = 1 + sin(x2)^2 / 2. With R = I and the cost Q = |g^T P xbar|^2 (P = diag(1, 2)), V* = xbar^T P xbar solves the
HJB equation Q - 1/4 dV^T g R^-1 g^T dV = 0 exactly."""
import torch

import aac_torch as aac
from aac_torch import batched

P = (1.0, 2.0)


class Diagonal(aac.DriftFreePlant):
    def __init__(self, a: float = 1.0, b: float = 2.0):
        super().__init__(n=2, m=2, p=2)
        self.set_theta_true([a, b])

    def regressor(self, x):
        c = 1 + torch.sin(x[:, 1]) ** 2 / 2
        zero = torch.zeros_like(c)
        return torch.stack([c, zero, zero, zero, zero, zero, zero, torch.ones_like(c)], dim=-1).view(-1, 4, 2)


def q_of_theta(xbar, x, theta):
    c = 1 + torch.sin(x[..., 1]) ** 2 / 2
    return (theta[..., 0] * c * P[0] * xbar[..., 0]) ** 2 + (theta[..., 1] * P[1] * xbar[..., 1]) ** 2


def v_star(xbar):
    return P[0] * xbar[..., 0] ** 2 + P[1] * xbar[..., 1] ** 2
'''

USER_EXPERIMENT = '''
# @package _global_
defaults:
  - override /plant: diagonal
  - override /basis: polynomial
  - override /probing: sines
t_final: 1.0
x0: [1.0, -0.5]
x_d: [0.0, 0.0]
theta_range: [[0.5, 1.5], [1.0, 3.0]]
cost:
  Q: {_target_: userplant.q_of_theta}
  R: 1.0
  optimal_value: {_target_: userplant.v_star}
critic:
  initial_weights: 1.0
actor:
  initial_weights: 1.0
output:
  tensorboard: false
  figures: false
'''


@pytest.fixture
def user_plant(tmp_path, monkeypatch):
    """userplant.py on sys.path and conf/experiment/user_optimal.yaml, as a user's --config-dir holds them."""
    (tmp_path / "userplant.py").write_text(textwrap.dedent(USER_MODULE))
    (tmp_path / "conf" / "experiment").mkdir(parents=True)
    (tmp_path / "conf" / "experiment" / "user_optimal.yaml").write_text(textwrap.dedent(USER_EXPERIMENT))
    (tmp_path / "conf" / "plant").mkdir()
    (tmp_path / "conf" / "plant" / "diagonal.yaml").write_text("_target_: userplant.Diagonal\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path / "conf"
    sys.modules.pop("userplant", None)


def _integrated_cost(samples, q, theta):
    """J(T) from the samples: the trapezoid integral of Q(xbar; x, theta) + |u|^2 (R = I) of each run."""
    t = samples["t"].numpy()
    rate = q(samples["xbar"], samples["x"], theta[:, None, :]) + (samples["u"] ** 2).sum(dim=-1)
    return np.trapezoid(rate.numpy(), t, axis=1)


@needs_casadi
def test_each_run_of_a_batch_pays_the_cost_of_its_own_theta(user_plant):
    cfg = aac.compose("experiment=user_optimal", "batch=monte_carlo", "batch.size=2", "batch.spread=0",
                      "dt_sample=0.002", config_dirs=[user_plant])
    experiment = aac.build(cfg)
    theta = experiment.system.plant.theta_true
    assert theta.shape == (2, 2) and not torch.allclose(theta[0], theta[1])
    result = aac.run(experiment, progress=False)
    import userplant  # noqa: PLC0415 - the fixture's module

    samples = result.simulation.samples
    own = _integrated_cost(samples, userplant.q_of_theta, theta)
    nominal = _integrated_cost(samples, userplant.q_of_theta, theta[:1].expand(2, -1))
    np.testing.assert_allclose(result.metrics["cost"], own, rtol=2e-3)
    assert abs(nominal[1] / own[1] - 1) > 0.05  # the nominal theta would have given run 1 another cost
    # V* = xbar^T diag(1, 2) xbar projected on [x1^2, x1x2, x2^2]: W* = (1, 0, 2) for every run, exactly
    np.testing.assert_allclose(result.metrics["optimal_critic_weights"], [[1.0, 0.0, 2.0]] * 2, atol=1e-9)
    wc = np.array(result.metrics["Wc"])
    np.testing.assert_allclose(result.metrics["critic_error"],
                               np.linalg.norm(wc - [1.0, 0.0, 2.0], axis=1) / np.sqrt(5.0), rtol=1e-9)
    # J* of run 1 is that of a single run of its theta: the solve sees each run's own g and Q
    experiment.optimal = OptimalSettings(enabled=True, intervals=20)
    batch_optimum = assess(experiment, result.simulation, warn=pytest.fail).metrics["optimal_cost"]
    a, b = theta[1].tolist()
    single = aac.build(aac.compose("experiment=user_optimal", f"+plant.a={a!r}", f"+plant.b={b!r}",
                                   "optimal.enabled=true", "optimal.intervals=20", config_dirs=[user_plant]))
    alone = aac.simulate(single.system, single.x0, single.t_final, single.dt_sample, single.solver)
    single_optimum = assess(single, alone, warn=pytest.fail).metrics["optimal_cost"][0]
    assert batch_optimum[1] == pytest.approx(single_optimum, rel=1e-6)
    assert abs(batch_optimum[0] / batch_optimum[1] - 1) > 0.05


@pytest.mark.slow
@needs_casadi
def test_a_user_plant_from_config_dir_reports_critic_error_and_its_optimum(user_plant, aac_cli):
    run = aac_cli("--config-dir", str(user_plant), "experiment=user_optimal", "optimal.enabled=true",
                  "optimal.intervals=20", "evaluate.enabled=true",
                  "evaluate.x0=[[0.5,0.5]]")
    assert run.returncode == 0, run.stderr
    metrics = run.metrics()
    assert metrics["critic_error"][0] == pytest.approx(  # V* projected: exactly (1, 0, 2)
        np.linalg.norm(np.array(metrics["Wc"][0]) - [1.0, 0.0, 2.0]) / np.sqrt(5.0), rel=1e-8)
    assert metrics["optimal"]["status"] == "ok"
    # J* <= J_policy: the optimum is below any policy's cost (to the collocation's error)
    assert metrics["optimal_cost"][0] <= metrics["J_policy"][0] * (1 + 1e-4)
    assert metrics["evaluate"]["optimal_cost"][0][0] <= metrics["evaluate"]["J_policy"][0][0] * (1 + 1e-4)
    assert (run.run_dir() / "optimal.npz").is_file()


def test_optimal_value_given_as_weights_is_w_star_and_is_checked_against_the_basis():
    from aac_torch.metrics import optimal_critic_weights  # noqa: PLC0415

    system = aac.build(aac.compose("experiment=linear_optimal", "cost.optimal_value=[1.0,0.0,2.0]")).system
    assert optimal_critic_weights(system).tolist() == [1.0, 0.0, 2.0]  # given: it replaces the Riccati W*
    with pytest.raises(aac.ConfigError, match=r"^cost.optimal_value: expected 3 weights"):
        aac.build(aac.compose("experiment=linear_optimal", "cost.optimal_value=[1.0,2.0]"))
    with pytest.raises(aac.ConfigError, match=r"^optimal_value: expected .*finite"):
        aac.Cost(2, 2, optimal_value=[1.0, float("nan")])


def test_without_casadi_a_run_says_that_j_star_was_not_computed(monkeypatch):
    monkeypatch.setitem(sys.modules, "casadi", None)  # import casadi raises ImportError
    experiment = aac.build(aac.compose("experiment=linear_optimal", "t_final=0.5", "output.progress=false"))
    assert experiment.optimal.enabled and experiment.evaluate.enabled
    result = aac.simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                          experiment.solver)
    lines = []
    metrics = assess(experiment, result, warn=lines.append).metrics
    assert metrics["optimal_cost"] is None and metrics["optimality_gap"] is None
    assert metrics["optimal"]["status"] == "unavailable"
    assert "pip install aac_torch[optimal]" in metrics["optimal"]["message"]
    assert len(lines) == 1 and "J* not computed" in lines[0]
    assert metrics["J_policy"][0] > 0  # the learned policy is evaluated all the same
    json.dumps(metrics)


@needs_casadi
def test_a_run_reports_its_finite_horizon_j_star_and_the_infinite_horizon_one():
    experiment = aac.build(aac.compose("experiment=linear_optimal", "t_final=0.5", "evaluate.enabled=false",
                                       "optimal.intervals=40", "optimal.long_horizon=20"))
    result = aac.simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                          experiment.solver)
    assessment = assess(experiment, result, warn=pytest.fail)
    metrics, system = assessment.metrics, experiment.system
    riccati = float(X0 @ system.plant.optimal_value_matrix(system.cost.Q, system.cost.R) @ X0)
    assert metrics["optimal"]["status"] == "ok" and metrics["J_policy"] is None
    assert abs(metrics["optimal_cost_infinite"][0] / riccati - 1) < 1e-4
    assert metrics["optimal_cost"][0] < 0.95 * riccati  # half a second leaves part of the cost unpaid
    assert metrics["optimality_gap"][0] == pytest.approx(result.samples["J"][0, -1].item()
                                                         / metrics["optimal_cost"][0] - 1)
    assert assessment.optimal[0].t[-1] == pytest.approx(0.5)
    # optimal.npz's arrays, and the figure that draws them beside the learned trajectory
    from aac_torch.outputs.figures import optimal_figure  # noqa: PLC0415 - matplotlib imports slowly
    from aac_torch.runner import optimal_arrays  # noqa: PLC0415

    arrays = optimal_arrays(assessment)
    assert arrays["x"].shape == (1, 81, 2) and arrays["u"].shape == (1, 81, 2)
    fig = optimal_figure(result.samples, system, arrays)
    dotted = [line for ax in fig.axes for line in ax.get_lines() if line.get_linestyle() == ":"]
    assert len(fig.axes) == 4 and len(dotted) == 4  # x1, x2, u1, u2; the optimum settles past 0.5 s: no window
    np.testing.assert_array_equal(dotted[3].get_ydata(), arrays["u"][0, :, 1])
    import matplotlib.pyplot as plt  # noqa: PLC0415

    plt.close(fig)


def test_j_star_is_off_by_default_and_says_so():
    experiment = aac.build(aac.compose("t_final=0.2"))
    assert not experiment.optimal.enabled and not experiment.evaluate.enabled
    result = aac.simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                          experiment.solver)
    metrics = assess(experiment, result, warn=pytest.fail).metrics
    assert metrics["optimal"]["status"] == "disabled" and metrics["J_policy"] is None
    assert metrics["evaluate"]["status"] == "disabled"


@needs_casadi
def test_each_run_of_a_batch_of_cost_weights_has_its_own_riccati_weights_and_j_star():
    jobs = [["cost.R=[1.0,2.0]"], ["cost.R=[[3.0,0.5],[0.5,0.5]]", "cost.Q=[1.0,4.0]"]]
    alone = [aac.build(aac.compose("experiment=linear_optimal", "t_final=2", *job)) for job in jobs]
    merged = batched.merge(alone)
    assert merged.system.cost.R.shape == (2, 2, 2) and merged.system.actor.control_matrix.shape == (2, 2, 2)
    result = aac.run(merged, progress=False)
    for run, experiment in enumerate(alone):  # W* (P11, 2 P12, P22) of each run's own Q and R, from Riccati
        p = experiment.system.plant.optimal_value_matrix(experiment.system.cost.Q, experiment.system.cost.R)
        np.testing.assert_allclose(result.metrics["optimal_critic_weights"][run],
                                   [p[0, 0].item(), 2 * p[0, 1].item(), p[1, 1].item()], rtol=1e-12)
    merged.optimal = OptimalSettings(enabled=True, intervals=20)
    batch_optimum = assess(merged, result.simulation, warn=pytest.fail).metrics["optimal_cost"]
    for run, experiment in enumerate(alone):  # the solve sees each run's own R and Q
        experiment.optimal = OptimalSettings(enabled=True, intervals=20)
        single = aac.simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                              experiment.solver)
        assert batch_optimum[run] == pytest.approx(assess(experiment, single, warn=pytest.fail)
                                                   .metrics["optimal_cost"][0], rel=1e-6)
    assert abs(batch_optimum[0] / batch_optimum[1] - 1) > 0.05


def _interrupting(monkeypatch, which: str, at: int) -> list:
    """_PointFunction.<which> raising KeyboardInterrupt on its ``at``-th call, as a Ctrl-C there does; the calls."""
    from aac_torch import optimal  # noqa: PLC0415

    calls, original = [], getattr(optimal._PointFunction, which)

    def interrupted(self, points):
        calls.append(len(calls))
        if len(calls) == at:
            raise KeyboardInterrupt
        return original(self, points)

    monkeypatch.setattr(optimal._PointFunction, which, interrupted)
    return calls


@needs_casadi
@pytest.mark.parametrize("which, at", [("values", 1), ("values", 6), ("jacobian", 1), ("jacobian", 4)])
def test_a_ctrl_c_in_the_solve_comes_out_of_it_as_a_keyboard_interrupt(monkeypatch, which, at):
    """CasADi caught the KeyboardInterrupt raised in its callbacks and made it an evaluation failure: the run went on
    (a solve again from rest) and ended ok, with J* null."""
    plant, cost = _linear()
    calls = _interrupting(monkeypatch, which, at)
    with pytest.raises(KeyboardInterrupt):
        solve_optimal(plant, cost, torch.zeros(2), X0, plant.theta_true, 5.0, OptimalSettings(intervals=20))
    assert len(calls) < at + 50  # IPOPT stopped soon after, rather than solving on


@needs_casadi
def test_a_signal_during_the_solve_interrupts_it(monkeypatch):
    """A real SIGINT, sent to the main thread while IPOPT is inside a callback."""
    import signal  # noqa: PLC0415
    import threading  # noqa: PLC0415
    import time  # noqa: PLC0415

    from aac_torch import optimal  # noqa: PLC0415

    started, original = threading.Event(), optimal._PointFunction.values

    def slow(self, points):
        started.set()
        time.sleep(0.05)  # the signal lands in a callback, as it does in a long solve
        return original(self, points)

    monkeypatch.setattr(optimal._PointFunction, "values", slow)
    main = threading.main_thread().ident
    sender = threading.Thread(target=lambda: started.wait(30) and signal.pthread_kill(main, signal.SIGINT))
    plant, cost = _linear()
    # Python's own Ctrl-C, whatever this process was started with (a shell's background job ignores SIGINT)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    sender.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            solve_optimal(plant, cost, torch.zeros(2), X0, plant.theta_true, 5.0, OptimalSettings(intervals=20))
    finally:
        sender.join()
        signal.signal(signal.SIGINT, previous)


@needs_casadi
def test_a_run_interrupted_in_its_j_star_solve_is_interrupted(monkeypatch, tmp_path):
    """Before, the run ended ok with J* null (its solve failed, NonIpopt_Exception_Thrown)."""
    _interrupting(monkeypatch, "values", 5)
    experiment = aac.build(aac.compose("experiment=linear_optimal", "t_final=0.5", "output.progress=false",
                                       "optimal.intervals=20", "output.figures=false"))
    result = aac.run(experiment, tmp_path / "run")
    recorded = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert result.metrics["status"] == recorded["status"] == "interrupted"
    assert recorded["message"].startswith("interrupted while the outputs were written")
