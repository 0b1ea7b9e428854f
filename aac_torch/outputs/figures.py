"""The paper's figure panels from a run's samples, as PNGs a reader can put in a paper.

State-space experiments (the paper's Figs. 3 and 4, WMR): regulation errors, control, value, parameter estimates with
the truth, critic weights and actor weights. Image-based experiments (Figs. 1 and 2, IBVS): the norm of the feature
errors, the norms of the linear and angular velocities, value, theta_hat with the true inverse depths, critic and
actor weights, and the feature trajectories in the image plane, in pixels. One PNG per panel and the paper's two
three-panel figures. With B > 1 run 0 is drawn and the other runs faintly behind it; with more than FAINT_RUNS
runs, the median over the batch and its 10-90 % band. A run frozen when it diverged is drawn up to where it froze
(:func:`masked`), not as a flat line to t_final.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Callable, Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from aac_torch.closed_loop import ClosedLoop  # noqa: E402
from aac_torch.plants.camera import PinholeCamera  # noqa: E402

Panel = Callable[[plt.Axes, dict[str, np.ndarray], ClosedLoop], None]
DPI = 200
FAINT_RUNS = 20  # a batch of more runs is drawn as median and percentile band; the image plane shows its first ones


def masked(samples: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The samples with NaN wherever ``valid`` (B, T) is False, so a frozen run's line stops where it froze; ``t``,
    ``valid`` and samples without a mask are returned as they are."""
    valid = samples.get("valid")
    if valid is None or bool(valid.all()):
        return dict(samples)
    out = {}
    for key, value in samples.items():
        if key in ("t", "valid") or value.ndim < 2 or value.shape[:2] != valid.shape:
            out[key] = value
            continue
        mask = valid.reshape(*valid.shape, *[1] * (value.ndim - 2))
        out[key] = np.where(mask, value.astype(np.result_type(value.dtype, np.float32)), np.nan)
    return out


def _math(name: str) -> str:
    return f"${name}$"


def _lines(ax: plt.Axes, t: np.ndarray, values: np.ndarray, labels: list[str] | None, linestyle: str = "-",
           colors: list | None = None) -> None:
    """values: (B, T, k). Up to FAINT_RUNS runs: run 0 in full, the rest faint. More: the median over the batch
    and the band between its 10th and 90th percentiles."""
    colors = colors or [f"C{j % 10}" for j in range(values.shape[2])]
    many = values.shape[0] > FAINT_RUNS
    for i in range(values.shape[2]):
        label = labels[i] if labels else None
        if many:
            with warnings.catch_warnings():  # a time at which every run has frozen has no quantiles: a gap
                warnings.simplefilter("ignore", RuntimeWarning)
                low, median, high = np.nanquantile(values[:, :, i], [0.1, 0.5, 0.9], axis=0)
            ax.fill_between(t, low, high, color=colors[i], alpha=0.25, linewidth=0)
            ax.plot(t, median, linestyle=linestyle, color=colors[i], label=label, linewidth=1.3)
            continue
        for run in range(1, values.shape[0]):
            ax.plot(t, values[run, :, i], color=colors[i], alpha=0.15, linewidth=0.6)
        ax.plot(t, values[0, :, i], linestyle=linestyle, color=colors[i], label=label, linewidth=1.3)
    if labels and len(labels) <= 12:
        ax.legend(fontsize=8, ncol=1 + len(labels) // 6,
                  title=f"median, 10-90 % of {values.shape[0]} runs" if many else None, title_fontsize=7)


def regulation_errors(ax, s, system):
    names = system.plant.state_names or [f"x_{i + 1}" for i in range(system.plant.n)]
    _lines(ax, s["t"], s["xbar"], [_math(r"\bar{" + "{" + name + "}" + "}") for name in names])
    ax.set(title="Regulation errors", xlabel="time (s)", ylabel=r"$\bar{x}$")


def control(ax, s, system):
    names = system.plant.input_names or [f"u_{i + 1}" for i in range(system.plant.m)]
    _lines(ax, s["t"], s["u"], [_math(name) for name in names])
    ax.set(title="Control", xlabel="time (s)", ylabel="u")


def value(ax, s, system):
    _lines(ax, s["t"], s["value"][..., None], None)
    ax.set(title="Value", xlabel="time (s)", ylabel=r"$\hat{V}$")


def parameters(ax, s, system):
    names = system.plant.param_names or [rf"\theta_{i + 1}" for i in range(system.plant.p)]
    colors = [f"C{i % 10}" for i in range(system.plant.p)]
    _lines(ax, s["t"], s["theta_hat"], [_math(r"\hat{" + name + "}") for name in names], colors=colors)
    if "true_inverse_depth" in s and s["true_inverse_depth"].shape[2] != system.plant.p:
        depths = s["true_inverse_depth"]
        _lines(ax, s["t"], depths, [f"$1/Z_{i + 1}$ (true)" for i in range(depths.shape[2])], linestyle="--",
               colors=[f"C{(i + system.plant.p) % 10}" for i in range(depths.shape[2])])
    else:
        _lines(ax, s["t"], s["theta_true"], [_math(name) + " (true)" for name in names], linestyle="--",
               colors=colors)
    ax.set(title="Parameter estimates", xlabel="time (s)", ylabel=r"$\hat{\theta}$")


