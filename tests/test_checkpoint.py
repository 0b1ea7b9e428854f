"""Checkpoint and resume: a run stopped at any window's start goes on to the run that was never stopped, bit for
bit, through every solver kind; from the library (aac.resume) and from the CLI (aac-run resume=<run folder>)."""

import json
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from aac_torch.checkpoint import FORMAT

import aac_torch as aac
from aac_torch.simulation import simulate


class _StopAt:
    """A progress bar that interrupts the run once it has simulated ``seconds``."""

    def __init__(self, seconds):
        self.seconds, self.n = seconds, 0.0

    def update(self, seconds):
        self.n += seconds
        if self.n >= self.seconds - 1e-9:
            raise KeyboardInterrupt


def _same_run(resumed: aac.Result, uninterrupted: aac.Result) -> None:
    differing = {key for key in uninterrupted.metrics if resumed.metrics[key] != uninterrupted.metrics[key]}
    assert differing == {"wall_time_s", "timings"}, differing  # how long each part took differs, nothing else
    assert resumed.trajectory.keys() == uninterrupted.trajectory.keys()
    for key, values in uninterrupted.trajectory.items():
        assert np.array_equal(resumed.trajectory[key], values, equal_nan=True), key


def test_a_wmr_run_interrupted_at_7_s_and_resumed_is_the_run_never_interrupted(tmp_path):
    """The issue's check, through the run folder: the interrupted run leaves checkpoint.pt, aac.resume goes on
    from it in the same folder, and the metrics and the trajectory are exactly those of the run never stopped."""
    overrides = ("output.figures=false", "output.tensorboard=false")
    uninterrupted = aac.run(aac.build(aac.compose(*overrides)))
    stopped = aac.run(aac.build(aac.compose(*overrides)), tmp_path, progress=_StopAt(7.0))
    assert stopped.metrics["status"] == "interrupted" and stopped.metrics["t_final"] == pytest.approx(7.0)
    assert (tmp_path / "checkpoint.pt").is_file()
    resumed = aac.resume(tmp_path)
    assert resumed.metrics["resumed_from_t"] <= 7.0
    resumed.metrics.pop("resumed_from_t")
    _same_run(resumed, uninterrupted)
    assert json.loads((tmp_path / "metrics.json").read_text())["status"] == "ok"
    assert not (tmp_path / "checkpoint.pt").exists()  # the run ended: nothing to go on with


def _interrupted(*args, **kwargs):
    raise KeyboardInterrupt


@pytest.mark.parametrize("phase", ["metrics", "outputs", "figures"])
def test_a_run_interrupted_after_its_integration_is_resumed_to_the_run_never_interrupted(tmp_path, monkeypatch,
                                                                                        phase):
    """Ctrl-C while the metrics are computed (before metrics.json), while trajectory.npz and the rest are written,
    or while the figures are drawn: the integration's end is the checkpoint, and the resume writes every output
    again without a step, to the run never interrupted, figures included."""
    from aac_torch import runner  # noqa: PLC0415 - the phases' functions, interrupted here
    from aac_torch.outputs import figures  # noqa: PLC0415

    overrides = ("t_final=3", "batch.size=2", "output.tensorboard=false")
    uninterrupted = aac.run(aac.build(aac.compose(*overrides)), tmp_path / "whole")
    owner, name = {"metrics": (runner, "run_metrics"), "outputs": (runner, "_write_outputs"),
                   "figures": (figures, "write_figures")}[phase]
    with monkeypatch.context() as patched:
        patched.setattr(owner, name, _interrupted)
        if phase == "metrics":  # no metrics.json yet: the interruption comes out (aac-run records it)
            with pytest.raises(KeyboardInterrupt):
                aac.run(aac.build(aac.compose(*overrides)), tmp_path / "stopped")
        else:
            stopped = aac.run(aac.build(aac.compose(*overrides)), tmp_path / "stopped")
            assert stopped.metrics["status"] == "interrupted"
            assert stopped.metrics["message"].endswith(f"aac-run resume={tmp_path / 'stopped'} writes them")
    assert (tmp_path / "stopped" / "checkpoint.pt").is_file()
    resumed = aac.resume(tmp_path / "stopped")
    assert resumed.metrics.pop("resumed_from_t") == pytest.approx(3.0)
    assert resumed.simulation.nfe == uninterrupted.simulation.nfe  # not a step more
    _same_run(resumed, uninterrupted)
    assert not (tmp_path / "stopped" / "checkpoint.pt").exists()
    assert sorted(path.name for path in (tmp_path / "stopped" / "figures").iterdir()) == sorted(
        path.name for path in (tmp_path / "whole" / "figures").iterdir())


