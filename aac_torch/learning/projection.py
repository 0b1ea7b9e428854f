"""Smooth projection operators proj(.) that keep adaptive estimates in a bounded convex set.

Both are continuous in the estimate, so an adaptive ODE solver sees a Lipschitz right-hand side, and both leave the
rate untouched well inside the set (Lavretsky & Gibson, "Projection operator in adaptive systems", 2011).
"""

from __future__ import annotations

import logging

import torch

from aac_torch.eager import eager
from aac_torch.errors import ConfigError, check_gains

MAX_RADIUS = 1e150  # the projection squares the radius: beyond this its square overflows a float64


def check_radius(name: str, radius: float) -> None:
    """Raise a ConfigError on ``name`` unless ``radius`` is a positive radius that :func:`project_ball` can square."""
    check_gains(positive={name: radius})
    if not float(radius) <= MAX_RADIUS:
        raise ConfigError(name, f"a positive radius up to {MAX_RADIUS:g} (the projection squares it)", radius)


def warn_outside(owner: str, weights: torch.Tensor, radius: float) -> None:
    """Log a warning where initial weights start outside their projection ball (``owner``: the learning law's class).
    The projection keeps weights that start inside in; it pulls those outside in over the first steps, so the run
    is not the one its initial weights describe."""
    norm = float(torch.linalg.vector_norm(weights))
    if norm > radius:
        logging.getLogger("aac_torch").warning(
            "%s: initial_weights of norm %.4g lie outside weight_bound = %g; the projection pulls them in over the "
            "first steps", owner, norm, radius)


def project_ball(weights: torch.Tensor, rate: torch.Tensor, radius: float, tolerance: float = 0.1) -> torch.Tensor:
    """Projection onto the ball ||W|| <= radius, acting in the shell radius / sqrt(1 + tolerance) < ||W|| <= radius.

    With f(W) = ((1 + eps) ||W||^2 - radius^2) / (eps radius^2), an outward rate is scaled down by f along W/||W||,
    so at ||W|| = radius its outward component vanishes. weights, rate: (B, N).
    """
    squared_norm = torch.linalg.vecdot(weights, weights)  # (B,): for (B, N) rows, the product and sum in one call
    # every run well inside its ball, the usual case (aac_torch/eager.py): tested on ||W||^2 against a bound a hair
    # below where f turns positive, three ops fewer than on f and never wrong (between the two, f <= 0 below)
    if eager() and _inside(squared_norm, (1.0 - 1e-9) * radius**2 / (1.0 + tolerance)):
        return rate
    squared_norm = squared_norm.unsqueeze(-1)
    f = ((1.0 + tolerance) * squared_norm - radius**2) / (tolerance * radius**2)
    radial = (weights * rate).sum(dim=-1, keepdim=True)
    # the correction where f > 0 and the rate points outward (radial > 0), zero elsewhere: one route for every run,
    # without a branch on values
    scale = f.clamp(min=0.0) * radial.clamp(min=0.0) / squared_norm.clamp(min=torch.finfo(weights.dtype).tiny)
    return rate - weights * scale


def _inside(squared_norm: torch.Tensor, bound: float | torch.Tensor) -> bool:
    """Whether no row's ||W||^2 (R,) exceeds its bound (a NaN exceeds none): one bound for every row is compared in
    Python with the largest (for one row, with it: an op instead of three)."""
    if isinstance(bound, torch.Tensor):  # per-run radii (a sweep batched into one run), (R, 1)
        return not bool((squared_norm.unsqueeze(-1) > bound).any())
    rows = squared_norm.numel()
    return not rows or not float(squared_norm if rows == 1 else squared_norm.max()) > bound


def project_box(values: torch.Tensor, rate: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor,
                band: float = 0.01) -> torch.Tensor:
    """Componentwise projection onto lower <= theta <= upper.

    Within ``band`` times the width of a face, a rate pointing out through that face is scaled linearly down to zero
    at the face, so theta_hat never leaves the box and the rate stays continuous. values, rate: (B, p).
    """
    width = (upper - lower) * band
    # the distance to the face the rate points at (upper where it is positive), in widths, at most 1
    scale = (torch.where(rate > 0, upper - values, values - lower) / width).clamp(0.0, 1.0)
    return rate * scale
