import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parent.parent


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
