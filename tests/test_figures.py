"""The figures read as a paper's: units from the plant, one axis per unit, the transient window, W*, term names,
the file format."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest

import aac_torch as aac
from aac_torch.errors import ConfigError
from aac_torch.metrics import optimal_critic_weights
from aac_torch.outputs import figures
from aac_torch.outputs.settings import OutputSettings

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

QUIET = ("output.tensorboard=false", "output.figures=false", "output.progress=false")


def _run(*overrides: str):
    experiment = aac.build(aac.compose(*overrides, *QUIET))
    return experiment, aac.run(experiment).simulation.samples


@pytest.fixture(scope="module")
def wmr():
    return _run("t_final=2")


@pytest.fixture(scope="module")
def linear():
    return _run("experiment=linear_optimal", "t_final=2")


def _figures(experiment, samples, **settings):
    built = figures.build_figures(samples, experiment.system, experiment.camera, settings=OutputSettings(**settings))
    for fig in built.values():
        plt.close(fig)  # closed figures keep their artists to inspect
    return built


def _ylabels(fig) -> list[str]:
    return [ax.get_ylabel() for ax in fig.get_axes() if ax.get_ylabel()]


def _legend_texts(fig) -> list[str]:
    return [text.get_text() for ax in fig.get_axes() if ax.get_legend() for text in ax.get_legend().get_texts()]


def test_wmr_draws_metres_and_radians_on_axes_of_their_own(wmr):
    drawn = _figures(*wmr)
    assert _ylabels(drawn["regulation_errors"]) == [r"$\bar{X}$, $\bar{Y}$ (m)", r"$\bar{\psi}$ (rad)"]
    assert _ylabels(drawn["control"]) == ["$v$ (m/s)", r"$\omega$ (rad/s)"]
    assert r"\bar{x_" not in " ".join(_ylabels(drawn["regulation_errors"]))  # the bar over the symbol only


def test_a_plant_with_its_own_names_and_units_gets_them_on_the_axes(linear):
    experiment, samples = linear
    plant = experiment.system.plant
    keys = ("state_names", "state_units", "input_names", "input_units")
    saved = {key: getattr(plant, key) for key in keys}
    # what a user plant declares; None: drawn without a unit
    plant.state_names, plant.state_units, plant.input_names, plant.input_units = \
        ("q", "p"), ("m", "N s"), ("F", "tau"), ("N", None)
    try:
        drawn = _figures(experiment, samples)
    finally:
        for key, value in saved.items():
            setattr(plant, key, value)
    assert _ylabels(drawn["regulation_errors"]) == [r"$\bar{q}$ (m)", r"$\bar{p}$ (N s)"]
    assert _ylabels(drawn["control"]) == ["$F$ (N)", "$tau$"]


def test_a_name_that_is_not_mathtext_is_drawn_as_its_default_with_a_warning(linear, tmp_path, caplog):
    """A plant's r"\\alpha_{1" failed the run at its first figure, after the whole integration (status error)."""
    experiment, samples = linear
    plant = experiment.system.plant
    saved = plant.state_names
    plant.state_names = (r"\alpha_{1", "p")
    figures._readable.cache_clear()  # a name is checked, and warned of, once a process
    try:
        drawn = _figures(experiment, samples)
        written = figures.write_figures(tmp_path, samples, experiment.system, experiment.camera)
    finally:
        plant.state_names = saved
    assert _ylabels(drawn["regulation_errors"]) == [r"$\bar{x}_{1}$, $\bar{p}$"]
    assert written and all(path.is_file() for path in written)
    warned = [record.getMessage() for record in caplog.records if record.levelname == "WARNING"]
    assert any(r"state_names[0] '\\alpha_{1' is not mathtext" in message and "drawn as x_{1}" in message
               for message in warned), warned


def test_the_names_without_units_default_to_one_axis(linear):
    drawn = _figures(*linear)
    assert _ylabels(drawn["regulation_errors"]) == [r"$\bar{x}_{1}$, $\bar{x}_{2}$"]


def test_linear_optimal_draws_the_optimal_weights(linear):
    experiment, samples = linear
    w_star = optimal_critic_weights(experiment.system).numpy()
    fig = _figures(experiment, samples)["critic_weights"]
    assert "$W^*$ (optimal)" in _legend_texts(fig)
    levels = {round(float(line.get_ydata()[0]), 12) for ax in fig.get_axes() for line in ax.get_lines()
              if line.get_linestyle() == "--"}
    assert {round(float(w), 12) for w in w_star} <= levels


def test_weight_legends_name_the_basis_terms(wmr, linear):
    assert {r"$\bar{X}^{2}$", r"$\bar{X}\bar{\psi}$"} <= set(_legend_texts(_figures(*wmr)["critic_weights"]))
    assert {r"$\bar{x}_{1}^{2}$", r"$\bar{x}_{1}\bar{x}_{2}$"} <= set(_legend_texts(_figures(*linear)["actor_weights"]))


