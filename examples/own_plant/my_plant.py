"""A plant and a state cost written outside aac_torch, found by Hydra through ``_target_: my_plant.<name>``.

Nothing here is registered anywhere: the folder only has to be importable (``PYTHONPATH=.``).
"""

from __future__ import annotations

import torch

from aac_torch.plants import DriftFreePlant


class LeverStage(DriftFreePlant):
    """A two-axis stage whose second motor drives through a lever that lengthens with the first axis:

        x1_dot = a u1,      x2_dot = b (1 + x1^2) u2,      theta = (a, b) unknown motor gains.

    vec(g) is column-major, (g11, g21, g12, g22) = (a, 0, 0, b (1 + x1^2)), so Y(x) is (4, 2) with
    Y[0, 0] = 1 and Y[3, 1] = 1 + x1^2.
    """

    state_names = ("x_1", "x_2")
    input_names = ("u_1", "u_2")
    param_names = ("a", "b")

    def __init__(self, a: float = 1.0, b: float = 1.0):
        super().__init__(n=2, m=2, p=2)
        self.set_theta_true([a, b])

    def regressor(self, x: torch.Tensor) -> torch.Tensor:
        y = x.new_zeros(x.shape[0], 4, 2)  # (B, n*m, p): every tensor is batch first
        y[:, 0, 0] = 1.0
        y[:, 3, 1] = 1.0 + x[:, 0] ** 2
        return y


def soft_cost(xbar: torch.Tensor, weight: float = 1.0) -> torch.Tensor:
    """Q(xbar) = weight |xbar|^2 + |xbar|^4 / 4: positive definite, steeper far from the goal. (B, n) -> (B,)."""
    squared = (xbar ** 2).sum(dim=-1)
    return weight * squared + squared ** 2 / 4
