"""The wheeled mobile robot of the paper's section V.B (unicycle kinematics with unknown wheel constants)."""

from __future__ import annotations

import torch

from aac_torch.errors import ConfigError, check_finite
from aac_torch.plants.base import DriftFreePlant


class WheeledMobileRobot(DriftFreePlant):
    """x = (X, Y, psi), u = (v, omega), theta = (a, b):

        g = [[a cos psi, 0], [a sin psi, 0], [0, b]],
        Y = [[cos psi, sin psi, 0, 0, 0, 0], [0, 0, 0, 0, 0, 1]]^T.

    a relates to the wheel radius and b to the distance between the wheels.

    Parameters
    ----------
    a : float
        The true wheel constant a, related to the wheel radius (g = [[a cos psi, 0], [a sin psi, 0], [0, b]]).
    b : float
        The true wheel constant b, related to the distance between the wheels.
    """

    state_names = ("X", "Y", r"\psi")
    input_names = ("v", r"\omega")
    param_names = ("a", "b")
    state_units = ("m", "m", "rad")
    input_units = ("m/s", "rad/s")

    def __init__(self, a: float = 1.5, b: float = 1.0):
        check_finite(a=a, b=b)
        for name, value in (("a", a), ("b", b)):  # a zero constant takes one input's effect away: g loses its rank
            if float(value) == 0:
                raise ConfigError(name, "a nonzero wheel constant (g = [[a cos psi, 0], [a sin psi, 0], [0, b]] "
                                  "loses its rank at zero)", value)
        super().__init__(n=3, m=2, p=2)
        self.set_theta_true([a, b])

    def regressor(self, x: torch.Tensor) -> torch.Tensor:
        psi = x[:, 2]
        zero, one = torch.zeros_like(psi), torch.ones_like(psi)
        rows = (torch.cos(psi), zero, torch.sin(psi), zero, zero, zero, zero, zero, zero, zero, zero, one)
        return torch.stack(rows, dim=-1).view(x.shape[0], 6, 2)
