"""batch=grid (aac_torch/grid.py): the runs are the grid's points, grid.csv and the maps agree with metrics.json, and
every bad key fails on one line that names it."""

import csv
import json

import pytest
import torch

import aac_torch as aac
from aac_torch.errors import ConfigError
from aac_torch.grid import GridAxis, grid_table, parse_axes

FAST = ("t_final=0.5", "output.tensorboard=false", "output.progress=false")
X_THETA = "batch.grid=[{key: x0.0, low: -1, high: 1, points: 3}, {key: theta.1, values: [0.5, 1.0, 1.25]}]"


@pytest.fixture(scope="module")
def grid_run(tmp_path_factory):
    """A 3 x 3 WMR grid over the initial X and the true b, written to a run folder."""
    folder = tmp_path_factory.mktemp("grid")
    experiment = aac.build(aac.compose("experiment=wmr_paper", "batch=grid", X_THETA, *FAST))
    return experiment, aac.run(experiment, folder)


def test_runs_start_at_the_grid_points_with_their_theta(grid_run):
    experiment, result = grid_run
    x_values, b_values = [-1.0, 0.0, 1.0], [0.5, 1.0, 1.25]
    assert experiment.batch.size == experiment.x0.shape[0] == 9
    # row-major: the first axis slowest; what no axis names stays nominal (x0 = (2, 2, pi/4), theta = (1.5, 1))
    expected_x = torch.tensor([[x, 2.0, torch.pi / 4] for x in x_values for _ in b_values])
    expected_theta = torch.tensor([[1.5, b] for _ in x_values for b in b_values])
    assert torch.equal(torch.as_tensor(result.trajectory["x"][:, 0]), expected_x)
    assert torch.equal(torch.as_tensor(result.metrics["theta_true"]), expected_theta)
    grid = result.metrics["grid"]
    assert grid["shape"] == [3, 3]
    assert [(axis["key"], axis["nominal"], axis["unit"]) for axis in grid["axes"]] == [("x0.0", 2.0, "m"),
                                                                                        ("theta.1", 1.0, None)]


