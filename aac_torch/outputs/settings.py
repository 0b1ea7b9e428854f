"""What a run writes besides metrics.json and trajectory.npz: the ``output`` node."""

from __future__ import annotations

from dataclasses import dataclass

from aac_torch.errors import ConfigError, check_count


@dataclass(frozen=True)
class OutputSettings:
    """The outputs of a run folder.

    Parameters
    ----------
    tensorboard : bool
        Write TensorBoard events (tb/) while the run goes.
    figures : bool
        Draw figures/*.png at the end of a run.
    progress : bool | str
        A progress bar over simulated time: true, false or auto (only on a terminal).
    tb_every : int
        Log every k-th sample to TensorBoard.
    histogram_every : int
        Histograms of Wc and Wa every k-th sample.
    max_samples : int
        Samples kept for trajectory.npz, figures and metrics; a longer run keeps every 2nd, 4th, ... (memory stays
        flat: 1000 s at dt_sample 0.01 keeps every 16th); TensorBoard gets every one.
    checkpoint_every : float | None
        Write checkpoint.pt (everything the run needs to go on: ``aac-run resume=<run folder>``) every this many
        simulated seconds while the run goes; null writes one only when the run is interrupted. A run that ends
        removes it.
    """

    tensorboard: bool = True
    figures: bool = True
    progress: bool | str = "auto"
    tb_every: int = 1
    histogram_every: int = 100
    max_samples: int = 10001
    checkpoint_every: float | None = None

    def __post_init__(self):
        for name in ("tensorboard", "figures"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(name, "true or false", getattr(self, name))
        if not (isinstance(self.progress, bool) or self.progress == "auto"):
            raise ConfigError("progress", "true, false or auto", self.progress)
        check_count("tb_every", self.tb_every)
        check_count("histogram_every", self.histogram_every)
        check_count("max_samples", self.max_samples, minimum=3)
        every = self.checkpoint_every
        if every is not None and (isinstance(every, bool) or not isinstance(every, (int, float))
                                  or not 0 < every < float("inf")):
            raise ConfigError("checkpoint_every", "a positive, finite number of simulated seconds, or null", every)
