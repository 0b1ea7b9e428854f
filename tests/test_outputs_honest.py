"""Outputs that say what happened: frozen runs are marked (``valid``), the learning's health is reported, and
fe_time is the time at which finite excitation held, not one sample later."""

import math

import numpy as np
import pytest
import torch

import aac_torch as aac
from aac_torch.cli import _summary
from aac_torch.health import batch_notes, code, health_counts
from aac_torch.learning.history_stack import smallest_eigenvalue
from aac_torch.metrics import batch_summary, fe_times
from aac_torch.monte_carlo import BatchSpec
from aac_torch.outputs.figures import masked
from aac_torch.simulation import frozen_at, valid_mask

RUNAWAY = ("t_final=4", "batch.size=12", "batch.spread=0.6", "seed=3")  # run 4 crosses limits.error_ratio at 3.79 s
SICK = ("t_final=2", "critic.initial_weights=-1", "estimator.fe_threshold=1e6", "estimator.theta_min=[0.99,0.49]")


def _run(*overrides, output_dir=None):
    return aac.run(aac.build(aac.compose("experiment=wmr_paper", "output.progress=false", *overrides)), output_dir)


@pytest.fixture(scope="module")
def runaway(tmp_path_factory):
    folder = tmp_path_factory.mktemp("runaway")
    return _run(*RUNAWAY, "output.tensorboard=false", output_dir=folder)


# ---------------------------------------------------------------- frozen runs


def test_a_frozen_member_is_invalid_after_the_segment_it_diverged_in(runaway):
    samples, result = runaway.simulation.samples, runaway.simulation
    valid = samples["valid"]
    assert valid.dtype == torch.bool and valid.shape == samples["value"].shape
    (event,) = result.divergence
    run = event["run"]
    assert result.run_status[run] == "diverged"
    assert valid[[r for r in range(valid.shape[0]) if r != run]].all()  # the others: every sample their own
    last = int(valid[run].sum()) - 1
    assert valid[run, :last + 1].all() and not valid[run, last + 1:].any()
    assert float(samples["t"][last]) == pytest.approx(frozen_at(event, 0.1)) == pytest.approx(3.7)
    x = samples["x"][run]
    assert torch.equal(x[last + 1:], x[last].expand_as(x[last + 1:]))  # invalid: the held state
    assert not torch.equal(x[last], x[last - 1])  # valid: still integrated up to there


def test_the_run_folder_keeps_the_mask_and_the_summary_separates_the_frozen(runaway):
    loaded = aac.load_run(runaway.output_dir)
    assert loaded.trajectory["valid"].dtype == np.bool_
    assert np.array_equal(loaded.trajectory["valid"], runaway.simulation.samples["valid"].numpy())
    summary = loaded.metrics["summary"]
    assert (summary["runs"], summary["ok"], summary["diverged"]) == (12, 11, 1)
    assert summary["divergence_time"] == {"median": pytest.approx(3.79), "first": pytest.approx(3.79)}
    ok = [e for e, status in zip(loaded.metrics["final_state_error"], loaded.metrics["run_status"]) if status == "ok"]
    assert summary["final_state_error"]["median"] == pytest.approx(float(np.median(ok)))
    assert (runaway.output_dir / "figures" / "fig_regulation.png").stat().st_size > 0


def test_frozen_at_is_the_start_of_the_segment_or_the_stall():
    assert frozen_at({"run": 0, "time": 3.79, "quantities": ["|x| > 100"]}, 0.1) == pytest.approx(3.7)
    assert frozen_at({"run": 0, "time": 3.8, "quantities": ["|x| > 100"]}, 0.1) == pytest.approx(3.7)  # a segment end
    assert frozen_at({"run": 0, "time": 0.05, "quantities": ["|x| > 100"]}, 0.1) == 0.0
    assert frozen_at({"run": 0, "time": 0.0, "quantities": ["|x| > 100"]}, 0.1) == 0.0
    assert frozen_at({"run": 0, "time": 1.2, "quantities": ["solver stalled (...)"]}, 0.1) == 1.2
    times = torch.round(torch.arange(0, 41) * 0.01, decimals=12).double()
    mask = valid_mask(times, 3, [{"run": 2, "time": 0.25, "quantities": ["|x| > 100"]}], 0.1)
    assert mask[:2].all() and mask[2].tolist() == [k <= 20 for k in range(41)]