def test_many_weights_name_the_largest_and_grey_the_rest():
    assert figures.top_terms(np.array([0.1, -5.0, 2.0, np.nan, 3.0]), count=2) == [1, 4]
    assert figures.top_terms(np.array([0.1, 1.0]), count=1, w_star=np.array([4.0, 0.0])) == [0]


def test_the_window_key_sets_the_transient_column(wmr):
    drawn = _figures(*wmr, figures_window=0.5)
    axes = drawn["value"].get_axes()
    assert len(axes) == 2 and axes[1].get_xlim() == (0.0, 0.5) and axes[1].get_title() == "first 0.5 s"
    assert len(_figures(*wmr, figures_window=5.0)["value"].get_axes()) == 1  # covers the horizon: no column


def test_the_automatic_window_is_where_the_error_settles():
    t = np.linspace(0.0, 20.0, 2001)
    samples = {"t": t, "xbar": np.exp(-3.0 * t)[None, :, None] * np.ones((2, 1, 3))}
    # |xbar| / |xbar(0)| = exp(-3t) reaches 5 % at t = ln(20) / 3 = 1.0 s; 1.5 times that, rounded up: 2 s
    assert figures.transient_window(samples) == 2.0
    assert figures.transient_window(samples, 3.0) == 3.0
    slow = {"t": t, "xbar": np.exp(-0.1 * t)[None, :, None] * np.ones((1, 1, 2))}
    assert figures.transient_window(slow) is None  # never settles within the horizon: the full horizon shows it


def test_mathtext_puts_accents_over_the_symbol():
    assert figures._decorated("bar", "x_1") == r"\bar{x}_{1}"
    assert figures._decorated("bar", "x_{1,2}") == r"\bar{x}_{1,2}"
    assert figures._decorated("hat", r"\theta") == r"\hat{\theta}"


def test_a_batch_draws_the_estimation_error():
    experiment, samples = _run("t_final=1", "batch.size=3")
    fig = _figures(experiment, samples)["parameters"]
    assert fig.get_suptitle() == "Parameter estimation error"
    assert r"$\hat{a} - a$" in _legend_texts(fig)


def test_figure_format_pdf_writes_pdfs(wmr, tmp_path):
    experiment, samples = wmr
    written = figures.write_figures(tmp_path, samples, experiment.system, settings=OutputSettings(figure_format="pdf"))
    assert written and all(path.suffix == ".pdf" and path.read_bytes().startswith(b"%PDF") for path in written)
    assert {path.stem for path in written} >= {"regulation_errors", "fig_regulation", "fig_learning"}


def test_a_bad_figure_format_names_its_key():
    with pytest.raises(ConfigError, match="output.figure_format") as raised:
        aac.build(aac.compose("output.figure_format=gif"))
    assert "png, pdf, svg" in str(raised.value)


def test_a_png_is_drawn_once_at_the_documented_dpi_with_its_formulas_parsed_once(wmr, tmp_path, monkeypatch):
    """The figures' cost (issue 15): one draw per panel (a combined figure is its panels' pixels), each formula
    parsed once for all the figures (matplotlib's cache is per renderer), the pixels savefig would write."""
    experiment, samples = wmr
    draws, parsed = [], []
    original = matplotlib.figure.Figure.draw
    monkeypatch.setattr(matplotlib.figure.Figure, "draw", lambda fig, renderer: draws.append(fig) or original(
        fig, renderer))
    parser = matplotlib.mathtext.MathTextParser
    inner = parser.__dict__["_parse_cached"].__wrapped__

    class Counting:  # matplotlib's lru_cache, its function counted: the cache shared_mathtext puts in front calls it
        __wrapped__ = staticmethod(lambda *key: parsed.append(key[1:]) or inner(*key))

        def __call__(self, *args):
            return inner(*args)

    monkeypatch.setattr(parser, "_parse_cached", Counting())
    here = OutputSettings(figure_processes=1)  # every draw in this process, where it is counted
    written = figures.write_figures(tmp_path, samples, experiment.system, settings=here)
    assert len(draws) == len(written) - len(figures.FIGURES) == len(set(draws))
    assert parsed and len(parsed) == len(set(parsed))  # each formula (text, size, dpi, ...) once
    assert isinstance(parser.__dict__["_parse_cached"], Counting)  # put back after
    monkeypatch.undo()
    built = figures.build_figures(samples, experiment.system, settings=OutputSettings())
    with matplotlib.rc_context(figures.style.RC):
        built["value"].savefig(tmp_path / "savefig.png", dpi=figures.style.DPI)
    for fig in built.values():
        plt.close(fig)
    once, saved = plt.imread(tmp_path / "value.png"), plt.imread(tmp_path / "savefig.png")
    assert once.shape == saved.shape and np.array_equal(once, saved)
    width = figures.style.PAGE_WIDTH if figures.transient_window(samples) else figures.style.COLUMN_WIDTH * 1.3
    assert once.shape[1] == round(width * figures.style.DPI)


