"""Divergence, interruption and repeatability through the real CLI: partial outputs are kept and complete."""

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from processes import ChildStderr, default_sigint, interrupted_on
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

RUNAWAY = ["estimator.k_cl=0", "critic.initial_weights=-5", "actor.initial_weights=-10"]  # V_hat negative definite
BLOW_UP = RUNAWAY + ["limits.state=100", "limits.error_ratio=1e6"]


# also with the compiled solver, whose stop at the divergence compiles the shorter last samples (a cold compile takes
# a minute: slow)
@pytest.mark.parametrize("solver", [[], pytest.param(["solver.compile=true"], marks=pytest.mark.slow)],
                         ids=["eager", "compiled"])
def test_a_diverging_run_keeps_its_partial_outputs(aac_run, solver):
    run = aac_run(*BLOW_UP, *solver)
    assert run.returncode == 3, run.stderr
    metrics = run.metrics()
    assert metrics["status"] == "diverged" and metrics["run_status"] == ["diverged"]
    (event,) = metrics["divergence"]
    assert event["run"] == 0 and 0 < event["time"] < 20 and event["quantities"] == ["|x| > 100"]
    folder = run.run_dir()
    trajectory = np.load(folder / "trajectory.npz")
    assert trajectory["t"][-1] < event["time"] <= trajectory["t"][-1] + 0.01 + 1e-9
    assert np.linalg.norm(trajectory["x"][0, -1]) <= 100 < np.linalg.norm(trajectory["x"][0, -1]) * 1.5
    assert (folder / "figures" / "regulation_errors.png").exists()
    steps = EventAccumulator(str(folder / "tb")).Reload().Scalars("state/xbar_norm")
    assert steps[-1].step == round(trajectory["t"][-1] * 1000)


def test_a_runaway_is_stopped_by_the_error_ratio_before_the_absolute_bounds(aac_run):
    run = aac_run(*RUNAWAY, "output.figures=false", "output.tensorboard=false")
    assert run.returncode == 3, run.stderr
    (event,) = run.metrics()["divergence"]
    assert event["quantities"] == ["|xbar| > 5 |xbar(0)|"]
    xbar = np.load(run.run_dir() / "trajectory.npz")["xbar"][0]
    norms = np.linalg.norm(xbar, axis=-1)
    assert norms[-1] <= 5 * norms[0] < norms[-1] * 1.5  # the last kept sample is the last one within the bound


def test_one_diverging_member_does_not_spoil_the_batch(aac_run):
    # x0 has norm 2.94; with spread 0.5 some runs start beyond 3.1 and are frozen at once
    batch = aac_run("limits.state=3.1", "batch.size=4", "batch.spread=0.5", "seed=1", "output.figures=false")
    assert batch.returncode == 3, batch.stderr
    metrics = batch.metrics()
    statuses = metrics["run_status"]
    assert "diverged" in statuses and statuses[0] == "ok"
    assert {e["run"] for e in metrics["divergence"]} == {i for i, s in enumerate(statuses) if s == "diverged"}
    for run, status in enumerate(statuses):
        if status == "ok":
            assert metrics["final_state_error"][run] <= 0.2
            assert abs(metrics["theta_hat"][run][0] - 1.5) <= 0.015


def test_the_batch_survivor_matches_its_run_alone(aac_run):
    batch = aac_run("limits.state=3.1", "batch.size=4", "batch.spread=0.5", "seed=1", "output.figures=false",
                    "output.tensorboard=false")
    alone = aac_run("output.figures=false", "output.tensorboard=false")
    assert alone.returncode == 0
    batch_dir, alone_dir = sorted(p.parent for p in (batch.cwd / "runs").glob("*/*/.hydra"))[-2:]
    x_batch = np.load(batch_dir / "trajectory.npz")["x"][0]
    x_alone = np.load(alone_dir / "trajectory.npz")["x"][0]
    # the adaptive step is shared across the batch, so run 0 agrees with its run alone to the tolerance
    assert np.abs(x_batch - x_alone).max() < 1e-5


