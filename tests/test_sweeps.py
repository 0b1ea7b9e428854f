"""Sweeps: the summary of a sweep folder, the objective a sweeper gets, TensorBoard hparams, and real sweeps through
the joblib, submitit and optuna plugins in which one job fails and the others go on."""

import csv
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2

from aac_torch import cli, summarize
from aac_torch.errors import ConfigError
from aac_torch.objective import Objective
from aac_torch.outputs.tensorboard import TensorBoardLogger

BROKEN_PLANT = '''
from aac_torch.plants import WheeledMobileRobot


class Broken(WheeledMobileRobot):
    """A plant with a bug that shows only once the simulation is under way (its contract, checked at build, holds)."""

    calls = 0

    def regressor(self, x):
        Broken.calls += 1
        if Broken.calls > 50:
            raise RuntimeError("boom in the regressor")
        return super().regressor(x)
'''


# ---------------------------------------------------------------- a synthetic sweep folder


def _job(sweep: Path, name: str, overrides: list[str], metrics: dict | None = None,
         xbar0: float | None = None) -> Path:
    folder = sweep / name
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "overrides.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(overrides)))
    if metrics is not None:
        (folder / "metrics.json").write_text(json.dumps(metrics))
    if xbar0 is not None:
        t = np.linspace(0, 2, 201)
        xbar = xbar0 * np.exp(-t)[None, :, None] * np.ones((2, 1, 3))  # (B, T, n)
        np.savez(folder / "trajectory.npz", t=t, xbar=xbar)
    return folder


def _ok(cost: list, **extra) -> dict:
    runs = len(cost)
    return {"status": "ok", "message": None, "t_final": 2.0, "wall_time_s": 1.5, "nfe": 100, "batch_size": runs,
            "final_state_error": [0.01 * (i + 1) for i in range(runs)], "theta_error": [1e-3] * runs,
            "cost": cost, "error_ratio": [0.5] * runs, **extra}


@pytest.fixture
def sweep(tmp_path) -> Path:
    """Jobs 0..3 over basis x seed: two ok (one a batch of 3), one that failed, one that left nothing but .hydra."""
    folder = tmp_path / "multirun" / "2026-01-01_00-00-00"
    folder.mkdir(parents=True)
    (folder / "multirun.yaml").write_text("hydra: {}\n")
    _job(folder, "0_basis=polynomial,seed=0", ["experiment=wmr_paper", "basis=polynomial", "seed=0"],
         _ok([25.0]), xbar0=3.0)
    _job(folder, "1_basis=polynomial,seed=1", ["experiment=wmr_paper", "basis=polynomial", "seed=1"],
         _ok([30.0, 10.0, 20.0]), xbar0=2.0)
    _job(folder, "2_basis=rbf,seed=0", ["experiment=wmr_paper", "basis=rbf", "seed=0"],
         {"status": "error", "message": "config error: basis.centers: expected a list"})
    _job(folder, "10_basis=rbf,seed=1", ["experiment=wmr_paper", "basis=rbf", "seed=1"])
    return folder


def test_summary_has_a_row_per_job_with_its_status_and_batch_medians(sweep, capsys):
    assert summarize.main([str(sweep)]) == 0
    rows = list(csv.DictReader((sweep / "summary.csv").open()))
    assert [row["job"] for row in rows] == ["0_basis=polynomial,seed=0", "1_basis=polynomial,seed=1",
                                            "2_basis=rbf,seed=0", "10_basis=rbf,seed=1"]  # job order, not text order
    assert [row["status"] for row in rows] == ["ok", "ok", "error", "missing"]
    assert rows[0]["overrides"] == "experiment=wmr_paper basis=polynomial seed=0"
    assert [(row["basis"], row["seed"]) for row in rows] == [("polynomial", "0"), ("polynomial", "1"),
                                                             ("rbf", "0"), ("rbf", "1")]
    assert "experiment" not in rows[0]  # the same in every job: not a column of its own
    assert float(rows[1]["cost"]) == 20.0 and float(rows[1]["final_state_error"]) == pytest.approx(0.02)
    assert rows[1]["runs"] == "3" and float(rows[1]["wall_time_s"]) == 1.5
    assert rows[2]["message"] == "config error: basis.centers: expected a list" and rows[2]["cost"] == ""
    assert "no metrics.json" in rows[3]["message"]
    assert "error_ratio" not in rows[0]  # only IBVS jobs bring it

    markdown = (sweep / "summary.md").read_text()
    assert "common overrides: experiment=wmr_paper" in markdown and "2 ok, 1 error, 1 missing" in markdown
    table = [line for line in markdown.splitlines() if line.startswith("|")]
    assert len(table) == 2 + 4 and "| 1_basis=polynomial,seed=1 | polynomial | 1 | ok | 3 |  | 0.02 |" in table[3]  # no summary: no success_rate
    assert markdown in capsys.readouterr().out
    assert (sweep / "xbar_norms.png").stat().st_size > 10_000


