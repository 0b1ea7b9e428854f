"""Features from a fixed random multilayer network (seeded, never trained), centred at the goal."""

from __future__ import annotations

import math
from typing import Callable, Sequence

import torch
from torch.nn import functional

from aac_torch import memory
from aac_torch.bases.base import CentredBasis
from aac_torch.bases.rbf import per_dimension
from aac_torch.errors import ConfigError, check_count, check_seed


def _silu_derivative(a: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    s = torch.sigmoid(a)
    return s * (1 + a * (1 - s))


# activation -> (sigma, d sigma / d a written with a and h = sigma(a), reusing h where that is cheaper)
MAX_SPREAD = 1e6  # weights (or biases) drawn wider saturate tanh and sigmoid at every state the run visits

ACTIVATIONS: dict[str, tuple[Callable, Callable]] = {
    "tanh": (torch.tanh, lambda a, h: 1 - h * h),
    "sigmoid": (torch.sigmoid, lambda a, h: h * (1 - h)),
    "softplus": (functional.softplus, lambda a, h: torch.sigmoid(a)),
    "silu": (functional.silu, _silu_derivative),
    "sin": (torch.sin, lambda a, h: torch.cos(a)),
}


class MLPBasis(CentredBasis):
    """phi(xbar) = h_L, h_l = sigma(W_l h_(l-1) + b_l), h_0 = xbar / scale: the last hidden layer of a fixed network,
    centred at the goal (see CentredBasis), with the Jacobian propagated forward layer by layer.

    The weights are drawn once from a generator seeded with ``seed``: W_l ~ N(0, weight_std^2 / fan_in),
    b_l ~ N(0, bias_std^2). Biases must not all vanish: with b = 0 an odd activation (tanh, sin) gives an odd network
    whose centred features start at O(|xbar|^3), with no curvature at the goal.

    The defaults (one hidden layer of 64 softplus units, scale 3) serve both paper experiments, the WMR (n = 3,
    errors up to 3) and the IBVS (n = 8, errors of about 1 per coordinate): 64 >= 36 features let the calibration
    reach the 8 x 8 curvature with moderate gains, and softplus units are convex, so the calibrated sum stays a
    bowl well beyond the goal (within 0.67-1.45 times the summed quadratic monomials on |xbar| = 2.7, n = 8, seeds
    0-3), where tanh units or a second layer let it dip below zero in some directions.

    Parameters
    ----------
    n_inputs : int
        n, the size of the regulation error xbar (the builder passes the plant's).
    hidden : Sequence[int]
        The hidden widths; the last is the number of features N (at least 36 for the IBVS calibration).
    activation : str
        The activation sigma: ``softplus``, ``tanh``, ``sigmoid``, ``silu`` or ``sin``. Convex softplus units keep
        the calibrated sum a bowl.
    seed : int
        Seeds the weights (the config passes the top-level seed).
    scale : float | Sequence[float]
        h_0 = xbar / scale, a number or a list of n: keeps an experiment's errors off saturation.
    weight_std : float
        The spread of the weights, W_l ~ N(0, weight_std^2 / fan_in).
    bias_std : float
        The spread of the biases, b_l ~ N(0, bias_std^2). It must be > 0: with tanh or sin, zero biases give an odd
        network with no curvature at the goal.
    calibrate : bool
        Whether the summed features curve at the goal like the summed quadratic monomials (as in RBFBasis and
        CentredBasis); false keeps the raw centred features.
    """

    jacobian_tested = True  # against autograd by tests/test_bases.py, so not again at every build

    def __init__(self, n_inputs: int, hidden: Sequence[int] = (64,), activation: str = "softplus", seed: int = 0,
                 scale: float | Sequence[float] = 3.0, weight_std: float = 1.0, bias_std: float = 1.0,
                 calibrate: bool = True):
        super().__init__()
        self.n_inputs = n_inputs = check_count("n_inputs", n_inputs)
        if activation not in ACTIVATIONS:
            raise ConfigError("activation", f"one of {list(ACTIVATIONS)}", activation)
        if isinstance(hidden, (str, int, float)) or not hidden:
            raise ConfigError("hidden", "a non-empty list of layer widths", hidden)
        try:
            widths = [check_count("hidden", w) for w in hidden]
        except (TypeError, ConfigError):
            raise ConfigError("hidden", "a non-empty list of positive layer widths", list(hidden)) from None
        # the layers' weights, and the critic's N x N Gamma per run (N: the last width), before any of it is drawn
        numbers = sum(w * f for w, f in zip(widths, [n_inputs, *widths[:-1]])) + widths[-1] ** 2
        memory.require(numbers * torch.finfo(torch.get_default_dtype()).bits / 8, "hidden", list(hidden),
                       "a network (with the critic's N x N Gamma per run)")
        check_seed(seed)
        for key, value in [("weight_std", weight_std), ("bias_std", bias_std)]:
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not (number and 0 < value <= MAX_SPREAD):
                raise ConfigError(key, f"a positive spread up to {MAX_SPREAD:g} (beyond it every unit saturates)",
                                  value)
        if not isinstance(calibrate, bool):
            raise ConfigError("calibrate", "true or false", calibrate)
        self.activation = activation
        self._sigma, self._sigma_prime = ACTIVATIONS[activation]
        self.register_buffer("scale", per_dimension(scale, n_inputs, "scale", positive=True))
        generator = torch.Generator().manual_seed(seed)
        dtype = torch.get_default_dtype()
        fan_in = n_inputs
        for layer, width in enumerate(widths):
            weight = torch.randn(width, fan_in, generator=generator, dtype=dtype) * (weight_std / math.sqrt(fan_in))
            bias = torch.randn(width, generator=generator, dtype=dtype) * bias_std
            self.register_buffer(f"weight{layer}", weight)
            self.register_buffer(f"bias{layer}", bias)
            fan_in = width
        self.hidden = widths
        self.n_features = widths[-1]
        self.centre(calibrate)

    def layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        return [(getattr(self, f"weight{k}"), getattr(self, f"bias{k}")) for k in range(len(self.hidden))]

    def raw_features_and_jacobian(self, xbar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h, jac = xbar / self.scale, None
        for weight, bias in self.layers():
            a = h @ weight.T + bias
            h = self._sigma(a)
            # d a / d xbar: W / scale for the first layer (no (B, n, n) identity), W (d h / d xbar) after it
            da = (weight / self.scale)[None] if jac is None else weight @ jac
            jac = self._sigma_prime(a, h)[..., None] * da
        return h, jac

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, hidden={self.hidden}, activation={self.activation}"