def test_a_run_interrupted_before_its_first_checkpoint_starts_over_and_one_that_ended_is_refused(tmp_path):
    """No checkpoint.pt: a run whose metrics.json says interrupted (stopped before its integration started, or a
    job of a batched sweep) starts over, to the run never interrupted; one that ended, or that has no metrics.json
    (running still, or killed before its first checkpoint), is refused with the reason."""
    overrides = ("t_final=2", "batch.size=2", "output.figures=false", "output.tensorboard=false")
    uninterrupted = aac.run(aac.build(aac.compose(*overrides)), tmp_path)
    with pytest.raises(FileNotFoundError, match=r"no checkpoint.pt to go on from \(the run ended: its metrics.json "
                                                r"says status 'ok'\)"):
        aac.resume(tmp_path)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    (tmp_path / "metrics.json").write_text(json.dumps({**metrics, "status": "interrupted", "t_final": 0.7}))
    (tmp_path / "trajectory.npz").unlink()
    again = aac.resume(tmp_path)
    assert "resumed_from_t" not in again.metrics  # a run from the start, as the first was
    _same_run(again, uninterrupted)
    (tmp_path / "metrics.json").unlink()
    with pytest.raises(FileNotFoundError, match="nor a metrics.json that says how the run ended .it is running "
                                                "still, or was killed"):
        aac.resume(tmp_path)


@pytest.mark.parametrize("stop_at", [None, 2.0], ids=["to-its-end", "interrupted"])
def test_a_checkpoint_that_cannot_be_written_costs_the_checkpoint_and_not_the_run(tmp_path, stop_at, caplog):
    """A full disk or a folder in checkpoint.pt's place: a warning, the run goes on and writes every output, and
    its metrics.json message says which checkpoint was lost (before, the OSError ended the run with no trajectory)."""
    (tmp_path / "checkpoint.pt").mkdir()  # neither written nor removed
    overrides = ("t_final=3", "output.checkpoint_every=1", "output.figures=false", "output.tensorboard=false")
    result = aac.run(aac.build(aac.compose(*overrides)), tmp_path,
                     progress=None if stop_at is None else _StopAt(stop_at))
    assert result.metrics["status"] == ("ok" if stop_at is None else "interrupted")
    assert result.metrics["message"].endswith("checkpoint.pt could not be written: IsADirectoryError: [Errno 21] "
                                              f"Is a directory: '{tmp_path / 'checkpoint.pt.tmp'}' -> "
                                              f"'{tmp_path / 'checkpoint.pt'}'")
    assert json.loads((tmp_path / "metrics.json").read_text())["message"] == result.metrics["message"]
    assert np.load(tmp_path / "trajectory.npz")["t"][-1] == pytest.approx(result.metrics["t_final"])
    assert sum("checkpoint.pt could not be written" in record.message for record in caplog.records) == 1  # once


