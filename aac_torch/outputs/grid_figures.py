"""The maps of a grid run (``batch.grid``, :mod:`aac_torch.grid`): one figure per metric over the grid's axes.

Two axes give a map (each run a cell, the first axis horizontal), one axis a line over it. What each shows:

- ``grid_success``: two colours, the runs that succeeded (``batch.success``: finished ok with the metric below the
  tolerance) and those that did not;
- ``grid_<metric>`` for final_state_error, error_ratio, theta_error (a logarithmic colour scale: they span decades)
  and cost, over the runs that finished ok; the others (diverged, interrupted: their values are where they froze)
  are grey.

The nominal point (the experiment's x0 and theta) is a star, drawn where it lies inside the grid. Axis labels carry
the plant's names and units. Everything is drawn from metrics.json alone (:func:`aac_torch.grid.grid_table`), so a
finished run folder can be drawn again; the style is :mod:`aac_torch.outputs.style`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from aac_torch.grid import TABLE_METRICS, grid_table  # noqa: E402
from aac_torch.outputs import style  # noqa: E402
from aac_torch.outputs.figures import _math, _with_unit, save_figures  # noqa: E402
from aac_torch.outputs.settings import OutputSettings  # noqa: E402

MAP_METRICS = ("success", *TABLE_METRICS)
LOG_METRICS = ("final_state_error", "error_ratio", "theta_error")  # positive, spanning decades
TITLES = {"final_state_error": r"final state error $\|\bar{x}(t_f)\|$",
          "error_ratio": r"error ratio $\|\bar{x}(t_f)\| / \|\bar{x}(0)\|$",
          "cost": r"cost $J$",
          "theta_error": r"parameter error $\|\hat{\theta}(t_f) - \theta\|$"}
SUCCESS_COLORS = ("#d6604d", "#4393c3")  # failure, success: told apart in grey print and by most colour-blind eyes
NOT_OK_COLOR = "0.75"
MAP_SIZE = (style.COLUMN_WIDTH, 3.0)  # inches; the colour bar and the legend take the rest of the column
LINE_SIZE = (style.COLUMN_WIDTH, 2.2)


def _edges(values: np.ndarray) -> np.ndarray:
    """Cell edges around the values: midway between neighbours, as far outside the ends as the nearest half-step."""
    middle = (values[1:] + values[:-1]) / 2
    return np.concatenate([[2 * values[0] - middle[0]], middle, [2 * values[-1] - middle[-1]]])


def _axis_label(axis: Mapping[str, Any]) -> str:
    return _with_unit(_math(axis["label"]), axis["unit"])


def _nominal_inside(axes: list[Mapping[str, Any]]) -> bool:
    return all(axis["values"][0] <= axis["nominal"] <= axis["values"][-1] for axis in axes)


def _column(rows: list[dict[str, Any]], metric: str) -> tuple[np.ndarray, str]:
    """The metric per run (NaN where the run did not finish ok, or has no value) and the figure's title."""
    if metric == "success":
        return np.array([float(row["success"]) for row in rows]), ""
    values = np.array([row[metric] if row["status"] == "ok" and row[metric] is not None else np.nan
                       for row in rows], dtype=float)
    return values, TITLES[metric]


def _norm(values: np.ndarray, metric: str) -> Any:
    finite = values[np.isfinite(values)]
    if metric in LOG_METRICS and finite.size and (finite > 0).all() and finite.max() > finite.min():
        return LogNorm(vmin=finite.min(), vmax=finite.max())
    return None


def _success_title(metrics: Mapping[str, Any], values: np.ndarray) -> str:
    summary = metrics.get("summary", {})
    return (f"success ({summary.get('success_metric', 'final_state_error').replace('_', ' ')} < "
            f"{summary.get('success_tolerance', 0.1):g}): {int(values.sum())} of {values.size}")


