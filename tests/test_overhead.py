"""What a run costs besides its simulation: the launcher's quick exit, the imports a single run does not pay, and
benchmarks/overhead.py's report (issue 15, per-run overhead)."""

import subprocess
import sys
from pathlib import Path

import pytest

from aac_torch import launch

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("arguments, env, allowed", [
    (["t_final=1"], {}, True), (["-m", "seed=0,1"], {}, False), (["seed=0,1", "--multirun"], {}, False),
    (["t_final=1"], {"AAC_FULL_EXIT": "1"}, False)])
def test_the_quick_exit_is_for_a_single_run_unless_a_sweep_ran_jobs_here(monkeypatch, arguments, env, allowed):
    from aac_torch import cli  # noqa: PLC0415 - the app's side

    for key, value in env.items():
        monkeypatch.setenv(key, value)
    monkeypatch.setattr(cli, "_JOBS_STARTED", [])  # no job in this process
    monkeypatch.delitem(sys.modules, "aac_torch.sweep_launch", raising=False)  # no batched launch either
    assert launch._quick_exit_allowed(arguments) is allowed


@pytest.mark.parametrize("jobs, launches, allowed", [
    ([], [], False), ([True], [], True), ([True, True], [True], True), ([True, False], [], False),
    ([], [True], True), ([], [True, True], True), ([True], [True, False], False)])
def test_a_sweep_exits_at_once_only_where_every_job_ran_here_under_the_basic_sweeper(monkeypatch, jobs, launches,
                                                                                     allowed):
    """``jobs``: per job of this process, whether its launcher runs jobs here (Hydra's basic one or the batched
    one) and its sweeper is Hydra's basic one; ``launches``: per batched launch, whether it ran its jobs here (a
    submitit executor's jobs run elsewhere, and are not this process's jobs)."""
    from aac_torch import cli, sweep_launch  # noqa: PLC0415 - the app's and the batched launcher's side

    monkeypatch.setattr(cli, "_JOBS_STARTED", jobs)
    monkeypatch.setattr(sweep_launch, "_launched_here", launches)
    assert launch._quick_exit_allowed(["-m", "seed=0,1"]) is allowed
    monkeypatch.setenv("AAC_FULL_EXIT", "1")
    assert not launch._quick_exit_allowed(["-m", "seed=0,1"])


@pytest.mark.parametrize("launcher, quick", [("batched", True), ("basic", True), ("joblib", False)])
def test_a_sweep_run_here_skips_the_interpreter_s_exit_with_every_job_written(tmp_path, launcher, quick):
    """The exit handlers (atexit) run only where the process ends the slow way, as a sweep whose jobs ran in
    joblib's workers does; every job's outputs and the sweep's log are there either way."""
    marker = tmp_path / "exited the slow way"
    script = ("import atexit, pathlib, sys\n"
              f"atexit.register(pathlib.Path({str(marker)!r}).touch)\n"
              "from aac_torch.launch import main\n"
              "sys.argv[0] = 'aac-run'\n"
              "main()\n")
    arguments = ["-m", f"hydra/launcher={launcher}", "seed=0,1", "t_final=0.05", "output.figures=false",
                 "output.tensorboard=false", f"hydra.sweep.dir={tmp_path / 'sweep'}"]
    process = subprocess.run([sys.executable, "-c", script, *arguments], cwd=tmp_path, capture_output=True,
                             text=True, timeout=300)
    assert process.returncode == 0, process.stderr[-2000:]
    assert marker.exists() is not quick
    jobs = sorted((tmp_path / "sweep").glob("*seed=*"))
    assert len(jobs) == 2
    for job in jobs:
        assert '"status": "ok"' in (job / "metrics.json").read_text()
        assert "status ok" in (job / "cli.log").read_text()


def test_the_quick_exit_is_not_taken_under_a_profiler(monkeypatch):
    monkeypatch.setattr(sys, "getprofile", lambda: object())
    assert not launch._quick_exit_allowed(["t_final=1"])


def test_the_quick_exit_keeps_the_status_and_flushes_what_was_printed(tmp_path):
    script = ("import logging, sys; from aac_torch import launch\n"
              "logging.basicConfig(filename=sys.argv[1], level=logging.INFO)\n"
              "print('summary line', end=''); logging.getLogger('x').info('logged'); launch._quick_exit(3)\n")
    log = tmp_path / "cli.log"
    process = subprocess.run([sys.executable, "-c", script, str(log)], capture_output=True, text=True, timeout=60)
    assert process.returncode == 3 and process.stdout == "summary line"
    assert "logged" in log.read_text()
    message = subprocess.run([sys.executable, "-c", "from aac_torch import launch; launch._quick_exit('no')"],
                             capture_output=True, text=True, timeout=60)
    assert message.returncode == 1 and message.stderr.strip() == "no"  # a message goes to sys.exit as it was


UNNEEDED = ("scipy", "matplotlib", "tensorboard", "torch.utils.tensorboard", "optuna", "joblib", "submitit")


