"""A run folder describes one run: one run at a time writes it (a second run or a resume of another process is
refused while it does), and a run started afresh in a folder replaces what an earlier run left there."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

import aac_torch as aac
from aac_torch.run_dir import FolderInUse, written_by_this_run
from processes import default_sigint

IN_USE = "expected a folder that no other run is writing now (one is: wait for it, or give another folder)"


def _cli(cwd, *arguments):
    return subprocess.run([sys.executable, "-m", "aac_torch", *arguments], cwd=cwd, capture_output=True, text=True,
                          timeout=120)


@pytest.mark.slow
def test_a_second_run_or_a_resume_is_refused_while_a_run_writes_the_folder_and_its_record_stays(tmp_path):
    """Two runs at once in one folder left it mixed (one's metrics.json, the other's .hydra/ record) or one's files
    half written; a resume of a run still going integrated beside it. Now each is one line and exit 2, writes
    nothing there, and the record its Hydra overwrote is the running run's again when that run ends."""
    first = subprocess.Popen([sys.executable, "-m", "aac_torch", "t_final=5000", "output.checkpoint_every=1",
                              "output.figures=false", "hydra.run.dir=run"], cwd=tmp_path, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, preexec_fn=default_sigint)
    try:
        deadline = time.monotonic() + 90
        while not (tmp_path / "run" / "checkpoint.pt").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert (tmp_path / "run" / "checkpoint.pt").exists()
        second = _cli(tmp_path, "t_final=1", "seed=1", "hydra.run.dir=run")
        resumed = _cli(tmp_path, "resume=run")
        assert first.poll() is None, "the first run ended before the others asked for its folder"
    finally:
        first.send_signal(signal.SIGINT)
        first.wait(timeout=60)
    assert second.returncode == 2 and second.stderr.strip().splitlines() == [
        f"aac-run: config error: hydra.run.dir: {IN_USE}, got '{tmp_path / 'run'}'"]
    assert resumed.returncode == 2 and resumed.stderr.strip().splitlines() == [
        f"aac-run: config error: resume: {IN_USE}, got 'run'"]
    assert first.returncode == 130
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["status"] == "interrupted" and metrics["t_final"] < 5000  # the first run's, and no other's
    assert yaml.safe_load((tmp_path / "run" / ".hydra" / "overrides.yaml").read_text()) == [
        "t_final=5000", "output.checkpoint_every=1", "output.figures=false"]


def test_a_folder_held_by_a_run_refuses_a_library_run_before_it_writes_anything(tmp_path):
    folder = tmp_path / "run"
    experiment = aac.build(aac.compose("t_final=0.3", "output.figures=false", "output.tensorboard=false"))
    with written_by_this_run(folder):
        with pytest.raises(FolderInUse, match=f"^output_dir: {IN_USE.replace('(', '[(]').replace(')', '[)]')}"):
            aac.run(experiment, folder)
        assert list(folder.iterdir()) == []
    assert aac.run(experiment, folder).metrics["status"] == "ok"  # released with the block


def test_a_run_started_afresh_in_a_folder_replaces_what_an_earlier_run_left_there(tmp_path, caplog):
    """The earlier run's figures, policy.npz and TensorBoard events had stayed beside the new run's metrics (which
    said evaluate disabled), and its figures went into the new run's events."""
    common = ("t_final=0.5", "output.progress=false")
    aac.run(aac.build(aac.compose(*common, "evaluate.enabled=true")), tmp_path)
    assert {"figures", "policy.npz", "tb"} <= {path.name for path in tmp_path.iterdir()}
    result = aac.run(aac.build(aac.compose(*common, "basis=rbf", "output.figures=false")), tmp_path)
    assert {path.name for path in tmp_path.iterdir()} == {".hydra", "metrics.json", "trajectory.npz", "tb"}
    assert json.loads((tmp_path / "metrics.json").read_text())["cost"] == result.metrics["cost"]
    np.testing.assert_array_equal(np.load(tmp_path / "trajectory.npz")["x"], result.trajectory["x"])
    assert len(list((tmp_path / "tb").glob("events.out.tfevents.*"))) == 1  # the new run's events alone
    assert any("held the outputs of an earlier run" in record.message for record in caplog.records)