def _map(metrics: Mapping[str, Any], rows: list[dict[str, Any]], metric: str) -> Figure:
    axes = metrics["grid"]["axes"]
    shape = metrics["grid"]["shape"]
    values, title = _column(rows, metric)
    x, y = (np.asarray(axis["values"], dtype=float) for axis in axes)
    cells = values.reshape(shape).T  # rows of the image: the second axis
    fig, ax = plt.subplots(figsize=MAP_SIZE, layout="constrained")
    ax.grid(False)
    handles = []
    if metric == "success":
        colors = ListedColormap(SUCCESS_COLORS)
        ax.pcolormesh(_edges(x), _edges(y), cells, cmap=colors, norm=BoundaryNorm([-0.5, 0.5, 1.5], 2))
        handles += [Patch(color=SUCCESS_COLORS[1], label="success"), Patch(color=SUCCESS_COLORS[0], label="failure")]
        title = _success_title(metrics, values)
    else:
        colors = plt.get_cmap("viridis").with_extremes(bad=NOT_OK_COLOR)
        mesh = ax.pcolormesh(_edges(x), _edges(y), np.ma.masked_invalid(cells), cmap=colors,
                             norm=_norm(values, metric))
        fig.colorbar(mesh, ax=ax, shrink=0.9)
        if np.isnan(values).any():
            handles.append(Patch(color=NOT_OK_COLOR, label="not ok"))
    if _nominal_inside(axes):
        handles += ax.plot(axes[0]["nominal"], axes[1]["nominal"], linestyle="none", marker="*", markersize=9,
                           markerfacecolor="white", markeredgecolor="black", markeredgewidth=0.6, label="nominal")
    ax.set(xlabel=_axis_label(axes[0]), ylabel=_axis_label(axes[1]), title=title)
    if handles:
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.17), ncol=len(handles))
    return fig


def _line(metrics: Mapping[str, Any], rows: list[dict[str, Any]], metric: str) -> Figure:
    axis = metrics["grid"]["axes"][0]
    values, title = _column(rows, metric)
    x = np.asarray(axis["values"], dtype=float)
    fig, ax = plt.subplots(figsize=LINE_SIZE, layout="constrained")
    if metric == "success":
        for flag, color, label in ((1.0, SUCCESS_COLORS[1], "success"), (0.0, SUCCESS_COLORS[0], "failure")):
            chosen = values == flag
            ax.plot(x[chosen], values[chosen], linestyle="none", marker="o", markersize=3, color=color, label=label)
        ax.set(yticks=[0, 1], yticklabels=["no", "yes"], ylim=(-0.3, 1.3))
        title = _success_title(metrics, values)
    else:
        ax.plot(x, values, marker="o", markersize=2)
        if _norm(values, metric) is not None:
            ax.set_yscale("log")
        missing = np.isnan(values)
        if missing.any():  # on the bottom edge: the runs without a value (not ok) have no height
            ax.plot(x[missing], np.zeros(int(missing.sum())), transform=ax.get_xaxis_transform(), linestyle="none",
                    marker="x", markersize=4, color=NOT_OK_COLOR, label="not ok", clip_on=False)
    if _nominal_inside([axis]):
        ax.axvline(axis["nominal"], color="black", linestyle="--", linewidth=style.FAINT_WIDTH, label="nominal")
    ax.set(xlabel=_axis_label(axis), title=title)
    if ax.get_legend_handles_labels()[0]:  # every run ok, the nominal point outside: nothing to name, no legend
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=3)  # (matplotlib would warn on stderr)
    return fig


def build_grid_figures(metrics: Mapping[str, Any]) -> dict[str, Figure]:
    """The maps of a grid run's metrics (its metrics.json), by file stem (``grid_<metric>``), not saved: close them
    when done (``plt.close(fig)``). Metrics the runs do not have are left out."""
    rows = grid_table(metrics)
    draw = _map if len(metrics["grid"]["axes"]) == 2 else _line
    with matplotlib.rc_context(style.RC):
        return {f"grid_{metric}": draw(metrics, rows, metric) for metric in MAP_METRICS
                if metric == "success" or metric in rows[0]}


def write_grid_figures(directory: Path, metrics: Mapping[str, Any], *, settings: OutputSettings | None = None,
                       dpi: float | None = None) -> list[Path]:
    """``grid_<metric>.<format>`` in ``directory`` (created if need be) for each map of :func:`build_grid_figures`.

    Parameters
    ----------
    directory : Path
        The folder to write, a run's figures/.
    metrics : mapping
        The run's metrics.json, of a grid run (with ``grid``).
    settings : OutputSettings, optional
        ``output.figure_format`` (default png).
    dpi : float, optional
        The PNGs' resolution; default ``style.DPI``.

    Returns
    -------
    list of Path
        The files written.
    """
    return save_figures(build_grid_figures(metrics), directory, settings or OutputSettings(), dpi)
