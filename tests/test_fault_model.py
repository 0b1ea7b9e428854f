"""The CLI's fault model (README.md "The fault model", docs/cli.md "Exit codes and divergence"), case by case through
the real ``aac-run``: exit 1 an unexpected error (one line, the traceback in the run folder's cli.log), 2 a config or
input error (one line naming the key), 130 interrupted (SIGINT or SIGTERM at any moment, a sweep stops); metrics.json
says which, never a traceback on stderr, and no temporary file is left in the run folder."""

import json
import logging
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from processes import ChildStderr, default_sigint, interrupted_on

FAST = ["t_final=1", "output.figures=false", "output.tensorboard=false"]

# A user plant whose regressor fails only once the integration is under way: the build checks the plant's contract
# at x0 first (a few calls), which must pass.
BROKEN_PLANT = '''
from aac_torch.plants import WheeledMobileRobot


class BrokenWMR(WheeledMobileRobot):
    calls = 0

    def regressor(self, x):
        type(self).calls += 1
        if type(self).calls > 50:
            raise RuntimeError("boom")
        return super().regressor(x)
'''


def _environment(*paths: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([*map(str, paths), *filter(None, [env.get("PYTHONPATH")])])
    env.pop("HYDRA_FULL_ERROR", None)
    return env


def _cli(cwd: Path, *arguments: str, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "aac_torch", *arguments], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=env or _environment(), preexec_fn=default_sigint)


