"""State-derivative estimates for the history stack, from states sampled around a recording time.

A rule is a finite-difference stencil: xdot(t) ~ sum_i weights_i x(t + offsets_i h) / h. The simulation samples the
solution at those times inside the integration segment, so the estimate sees the true trajectory, as sampled states
from a real plant would. ``exact`` uses the plant's true derivative instead, for ideal studies.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Stencil:
    offsets: tuple[float, ...]
    weights: tuple[float, ...]
    order: int

    def estimate(self, samples: torch.Tensor, step: float) -> torch.Tensor:
        """samples: (len(offsets), B, n) states at t + offsets * step -> (B, n)."""
        weights = torch.as_tensor(self.weights, dtype=samples.dtype, device=samples.device)
        return (weights @ samples.reshape(len(weights), -1)).view(samples.shape[1:]) / step  # einsum: 8 us


STENCILS: dict[str, Stencil | None] = {
    "exact": None,
    # second order, error h^2 x'''/6
    "central": Stencil(offsets=(-1.0, 0.0, 1.0), weights=(-0.5, 0.0, 0.5), order=2),
    # fourth order, error h^4 x^(5)/30
    "five_point": Stencil(offsets=(-2.0, -1.0, 0.0, 1.0, 2.0), weights=(1 / 12, -8 / 12, 0.0, 8 / 12, -1 / 12), order=4),
    # one-sided, second order: needs no state after the recording time
    "backward": Stencil(offsets=(-2.0, -1.0, 0.0), weights=(0.5, -2.0, 1.5), order=2),
    # Savitzky-Golay: the slope at the centre of the least-squares quadratic through 9 samples, weights i / 60.
    # Second order like the central difference, but it averages: white noise of std s on the samples gives a
    # derivative error of std s / (sqrt(60) h) instead of s / (sqrt(2) h), and the fit damps what varies faster than
    # its window of 8 h. The remedy for measured states (measurement=noise) with a step h of milliseconds or more
    "savitzky_golay": Stencil(offsets=tuple(float(i) for i in range(-4, 5)),
                              weights=tuple(i / 60 for i in range(-4, 5)), order=2),
}
