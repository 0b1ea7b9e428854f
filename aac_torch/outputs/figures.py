"""The paper's figure panels from a run's samples, as figures a reader can put in a paper.

State-space experiments (the paper's Figs. 3 and 4, WMR): regulation errors, control, value, parameter estimates with
the truth, critic weights and actor weights. Image-based experiments (Figs. 1 and 2, IBVS): the norm of the feature
errors, the norms of the linear and angular velocities, value, theta_hat with the true inverse depths, critic and
actor weights, and the feature trajectories in the image plane, in pixels. One file per panel and the paper's two
three-panel figures (``fig_regulation``, ``fig_learning``), in ``output.figure_format``. A combined PNG is its panels'
pixels one above the other, so each panel is drawn once; the PNGs are drawn by ``output.figure_processes`` processes
at once (:mod:`aac_torch.forked`), as matplotlib draws on one core.

How they read:

- Names and units come from the plant (``state_names``, ``state_units``, ``input_names``, ... of
  :class:`aac_torch.plants.DriftFreePlant`); signals of different units get axes of their own (a row each).
- Beside the full horizon, a column shows the transient: ``output.figures_window`` seconds, or automatically
  (:func:`transient_window`).
- A batch (B > 1) gets the estimation error theta_hat - theta instead of the estimates; with more than
  :data:`~aac_torch.outputs.style.FAINT_RUNS` runs every signal is the median over the batch with a translucent
  10-90 % band, otherwise run 0 is drawn in full and the others faintly behind it.
- Weight legends name the basis terms (:meth:`aac_torch.bases.Basis.feature_labels`); with more than
  :data:`~aac_torch.outputs.style.TOP_WEIGHTS` weights, the largest at the end are named and coloured and the rest
  drawn grey. Where the optimal weights W* are known (:func:`aac_torch.metrics.optimal_critic_weights`) they are
  drawn dashed.
- Legends sit outside the axes, so they hide no data; the style (sizes for a two-column paper) is
  :mod:`aac_torch.outputs.style`.

A run frozen when it diverged is drawn up to where it froze (:func:`masked`), not as a flat line to t_final.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.image  # noqa: E402
import matplotlib.mathtext  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure, FigureBase  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from aac_torch import forked  # noqa: E402
from aac_torch.closed_loop import ClosedLoop  # noqa: E402
from aac_torch.outputs import style  # noqa: E402
from aac_torch.outputs.quantiles import nanquantile  # noqa: E402
from aac_torch.outputs.records import write_whole  # noqa: E402
from aac_torch.outputs.settings import OutputSettings  # noqa: E402
from aac_torch.plants.camera import PinholeCamera  # noqa: E402

FAINT_RUNS = style.FAINT_RUNS  # kept here too: callers read figures.FAINT_RUNS
log = logging.getLogger("aac_torch")


class Masked(Mapping[str, np.ndarray]):
    """The samples with NaN wherever ``valid`` (B, T) is False, so a frozen run's line stops where it froze; ``t``,
    ``valid`` and samples without a mask are as they are. Each is masked when it is first read: a 1024-run batch's
    samples are 527 MB, and masking all of them took 1.2 s of its figures, which read a third of them."""

    def __init__(self, samples: Mapping[str, np.ndarray]):
        self._samples = dict(samples)
        valid = self._samples.get("valid")
        self._valid = None if valid is None or bool(valid.all()) else valid
        self._masked: dict[str, np.ndarray] = {}

    def __getitem__(self, key: str) -> np.ndarray:
        value, valid = self._samples[key], self._valid
        if valid is None or key in ("t", "valid") or value.ndim < 2 or value.shape[:2] != valid.shape:
            return value
        if key not in self._masked:
            mask = valid.reshape(*valid.shape, *[1] * (value.ndim - 2))
            self._masked[key] = np.where(mask, value.astype(np.result_type(value.dtype, np.float32), copy=False),
                                         np.nan)
        return self._masked[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._samples)

    def __len__(self) -> int:
        return len(self._samples)


def masked(samples: Mapping[str, np.ndarray]) -> Masked:
    """:class:`Masked` samples."""
    return Masked(samples)


# --- names, units and labels ----------------------------------------------------------------------------------------

def _decorated(accent: str, name: str) -> str:
    """``\\bar{x}_{1}`` from ``x_1`` or ``x_{1}``: the accent over the symbol, not over its subscript."""
    base, _, sub = name.partition("_")
    if not sub:
        return rf"\{accent}{{{base}}}"
    sub = sub if sub.startswith("{") and sub.endswith("}") else "{" + sub + "}"
    return rf"\{accent}{{{base}}}_{sub}"


def _padded(values: Sequence, count: int, default: Callable[[int], object]) -> list:
    values = list(values or ())
    return [values[i] if i < len(values) else default(i) for i in range(count)]


def names_and_units(plant, kind: str) -> tuple[list[str], list[str | None]]:
    """The plant's names (mathtext) and units of its ``kind``: ``state``, ``input`` or ``param``; a missing name
    is x_i, u_i or theta_i, a missing unit None (drawn without one)."""
    count = {"state": plant.n, "input": plant.m, "param": plant.p}[kind]
    symbol = {"state": "x", "input": "u", "param": r"\theta"}[kind]
    default = lambda i: f"{symbol}_{{{i + 1}}}"  # noqa: E731
    names = _padded(getattr(plant, f"{kind}_names", ()), count, default)
    names = [_readable(name, f"{kind}_names[{i}]", default(i)) for i, name in enumerate(names)]
    units = _padded(getattr(plant, f"{kind}_units", ()), count, lambda i: None)
    return names, [unit or None for unit in units]


@functools.lru_cache(maxsize=None)
def _readable(name: str, where: str, default: str) -> str:
    """``name``, or ``default`` with a warning where matplotlib's mathtext does not read it (a plant's
    ``state_names = (r"\alpha_{1",)``): the run's figures failed at the first one drawn, after the integration."""
    try:
        matplotlib.mathtext.MathTextParser("path").parse(_math(str(name)))
    except ValueError as error:
        lines = str(error).strip().splitlines()
        log.warning("the plant's %s %r is not mathtext that matplotlib reads%s: drawn as %s", where, name,
                    f" ({lines[-1].strip()})" if lines else "", default)
        return default
    return name


