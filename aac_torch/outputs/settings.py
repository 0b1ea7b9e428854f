"""What a run writes besides metrics.json and trajectory.npz: the ``output`` node."""

from __future__ import annotations

from dataclasses import dataclass, replace

from aac_torch.errors import ConfigError, check_count
from aac_torch.outputs.style import FORMATS


def is_progress_setting(value: object) -> bool:
    """Whether ``value`` is a setting of ``output.progress``: true, false or "auto" (only on a terminal)."""
    return isinstance(value, bool) or (isinstance(value, str) and value == "auto")


@dataclass(frozen=True)
class OutputSettings:
    """The outputs of a run folder.

    Parameters
    ----------
    tensorboard : bool
        Write TensorBoard events (tb/) while the run goes.
    figures : bool | str
        Draw figures (figures/*.png, or the ``figure_format``) at the end of a run: true, false, or auto (the
        default): a run of its own draws them, the jobs of a sweep do not (their figures are most of a sweep's
        time, and ``aac-figures <sweep folder>`` draws them later from the job folders, the same pixels).
    figure_format : str
        The figures' file format: png (at 150 dpi), pdf or svg (vector graphics for a paper).
    figure_processes : int
        Processes that draw a run's PNGs at once: the run's and forked ones (Linux only, at most one per core); 1
        draws them all in the run's process.
    figures_window : float | None
        Seconds shown by the figures' transient column (beside the full horizon): null picks them, 1.5 times the
        time after which the error norm stays below 5 % of its start, and draws no transient column where that is
        more than half the horizon; a window of at least t_final draws none.
    progress : bool | str
        A progress bar over simulated time: true, false or auto (only on a terminal).
    tb_every : int
        Log every k-th sample to TensorBoard.
    histogram_every : int
        Histograms of Wc and Wa every k-th sample.
    max_samples : int
        Samples kept for trajectory.npz, figures and metrics, at least 3; a longer run keeps every 2nd, 4th, ...
        (memory stays flat: 1000 s at dt_sample 0.01 keeps every 16th); TensorBoard gets every one.
    checkpoint_every : float | None
        Write checkpoint.pt (everything the run needs to go on: ``aac-run resume=<run folder>``) every this many
        simulated seconds while the run goes; null writes one only when the run is interrupted. A run that ends
        removes it.
    compression : bool | str
        How trajectory.npz (and optimal.npz, policy.npz) are compressed: true deflates every array (zlib's fastest
        level: the smallest file), false none (the fastest write), auto (the default) the arrays that deflating at
        least halves (masks, true parameters, a shared probe), judged on a few pieces of each: a 256-run IBVS
        batch writes 650 MB in 2.2 s where true takes 16 s for 551 MB. ``np.load`` reads all three.
    """

    tensorboard: bool = True
    figures: bool | str = "auto"
    figure_format: str = "png"
    figure_processes: int = 2
    figures_window: float | None = None
    progress: bool | str = "auto"
    tb_every: int = 1
    histogram_every: int = 100
    max_samples: int = 10001
    checkpoint_every: float | None = None
    compression: bool | str = "auto"

    def __post_init__(self):
        if not isinstance(self.tensorboard, bool):
            raise ConfigError("tensorboard", "true or false", self.tensorboard)
        if not (isinstance(self.figures, bool) or self.figures == "auto"):
            raise ConfigError("figures", "true, false or auto", self.figures)
        if self.figure_format not in FORMATS:
            raise ConfigError("figure_format", f"one of {', '.join(FORMATS)}", self.figure_format)
        window = self.figures_window
        if window is not None and (isinstance(window, bool) or not isinstance(window, (int, float))
                                   or not 0 < window < float("inf")):
            raise ConfigError("figures_window", "a positive, finite number of seconds, or null (automatic)", window)
        if not is_progress_setting(self.progress):
            raise ConfigError("progress", "true, false or auto", self.progress)
        check_count("figure_processes", self.figure_processes)
        check_count("tb_every", self.tb_every)
        check_count("histogram_every", self.histogram_every)
        check_count("max_samples", self.max_samples, minimum=3)
        every = self.checkpoint_every
        if every is not None and (isinstance(every, bool) or not isinstance(every, (int, float))
                                  or not 0 < every < float("inf")):
            raise ConfigError("checkpoint_every", "a positive, finite number of simulated seconds, or null", every)
        if not (isinstance(self.compression, bool) or self.compression == "auto"):
            raise ConfigError("compression", "true, false or auto", self.compression)

    def in_sweep(self) -> OutputSettings:
        """These settings for a job of a sweep: ``figures: auto`` becomes false (a run of its own takes it as
        true)."""
        return replace(self, figures=False) if self.figures == "auto" else self

    @property
    def draws_figures(self) -> bool:
        """Whether a run with these settings draws its figures (``auto``, left as it is, draws them)."""
        return self.figures is not False
