"""The outputs written while a run goes, whose failure (a full disk, a folder in a file's place) must not cost the
run: its checkpoints and its TensorBoard events. The first failure of each is logged and kept in ``failure`` for
metrics.json's message; the run, its samples and its other outputs go on as ever."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from pathlib import Path
from typing import Any, Callable

from aac_torch.checkpoint import Checkpoint
from aac_torch.errors import one_line
from aac_torch.interrupts import interrupts_kept

log = logging.getLogger("aac_torch")


class CheckpointSaver:
    """Writes a run's checkpoints to ``path`` (a call returns whether it wrote), each with the run's ``config`` (YAML)
    and ``hparams``, and removes it when the run ends; one that cannot be written is logged, the first time, and the
    run goes on without it."""

    def __init__(self, path: Path, config: str | None = None, hparams: dict | None = None):
        self.path, self.config, self.hparams, self.failure = path, config, hparams, ""

    def __call__(self, checkpoint: Checkpoint) -> bool:
        try:
            # a Ctrl-C in torch.save's writer comes out of it as a RuntimeError, which would be taken for a failed
            # write and the interrupt lost (measured: 2 of 11 SIGINTs to `t_final=5000 output.checkpoint_every=1` lost)
            with interrupts_kept():
                dataclasses.replace(checkpoint, config=self.config, hparams=self.hparams).save(self.path)
        except (OSError, RuntimeError) as error:  # torch's writer reports a failed write (ENOSPC) as a RuntimeError
            if not self.failure:
                log.warning("%s could not be written (%s): the run goes on without it", self.path, one_line(error))
            self.failure = f"{self.path.name} could not be written: {one_line(error)}"
            return False
        return True

    def remove(self) -> None:
        """The run ended: its checkpoint goes (one that cannot be removed is logged, and stays)."""
        try:
            self.path.unlink(missing_ok=True)
        except OSError as error:
            log.warning("%s could not be removed (%s)", self.path, one_line(error))


class BestEffortLogger:
    """A run's TensorBoard logger (:class:`aac_torch.outputs.tensorboard.TensorBoardLogger`) whose first OSError in
    any of its calls is logged and ends its logging, not the run: the later calls do nothing, but :meth:`close`,
    which releases its files. (A logger that cannot be made at all fails the run before it starts.)"""

    def __init__(self, logger: Any):
        self.logger, self.failure = logger, ""

    def _call(self, method: Callable[..., Any], *args: Any) -> Any:
        if self.failure:
            return None
        try:
            return method(*args)
        except OSError as error:
            log.warning("TensorBoard's events stopped (%s): the run goes on without them", one_line(error))
            self.failure = f"TensorBoard's events stopped: {one_line(error)}"
            return None

    def __call__(self, samples: dict) -> None:
        self._call(self.logger, samples)

    def add_config(self, config: Any) -> None:
        self._call(self.logger.add_config, config)

    def add_hparams(self, overrides: Any, metrics: Any) -> None:
        self._call(self.logger.add_hparams, overrides, metrics)

    def add_figures(self, folder: Path) -> None:
        self._call(self.logger.add_figures, folder)

    def close(self) -> None:
        """Its files released, also after a failure (when a second one is left unsaid)."""
        if not self.failure:
            self._call(self.logger.close)
        else:
            with contextlib.suppress(OSError):
                self.logger.close()