def _groups(units: Sequence[str | None]) -> list[tuple[str | None, list[int]]]:
    """Indices by unit, in the order the units first appear: one axis per physical quantity."""
    groups: dict[str | None, list[int]] = {}
    for i, unit in enumerate(units):
        groups.setdefault(unit, []).append(i)
    return list(groups.items())


def _with_unit(text: str, unit: str | None) -> str:
    return f"{text} ({unit})" if unit else text


def _math(name: str) -> str:
    return f"${name}$"


# --- what a figure needs to know, computed once -----------------------------------------------------------------

@dataclass
class _Context:
    s: dict[str, np.ndarray]
    system: ClosedLoop
    camera: PinholeCamera | None
    window: float | None
    w_star: np.ndarray | None
    pixels: np.ndarray | None = None  # (B, T, N, 2): the features in the camera's pixels, for the image plane
    goal_pixels: np.ndarray | None = None  # (N, 2)

    @property
    def runs(self) -> int:
        return self.s["xbar"].shape[0]

    @property
    def many(self) -> bool:
        return self.runs > style.FAINT_RUNS


def transient_window(samples: Mapping[str, np.ndarray], window: float | None = None) -> float | None:
    """The seconds of the transient column, or None for none.

    Parameters
    ----------
    samples : mapping
        ``t`` (T,) and ``xbar`` (B, T, n), NaN where a run froze.
    window : float, optional
        ``output.figures_window``: used as given (None where it covers the horizon). None: the time after which the
        median over the batch of |xbar(t)| / |xbar(0)| stays below ``style.SETTLED_FRACTION``, times
        ``style.WINDOW_MARGIN``; None where that is more than ``style.TRANSIENT_MAX_FRACTION`` of the horizon (the
        full horizon shows it well) or the error never settles.
    """
    t = np.asarray(samples["t"])
    horizon = float(t[-1]) if t.size else 0.0
    if window is not None:
        return float(window) if window < horizon else None
    norms = np.linalg.norm(np.asarray(samples["xbar"], dtype=float), axis=-1)  # (B, T)
    with np.errstate(invalid="ignore", divide="ignore"):  # frozen runs are NaN
        ratio = nanquantile(norms / norms[:, :1], 0.5)  # np.nanmedian took 0.4 s of a 1024-run batch's figures
    above = np.flatnonzero(~(ratio <= style.SETTLED_FRACTION))  # NaN counts as not settled
    if above.size == 0 or above[-1] + 1 >= t.size:
        return None
    settled = _round_up(style.WINDOW_MARGIN * float(t[above[-1] + 1]))
    return settled if 0 < settled <= style.TRANSIENT_MAX_FRACTION * horizon else None


def _round_up(seconds: float) -> float:
    """The next of 1, 2, 2.5, 5 times a power of ten: a window a reader takes in at a glance (2 s, not 1.83 s)."""
    if seconds <= 0:
        return seconds
    scale = 10.0 ** np.floor(np.log10(seconds))
    return float(next(step * scale for step in (1, 2, 2.5, 5, 10) if step * scale >= seconds * (1 - 1e-12)))


# --- drawing --------------------------------------------------------------------------------------------------------

