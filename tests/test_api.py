"""The public face, ``import aac_torch as aac``: compose, build, run, load_run and the building blocks."""

import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch

import aac_torch as aac

REPO = Path(__file__).resolve().parent.parent


def test_every_public_name_exists_and_is_documented():
    assert len(aac.__all__) == len(set(aac.__all__))
    import aac_torch.composition  # noqa: F401 - a submodule imported first must not shadow a public name
    import aac_torch.runner  # noqa: F401

    for name in aac.__all__:
        item = getattr(aac, name)
        assert not isinstance(item, types.ModuleType), f"aac.{name} is a module"
        assert (item.__doc__ or "").strip(), f"aac.{name} has no docstring"


def test_hydra_composes_the_packaged_configs_after_importing_the_package_only():
    """The schemas are registered by ``import aac_torch``: Hydra's own compose API works without the CLI."""
    code = ("import aac_torch, sys\n"
            "from hydra import compose, initialize_config_module\n"
            "with initialize_config_module(config_module='aac_torch.conf', version_base=None):\n"
            "    cfg = compose(config_name='config', overrides=['experiment=ibvs_paper'])\n"
            "assert 'aac_torch.cli' not in sys.modules\n"
            "print(cfg.plant._target_, cfg.critic.gamma_c)\n")
    process = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd="/")
    assert process.returncode == 0, process.stderr
    assert process.stdout.split() == ["aac_torch.plants.ImageBasedVisualServo", "2.0"]


def _torch_state():
    return torch.get_num_threads(), torch.get_default_dtype(), torch.random.get_rng_state()


