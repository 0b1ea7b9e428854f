"""Monte Carlo batches: seeded draws of initial states and true parameters, per-run plants, and the summary."""

import numpy as np
import pytest
import scipy.linalg
import torch

from aac_torch import compose
from aac_torch.errors import ConfigError
from aac_torch.experiment import build
from aac_torch.metrics import batch_summary, optimal_critic_weights
from aac_torch.monte_carlo import BatchSpec, SuccessCriterion
from aac_torch.plants import ImageBasedVisualServo, LinearDriftFree, WheeledMobileRobot
from aac_torch.simulation import simulate

X0 = torch.tensor([2.0, 2.0, 0.785])
THETA = torch.tensor([1.5, 1.0])
RANGES = [[1.0, 2.0], [0.5, 1.5]]


def composed(*overrides):
    return compose(*overrides)


def test_box_draws_are_seeded_inside_the_box_and_keep_the_nominal_run_first():
    spec = BatchSpec(size=500, seed=3, spread=[0.1, 0.2, 0.3], theta=RANGES)
    states, thetas = spec.draw(X0, THETA)
    again, thetas_again = spec.draw(X0, THETA)
    assert torch.equal(states, again) and torch.equal(thetas, thetas_again)
    assert torch.equal(states[0], X0) and torch.equal(thetas[0], THETA)
    offsets = (states - X0).abs().max(dim=0).values
    assert (offsets <= torch.tensor([0.1, 0.2, 0.3])).all() and (offsets > 0.9 * torch.tensor([0.1, 0.2, 0.3])).all()
    low, high = torch.tensor(RANGES).T
    assert ((thetas >= low) & (thetas <= high)).all()
    assert (thetas.std(dim=0) - (high - low) / 12 ** 0.5).abs().max() < 0.03  # uniform: std = width / sqrt(12)
    assert not torch.equal(BatchSpec(size=500, seed=4, spread=0.1).draw(X0, THETA)[0], states)


def test_normal_draws_have_the_configured_spread():
    states, thetas = BatchSpec(size=4000, seed=0, x0="normal", spread=0.2, nominal_first=False).draw(X0, THETA)
    assert thetas is None
    assert ((states - X0).std(dim=0) - 0.2).abs().max() < 0.01
    assert (states.mean(dim=0) - X0).abs().max() < 0.015


def test_ranges_leave_the_state_draws_unchanged():
    spec = dict(size=50, seed=1, spread=0.1)
    assert torch.equal(BatchSpec(**spec).draw(X0, THETA)[0], BatchSpec(**spec, theta=RANGES).draw(X0, THETA)[0])


@pytest.mark.parametrize("kwargs, key", [
    (dict(size=0), "size"), (dict(x0="uniform"), "x0"), (dict(spread=[0.1, 0.2]), "spread"),
    (dict(spread=-0.1), "spread"), (dict(theta=[[1.0, 2.0]]), "theta"),
    (dict(theta=[[2.0, 1.0], [0.5, 1.5]]), "theta"), (dict(success={"metric": "luck"}), "success.metric"),
    (dict(success={"tolerance": 0}), "success.tolerance"), (dict(success={"metric": "cost", "tol": 1}), "success"),
])
def test_bad_batch_settings_name_the_argument(kwargs, key):
    with pytest.raises(ConfigError, match=f"^{key.replace('.', r'[.]')}: expected") as error:
        BatchSpec(**kwargs).draw(X0, THETA)
    assert error.value.key == key


@pytest.mark.parametrize("kwargs, key", [(dict(metric="luck"), "metric"), (dict(tolerance=-1.0), "tolerance"),
                                         (dict(tolerance=True), "tolerance")])
def test_bad_success_criterion_names_its_argument(kwargs, key):
    with pytest.raises(ConfigError) as error:
        SuccessCriterion(**kwargs)
    assert error.value.key == key


def test_success_is_a_criterion_or_a_dict_of_one():
    criterion = SuccessCriterion(metric="error_ratio", tolerance=0.05)
    assert BatchSpec(success=criterion).success is criterion
    assert BatchSpec(success={"metric": "error_ratio", "tolerance": 0.05}).success == criterion
    assert BatchSpec().success == SuccessCriterion()
    assert BatchSpec(success={}).success == SuccessCriterion()


def test_each_run_moves_with_its_own_true_parameters():
    plant = WheeledMobileRobot()
    thetas = torch.tensor([[1.0, 0.5], [2.0, 1.5], [1.5, 1.0]])
    plant.set_theta_true(thetas)
    x, u = torch.randn(3, 3), torch.randn(3, 2)
    xdot = plant.true_derivative(torch.tensor(0.0), x, u)
    for run in range(3):
        alone = WheeledMobileRobot(*thetas[run].tolist()).true_derivative(torch.tensor(0.0), x[run:run + 1], u[run:run + 1])
        assert torch.allclose(xdot[run], alone[0], rtol=0, atol=1e-15)
    assert torch.equal(plant.true_parameters(x, torch.zeros(3, 0)), thetas)
    # B runs at S instants each, run-major: row b * S + s belongs to run b
    assert torch.equal(plant.theta_rows(6), thetas.repeat_interleave(2, dim=0))
    with pytest.raises(ValueError):
        plant.theta_rows(4)