def _rows(fig: FigureBase, count: int, ctx: _Context, title: str) -> list[list[plt.Axes]]:
    """``count`` rows of axes sharing time: the full horizon and, with a window, the transient beside it."""
    columns = 2 if ctx.window else 1
    axes = fig.subplots(count, columns, squeeze=False, sharex="col",
                        gridspec_kw={"width_ratios": [3, 2]} if columns == 2 else None)
    fig.suptitle(title)
    for row in axes:
        if columns == 2:
            row[1].set_xlim(0, ctx.window)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    if columns == 2:
        axes[0][1].set_title(f"first {ctx.window:.3g} s", fontsize=plt.rcParams["font.size"] - 1)
        axes[0][0].set_title(f"0 to {float(ctx.s['t'][-1]):.3g} s", fontsize=plt.rcParams["font.size"] - 1)
    return [list(row) for row in axes]


def _series(row: list[plt.Axes], t: np.ndarray, values: np.ndarray, labels: Sequence[str | None] | None,
            ctx: _Context, colors: Sequence | None = None, linestyle: str = "-", faint: Sequence[bool] = ()) -> None:
    """values (B, T, k) drawn on each axis of ``row``: up to FAINT_RUNS runs, run 0 in full and the rest faint;
    more, the median over the batch with a translucent 10-90 % band. ``faint[i]`` draws signal i thin and grey."""
    colors = list(colors) if colors is not None else [f"C{j % 10}" for j in range(values.shape[2])]
    for i in range(values.shape[2]):
        label = labels[i] if labels else None
        grey = i < len(faint) and faint[i]
        color = style.OTHER_COLOR if grey else colors[i]
        width = style.FAINT_WIDTH if grey else style.LINE_WIDTH
        if ctx.many:  # a time at which every run has frozen has no quantiles: a gap
            low, median, high = nanquantile(values[:, :, i], [0.1, 0.5, 0.9])
        for ax in row:
            if ctx.many:
                if not grey:
                    ax.fill_between(t, low, high, color=color, alpha=style.BAND_ALPHA, linewidth=0)
                ax.plot(t, median, linestyle=linestyle, color=color, label=label, linewidth=width)
                continue
            for run in range(1, values.shape[0]):
                ax.plot(t, values[run, :, i], color=color, alpha=style.FAINT_ALPHA, linewidth=style.FAINT_WIDTH)
            ax.plot(t, values[0, :, i], linestyle=linestyle, color=color, label=label, linewidth=width)
            label = None  # one legend entry per signal, from the first axis


def _fit_transient(row: list[plt.Axes], ctx: _Context) -> None:
    """y limits of the transient axis from what it shows (matplotlib scales y to the whole horizon)."""
    if len(row) < 2:
        return
    ax = row[1]
    low, high = np.inf, -np.inf
    for line in ax.get_lines():
        x, y = (np.asarray(v, dtype=float) for v in line.get_data())
        if x.size > 1:
            shown = y[(x >= 0) & (x <= ctx.window)]
        else:
            continue
        if np.isfinite(shown).any():
            low, high = min(low, np.nanmin(shown)), max(high, np.nanmax(shown))
    for collection in ax.collections:
        for path in collection.get_paths():
            vertices = path.vertices
            shown = vertices[(vertices[:, 0] >= 0) & (vertices[:, 0] <= ctx.window), 1]
            if np.isfinite(shown).any():
                low, high = min(low, np.nanmin(shown)), max(high, np.nanmax(shown))
    if np.isfinite(low) and np.isfinite(high):
        pad = 0.05 * (high - low) or 0.05 * max(abs(high), 1e-12)
        ax.set_ylim(low - pad, high + pad)


def _legend(row: list[plt.Axes], ctx: _Context, extra: Sequence[Line2D] = (), title: str | None = None) -> None:
    """The row's legend outside its last axis, on the right: it covers no data."""
    handles, labels = row[0].get_legend_handles_labels()
    handles, labels = handles + list(extra), labels + [h.get_label() for h in extra]
    if ctx.many and title is None:
        title = f"median and\n10-90 % of {ctx.runs} runs"
    if not handles:
        return
    columns = 1 + (len(handles) - 1) // 12
    row[-1].legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, ncol=columns,
                   title=title, handlelength=1.5)


def _quantity_rows(fig: FigureBase, ctx: _Context, values: np.ndarray, names: list[str],
                   units: list[str | None], title: str, symbol: str) -> None:
    """One row per unit of the signals ``values`` (B, T, k) named ``names``."""
    groups = _groups(units)
    rows = _rows(fig, len(groups), ctx, title)
    t = ctx.s["t"]
    for row, (unit, indices) in zip(rows, groups):
        labels = [_math(names[i]) for i in indices]
        colors = [f"C{i % 10}" for i in indices]
        _series(row, t, values[:, :, indices], labels, ctx, colors=colors)
        shown = ", ".join(labels) if len(indices) <= 3 else symbol
        row[0].set_ylabel(_with_unit(shown, unit))
        _fit_transient(row, ctx)
        if len(indices) > 1 or ctx.many:
            _legend(row, ctx)


def _state_rows(ctx: _Context) -> int:
    return len(_groups(names_and_units(ctx.system.plant, "state")[1]))


