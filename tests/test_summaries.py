"""Summaries across folders (aac-summarize A B --group-by ... --metrics ...) and TensorBoard runs launched apart that
the HParams tab compares on every setting of their configs."""

import csv
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import aac_torch as aac
from aac_torch import summarize
from aac_torch.outputs.tensorboard import TensorBoardLogger, config_hparams, tag_names
from test_sweeps import _hparams, _job, _ok


def _seeds(folder: Path, basis: str, costs: list[float], errors: list[float]) -> Path:
    """A synthetic sweep over seeds of one basis (one run per job), its config recorded as Hydra does; theta_hat is a
    list per run, as metrics.json has it."""
    folder.mkdir(parents=True)
    (folder / "multirun.yaml").write_text("hydra: {}\n")
    for seed, (cost, error) in enumerate(zip(costs, errors)):
        job = _job(folder, f"{seed}_seed={seed}", ["experiment=wmr_paper", f"seed={seed}"],
                   _ok([cost], final_state_error=[error], run_status=["ok"], theta_hat=[[1.25, 0.5]]))
        OmegaConf.save(OmegaConf.create({"seed": seed, "critic": {"gamma_c": 10.0}}), job / ".hydra" / "config.yaml")
        OmegaConf.save(OmegaConf.create({"hydra": {"runtime": {"choices": {"basis": basis}}}}),
                       job / ".hydra" / "hydra.yaml")
    return folder


def test_two_sweeps_grouped_by_basis_give_mean_std_and_t_interval_over_seeds(tmp_path, capsys):
    a = _seeds(tmp_path / "A", "polynomial", [20.0, 22.0, 24.0], [0.1, 0.2, 0.3])
    b = _seeds(tmp_path / "B", "rbf", [30.0, 34.0], [0.5, 0.7])
    assert summarize.main([str(a), str(b), "--group-by", "basis", "--metrics", "final_state_error,cost"]) == 0
    out = capsys.readouterr().out
    assert "| basis | jobs | not ok | runs | final_state_error mean | std | median | 95 % CI | cost mean |" in out
    assert "| polynomial | 3 | 0 | 3 | 0.2 | 0.1 | 0.2 |" in out and "[17.03, 26.97]" in out  # 22 +- 4.303 * 2 / sqrt 3
    rows = list(csv.DictReader((a / "aggregate.csv").open()))
    assert [row["basis"] for row in rows] == ["polynomial", "rbf"]
    rbf = rows[1]
    assert rbf["jobs"] == "2" and rbf["cost_n"] == "2" and float(rbf["cost_mean"]) == 32.0
    assert float(rbf["cost_std"]) == pytest.approx(2 * 2 ** 0.5) and float(rbf["cost_median"]) == 32.0
    half = 12.706205 * 2 * 2 ** 0.5 / 2 ** 0.5  # t(0.975, 1) * std / sqrt(n)
    assert (float(rbf["cost_ci_low"]), float(rbf["cost_ci_high"])) == pytest.approx((32 - half, 32 + half))
    assert (a / "final_state_error_by_basis.png").stat().st_size > 10_000
    assert (a / "summary.csv").exists() and (a / "aggregate.md").read_text() in out
    jobs = list(csv.DictReader((a / "summary.csv").open()))
    assert [job["job"] for job in jobs] == ["A/0_seed=0", "A/1_seed=1", "A/2_seed=2", "B/0_seed=0", "B/1_seed=1"]


def test_csv_and_plot_go_where_asked_and_a_config_key_groups(tmp_path):
    a = _seeds(tmp_path / "A", "polynomial", [20.0, 22.0], [0.1, 0.2])
    out = tmp_path / "out" / "table.csv"
    result = summarize.summarize([a], ["critic.gamma_c"], ["cost"], out, ("cost", "seed"))
    assert result["paths"]["aggregate"] == out and result["paths"]["plot"] == out.with_name("cost_by_seed.png")
    (row,) = list(csv.DictReader(out.open()))
    assert row["critic.gamma_c"] == "10" and row["cost_n"] == "2"  # 10.0 in the config, 10 as an override: one value
    assert out.with_suffix(".md").exists() and result["paths"]["plot"].stat().st_size > 10_000