def _one_line(process: subprocess.CompletedProcess, code: int) -> str:
    """The exit code is ``code``, stderr is one non-empty line and no traceback shows anywhere: that line."""
    assert process.returncode == code, process.stdout + process.stderr
    assert "Traceback" not in process.stdout + process.stderr, process.stderr
    lines = [line for line in process.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, process.stderr
    return lines[0]


def _temporaries(folder: Path) -> list[Path]:
    return [path for path in folder.rglob("*") if ".tmp" in path.name]


def _metrics(folder: Path) -> dict:
    return json.loads((folder / "metrics.json").read_text())


@pytest.fixture
def broken_plant(tmp_path) -> Path:
    folder = tmp_path / "user"
    folder.mkdir()
    (folder / "broken.py").write_text(BROKEN_PLANT)
    return folder


# -- exit 1: an unexpected error ---------------------------------------------------------------------------------


def test_an_error_during_the_integration_is_one_line_and_the_traceback_is_in_cli_log(tmp_path, broken_plant):
    run_dir = tmp_path / "run"
    process = _cli(tmp_path, "plant._target_=broken.BrokenWMR", *FAST, f"hydra.run.dir={run_dir}",
                   env=_environment(broken_plant))
    line = _one_line(process, 1)
    assert line.startswith("aac-run: error: RuntimeError: boom"), line
    assert f"(traceback in {run_dir / 'cli.log'})" in line, line
    log = (run_dir / "cli.log").read_text()
    assert "Traceback" in log and 'raise RuntimeError("boom")' in log
    assert "simulate" in log  # it failed in the integration, not in the build's contract check
    metrics = _metrics(run_dir)
    assert metrics["status"] == "error" and "RuntimeError: boom" in metrics["message"]
    assert not _temporaries(run_dir)


def test_an_error_in_one_job_of_a_sweep_leaves_the_others_to_run(tmp_path, broken_plant):
    sweep_dir = tmp_path / "sweep"
    process = _cli(tmp_path, "-m", "plant._target_=broken.BrokenWMR,aac_torch.plants.WheeledMobileRobot", *FAST,
                   f"hydra.sweep.dir={sweep_dir}", env=_environment(broken_plant))
    assert process.returncode == 0, process.stderr
    assert "Traceback" not in process.stdout + process.stderr
    broken, healthy = sorted(sweep_dir.glob("[01]_*"))
    assert broken.name.startswith("0_") and "BrokenWMR" in broken.name
    metrics = _metrics(broken)
    assert metrics["status"] == "error" and "RuntimeError: boom" in metrics["message"]
    assert str(broken / "cli.log") in metrics["message"]
    assert "Traceback" in (broken / "cli.log").read_text()
    assert _metrics(healthy)["status"] == "ok"
    assert (healthy / "trajectory.npz").exists()
    assert "job failed: error: RuntimeError: boom" in process.stdout + process.stderr  # the sweep's log says so
    assert not _temporaries(sweep_dir)


# -- exit 2: a config or input error -----------------------------------------------------------------------------


@pytest.mark.parametrize("where", ["a file", "under a file"])
def test_a_run_dir_that_cannot_be_a_folder_is_a_config_error(tmp_path, where):
    blocker = tmp_path / "blocker"
    blocker.write_text("not a folder\n")
    run_dir = blocker if where == "a file" else blocker / "sub" / "run"
    line = _one_line(_cli(tmp_path, *FAST, f"hydra.run.dir={run_dir}"), 2)
    assert line.startswith("aac-run: config error: hydra.run.dir: expected a folder that can be made and written"), \
        line
    assert str(run_dir) in line
    assert blocker.read_text() == "not a folder\n"  # left as it was
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("where", ["a file", "under a file"])
def test_a_sweep_dir_that_cannot_be_a_folder_is_a_config_error(tmp_path, where):
    blocker = tmp_path / "blocker"
    blocker.write_text("not a folder\n")
    sweep_dir = blocker if where == "a file" else blocker / "sweep"
    line = _one_line(_cli(tmp_path, "-m", "seed=0,1", *FAST, f"hydra.sweep.dir={sweep_dir}"), 2)
    assert line.startswith("aac-run: config error: hydra.sweep.dir: expected a folder that can be made and written"), \
        line
    assert str(sweep_dir) in line
    assert blocker.read_text() == "not a folder\n"
    assert not (tmp_path / "runs").exists()  # no job ran anywhere else


def test_a_malformed_yaml_of_the_config_dir_is_a_config_error(tmp_path):
    (tmp_path / "conf" / "plant").mkdir(parents=True)
    (tmp_path / "conf" / "plant" / "bad.yaml").write_text("a: [1,\n")
    line = _one_line(_cli(tmp_path, "--config-dir", str(tmp_path / "conf"), "plant=bad", *FAST), 2)
    assert line.startswith("aac-run: config error: a yaml file:"), line
    assert "bad.yaml" in line
    assert not (tmp_path / "runs").exists()  # nothing was integrated


# -- exit 1 after the integration: the outputs cannot be written -------------------------------------------------


def _full_disk(*args, **kwargs):
    raise OSError(28, "No space left on device")


def _assert_error_after_the_integration(folder: Path, cli: bool = False) -> dict:
    metrics = _metrics(folder)
    assert metrics["status"] == "error", metrics
    assert "No space left" in metrics["message"], metrics["message"]
    if cli:  # the CLI's one line, which keeps the run's account of it and says where the traceback is
        assert metrics["message"].startswith("error: writing the outputs failed, after the integration reached t = ")
        assert str(folder / "cli.log") in metrics["message"]
    else:
        assert "writing the outputs failed" in metrics["message"]
    assert metrics["t_final"] == pytest.approx(0.5)  # the integration's figures are kept beside the error
    assert not _temporaries(folder), _temporaries(folder)
    return metrics


def test_a_full_disk_while_the_figures_are_written_is_an_error_in_metrics_json(tmp_path, monkeypatch):
    import aac_torch as aac
    from aac_torch.outputs import figures

    monkeypatch.setattr(figures, "write_figures", _full_disk)
    experiment = aac.build(aac.compose("experiment=wmr_paper", "t_final=0.5", "output.tensorboard=false"))
    with pytest.raises(OSError, match="No space left"):
        aac.run(experiment, tmp_path)
    _assert_error_after_the_integration(tmp_path)
    assert np.load(tmp_path / "trajectory.npz")["t"][-1] == pytest.approx(0.5)  # written before the figures


@pytest.mark.parametrize("call", ["__call__", "add_hparams", "close", "add_figures"])
def test_a_full_disk_under_tensorboard_costs_its_events_and_not_the_run(tmp_path, monkeypatch, call, caplog):
    """TensorBoard's events are written as the run goes: a full disk there (in its second chunk of samples, the
    HParams, the closing flush, the figures' images) is a warning, once; the run finishes ok with every other
    output, and its message says that the events stopped."""
    import aac_torch as aac
    from aac_torch.outputs.tensorboard import TensorBoardLogger

    method, calls = getattr(TensorBoardLogger, call), []

    def full_from_the_second(self, *args, **kwargs):
        calls.append(call)
        if call != "__call__" or len(calls) > 1:
            _full_disk()
        return method(self, *args, **kwargs)

    monkeypatch.setattr(TensorBoardLogger, call, full_from_the_second)
    result = aac.run(aac.build(aac.compose("t_final=3")), tmp_path)
    assert result.metrics["status"] == "ok"
    assert result.metrics["message"] == "TensorBoard's events stopped: OSError: [Errno 28] No space left on device"
    assert json.loads((tmp_path / "metrics.json").read_text())["message"] == result.metrics["message"]
    assert np.load(tmp_path / "trajectory.npz")["t"][-1] == pytest.approx(3.0)
    assert len(list((tmp_path / "figures").glob("*.png"))) == 8
    assert [record.levelname for record in caplog.records if "TensorBoard" in record.message] == ["WARNING"]
    assert not _temporaries(tmp_path), _temporaries(tmp_path)


@pytest.mark.parametrize("figures", [False, True])
def test_a_trajectory_write_that_fails_midway_leaves_no_temporary_file(tmp_path, monkeypatch, figures):
    """With figures, their process draws them while trajectory.npz is written: the failure ends it, with the
    figure it was drawing, and leaves no process behind."""
    import aac_torch as aac

    def half_written(member, array, **kwargs):  # the disk full after the archive's first bytes
        member.write(b"\x93NUMPY half an array")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np.lib.format, "write_array", half_written)  # as aac_torch/outputs/records.py calls it
    experiment = aac.build(aac.compose("experiment=wmr_paper", "t_final=0.5", "output.tensorboard=false",
                                       f"output.figures={str(figures).lower()}"))
    with pytest.raises(OSError, match="No space left"):
        aac.run(experiment, tmp_path)
    children = Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children")
    assert not children.exists() or not children.read_text().split()
    assert not (tmp_path / "trajectory.npz.tmp.npz").exists()
    assert not (tmp_path / "trajectory.npz").exists()  # never half a file under the real name
    _assert_error_after_the_integration(tmp_path)