def test_figures_draw_a_frozen_run_only_where_it_was_integrated():
    valid = np.array([[True, True, True], [True, False, False]])
    samples = {"t": np.array([0.0, 0.1, 0.2]), "valid": valid, "x": np.arange(12.0).reshape(2, 3, 2),
               "value": np.ones((2, 3)), "J": np.ones((2, 3), dtype=np.float32)}
    out = masked(samples)
    assert np.array_equal(out["t"], samples["t"]) and np.array_equal(out["valid"], valid)
    assert np.array_equal(out["x"][0], samples["x"][0]) and np.isnan(out["x"][1, 1:]).all()
    assert np.array_equal(out["x"][1, 0], samples["x"][1, 0])
    assert np.isnan(out["value"][1, 1:]).all() and np.isnan(out["J"][1, 2]) and out["J"].dtype == np.float32
    assert masked({"t": samples["t"], "x": samples["x"]})["x"] is samples["x"]  # no mask: as it was


# ---------------------------------------------------------------- health


@pytest.fixture(scope="module")
def paper():
    return _run()


def test_the_paper_run_is_healthy_and_excited_from_the_first_recording(paper):
    metrics = paper.metrics
    assert metrics["status"] == "ok" and metrics["health"] == [[]] and metrics["health_notes"] == []
    assert metrics["fe_time"] == [0.1]  # the first recording (0.099, stencil to 0.1) excites the stack
    assert metrics["summary"]["health"] == {"runs_with_warnings": 0, "warnings": {}}
    assert "health" not in _summary(metrics, "out")


def test_a_run_built_to_be_sick_gets_every_warning_and_stays_ok(tmp_path):
    result = _run(*SICK)
    metrics = result.metrics
    assert metrics["status"] == "ok" and metrics["run_status"] == ["ok"]
    (warnings,) = metrics["health"]
    assert [code(w) for w in warnings] == ["value_negative", "error_grew", "fe_never", "weights_moving",
                                           "theta_at_bound"], warnings
    assert all(w.split(":", 1)[1].strip() for w in warnings)  # each says its numbers
    assert metrics["fe_time"] == [None] and metrics["error_ratio"][0] > 1
    line = _summary(metrics, tmp_path)
    assert "health: 5 warnings (value_negative, error_grew, fe_never, weights_moving, theta_at_bound)" in line


def test_a_true_theta_outside_the_projection_box_is_a_warning_on_its_runs_only():
    """theta_outside: the runs whose true theta leaves the estimator's box (theta_hat cannot reach it) get it, and
    stay ok (a robustness study may want them there); the others do not."""
    result = _run("t_final=1", "batch=monte_carlo", "batch.size=8", "theta_range=[[1.0,3.0],[0.5,1.5]]",
                  "estimator.theta_max=[2.0,2.0]")
    metrics = result.metrics
    outside = [theta[0] > 2.0 for theta in metrics["theta_true"]]
    assert any(outside) and not all(outside), metrics["theta_true"]  # the draw puts runs on both sides
    assert metrics["run_status"] == ["ok"] * 8
    flagged = [any(code(w) == "theta_outside" for w in warnings) for warnings in metrics["health"]]
    assert flagged == outside
    for warnings, theta in zip(metrics["health"], metrics["theta_true"]):
        for warning in warnings:
            if code(warning) == "theta_outside":
                assert f"theta_true[0] = {theta[0]:.4g} above 2" in warning, warning