def regulation_errors(fig: FigureBase, ctx: _Context) -> None:
    names, units = names_and_units(ctx.system.plant, "state")
    _quantity_rows(fig, ctx, ctx.s["xbar"], [_decorated("bar", name) for name in names], units,
                   "Regulation errors", r"$\bar{x}$")


def _input_rows(ctx: _Context) -> int:
    return len(_groups(names_and_units(ctx.system.plant, "input")[1]))


def control(fig: FigureBase, ctx: _Context) -> None:
    names, units = names_and_units(ctx.system.plant, "input")
    _quantity_rows(fig, ctx, ctx.s["u"], names, units, "Control", "$u$")


def value(fig: FigureBase, ctx: _Context) -> None:
    row = _rows(fig, 1, ctx, "Value")[0]
    _series(row, ctx.s["t"], ctx.s["value"][..., None], None, ctx)
    row[0].set_ylabel(r"$\hat{V}$")
    _fit_transient(row, ctx)
    if ctx.many:
        _legend(row, ctx, extra=[Line2D([], [], color="C0", label="$\\hat{V}$")])


def _identical_columns(values: np.ndarray) -> list[list[int]]:
    """Columns of values (B, T, k) grouped where they are equal everywhere (NaN equal to NaN)."""
    groups: list[list[int]] = []
    for i in range(values.shape[2]):
        for group in groups:
            if np.allclose(values[:, :, group[0]], values[:, :, i], rtol=1e-12, atol=0.0, equal_nan=True):
                group.append(i)
                break
        else:
            groups.append([i])
    return groups


def _truths(ctx: _Context, names: list[str]) -> tuple[np.ndarray, list[str]]:
    """The true values drawn beside theta_hat, (B, T, k), one line for identical ones, and their labels."""
    s, p = ctx.s, ctx.system.plant.p
    if "true_inverse_depth" in s and s["true_inverse_depth"].shape[2] != p:  # one theta for N depths: draw them
        values = s["true_inverse_depth"]
        base = [f"1/Z_{{{i + 1}}}" for i in range(values.shape[2])]
    else:
        values, base = s["theta_true"], names
    lines, labels = [], []
    for group in _identical_columns(values):
        lines.append(values[:, :, group[0]])
        if len(group) == 1:
            labels.append(_math(base[group[0]]) + " (true)")
        elif len(group) == values.shape[2] and base is not names:
            labels.append(r"$1/Z_i$, every $i$ (true)")
        else:
            labels.append(", ".join(_math(base[i]) for i in group) + " (true)")
    return np.stack(lines, axis=-1), labels


def _parameter_rows(ctx: _Context) -> int:
    return len(_groups(names_and_units(ctx.system.plant, "param")[1]))


def parameters(fig: FigureBase, ctx: _Context) -> None:
    """theta_hat with the truth for one run; the estimation error theta_hat - theta for a batch."""
    names, units = names_and_units(ctx.system.plant, "param")
    s, t = ctx.s, ctx.s["t"]
    if ctx.runs > 1:
        errors = s["theta_hat"] - s["theta_true"]
        labels = [_math(_decorated("hat", name) + " - " + name) for name in names]
        groups = _groups(units)
        rows = _rows(fig, len(groups), ctx, "Parameter estimation error")
        for row, (unit, indices) in zip(rows, groups):
            for ax in row:
                ax.axhline(0.0, color="k", linewidth=0.5)
            _series(row, t, errors[:, :, indices], [labels[i] for i in indices], ctx,
                    colors=[f"C{i % 10}" for i in indices])
            row[0].set_ylabel(_with_unit(r"$\hat{\theta} - \theta$", unit))
            _fit_transient(row, ctx)
            _legend(row, ctx)
        return
    groups = _groups(units)
    rows = _rows(fig, len(groups), ctx, "Parameter estimates")
    truths, truth_labels = _truths(ctx, names)
    for row, (unit, indices) in zip(rows, groups):
        colors = [f"C{i % 10}" for i in indices]
        _series(row, t, s["theta_hat"][:, :, indices], [_math(_decorated("hat", names[i])) for i in indices], ctx,
                colors=colors)
        if len(groups) == 1:  # every truth belongs to this row
            truth_colors = colors if truths.shape[2] == len(indices) else ["k"] * truths.shape[2]
            _series(row, t, truths, truth_labels, ctx, colors=truth_colors, linestyle="--")
        else:
            _series(row, t, truths[:, :, indices], [truth_labels[i] for i in indices], ctx, colors=colors,
                    linestyle="--")
        row[0].set_ylabel(_with_unit(r"$\hat{\theta}$", unit))
        _fit_transient(row, ctx)
        _legend(row, ctx)


def _final(values: np.ndarray) -> np.ndarray:
    """The last finite value of each signal of values (B, T, k): run 0's, or the median over runs for many."""
    finite = np.isfinite(values).all(axis=2)  # (B, T)
    last = np.where(finite.any(axis=1), values.shape[1] - 1 - np.argmax(finite[:, ::-1], axis=1), 0)
    ends = values[np.arange(values.shape[0]), last]  # (B, k)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(ends, axis=0) if values.shape[0] > style.FAINT_RUNS else ends[0]


