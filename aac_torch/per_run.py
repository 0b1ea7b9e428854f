"""Settings that may hold one value per run of a batch: gains, bounds and initial values of the laws.

A module lists such attributes in ``per_run_settings``. Each is a float (or a buffer) shared by every run, as the
config gives it, until :meth:`PerRunSettings.set_per_run` gives it one value per run: a (B,) tensor for a float,
(B, ...) for a buffer. The laws read them through :meth:`PerRunSettings.per_row`, which hands a shared value back
unchanged (the arithmetic of a single run is the same as before) and lays per-run values out for the rows being
evaluated: the B runs, a per-run solver's subset of them (:meth:`PerRunSettings.for_runs`), or the runs at several
instants each (the vectorised sampling, run-major). A sweep over gains can then be one batched integration
(aac_torch/batched.py; hydra/launcher=batched).
"""

from __future__ import annotations

from contextlib import contextmanager, nullcontext
from typing import ContextManager, Iterator

import torch


class PerRunSettings:
    """A mixin for an nn.Module whose attributes named in ``per_run_settings`` may hold one value per run."""

    per_run_settings: tuple[str, ...] = ()

    @property
    def per_run_values(self) -> dict[str, torch.Tensor]:
        """The settings that hold one value per run, by name: (B,) or (B, ...) each."""
        return self.__dict__.setdefault("_per_run_values", {})

    def set_per_run(self, name: str, values: torch.Tensor) -> None:
        """Give every run its own value of the setting ``name``: ``values`` (B,) for a float setting, (B, ...) for a
        buffer of shape (...), on the module's device and in its dtype. The caller checks the values (the module's
        constructor checked each run's)."""
        if name not in self.per_run_settings:
            raise ValueError(f"{type(self).__name__}.{name} is not a per-run setting (those are "
                             f"{list(self.per_run_settings)})")
        shared = getattr(self, name)
        shape = tuple(shared.shape) if isinstance(shared, torch.Tensor) else ()
        if values.ndim != 1 + len(shape) or tuple(values.shape[1:]) != shape:
            raise ValueError(f"{type(self).__name__}.{name}: per-run values of shape (B, *{shape}), got "
                             f"{tuple(values.shape)}")
        self.per_run_values[name] = values
        self._assign(name, values)

    def _assign(self, name: str, value: torch.Tensor) -> None:
        if name in getattr(self, "_buffers", {}):
            self._buffers[name] = value
        else:
            object.__setattr__(self, name, value)

    def per_row(self, name: str, like: torch.Tensor) -> float | torch.Tensor:
        """The setting ``name`` for the rows of ``like`` (R, ...): a shared value as it is; per-run values laid out
        for those rows and shaped to broadcast against ``like`` ((R, 1, ...) for a float setting)."""
        value = getattr(self, name)
        if name not in self.__dict__.get("_per_run_values", ()):  # the property's setdefault, a call fewer per law
            return value
        rows = run_rows(value, like.shape[0])
        if rows.ndim == 1:
            return rows.reshape(rows.shape[0], *(1,) * (like.ndim - 1))
        return rows

    def per_rows(self, name: str, rows: int) -> float | torch.Tensor:
        """The setting ``name`` for ``rows`` rows (the runs, or the runs at rows / B instants each): a shared value as
        it is; per-run values (rows, ...) (a function of time and a row count, as a signal is, has no tensor of its
        rows to lay them out against)."""
        value = getattr(self, name)
        if name not in self.__dict__.get("_per_run_values", ()):
            return value
        return run_rows(value, rows)

    @contextmanager
    def for_runs(self, runs: torch.Tensor) -> Iterator[PerRunSettings]:
        """Inside the block the per-run settings are those of the runs ``runs`` (R,) of the batch."""
        every = dict(self.per_run_values)
        for name, values in every.items():
            self._assign(name, values[runs])
        try:
            yield self
        finally:
            for name, values in every.items():
                self._assign(name, values)


def settings_for_runs(module: object, runs: torch.Tensor) -> ContextManager:
    """:meth:`PerRunSettings.for_runs` of a module that is also one (a plant or a signal with per-run settings beside
    the per-run values of its own kind), else a block that changes nothing."""
    return PerRunSettings.for_runs(module, runs) if isinstance(module, PerRunSettings) else nullcontext(module)


def run_rows(values: torch.Tensor, rows: int) -> torch.Tensor:
    """Per-run values (B, ...) for ``rows`` rows: the B runs, or the runs at rows / B instants each, run-major (row
    b * S + s is run b), as the vectorised sampling lays them out."""
    runs = values.shape[0]
    if rows == runs:
        return values
    if rows % runs:
        raise ValueError(f"{rows} rows for a batch of {runs} runs")
    return values.repeat_interleave(rows // runs, dim=0)
