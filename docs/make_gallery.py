"""Make docs/gallery.md and docs/gallery/*.png: each figure of the paper runs, a Monte Carlo batch, an ablation
over the bases and a gain sweep over seeds, each with the command that made it.

    .venv/bin/python docs/make_gallery.py          # about two minutes on two cores

Each entry runs its command through the library (``aac.run(aac.build(aac.compose(...)), folder)``) and draws the
run's figures with :func:`aac_torch.outputs.figures.write_figures`, as PNGs at a web resolution; the ablation's
figure is drawn here from the three runs' samples, in the same style.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import aac_torch as aac  # noqa: E402
from aac_torch.outputs import style  # noqa: E402
from aac_torch.outputs.figures import masked, write_figures  # noqa: E402

DOCS = Path(__file__).resolve().parent
GALLERY = DOCS / "gallery"
DPI = 110  # web: a PAGE_WIDTH figure is about 790 px wide
QUIET = ("output.tensorboard=false", "output.figures=false", "output.progress=false")

# (name, title, overrides, the figures to show, what to look at)
RUNS = [
    ("wmr_paper", "Wheeled mobile robot (the paper's Figs. 3 and 4)", (), ("fig_regulation", "fig_learning"),
     "The default run. Position errors in m and the heading error in rad on axes of their own, v in m/s and "
     "omega in rad/s; the right column zooms on the transient. The weights' legends name the six quadratic "
     "terms of the paper's basis."),
    ("ibvs_paper", "Image-based visual servoing (the paper's Figs. 1 and 2)", ("experiment=ibvs_paper",),
     ("fig_regulation", "fig_learning", "image_plane"),
     "Four points driven to their goals in the image. Of the 36 weights of the full quadratic basis the six "
     "largest at the end are named, the other 30 drawn grey; the four equal true inverse depths are one dashed "
     "line."),
    ("monte_carlo", "Monte Carlo: 64 runs", ("batch=monte_carlo", "batch.size=64", "t_final=10"),
     ("fig_regulation", "fig_learning"),
     "64 initial states and true (a, b) drawn at once, integrated as one batch: the median and the translucent "
     "10-90 % band of each signal, and the estimation error theta_hat - theta instead of the estimates."),
    ("linear_optimal", "Validation against the optimal weights", ("experiment=linear_optimal",),
     ("fig_learning",),
     "The drift-free linear plant, whose optimal value is known: the critic and actor weights approach W* "
     "(dashed, in each term's colour)."),
]
ABLATION = ("basis=polynomial", "basis=rbf", "basis=mlp")


def _run(overrides: tuple[str, ...], folder: Path):
    experiment = aac.build(aac.compose(*overrides, *QUIET))
    result = aac.run(experiment, folder)
    return experiment, result


def _command(overrides: tuple[str, ...]) -> str:
    return " ".join(["aac-run", *overrides])


def _wrap(text: str) -> str:
    """Markdown paragraphs at the project's 120 columns."""
    return "\n\n".join(textwrap.fill(part, 120, break_on_hyphens=False) for part in text.split("\n\n"))