@pytest.fixture
def root_logging():
    """Hydra configures the root logger for its job (a FileHandler into the run folder's cli.log, which the CLI's
    _log_traceback looks for): put it back as it was, so that no later test in this process logs into this run."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    for handler in root.handlers[:]:
        if handler not in handlers:
            root.removeHandler(handler)
            handler.close()
    root.handlers[:] = handlers
    root.setLevel(level)


def test_a_full_disk_through_the_cli_in_process_exits_1(tmp_path, monkeypatch, capsys, root_logging):
    from aac_torch import cli
    from aac_torch.outputs import figures

    monkeypatch.setattr(figures, "write_figures", _full_disk)
    run_dir = tmp_path / "run"
    monkeypatch.setattr(sys, "argv", ["aac-run", "t_final=0.5", "output.tensorboard=false", f"hydra.run.dir={run_dir}"])
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_:
        cli.main()
    assert exit_.value.code == 1
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("aac-run: error: writing the outputs failed, after the integration "
                                                   "reached t = 0.5 s: OSError:") and "No space left" in lines[0], lines
    assert "Traceback" in (run_dir / "cli.log").read_text()
    _assert_error_after_the_integration(run_dir, cli=True)


# -- exit 130: interrupted while the outputs are written ----------------------------------------------------------

# The CLI as ``aac-run`` starts it (aac_torch.launch.main), with one step of the run made slow: the step prints a
# marker on stderr, then sleeps, so that a signal sent on the marker lands in that step, every time.
def _launcher(patch: str) -> str:
    return "import sys, time\n" + textwrap.dedent(patch) + textwrap.dedent('''
        sys.argv = ["aac-run", *sys.argv[1:]]
        from aac_torch.launch import main
        main()
    ''')


SLOW_FIGURES = _launcher('''
    from aac_torch.outputs import figures

    def slow(*args, **kwargs):
        print("WRITING FIGURES", file=sys.stderr, flush=True)
        time.sleep(30)

    figures.write_figures = slow
    ''')

# TensorBoard's writer closes after metrics.json (status ok) is written and before the other outputs
SLOW_TENSORBOARD_CLOSE = _launcher('''
    from aac_torch.outputs import tensorboard

    close = tensorboard.TensorBoardLogger.close

    def slow(self):
        print("CLOSING TENSORBOARD", file=sys.stderr, flush=True)
        time.sleep(30)
        close(self)

    tensorboard.TensorBoardLogger.close = slow
    ''')

# after a first interrupt while the figures are written, the runner records it: json.dumps(metrics) runs before
# write_metrics holds the interrupts (it takes longer the larger the batch); the sleep stands for that moment
SLOW_RECORD = _launcher('''
    from aac_torch import runner
    from aac_torch.outputs import figures

    def slow_figures(*args, **kwargs):
        print("WRITING FIGURES", file=sys.stderr, flush=True)
        time.sleep(30)

    write_metrics = runner.write_metrics

    def slow_record(path, metrics):
        if metrics["status"] == "interrupted":
            print("RECORDING THE INTERRUPT", file=sys.stderr, flush=True)
            time.sleep(3)  # the second Ctrl-C comes in here, and waits
        write_metrics(path, metrics)

    figures.write_figures = slow_figures
    runner.write_metrics = slow_record
    ''')


def _launch(tmp_path, script, *overrides):
    arguments = ["t_final=0.5", *overrides, f"hydra.run.dir={tmp_path / 'run'}"]
    return subprocess.Popen([sys.executable, "-c", script, *arguments], cwd=tmp_path, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint, env=_environment())


def _assert_interrupted_after_the_integration(process, stderr, run_dir):
    process.wait(timeout=60)
    stderr.thread.join(timeout=10)
    assert process.returncode == 130, stderr.text
    assert "Traceback" not in stderr.text, stderr.text
    metrics = _metrics(run_dir)  # whole and valid JSON
    assert metrics["status"] == "interrupted", metrics
    assert "while the outputs were written" in metrics["message"] and metrics["t_final"] == pytest.approx(0.5)
    assert not _temporaries(run_dir)


@pytest.mark.parametrize("signals", [[signal.SIGTERM], [signal.SIGINT, signal.SIGINT]], ids=["SIGTERM", "SIGINTx2"])
def test_an_interrupt_while_the_figures_are_written_is_recorded(tmp_path, signals):
    process = _launch(tmp_path, SLOW_FIGURES, "output.tensorboard=false")
    stderr = ChildStderr(process)
    stderr.wait_for("WRITING FIGURES")
    for number in signals:
        process.send_signal(number)
        time.sleep(0.02)  # a second Ctrl-C while the process records the first and exits
    _assert_interrupted_after_the_integration(process, stderr, tmp_path / "run")
    assert np.load(tmp_path / "run" / "trajectory.npz")["t"][-1] == pytest.approx(0.5)


def test_a_second_ctrl_c_while_the_first_is_recorded_still_says_interrupted(tmp_path):
    process = _launch(tmp_path, SLOW_RECORD, "output.tensorboard=false")
    stderr = ChildStderr(process)
    stderr.wait_for("WRITING FIGURES")
    process.send_signal(signal.SIGINT)
    stderr.wait_for("RECORDING THE INTERRUPT")
    process.send_signal(signal.SIGINT)
    _assert_interrupted_after_the_integration(process, stderr, tmp_path / "run")


def test_sigterm_while_tensorboard_closes_says_interrupted(tmp_path):
    process = _launch(tmp_path, SLOW_TENSORBOARD_CLOSE, "output.tensorboard=true", "output.figures=false")
    stderr = ChildStderr(process)
    stderr.wait_for("CLOSING TENSORBOARD")
    process.send_signal(signal.SIGTERM)
    _assert_interrupted_after_the_integration(process, stderr, tmp_path / "run")


# -- exit 130: a sweep stops at SIGTERM ---------------------------------------------------------------------------


def test_sigterm_stops_a_sweep_and_the_later_jobs_never_start(tmp_path):
    sweep_dir = tmp_path / "sweep"
    process = subprocess.Popen([sys.executable, "-m", "aac_torch", "-m", "seed=0,1,2", "t_final=1000",
                                "output.figures=false", "output.tensorboard=false", "output.progress=true",
                                f"hydra.sweep.dir={sweep_dir}"], cwd=tmp_path, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint, env=_environment())
    stderr = ChildStderr(process)
    deadline = time.monotonic() + 120
    shown = 0.0
    while shown < 0.5 and time.monotonic() < deadline:  # the first job's progress bar has moved: integrating
        found = re.findall(r"(\d+\.\d\d)/\d+\.\d\d s", stderr.text)
        shown = float(found[-1]) if found else 0.0
        time.sleep(0.05)
    assert shown >= 0.5, stderr.text
    signalled = time.monotonic()
    process.send_signal(signal.SIGTERM)
    process.wait(timeout=20)
    assert time.monotonic() - signalled < 20
    stderr.thread.join(timeout=10)
    assert process.returncode == 130, stderr.text
    assert "Traceback" not in stderr.text, stderr.text
    jobs = sorted(path for path in sweep_dir.iterdir() if path.is_dir())
    assert jobs and jobs[0].name.startswith("0_")
    first = _metrics(jobs[0])
    assert first["status"] == "interrupted" and 0 < first["t_final"] < 1000
    for later in jobs[1:]:  # jobs 1 and 2 never started: no folder, or at least none that says ok
        assert not (later / "metrics.json").exists() or _metrics(later)["status"] != "ok", later
    assert not _temporaries(sweep_dir)


# aac-figures and aac-summarize as their entry points start them (aac_torch.launch), with their PNG's encoding made
# slow: the signal sent on the marker lands while the file is written
_SLOW_PNG = '''
import sys, time
import matplotlib.image
imsave = matplotlib.image.imsave

def slow(fname, *args, **kwargs):
    with open(fname, "wb") as half:
        half.write(b"half a PNG")
    print("WRITING A PNG", file=sys.stderr, flush=True)
    time.sleep(30)
    imsave(fname, *args, **kwargs)

matplotlib.image.imsave = slow
sys.argv = ["{program}", *sys.argv[1:]]
from aac_torch import launch
launch.{entry}()
'''


@pytest.mark.parametrize("program, entry", [("aac-figures", "figures"), ("aac-summarize", "summarize")])
@pytest.mark.parametrize("interrupt", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_the_other_tools_answer_an_interrupt_with_one_line_and_130_and_no_half_file(tmp_path, program, entry,
                                                                                     interrupt):
    """Before, a traceback (status -2 or 1), and the PNG being written left half written under its own name."""
    import aac_torch as aac

    folder = tmp_path / "runs" / "run"
    aac.run(aac.build(aac.compose("t_final=0.3", "output.tensorboard=false", "output.figures=false")), folder)
    (folder / ".hydra" / "overrides.yaml").write_text("[]\n")  # a run folder as aac-run leaves it, for aac-summarize
    script = _SLOW_PNG.format(program=program, entry=entry)
    given = folder if program == "aac-figures" else folder.parent
    process = subprocess.Popen([sys.executable, "-c", script, str(given)], cwd=tmp_path, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint, env=_environment())
    stderr = interrupted_on(process, "WRITING A PNG", interrupt)
    assert process.returncode == 130, stderr.text
    assert stderr.text.endswith(f"{program}: interrupted\n") and "Traceback" not in stderr.text, stderr.text
    assert not list(tmp_path.rglob("*.png")), list(tmp_path.rglob("*.png"))  # neither half a PNG nor its temporary
    assert not _temporaries(tmp_path)