@pytest.mark.parametrize("overrides", [["t_final=0.5"], ["t_final=0.5", "dtype=float32", "basis=rbf", "batch.size=3"]])
def test_build_and_run_leave_threads_dtype_and_random_state_as_they_found_them(overrides, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    torch.set_default_dtype(torch.float32)  # not the run's float64: a leak would show
    threads, dtype, rng = _torch_state()
    experiment = aac.build(aac.compose(*overrides))
    after_build = _torch_state()
    result = aac.run(experiment)
    after_run = _torch_state()
    for state in (after_build, after_run):
        assert state[:2] == (threads, dtype)
        assert torch.equal(state[2], rng)
    assert result.metrics["status"] == "ok"
    assert list(tmp_path.iterdir()) == []  # no output_dir: nothing written


def test_run_returns_metrics_and_arrays_and_writes_only_when_asked(tmp_path):
    experiment = aac.build(aac.compose("t_final=1", "batch.size=2"))
    result = aac.run(experiment)
    assert result.output_dir is None and result.config is experiment.config
    assert result.trajectory["x"].shape == (2, 101, 3) and isinstance(result.trajectory["x"], np.ndarray)
    assert result.trajectory["t"].shape == (101,)
    np.testing.assert_allclose(result.trajectory["x"][:, -1], result.simulation.final_state.x.numpy())
    written = aac.run(experiment, output_dir=tmp_path / "run")
    for name in ("metrics.json", "trajectory.npz", ".hydra/config.yaml", "tb", "figures"):
        assert (tmp_path / "run" / name).exists(), name
    loaded = aac.load_run(tmp_path / "run")
    assert loaded.metrics["final_state_error"] == pytest.approx(written.metrics["final_state_error"], rel=0, abs=0)
    assert loaded.metrics["final_state_error"] == pytest.approx(result.metrics["final_state_error"], rel=1e-12)
    assert set(loaded.trajectory) == set(written.trajectory)
    np.testing.assert_array_equal(loaded.trajectory["Wc"], written.trajectory["Wc"])
    assert loaded.config.critic.gamma_c == experiment.config.critic.gamma_c


def test_load_run_reads_a_cli_run_folder(aac_run):
    cli = aac_run("t_final=0.5", "output.figures=false")
    assert cli.returncode == 0, cli.stderr
    loaded = aac.load_run(cli.run_dir())
    assert loaded.metrics == cli.metrics()
    assert loaded.trajectory["x"].shape[-1] == 3 and loaded.config.t_final == 0.5


@pytest.mark.parametrize("text, expected", [("[1, 2]", "a JSON list, not an object"),
                                            ('{"status": "ok", "t_fin', "not a readable metrics.json")])
def test_load_run_of_a_metrics_json_that_is_no_run_s_names_the_file(tmp_path, text, expected):
    (tmp_path / "metrics.json").write_text(text)
    with pytest.raises(ValueError) as error:
        aac.load_run(tmp_path)
    assert str(error.value).startswith(f"{tmp_path / 'metrics.json'}: ") and expected in str(error.value)
    assert "\n" not in str(error.value)


def test_load_run_of_a_folder_without_metrics_names_the_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a run folder"):
        aac.load_run(tmp_path)


def test_compose_reports_a_bad_override_as_a_config_error_on_its_key():
    with pytest.raises(aac.ConfigError, match=r"^critic\.gama_c: Key 'gama_c' not in 'CriticConf'"):
        aac.compose("critic.gama_c=1")
    with pytest.raises(aac.ConfigError, match=r"^plant: Could not find 'plant/unicycle'"):
        aac.compose("plant=unicycle")


def test_compose_finds_a_users_own_options(tmp_path):
    (tmp_path / "plant").mkdir()
    (tmp_path / "plant" / "slow_wmr.yaml").write_text("defaults:\n  - wmr\n  - _self_\n\na: 0.5\n")
    cfg = aac.compose("plant=slow_wmr", config_dirs=[tmp_path])
    assert cfg.plant.a == 0.5 and cfg.plant.b == 1.0


def test_an_experiment_built_by_hand_runs_with_the_classes_defaults():
    torch.set_default_dtype(torch.float64)
    plant = aac.WheeledMobileRobot()
    basis = aac.PolynomialBasis(n_inputs=3)
    cost = aac.Cost(n=3, m=2, Q=2.0)
    system = aac.ClosedLoop(plant, basis, cost, aac.Critic(basis, gamma_c=10.0, c1=10.0, initial_weights=5.0),
                            aac.Actor(basis, R=cost.R, gamma_a2=10.9, initial_weights=10.0),
                            aac.ConcurrentLearningEstimator(n_params=2, theta_hat0=[1.0, 0.5]), aac.PaperProbe(),
                            torch.tensor([0.0, 0.0, 1.5707963267948966]))
    experiment = aac.Experiment(system=system, x0=torch.tensor([[2.0, 2.0, 0.7853981633974483]]), t_final=2.0,
                                dt_sample=0.01)
    result = aac.run(experiment)
    assert result.metrics["status"] == "ok" and result.config is None
    assert result.metrics["final_state_error"][0] < 0.5 * np.linalg.norm([2.0, 2.0, 0.7853981633974483 - 1.5708])


@pytest.mark.parametrize("field, value", [("t_final", 0.0), ("t_final", float("inf")), ("dt_sample", 3.0)])
def test_an_experiment_rejects_a_bad_horizon_on_its_field(field, value):
    experiment = aac.build(aac.compose("t_final=2"))
    values = {"t_final": 2.0, "dt_sample": 0.01, field: value}
    with pytest.raises(aac.ConfigError, match=f"^{field}: expected"):
        aac.Experiment(system=experiment.system, x0=experiment.x0, **values)


def test_the_readme_python_example_runs(tmp_path):
    text = (REPO / "README.md").read_text()
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    process = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                             timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert process.returncode == 0, process.stderr
    assert process.stdout.startswith("ok"), process.stdout


@pytest.fixture(scope="module")
def short_experiment():
    return aac.build(aac.compose("t_final=0.2", "output.progress=false"))


@pytest.mark.parametrize("field, value, expected", [("output", None, "an OutputSettings"),
                                                    ("camera", "x", "a PinholeCamera, or None"),
                                                    ("limits", {"state": 1.0}, "a Limits"),
                                                    ("dtype", "float64", "a torch.dtype"),
                                                    ("x0", [[2.0, 2.0, 0.8]], "a tensor")])
def test_an_experiment_refuses_a_field_of_another_class_on_its_name(short_experiment, field, value, expected):
    import dataclasses

    with pytest.raises(aac.ConfigError, match=f"^{field}: expected {expected}") as error:
        dataclasses.replace(short_experiment, **{field: value})
    assert type(value).__name__ in str(error.value)


@pytest.mark.parametrize("arguments, key", [({"progress": 3}, "progress"), ({"progress": "yes"}, "progress"),
                                            ({"output_dir": "FILE"}, "output_dir")])
def test_run_refuses_a_progress_or_a_folder_that_is_none_before_writing(short_experiment, tmp_path, arguments, key):
    file = tmp_path / "a_file"
    file.write_text("kept")
    arguments = {name: file if value == "FILE" else value for name, value in arguments.items()}
    with pytest.raises(aac.ConfigError, match=f"^{key}: expected"):
        aac.run(short_experiment, **arguments)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["a_file"] and file.read_text() == "kept"


def test_run_takes_each_documented_progress(short_experiment):
    class Bar:
        def __init__(self):
            self.total = 0.0

        def update(self, seconds):
            self.total += seconds

    bar = Bar()
    for progress in (None, False, "auto", bar):
        assert aac.run(short_experiment, progress=progress).metrics["status"] == "ok"
    assert bar.total == pytest.approx(0.2)


def test_load_run_names_a_path_that_is_none_and_a_metrics_json_without_a_status(tmp_path):
    with pytest.raises(aac.ConfigError, match="^path: expected a run folder's path, got 'NoneType'"):
        aac.load_run(None)
    (tmp_path / "metrics.json").write_text("{}")
    with pytest.raises(ValueError, match=r"metrics\.json: not a run's metrics \(no status\)$"):
        aac.load_run(tmp_path)


def test_assess_and_run_together_name_an_argument_of_another_class(short_experiment):
    result = aac.run(short_experiment)
    with pytest.raises(aac.ConfigError, match="^result: expected a SimulationResult .*got 'Result'"):
        aac.assess(short_experiment, result)
    assert "J_policy" in aac.assess(short_experiment, result.simulation, warn=lambda line: None).metrics
    with pytest.raises(aac.ConfigError, match="^experiment: expected an Experiment"):
        aac.assess(result, result.simulation)
    for call in (aac.run_together, aac.simulate_together):
        with pytest.raises(aac.ConfigError, match="^experiments\\[1\\]: expected an Experiment.*got 'NoneType'"):
            call([short_experiment, None])
