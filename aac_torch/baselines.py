"""Fixed feedback laws to measure the actor-critic against, on the same plant, cost, probing and outputs."""

from __future__ import annotations

from typing import Sequence

import torch

from aac_torch.closed_loop import Policy
from aac_torch.config_values import as_numbers
from aac_torch.errors import ConfigError, check_gains
from aac_torch.plants.base import DriftFreePlant

IBVS_DEPTHS = ("true", "desired", "fixed")


class ClassicIBVS(Policy):
    """The classic pseudo-inverse IBVS law (Chaumette & Hutchinson 2006) in the paper's sign convention:

        u = -lambda g(x, theta_d)^+ xbar,

    so that with the exact image Jacobian xbar_dot = -lambda g g^+ xbar (exponential decrease of the feature error
    in the range of g). g is the paper's Jacobian (minus the classic interaction matrix) at the CURRENT features,
    built with the inverse depths chosen by ``depth``:

        ``"true"``: the true inverse depth of each point at this instant (the exact interaction matrix): from the
            hidden depths for the rigid model (each point its own 1/Z_i, also with a scalar-theta plant), from the
            plant's theta_true for the constant model.
        ``"desired"``: ``inverse_depth`` for every point, meant as the inverse depth at the goal pose.
        ``"fixed"``: ``inverse_depth`` for every point, meant as some constant estimate.

    ``desired`` and ``fixed`` compute the same law from the one value ``inverse_depth``; the two names record intent.

    Parameters
    ----------
    gain : float
        The gain lambda > 0 of u = -lambda g^+ xbar, in 1/s.
    depth : str
        Which inverse depths build g: ``true`` (each point's true 1/Z), ``desired`` or ``fixed`` (both use
        ``inverse_depth``).
    inverse_depth : float | Sequence[float]
        The inverse depth 1/Z that ``desired`` and ``fixed`` use: one number, or one per point.
    """

    def __init__(self, gain: float = 0.5, depth: str = "true", inverse_depth: float | Sequence[float] = 0.5):
        super().__init__()
        check_gains(positive={"gain": gain})  # an infinite one too: the law's control would be NaN
        if depth is True or depth == "True":  # a bare true (command line, YAML) is a boolean: a str field has "True"
            depth = "true"
        if depth not in IBVS_DEPTHS:
            raise ConfigError("depth", f"one of {list(IBVS_DEPTHS)}", depth)
        value = as_numbers(inverse_depth)
        if value is None or value.ndim > 1 or not (value.numel() >= 1 and torch.isfinite(value).all()
                                                   and (value > 0).all()):
            raise ConfigError("inverse_depth", "positive inverse depths 1/Z: a number or a list of one per point",
                              inverse_depth)
        value = value.reshape(-1)
        self.gain = float(gain)
        self.depth = depth
        self.register_buffer("inverse_depth", value)

    def check_plant(self, plant: DriftFreePlant) -> None:
        """Raise a ConfigError unless ``plant`` is an image-based visual servo (it has the interaction matrix the
        law inverts): the builder calls it before the first evaluation."""
        if not hasattr(plant, "interaction"):
            raise ConfigError("plant", "a policy for this plant: ClassicIBVS needs an image-based visual servo plant "
                              "(plant=ibvs, e.g. experiment=ibvs_paper)", type(plant).__name__)

    def inverse_depths(self, x: torch.Tensor, hidden: torch.Tensor, plant: DriftFreePlant) -> torch.Tensor:
        """The inverse depth of each point the law uses: (B, N)."""
        if self.depth == "true":
            return plant.true_inverse_depths(x, hidden)
        if self.inverse_depth.numel() not in (1, plant.n_points):
            raise ConfigError("inverse_depth", f"a number or a list of {plant.n_points}",
                              self.inverse_depth.tolist())
        return self.inverse_depth.to(x).expand(x.shape[0], plant.n_points)

    def forward(self, t: torch.Tensor, x: torch.Tensor, xbar: torch.Tensor, hidden: torch.Tensor,
                plant: DriftFreePlant) -> torch.Tensor:
        if not hasattr(plant, "interaction"):
            raise TypeError(f"ClassicIBVS needs an image-based visual servo plant, got {type(plant).__name__}")
        jacobian = plant.interaction(x, self.inverse_depths(x, hidden, plant))
        return -self.gain * (torch.linalg.pinv(jacobian) @ xbar[:, :, None])[..., 0]

    def extra_repr(self) -> str:
        return f"gain={self.gain}, depth={self.depth}, inverse_depth={self.inverse_depth.tolist()}"
