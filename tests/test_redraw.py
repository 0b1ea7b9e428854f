"""output.figures: auto (a run of its own draws its figures, a sweep's jobs none) and aac-figures / aac.draw_figures,
which draw a finished run's figures from its folder: the same files, pixel for pixel, as the run would have drawn."""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

import aac_torch as aac
from aac_torch import redraw

QUICK = ("t_final=0.3", "output.progress=false")
needs_casadi = pytest.mark.skipif(importlib.util.find_spec("casadi") is None, reason="needs aac_torch[optimal]")


def _pngs(folder: Path) -> dict[str, np.ndarray]:
    return {path.name: matplotlib.image.imread(path) for path in sorted((folder / "figures").glob("*.png"))}


def _assert_same_pixels(drawn: Path, reference: Path) -> None:
    expected, got = _pngs(reference), _pngs(drawn)
    assert expected and got.keys() == expected.keys()
    for name, image in expected.items():
        assert got[name].shape == image.shape and np.array_equal(got[name], image), name


def _image_tags(tb: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: PLC0415

    tags = set()
    for events in tb.glob("events.out.tfevents.*"):
        accumulator = EventAccumulator(str(events), size_guidance={"images": 0})
        accumulator.Reload()
        tags |= set(accumulator.Tags()["images"])
    return tags


def _sweep(cwd: Path, *overrides: str) -> tuple[subprocess.CompletedProcess, list[Path]]:
    process = subprocess.run([sys.executable, "-m", "aac_torch", "-m", "critic.gamma_c=5,10", *QUICK, *overrides],
                             cwd=cwd, capture_output=True, text=True, timeout=600)
    assert process.returncode == 0, process.stderr
    jobs = sorted(path.parent for path in (cwd / "runs" / "multirun").glob("*/*/metrics.json"))
    assert len(jobs) == 2, process.stderr
    return process, jobs


@pytest.mark.parametrize("launcher", ["basic", "batched"])
def test_a_sweeps_jobs_draw_no_figures_by_default_and_aac_figures_draws_those_the_jobs_would_have(tmp_path, launcher):
    (tmp_path / "auto").mkdir()
    (tmp_path / "drawn").mkdir()
    process, jobs = _sweep(tmp_path / "auto", f"hydra/launcher={launcher}")
    _, references = _sweep(tmp_path / "drawn", f"hydra/launcher={launcher}", "output.figures=true")
    assert not any((job / "figures").exists() for job in jobs)
    assert "aac-figures" in process.stderr + process.stdout  # the log says how to draw them
    assert all(_image_tags(job / "tb") == set() for job in jobs)
    figures = subprocess.run([sys.executable, "-m", "aac_torch.redraw", str(jobs[0].parent)], capture_output=True,
                             text=True, timeout=600)
    assert figures.returncode == 0, figures.stderr
    assert figures.stdout.count("figures") == 2
    for job, reference in zip(jobs, references):
        _assert_same_pixels(job, reference)
        assert _image_tags(job / "tb") == _image_tags(reference / "tb") == {
            f"figures/{name[:-4]}" for name in _pngs(reference)}


def test_a_run_of_its_own_draws_its_figures_and_run_together_none_unless_asked(tmp_path):
    experiment = aac.build(aac.compose(*QUICK))
    assert experiment.output.figures == "auto"
    aac.run(experiment, tmp_path / "alone")
    assert _pngs(tmp_path / "alone")
    experiments = [aac.build(aac.compose(*QUICK, f"critic.gamma_c={gain}")) for gain in (5, 10)]
    aac.run_together(experiments, [tmp_path / "a", tmp_path / "b"])
    assert not (tmp_path / "a" / "figures").exists() and not (tmp_path / "b" / "figures").exists()
    assert experiments[0].output.figures == "auto"  # the caller's experiment is left as it was
    asked = [aac.build(aac.compose(*QUICK, f"critic.gamma_c={gain}", "output.figures=true")) for gain in (5, 10)]
    aac.run_together(asked, [tmp_path / "c", tmp_path / "d"])
    written = aac.draw_figures(tmp_path / "a")
    assert sorted(path.name for path in written) == sorted(_pngs(tmp_path / "c"))
    _assert_same_pixels(tmp_path / "a", tmp_path / "c")


def test_draw_figures_replaces_a_runs_figures_with_the_same_pixels_and_draws_a_grids_maps(tmp_path):
    grid = ("batch=grid", "batch.grid=[{key:x0.0,values:[1.8,2.2]},{key:x0.1,values:[1.6,2.4]}]")
    aac.run(aac.build(aac.compose(*QUICK, *grid)), tmp_path / "run")
    shutil.copytree(tmp_path / "run" / "figures", tmp_path / "reference" / "figures")
    assert any(name.startswith("grid_") for name in _pngs(tmp_path / "reference"))
    shutil.rmtree(tmp_path / "run" / "figures")
    aac.draw_figures(tmp_path / "run", tensorboard=False)
    _assert_same_pixels(tmp_path / "run", tmp_path / "reference")


@needs_casadi
def test_the_optimal_figure_is_drawn_again_with_the_learned_policy_it_had(tmp_path):
    aac.run(aac.build(aac.compose("experiment=linear_optimal", "t_final=1", "output.progress=false",
                                  "optimal.enabled=true", "optimal.intervals=20", "evaluate.enabled=true")),
            tmp_path / "run")
    assert (tmp_path / "run" / "policy.npz").is_file() and (tmp_path / "run" / "optimal.npz").is_file()
    reference = matplotlib.image.imread(tmp_path / "run" / "figures" / "optimal.png")
    shutil.rmtree(tmp_path / "run" / "figures")
    aac.draw_figures(tmp_path / "run")
    assert np.array_equal(matplotlib.image.imread(tmp_path / "run" / "figures" / "optimal.png"), reference)


def test_aac_figures_says_in_one_line_what_a_folder_lacks(tmp_path, capsys):
    assert redraw.main([str(tmp_path / "missing")]) == 2
    assert capsys.readouterr().err.strip() == f"aac-figures: {tmp_path / 'missing'}: no such folder"
    run = tmp_path / "run"
    aac.run(aac.build(aac.compose(*QUICK, "output.figures=false")), run)
    (run / "trajectory.npz").unlink()
    assert redraw.main([str(run)]) == 1
    error = capsys.readouterr().err.strip()
    assert error.startswith(f"aac-figures: {run}: no trajectory.npz to draw") and "\n" not in error
    with pytest.raises(FileNotFoundError, match="no metrics.json"):
        aac.draw_figures(tmp_path)


def test_output_figures_takes_true_false_or_auto():
    assert aac.OutputSettings(figures="auto").in_sweep().figures is False
    assert aac.OutputSettings(figures=True).in_sweep().figures is True
    assert not aac.OutputSettings(figures=False).draws_figures and aac.OutputSettings().draws_figures
    with pytest.raises(aac.ConfigError, match=r"^figures: expected true, false or auto, got 'sometimes'$"):
        aac.OutputSettings(figures="sometimes")


@pytest.mark.parametrize("mode", ["RUN", "MULTIRUN"])
def test_a_sweeps_job_resumed_goes_on_without_figures_as_its_siblings(tmp_path, mode):
    from omegaconf import OmegaConf  # noqa: PLC0415

    cfg = aac.compose(*QUICK)
    experiment = aac.build(cfg)
    taken = []
    aac.simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample, experiment.solver,
                 on_checkpoint=taken.append, checkpoint_every=0.1)
    (tmp_path / ".hydra").mkdir()
    OmegaConf.save(cfg, tmp_path / ".hydra" / "config.yaml")
    OmegaConf.save(OmegaConf.create({"hydra": {"mode": mode}}), tmp_path / ".hydra" / "hydra.yaml")
    taken[0].save(tmp_path / "checkpoint.pt")
    resumed, _, _ = aac.resumable(tmp_path)
    assert resumed.output.figures == ("auto" if mode == "RUN" else False)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished run's folder, without figures, to copy and damage."""
    folder = tmp_path_factory.mktemp("finished") / "run"
    aac.run(aac.build(aac.compose(*QUICK, "output.figures=false", "output.tensorboard=false")), folder)
    return folder


