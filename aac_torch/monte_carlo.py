"""The runs of a batch: initial states around x0 and true parameters drawn from a seed, or the points of a grid
(:mod:`aac_torch.grid`, ``batch.grid``): the ``batch`` config group.

All B runs are integrated as one batched system (simulation.py); this module only draws where they start and what
plant each one controls, and judges afterwards which of them succeeded (metrics.py's ``summary``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Mapping, Sequence

import torch

from aac_torch.config_values import as_numbers
from aac_torch.errors import ConfigError, check_count, check_gains, check_seed
from aac_torch.grid import GridAxis, parse_axes

DISTRIBUTIONS = ("box", "normal")
SUCCESS_METRICS = ("final_state_error", "error_ratio", "theta_error", "cost")


@dataclass(frozen=True)
class SuccessCriterion:
    """When a run of a batch counts as a success: its metric below the tolerance (metrics.json's summary).

    Parameters
    ----------
    metric : str
        The metric that judges a run: ``final_state_error``, ``error_ratio`` (image-based experiments),
        ``theta_error`` or ``cost``.
    tolerance : float
        The value below which the metric counts a run as a success. For the WMR, 0.1 is 10 cm of a robot that
        starts 2.8 m away.
    """

    metric: str = "final_state_error"
    tolerance: float = 0.1

    def __post_init__(self):
        if self.metric not in SUCCESS_METRICS:
            raise ConfigError("metric", f"one of {list(SUCCESS_METRICS)}", self.metric)
        check_gains(positive={"tolerance": self.tolerance})


@dataclass
class BatchSpec:
    """How the B runs of a batch differ. Run 0 keeps x0 and the plant's theta when ``nominal_first``.

    Parameters
    ----------
    size : int
        B, the number of runs integrated as one system.
    seed : int
        Seeds the draws of the initial states and true parameters (the config passes the top-level seed).
    nominal_first : bool
        Whether run 0 keeps x0 and the plant's theta, the others being drawn.
    x0 : str
        How the initial states are drawn, per component: ``box`` (x0 + spread * U(-1, 1)) or ``normal``
        (x0 + spread * N(0, 1)).
    spread : float | Sequence[float]
        The half-width (box) or standard deviation (normal) of the initial states: a number, or a list of n.
    theta : Sequence[Sequence[float]] | None
        Per-component [low, high] of the true parameters, drawn uniformly; None keeps the plant's.
    success : SuccessCriterion
        The metric and tolerance below which a run counts as a success; a dict of them (``metric``,
        ``tolerance``) is accepted too.
    grid : Sequence[GridAxis] | None
        One or two axes of a regular grid over per-run quantities (:mod:`aac_torch.grid`), each
        ``{key, low, high, points}`` or ``{key, values}``, keys ``x0.<i>`` or ``theta.<j>``: the runs are the
        grid's points and B their number (``size`` left at 1, or that number), the other components at x0 and the
        plant's theta (``spread`` 0, ``theta`` null, ``nominal_first`` false: that point is marked on the maps).
        None: no grid.
    """

    size: int = 1
    seed: int = 0
    nominal_first: bool = True
    x0: str = "box"  # box: x0 + spread * U(-1, 1); normal: x0 + spread * N(0, 1), per component
    spread: float | Sequence[float] = 0.1
    theta: Sequence[Sequence[float]] | None = None  # per component [low, high], drawn uniformly; None: the plant's
    success: SuccessCriterion = field(default_factory=SuccessCriterion)
    grid: Sequence[GridAxis] | None = None

    def __post_init__(self):
        self.size = check_count("size", self.size, maximum=2 ** 63 - 1)  # the memory estimate bounds it (build)
        check_seed(self.seed)
        if not isinstance(self.nominal_first, bool):
            raise ConfigError("nominal_first", "true or false", self.nominal_first)
        if self.x0 not in DISTRIBUTIONS:
            raise ConfigError("x0", f"one of {list(DISTRIBUTIONS)}", self.x0)
        if isinstance(self.success, Mapping):  # the config node batch.success
            known = [item.name for item in fields(SuccessCriterion)]
            unknown = sorted(set(self.success) - set(known))
            if unknown:
                raise ConfigError("success", f"keys among {known}", unknown)
            try:
                self.success = SuccessCriterion(**self.success)
            except ConfigError as error:
                raise error.within("success") from None
        elif not isinstance(self.success, SuccessCriterion):
            raise ConfigError("success", "a SuccessCriterion or a dict of metric and tolerance", self.success)
        if self.grid is not None:
            self._check_grid()

    def _check_grid(self) -> None:
        """Parse the grid's axes and set ``size`` to its number of points: every run is one, drawn nowhere."""
        self.grid = parse_axes(self.grid)
        points = math.prod(axis.size for axis in self.grid)
        if self.size not in (1, points):
            raise ConfigError("size", f"1 or {points}, the grid's points (batch.grid sets the batch's size)",
                              self.size)
        if self.nominal_first:
            raise ConfigError("nominal_first", "false with a grid, as batch=grid sets it (every run is a grid "
                              "point; the nominal point, x0 and the plant's theta, is marked on the maps)",
                              self.nominal_first)
        spread = self.spread if isinstance(self.spread, (list, tuple)) else [self.spread]
        if any(isinstance(value, bool) or value != 0 for value in spread):
            raise ConfigError("spread", "0 with a grid, as batch=grid sets it (its runs start exactly where the "
                              "axes say, the other components at x0); an experiment may set one for its random "
                              "starts (ibvs_paper: 0.02), which a grid needs batch.spread=0 to undo", self.spread)
        if self.theta is not None:
            raise ConfigError("theta", "null with a grid (theta.<j> axes give the runs their parameters)",
                              self.theta)
        self.size = points

    def _spread(self, n: int, dtype: torch.dtype) -> torch.Tensor:
        spread = as_numbers(self.spread, dtype)
        if spread is None or spread.ndim > 1 or spread.numel() not in (1, n) or not (torch.isfinite(spread).all() and (spread >= 0).all()):
            raise ConfigError("spread", f"a non-negative number or a list of {n}", self.spread)
        return spread.expand(n)

    def _theta_ranges(self, p: int, dtype: torch.dtype) -> torch.Tensor:
        ranges = as_numbers(self.theta, dtype)
        if ranges is None or ranges.shape != (p, 2) or not torch.isfinite(ranges).all() or not (ranges[:, 0] <= ranges[:, 1]).all():
            raise ConfigError("theta", f"{p} pairs [low, high] with low <= high (the plant has {p} parameters)",
                              self.theta)
        return ranges

    def draw(self, x0: torch.Tensor, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, n) initial states and (B, p) true parameters, or None where every run keeps the plant's theta.

        One generator, seeded by ``seed``, draws the states and then the parameters, so a batch is the same on any
        device and adding parameter ranges leaves the states unchanged.
        """
        generator = torch.Generator().manual_seed(self.seed)
        n, dtype = x0.shape[0], x0.dtype
        spread = self._spread(n, dtype)
        if self.x0 == "box":
            noise = 2 * torch.rand(self.size, n, generator=generator, dtype=dtype) - 1
        else:
            noise = torch.randn(self.size, n, generator=generator, dtype=dtype)
        states = x0.cpu() + spread * noise
        thetas = None
        if self.theta is not None:
            ranges = self._theta_ranges(theta.shape[-1], dtype)
            unit = torch.rand(self.size, ranges.shape[0], generator=generator, dtype=dtype)
            thetas = ranges[:, 0] + unit * (ranges[:, 1] - ranges[:, 0])
        if self.nominal_first:
            states[0] = x0.cpu()
            if thetas is not None:
                thetas[0] = theta.cpu().reshape(-1)
        return states.to(x0.device), None if thetas is None else thetas.to(x0.device)
