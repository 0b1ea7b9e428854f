"""The real CLI in a temporary folder: every output of the contract, and clean failures."""

import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def test_short_run_writes_every_output(aac_run):
    run = aac_run("t_final=1.0", "output.histogram_every=10")
    assert run.returncode == 0, run.stderr
    folder = run.run_dir()
    assert (folder / ".hydra" / "config.yaml").exists()
    metrics = run.metrics()
    assert metrics["status"] == "ok" and metrics["t_final"] == pytest.approx(1.0)
    assert metrics["nfe"] > 0 and metrics["wall_time_s"] > 0
    assert metrics["timings"]["figures"] > 0 and metrics["timings"]["tensorboard"] > 0  # phases of their own
    for key in ["final_state_error", "theta_hat", "theta_true", "theta_error", "actor_critic_gap", "cost"]:
        assert len(metrics[key]) == 1, key
    trajectory = np.load(folder / "trajectory.npz")
    samples = 101  # 0.01 s over 1 s
    shapes = {"t": (samples,), "x": (1, samples, 3), "u": (1, samples, 2), "Wc": (1, samples, 6),
              "Wa": (1, samples, 6), "theta_hat": (1, samples, 2), "value": (1, samples),
              "bellman_error": (1, samples), "lambda_min": (1, samples)}
    for key, shape in shapes.items():
        assert trajectory[key].shape == shape, key
    assert np.linalg.norm(trajectory["x"][0, -1] - [0, 0, np.pi / 2]) == pytest.approx(
        metrics["final_state_error"][0], rel=1e-12)
    for name in ["regulation_errors", "control", "value", "parameters", "critic_weights", "actor_weights"]:
        assert (folder / "figures" / f"{name}.png").stat().st_size > 10_000, name

    events = EventAccumulator(str(folder / "tb"), size_guidance={"scalars": 0, "histograms": 0}).Reload()
    tags = set(events.Tags()["scalars"])
    expected = {"state/xbar_norm", "value/V", "estimator/lambda_min", "bellman/delta", "cost/J",
                *[f"state/x/{name}" for name in ("X", "Y", "psi")], *[f"control/u/{name}" for name in ("v", "omega")],
                *[f"critic/Wc/{k}" for k in range(6)], *[f"actor/Wa/{k}" for k in range(6)],
                *[f"estimator/{kind}/{name}" for kind in ("theta_hat", "theta_true", "theta_error") for name in "ab"]}
    assert expected <= tags
    assert {"critic/Wc", "actor/Wa"} <= set(events.Tags()["histograms"])
    norms = events.Scalars("state/xbar_norm")
    assert len(norms) == samples and norms[-1].step == 1000
    assert norms[-1].value == pytest.approx(metrics["final_state_error"][0], rel=1e-6)


def test_batch_run_reports_one_value_per_run(aac_run):
    run = aac_run("t_final=0.5", "batch.size=3", "output.figures=false")
    assert run.returncode == 0, run.stderr
    metrics = run.metrics()
    assert all(len(metrics[key]) == 3 for key in ["final_state_error", "theta_hat", "cost", "actor_critic_gap"])
    tags = EventAccumulator(str(run.run_dir() / "tb")).Reload().Tags()["scalars"]
    assert "state/xbar_norm/median" in tags


@pytest.mark.parametrize("override, key", [("x0=[1,2]", "x0"), ("cost.R=-2", "cost.R"),
                                           ("estimator.derivative=spline", "estimator.derivative")])
def test_config_error_is_one_line_and_exit_code_2(aac_run, override, key):
    line = aac_run(override).config_error_line()
    assert f"{key}: expected" in line, line


@pytest.mark.parametrize("arguments, says", [
    (["--bogus", "t_final=0.3"], "unrecognized arguments: --bogus"),
    (["--cfg", "bogus"], "argument --cfg/-c: invalid choice: 'bogus'"),
])
def test_a_flag_hydra_refuses_is_one_line_and_exit_2(aac_cli, arguments, says):
    """Hydra's own parser printed its eight lines of usage first; the other tools' errors are one line already."""
    import argparse

    before = argparse.ArgumentParser.error
    run = aac_cli(*arguments)
    assert run.returncode == 2
    (line,) = run.stderr.strip().splitlines()
    assert line.startswith(f"aac-run: {says}") and line.endswith("(see aac-run --help)")
    assert argparse.ArgumentParser.error is before  # argparse itself is as it was


def test_a_run_folder_whose_log_cannot_be_written_names_hydra_run_dir(aac_cli, monkeypatch):
    """An existing folder that is read-only: Hydra's job log is the first file it writes there, and logging's
    "Unable to configure handler 'file'" was reported as a config error on "overrides"."""
    import logging

    from aac_torch import cli

    def refused(self):
        raise PermissionError(13, "Permission denied", self.baseFilename)

    monkeypatch.setattr(logging.FileHandler, "_open", refused)
    monkeypatch.setattr(cli, "_JOBS_STARTED", [])  # as in a fresh aac-run: no job of this process has started
    run = aac_cli("t_final=0.3", "hydra.run.dir=ro")
    assert run.returncode == 2
    (line,) = run.stderr.strip().splitlines()
    assert line == (f"aac-run: config error: hydra.run.dir: expected a folder that can be made and written, got "
                    f"'{run.cwd / 'ro' / 'cli.log'}' (Permission denied)")