@pytest.mark.parametrize("run", ["wmr", "ibvs"])
def test_figures_drawn_in_two_processes_are_those_of_one_and_combined_from_their_panels(run, wmr, tmp_path):
    """Forked drawing (``output.figure_processes``) writes the same files, pixel for pixel, as drawing in the run's
    process; each combined figure is its three panels one above the other."""
    experiment, samples = wmr if run == "wmr" else _run("experiment=ibvs_paper", "t_final=1")
    pixels = {}
    for processes in (1, 2):
        written = figures.write_figures(tmp_path / str(processes), samples, experiment.system, experiment.camera,
                                        settings=OutputSettings(figure_processes=processes))
        pixels[processes] = {path.stem: plt.imread(path) for path in written}
    assert set(pixels[1]) == set(pixels[2]) >= {*figures.FIGURES, *figures._panels(figures._context(
        samples, experiment.system, experiment.camera, OutputSettings()))}
    assert ("image_plane" in pixels[1]) == (run == "ibvs")
    for name in pixels[1]:
        assert np.array_equal(pixels[1][name], pixels[2][name]), name
    order = list(figures.IMAGE_PANELS if run == "ibvs" else figures.PANELS)
    for name, first in figures.FIGURES.items():
        stacked = np.concatenate([pixels[1][member] for member in order[first:first + 3]])
        assert np.array_equal(pixels[1][name], stacked)


@pytest.mark.parametrize("experiment_name", ["wmr_paper", "ibvs_paper"])
def test_aac_run_s_figures_process_draws_what_the_run_s_own_process_would(aac_run, tmp_path, experiment_name):
    """aac-run forks the figures' process before Hydra composes, and it builds the experiment from the run's
    config: the same PNGs, pixel for pixel, as drawing the run folder's trajectory here."""
    run = aac_run(f"experiment={experiment_name}", "t_final=1", "output.tensorboard=false")
    assert run.returncode == 0, run.stderr[-2000:]
    folder = run.run_dir()
    experiment = aac.build(aac.compose(f"experiment={experiment_name}", "t_final=1"))
    samples = dict(np.load(folder / "trajectory.npz"))
    here = figures.write_figures(tmp_path / "here", samples, experiment.system, experiment.camera,
                                 settings=OutputSettings(figure_processes=1))
    assert {path.name for path in here} == {path.name for path in (folder / "figures").glob("*.png")}
    for path in here:
        assert np.array_equal(plt.imread(path), plt.imread(folder / "figures" / path.name)), path.name


def test_a_figures_process_killed_from_outside_leaves_the_figures_to_the_run_s_own_process(tmp_path, caplog):
    """The process forked to draw the figures is killed (an OOM kill) before the run ends: a warning, and the run's
    own process draws them, the same PNGs as the forked process of a run not disturbed; the run ends ok."""
    import os  # noqa: PLC0415
    import signal  # noqa: PLC0415

    from aac_torch import runner  # noqa: PLC0415 - its figures' process

    overrides = ("t_final=1", "output.tensorboard=false")
    whole = aac.run(aac.build(aac.compose(*overrides)), tmp_path / "whole")
    experiment = aac.build(aac.compose(*overrides))
    drawing = runner.drawing_process(experiment)
    if drawing.pid is None:
        pytest.skip("no fork here (one core, or not Linux): the figures are drawn in the run's process anyway")
    os.kill(drawing.pid, signal.SIGKILL)
    killed = aac.run(experiment, tmp_path / "killed", drawing=drawing)
    assert killed.metrics["status"] == whole.metrics["status"] == "ok"
    assert [record.message for record in caplog.records if "figures' process" in record.message] == [
        "the figures' process ended without them (killed by signal 9): drawn in the run's own process"]
    names = sorted(path.name for path in (tmp_path / "whole" / "figures").glob("*.png"))
    assert len(names) == 8 and names == sorted(path.name for path in (tmp_path / "killed" / "figures").glob("*.png"))
    for name in names:
        assert np.array_equal(plt.imread(tmp_path / "whole" / "figures" / name),
                              plt.imread(tmp_path / "killed" / "figures" / name)), name


def test_a_one_axis_grid_map_with_nothing_to_label_draws_no_legend_and_warns_nothing():
    """Every run ok and the nominal point outside the grid: the line of final_state_error labels nothing. Before,
    matplotlib's "No artists with labels found to put in legend" on stderr of every such aac-run."""
    import warnings  # noqa: PLC0415

    from aac_torch.outputs.grid_figures import build_grid_figures  # noqa: PLC0415 - matplotlib

    metrics = {"run_status": ["ok", "ok"], "final_state_error": [0.01, 0.2],
               "summary": {"success_metric": "final_state_error", "success_tolerance": 0.1},
               "grid": {"shape": [2], "axes": [{"key": "x0.0", "label": "X(0)", "unit": "m", "values": [-1, 1],
                                                "nominal": 2.0}]}}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        built = build_grid_figures(metrics)
    for fig in built.values():
        plt.close(fig)
    assert _legend_texts(built["grid_final_state_error"]) == []
    assert _legend_texts(built["grid_success"]) == ["success", "failure"]  # what is labelled keeps its legend