def top_terms(final: np.ndarray, count: int = style.TOP_WEIGHTS, w_star: np.ndarray | None = None) -> list[int]:
    """The indices of the ``count`` weights largest in magnitude at the end (or in W*, where known), largest first."""
    size = np.abs(np.nan_to_num(final, nan=0.0))
    if w_star is not None:
        size = np.maximum(size, np.abs(w_star))
    return [int(k) for k in np.argsort(-size, kind="stable")[:count]]


def _weights(fig: FigureBase, ctx: _Context, key: str, title: str, symbol: str) -> None:
    values = ctx.s[key]
    count = values.shape[2]
    basis = ctx.system.basis
    state_names = names_and_units(ctx.system.plant, "state")[0]
    try:
        terms = basis.feature_labels([_decorated("bar", name) for name in state_names])
    except (AttributeError, TypeError, IndexError):  # a user basis without labels
        terms = [rf"\phi_{{{k + 1}}}" for k in range(count)]
    named = top_terms(_final(values), w_star=ctx.w_star)
    order = named + [k for k in range(count) if k not in named]  # named first: their legend order, their colours
    colors = {k: f"C{j % 10}" for j, k in enumerate(named)}
    row = _rows(fig, 1, ctx, title)[0]
    faint = [k not in colors for k in order]
    _series(row, ctx.s["t"], values[:, :, order], [_math(terms[k]) if k in colors else None for k in order], ctx,
            colors=[colors.get(k, style.OTHER_COLOR) for k in order], faint=faint)
    extra = []
    if count > len(named):
        extra.append(Line2D([], [], color=style.OTHER_COLOR, linewidth=style.FAINT_WIDTH,
                            label=f"{count - len(named)} other terms"))
    if ctx.w_star is not None:
        for k in named:
            for ax in row:
                ax.axhline(ctx.w_star[k], color=colors[k], linestyle="--", linewidth=0.8)
        extra.append(Line2D([], [], color="k", linestyle="--", linewidth=0.8, label="$W^*$ (optimal)"))
    row[0].set_ylabel(symbol)
    _fit_transient(row, ctx)
    title = "terms by final size" if count > len(named) else None
    if ctx.many:
        title = f"median and 10-90 % of {ctx.runs} runs" + (f",\n{title}" if title else "")
    _legend(row, ctx, extra=extra, title=title)


def critic_weights(fig: FigureBase, ctx: _Context) -> None:
    _weights(fig, ctx, "Wc", "Critic weights", r"$\hat{W}_c$")


def actor_weights(fig: FigureBase, ctx: _Context) -> None:
    _weights(fig, ctx, "Wa", "Actor weights", r"$\hat{W}_a$")


def feature_error_norm(fig: FigureBase, ctx: _Context) -> None:
    row = _rows(fig, 1, ctx, "Norm of the feature errors")[0]
    _series(row, ctx.s["t"], np.linalg.norm(ctx.s["xbar"], axis=-1)[..., None], None, ctx)
    units = {unit for unit in names_and_units(ctx.system.plant, "state")[1]}
    row[0].set_ylabel(_with_unit(r"$\Vert\bar{x}\Vert$", units.pop() if len(units) == 1 else None))
    _fit_transient(row, ctx)
    if ctx.many:
        _legend(row, ctx, extra=[Line2D([], [], color="C0", label=r"$\Vert\bar{x}\Vert$")])


def _norm_symbol(names: list[str]) -> str:
    """The symbol of a group of inputs: the common base of v_x, v_y, v_z is v; none common, u."""
    bases = {name.partition("_")[0] for name in names}
    return bases.pop() if len(bases) == 1 else "u"


def velocity_norms(fig: FigureBase, ctx: _Context) -> None:
    """The norm of each group of inputs of one unit (IBVS: |v| in m/s, |w| in rad/s), a row each."""
    names, units = names_and_units(ctx.system.plant, "input")
    groups = _groups(units)
    rows = _rows(fig, len(groups), ctx, "Control velocities")
    for j, (row, (unit, indices)) in enumerate(zip(rows, groups)):
        symbol = rf"$\Vert {_norm_symbol([names[i] for i in indices])}\Vert$"
        norms = np.linalg.norm(ctx.s["u"][..., indices], axis=-1)[..., None]
        _series(row, ctx.s["t"], norms, [symbol], ctx, colors=[f"C{j % 10}"])
        row[0].set_ylabel(_with_unit(symbol, unit))
        _fit_transient(row, ctx)
        if ctx.many:
            _legend(row, ctx)


