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
def test_the_quick_exit_is_for_a_single_run_only(monkeypatch, arguments, env, allowed):
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    assert launch._quick_exit_allowed(arguments) is allowed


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