def test_a_run_folder_and_a_folder_of_runs_are_summarized(tmp_path):
    runs = tmp_path / "runs" / "2026-01-01"
    for name, cost in [("12-00-00", 1.0), ("12-00-01", 3.0)]:
        _job(runs, name, ["critic.gamma_c=5"], _ok([cost]))
    assert [job.name for job in summarize.find_jobs(runs)] == ["12-00-00", "12-00-01"]
    assert [job.name for job in summarize.find_jobs(tmp_path / "runs")] == ["2026-01-01/12-00-00",
                                                                           "2026-01-01/12-00-01"]
    (job,) = summarize.find_jobs(runs / "12-00-01")
    assert job.name == "12-00-01" and job.run_values("cost") == [3.0]


def test_a_run_folder_of_the_python_api_is_a_run_with_no_overrides(tmp_path, capsys):
    """aac.run writes .hydra/config.yaml but no overrides.yaml: its folder, alone or in a folder of runs, is a run."""
    written = aac.run(aac.build(aac.compose("t_final=0.3", "output.figures=false", "output.tensorboard=false")),
                      output_dir=tmp_path / "runs" / "api_run")
    _job(tmp_path / "runs", "cli_run", ["critic.gamma_c=5"], _ok([1.0]))
    (job,) = summarize.find_jobs(tmp_path / "runs" / "api_run")
    assert (job.name, job.overrides, job.status) == ("api_run", [], "ok")
    assert job.run_values("cost") == pytest.approx(written.metrics["cost"])
    assert [job.name for job in summarize.find_jobs(tmp_path / "runs")] == ["api_run", "cli_run"]
    assert summarize.main([str(tmp_path / "runs" / "api_run")]) == 0
    assert "| api_run | ok | 1 |" in capsys.readouterr().out


def test_list_and_dict_settings_group_by_their_value_from_an_override_or_the_config(tmp_path):
    """[1,0.5] on the command line and [1.0, 0.5] in the config are one value; a dict's keys in any order too."""
    settings = [(["estimator.theta_hat0=[1,0.5]"], [1.0, 0.5], {"a": 1.0, "b": [2, 3]}, 2.0),
                ([], [1.0, 0.5], {"b": [2.0, 3.0], "a": 1}, 4.0),  # theta_hat0 from the config alone
                (["estimator.theta_hat0=[2, 1]"], [2.0, 1.0], {"a": 2.0, "b": [2, 3]}, 6.0)]
    for i, (overrides, theta_hat0, probe, cost) in enumerate(settings):
        job = _job(tmp_path, f"{i}_job", overrides, _ok([cost]))
        OmegaConf.save(OmegaConf.create({"x0": [float(i > 1), 0.5], "probe": probe,
                                         "estimator": {"theta_hat0": theta_hat0}}), job / ".hydra" / "config.yaml")
    expected = summarize.describe([2.0, 4.0])["mean"], summarize.describe([6.0])["mean"]  # jobs 0 and 1, job 2
    for key in ["estimator.theta_hat0", "x0", "probe"]:
        rows = summarize.summarize([tmp_path], [key], ["cost"])["aggregate_rows"]
        assert [(row["jobs"], row["cost_mean"]) for row in rows] == [(2, expected[0]), (1, expected[1])], key
        assert rows[0][key] != rows[1][key] and None not in (rows[0][key], rows[1][key]), key
    jobs = summarize.find_jobs(tmp_path)
    assert jobs[0].value("estimator.theta_hat0") == jobs[1].value("estimator.theta_hat0") == "[1, 0.5]"
    assert jobs[0].value("probe") == jobs[1].value("probe") == "{a: 1, b: [2, 3]}"


def test_a_boolean_setting_groups_as_one_value_from_an_override_or_the_config(tmp_path):
    """false on the command line and False in a config (as text) were two groups."""
    for i, (overrides, recorded) in enumerate([(["solver.per_run=false"], False), ([], False),
                                               (["solver.per_run=False"], False), (["solver.per_run=true"], True)]):
        job = _job(tmp_path, f"{i}_job", overrides, _ok([float(i)]))
        OmegaConf.save(OmegaConf.create({"solver": {"per_run": recorded}}), job / ".hydra" / "config.yaml")
    rows = summarize.summarize([tmp_path], ["solver.per_run"], ["cost"])["aggregate_rows"]
    assert [(row["solver.per_run"], row["jobs"]) for row in rows] == [("false", 3), ("true", 1)]