def image_plane(fig: FigureBase, ctx: _Context) -> None:
    pixels, goal = ctx.pixels, ctx.goal_pixels
    width, height = ctx.camera.image_size
    ax = fig.subplots()
    ax.add_patch(plt.Rectangle((0, 0), width, height, fill=False, color="0.5", linewidth=0.8))
    for i in range(pixels.shape[2]):
        color = f"C{i % 10}"
        for run in range(1, min(pixels.shape[0], style.FAINT_RUNS)):
            ax.plot(pixels[run, :, i, 0], pixels[run, :, i, 1], color=color, alpha=style.FAINT_ALPHA,
                    linewidth=style.FAINT_WIDTH)
        ax.plot(pixels[0, :, i, 0], pixels[0, :, i, 1], color=color, label=f"point {i + 1}")
        ax.plot(*pixels[0, 0, i], "o", color=color, markersize=4)
        ax.plot(*goal[i], "x", color="k", markersize=5)
    ax.plot([], [], "o", color="0.3", markersize=4, label="start")
    ax.plot([], [], "x", color="k", markersize=5, label="goal")
    ax.set(xlabel="u (px)", ylabel="v (px)", xlim=(-0.02 * width, 1.02 * width),
           ylim=(1.02 * height, -0.02 * height), aspect="equal")
    fig.suptitle("Feature trajectories" + (f" (first {min(pixels.shape[0], style.FAINT_RUNS)} runs)"
                                           if pixels.shape[0] > 1 else ""))
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)


@dataclass(frozen=True)
class Panel:
    """A panel: how many rows of axes it draws (for the combined figures' heights) and how it draws them."""

    draw: Callable[[FigureBase, _Context], None]
    rows: Callable[[_Context], int] = lambda ctx: 1


PANELS: dict[str, Panel] = {"regulation_errors": Panel(regulation_errors, _state_rows),
                            "control": Panel(control, _input_rows), "value": Panel(value),
                            "parameters": Panel(parameters, _parameter_rows),
                            "critic_weights": Panel(critic_weights), "actor_weights": Panel(actor_weights)}
IMAGE_PANELS: dict[str, Panel] = {"feature_error_norm": Panel(feature_error_norm),
                                  "velocity_norms": Panel(velocity_norms, _input_rows), "value": Panel(value),
                                  "parameters": Panel(parameters, _parameter_rows),
                                  "critic_weights": Panel(critic_weights), "actor_weights": Panel(actor_weights)}
FIGURES = {"fig_regulation": 0, "fig_learning": 3}  # the paper's two figures: panels 0-2 and 3-5


def _height(rows: int) -> float:
    return style.ROW_HEIGHT * rows + 0.45  # the title and the time label


def _context(samples: Mapping[str, torch.Tensor | np.ndarray], system: ClosedLoop, camera: PinholeCamera | None,
             settings: OutputSettings) -> _Context:
    s = masked({key: value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
                for key, value in samples.items()})
    from aac_torch.metrics import optimal_critic_weights  # noqa: PLC0415 - metrics imports the TensorBoard writer

    xbar = samples["xbar"]
    with torch.no_grad():  # a V* given as a function is projected on the samples' errors (before masking)
        w_star = optimal_critic_weights(system, xbar if isinstance(xbar, torch.Tensor) else torch.as_tensor(xbar))
    if w_star is not None:
        w_star = w_star.detach().cpu().numpy()
        if w_star.ndim == 2:  # per-run parameters: the W* of the drawn run, or the median of the batch's
            w_star = np.median(w_star, axis=0) if s["xbar"].shape[0] > style.FAINT_RUNS else w_star[0]
    pixels = goal = None
    if camera is not None:
        with torch.no_grad():
            pixels = camera.pixels_from_features(torch.as_tensor(s["x"])).numpy()
            goal = camera.pixels_from_features(system.x_desired.detach().cpu()).numpy()
    return _Context(s=s, system=system, camera=camera, window=transient_window(s, settings.figures_window),
                    w_star=w_star, pixels=pixels, goal_pixels=goal)


def build_figures(samples: Mapping[str, torch.Tensor | np.ndarray], system: ClosedLoop,
                  camera: PinholeCamera | None = None, *, settings: OutputSettings | None = None) -> dict[str, Figure]:
    """The figures of :func:`write_figures`, by file stem, not saved: for a caller that shows, logs or tests them.

    They are drawn in the paper style (:data:`aac_torch.outputs.style.RC`) with constrained layout, which keeps every
    label and legend inside the figure (so ``bbox_inches="tight"`` is not needed: it draws a figure twice); close
    them when done (``plt.close(fig)``).
    """
    with matplotlib.rc_context(style.RC):
        return _build(samples, system, camera, settings or OutputSettings())


def _panels(ctx: _Context) -> dict[str, Panel]:
    return dict(PANELS if ctx.camera is None else IMAGE_PANELS)


def _members(ctx: _Context, first: int) -> list[str]:
    """The panels of the combined figure that starts at panel ``first``."""
    return list(_panels(ctx))[first:first + 3]


def _panel_width(ctx: _Context) -> float:
    """A panel's width, and so its combined figure's: the page with the transient column, else 1.3 columns."""
    return style.PAGE_WIDTH if ctx.window else style.COLUMN_WIDTH * 1.3