def test_tensorboard_gets_the_health(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from aac_torch.outputs.tensorboard import TensorBoardLogger

    logger = TensorBoardLogger(tmp_path / "tb")
    logger.add_hparams({}, {"status": "ok", "t_final": 2.0, "health": [["error_grew: error_ratio = 1.2 > 1"], []],
                            "health_notes": ["theta_not_drawn: ..."]})
    logger.close()
    events = EventAccumulator(str(tmp_path / "tb"), size_guidance={"tensors": 0}).Reload()
    (count,) = events.Scalars("health/warnings")
    assert count.value == 1.0 and count.step == 2000
    (text,) = events.Tensors("health/text_summary")
    content = text.tensor_proto.string_val[0].decode()
    assert "run 0: error_grew" in content and "note: theta_not_drawn" in content


def test_a_batch_that_shares_theta_gets_a_note_and_counts_its_warnings():
    assert code(batch_notes(BatchSpec(size=4))[0]) == "theta_not_drawn"
    assert batch_notes(BatchSpec(size=4, theta=[[1.0, 2.0], [0.5, 1.5]])) == []
    assert batch_notes(BatchSpec(size=1)) == [] and batch_notes(None) == []
    health = [["value_negative: a", "error_grew: b"], [], ["error_grew: c"]]
    assert health_counts(health) == {"runs_with_warnings": 2, "warnings": {"value_negative": 1, "error_grew": 2}}
    metrics = {"status": "ok", "t_final": 2.0, "wall_time_s": 1.0, "nfe": 10, "run_status": ["ok"] * 3,
               "health": health, "health_notes": batch_notes(BatchSpec(size=3)), "divergence": []}
    metrics["summary"] = batch_summary(metrics, BatchSpec(size=3))
    assert metrics["summary"]["health"]["runs_with_warnings"] == 2
    assert metrics["summary"]["divergence_time"] == {"median": None, "first": None}
    line = _summary(metrics, "out")
    assert "health: 2 of 3 runs warned (value_negative 1, error_grew 2)" in line and "note: theta_not_drawn" in line


# ---------------------------------------------------------------- fe_time


def test_fe_time_is_the_recording_at_which_the_stack_became_exciting():
    t = torch.round(torch.arange(0, 31) * 0.01, decimals=12).double()
    late = torch.where(t > 0.1 + 1e-9, 0.5, 0.0)[None]  # the sample at 0.1 holds the stack before its point
    prompt = torch.where(t > 0.1 - 1e-9, 0.5, 0.0)[None]  # a sample at 0.1 that holds it after
    assert fe_times(late, t, 1e-3, 0.1) == fe_times(prompt, t, 1e-3, 0.1) == [0.1]
    assert fe_times(torch.zeros(1, 31, dtype=torch.float64), t, 1e-3, 0.1) == [None]
    coarse = torch.round(torch.arange(0, 11) * 0.03, decimals=12).double()  # 0.09, 0.12: the change at 0.1
    assert fe_times(torch.where(coarse > 0.1, 0.5, 0.0)[None], coarse, 1e-3, 0.1) == [0.1]


@pytest.mark.parametrize("dt_sample", [0.01, 0.03])
def test_fe_time_of_a_run_that_needs_three_points_is_exact(dt_sample):
    """fe_threshold 2: lambda_min of the stack is 0.38, 1.62, 2.89 after its first three points (recorded at 0.099,
    0.199, 0.299, each taken at its stencil's end 0.1, 0.2, 0.3): the law holds from 0.3 s."""
    experiment = aac.build(aac.compose("experiment=wmr_paper", "output.progress=false", "t_final=0.99",
                                       "estimator.fe_threshold=2", f"dt_sample={dt_sample}"))  # divides 0.99 s
    result = aac.run(experiment)
    stack = result.simulation.stack
    regressors = stack.regressors[0, :stack.count]
    excited = smallest_eigenvalue(torch.cumsum(regressors.mT @ regressors, dim=0)) > 2.0
    points = int(excited.float().argmax()) + 1
    assert points == 3
    taken = float(stack.times[0, points - 1]) + max(experiment.system.estimator.sample_offsets())
    assert result.metrics["fe_time"] == [pytest.approx(taken, abs=1e-12)] and math.isclose(taken, 0.3)