def test_grid_csv_rows_are_the_per_run_metrics(grid_run):
    _, result = grid_run
    metrics = json.loads((result.output_dir / "metrics.json").read_text())
    with open(result.output_dir / "grid.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ["run", "x0.0", "theta.1", "status", "success", "final_state_error", "error_ratio",
                             "cost", "theta_error"]
    assert len(rows) == 9
    tolerance = metrics["summary"]["success_tolerance"]
    for run, row in enumerate(rows):
        assert int(row["run"]) == run
        assert float(row["x0.0"]) == metrics["grid"]["axes"][0]["values"][run // 3]
        assert float(row["theta.1"]) == metrics["theta_true"][run][1]
        assert row["status"] == metrics["run_status"][run]
        for key in ("final_state_error", "error_ratio", "cost", "theta_error"):
            assert float(row[key]) == metrics[key][run]
        assert row["success"] == str(metrics["run_status"][run] == "ok"
                                     and metrics["final_state_error"][run] < tolerance)
    assert grid_table(metrics) == grid_table(result)  # the library's table is the file's


def test_the_maps_are_written(grid_run):
    _, result = grid_run
    for metric in ("success", "final_state_error", "error_ratio", "cost", "theta_error"):
        assert (result.output_dir / "figures" / f"grid_{metric}.png").stat().st_size > 1000


def test_one_axis_draws_a_line(tmp_path):
    from aac_torch.outputs.grid_figures import write_grid_figures  # noqa: PLC0415 - matplotlib

    metrics = {"run_status": ["ok", "ok", "diverged"], "final_state_error": [0.01, 0.2, 3.0],
               "summary": {"success_metric": "final_state_error", "success_tolerance": 0.1},
               "grid": {"shape": [3], "axes": [{"key": "x0.0", "label": "X(0)", "unit": "m", "values": [0, 1, 2],
                                                "nominal": 1.0}]}}
    written = write_grid_figures(tmp_path, metrics)
    assert sorted(path.name for path in written) == ["grid_final_state_error.png", "grid_success.png"]
    assert [row["success"] for row in grid_table(metrics)] == [True, False, False]


def test_axes_values_and_size():
    axes = parse_axes([{"key": "x0.1", "low": 0, "high": 1, "points": 5}, GridAxis("theta.0", values=[1, 2])])
    assert axes[0].grid_values().tolist() == [0, 0.25, 0.5, 0.75, 1]
    assert aac.BatchSpec(grid=axes, nominal_first=False, spread=0).size == 10


BAD_GRIDS = [
    ("[{key: x0.7, low: 0, high: 1, points: 3}]", "batch.grid[0].key", "from 0 to 2"),
    ("[{key: theta.2, low: 0, high: 1, points: 3}]", "batch.grid[0].key", "from 0 to 1"),
    ("[{key: critic.gamma_c, low: 1, high: 10, points: 3}]", "batch.grid[0].key", "critic.gamma_c is one value"),
    ("[{key: x1.0, low: 0, high: 1, points: 3}]", "batch.grid[0].key", "a per-run quantity"),
    # the noise levels are keys of their own, no component (they were listed as measurement.std.<i>)
    ("[{key: probing.amplitude, low: 0, high: 1, points: 2}]", "batch.grid[0].key",
     "(x0.<i>, theta.<i>, measurement.std, disturbance.std)"),
    ("[{key: plant.a, low: 1, high: 2, points: 3}]", "batch.grid[0].key", "true parameters are theta.<j> axes"),
    ("[{key: 'a..b', low: 1, high: 2, points: 3}]", "batch.grid[0].key", "a per-run quantity"),
    ("[{key: x0.0, low: 1, high: 0, points: 3}]", "batch.grid[0].high", "above low"),
    ("[{key: x0.0, low: 0, high: 1, points: 1}]", "batch.grid[0].points", "an integer in [2,"),
    ("[{key: x0.0, low: 0, high: 1}]", "batch.grid[0].points", "an integer in [2,"),
    ("[{key: x0.0, values: [1, 0.5]}]", "batch.grid[0].values", "increasing"),
    ("[{key: x0.0, values: [0, 1], low: 0}]", "batch.grid[0].low", "null beside values"),
    ("[{key: x0.0, low: 0, high: 1, points: 3, step: 2}]", "batch.grid[0]", "keys among"),
    ("[{key: x0.0, low: 0, high: 1, points: 3}, {key: x0.0, low: 0, high: 1, points: 3}]", "batch.grid",
     "different quantities"),
    ("[]", "batch.grid", "1 to 2 axes"),
    ("[{key: x0.0, low: 0, high: 1, points: 100000}, {key: x0.1, low: 0, high: 1, points: 100000}]", "batch.grid",
     "fits in memory"),
]


@pytest.mark.parametrize("grid, key, expected", BAD_GRIDS, ids=[case[0] for case in BAD_GRIDS])
def test_bad_grid_is_one_line_naming_the_key(aac_cli, grid, key, expected):
    line = aac_cli("batch=grid", f"batch.grid={grid}").config_error_line()
    assert f"{key}: expected" in line and expected in line, line


@pytest.mark.parametrize("override, key", [("batch.size=5", "batch.size"), ("batch.nominal_first=true",
                                                                           "batch.nominal_first"),
                                           ("batch.spread=0.1", "batch.spread"),
                                           ("batch.theta=${theta_range}", "batch.theta")])
def test_a_grid_refuses_the_draws(override, key):
    with pytest.raises(ConfigError, match=f"^{key}: expected"):
        aac.build(aac.compose("batch=grid", override))


def test_a_registered_quantity_becomes_a_grid_key():
    """The extension point: a module's own per-run quantity (here an offset of the initial heading) as a key."""
    from aac_torch.grid import GRID_TARGETS, GridTarget, register_grid_target  # noqa: PLC0415

    seen = {}

    def apply(experiment, component, values):
        seen["component"], seen["values"] = component, values.tolist()
        experiment.x0 = experiment.x0 + torch.stack([torch.zeros_like(values)] * 2 + [values], dim=-1)

    register_grid_target("heading_offset", GridTarget(nominal=lambda experiment, component: 0.0, apply=apply,
                                                      label=lambda experiment, component: (r"\Delta\psi", "rad")))
    try:
        experiment = aac.build(aac.compose("batch=grid", "batch.grid=[{key: heading_offset, values: [0, 0.5]}]"))
    finally:
        GRID_TARGETS.pop("heading_offset")
    assert seen == {"component": None, "values": [0.0, 0.5]}
    assert experiment.x0[:, 2].tolist() == [torch.pi / 4, torch.pi / 4 + 0.5]
    assert experiment.grid.as_metrics()["axes"][0]["unit"] == "rad"


def test_a_noise_level_is_a_grid_axis():
    """measurement.std per run: run r's noise is its own realisation scaled to its grid value (0: no noise)."""
    axis = "batch.grid=[{key: measurement.std, values: [0, 0.02]}]"
    experiment = aac.build(aac.compose("measurement=noise", "batch=grid", axis, *FAST))
    assert experiment.system.measurement.std.tolist() == [0.0, 0.02]
    noise = experiment.system.measurement(torch.tensor(0.3, dtype=torch.float64), 2)
    assert noise[0].abs().max() == 0 and noise[1].abs().max() > 0
    with pytest.raises(ConfigError, match="measurement=noise for a measurement.std axis"):
        aac.build(aac.compose("batch=grid", axis))


NEGATIVE = r"^batch.grid\[0\].values: expected noise levels \(std\) of at least 0, got \[-"


@pytest.mark.parametrize(("axis", "message"), [
    ("{key: disturbance.std, values: [-0.1, 0.1]}", NEGATIVE + r"0.1\]$"),
    # an even axis's values are not the user's to name: its low is (it named batch.grid[0].values)
    ("{key: disturbance.std, low: -1, high: 1, points: 3}",
     r"^batch.grid\[0\].low: expected noise levels \(std\) of at least 0, got -1$"),
    ("{key: disturbance.std.9, values: [0.1, 0.2]}",
     r"^batch.grid\[0\].key: expected disturbance.std \(one noise level per run, for all its channels\), got "
     r"'disturbance.std.9'$"),
])
def test_a_noise_level_axis_refuses_negative_levels_and_a_channel_of_its_own(axis, message):
    with pytest.raises(ConfigError, match=message):
        aac.build(aac.compose("disturbance=noise", "batch=grid", f"batch.grid=[{axis}]", *FAST))


def test_an_ibvs_grid_says_how_to_undo_the_experiment_s_spread_and_runs_with_it_undone():
    """experiment=ibvs_paper sets batch.spread (its random starts) after batch=grid's 0: the refusal now says
    batch.spread=0, with which the grid builds."""
    axis = "batch.grid=[{key: theta.0, values: [0.4, 0.6]}]"
    with pytest.raises(ConfigError, match=r"^batch.spread: expected 0 with a grid.*batch.spread=0 to undo, got 0.02$"):
        aac.build(aac.compose("experiment=ibvs_paper", "batch=grid", axis))
    experiment = aac.build(aac.compose("experiment=ibvs_paper", "batch=grid", axis, "batch.spread=0"))
    assert experiment.system.plant.theta_true.reshape(-1).tolist() == [0.4, 0.6]