def test_rigid_ibvs_starts_each_run_at_its_drawn_depth():
    plant = ImageBasedVisualServo(n_points=2, inverse_depth=[0.5, 0.25], depth_model="rigid")
    plant.set_theta_true(torch.tensor([[0.375], [0.75]]))  # the nominal mean 0.375, and twice it
    depths = plant.initial_hidden(torch.zeros(2, 4))
    assert torch.allclose(depths, torch.tensor([[2.0, 4.0], [1.0, 2.0]]), rtol=1e-14)


def test_linear_value_matrix_per_run_matches_scipy():
    b0 = [[1.0, 0.0], [0.5, 1.0]]
    plant = LinearDriftFree(b0, 2.0)
    thetas = torch.tensor([[0.5], [2.0], [3.0]])
    plant.set_theta_true(thetas)
    q, r = torch.diag(torch.tensor([2.0, 1.0])), torch.diag(torch.tensor([1.0, 2.0]))
    p = plant.optimal_value_matrix(q, r)
    assert p.shape == (3, 2, 2)
    for run, theta in enumerate(thetas[:, 0].tolist()):
        b = theta * np.asarray(b0)
        expected = scipy.linalg.solve_continuous_are(np.zeros((2, 2)), b, q.numpy(), r.numpy())
        np.testing.assert_allclose(p[run].numpy(), expected, rtol=1e-9, atol=1e-12)


def test_monte_carlo_config_draws_the_experiment_ranges():
    experiment = build(composed("experiment=wmr_paper", "batch=monte_carlo", "batch.size=32"))
    thetas = experiment.system.plant.theta_true
    assert thetas.shape == (32, 2) and experiment.x0.shape == (32, 3)
    assert (thetas[:, 0] >= 1.0).all() and (thetas[:, 0] <= 2.0).all()
    assert (thetas[:, 1] >= 0.5).all() and (thetas[:, 1] <= 1.5).all()
    assert ((experiment.x0 - torch.tensor([2.0, 2.0, 0.7853981633974483])).abs() <= 0.05).all()
    optimal = build(composed("experiment=linear_optimal", "batch=monte_carlo", "batch.size=5",
                             "theta_range=[[1.0,3.0]]"))
    weights = optimal_critic_weights(optimal.system)
    assert weights.shape == (5, optimal.system.basis.n_features) and not torch.allclose(weights[0], weights[1])


def test_summary_counts_successes_and_takes_quantiles_over_ok_runs():
    metrics = {"run_status": ["ok", "ok", "ok", "diverged", "ok"],
               "final_state_error": [0.01, 0.2, 0.05, 0.01, 0.3], "theta_error": [1, 2, 3, 4, 5],
               "cost": [10.0, 20.0, 30.0, 40.0, 50.0]}
    summary = batch_summary(metrics, BatchSpec(size=5, success=SuccessCriterion(tolerance=0.1)))
    assert (summary["runs"], summary["ok"], summary["diverged"], summary["successes"]) == (5, 4, 1, 2)
    assert summary["success_rate"] == pytest.approx(0.4)
    ok_errors = np.array([0.01, 0.2, 0.05, 0.3])
    assert summary["final_state_error"]["median"] == pytest.approx(np.median(ok_errors))
    assert summary["final_state_error"]["p90"] == pytest.approx(np.quantile(ok_errors, 0.9))
    assert summary["cost"]["median"] == pytest.approx(np.median([10.0, 20.0, 30.0, 50.0]))


def test_monte_carlo_run_reports_its_summary(aac_run):
    run = aac_run("batch=monte_carlo", "batch.size=6", "t_final=2")
    assert run.returncode == 0, run.stderr
    metrics = run.metrics()
    summary = metrics["summary"]
    assert summary["runs"] == 6 and summary["ok"] == 6
    errors = metrics["final_state_error"]
    assert summary["successes"] == sum(e < summary["success_tolerance"] for e in errors)
    assert summary["final_state_error"]["median"] == pytest.approx(float(np.median(errors)))
    assert len({tuple(t) for t in metrics["theta_true"]}) == 6
    assert (run.run_dir() / "figures" / "fig_regulation.png").stat().st_size > 0


def test_a_device_this_machine_lacks_is_a_config_error(aac_run):
    missing = "cuda:7" if torch.cuda.device_count() < 8 else "tpu"
    assert "device: expected" in aac_run(f"device={missing}", "t_final=0.1").config_error_line()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_gives_the_cpu_result_to_rounding():
    finals = {}
    for device in ("cpu", "cuda"):
        experiment = build(composed("experiment=wmr_paper", "t_final=3", "batch.size=4", f"device={device}"))
        result = simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                          experiment.solver, limits=experiment.limits)
        finals[device] = torch.cat([result.final_state.x, result.final_state.Wc, result.final_state.theta_hat], -1)
    assert (finals["cpu"] - finals["cuda"].cpu()).abs().max() < 1e-8


def test_a_sweep_of_batches_gets_a_success_rate_column(tmp_path):
    from aac_torch.summarize import Job, table

    jobs = [Job(tmp_path / str(k), str(k), [f"seed={k}"], status="ok",
                metrics={"batch_size": 4, "summary": {"success_rate": rate}, "final_state_error": [0.1, 0.2]})
            for k, rate in enumerate([0.75, 1.0])]
    columns, rows = table(jobs)
    assert columns.index("success_rate") == columns.index("runs") + 1
    assert [row["success_rate"] for row in rows] == [0.75, 1.0]
    single = [Job(tmp_path / "s", "s", ["seed=0"], status="ok", metrics={"batch_size": 1})]
    assert "success_rate" not in table(single)[0]