def _aac_run(tmp_path, *arguments):
    return subprocess.Popen([sys.executable, "-m", "aac_torch", *arguments], cwd=tmp_path, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)


@pytest.mark.slow
@pytest.mark.parametrize("interrupt", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("whom", ["process", "group"])
def test_an_interrupt_during_the_integration_keeps_the_partial_outputs(tmp_path, interrupt, whom):
    """To the process, or to its whole process group as a terminal's Ctrl-C and a scheduler's SIGTERM are sent,
    the figures' process included: it leaves them to its parent and draws the partial run's figures (before, a
    group SIGTERM ended it, and the run as an error without figures)."""
    process = subprocess.Popen([sys.executable, "-m", "aac_torch", "t_final=1000", "output.figures=true",
                                "output.progress=true"], cwd=tmp_path, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint, start_new_session=True)
    stderr = ChildStderr(process)
    deadline = time.monotonic() + 120
    while stderr.simulated() < 0.5 and time.monotonic() < deadline:  # the bar has moved: integrating
        time.sleep(0.05)
    assert stderr.simulated() >= 0.5, stderr.text
    if whom == "group":
        os.killpg(process.pid, interrupt)
    else:
        process.send_signal(interrupt)
    process.wait(timeout=120)
    stderr.thread.join(timeout=10)
    assert process.returncode == 130, stderr.text
    assert "Traceback" not in stderr.text
    folder = next(tmp_path.glob("runs/*/*"))
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["status"] == "interrupted" and 0 < metrics["t_final"] < 1000
    assert metrics["message"].startswith("interrupted after t = "), metrics["message"]
    trajectory = np.load(folder / "trajectory.npz")
    assert trajectory["t"][-1] == pytest.approx(metrics["t_final"])
    assert len(list((folder / "figures").glob("*.png"))) == 8
    assert not [path for path in folder.rglob("*") if ".tmp" in path.name]


@pytest.mark.slow
@pytest.mark.parametrize("interrupt", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("delay", [0.3, 1.2, 2.5])
def test_an_interrupt_before_the_integration_ends_cleanly(tmp_path, interrupt, delay):
    """At any moment of the start (imports, composition, build, set-up): exit 130, one line, no traceback, and a run
    folder, where there is one already, whose metrics.json says interrupted."""
    process = _aac_run(tmp_path, "t_final=1000", "output.progress=true")
    stderr = ChildStderr(process)
    time.sleep(delay)
    process.send_signal(interrupt)
    process.wait(timeout=120)
    stderr.thread.join(timeout=10)
    assert process.returncode == 130, stderr.text
    assert "Traceback" not in stderr.text, stderr.text
    for metrics_file in tmp_path.glob("runs/*/*/metrics.json"):
        assert json.loads(metrics_file.read_text())["status"] == "interrupted"


# aac-run with Hydra's composition held until a signal comes, which it turns into an error of its own, as OmegaConf did
# once in CI (a SIGTERM 2.5 s into aac-run came out as "config error", exit 2)
_COMPOSITION_TURNS_INTERRUPTS_INTO_ERRORS = """
import sys, time
from hydra._internal.config_loader_impl import ConfigLoaderImpl

original = ConfigLoaderImpl.load_configuration

def held(self, *args, **kwargs):
    print("composing", file=sys.stderr, flush=True)
    try:
        time.sleep(60)
    except KeyboardInterrupt:
        raise AttributeError("'NoneType' object has no attribute '_invalidate_flags_cache'") from None
    return original(self, *args, **kwargs)

ConfigLoaderImpl.load_configuration = held
sys.argv = ["aac-run", *sys.argv[1:]]
from aac_torch.launch import main
main()
"""


@pytest.mark.parametrize("interrupt", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupt_that_the_composition_turns_into_an_error_still_ends_as_an_interrupt(tmp_path, interrupt):
    process = subprocess.Popen([sys.executable, "-c", _COMPOSITION_TURNS_INTERRUPTS_INTO_ERRORS, "t_final=1"],
                               cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               preexec_fn=default_sigint)
    stderr = interrupted_on(process, "composing", interrupt)
    assert process.returncode == 130, stderr.text
    assert "aac-run: interrupted" in stderr.text and "config error" not in stderr.text, stderr.text
    assert "Traceback" not in stderr.text, stderr.text


_SIGNAL_IN_THE_EXIT = """
import atexit, os, signal, sys, time
from aac_torch.launch import main

def signalled():
    os.kill(os.getpid(), getattr(signal, os.environ["SIGNAL_IN_THE_EXIT"]))
    time.sleep(5)  # the handler ends the process before this returns
    print("not interrupted", file=sys.stderr)

atexit.register(signalled)
sys.argv[0] = "aac-run"
main()
"""


@pytest.mark.parametrize("interrupt", ["SIGINT", "SIGTERM"])
def test_an_interrupt_during_the_interpreter_s_exit_ends_with_130_and_every_job_written(tmp_path, interrupt):
    """A sweep whose launcher leaves something to the interpreter's exit (AAC_FULL_EXIT=1 here, joblib's workers
    in use) ends the slow way, after its jobs are written; a signal there ends it at once with 130, where a SIGTERM
    killed it (status -15) and a Ctrl-C raised in an exit handler."""
    arguments = ["-m", "seed=0,1", "t_final=0.05", "output.figures=false", "output.tensorboard=false",
                 f"hydra.sweep.dir={tmp_path / 'sweep'}"]
    process = subprocess.run([sys.executable, "-c", _SIGNAL_IN_THE_EXIT, *arguments], cwd=tmp_path,
                             capture_output=True, text=True, timeout=300, preexec_fn=default_sigint,
                             env={**os.environ, "AAC_FULL_EXIT": "1", "SIGNAL_IN_THE_EXIT": interrupt})
    assert process.returncode == 130, process.stderr[-2000:]
    assert process.stderr.endswith("aac-run: interrupted\n") and "Traceback" not in process.stderr, process.stderr
    jobs = sorted((tmp_path / "sweep").glob("*seed=*"))
    assert [json.loads((job / "metrics.json").read_text())["status"] for job in jobs] == ["ok", "ok"]


def test_an_error_with_no_interrupt_behind_it_is_left_as_it_is():
    from aac_torch.interrupts import interrupts_kept

    with pytest.raises(AttributeError, match="a library's own"), interrupts_kept():
        raise AttributeError("a library's own")


def test_an_interrupt_while_the_outputs_are_written_says_so_and_keeps_what_was_written(tmp_path, monkeypatch):
    import aac_torch as aac
    from aac_torch.outputs import figures

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(figures, "write_figures", interrupted)
    result = aac.run(aac.build(aac.compose("t_final=0.5")), output_dir=tmp_path)
    assert result.metrics["status"] == "interrupted" and "outputs were written" in result.metrics["message"]
    assert json.loads((tmp_path / "metrics.json").read_text())["status"] == "interrupted"
    assert np.load(tmp_path / "trajectory.npz")["t"][-1] == pytest.approx(0.5)


def test_same_config_and_seed_give_identical_outputs(aac_run):
    first = aac_run("batch.size=3", "t_final=3", "output.figures=false", "output.tensorboard=false")
    second = aac_run("batch.size=3", "t_final=3", "output.figures=false", "output.tensorboard=false")
    assert first.returncode == second.returncode == 0
    a, b = sorted(p.parent for p in (first.cwd / "runs").glob("*/*/.hydra"))
    assert a != b  # two folders, neither overwritten
    metrics_a, metrics_b = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    for key in metrics_a:
        if key not in ("wall_time_s", "timings"):  # the times a run took are not its outputs
            assert metrics_a[key] == metrics_b[key], key
    arrays_a, arrays_b = np.load(a / "trajectory.npz"), np.load(b / "trajectory.npz")
    assert arrays_a.files == arrays_b.files
    for key in arrays_a.files:
        np.testing.assert_array_equal(arrays_a[key], arrays_b[key], err_msg=key)


@pytest.mark.slow
def _interrupted_sweep(tmp_path, *overrides) -> None:
    """A 1000 s sweep, Ctrl-C once the first job (or group) is integrating: exit 130 and no traceback."""
    process = _aac_run(tmp_path, "-m", "t_final=1000", "output.progress=true", "output.figures=false", *overrides)
    stderr = ChildStderr(process)
    deadline = time.monotonic() + 120
    while stderr.simulated() < 0.5 and time.monotonic() < deadline:  # the bar has moved: integrating
        time.sleep(0.05)
    assert stderr.simulated() >= 0.5, stderr.text
    process.send_signal(signal.SIGINT)
    process.wait(timeout=120)
    stderr.thread.join(timeout=10)
    assert process.returncode == 130, stderr.text
    assert "Traceback" not in stderr.text, stderr.text


def test_an_interrupt_stops_a_sweep_and_not_only_its_running_job(tmp_path):
    _interrupted_sweep(tmp_path, "critic.gamma_c=5,10,20")
    jobs = sorted(path.parent for path in tmp_path.glob("runs/multirun/*/*/metrics.json"))
    assert len(jobs) == 1 and jobs[0].name.startswith("0_")  # the later jobs never started
    assert json.loads((jobs[0] / "metrics.json").read_text())["status"] == "interrupted"
    assert (jobs[0] / "checkpoint.pt").exists()  # and the job can go on: aac-run resume=<its folder>


def test_an_interrupt_of_a_batched_sweep_writes_every_job_of_the_running_group(tmp_path):
    """hydra/launcher=batched: Ctrl-C while a group of jobs is integrated as one batch leaves each of them
    interrupted with its partial outputs; the next group never starts."""
    _interrupted_sweep(tmp_path, "hydra/launcher=batched", "basis=polynomial,rbf", "critic.gamma_c=5,10")
    jobs = sorted(path.parent for path in tmp_path.glob("runs/multirun/*/*/metrics.json"))
    assert [job.name.split("_")[0] for job in jobs] == ["0", "1"]  # the polynomial group; the rbf one never started
    for job in jobs:
        metrics = json.loads((job / "metrics.json").read_text())
        assert metrics["status"] == "interrupted" and 0.5 <= metrics["t_final"] < 1000
        assert np.load(job / "trajectory.npz")["t"][-1] == pytest.approx(metrics["t_final"])


# ---------------------------------------------------------------- sweeps whose jobs run in other processes

_BAR = re.compile(r"(\d+\.\d\d)/(\d+)\.\d\d s")  # a job's progress bar: simulated / t_final, in seconds
_BARS = re.compile(r"simulated: [^\r\n]*?/\d+\.\d\d s \[[^]]*\] *")  # the bars whole: a killed job's ends no line


def _stderr_lines(text: str) -> list[str]:
    """The lines of a sweep's stderr but its jobs' progress bars."""
    return [line for line in _BARS.sub("", text).replace("\r", "\n").splitlines() if line.strip()]


def _integrating(text: str) -> set[str]:
    """The t_final of each progress bar in ``text`` past 1 s: the jobs that integrate (each its own t_final)."""
    return {total for done, total in _BAR.findall(text) if float(done) >= 1}


@contextlib.contextmanager
def _workers_integrating(tmp_path, launcher: str, *sweep: str):
    """``aac-run -m`` with ``launcher`` in a session of its own (a terminal's Ctrl-C reaches the whole group), once
    its first two jobs integrate: their progress bars are on stderr (joblib's workers) or in submitit's job logs.
    Whatever the test does, nothing of the session outlives it."""
    command = [sys.executable, "-m", "aac_torch", "-m", f"hydra/launcher={launcher}", *sweep, "output.progress=true",
               "output.figures=false", f"hydra.sweep.dir={tmp_path / 'sweep'}"]
    process = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               preexec_fn=default_sigint, start_new_session=True)
    try:
        stderr = ChildStderr(process)
        deadline = time.monotonic() + 120
        while len(_integrating(stderr.text + _submitit_logs(tmp_path))) < 2:
            assert time.monotonic() < deadline, stderr.text[-3000:]
            time.sleep(0.05)
        yield process, stderr
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=30)


def _submitit_logs(tmp_path) -> str:
    return "".join(path.read_text(errors="replace") for path in tmp_path.glob("sweep/.submitit/*/*_log.err"))


def _assert_interrupted_with_outputs(tmp_path, process, stderr, jobs: list[str]) -> None:
    """Exit 130 and one line on stderr (but the jobs' progress bars); each job of ``jobs`` records its interruption,
    keeps its checkpoint and its partial trajectory; no other job started; no temporary file is left."""
    process.wait(timeout=120)
    stderr.thread.join(timeout=10)
    assert (process.returncode, _stderr_lines(stderr.text)) == (130, ["aac-run: interrupted"]), stderr.text[-3000:]
    folders = sorted((tmp_path / "sweep").glob("[0-9]*"))
    assert [folder.name.split("_")[0] for folder in folders] == jobs
    for folder in folders:
        metrics = json.loads((folder / "metrics.json").read_text())
        assert metrics["status"] == "interrupted" and 1 <= metrics["t_final"] < 100000, metrics["message"]
        assert np.load(folder / "trajectory.npz")["t"][-1] == pytest.approx(metrics["t_final"])
        assert (folder / "checkpoint.pt").is_file()  # aac-run resume=<its folder> goes on
    assert not [path for path in (tmp_path / "sweep").rglob("*") if ".tmp" in path.name]


@pytest.mark.slow
@pytest.mark.parametrize("whom, workers, seeds", [("group SIGINT", 2, "0,1"), ("parent SIGTERM", 2, "0,1"),
                                                  ("group SIGINT", 3, "0")],
                         ids=["Ctrl-C", "SIGTERM to aac-run", "Ctrl-C, a worker without a job"])
def test_an_interrupted_joblib_sweep_keeps_the_outputs_of_its_running_jobs_and_starts_no_other(tmp_path, whom,
                                                                                               workers, seeds):
    """A terminal's Ctrl-C (the process group), or a SIGTERM to aac-run alone: each worker's job records it and
    writes its outputs before the sweep ends (before, joblib killed the workers as they wrote: a checkpoint.pt.tmp
    and a trajectory.npz.tmp.npz left, no metrics.json; a SIGTERM left them nothing but tb/), and the jobs queued for
    the workers never start. A worker that has run no job yet does not die of the Ctrl-C (loky then killed the
    others as they wrote)."""
    with _workers_integrating(tmp_path, "joblib", f"hydra.launcher.n_jobs={workers}", f"seed={seeds}",
                              "t_final=100000,100001") as (process, stderr):
        if whom == "group SIGINT":
            os.killpg(process.pid, signal.SIGINT)
        else:
            process.send_signal(signal.SIGTERM)
        _assert_interrupted_with_outputs(tmp_path, process, stderr, ["0", "1"])


@pytest.mark.slow
def test_a_ctrl_c_on_a_submitit_local_sweep_is_one_line_and_keeps_its_jobs_outputs(tmp_path):
    """submitit's local controllers, one per job, no longer print their KeyboardInterrupt's traceback (22 lines)
    after aac-run's one line, nor stop their job a second time while it writes."""
    with _workers_integrating(tmp_path, "submitit_local", "t_final=100000,100001") as (process, stderr):
        os.killpg(process.pid, signal.SIGINT)
        _assert_interrupted_with_outputs(tmp_path, process, stderr, ["0", "1"])
