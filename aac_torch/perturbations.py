"""What the paper's ideal world leaves out: disturbances on the plant, noise on the measured state, and bounded
actuators (the ``disturbance``, ``measurement`` and ``actuator`` config groups, each ``none`` by default).

With all three, the closed loop (closed_loop.py) is

    y    = x + n(t)                                  what the controller, critic, estimator and stack see
    u    = sat(u_hat(y) + probe(t))                  the applied control, which the plant, J and the stack see
    xdot = g(x, theta) (u + d_u(t)) + d_x(t)         the true plant, with a disturbance on its input or its state

Every signal is a deterministic function of time, drawn once per run from its seed, so the right-hand side stays a
function of (t, state) and the adaptive solver stays honest. Noise is band-limited: a sum of cosines of random
frequencies and phases (:class:`BandLimitedNoise`), with the variance and bandwidth its docstring states and a test
checks. A rough (Ito) process would need an SDE solver and would make the stack's finite differences meaningless.
"""

from __future__ import annotations

import math
import zlib
from contextlib import contextmanager
from typing import Iterator, Sequence

import torch
from torch import nn

from aac_torch.config_values import as_numbers, broadcast_vector
from aac_torch.errors import ConfigError, check_count, check_finite, check_gains, check_seed
from aac_torch.per_run import PerRunSettings, run_rows, settings_for_runs
from aac_torch.plants.base import evaluated

CHANNELS = ("input", "state")
SATURATIONS = ("clip", "smooth")


class Signal(nn.Module):
    """A signal of time for every run of a batch: ``forward(t, rows) -> (rows, size)``.

    ``t`` is a 0-d tensor (one time for every row) or a (rows,) tensor (one time per row: the sampling evaluates many
    instants of the batch at once, run-major, row b * S + s being run b). Per-run parameters are buffers with a
    leading batch axis, named in ``per_run`` (a noise's draws: each run its own, always); a signal that is also a
    :class:`~aac_torch.per_run.PerRunSettings` holds settings shared by every run until a batch of sweep jobs gives
    them one value per run. :meth:`for_runs` narrows both to some runs, as a per-run solver that steps only those
    rows needs. A user's signal takes ``size`` (the builder passes it), and ``batch_size`` and
    ``stream`` where its constructor names them.

    Parameters
    ----------
    size : int
        The number of components (m on a plant's input, n on its state or its measurement).
    """

    per_run: tuple[str, ...] = ()

    def __init__(self, size: int):
        super().__init__()
        self.size = int(size)

    def forward(self, t: torch.Tensor, rows: int) -> torch.Tensor:
        raise NotImplementedError

    def rows(self, name: str, rows: int) -> torch.Tensor:
        """The per-run buffer ``name`` for ``rows`` rows: the runs, or the runs at rows / B instants each."""
        return run_rows(getattr(self, name), rows)

    @contextmanager
    def for_runs(self, runs: torch.Tensor) -> Iterator[Signal]:
        """Inside the block the signal is that of the runs ``runs`` (R,) of its batch."""
        every = {name: self._buffers[name] for name in self.per_run}
        for name, values in every.items():
            self._buffers[name] = values[runs]
        try:
            with settings_for_runs(self, runs):
                yield self
        finally:
            self._buffers.update(every)

    def check_contract(self, t: torch.Tensor, rows: int) -> None:
        """Raise a ConfigError on ``forward`` unless the signal gives a finite (rows, size) at time t."""
        with torch.no_grad():
            at = f"t = {float(t):.6g}" if t.ndim == 0 else f"t of shape {tuple(t.shape)}"
            evaluated(self, (t, rows), "forward", (rows, self.size), "a signal (rows, size)", at=at)


def _times(t: torch.Tensor, rows: int) -> torch.Tensor:
    """(rows, 1) times for 0-d or (rows,) t."""
    return t.reshape(-1, 1).expand(rows, 1) if t.ndim == 0 else t.reshape(rows, 1)


class ConstantSignal(Signal, PerRunSettings):
    """d(t) = value, for every run (or one value per run of a batch of sweep jobs).

    Parameters
    ----------
    size : int
        The number of components (the builder passes it).
    value : float | Sequence[float]
        The constant, a number for every component or a list of ``size``.
    """

    per_run_settings = ("value",)

    def __init__(self, size: int, value: float | Sequence[float] = 0.1):
        super().__init__(size)
        self.register_buffer("value", broadcast_vector(value, size, "value", "components"))

    def forward(self, t: torch.Tensor, rows: int) -> torch.Tensor:
        return self.per_rows("value", rows).expand(rows, self.size)