def test_a_run_whose_folder_is_removed_as_it_goes_writes_its_outputs_into_the_folder_made_again(
        tmp_path, monkeypatch, caplog):
    """The folder removed at the first checkpoint (torch.save's RuntimeError, "Parent directory ... does not exist",
    then ended the run as an error, with a metrics.json alone in a folder made again)."""
    from aac_torch.checkpoint import Checkpoint

    folder, save = tmp_path / "run", Checkpoint.save

    def removed_first(checkpoint, path):
        if folder.exists():
            shutil.rmtree(folder)
        save(checkpoint, path)

    monkeypatch.setattr(Checkpoint, "save", removed_first)
    overrides = ("t_final=3", "output.checkpoint_every=1", "output.figures=false", "output.tensorboard=false")
    result = aac.run(aac.build(aac.compose(*overrides)), folder)
    assert result.metrics["status"] == "ok"
    assert "checkpoint.pt could not be written: FileNotFoundError" in result.metrics["message"]
    assert json.loads((folder / "metrics.json").read_text())["status"] == "ok"
    assert np.load(folder / "trajectory.npz")["t"][-1] == pytest.approx(3.0)
    assert (folder / ".hydra" / "config.yaml").is_file()  # recorded again: aac-run resume= and aac-figures read it
    assert any("was removed while the run went" in record.message for record in caplog.records)


def test_a_checkpoint_that_torch_fails_to_write_costs_the_checkpoint_alone(tmp_path, monkeypatch):
    """torch's zip writer reports a failed write (a full disk) as a RuntimeError, which ended the run."""
    def failing(*args, **kwargs):
        raise RuntimeError("[enforce fail at inline_container.cc:778] . PytorchStreamWriter failed writing file")

    monkeypatch.setattr(torch, "save", failing)
    overrides = ("t_final=2", "output.checkpoint_every=1", "output.figures=false", "output.tensorboard=false")
    result = aac.run(aac.build(aac.compose(*overrides)), tmp_path)
    assert result.metrics["status"] == "ok"
    assert result.metrics["message"].endswith("checkpoint.pt could not be written: RuntimeError: [enforce fail at "
                                              "inline_container.cc:778] . PytorchStreamWriter failed writing file")
    assert not list(tmp_path.glob("checkpoint*"))  # nor a temporary file left


def _simulation(overrides, **kwargs):
    experiment = aac.build(aac.compose(*overrides))
    torch.set_default_dtype(experiment.dtype)
    return simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample, experiment.solver,
                    limits=experiment.limits, **kwargs)


@pytest.mark.parametrize("overrides", [
    ("t_final=6", "batch=monte_carlo", "batch.size=16", "seed=5"),  # windows of segments, stacks that change
    ("t_final=4", "batch.size=3", "solver.per_run=false"),  # the shared-step carried solver
    ("t_final=3", "solver=rk4"),  # a fixed-step method, odeint per segment
    ("t_final=4", "batch.size=6", "batch.spread=0.6", "seed=3"),  # members that diverge and are frozen
    ("t_final=3", "batch.size=2", "controller.sample_period=0.02", "measurement=noise"),  # held values, noise
], ids=["batch-windows", "shared-step", "rk4", "with-divergences", "sampled-data"])
def test_every_solver_kind_goes_on_exactly_from_a_checkpoint(tmp_path, overrides):
    uninterrupted = _simulation(overrides)
    stopped = _simulation(overrides, progress=_StopAt(2.0), on_checkpoint=lambda checkpoint: None)
    assert stopped.status == "interrupted" and stopped.checkpoint is not None
    stopped.checkpoint.save(tmp_path / "checkpoint.pt")  # through the file, as a resumed process reads it
    resumed = _simulation(overrides, resume=aac.Checkpoint.load(tmp_path / "checkpoint.pt"))
    assert (resumed.status, resumed.run_status, resumed.nfe, resumed.accepted_steps, resumed.divergence) == (
        uninterrupted.status, uninterrupted.run_status, uninterrupted.nfe, uninterrupted.accepted_steps,
        uninterrupted.divergence)
    for key, values in uninterrupted.samples.items():
        assert torch.equal(resumed.samples[key].nan_to_num(), values.nan_to_num()), key
    for part, again in zip(uninterrupted.final_state, resumed.final_state):
        assert torch.equal(part, again)