def test_ibvs_jobs_bring_the_error_ratio(tmp_path):
    _job(tmp_path, "0_seed=0", ["experiment=ibvs_paper", "seed=0"], _ok([1.0], final_pixel_error=[2.0]))
    _job(tmp_path, "1_seed=1", ["experiment=ibvs_paper", "seed=1"], _ok([3.0, 1.0], final_pixel_error=[2.0, 1.0]))
    columns, rows = summarize.table(summarize.find_jobs(tmp_path))
    assert "error_ratio" in columns and [row["error_ratio"] for row in rows] == [0.5, 0.5]


def test_the_figure_is_coloured_by_the_first_swept_key_that_is_not_the_seed(sweep):
    jobs = summarize.find_jobs(sweep)
    assert summarize.swept_keys(jobs) == ["basis", "seed"]
    assert summarize.colour_key(["seed", "critic.gamma_c"]) == "critic.gamma_c"
    assert summarize.colour_key(["seed"]) == "seed" and summarize.colour_key([]) is None
    colours, colour_bar = summarize._colours(["5", "20", "5", "100"])
    assert colour_bar is None and len(set(colours.values())) == 3
    _, colour_bar = summarize._colours([str(value) for value in range(1, 30)])  # too many for a legend
    assert colour_bar is not None
    assert summarize.plot_xbar_norms(jobs, sweep / "figure.png") == 2  # the jobs with a trajectory


def test_a_value_with_a_slash_nests_a_job_folder_and_it_is_still_found(tmp_path):
    _job(tmp_path, "0_experiment=ablations/no_cl", ["experiment=ablations/no_cl"], _ok([1.0]))
    _job(tmp_path, "1_experiment=wmr_paper", ["experiment=wmr_paper"], _ok([2.0]))
    (tmp_path / "multirun.yaml").write_text("hydra: {}\n")
    assert [job.name for job in summarize.find_jobs(tmp_path)] == ["0_experiment=ablations/no_cl",
                                                                   "1_experiment=wmr_paper"]