class StepSignal(ConstantSignal):
    """d(t) = value for t >= time, 0 before. The solver's error control finds the jump; a ``time`` on the history
    stack's recording grid (k * estimator.dt_stack) puts it on a segment boundary, where the solver stops anyway.

    Parameters
    ----------
    size : int
        The number of components (the builder passes it).
    value : float | Sequence[float]
        The step's height, a number for every component or a list of ``size``.
    time : float
        When it steps (s).
    """

    per_run_settings = ("value", "time")

    def __init__(self, size: int, value: float | Sequence[float] = 0.1, time: float = 5.0):
        super().__init__(size, value)
        check_finite(time=time)
        self.time = float(time)

    def forward(self, t: torch.Tensor, rows: int) -> torch.Tensor:
        time = self.per_rows("time", rows)
        time = time[:, None] if isinstance(time, torch.Tensor) else time  # per run: against the (rows, 1) times
        return (_times(t, rows) >= time).to(self.value.dtype) * self.per_rows("value", rows)


class SinesSignal(Signal, PerRunSettings):
    """d_i(t) = sum_k amplitudes[i][k] sin(frequencies[i][k] t + phases[i][k]), the same for every run (or tables
    of one shape per run of a batch of sweep jobs).

    Parameters
    ----------
    size : int
        The number of components (the builder passes it).
    amplitudes : float | Sequence[float]
        A number for every component, or one per component; or a nested list (size, K) for K sines each.
    frequencies : float | Sequence[float]
        In rad/s, of the shape of ``amplitudes`` (a number or a list broadcasts).
    phases : float | Sequence[float]
        In rad, likewise.
    """

    per_run_settings = ("amplitudes", "frequencies", "phases")

    def __init__(self, size: int, amplitudes: float | Sequence = 0.1, frequencies: float | Sequence = 1.0,
                 phases: float | Sequence = 0.0):
        super().__init__(size)
        values = {}
        for key, value in (("amplitudes", amplitudes), ("frequencies", frequencies), ("phases", phases)):
            tensor = as_numbers(value)
            if tensor is None:
                raise ConfigError(key, f"a number, a list of {size} or a nested list ({size}, K)", value)
            if tensor.ndim == 0:
                tensor = tensor.expand(size)
            if tensor.ndim == 1:
                tensor = tensor[:, None]
            if tensor.ndim != 2 or tensor.shape[0] != size or not torch.isfinite(tensor).all():
                raise ConfigError(key, f"finite numbers: a number, a list of {size} or a nested list ({size}, K)",
                                  value)
            values[key] = tensor
        try:
            shaped = torch.broadcast_tensors(*values.values())
        except RuntimeError:
            raise ConfigError("frequencies", "as many sines per component as amplitudes",
                              [list(v.shape) for v in values.values()]) from None
        for key, tensor in zip(values, shaped):
            self.register_buffer(key, tensor.contiguous())

    def forward(self, t: torch.Tensor, rows: int) -> torch.Tensor:
        angle = _times(t, rows)[:, :, None] * self.per_rows("frequencies", rows) + self.per_rows("phases", rows)
        return (self.per_rows("amplitudes", rows) * torch.sin(angle)).sum(dim=-1)  # (rows, size, K) summed


def stream_seed(seed: int, stream: str) -> int:
    """A seed of its own for each stream of draws (the disturbance's, the measurement's) from the run's ``seed``,
    so that two noises drawn with the same seed are independent (CRC-32 of the name: stable across Pythons)."""
    return (check_seed(seed) * 1_000_003 + zlib.crc32(stream.encode())) % 2 ** 63