def test_checkpoints_fall_every_checkpoint_every_seconds_and_a_resume_refuses_another_experiment(tmp_path):
    taken = []
    _simulation(("t_final=5",), on_checkpoint=taken.append, checkpoint_every=1.5)
    assert [round(checkpoint.t, 6) for checkpoint in taken] == [1.5, 3.0, 4.5]
    batched = []  # a batch's windows of many segments end at the checkpoints' times
    _simulation(("t_final=5", "batch=monte_carlo", "batch.size=8"), on_checkpoint=batched.append,
                checkpoint_every=1.5)
    assert [round(checkpoint.t, 6) for checkpoint in batched] == [1.5, 3.0, 4.5]
    with pytest.raises(aac.ConfigError, match=r"^resume: expected a checkpoint of this experiment: its x \(2, 3\) in "
                                              r"float64 .*, got '\(1, 3\) in float64'$"):
        _simulation(("t_final=5", "batch.size=2"), resume=taken[0])
    with pytest.raises(aac.ConfigError, match=r"its x \(1, 3\) in float32 .*, got '\(1, 3\) in float64'"):
        _simulation(("t_final=5", "dtype=float32"), resume=taken[0])  # the config's dtype changed since
    with pytest.raises(aac.ConfigError, match=r"^resume: expected a checkpoint within this experiment's horizon"):
        _simulation(("t_final=2",), resume=taken[1])  # t = 3 s, beyond this run's end
    (tmp_path / "bad.pt").write_text("not a checkpoint")
    with pytest.raises(ValueError, match="not a checkpoint"):
        aac.Checkpoint.load(tmp_path / "bad.pt")
    torch.save({"format": FORMAT, "t": 1.0}, tmp_path / "short.pt")  # the format, most parts missing
    with pytest.raises(ValueError, match="a checkpoint without state, stack"):
        aac.Checkpoint.load(tmp_path / "short.pt")
    with pytest.raises(aac.ConfigError, match="output.checkpoint_every"):
        aac.build(aac.compose("output.checkpoint_every=-1"))


