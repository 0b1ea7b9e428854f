"""Each phase of a run timed: metrics.json's ``timings`` and ``aac-run --timings`` (aac_torch/timings.py)."""

import json
import time

import pytest

import aac_torch as aac
from aac_torch.timings import PHASES, Timings, table

RUN_PHASES = {"simulate", "metrics", "writing", "total"}  # a library run's, outputs off


def test_phases_add_up_in_order_and_count_a_block_that_raised():
    timings = Timings(started=time.perf_counter() - 1.0)
    timings.add("figures", 0.25)
    with pytest.raises(RuntimeError), timings.phase("simulate"):
        raise RuntimeError("boom")
    timings.timed("figures", lambda: None)()
    timings.add("figures", 0.25)
    timings.add("other", -1.0)  # never negative
    mapped = timings.mapping()
    assert list(mapped) == ["simulate", "figures", "other", "total"]
    assert mapped["figures"] == pytest.approx(0.5, abs=1e-3) and mapped["other"] == 0.0
    assert mapped["total"] >= 1.0


def test_the_table_has_a_line_per_phase_with_its_share():
    text = table({"import": 1.0, "figures": 0.5, "total": 2.0})
    lines = text.splitlines()
    assert lines[0] == "timings (s):" and len(lines) == 4
    assert lines[1].split() == ["import", "1.000", "50.0", "%"] and lines[3].split() == ["total", "2.000"]


def test_a_library_run_times_its_phases_and_writes_them_to_metrics_json(tmp_path):
    cfg = aac.compose("t_final=0.05", "output.figures=false", "output.tensorboard=false")
    result = aac.run(aac.build(cfg), tmp_path)
    timings = result.metrics["timings"]
    assert RUN_PHASES <= set(timings) and set(timings) - {"total"} <= set(PHASES)
    assert all(seconds >= 0 for seconds in timings.values())
    assert sum(seconds for name, seconds in timings.items() if name != "total") <= timings["total"] + 1e-3
    assert json.loads((tmp_path / "metrics.json").read_text())["timings"] == timings
    assert result.metrics["wall_time_s"] > 0  # kept as it was
    memory = aac.run(aac.build(cfg)).metrics["timings"]  # no folder: nothing written, the same phases less writing
    assert set(memory) == RUN_PHASES - {"writing"}


def test_aac_run_timings_prints_the_table_to_stderr_and_hydra_never_sees_the_flag(aac_cli):
    run = aac_cli("t_final=0.05", "output.figures=false", "output.tensorboard=false", "--timings")
    assert run.returncode == 0, run.stderr
    timings = run.metrics()["timings"]
    assert {"compose", "build", "simulate", "total"} <= set(timings)
    table_lines = run.stderr[run.stderr.index("timings (s):"):].splitlines()
    assert [line.split()[0] for line in table_lines[1:]] == list(timings)
    assert "--timings" not in (run.run_dir() / ".hydra" / "overrides.yaml").read_text()


def test_without_the_flag_no_table_is_printed(aac_cli):
    run = aac_cli("t_final=0.05", "output.figures=false", "output.tensorboard=false")
    assert run.returncode == 0, run.stderr
    assert "timings (s):" not in run.stderr and "timings" in run.metrics()