def _panel_figure(ctx: _Context, name: str) -> Figure:
    panel = _panels(ctx)[name]
    fig = plt.figure(figsize=(_panel_width(ctx), _height(panel.rows(ctx))), layout="constrained")
    panel.draw(fig, ctx)
    return fig


def _image_plane_figure(ctx: _Context) -> Figure:
    fig = plt.figure(figsize=style.IMAGE_PLANE_SIZE, layout="constrained")
    image_plane(fig, ctx)
    return fig


def _combined_figure(ctx: _Context, first: int) -> Figure:
    """The paper's three-panel figure as one vector figure: its panels as subfigures, one above the other."""
    members = _members(ctx, first)
    heights = [_height(_panels(ctx)[member].rows(ctx)) for member in members]
    fig = plt.figure(figsize=(_panel_width(ctx), sum(heights)), layout="constrained")
    for subfigure, member in zip(fig.subfigures(len(members), 1, height_ratios=heights), members):
        _panels(ctx)[member].draw(subfigure, ctx)
    return fig


def _build(samples, system, camera, settings: OutputSettings) -> dict[str, Figure]:
    ctx = _context(samples, system, camera, settings)
    figures = {name: _panel_figure(ctx, name) for name in _panels(ctx)}
    if camera is not None:
        figures["image_plane"] = _image_plane_figure(ctx)
    for name, first in FIGURES.items():
        figures[name] = _combined_figure(ctx, first)
    return figures


def optimal_figure(samples: Mapping[str, torch.Tensor | np.ndarray], system: ClosedLoop,
                   optimal: Mapping[str, np.ndarray], policy: Mapping[str, np.ndarray] | None = None,
                   window: float | None = None) -> Figure:
    """Run 0's learned trajectory (solid), its final policy rolled out alone (dashed, where evaluated) and the
    optimal open-loop one (dotted, black; ``optimal``: t (K,), x (B, K, n), u (B, K, m) as optimal.npz holds
    them): each state and each input against time, one row of axes per component. Beside the full horizon, a
    column shows the transient: ``window`` seconds (``output.figures_window``), or where the optimal state settles
    (:func:`transient_window` of the optimum)."""
    s = {key: value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
         for key, value in samples.items()}
    plant = system.plant
    goal = system.x_desired.detach().cpu().numpy()
    window = transient_window({"t": optimal["t"], "xbar": optimal["x"][:1] - goal}, window)
    rows = [("x", i, *label) for i, label in enumerate(zip(*names_and_units(plant, "state")))] + \
           [("u", j, *label) for j, label in enumerate(zip(*names_and_units(plant, "input")))]
    columns = 2 if window else 1
    width = style.PAGE_WIDTH * 0.72 if window else style.COLUMN_WIDTH * 1.3
    fig, axes = plt.subplots(len(rows), columns, sharex="col", sharey="row", figsize=(width, 0.9 * len(rows) + 0.6),
                             layout="constrained", squeeze=False)
    for row, (kind, index, name, unit) in zip(axes, rows):
        for ax in row:
            ax.plot(s["t"], s[kind][0, :, index], label="learning (J)")
            if policy is not None:
                ax.plot(policy["t"], policy[kind][0, :, index], "--", label="learned policy (J_policy)")
            ax.plot(optimal["t"], optimal[kind][0, :, index], ":", color="k", label="optimal (J*)")
        row[0].set_ylabel(_with_unit(_math(name), unit))
    if window:
        axes[0, 1].set_xlim(0, window)
        axes[0, 1].set_title(f"first {window:g} s")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside upper center", ncol=3)
    return fig