def critic_weights(ax, s, system):
    _lines(ax, s["t"], s["Wc"], [rf"$W_{{c,{k + 1}}}$" for k in range(s["Wc"].shape[2])])
    ax.set(title="Critic weights", xlabel="time (s)", ylabel=r"$\hat{W}_c$")


def actor_weights(ax, s, system):
    _lines(ax, s["t"], s["Wa"], [rf"$W_{{a,{k + 1}}}$" for k in range(s["Wa"].shape[2])])
    ax.set(title="Actor weights", xlabel="time (s)", ylabel=r"$\hat{W}_a$")


def feature_error_norm(ax, s, system):
    _lines(ax, s["t"], np.linalg.norm(s["xbar"], axis=-1)[..., None], None)
    ax.set(title="Norm of the feature errors", xlabel="time (s)", ylabel=r"$\Vert\bar{x}\Vert$")


def velocity_norms(ax, s, system):
    norms = np.stack([np.linalg.norm(s["u"][..., :3], axis=-1), np.linalg.norm(s["u"][..., 3:], axis=-1)], -1)
    _lines(ax, s["t"], norms, [r"$\Vert v\Vert$ (m/s)", r"$\Vert\omega\Vert$ (rad/s)"])
    ax.set(title="Control velocities", xlabel="time (s)", ylabel="norm")


def image_plane(ax, s, system, camera: PinholeCamera):
    pixels = camera.pixels_from_features(torch.as_tensor(s["x"])).numpy()  # (B, T, N, 2)
    goal = camera.pixels_from_features(system.x_desired.cpu()).numpy()
    width, height = camera.image_size
    ax.add_patch(plt.Rectangle((0, 0), width, height, fill=False, color="0.5", linewidth=0.8))
    for i in range(pixels.shape[2]):
        for run in range(1, min(pixels.shape[0], FAINT_RUNS)):
            ax.plot(pixels[run, :, i, 0], pixels[run, :, i, 1], color=f"C{i}", alpha=0.15, linewidth=0.6)
        ax.plot(pixels[0, :, i, 0], pixels[0, :, i, 1], color=f"C{i}", linewidth=1.3, label=f"point {i + 1}")
        ax.plot(*pixels[0, 0, i], "o", color=f"C{i}", markersize=5)
        ax.plot(*goal[i], "x", color="k", markersize=7)
    ax.plot([], [], "o", color="0.3", label="start")
    ax.plot([], [], "x", color="k", label="goal")
    ax.set(title="Feature trajectories", xlabel="u (px)", ylabel="v (px)", xlim=(-0.02 * width, 1.02 * width),
           ylim=(1.02 * height, -0.02 * height), aspect="equal")
    ax.legend(fontsize=8)


PANELS: dict[str, Panel] = {"regulation_errors": regulation_errors, "control": control, "value": value,
                            "parameters": parameters, "critic_weights": critic_weights,
                            "actor_weights": actor_weights}
IMAGE_PANELS: dict[str, Panel] = {"feature_error_norm": feature_error_norm, "velocity_norms": velocity_norms,
                                  "value": value, "parameters": parameters, "critic_weights": critic_weights,
                                  "actor_weights": actor_weights}
FIGURES = {"fig_regulation": 0, "fig_learning": 3}  # the paper's two figures: panels 0-2 and 3-5


def write_figures(directory: Path, samples: dict[str, torch.Tensor], system: ClosedLoop,
                  camera: PinholeCamera | None = None) -> list[Path]:
    """One PNG per panel and the paper's two three-panel figures, each run drawn where it was integrated
    (``samples["valid"]``, see :func:`masked`). Returns the files written."""
    panels = dict(PANELS if camera is None else IMAGE_PANELS)
    order = list(panels)
    if camera is not None:
        panels["image_plane"] = lambda ax, s, system: image_plane(ax, s, system, camera)
    directory.mkdir(parents=True, exist_ok=True)
    s = masked({key: value.detach().cpu().numpy() for key, value in samples.items()})
    written = []
    for name, draw in panels.items():
        fig, ax = plt.subplots(figsize=(5, 5) if name == "image_plane" else (4.5, 3.4), constrained_layout=True)
        draw(ax, s, system)
        ax.grid(alpha=0.3)
        written.append(directory / f"{name}.png")
        fig.savefig(written[-1], dpi=DPI)
        plt.close(fig)
    for name, first in FIGURES.items():
        members = order[first:first + 3]
        fig, axes = plt.subplots(1, len(members), figsize=(13, 3.6), constrained_layout=True)
        for ax, member in zip(axes, members):
            panels[member](ax, s, system)
            ax.grid(alpha=0.3)
        written.append(directory / f"{name}.png")
        fig.savefig(written[-1], dpi=DPI)
        plt.close(fig)
    return written