def _aac_run(cwd, *arguments):
    return subprocess.run([sys.executable, "-m", "aac_torch", *arguments], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def test_aac_run_resume_names_what_is_wrong(tmp_path):
    missing = _aac_run(tmp_path, "resume=nowhere")
    assert missing.returncode == 2 and missing.stderr.count("\n") == 1
    assert "resume: nowhere: not a run folder" in missing.stderr
    extra = _aac_run(tmp_path, "resume=nowhere", "t_final=3")
    assert extra.returncode == 2 and "no other argument" in extra.stderr
    damaged = tmp_path / "damaged"
    (damaged / ".hydra").mkdir(parents=True)
    (damaged / ".hydra" / "config.yaml").write_text("a: [1, 2\n")  # cut short
    (damaged / "checkpoint.pt").write_text("")
    broken = _aac_run(tmp_path, "resume=damaged")
    assert broken.returncode == 2 and broken.stderr.count("\n") == 1, broken.stderr
    assert broken.stderr.startswith("aac-run: config error: resume: damaged/.hydra: ") and "Traceback" not in broken.stderr


@pytest.mark.slow
def test_a_run_killed_outright_goes_on_from_its_last_checkpoint(tmp_path):
    """SIGKILL leaves no metrics.json; output.checkpoint_every has written checkpoints as the run went, and
    aac-run resume= ends with the metrics and trajectory of the run never stopped."""
    overrides = ["t_final=30", "output.figures=false", "output.progress=false", "output.checkpoint_every=5"]
    process = subprocess.Popen([sys.executable, "-m", "aac_torch", *overrides, "hydra.run.dir=killed"],
                               cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    checkpoint = tmp_path / "killed" / "checkpoint.pt"
    deadline = time.monotonic() + 120
    while not checkpoint.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=60)
    assert checkpoint.exists() and not (tmp_path / "killed" / "metrics.json").exists()
    resumed = _aac_run(tmp_path, "resume=killed")
    assert resumed.returncode == 0, resumed.stderr
    whole = _aac_run(tmp_path, *overrides, "hydra.run.dir=whole")
    assert whole.returncode == 0, whole.stderr
    _same_run(aac.load_run(tmp_path / "killed"), aac.load_run(tmp_path / "whole"))


def test_a_resume_goes_on_under_the_config_it_was_checkpointed_under_and_puts_it_back(tmp_path, caplog):
    """A run refused the folder writes its .hydra/ before it can tell, and the running run, killed, never put its
    own back: the resume went on under the refused run's gains, without a word."""
    overrides = ("t_final=3", "output.figures=false", "output.tensorboard=false")
    uninterrupted = aac.run(aac.build(aac.compose(*overrides)))
    aac.run(aac.build(aac.compose(*overrides)), tmp_path, progress=_StopAt(1.5))
    recorded = tmp_path / ".hydra" / "config.yaml"
    own = recorded.read_text()
    OmegaConf.save(aac.compose(*overrides, "critic.gamma_c=50"), recorded)  # what the refused run recorded
    resumed = aac.resume(tmp_path)
    resumed.metrics.pop("resumed_from_t")
    _same_run(resumed, uninterrupted)
    assert OmegaConf.to_container(OmegaConf.load(recorded)) == OmegaConf.to_container(OmegaConf.create(own))
    assert any("not the config the run was checkpointed under" in record.getMessage() for record in caplog.records)


def test_a_resume_interrupted_as_it_writes_leaves_no_output_of_its_earlier_part(tmp_path, monkeypatch):
    """The earlier part's trajectory.npz and figures had stayed beside the later part's metrics.json."""
    from aac_torch import runner  # noqa: PLC0415

    overrides = ("t_final=2", "output.tensorboard=false")
    aac.run(aac.build(aac.compose(*overrides)), tmp_path, progress=_StopAt(1.0))
    assert (tmp_path / "trajectory.npz").is_file() and (tmp_path / "figures").is_dir()
    monkeypatch.setattr(runner, "_write_outputs", _interrupted)
    resumed = aac.resume(tmp_path)
    assert resumed.metrics["status"] == "interrupted" and resumed.metrics["t_final"] == pytest.approx(2.0)
    assert not (tmp_path / "trajectory.npz").exists() and not (tmp_path / "figures").exists()
    monkeypatch.undo()
    again = aac.resume(tmp_path)  # from the end's checkpoint: every output written
    assert again.metrics["status"] == "ok" and aac.load_run(tmp_path).trajectory["t"][-1] == pytest.approx(2.0)


def test_with_checkpoint_every_the_end_s_checkpoint_stays_until_the_outputs_are_written(tmp_path, monkeypatch):
    """A run killed while it wrote its outputs (the J* solve, a big trajectory.npz) had no checkpoint left, and a
    metrics.json that said it ended: nothing to resume, and no trajectory."""
    from aac_torch.outputs import records  # noqa: PLC0415

    overrides = ("t_final=2", "output.checkpoint_every=0.5", "output.figures=false", "output.tensorboard=false")
    seen = []

    def killed(path, samples, *_):  # what a kill -9 here leaves: the folder as it is at this moment
        seen.append(sorted(entry.name for entry in tmp_path.iterdir()))
        raise SystemExit("killed")

    monkeypatch.setattr(records, "write_trajectory", killed)
    monkeypatch.setattr("aac_torch.runner.write_trajectory", killed)
    with pytest.raises(SystemExit):
        aac.run(aac.build(aac.compose(*overrides)), tmp_path)
    assert "checkpoint.pt" in seen[0], seen
    monkeypatch.undo()
    resumed = aac.resume(tmp_path)
    assert resumed.metrics["status"] == "ok" and resumed.metrics["resumed_from_t"] == pytest.approx(2.0)
    assert (tmp_path / "trajectory.npz").is_file() and not (tmp_path / "checkpoint.pt").exists()


def test_a_ctrl_c_while_a_checkpoint_is_written_interrupts_the_run(tmp_path, monkeypatch):
    """torch.save turns a KeyboardInterrupt raised in its writer into a RuntimeError; the saver took that for a failed
    write (a warning) and the run went on, its Ctrl-C lost. A failed write without an interrupt stays a warning."""
    from aac_torch import checkpoint as checkpoint_module  # noqa: PLC0415
    from aac_torch import interrupts  # noqa: PLC0415
    from aac_torch.outputs.best_effort import CheckpointSaver  # noqa: PLC0415

    experiment = aac.build(aac.compose("t_final=1", "output.progress=false"))
    saved = []
    simulate(experiment.system, experiment.x0, 0.3, experiment.dt_sample, experiment.solver,
             checkpoint_every=0.1, on_checkpoint=saved.append)
    real_open = open

    class Interrupted:  # the file torch.save writes into; a Ctrl-C arrives at its second write
        def __init__(self, path, mode, signal_at=2):  # signal_at=0: none
            self.file, self.writes, self.signal_at = real_open(path, mode), 0, signal_at

        def write(self, data):
            self.writes += 1
            if self.writes == self.signal_at:
                interrupts._interrupt(signal.SIGINT, None)  # what the run's handler does: record it, raise
            return self.file.write(data)

        def __getattr__(self, name):
            return getattr(self.file, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.file.close()

    monkeypatch.setattr(interrupts, "_ARRIVED", [])
    monkeypatch.setattr(checkpoint_module, "open", Interrupted, raising=False)
    saver = CheckpointSaver(tmp_path / "checkpoint.pt")
    with pytest.raises(KeyboardInterrupt):
        saver(saved[-1])
    assert not saver.failure and not list(tmp_path.iterdir())
    monkeypatch.setattr(interrupts, "_ARRIVED", [])
    monkeypatch.setattr(checkpoint_module, "open", lambda path, mode: Interrupted(path, mode, signal_at=0))
    monkeypatch.setattr(checkpoint_module.torch, "save", lambda *args: (_ for _ in ()).throw(RuntimeError("disk")))
    assert saver(saved[-1]) is False and saver.failure.endswith("could not be written: RuntimeError: disk")


@pytest.mark.parametrize("dt_sample, shift, expected", [
    (0.05, 0.0, "samples every dt_sample = 0.05 s"),  # a finer grid: 0.05 had been missing from the samples
    (0.2, 0.0, "samples every dt_sample = 0.2 s"),  # a coarser one: 0.1 had stayed among them
    (0.1, 0.5, "runs that started at this x0"),  # the samples had started at the checkpoint's x0
])
def test_a_checkpoint_of_another_grid_or_start_is_refused(dt_sample, shift, expected):
    experiment = aac.build(aac.compose("t_final=0.4", "dt_sample=0.1", "output.progress=false"))
    saved = []
    simulate(experiment.system, experiment.x0, 0.4, 0.1, checkpoint_every=0.1, on_checkpoint=saved.append)
    with pytest.raises(aac.ConfigError, match=f"^resume: expected a checkpoint of {expected}"):
        simulate(experiment.system, experiment.x0 + shift, 0.4, dt_sample, resume=saved[1])
    resumed = simulate(experiment.system, experiment.x0, 0.4, 0.1, resume=saved[1])  # its own grid and start
    assert torch.allclose(resumed.samples["t"], torch.arange(5, dtype=torch.float64) * 0.1)