def write_figures(directory: Path, samples: Mapping[str, torch.Tensor], system: ClosedLoop,
                  camera: PinholeCamera | None = None, *, settings: OutputSettings | None = None,
                  dpi: float | None = None, optimal: Mapping[str, np.ndarray] | None = None,
                  policy: Mapping[str, np.ndarray] | None = None) -> list[Path]:
    """One file per panel and the paper's two three-panel figures, each run drawn where it was integrated
    (``samples["valid"]``, see :func:`masked`).

    Parameters
    ----------
    directory : Path
        The folder to write (created if need be).
    samples : mapping of str to Tensor
        A run's samples (:attr:`aac_torch.SimulationResult.samples`).
    system : ClosedLoop
        The closed loop that made them: the plant's names and units, the basis's terms, W* where known.
    camera : PinholeCamera, optional
        An image-based experiment's camera: the IBVS panels and the image plane, in pixels.
    settings : OutputSettings, optional
        ``output.figure_format``, ``output.figures_window`` and ``output.figure_processes`` (defaults: png,
        automatic, 2).
    dpi : float, optional
        The PNGs' resolution; default ``style.DPI``.
    optimal, policy : mapping of str to ndarray, optional
        The optimal trajectories (optimal.npz) and the learned policy's rollouts: with ``optimal``, also
        ``optimal`` (:func:`optimal_figure`).

    Returns
    -------
    list of Path
        The files written.
    """
    settings = settings or OutputSettings()
    if settings.figure_format != "png":  # vector files: each figure drawn whole
        with matplotlib.rc_context(style.RC):
            figures = _build(samples, system, camera, settings)
            if optimal is not None:
                figures["optimal"] = optimal_figure(samples, system, optimal, policy, settings.figures_window)
            return save_figures(figures, directory, settings, dpi)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    dpi = dpi or style.DPI
    with matplotlib.rc_context(style.RC), shared_mathtext():
        ctx = _context(samples, system, camera, settings)  # the work with torch: none is left to the processes
        panels = _panels(ctx)
        names = sorted(panels, key=lambda name: -panels[name].rows(ctx))  # the largest first: even shares
        drawing = {name: functools.partial(_panel_figure, ctx, name) for name in names}
        if camera is not None:
            drawing["image_plane"] = functools.partial(_image_plane_figure, ctx)
        if optimal is not None:
            drawing["optimal"] = functools.partial(optimal_figure, samples, system, optimal, policy,
                                                   settings.figures_window)
        pieces = [functools.partial(_write_png_of, make, directory / f"{name}.png", dpi)
                  for name, make in drawing.items()]
        pixels = dict(zip(drawing, forked.at_once(pieces, settings.figure_processes)))
        combined = {name: np.concatenate([pixels[member] for member in _members(ctx, first)])
                    for name, first in FIGURES.items()}  # the panels share a width: each is drawn once
        forked.at_once([functools.partial(write_whole, directory / f"{name}.png", functools.partial(
            matplotlib.image.imsave, arr=image, format="png", origin="upper", dpi=dpi))
            for name, image in combined.items()], settings.figure_processes)
    order = [*panels, *(name for name in drawing if name not in panels), *combined]
    return [directory / f"{name}.png" for name in order]


def _write_png_of(make: Callable[[], Figure], path: Path, dpi: float) -> np.ndarray:
    """The figure ``make()`` drawn as the PNG ``path`` and closed; its pixels (H, W, 4)."""
    fig = make()
    try:
        return _write_png(fig, path, dpi)
    finally:
        plt.close(fig)


def save_figures(figures: Mapping[str, Figure], directory: str | Path, settings: OutputSettings,
                 dpi: float | None = None) -> list[Path]:
    """Write each figure as ``<directory>/<name>.<output.figure_format>`` (the folder made if need be) and close
    them all, written or not; the files written.

    A PNG is drawn once (:func:`_write_png`), and the formulas are parsed once for all the figures
    (:func:`shared_mathtext`); constrained layout keeps every label and legend inside the figure, so no tight
    bounding box (another draw, to measure it) is needed."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    try:
        with matplotlib.rc_context(style.RC), shared_mathtext():
            for name, fig in figures.items():
                written.append(directory / f"{name}.{settings.figure_format}")
                if settings.figure_format == "png":
                    _write_png(fig, written[-1], dpi or style.DPI)
                else:
                    write_whole(written[-1], functools.partial(fig.savefig, dpi=dpi or style.DPI, bbox_inches=None))
    finally:
        for fig in figures.values():
            plt.close(fig)
    return written


def _write_png(fig: Figure, path: Path, dpi: float) -> np.ndarray:
    """``fig`` as a PNG of ``dpi``, drawn once: the layout engine runs at the start of the draw, as on a screen.
    (``savefig`` draws a figure that has a layout engine twice, the first time with the output disabled, to run the
    layout before the draw that it then makes without it; that first pass cost as much as the second.)"""
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    previous = fig.dpi
    fig.dpi = dpi
    try:
        canvas.draw()
        pixels = np.asarray(canvas.buffer_rgba())
        write_whole(Path(path), functools.partial(matplotlib.image.imsave, arr=pixels, format="png", origin="upper",
                                                  dpi=dpi))
        return pixels
    finally:
        fig.dpi = previous


@contextlib.contextmanager
def shared_mathtext() -> Iterator[None]:
    """Within the block, a formula (``$\\hat{W}_c$``) is parsed once for every figure drawn. matplotlib caches the
    parse per renderer, and every figure saved has a renderer of its own, so each label, legend entry and tick of
    each figure was parsed again (pyparsing: about a third of the drawing). The parse depends only on the cache's
    key (output type, text, dpi, font, antialiasing, glyph flags), so one cache serves all renderers. Where
    matplotlib's parser is not the cached method this was written for (3.7 to 3.11), nothing changes."""
    parser = matplotlib.mathtext.MathTextParser
    cached = parser.__dict__.get("_parse_cached")
    parse = getattr(cached, "__wrapped__", None)
    if parse is None:
        yield
        return
    results: dict = {}

    def shared(self, *key):
        key = (self._output_type, *key)
        if key not in results:
            results[key] = parse(self, *key[1:])
        return results[key]

    parser._parse_cached = shared
    try:
        yield
    finally:
        parser._parse_cached = cached