def _ablation_figure(runs: dict[str, dict[str, np.ndarray]], path: Path) -> None:
    """|(X, Y) error| in m and |psi error| in rad over time, one line per basis: the WMR run's units kept apart."""
    with matplotlib.rc_context(style.RC):
        fig, axes = plt.subplots(2, 1, figsize=(style.COLUMN_WIDTH * 1.3, 2 * style.ROW_HEIGHT + 0.5),
                                 sharex=True, layout="constrained")
        for j, (name, s) in enumerate(runs.items()):
            axes[0].plot(s["t"], np.linalg.norm(s["xbar"][0, :, :2], axis=-1), color=f"C{j}", label=name)
            axes[1].plot(s["t"], np.abs(s["xbar"][0, :, 2]), color=f"C{j}", label=name)
        axes[0].set_ylabel(r"$\Vert(\bar{X}, \bar{Y})\Vert$ (m)")
        axes[1].set_ylabel(r"$|\bar{\psi}|$ (rad)")
        axes[1].set_xlabel("time (s)")
        for ax in axes:
            ax.set_yscale("log")
        axes[0].legend(title="basis", loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
        fig.suptitle("Regulation errors by basis (WMR)")
        fig.savefig(path, dpi=DPI, bbox_inches="tight")
        plt.close(fig)


SWEEP = ("critic.gamma_c=2,5,10,20", "seed=0,1,2", "batch=monte_carlo", "batch.size=4", "t_final=5")
SUMMARY = ("--group-by", "critic.gamma_c", "--metrics", "cost,final_state_error", "--plot", "cost:critic.gamma_c")


def _sweep_section(folder: Path) -> str:
    """A gain sweep over three seeds through the real CLI, and aac-summarize's figures of it."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "aac_torch", "-m", *SWEEP, *QUIET, f"hydra.sweep.dir={folder}"],
                   check=True, capture_output=True)
    subprocess.run([sys.executable, "-m", "aac_torch.summarize", str(folder), *SUMMARY], check=True,
                   capture_output=True)
    images = []
    for source, name in ((folder / "cost_by_critic.gamma_c.png", "sweep_cost_by_gain.png"),
                         (folder / "xbar_norms.png", "sweep_xbar_norms.png")):
        shutil.copyfile(source, GALLERY / name)
        images.append(f"![sweep: {source.stem}](gallery/{name})")
    print(f"sweep: {time.perf_counter() - start:.0f} s")
    text = ("Four critic gains, three seeds each (a batch of four drawn runs per job): `aac-summarize "
            f"<sweep folder> {' '.join(SUMMARY)}` tabulates the cost's mean, standard deviation, median and 95 % "
            "t-interval over seeds and runs per gain, and draws the mean with its interval; `xbar_norms.png` shows "
            "run 0 of every job.")
    return f"## A gain sweep over seeds\n\n    aac-run -m {' '.join(SWEEP)}\n\n{_wrap(text)}\n\n" + "\n\n".join(images)


def main() -> None:
    if GALLERY.exists():
        shutil.rmtree(GALLERY)
    GALLERY.mkdir()
    sections = []
    with tempfile.TemporaryDirectory() as scratch:
        for name, title, overrides, shown, text in RUNS:
            start = time.perf_counter()
            experiment, result = _run(overrides, Path(scratch) / name)
            drawn = write_figures(Path(scratch) / name / "gallery", result.simulation.samples, experiment.system,
                                  experiment.camera, settings=experiment.output, dpi=DPI)
            images = []
            for path in drawn:
                if path.stem in shown:
                    target = GALLERY / f"{name}_{path.name}"
                    shutil.copyfile(path, target)
                    images.append(f"![{name}: {path.stem}](gallery/{target.name})")
            sections.append(f"## {title}\n\n    {_command(overrides)}\n\n{_wrap(text)}\n\n" + "\n\n".join(images))
            print(f"{name}: {time.perf_counter() - start:.0f} s")
        samples = {}
        for override in ABLATION:
            _, result = _run((override,), Path(scratch) / override.replace("=", "_"))
            samples[override.split("=")[1]] = masked({k: v.detach().cpu().numpy()
                                                      for k, v in result.simulation.samples.items()})
        _ablation_figure(samples, GALLERY / "ablation_bases.png")
        sweep = "aac-run -m basis=polynomial,rbf,mlp"
        text = ("The WMR run on the paper's polynomial basis, Gaussian radial basis functions and a fixed random "
                "network's features (the sweep's three jobs, run here one by one), on a log scale; drawn by "
                "`docs/make_gallery.py` from the runs' samples.")
        image = "![ablation](gallery/ablation_bases.png)"
        sections.append(f"## Ablation: the basis\n\n    {sweep}\n\n{_wrap(text)}\n\n{image}")
        sections.append(_sweep_section(Path(scratch) / "sweep"))
    size = sum(path.stat().st_size for path in GALLERY.iterdir())
    head = ("# Gallery\n\n[Contents](index.md)\n\nThe figures a run writes (`figures/` of its folder), each with the "
            "command that made it. Generated by `.venv/bin/python docs/make_gallery.py` from the tree; PNGs here at "
            f"{DPI} dpi, a run's own at {style.DPI} dpi or as PDF/SVG (`output.figure_format=pdf`). The transient "
            "column's length is `output.figures_window` (automatic by default); the style, for a two-column paper, "
            "is set in `aac_torch/outputs/style.py`. Every key: [configuration.md](configuration.md).\n\n")
    (DOCS / "gallery.md").write_text(_wrap(head.strip()) + "\n\n" + "\n\n".join(sections) + "\n")
    print(f"docs/gallery: {size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