def test_jobs_are_looked_for_at_most_job_depth_levels_down(tmp_path):
    """A folder that is no sweep (/usr, say) is not walked whole: the jobs within JOB_DEPTH levels are found."""
    deep = tmp_path.joinpath(*(f"level{i}" for i in range(1, summarize.JOB_DEPTH)))  # its children: the last level
    _job(deep, "near", ["critic.gamma_c=5"], _ok([1.0]))
    _job(deep / "level6", "far", ["critic.gamma_c=10"], _ok([2.0]))
    assert [job.folder for job in summarize.find_jobs(tmp_path)] == [deep / "near"]
    assert [job.folder for job in summarize.find_jobs(deep / "level6")] == [deep / "level6" / "far"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(summarize.NotASweep, match=r"or run folders under it, within 6 levels\)$"):
        summarize.find_jobs(tmp_path / "empty")


@pytest.mark.parametrize("damage", [b"", b"PK\x03\x04 cut short", b"not a zip at all"])
def test_a_trajectory_that_does_not_read_leaves_its_job_out_of_the_figure_and_nothing_else(tmp_path, capsys, damage):
    """An empty or truncated trajectory.npz was an EOFError or BadZipFile traceback; junk was skipped already."""
    a = _seeds(tmp_path / "A", "polynomial", [20.0, 22.0], [0.1, 0.2])
    (a / "0_seed=0" / "trajectory.npz").write_bytes(damage)
    assert summarize.main([str(a), "--group-by", "basis"]) == 0
    assert "| polynomial | 2 | 0 | 2 |" in capsys.readouterr().out


@pytest.mark.parametrize("damage, says", [(b"", "not a readable npz file (not a zip archive: 0 bytes)"),
                                          ("no xbar", "no array 'xbar'")])
def test_a_job_left_out_of_the_figure_for_its_trajectory_is_noted(tmp_path, capsys, damage, says):
    """The figure's comment said the table says what happened to such a job: it did not (its status is ok)."""
    a = tmp_path / "A"
    for seed in (0, 1):
        _job(a, f"{seed}_seed={seed}", [f"seed={seed}"], _ok([1.0 + seed]), xbar0=1.0)
    _job(a, "2_seed=2", ["seed=2"], _ok([3.0]))  # no trajectory.npz at all: no note, as before
    trajectory = a / "0_seed=0" / "trajectory.npz"
    if damage == "no xbar":
        np.savez(trajectory, t=np.linspace(0, 2, 5))
    else:
        trajectory.write_bytes(damage)
    result = summarize.summarize(a)
    assert result["notes"] == [f"note: 0_seed=0 is left out of xbar_norms.png: {trajectory}: {says}"]
    assert summarize.main([str(a)]) == 0
    out = capsys.readouterr().out
    assert f"\n{result['notes'][0]}\nwrote " in out and out.count("note: ") == 1


def test_a_metrics_file_that_is_json_but_not_an_object_is_an_unreadable_row(tmp_path):
    folder = _job(tmp_path, "0_critic.gamma_c=5", ["critic.gamma_c=5"])
    (folder / "metrics.json").write_text("[1, 2]")  # an AttributeError, before: 'list' object has no attribute 'get'
    (job,) = summarize.find_jobs(tmp_path)
    assert job.status == "unreadable" and job.message == "metrics.json: an object of metrics expected, got a list"


@pytest.mark.parametrize("argv, says", [
    (["{A}", "{A}/../nowhere"], "nowhere: no such folder"),
    (["{A}", "--metrics", "cost,nope"], "--metrics: unknown metric 'nope'"),
    (["{A}", "--group-by", "basis,critic.nope"], "--group-by: unknown key 'critic.nope'"),
    (["{A}", "--plot", "cost"], "--plot: expected METRIC:KEY"),
    (["{A}", "--plot", "cost:nope"], "--plot: unknown key 'nope'"),
    (["{A}", "--plot", "nope:seed"], "--plot: unknown metric 'nope'"),
    (["{A}", "--metrics", "theta_hat"], "--metrics: metric 'theta_hat' is not a number per run"),
    (["{A}", "--plot", "theta_hat:seed"], "--plot: metric 'theta_hat' is not a number per run"),
    (["{A}", "--bogus"], "unrecognized arguments: --bogus"),
])
def test_bad_arguments_are_one_line_and_exit_2(tmp_path, capsys, argv, says):
    a = _seeds(tmp_path / "A", "polynomial", [20.0], [0.1])
    try:
        code = summarize.main([item.format(A=a) for item in argv])
    except SystemExit as exit_:  # argparse's errors, on one line all the same
        code = exit_.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("aac-summarize: ") and says in err[0], err


def test_the_t_quantile_and_the_statistics():
    scipy_stats = pytest.importorskip("scipy.stats")
    for df in [1, 2, 5, 30, 31, 50, 200, 10_000]:
        assert summarize.t_quantile(df) == pytest.approx(scipy_stats.t.ppf(0.975, df), abs=2e-6)
    stats = summarize.describe([1.0, 2.0, 3.0, 10.0])
    assert stats["mean"] == 4.0 and stats["median"] == 2.5 and stats["n"] == 4
    assert stats["std"] == pytest.approx(np.std([1, 2, 3, 10], ddof=1))
    assert np.isnan(summarize.describe([1.0])["ci_low"]) and summarize.describe([])["n"] == 0


# ---------------------------------------------------------------- TensorBoard


def test_runs_launched_apart_show_their_gains_side_by_side_in_hparams(tmp_path):
    folders = []
    for gain in ["5", "20"]:
        folder = tmp_path / f"run_gamma_c_{gain}"
        process = subprocess.run([sys.executable, "-m", "aac_torch", f"critic.gamma_c={gain}", "t_final=0.2",
                                  "output.figures=false", f"hydra.run.dir={folder}"], cwd=tmp_path,
                                 capture_output=True, text=True, timeout=300)
        assert process.returncode == 0, process.stderr
        folders.append(folder)
    tables = [_hparams(folder / "tb") for folder in folders]
    (five, five_columns, _), (twenty, twenty_columns, _) = tables
    assert (five["critic.gamma_c"], twenty["critic.gamma_c"]) == (5.0, 20.0)
    for values in (five, twenty):  # the settings not on the command line are columns too
        assert values["actor.gamma_a"] == 0.01 and values["estimator.k_cl"] == 50.0 and values["x0.2"] > 0
        assert values["plant._target_"] == "aac_torch.plants.WheeledMobileRobot" and values["basis"] == "wmr_paper"
        assert values["experiment"] == "wmr_paper" and values["status"] == "ok" and values["t_final"] == 0.2
    assert set(five) == set(twenty)  # the same columns, whichever run TensorBoard reads the experiment from
    assert {"metrics/cost", "metrics/final_state_error"} <= set(five_columns) == set(twenty_columns)


def test_config_settings_flatten_to_hparams():
    flat = config_hparams({"critic": {"gamma_c": 10.0, "gamma": None}, "x0": [1.0, 2.0], "flag": True,
                           "theta_range": [[1.0, 2.0], [0.5, 1.5]], "terms": ["x1^2", "x2^2"],
                           "plant": {"_target_": "aac_torch.plants.WheeledMobileRobot"}, "big": list(range(40))})
    assert flat["critic.gamma_c"] == 10.0 and "critic.gamma" not in flat and flat["x0.1"] == 2.0
    assert flat["theta_range.1.0"] == 0.5 and flat["terms"] == '["x1^2", "x2^2"]' and flat["flag"] is True
    assert flat["plant._target_"] == "aac_torch.plants.WheeledMobileRobot" and flat["big"].startswith("[0, 1, 2")


def test_tags_are_named_after_the_plant_with_a_theta_error_and_the_figures_as_images(tmp_path):
    assert tag_names(["X", "Y", r"\psi"], 3) == ["X", "Y", "psi"]
    assert tag_names([r"\bar{x}_1", "x_1"], 2) == ["barx_1", "x_1"]
    assert tag_names(["a", "a"], 2) == ["a_0", "a_1"] and tag_names(["a"], 2) == ["0", "1"]
    plant = SimpleNamespace(state_names=("X", "Y", r"\psi"), input_names=("v", r"\omega"), param_names=("a", "b"))
    logger = TensorBoardLogger(tmp_path / "tb", plant=plant)
    samples = {"t": torch.tensor([0.0, 0.01]), "x": torch.ones(1, 2, 3), "xbar": torch.ones(1, 2, 3),
               "u": torch.zeros(1, 2, 2), "u_hat": torch.zeros(1, 2, 2), "probe": torch.zeros(1, 2, 2),
               "Wc": torch.zeros(1, 2, 6), "Wa": torch.zeros(1, 2, 6), "theta_hat": torch.tensor([[[1.25, 0.5]] * 2]),
               "theta_true": torch.tensor([[[1.5, 1.0]] * 2]), "value": torch.zeros(1, 2),
               "lambda_min": torch.zeros(1, 2), "bellman_error": torch.zeros(1, 2), "J": torch.zeros(1, 2)}
    logger(samples)
    logger.close()
    figures = tmp_path / "figures"
    figures.mkdir()
    import matplotlib.pyplot as plt  # noqa: PLC0415

    figure, axes = plt.subplots(figsize=(2, 1))
    axes.plot([0, 1])
    figure.savefig(figures / "control.png")
    plt.close(figure)
    (figures / "notes.txt").write_text("not a figure")
    assert logger.add_figures(figures) == 1  # after close: into a new event file
    assert logger.add_figures(tmp_path / "nowhere") == 0
    events = EventAccumulator(str(tmp_path / "tb"), size_guidance={"scalars": 0, "images": 0}).Reload()
    tags = set(events.Tags()["scalars"])
    assert {"state/x/psi", "control/u/omega", "control/probe/v", "estimator/theta_hat/a"} <= tags
    assert [event.value for event in events.Scalars("estimator/theta_error/b")] == [-0.5, -0.5]
    assert [event.value for event in events.Scalars("estimator/theta_error/a")] == [-0.25, -0.25]
    (image,) = events.Images("figures/control")
    assert (image.width, image.height, image.step) == (200, 100, 10)  # at the last step logged


_TOOL = ("import atexit, sys\n"
         "atexit.register(lambda: print('the interpreter tore down', file=sys.stderr))\n"
         "sys.argv = ['aac-summarize', *sys.argv[1:]]\n"
         "from aac_torch import launch\n"
         "launch.summarize()\n")


def test_aac_summarize_ends_without_the_interpreter_s_teardown_and_the_same_status(tmp_path):
    """A Ctrl-C in the teardown (after the tables were written: sys.exit, then CPython's own SIGINT handler put back)
    killed the process by SIGINT (status -2), with no line. Now it ends as aac-run does (os._exit), its output flushed:
    the atexit hook here is not called, and the status and output are those main() gave."""
    a = _seeds(tmp_path / "A", "polynomial", [20.0, 22.0], [0.1, 0.2])
    environment = {key: value for key, value in os.environ.items() if key != "AAC_FULL_EXIT"}
    done = subprocess.run([sys.executable, "-c", _TOOL, str(a), "--group-by", "basis"], capture_output=True,
                          text=True, timeout=300, env=environment)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert "| polynomial | 2 | 0 | 2 |" in done.stdout and done.stdout.rstrip().splitlines()[-1].startswith("wrote ")
    refused = subprocess.run([sys.executable, "-c", _TOOL, str(tmp_path / "nowhere")], capture_output=True,
                             text=True, timeout=300, env=environment)
    assert refused.returncode == 2 and refused.stderr == f"aac-summarize: {tmp_path / 'nowhere'}: no such folder\n"
    bad = subprocess.run([sys.executable, "-c", _TOOL, str(a), "--bogus"], capture_output=True, text=True,
                         timeout=300, env=environment)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "unrecognized arguments: --bogus" in bad.stderr
