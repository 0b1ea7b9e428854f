"""docs/tutorial.py runs as a plain script: both bases regulate its plant, the figure is written, and the config
route reproduces the run built by hand."""

import os
import re
import subprocess
import sys
from pathlib import Path

TUTORIAL = Path(__file__).resolve().parent.parent / "docs" / "tutorial.py"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _fields(line: str) -> dict[str, str]:
    return dict(item.split("=", 1) for item in line.split())


def test_tutorial_runs_as_a_script(tmp_path):
    output = tmp_path / "figures"
    env = {**os.environ, "AAC_TUTORIAL_OUTPUT": str(output), "MPLBACKEND": "Agg"}
    process = subprocess.run([sys.executable, str(TUTORIAL)], cwd=tmp_path, env=env, capture_output=True, text=True,
                             timeout=300)
    assert process.returncode == 0, process.stderr[-3000:]

    figure = output / "tutorial_bases.png"
    assert figure.is_file(), process.stdout
    content = figure.read_bytes()
    assert content.startswith(PNG_SIGNATURE) and len(content) > 1000

    runs = {}
    for line in process.stdout.splitlines():
        if line.startswith("basis="):
            fields = _fields(line)
            runs[fields["basis"]] = fields
    assert set(runs) == {"polynomial", "rbf"}, process.stdout
    for name, fields in runs.items():
        assert fields["status"] == "ok", (name, fields)
        initial, final = float(fields["initial_state_error"]), float(fields["final_state_error"])
        assert final < 0.1 * initial, (name, fields)
        theta_hat = [float(v) for v in fields["theta_hat"].split(",")]
        assert all(abs(est - true) < 0.01 * true for est, true in zip(theta_hat, (2.0, 0.7))), (name, fields)

    (config_line,) = [line for line in process.stdout.splitlines() if line.startswith("config_route ")]
    fields = _fields(config_line.removeprefix("config_route "))
    assert fields["status"] == "ok", config_line
    assert float(fields["difference_from_by_hand"]) < 1e-6, config_line
    assert re.search(r"^figure: .*tutorial_bases\.png$", process.stdout, re.M)