class BandLimitedNoise(Signal):
    """Seeded band-limited noise, independent for every run and component:

        n_i(t) = std sqrt(2 / K) sum_k cos(w_ik t + phi_ik),   w_ik ~ U(0, bandwidth), phi_ik ~ U(0, 2 pi)

    Its variance is std^2 (each cosine's mean square is 1/2) and its power lies in [0, bandwidth] rad/s, spread
    uniformly; for K large it is near Gaussian. A realisation is smooth, so the adaptive solver resolves it and the
    stack's finite differences see its derivative, of size std * bandwidth / sqrt(3). Run b's draws do not depend
    on the batch's size, so run 0 of a batch is the run alone.

    Parameters
    ----------
    size : int
        The number of components (the builder passes it).
    batch_size : int
        B, the runs that draw a realisation each (the builder passes it).
    std : float
        The standard deviation of every component (per run: ``per_run``).
    bandwidth : float
        The highest frequency, rad/s.
    components : int
        K, the cosines per component: more is nearer Gaussian and costs more per evaluation.
    seed : int
        The seed of the draws.
    stream : str
        The name of the stream of draws (the builder passes the config group's), mixed into the seed.
    """

    per_run = ("std", "bandwidth", "frequencies", "phases")  # the bandwidth made the frequencies: each run's own

    def __init__(self, size: int, batch_size: int = 1, std: float = 0.01, bandwidth: float = 10.0,
                 components: int = 64, seed: int = 0, stream: str = "noise"):
        super().__init__(size)
        check_gains(positive={"bandwidth": bandwidth}, non_negative={"std": std})
        batch = check_count("batch_size", batch_size)
        count = check_count("components", components, 1, 4096)
        generator = torch.Generator().manual_seed(stream_seed(seed, stream))
        dtype = torch.get_default_dtype()
        self.components = count
        self.register_buffer("std", torch.full((batch,), float(std), dtype=dtype))
        self.register_buffer("bandwidth", torch.full((batch,), float(bandwidth), dtype=dtype))
        # run by run, frequencies then phases: run b's draws are the same in a batch of any size
        unit = torch.rand(batch, 2, size, count, generator=generator, dtype=dtype)
        self.register_buffer("frequencies", float(bandwidth) * unit[:, 0].contiguous())
        self.register_buffer("phases", 2 * math.pi * unit[:, 1].contiguous())

    def forward(self, t: torch.Tensor, rows: int) -> torch.Tensor:
        angle = _times(t, rows)[:, :, None] * self.rows("frequencies", rows) + self.rows("phases", rows)
        scale = self.rows("std", rows)[:, None] * math.sqrt(2.0 / self.components)
        return scale * torch.cos(angle).sum(dim=-1)


class Disturbance(nn.Module):
    """A disturbance on the plant: on its ``input`` (xdot = g(x, theta) (u + d(t))) or its ``state``
    (xdot = g(x, theta) u + d(t)); the controller does not know it.

    Parameters
    ----------
    signal : Signal
        d(t), of m components on the input, n on the state (the node ``disturbance.signal``).
    channel : str
        ``input`` or ``state``.
    """

    def __init__(self, signal: Signal, channel: str = "input"):
        super().__init__()
        if channel not in CHANNELS:
            raise ConfigError("channel", f"one of {list(CHANNELS)}", channel)
        if not isinstance(signal, Signal):
            raise ConfigError("signal", "a signal (an aac_torch.Signal)", type(signal).__name__)
        self.signal, self.channel = signal, channel

    def forward(self, t: torch.Tensor, rows: int) -> torch.Tensor:
        return self.signal(t, rows)


class Actuator(PerRunSettings, nn.Module):
    """Bounded inputs: what the plant, the cost J and the history stack get of the commanded u_hat + probe.

        clip:    u_i = min(max(v_i, -bound_i), bound_i)
        smooth:  u_i = bound_i tanh(v_i / bound_i)

    The bounds may hold one value per run (:class:`~aac_torch.per_run.PerRunSettings`).

    Parameters
    ----------
    m : int
        The number of inputs (the builder passes the plant's).
    bound : float | Sequence[float]
        The bound of every input, or one per input (in the input's units).
    saturation : str
        ``clip`` (hard) or ``smooth`` (tanh, slope 1 at zero).
    """

    per_run_settings = ("bound",)

    def __init__(self, m: int, bound: float | Sequence[float] = 1.0, saturation: str = "clip"):
        super().__init__()
        if saturation not in SATURATIONS:
            raise ConfigError("saturation", f"one of {list(SATURATIONS)}", saturation)
        bounds = broadcast_vector(bound, m, "bound", "bounds (the plant has that many inputs)")
        if not (bounds > 0).all():
            raise ConfigError("bound", f"positive bounds, a number or a list of {m}", bound)
        self.saturation = saturation
        self.register_buffer("bound", bounds)

    def forward(self, command: torch.Tensor) -> torch.Tensor:
        bound = self.per_row("bound", command)  # (m,), or (rows, m) per run
        if self.saturation == "clip":
            return torch.minimum(torch.maximum(command, -bound), bound)
        return bound * torch.tanh(command / bound)

    def extra_repr(self) -> str:
        return f"saturation={self.saturation}, bound={self.bound.tolist()}"
