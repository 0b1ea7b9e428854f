"""Exploration signals added to the actor's control to keep the critic regressor exciting (Assumption ass:assumptionPE)."""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn

from aac_torch.config_values import as_numbers
from aac_torch.eager import eager
from aac_torch.errors import ConfigError, check_finite, check_gains
from aac_torch.per_run import PerRunSettings


class Probe(nn.Module):
    """A probing signal: forward(t, batch_size, m) -> (B, m), added to u_hat before it reaches the plant.

    ``t`` is either a 0-d tensor, one time for every row (the solver's), or a (batch_size,) tensor, one time per row
    (the sampling evaluates many instants of a batch as one stack of rows); row i of the result is the signal at its
    own time. A subclass must accept both.
    """

    def forward(self, t: torch.Tensor, batch_size: int, m: int) -> torch.Tensor:
        raise NotImplementedError

    def added_to(self, u_hat: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """u_hat (B, m) with the signal at t added: the control the closed loop applies. A subclass may add it in
        fewer operations (the paper's probe at one time: a Python number)."""
        return u_hat + self(t, u_hat.shape[0], u_hat.shape[1])


def probed(u_hat: torch.Tensor, probe: nn.Module, t: torch.Tensor) -> torch.Tensor:
    """u_hat (B, m) plus the probe's signal at t: :meth:`Probe.added_to`, or for any other module with a probe's
    forward(t, batch_size, m), u_hat + its output."""
    if isinstance(probe, Probe):
        return probe.added_to(u_hat, t)
    return u_hat + probe(t, u_hat.shape[0], u_hat.shape[1])


class NoProbe(Probe):
    """No exploration signal: u = u_hat. It takes no parameters."""

    def forward(self, t: torch.Tensor, batch_size: int, m: int) -> torch.Tensor:
        return t.new_zeros(batch_size, m)


class PaperProbe(PerRunSettings, Probe):
    """The paper's signal, the same on every input channel:

        amplitude e^(-decay t) (sin^2(pi t / 5) cos(pi t / 2) + sin^2(2 pi t / 3) cos(0.1 t)
                                + sin^2(-1.2 e^(-0.01 t)) cos(0.5 t) + sin^5(e^(-0.1 t)))

    with amplitude 0.01 and decay 1 in the paper. Both may hold one value per run
    (:class:`~aac_torch.per_run.PerRunSettings`).

    Parameters
    ----------
    amplitude : float
        The amplitude of the paper's probing signal, added to every input channel.
    decay : float
        The exponential decay rate of the signal's envelope e^(-decay t), in 1/s.
    """

    per_run_settings = ("amplitude", "decay")

    def __init__(self, amplitude: float = 0.01, decay: float = 1.0):
        super().__init__()
        check_finite(amplitude=amplitude)
        check_gains(non_negative={"decay": decay})  # a growing envelope would drive every run away
        self.amplitude, self.decay = float(amplitude), float(decay)

    def _formula(self, t, functions, amplitude=None, decay=None):
        """The signal, with ``functions`` math (t a float) or torch (t a tensor): one formula for both; the
        probe's own amplitude and decay unless given (per-run ones, laid out like t)."""
        amplitude = self.amplitude if amplitude is None else amplitude
        decay = self.decay if decay is None else decay
        sin, cos, exp = functions.sin, functions.cos, functions.exp
        shape = (sin(math.pi * t / 5) ** 2 * cos(math.pi * t / 2) + sin(2 * math.pi * t / 3) ** 2 * cos(0.1 * t)
                 + sin(-1.2 * exp(-0.01 * t)) ** 2 * cos(0.5 * t) + sin(exp(-0.1 * t)) ** 5)
        return amplitude * exp(-decay * t) * shape

    def signal(self, t: torch.Tensor) -> torch.Tensor:
        """The signal at every entry of t (any shape), with shared settings."""
        return self._formula(t, torch)

    def value(self, t: float) -> float:
        """The signal at one time, in Python floats: at a shared solver's 0-d time, a dozen tensor operations fewer
        (aac_torch/eager.py)."""
        return self._formula(t, math)

    def added_to(self, u_hat: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        # one number for every entry, an op instead of two; a subclass's own forward, or hooks on it, see every call
        if (t.ndim == 0 and eager() and type(self).forward is PaperProbe.forward
                and not (self.per_run_values or self._forward_hooks or self._forward_pre_hooks)):
            return u_hat + self.value(float(t))
        return super().added_to(u_hat, t)

    def forward(self, t: torch.Tensor, batch_size: int, m: int) -> torch.Tensor:
        if self.per_run_values:  # each row at its run's amplitude and decay
            times = t.expand(batch_size) if t.ndim == 0 else t
            rows = self._formula(times, torch, self.per_row("amplitude", times), self.per_row("decay", times))
            return rows[:, None].expand(batch_size, m)
        if t.ndim == 0:
            if eager():
                return t.new_full((batch_size, m), self.value(float(t)))
            return self.signal(t).expand(batch_size, m)
        return self.signal(t)[:, None].expand(batch_size, m)

    def extra_repr(self) -> str:
        return f"amplitude={self.amplitude}, decay={self.decay}"


def _table(value: float | Sequence[float] | Sequence[Sequence[float]], key: str) -> torch.Tensor:
    """A number, a flat list (one entry per sine, the same on every channel) or a nested list (a row per channel);
    ``key`` is the argument's name, for the error."""
    table = as_numbers(value)
    if table is None:
        raise ConfigError(key, "a number, a list (one per sine) or a nested list (a row of sines per input)", value)
    if table.ndim > 2 or not torch.isfinite(table).all():
        raise ConfigError(key, "finite numbers in a number, a list or a nested list", value)
    if not table.numel():  # no sine at all: no probing, without a word (probing=none says so)
        raise ConfigError(key, "at least one sine (probing=none probes nothing)", value)
    return table.reshape((1,) * (2 - table.ndim) + tuple(table.shape))  # (channels or 1, sines or 1)


class SinesProbe(PerRunSettings, Probe):
    """A sum of sinusoids per input channel i, with an optional exponential decay and switch-off time:

        p_i(t) = e^(-decay t) sum_k a_ik sin(w_ik t + phi_ik)     for t < t_off,     0 for t >= t_off

    The three tables broadcast against each other (numpy rules) to (channels, sines), channels 1 or m. Distinct
    frequencies per channel keep the channels uncorrelated, which the critic regressor's excitation needs when m > 1.
    The tables, the decay and t_off may hold one value per run (:class:`~aac_torch.per_run.PerRunSettings`; tables
    of one shape, t_off set in every run or in none).

    Parameters
    ----------
    amplitudes : float | Sequence[float] | Sequence[Sequence[float]]
        The amplitudes a_ik: a number, a list (one per sine k, the same on every channel) or a nested list (a row of
        sines per input channel i).
    frequencies : float | Sequence[float] | Sequence[Sequence[float]]
        The frequencies w_ik in rad/s, in the forms of ``amplitudes``.
    phases : float | Sequence[float] | Sequence[Sequence[float]]
        The phases phi_ik in rad, in the forms of ``amplitudes``.
    decay : float
        The exponential decay rate in 1/s; 0 keeps the probe sustained.
    t_off : float | None
        The time in s from which the probe is 0; None keeps it on. Best a stack recording time (a multiple of the
        estimator's dt_stack), where the jump falls on a segment boundary, so no solver step straddles it.
    """

    per_run_settings = ("amplitudes", "frequencies", "phases", "decay", "t_off")

    def __init__(self, amplitudes: float | Sequence[float] | Sequence[Sequence[float]] = 0.1,
                 frequencies: float | Sequence[float] | Sequence[Sequence[float]] = (1.0, 2.3, 3.7),
                 phases: float | Sequence[float] | Sequence[Sequence[float]] = 0.0, decay: float = 0.0,
                 t_off: float | None = None):
        super().__init__()
        tables = {key: _table(value, key) for key, value in
                  [("amplitudes", amplitudes), ("frequencies", frequencies), ("phases", phases)]}
        shape = tables["amplitudes"].shape
        for key in ("frequencies", "phases"):  # the error on the table that does not match those before it
            try:
                shape = torch.broadcast_shapes(shape, tables[key].shape)
            except RuntimeError:
                raise ConfigError(key, "amplitudes, frequencies and phases of matching shapes",
                                  {name: list(table.shape) for name, table in tables.items()}) from None
        for key, table in tables.items():
            self.register_buffer(key, table.expand(shape).clone())
        check_gains(non_negative={"decay": decay})
        if t_off is not None:
            check_gains(positive={"t_off": t_off})
        self.decay = float(decay)
        self.t_off = None if t_off is None else float(t_off)

    def signal(self, t: torch.Tensor) -> torch.Tensor:
        """(channels,) at a 0-d time t, (R, channels) at R times t (R,): one column per channel, or one column shared
        by every channel; each row with its run's tables, decay and t_off where they are per run (t then (R,))."""
        times = t[..., None, None]  # against the (channels, sines) tables
        sines = self.per_row("amplitudes", times) * torch.sin(self.per_row("frequencies", times) * times
                                                              + self.per_row("phases", times))
        value = torch.exp(-self.per_row("decay", t) * t)[..., None] * sines.sum(dim=-1)
        if self.t_off is not None:
            value = torch.where((t < self.per_row("t_off", t))[..., None], value, torch.zeros_like(value))
        return value

    def forward(self, t: torch.Tensor, batch_size: int, m: int) -> torch.Tensor:
        channels = self.amplitudes.shape[-2]  # (channels, sines), or (B, channels, sines) per run
        if channels not in (1, m):
            raise ConfigError("amplitudes", f"one row of sines per input channel (the plant has {m})",
                              channels)
        if self.per_run_values and t.ndim == 0:  # each row with its run's tables: a time per row
            t = t.expand(batch_size)
        return self.signal(t).expand(batch_size, m)  # (channels,) or (B, channels), channels 1 or m

    def extra_repr(self) -> str:
        return f"channels={self.amplitudes.shape[-2]}, sines={self.amplitudes.shape[-1]}, decay={self.decay}, " \
               f"t_off={self.t_off}"
