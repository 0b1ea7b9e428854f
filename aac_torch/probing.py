"""Exploration signals added to the actor's control to keep the critic regressor exciting (Assumption ass:assumptionPE)."""

from __future__ import annotations

import math

import torch
from torch import nn


class Probe(nn.Module):
    """A probing signal: forward(t, batch_size, m) -> (B, m), added to u_hat before it reaches the plant."""

    def forward(self, t: torch.Tensor, batch_size: int, m: int) -> torch.Tensor:
        raise NotImplementedError


class NoProbe(Probe):
    def forward(self, t: torch.Tensor, batch_size: int, m: int) -> torch.Tensor:
        return t.new_zeros(batch_size, m)


class PaperProbe(Probe):
    """The paper's signal, the same on every input channel:

        amplitude e^(-decay t) (sin^2(pi t / 5) cos(pi t / 2) + sin^2(2 pi t / 3) cos(0.1 t)
                                + sin^2(-1.2 e^(-0.01 t)) cos(0.5 t) + sin^5(e^(-0.1 t)))

    with amplitude 0.01 and decay 1 in the paper.
    """

    def __init__(self, amplitude: float = 0.01, decay: float = 1.0):
        super().__init__()
        self.amplitude, self.decay = float(amplitude), float(decay)

    def signal(self, t: torch.Tensor) -> torch.Tensor:
        shape = (torch.sin(math.pi * t / 5) ** 2 * torch.cos(math.pi * t / 2)
                 + torch.sin(2 * math.pi * t / 3) ** 2 * torch.cos(0.1 * t)
                 + torch.sin(-1.2 * torch.exp(-0.01 * t)) ** 2 * torch.cos(0.5 * t)
                 + torch.sin(torch.exp(-0.1 * t)) ** 5)
        return self.amplitude * torch.exp(-self.decay * t) * shape

    def forward(self, t: torch.Tensor, batch_size: int, m: int) -> torch.Tensor:
        return self.signal(t).expand(batch_size, m)

    def extra_repr(self) -> str:
        return f"amplitude={self.amplitude}, decay={self.decay}"
