import json
import logging
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from hydra.core.hydra_config import HydraConfig

REPO = Path(__file__).resolve().parent.parent


_OPTIMISED_WORKERS = "AAC_TESTS_OPTIMISED_WORKERS"  # set with PYTHONOPTIMIZE by the controller, for its workers only


def pytest_configure(config):
    """``python -O -m pytest``: the xdist workers run optimised too. They start as plain ``python`` and inherit the
    environment, so the controller sets PYTHONOPTIMIZE for them; each worker then takes it out again, so that the
    ``aac-run`` processes its tests start are what they are in a run on one process (Hydra's Optuna sweeper fails to
    parse its search space under -O)."""
    if os.environ.pop(_OPTIMISED_WORKERS, None):  # a worker, started optimised
        os.environ.pop("PYTHONOPTIMIZE", None)
    elif sys.flags.optimize and getattr(config.option, "numprocesses", None) and "PYTHONOPTIMIZE" not in os.environ:
        os.environ["PYTHONOPTIMIZE"] = str(sys.flags.optimize)
        os.environ[_OPTIMISED_WORKERS] = "1"


def pytest_xdist_auto_num_workers(config):
    """``-n auto`` (pyproject.toml): a worker per core, at most eight, as each worker imports torch and the suite's
    longest tests (a minute each) bound it beyond a few workers anyway."""
    return max(1, min(os.cpu_count() or 1, 8))


@pytest.fixture(autouse=True)
def float64():
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(previous)


class CliRun:
    def __init__(self, process: subprocess.CompletedProcess, cwd: Path):
        self.returncode, self.stdout, self.stderr, self.cwd = process.returncode, process.stdout, process.stderr, cwd

    def run_dir(self) -> Path:
        found = sorted(p.parent for p in (self.cwd / "runs").glob("*/*/.hydra"))
        assert found, f"no run folder under {self.cwd / 'runs'}\n{self.stdout}\n{self.stderr}"
        return found[-1]

    def config_error_line(self) -> str:
        """The one non-empty stderr line of a config error, after checking exit code 2 and that no traceback shows."""
        assert self.returncode == 2, self.stdout + self.stderr
        assert "Traceback" not in self.stdout + self.stderr
        lines = [line for line in self.stderr.splitlines() if line.strip()]
        assert len(lines) == 1, self.stderr
        return lines[0]

    def metrics(self) -> dict:
        return json.loads((self.run_dir() / "metrics.json").read_text())


@pytest.fixture
def aac_run(tmp_path):
    """Run ``python -m aac_torch`` with overrides in a fresh folder; returns a CliRun."""

    def run(*overrides: str, timeout: float = 600) -> CliRun:
        process = subprocess.run([sys.executable, "-m", "aac_torch", *overrides], cwd=tmp_path, capture_output=True,
                                 text=True, timeout=timeout)
        return CliRun(process, tmp_path)

    return run


@pytest.fixture
def aac_cli(tmp_path, monkeypatch, capsys):
    """The CLI's own code in this process (``aac_torch.cli.main`` with sys.argv), for the many cases that end before
    a run: a config error costs no interpreter start and imports (about 3 s each). Returns a CliRun; the root
    logger, which Hydra configures for each job, is put back after."""
    from aac_torch import cli  # noqa: PLC0415 - the CLI's imports, once

    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)

    def run(*overrides: str) -> CliRun:
        monkeypatch.setattr(sys, "argv", ["aac-run", *overrides])
        try:
            cli.main()
            code = 0
        except SystemExit as exit_:
            code = exit_.code if isinstance(exit_.code, int) else 1
        finally:
            for handler in root.handlers[:]:
                if handler not in handlers:
                    root.removeHandler(handler)
                    handler.close()
            root.setLevel(level)
            # Hydra's config of the run, which --cfg leaves set (a job clears it): a later library run of this
            # worker would read its group choices as its own (outputs.tensorboard.group_choices)
            HydraConfig.instance().cfg = None
        captured = capsys.readouterr()
        return CliRun(SimpleNamespace(returncode=code, stdout=captured.out, stderr=captured.err), tmp_path)

    yield run
    os.environ.pop("HYDRA_FULL_ERROR", None)