def test_a_run_without_figures_or_tensorboard_imports_none_of_them(tmp_path):
    """The imports a run does not need are not paid: SciPy (torchdiffeq's scipy_solver only), matplotlib, TensorBoard
    and the sweep plugins."""
    script = ("import sys, aac_torch as aac, aac_torch.cli\n"
              "cfg = aac.compose('t_final=0.02', 'output.figures=false', 'output.tensorboard=false')\n"
              f"aac.run(aac.build(cfg), {str(tmp_path)!r})\n"
              f"print(sorted(name for name in sys.modules if name.split('.')[0] in {UNNEEDED!r} "
              f"or name.startswith('torch.utils.tensorboard')))\n")
    process = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert process.returncode == 0, process.stderr
    assert process.stdout.strip() == "[]"


def test_torchdiffeq_s_scipy_solver_still_works_and_imports_scipy_when_used():
    script = ("import sys, torch\nfrom aac_torch.torchdiffeq_lazy import SOLVERS, odeint\n"
              "assert 'scipy.integrate' not in sys.modules and 'dopri5' in SOLVERS\n"
              "y = odeint(lambda t, y: -y, torch.ones(1, dtype=torch.float64), torch.tensor([0.0, 1.0], "
              "dtype=torch.float64), method='scipy_solver', options={'solver': 'RK45'}, rtol=1e-8, atol=1e-10)\n"
              "print(round(float(y[-1]), 6), 'scipy.integrate' in sys.modules)\n")
    process = subprocess.run([sys.executable, "-W", "ignore", "-c", script], capture_output=True, text=True,
                             timeout=120)
    assert process.returncode == 0, process.stderr
    assert process.stdout.split() == ["0.367879", "True"]


@pytest.mark.parametrize("arguments, once", [
    (["t_final=1", "seed=3"], True), ([], True), (["-m", "seed=0,1"], True), (["hydra.mode=MULTIRUN"], False),
    (["--config-dir", "mine"], False), (["-cd=mine"], False), (["--config-name", "other"], False)])
def test_a_run_or_sweep_is_composed_once_unless_the_command_line_may_set_the_mode(arguments, once):
    from aac_torch.cli import single_composition

    assert single_composition(arguments) is once


def test_no_packaged_config_sets_hydra_mode_or_a_sweep_subdir_of_its_own():
    """What lets a single run skip Hydra's first composition (aac_torch/cli.py, single_composition), and a sweep the
    composition of its subdir's check (cli._check_job_folders) where the command line sets no subdir: every
    packaged subdir is of hydra.job.num."""
    import yaml

    def holds(node, path) -> bool:
        for part in path:
            if not isinstance(node, dict) or part not in node:
                return False
            node = node[part]
        return True

    def sets(node, path) -> bool:  # at any depth (a config of a group may nest its hydra node)
        return isinstance(node, dict) and (holds(node, path) or any(sets(value, path) for value in node.values()))

    files = sorted((REPO / "conf").rglob("*.yaml"))
    assert files
    assert [path for path in files if sets(yaml.safe_load(path.read_text()), ("hydra", "mode"))] == []
    subdirs = {path.name: yaml.safe_load(path.read_text())["hydra"]["sweep"]["subdir"] for path in files
               if sets(yaml.safe_load(path.read_text()), ("hydra", "sweep", "subdir"))}
    assert "config.yaml" in subdirs and all("${hydra.job.num}" in subdir for subdir in subdirs.values()), subdirs


def test_a_run_or_sweep_composes_its_config_once_and_hydra_mode_on_the_command_line_still_sweeps(aac_cli, monkeypatch):
    from hydra._internal.hydra import Hydra

    composed = []
    original = Hydra.compose_config
    monkeypatch.setattr(Hydra, "compose_config", lambda self, *args, **kwargs: composed.append(kwargs.get(
        "run_mode")) or original(self, *args, **kwargs))
    quick = ("t_final=0.02", "output.figures=false", "output.tensorboard=false")
    run = aac_cli(*quick)
    assert run.returncode == 0, run.stderr
    assert len(composed) == 1
    assert Hydra.get_mode is not None and "lambda" not in Hydra.get_mode.__qualname__  # put back
    # each sweep its own folder: two sweeps started within one second share the default, named by the second
    swept = aac_cli(*quick, "-m", "seed=0,1", "hydra.sweep.dir=runs/multirun/first")
    assert swept.returncode == 0, swept.stderr
    assert len(composed) == 2  # the sweep's config, once: its jobs' come from the launcher's config loader
    swept = aac_cli(*quick, "hydra.mode=MULTIRUN", "seed=0,1", "hydra.sweep.dir=runs/multirun/second")
    assert swept.returncode == 0, swept.stderr
    for sweep in ("first", "second"):  # both swept: two jobs each
        assert len(list((swept.cwd / "runs" / "multirun" / sweep).glob("*/metrics.json"))) == 2, sweep