def _damaged(data: bytes, how: str) -> bytes:
    """An npz's bytes as a disk, a copy or a hand leaves them."""
    if how == "empty":
        return b""
    if how == "cut short":
        return data[:len(data) // 2]
    if how == "not a zip":
        return b"junk\n"
    corrupt = bytearray(data)  # a byte of the first member's compressed data flipped: its CRC no longer matches
    corrupt[100] ^= 0xFF
    return bytes(corrupt)


@pytest.mark.parametrize("how", ["empty", "cut short", "not a zip", "a member corrupt"])
@pytest.mark.parametrize("name", ["trajectory.npz", "optimal.npz", "policy.npz"])
def test_aac_figures_says_in_one_line_which_npz_does_not_read(finished, tmp_path, capsys, name, how):
    """Before, a traceback ending in EOFError or zipfile.BadZipFile, naming no file (an empty optimal.npz or
    policy.npz beside a good run as well)."""
    run = tmp_path / "run"
    shutil.copytree(finished, run)
    (run / name).write_bytes(_damaged((finished / "trajectory.npz").read_bytes(), how))
    assert redraw.main([str(run)]) == 1
    error = capsys.readouterr().err
    assert error.startswith(f"aac-figures: {run / name}: not a readable npz file (") and error.count("\n") == 1
    assert not (run / "figures").exists()


def test_load_run_names_the_trajectory_that_does_not_read(finished, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(finished, run)
    (run / "trajectory.npz").write_bytes(b"")
    with pytest.raises(ValueError, match=rf"^{re.escape(str(run / 'trajectory.npz'))}: not a readable npz file "
                                         r"\(not a zip archive: 0 bytes\)$"):
        aac.load_run(run)


def test_an_npz_without_an_array_the_figures_draw_is_named_with_the_array(finished, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(finished, run)
    arrays = dict(np.load(finished / "trajectory.npz"))
    del arrays["xbar"]
    np.savez(run / "trajectory.npz", **arrays)
    assert redraw.main([str(run)]) == 1
    assert capsys.readouterr().err == f"aac-figures: {run / 'trajectory.npz'}: no array 'xbar', which the figures " \
                                      "draw\n"


def test_a_figure_that_fails_is_one_line_of_aac_figures_and_no_interruption(finished, tmp_path):
    """Every figure fails (a trajectory cut to one sample but its t): before, the forked drawing process, stopped by
    its parent while it reported its own error, went on as aac-figures and printed "aac-figures: interrupted"."""
    run = tmp_path / "run"
    shutil.copytree(finished, run)
    arrays = dict(np.load(finished / "trajectory.npz"))
    np.savez(run / "trajectory.npz", **{key: value[:, :1] if value.ndim >= 2 else value for key, value in
                                        arrays.items()})
    script = "import sys; sys.argv = ['aac-figures', *sys.argv[1:]]; from aac_torch import launch; launch.figures()"
    for _ in range(3):  # the child's report and its parent's stop race: before, 3 of 3 printed the line
        process = subprocess.run([sys.executable, "-c", script, str(run)], capture_output=True, text=True,
                                 timeout=300)
        assert process.returncode == 1, process.stderr
        assert process.stderr.startswith(f"aac-figures: {run}: ValueError: ") and process.stderr.count("\n") == 1, \
            process.stderr


def test_a_sweep_s_job_that_failed_before_its_first_sample_is_noted_and_the_others_drawn(tmp_path, capsys):
    """A config error in one job of a sweep made aac-figures exit 1 ("the run stopped before its first sample",
    though it never built): a failed job is no fault of the drawing."""
    process = subprocess.run([sys.executable, "-m", "aac_torch", "-m", "critic.gamma_c=5,-1", *QUICK,
                              "hydra.sweep.dir=sweep"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert process.returncode == 0, process.stderr
    assert redraw.main([str(tmp_path / "sweep")]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    ok, failed = sorted(path.parent for path in (tmp_path / "sweep").glob("*/metrics.json"))
    assert lines[0] == f"{ok}: 8 figures" and len(list((ok / "figures").iterdir())) == 8
    assert lines[1] == (f"{failed}: no figures, the run failed before its first sample: config error: "
                        "critic.gamma_c: expected a positive, finite number, got -1.0")


def test_a_folder_a_run_is_writing_is_refused_and_left_as_it_is(finished, tmp_path, capsys):
    """aac-figures drew into a running run's folder: stale figures, an event file in its tb/, and a race with the
    run on figures/*.tmp.png. The lock is the run's own (run_dir.written_by_this_run), held here by the test."""
    from aac_torch.run_dir import FolderInUse, written_by_this_run  # noqa: PLC0415

    run = tmp_path / "run"
    shutil.copytree(finished, run)
    (run / "tb").mkdir()
    before = sorted(path.relative_to(run) for path in run.rglob("*"))
    with written_by_this_run(run):
        assert redraw.main([str(run)]) == 1
        assert capsys.readouterr().err == f"aac-figures: {run}: a run is writing it now: no figures drawn (wait for " \
                                          "it to end)\n"
        with pytest.raises(FolderInUse, match=re.escape(str(run))):
            aac.draw_figures(run)
    assert sorted(path.relative_to(run) for path in run.rglob("*")) == before
    assert redraw.main([str(run)]) == 0  # released with the block
    assert capsys.readouterr().out == f"{run}: 8 figures\n"


def test_a_sweep_s_job_a_run_is_writing_is_skipped_with_its_line_and_the_others_drawn(finished, tmp_path, capsys):
    from aac_torch.run_dir import written_by_this_run  # noqa: PLC0415

    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "multirun.yaml").write_text("hydra: {}\n")
    jobs = [sweep / "0_seed=0", sweep / "1_seed=1"]
    for job in jobs:
        shutil.copytree(finished, job)
        (job / ".hydra" / "overrides.yaml").write_text(f"- seed={job.name[-1]}\n")
    with written_by_this_run(jobs[0]):
        assert redraw.main([str(sweep)]) == 1
    captured = capsys.readouterr()
    assert captured.err == f"aac-figures: {jobs[0]}: a run is writing it now: no figures drawn (wait for it to end)\n"
    assert captured.out == f"{jobs[1]}: 8 figures\n"
    assert not (jobs[0] / "figures").exists() and len(list((jobs[1] / "figures").iterdir())) == 8


def test_a_metrics_file_that_is_json_but_not_an_object_is_one_line_and_nothing_drawn(finished, tmp_path, capsys):
    """Before, an AttributeError traceback ('list' object has no attribute 'get'), after the figures were drawn."""
    run = tmp_path / "run"
    shutil.copytree(finished, run)
    (run / "metrics.json").write_text("[1, 2]")
    (run / "tb").mkdir()  # where the AttributeError came from
    assert redraw.main([str(run)]) == 1
    assert capsys.readouterr().err == f"aac-figures: {run / 'metrics.json'}: not a run's metrics (a JSON list, not an " \
                                      "object)\n"
    assert not (run / "figures").exists()
