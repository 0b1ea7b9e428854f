"""The examples run as documented, from a copy outside the repository, through the real CLI."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _aac_run() -> list[str]:
    """The aac-run script of this interpreter's environment (or the module, where no script was installed)."""
    script = Path(sys.executable).parent / "aac-run"
    return [str(script)] if script.exists() else [sys.executable, "-m", "aac_torch"]


def test_own_plant_example_runs_outside_the_package(tmp_path):
    folder = tmp_path / "own_plant"
    shutil.copytree(EXAMPLES / "own_plant", folder, ignore=shutil.ignore_patterns("runs", "__pycache__"))
    # the documented command: PYTHONPATH=. aac-run --config-dir conf experiment=lever
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [".", os.environ.get("PYTHONPATH")]))}
    process = subprocess.run([*_aac_run(), "--config-dir", "conf", "experiment=lever", "output.figures=false"],
                             cwd=folder, env=env, capture_output=True, text=True, timeout=300)
    assert process.returncode == 0, process.stderr
    assert process.stdout.startswith("status ok"), process.stdout
    (run_dir,) = [p.parent for p in (folder / "runs").glob("*/*/.hydra")]
    config = (run_dir / ".hydra" / "config.yaml").read_text()
    assert "my_plant.LeverStage" in config and "my_plant.soft_cost" in config
    trajectory = np.load(run_dir / "trajectory.npz")
    assert trajectory["x"].shape[-1] == 2 and trajectory["theta_hat"].shape[-1] == 2
    # regulated toward the origin, and the gains a = 1.5, b = 0.8 of conf/plant/lever.yaml learned
    assert np.linalg.norm(trajectory["x"][0, -1]) < 0.1 * np.linalg.norm(trajectory["x"][0, 0])
    np.testing.assert_allclose(trajectory["theta_hat"][0, -1], [1.5, 0.8], rtol=0.01)


def test_own_plant_needs_its_folder_on_the_path(tmp_path):
    """Without PYTHONPATH the _target_ cannot be imported: a one-line config error naming the key, exit 2."""
    if _aac_run()[0] == sys.executable:
        pytest.skip("python -m puts the working folder on sys.path; only the aac-run script shows this")
    folder = tmp_path / "own_plant"
    shutil.copytree(EXAMPLES / "own_plant", folder, ignore=shutil.ignore_patterns("runs", "__pycache__"))
    env = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    process = subprocess.run([*_aac_run(), "--config-dir", "conf", "experiment=lever"], cwd=folder, env=env,
                             capture_output=True, text=True, timeout=300)
    assert process.returncode == 2
    lines = [line for line in process.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "plant._target_: expected an importable _target_" in lines[0], process.stderr