def test_the_event_records_checksums_are_tensorboard_s_own(tmp_path):
    import os

    from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import masked_crc32c as reference
    from tensorboard.summary.writer import record_writer

    from aac_torch.outputs import crc32c
    from aac_torch.outputs.tensorboard import TensorBoardLogger

    assert crc32c.crc32c(b"123456789") == 0xE3069283  # the standard check value of CRC-32C
    for size in [*range(0, 600, 7), 255, 256, 257, 511, 512, 4096, 70001]:
        data = os.urandom(size)
        assert crc32c.masked_crc32c(data) == reference(data), size
    TensorBoardLogger(tmp_path / "tb").close()
    assert record_writer.masked_crc32c is crc32c.masked_crc32c


def test_a_chunk_s_records_are_protobuf_s_events_with_tensorboard_s_checksums():
    import os
    import struct

    import numpy as np
    from tensorboard.compat.proto.event_pb2 import Event
    from tensorboard.compat.proto.summary_pb2 import Summary
    from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import masked_crc32c as reference

    from aac_torch.outputs import crc32c
    from aac_torch.outputs.tensorboard import records, scalar_records

    def unframed(framed: bytes) -> list[bytes]:
        events, at = [], 0
        while at < len(framed):
            length, = struct.unpack("<Q", framed[at:at + 8])
            data = framed[at + 12:at + 12 + length]
            assert struct.unpack("<II", framed[at + 8:at + 12] + framed[at + 12 + length:at + 16 + length]) \
                == (reference(framed[at:at + 8]), reference(data))
            events.append(data)
            at += 16 + length
        return events

    tags = ["state/x/psi", "a" * 130, "cost/J/median", "é/ü"]  # a tag whose length takes two varint bytes
    values = np.array([[0.1, -0.0, 1e300, float("nan")], [3.4e38 * 1.0000001, -float("inf"), 1e-50, 2.5],
                       [1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0], [-1.0, -2.0, -3.0, -4.0]])
    steps = [0, 127, 128, 20000, 2 ** 35]  # varints of 0 (no field), 1, 2, 3 and 6 bytes
    framed = scalar_records(tags, values, steps, 1797348498.25)
    for record, row, step in zip(framed, values.tolist(), steps, strict=True):
        expected = Event(wall_time=1797348498.25, step=step,
                         summary=Summary(value=[Summary.Value(tag=tag, simple_value=v) for tag, v in zip(tags, row)]))
        assert unframed(record) == [expected.SerializeToString()]
    events = [b"", os.urandom(1000)]
    assert unframed(records(events)) == events
    rows = np.tile(np.frombuffer(os.urandom(1800), dtype=np.uint8), (4, 1))
    columns = np.array([0, 5, 255, 256, 1000, 1799])
    rows[1:, columns] = np.frombuffer(os.urandom(3 * len(columns)), dtype=np.uint8).reshape(3, -1)
    assert crc32c.crc32c_rows(rows, columns).tolist() == [crc32c.crc32c(row.tobytes()) for row in rows]


def test_the_overhead_benchmark_reports_medians_and_the_outputs_ratio():
    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        import overhead
    finally:
        sys.path.remove(str(REPO / "benchmarks"))
    runs = [{"end_to_end": wall, "wall_time_s": 0.1,
             "timings": {"import": 1.0, "simulate": 0.5, "tensorboard": 0.1, "figures": figures, "total": wall - 0.1}}
            for wall, figures in [(3.0, 0.4), (2.0, 0.9), (4.0, 0.4)]]
    summary = overhead.summary(runs)
    assert summary["end_to_end"] == 3.0 and summary["outside"] == pytest.approx(0.1)
    assert summary["figures"] == 0.4 and summary["outputs / simulate"] == pytest.approx(1.0)
    old = overhead.summary([{"end_to_end": 5.0, "timings": {}, "wall_time_s": 0.1}])  # a tree before the timings
    assert old == {"end_to_end": 5.0}
    text = overhead.report({("aac-run", "this tree"): runs, ("aac-run", "main"): runs[:1]})
    assert "| end_to_end | 3.000 | 3.000 |" in text and "| figures | 0.400 | 0.400 |" in text


def test_a_run_s_figures_are_drawn_by_a_process_that_imported_matplotlib_while_it_integrated(tmp_path):
    """The run's own process never imports matplotlib where it can fork (aac_torch.forked): the figures' process,
    forked before the integration, imports it meanwhile and draws them."""
    script = ("import sys, aac_torch as aac; from aac_torch import forked\n"
              "aac.run(aac.build(aac.compose('t_final=0.2', 'output.tensorboard=false')), output_dir=sys.argv[1])\n"
              "print(forked.usable_processes(2) > 1, 'matplotlib' in sys.modules)\n")
    process = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True,
                             timeout=300)
    assert process.returncode == 0, process.stderr[-2000:]
    forks, imported = process.stdout.split()
    assert imported == ("False" if forks == "True" else "True")
    assert {path.stem for path in (tmp_path / "figures").glob("*.png")} >= {"fig_regulation", "fig_learning"}
