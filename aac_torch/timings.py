"""How long each phase of a run took: metrics.json's ``timings`` and the table of ``aac-run --timings``.

The phases, in the order a run goes through them (docs/cli.md):

- ``import``: the CLI's imports (torch, Hydra, the package), from the launcher's start (``aac-run`` only);
- ``compose``: Hydra's argument parsing, composition of the config and the run folder (``aac-run``, single runs);
- ``build``: the experiment from the config (``aac-run``);
- ``simulate``: the integration, less the TensorBoard callback's time;
- ``metrics``: metrics.json's figures, J_policy and J* (:func:`aac_torch.optimality.assess`);
- ``tensorboard``: every TensorBoard write, the live callback, the HParams and the figures as images included;
- ``figures``: the figures (and a grid's maps), the matplotlib import included; where a forked process draws
  them while the files are written (``aac-run``, :func:`aac_torch.run`), what the run waits for them;
- ``writing``: metrics.json, trajectory.npz, optimal.npz, grid.csv and the recorded config.

``total`` is the time from the first of them (the launcher's start under ``aac-run``, the call of
:func:`aac_torch.run` for a library run) to the last write of metrics.json; the interpreter's own start and exit lie
outside it. Nothing here imports more than the standard library: the launcher reads it before the heavy imports.
"""

from __future__ import annotations

import contextlib
import time
from typing import Callable, Iterator, Mapping

PHASES = ("import", "compose", "build", "simulate", "metrics", "tensorboard", "figures", "writing")
DIGITS = 4  # seconds are rounded to 0.1 ms in metrics.json


class Timings:
    """Seconds per phase of one run, summed where a phase comes back (the TensorBoard callback, metrics.json).

    Parameters
    ----------
    started : float, optional
        The ``time.perf_counter()`` at which ``total`` starts; by default now.
    """

    def __init__(self, started: float | None = None):
        self.started = time.perf_counter() if started is None else float(started)
        self.seconds: dict[str, float] = {}

    def add(self, phase: str, seconds: float) -> None:
        self.seconds[phase] = self.seconds.get(phase, 0.0) + max(0.0, float(seconds))

    @contextlib.contextmanager
    def phase(self, name: str) -> Iterator[None]:
        """Time the block as phase ``name`` (added to what it had), also where the block raises."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - start)

    def timed(self, name: str, function: Callable) -> Callable:
        """``function`` with each call's time added to phase ``name`` (e.g. a simulation callback)."""
        def call(*args, **kwargs):
            with self.phase(name):
                return function(*args, **kwargs)

        return call

    def mapping(self) -> dict[str, float]:
        """phase -> seconds, in :data:`PHASES` order (any other phase after them), and ``total`` up to now."""
        names = [name for name in PHASES if name in self.seconds]
        names += [name for name in self.seconds if name not in PHASES]
        mapped = {name: round(self.seconds[name], DIGITS) for name in names}
        mapped["total"] = round(time.perf_counter() - self.started, DIGITS)
        return mapped


def table(timings: Mapping[str, float]) -> str:
    """The one-line-per-phase table that ``aac-run --timings`` prints to stderr: seconds and share of the total."""
    total = float(timings.get("total") or 0.0)
    width = max(map(len, timings), default=5)
    lines = ["timings (s):"]
    for name, seconds in timings.items():
        share = f"  {100 * seconds / total:5.1f} %" if total > 0 and name != "total" else ""
        lines.append(f"  {name:<{width}}  {seconds:8.3f}{share}")
    return "\n".join(lines)
