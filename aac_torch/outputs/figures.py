"""The paper's figure panels from a run's samples, as PNGs a reader can put in a paper.

Panels (Figs. 3 and 4 of the paper for the WMR; Figs. 1 and 2 for IBVS): regulation errors, control, value,
parameter estimates with the truth, critic weights and actor weights; one PNG each, and the two three-panel figures.
With B > 1 run 0 is drawn and the other runs faintly behind it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from aac_torch.closed_loop import ClosedLoop  # noqa: E402

Panel = Callable[[plt.Axes, dict[str, np.ndarray], ClosedLoop], None]
DPI = 200


def _math(name: str) -> str:
    return f"${name}$"


def _lines(ax: plt.Axes, t: np.ndarray, values: np.ndarray, labels: list[str] | None, linestyle: str = "-",
           colors: list | None = None) -> None:
    """values: (B, T, k). Run 0 in full, the rest faint."""
    for run in range(1, values.shape[0]):
        for i in range(values.shape[2]):
            ax.plot(t, values[run, :, i], color=f"C{i % 10}", alpha=0.15, linewidth=0.6)
    for i in range(values.shape[2]):
        ax.plot(t, values[0, :, i], linestyle=linestyle, color=(colors or [f"C{j % 10}" for j in range(values.shape[2])])[i],
                label=labels[i] if labels else None, linewidth=1.3)
    if labels and len(labels) <= 12:
        ax.legend(fontsize=8, ncol=1 + len(labels) // 6)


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
    _lines(ax, s["t"], s["theta_true"], [_math(name) + " (true)" for name in names], linestyle="--", colors=colors)
    ax.set(title="Parameter estimates", xlabel="time (s)", ylabel=r"$\hat{\theta}$")


def critic_weights(ax, s, system):
    _lines(ax, s["t"], s["Wc"], [rf"$W_{{c,{k + 1}}}$" for k in range(s["Wc"].shape[2])])
    ax.set(title="Critic weights", xlabel="time (s)", ylabel=r"$\hat{W}_c$")


def actor_weights(ax, s, system):
    _lines(ax, s["t"], s["Wa"], [rf"$W_{{a,{k + 1}}}$" for k in range(s["Wa"].shape[2])])
    ax.set(title="Actor weights", xlabel="time (s)", ylabel=r"$\hat{W}_a$")


PANELS: dict[str, Panel] = {"regulation_errors": regulation_errors, "control": control, "value": value,
                            "parameters": parameters, "critic_weights": critic_weights,
                            "actor_weights": actor_weights}
FIGURES = {"fig_regulation": ("regulation_errors", "control", "value"),
           "fig_learning": ("parameters", "critic_weights", "actor_weights")}


def write_figures(directory: Path, samples: dict[str, torch.Tensor], system: ClosedLoop,
                  panels: dict[str, Panel] | None = None) -> list[Path]:
    """One PNG per panel and the paper's two three-panel figures. Returns the files written."""
    panels = panels or PANELS
    directory.mkdir(parents=True, exist_ok=True)
    s = {key: value.detach().cpu().numpy() for key, value in samples.items()}
    written = []
    for name, draw in panels.items():
        fig, ax = plt.subplots(figsize=(4.5, 3.4), constrained_layout=True)
        draw(ax, s, system)
        ax.grid(alpha=0.3)
        written.append(directory / f"{name}.png")
        fig.savefig(written[-1], dpi=DPI)
        plt.close(fig)
    for name, members in FIGURES.items():
        fig, axes = plt.subplots(1, len(members), figsize=(13, 3.6), constrained_layout=True)
        for ax, member in zip(axes, members):
            panels[member](ax, s, system)
            ax.grid(alpha=0.3)
        written.append(directory / f"{name}.png")
        fig.savefig(written[-1], dpi=DPI)
        plt.close(fig)
    return written