@pytest.mark.parametrize("make", ["missing", "empty", "parent of sweeps"])
def test_a_folder_that_is_not_a_sweep_is_a_one_line_error(tmp_path, sweep, capsys, make):
    target = {"missing": tmp_path / "nowhere", "empty": tmp_path / "empty", "parent of sweeps": sweep.parent}[make]
    if make == "empty":
        target.mkdir()
    assert summarize.main([str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"aac-summarize: {target}: ")
    assert ("no such folder" if make == "missing" else "sweep") in err[0]
    assert not (target / "summary.csv").exists()


# ---------------------------------------------------------------- the objective and the hparams


def test_the_objective_reduces_the_metric_over_the_batch_and_penalizes_failures():
    metrics = {"status": "ok", "cost": [3.0, 1.0, 8.0], "final_state_error": [0.1, 0.3, 0.2], "nfe": 7}
    assert Objective().value(metrics) == 3.0
    assert Objective(reduce="mean").value(metrics) == 4.0
    assert Objective(metric="final_state_error", reduce="max").value(metrics) == 0.3
    assert Objective(metric="nfe").value(metrics) == 7
    assert Objective().value({**metrics, "status": "diverged"}) == 1e6
    assert Objective(penalty=50).value({**metrics, "cost": [math.nan]}) == 50  # optuna rejects NaN
    with pytest.raises(ConfigError, match="^metric: expected a numeric key"):
        Objective(metric="theta_hat").value({**metrics, "theta_hat": [[1.0, 2.0]]})
    with pytest.raises(ConfigError, match="^metric"):
        Objective(metric="costs").value(metrics)
    with pytest.raises(ConfigError, match="^reduce: expected one of"):
        Objective(reduce="sum")
    with pytest.raises(ConfigError, match="^penalty: expected a finite number"):
        Objective(penalty=math.nan)


@pytest.mark.parametrize("override, key", [("objective.reduce=sum", "objective.reduce"),
                                           ("objective.metric=costs", "objective.metric")])
def test_a_bad_objective_is_a_config_error_on_its_key(aac_run, override, key):
    line = aac_run(override, "t_final=0.1", "output.figures=false", "output.tensorboard=false").config_error_line()
    assert line.startswith(f"aac-run: config error: {key}: expected"), line


def test_overrides_become_typed_hparams():
    assert cli._overrides(["basis=rbf", "seed=2", "critic.gamma_c=5.5", "+batch.tag=a", "x0=[1,2,3]"]) == {
        "basis": "rbf", "seed": 2, "critic.gamma_c": 5.5, "+batch.tag": "a", "x0": [1, 2, 3]}


def _hparams(tb: Path) -> tuple[dict, list[str], EventAccumulator]:
    events = EventAccumulator(str(tb)).Reload()
    content = events.PluginTagToContent("hparams")
    start = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"])
    experiment = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"])
    values = {key: getattr(value, value.WhichOneof("kind")) for key, value in start.session_start_info.hparams.items()}
    return values, [info.name.tag for info in experiment.experiment.metric_infos], events


def test_hparams_are_written_into_the_run_s_own_event_folder(tmp_path):
    logger = TensorBoardLogger(tmp_path / "tb")
    logger.add_hparams({"basis": "rbf", "critic.gamma_c": 5.0, "x0": [1, 2]},
                       {"status": "ok", "t_final": 2.0, "cost": [3.0, 1.0, 2.0], "fe_time": [None, 0.5],
                        "theta_hat": [[1.5, 1.0]], "left_image": [False]})
    logger.close()
    (events_file,) = (tmp_path / "tb").iterdir()
    assert events_file.is_file()  # one event file, no sub-run folder
    values, metric_tags, events = _hparams(tmp_path / "tb")
    assert values == {"basis": "rbf", "critic.gamma_c": 5.0, "x0": "[1, 2]", "status": "ok"}
    assert set(metric_tags) == {"metrics/t_final", "metrics/cost", "metrics/fe_time"}
    (cost,) = events.Scalars("metrics/cost")
    assert cost.value == 2.0 and cost.step == 2000  # the batch median, at t_final in ms


# ---------------------------------------------------------------- real sweeps


def _sweep(tmp_path: Path, *overrides: str, t_final: float = 2) -> tuple[subprocess.CompletedProcess, Path]:
    """``python -m aac_torch -m ...`` into tmp_path/sweep, with tmp_path importable (for the broken plant)."""
    (tmp_path / "broken_plant.py").write_text(BROKEN_PLANT)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")]))}
    folder = tmp_path / "sweep"
    process = subprocess.run([sys.executable, "-m", "aac_torch", "-m", *overrides, f"hydra.sweep.dir={folder}",
                              f"t_final={t_final}", "output.figures=false"], cwd=tmp_path, env=env,
                             capture_output=True, text=True, timeout=300)
    assert process.returncode == 0, process.stdout + process.stderr
    return process, folder


def _summary(command: list[str], folder: Path) -> list[dict]:
    process = subprocess.run([*command, str(folder)], capture_output=True, text=True, timeout=120)
    assert process.returncode == 0, process.stderr
    assert "| job |" in process.stdout
    assert {path.name for path in folder.iterdir()} >= {"summary.csv", "summary.md", "xbar_norms.png"}
    return list(csv.DictReader((folder / "summary.csv").open()))


@pytest.mark.slow
def test_joblib_sweep_with_a_bad_value_completes_the_other_jobs(tmp_path):
    _, folder = _sweep(tmp_path, "critic.gamma_c=-1,5,20", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    rows = _summary([str(Path(sys.executable).with_name("aac-summarize"))], folder)
    assert [(row["critic.gamma_c"], row["status"]) for row in rows] == [("-1", "error"), ("5", "ok"), ("20", "ok")]
    assert rows[0]["message"].startswith("config error: critic.gamma_c: expected a positive, finite number")
    for row in rows[1:]:
        assert 0 < float(row["final_state_error"]) < 0.1 and 20 < float(row["cost"]) < 30
        values, metric_tags, events = _hparams(folder / row["job"] / "tb")
        # every setting of the composed config, not only the overrides: a default gain is a column too
        assert values.items() >= {"critic.gamma_c": int(row["critic.gamma_c"]), "t_final": 2, "output.figures": 0,
                                  "status": "ok", "actor.gamma_a": 0.01, "basis": "wmr_paper"}.items()
        assert {"metrics/cost", "metrics/final_state_error"} <= set(metric_tags)
        assert events.Scalars("metrics/cost")[-1].value == pytest.approx(float(row["cost"]), rel=1e-6)


@pytest.mark.slow
def test_submitit_sweep_records_a_job_that_raised_and_completes_the_other(tmp_path):
    _, folder = _sweep(tmp_path, "plant._target_=broken_plant.Broken,aac_torch.plants.WheeledMobileRobot",
                       "hydra/launcher=submitit_local")
    rows = _summary([sys.executable, "-m", "aac_torch.summarize"], folder)
    assert [row["status"] for row in rows] == ["error", "ok"]
    assert rows[0]["message"].startswith("error: RuntimeError: boom in the regressor (traceback in ")
    assert "Traceback" in (folder / rows[0]["job"] / "cli.log").read_text()
    assert (folder / ".submitit").is_dir()  # the launcher's own files stay in the sweep
    assert (folder / rows[1]["job"] / "trajectory.npz").exists()


@pytest.mark.slow
def test_optuna_search_minimizes_the_objective_over_trials(tmp_path):
    _, folder = _sweep(tmp_path, "hparams_search=wmr_optuna", "hydra.sweeper.n_trials=3",
                       "hydra.sweeper.sampler.n_startup_trials=2", t_final=0.5)
    rows = _summary([sys.executable, "-m", "aac_torch.summarize"], folder)
    assert [row["job"] for row in rows] == ["0", "1", "2"] and {row["status"] for row in rows} == {"ok"}
    assert "critic.gamma_c" in rows[0] and len({row["critic.gamma_c"] for row in rows}) == 3
    results = OmegaConf.load(folder / "optimization_results.yaml")
    assert results.best_value == pytest.approx(min(float(row["cost"]) for row in rows))
    assert set(results.best_params) == {"critic.gamma_c", "actor.gamma_a", "actor.gamma_a2", "estimator.k_cl",
                                        "estimator.gamma_theta"}


@pytest.mark.slow
def test_optuna_rounds_after_the_first_run_under_the_batched_launcher(tmp_path):
    """Two rounds of two trials: the second round's jobs are made from the first's configs, whose hydra node Hydra
    had made read-only when they ran (a ReadonlyConfigError traceback, exit 1, before)."""
    _, folder = _sweep(tmp_path, "hparams_search=wmr_optuna", "hydra/launcher=batched", "hydra.sweeper.n_trials=4",
                       "hydra.sweeper.n_jobs=2", t_final=0.3)
    rows = _summary([sys.executable, "-m", "aac_torch.summarize"], folder)
    assert [row["job"] for row in rows] == ["0", "1", "2", "3"] and {row["status"] for row in rows} == {"ok"}
    assert len({row["critic.gamma_c"] for row in rows}) == 4  # each trial its own gains, as optuna drew them
    results = OmegaConf.load(folder / "optimization_results.yaml")
    assert results.best_value == pytest.approx(min(float(row["cost"]) for row in rows))


@pytest.mark.slow
def test_two_sweeps_started_in_the_same_second_get_folders_of_their_own(tmp_path):
    """The sweep folder is claimed like a run folder (conf/config.yaml's hydra.sweep.dir): here both sweeps ask for
    the same name at once, as two sweeps started in the same second do; the second one's jobs, run by joblib's
    worker processes, still share its one folder."""
    claimed = "hydra.sweep.dir=${aac_unique_dir:runs/multirun/same}"
    common = [sys.executable, "-m", "aac_torch", "-m", "t_final=0.3", "output.figures=false", "critic.gamma_c=5,10",
              claimed]
    first = subprocess.Popen(common, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    second = subprocess.Popen([*common, "hydra/launcher=joblib"], cwd=tmp_path, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    for process in (first, second):
        _, stderr = process.communicate(timeout=300)
        assert process.returncode == 0, stderr
    folders = {path.parent.parent.name for path in tmp_path.glob("runs/multirun/*/*/metrics.json")}
    assert folders == {"same", "same_1"}
    for folder in folders:
        assert len(list((tmp_path / "runs" / "multirun" / folder).glob("*/metrics.json"))) == 2


@pytest.mark.parametrize("launcher", ["basic", "batched"])
def test_a_subdir_that_two_jobs_resolve_alike_stops_the_sweep_and_keeps_the_first_job(aac_run, launcher):
    """hydra.sweep.subdir=s${oc.select:seed}, a value the sweep does not change, through a resolver that the check
    before the sweep does not follow (aac_torch/sweep_folders.py): the second job would write the first's folder.
    It stops the sweep with one line on hydra.sweep.subdir, exit 2, before it runs; the first job's outputs stay,
    and its record (.hydra/), which Hydra overwrote with the second job's before the job started, is back."""
    run = aac_run("-m", f"hydra/launcher={launcher}", "critic.gamma_c=5,10", "t_final=0.3", "output.figures=false",
                  "output.tensorboard=false", "hydra.sweep.dir=sweep", "hydra.sweep.subdir=s${oc.select:seed}")
    assert run.returncode == 2, run.stderr[-2000:]
    lines = run.stderr.strip().splitlines()
    assert lines[-1] == ("aac-run: config error: hydra.sweep.subdir: expected a folder name that differs per job, "
                         "such as ${hydra.job.num}, got 's0' for jobs 0 and 1: the sweep stops at job 1, job 0's "
                         "outputs kept"), run.stderr[-2000:]
    assert "Traceback" not in run.stderr
    job = run.cwd / "sweep" / "s0"
    assert [path.name for path in (run.cwd / "sweep").iterdir() if path.is_dir()] == ["s0"]
    assert json.loads((job / "metrics.json").read_text())["status"] == "ok"
    assert "critic.gamma_c=5" in (job / ".hydra" / "overrides.yaml").read_text()
    assert OmegaConf.load(job / ".hydra" / "config.yaml").critic.gamma_c == 5


def _files(folder: Path) -> set[str]:
    """A sweep's files, relative, with the names that hold a time or a host (TensorBoard's events) cut to their
    kind."""
    return {str(path.relative_to(folder)).split("events.out")[0] for path in folder.rglob("*") if path.is_file()}


def test_batched_launcher_writes_the_basic_launcher_s_job_folders(tmp_path):
    """A gain sweep with one job that fails to build and one that diverges: the batched launcher integrates the
    others as one batch and writes the same folders, with the same metrics, as Hydra's basic launcher."""
    # with k_cl = 0 and Wc(0) = 0, Wa(0) = -10 runs away within 1.5 s, Wa(0) = 0 does not
    common = ["critic.gamma_c=-1,5", "actor.gamma_a2=5,20", "actor.initial_weights=0,-10", "estimator.k_cl=0",
              "critic.initial_weights=0", "output.tensorboard=true"]
    for name in ("basic", "batched"):
        (tmp_path / name).mkdir()
    _, basic_folder = _sweep(tmp_path / "basic", *common, t_final=1.5)
    batched, batched_folder = _sweep(tmp_path / "batched", *common, "hydra/launcher=batched", t_final=1.5)
    assert "one batched integration of" in batched.stderr + batched.stdout
    assert _files(basic_folder) == _files(batched_folder)
    jobs = sorted(path.name for path in basic_folder.iterdir() if path.is_dir())
    assert len(jobs) == 8
    statuses = set()
    for job in jobs:
        first = json.loads((basic_folder / job / "metrics.json").read_text())
        second = json.loads((batched_folder / job / "metrics.json").read_text())
        statuses.add(first["status"])
        assert first["status"] == second["status"], job
        for name in ("config.yaml", "overrides.yaml"):
            assert (basic_folder / job / ".hydra" / name).read_text() == \
                (batched_folder / job / ".hydra" / name).read_text(), (job, name)
        assert _hydra_node(basic_folder / job) == _hydra_node(batched_folder / job), job
        assert first.keys() == second.keys(), job
        for key in first.keys() - {"wall_time_s", "nfe", "timings"}:  # the batch's own counts and times
            if _numeric(first[key]):
                np.testing.assert_allclose(np.asarray(second[key], dtype=float), np.asarray(first[key], dtype=float),
                                           rtol=0, atol=1e-6, err_msg=f"{job}: {key}")
            else:
                assert first[key] == second[key], (job, key)
    assert statuses == {"ok", "diverged", "error"}


def _hydra_node(job: Path) -> dict:
    """The job's recorded Hydra config but for what names its launcher or its folders (the two sweeps run in
    folders of their own)."""
    node = OmegaConf.to_container(OmegaConf.load(job / ".hydra" / "hydra.yaml"))["hydra"]
    runtime = node["runtime"]
    for part, key in [(node, "launcher"), (node["sweep"], "dir"), (runtime, "output_dir"), (runtime, "cwd"),
                      (node["overrides"], "hydra"), (runtime["choices"], "hydra/launcher")]:
        del part[key]
    return node


def _numeric(value) -> bool:
    """A number or a (nested) list of numbers, possibly null."""
    if isinstance(value, list):
        return bool(value) and all(_numeric(item) or item is None for item in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@pytest.mark.slow
def test_batched_groups_go_out_as_submitit_jobs(tmp_path):
    """hydra.launcher.executor=local: each group is one submitit job (a process here, a SLURM job with slurm)."""
    process, folder = _sweep(tmp_path, "hydra/launcher=batched", "hydra.launcher.executor=local",
                             "+hydra.launcher.submitit.timeout_min=10", "critic.gamma_c=5,10", "basis=polynomial,rbf",
                             t_final=0.5)
    assert "submitted 2 submitit jobs, one per group" in process.stderr + process.stdout
    assert len([path for path in (folder / ".submitit").iterdir() if path.name != "%j"]) == 2
    rows = _summary([sys.executable, "-m", "aac_torch.summarize"], folder)
    assert [row["status"] for row in rows] == ["ok"] * 4


def test_a_plain_gain_sweep_s_jobs_are_made_from_the_sweep_s_config_and_a_bad_value_is_hydra_s_error(aac_cli,
                                                                                                     monkeypatch):
    """hydra/launcher=batched composes none of a plain value sweep's jobs (each is the sweep's config with its
    values set); a value that does not fit its key, or a key that is not there, is reported as the basic launcher
    reports it (Hydra composes that job)."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl

    loads = []
    original = ConfigLoaderImpl.load_configuration
    monkeypatch.setattr(ConfigLoaderImpl, "load_configuration",
                        lambda self, *args, **kwargs: loads.append(1) or original(self, *args, **kwargs))
    quick = ("t_final=0.02", "output.figures=false", "output.tensorboard=false", "hydra/launcher=batched")
    swept = aac_cli("-m", *quick, "critic.gamma_c=5,10", "actor.gamma_a2=5,20")
    assert swept.returncode == 0, swept.stderr
    assert len(loads) == 1  # the sweep's own config
    assert len(list((swept.cwd / "runs" / "multirun").glob("*/*/metrics.json"))) == 4
    for bad in ("critic.gamma_c=5,abc", "critic.gamma_cc=5,10"):
        lines = [aac_cli("-m", *quick[:3], *launcher, bad).config_error_line()
                 for launcher in ([], ["hydra/launcher=batched"])]
        assert lines[0] == lines[1] and bad.split("=")[0] in lines[0], lines


@pytest.mark.parametrize("launcher", ["basic", "joblib", "batched"])
def test_a_subdir_that_ignores_a_swept_key_stops_the_sweep_before_any_job_whichever_launcher(aac_run, launcher):
    """hydra.sweep.subdir=s${seed} in a sweep over critic.gamma_c: every job would write one folder, joblib's
    workers at the same time. The sweep stops before its first job, one line and exit 2, and writes nothing."""
    run = aac_run("-m", f"hydra/launcher={launcher}", "critic.gamma_c=5,10", "t_final=0.3", "output.figures=false",
                  "hydra.sweep.dir=sweep", "hydra.sweep.subdir=s${seed}")
    assert run.returncode == 2, run.stderr[-2000:]
    assert run.stderr.strip().splitlines() == [
        "aac-run: config error: hydra.sweep.subdir: expected a folder name that differs per job, such as "
        "${hydra.job.num}, got 's${seed}', which depends on none of the swept keys (critic.gamma_c): every job would "
        "write one folder"]
    assert not (run.cwd / "sweep").exists()


# ---------------------------------------------------------------- a job killed from outside (OOM killer, time limit)


def _processes_under(ancestor: int, marker: str) -> dict[int, int]:
    """pid -> parent pid of the descendants of ``ancestor`` whose command line holds ``marker`` (from /proc)."""
    parents, commands = {}, {}
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            stat, command = (entry / "stat").read_text(), (entry / "cmdline").read_bytes()
        except OSError:  # one that just ended
            continue
        parents[int(entry.name)] = int(stat[stat.rindex(")") + 2:].split()[1])
        commands[int(entry.name)] = command

    def under(pid: int) -> bool:
        while pid > 1 and pid != ancestor:
            pid = parents.get(pid, 0)
        return pid == ancestor

    return {pid: parents[pid] for pid, command in commands.items() if marker.encode() in command and under(pid)}


def _one_line(process, stderr, code: int) -> str:
    """The one line on stderr (but the jobs' progress bars) of ``process``, once it has ended with ``code``."""
    from test_failures import _stderr_lines  # noqa: PLC0415 - the tests of interrupted sweeps, with their helpers

    process.wait(timeout=120)
    stderr.thread.join(timeout=10)
    lines = _stderr_lines(stderr.text)
    assert process.returncode == code and len(lines) == 1, stderr.text[-3000:]
    assert "Traceback" not in stderr.text
    return lines[0]


@pytest.mark.slow
def test_a_joblib_worker_killed_from_outside_stops_the_sweep_with_one_line_naming_its_jobs(tmp_path):
    """SIGKILL to a worker, as the kernel's OOM killer sends it: loky then kills the other workers, and the sweep
    stops with exit 1, one line that says so and names the jobs left without a metrics.json, and the traceback in
    the sweep's cli.log (before: joblib's traceback, 53 lines)."""
    from test_failures import _workers_integrating  # noqa: PLC0415

    with _workers_integrating(tmp_path, "joblib", "hydra.launcher.n_jobs=2", "seed=0,1",
                              "t_final=100000,100001") as (process, stderr):
        os.kill(min(_processes_under(process.pid, "popen_loky_posix")), signal.SIGKILL)
        line = _one_line(process, stderr, 1)
    sweep = tmp_path / "sweep"
    jobs = sorted(sweep.glob("[0-9]*"))
    assert [job.name.split("_")[0] for job in jobs] == ["0", "1"]  # jobs 2 and 3 never ran
    assert line == ("aac-run: a job's process died before it ended (TerminatedWorkerError; killed from outside: out "
                    f"of memory, a time limit?); the sweep stops. No metrics.json in {jobs[0].name!r}, "
                    f"{jobs[1].name!r}: aac-summarize lists them as missing; run them again, or aac-run "
                    f"resume=<its folder> where it kept a checkpoint.pt (traceback in {sweep / 'cli.log'})")
    assert "TerminatedWorkerError" in (sweep / "cli.log").read_text()


@pytest.mark.slow
def test_a_submitit_job_killed_from_outside_lets_the_other_finish_and_is_named_in_one_line(tmp_path):
    """submitit_local: the other job, a process of its own, runs to its end, and then the sweep stops with exit 1
    and one line naming the killed job (before: submitit's UncompletedJobError and its traceback, 46 lines)."""
    from test_failures import _workers_integrating  # noqa: PLC0415

    sweep = tmp_path / "sweep"
    with _workers_integrating(tmp_path, "submitit_local", "t_final=100000,600") as (process, stderr):
        log = next(path for path in sweep.glob(".submitit/*/*_log.err") if "/100000.00 s" in path.read_text())
        job_id = int(log.parent.name)  # the id of job 0 is its controller's pid, the parent of the job's process
        os.kill(next(pid for pid, parent in _processes_under(process.pid, "submitit.core._submit").items()
                     if parent == job_id), signal.SIGKILL)
        line = _one_line(process, stderr, 1)
    assert line.startswith("aac-run: a job's process died before it ended (UncompletedJobError; killed from outside")
    killed, other = sorted(sweep.glob("[0-9]*"))
    assert f"No metrics.json in {killed.name!r}: aac-summarize lists it as missing" in line
    assert json.loads((other / "metrics.json").read_text())["status"] == "ok"
    assert "UncompletedJobError" in (sweep / "cli.log").read_text()
