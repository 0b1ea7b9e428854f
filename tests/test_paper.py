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


def test_ibvs_paper_run_constant_depth(aac_run):
    run = aac_run("experiment=ibvs_paper", "output.figures=false")
    assert run.returncode == 0, run.stderr
    metrics = run.metrics()
    assert metrics["status"] == "ok" and metrics["t_final"] == pytest.approx(30.0)
    assert metrics["error_ratio"][0] <= 0.05
    assert abs(metrics["theta_hat"][0][0] - 0.5) <= 0.02 * 0.5
    assert metrics["left_image"] == [False]
    assert metrics["final_pixel_error"][0] > 0


def test_ibvs_paper_run_rigid_depth(aac_run):
    run = aac_run("experiment=ibvs_paper", "plant.depth_model=rigid")
    assert run.returncode == 0, run.stderr
    metrics = run.metrics()
    assert metrics["status"] == "ok" and metrics["error_ratio"][0] <= 0.05
    depths = metrics["true_inverse_depth"][0]
    assert max(depths) - min(depths) > 0.01  # the depths really moved apart
    assert 0.95 * min(depths) <= metrics["theta_hat"][0][0] <= 1.05 * max(depths)
    figures = run.run_dir() / "figures"
    for name in ["feature_error_norm", "velocity_norms", "value", "parameters", "critic_weights", "actor_weights",
                 "image_plane", "fig_regulation", "fig_learning"]:
        assert (figures / f"{name}.png").exists(), name


@pytest.mark.parametrize("depth_model", ["constant", "rigid"])
def test_ibvs_classic_baseline_with_true_depth(aac_run, depth_model):
    run = aac_run("experiment=ibvs_paper", "controller=classic_ibvs", f"plant.depth_model={depth_model}",
                  "output.figures=false", "output.tensorboard=false")
    assert run.returncode == 0, run.stderr
    metrics = run.metrics()
    assert metrics["status"] == "ok" and metrics["error_ratio"][0] <= 0.01
    assert metrics["theta_hat"] == [[1.0]]  # the learning laws are frozen under a baseline
