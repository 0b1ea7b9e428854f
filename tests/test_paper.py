"""The paper's WMR experiment (section V.B) through the real CLI, against the figures the project commits to."""

import pytest

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("derivative", ["central", "exact"])
def test_wmr_paper_run(aac_run, derivative):
    run = aac_run(f"estimator.derivative={derivative}", "output.figures=false")
    assert run.returncode == 0, run.stderr
    metrics = run.metrics()
    assert metrics["status"] == "ok" and metrics["t_final"] == pytest.approx(20.0)
    a_hat, b_hat = metrics["theta_hat"][0]
    assert abs(a_hat - 1.5) <= 0.01 * 1.5 and abs(b_hat - 1.0) <= 0.01 * 1.0
    assert metrics["final_state_error"][0] <= 0.1
    assert metrics["actor_critic_gap"][0] <= 1e-3
    assert metrics["wall_time_s"] < 120


def test_wmr_paper_batch_of_8(aac_run):
    run = aac_run("batch.size=8", "output.figures=false", "output.tensorboard=false")
    assert run.returncode == 0, run.stderr
    metrics = run.metrics()
    assert metrics["batch_size"] == 8 and len(metrics["final_state_error"]) == 8
    assert all(abs(a - 1.5) <= 0.015 and abs(b - 1.0) <= 0.01 for a, b in metrics["theta_hat"])
