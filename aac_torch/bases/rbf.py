"""Gaussian radial basis functions, centred at the goal, with centres on a grid or drawn in a box."""

from __future__ import annotations

import math
from typing import Sequence

import torch

from aac_torch import memory
from aac_torch.bases.base import CentredBasis
from aac_torch.config_values import as_numbers
from aac_torch.errors import ConfigError, check_count, check_seed

LAYOUTS = ("random", "grid")


MAGNITUDE = 1e100  # scales, widths and corners beyond it (or, for scales and widths, below its inverse) leave a
# float's range once squared and inverted: the features' Jacobians turn NaN and the basis cannot be calibrated


def per_dimension(value: float | Sequence[float], size: int, key: str, positive: bool = False) -> torch.Tensor:
    """A number for every dimension or a list of ``size`` numbers, as a (size,) tensor; of magnitude at most
    :data:`MAGNITUDE` (and, with ``positive``, at least its inverse). ``key`` is the argument's name, for the
    error."""
    tensor = as_numbers(value)
    tensor = torch.empty(0) if tensor is None else tensor
    if tensor.ndim == 0:
        tensor = tensor.expand(size).clone()
    what = f"positive numbers in [{1 / MAGNITUDE:g}, {MAGNITUDE:g}]" if positive else \
        f"numbers of magnitude at most {MAGNITUDE:g}"
    low = 1 / MAGNITUDE if positive else -MAGNITUDE
    if tensor.shape != (size,) or not ((low <= tensor) & (tensor <= MAGNITUDE)).all():
        raise ConfigError(key, f"a number or a list of {size} ({what})", value)
    return tensor


def _require_memory(centres: int, n: int, symmetric: bool, key: str, got: object) -> None:
    """Refuse (on ``key``) a centre set whose making would not fit in memory, before any of it exists: the centres
    and their mirrors (N x n each), the N x N distances that find the missing mirrors, and the calibration's
    Hessians and pseudo-inverse (about 3 N n^2); N counts the mirrors."""
    features = 2 * centres if symmetric else centres
    numbers = 4 * features * n + (centres * centres if symmetric else 0) + 3 * features * n * n
    memory.require(numbers * torch.finfo(torch.get_default_dtype()).bits // 8, key, got,
                   what=f"a basis of {features} features")


def _counts(counts: object, n_inputs: int) -> list[int]:
    """The grid layout's centres per dimension: a positive integer for every one, or a list of ``n_inputs``."""
    if isinstance(counts, (int, float)) and not isinstance(counts, bool):
        counts = [counts] * n_inputs
    try:
        checked = [check_count("counts", c) for c in counts]  # type: ignore[union-attr]
    except (TypeError, ConfigError):
        raise ConfigError("counts", f"a positive integer or a list of {n_inputs}", counts) from None
    if len(checked) != n_inputs:
        raise ConfigError("counts", f"a positive integer or a list of {n_inputs}", counts)
    return checked


class RBFBasis(CentredBasis):
    """phi_k(xbar) = exp(-|z - c_k|^2 / (2 s_k^2)), z = xbar / scale, centred at the goal (see CentredBasis).

    With ``symmetric`` the centre set is closed under c -> -c, so the features come in pairs phi(z), phi(-z) and a
    broadcast weight gives an even V_hat, as the quadratic monomials do, with no odd terms to tilt it: for n = 8 the
    calibrated sum stays within 0.70-1.45 times the summed quadratic monomials on |xbar| = 2.7 (seeds 0-3), where 80
    draws alone dip below zero.

    The defaults (40 centres drawn in [-1, 1]^n and their mirrors: 80 features, width 1, scale 4, so Gaussians 4
    wide over a box of +-4 in xbar) serve both paper experiments, the WMR (n = 3, errors up to 3) and the IBVS
    (n = 8, errors of about 1 per coordinate). Mirrored pairs share their curvature at the goal, so the calibration
    of an n = 8 basis needs 36 pairs at least; 40 keep the least-norm gains moderate, and Gamma is 80 x 80.

    Parameters
    ----------
    n_inputs : int
        n, the size of the regulation error xbar (the builder passes the plant's).
    layout : str
        How the centres are placed: ``random`` (``n_centres`` drawn uniformly in the box [low, high], seeded) or
        ``grid`` (``counts`` evenly spaced centres per dimension from low to high, the midpoint where a count is 1).
    n_centres : int
        Random layout: how many centres to draw (with ``symmetric``, twice as many features).
    counts : int | Sequence[int]
        Grid layout: centres per dimension, a number or a list of n (prod(counts) in all: 27 for n = 3).
    low : float | Sequence[float]
        The lower corner of the box of centres, in units of z: a number or a list of n.
    high : float | Sequence[float]
        The upper corner of the box of centres, in units of z: a number or a list of n.
    width : float | Sequence[float]
        The Gaussian width s in units of z: one number, or a list of one per centre (in the order of ``centres``:
        the grid or the draws, then the added mirrors).
    symmetric : bool
        Whether to add the mirror image -c of every centre, for features in pairs phi(z), phi(-z) and an even V_hat.
        Every drawn centre gets its mirror (2 n_centres centres), a grid the mirrors it lacks (none for a box
        symmetric about 0).
    seed : int
        Seeds the random centres (the config passes the top-level seed).
    scale : float | Sequence[float]
        z = xbar / scale, a number or a list of n: fits box and widths to the size of an experiment's errors.
    calibrate : bool
        Whether to scale the centred features so that, summed, they curve at the goal like the summed quadratic
        monomials (CentredBasis), so a broadcast initial weight starts from the polynomial basis's V_hat near the
        goal. False keeps the raw centred Gaussians.
    """

    jacobian_tested = True  # against autograd by tests/test_bases.py, so not again at every build

    def __init__(self, n_inputs: int, layout: str = "random", n_centres: int = 40, counts: int | Sequence[int] = 3,
                 low: float | Sequence[float] = -1.0, high: float | Sequence[float] = 1.0,
                 width: float | Sequence[float] = 1.0, symmetric: bool = True, seed: int = 0,
                 scale: float | Sequence[float] = 4.0, calibrate: bool = True):
        super().__init__()
        self.n_inputs = n_inputs = check_count("n_inputs", n_inputs)
        if layout not in LAYOUTS:
            raise ConfigError("layout", f"one of {list(LAYOUTS)}", layout)
        for key, flag in [("symmetric", symmetric), ("calibrate", calibrate)]:
            if not isinstance(flag, bool):
                raise ConfigError(key, "true or false", flag)
        check_seed(seed)
        low_t = per_dimension(low, n_inputs, "low")
        high_t = per_dimension(high, n_inputs, "high")
        if not (high_t > low_t).all():
            raise ConfigError("high", "numbers above low in every dimension", high)
        # both layouts' sizes are checked, whichever is used: a wrong one had passed unseen under the other layout
        counts = _counts(counts, n_inputs)
        n_centres = check_count("n_centres", n_centres)
        if layout == "grid":
            _require_memory(math.prod(counts), n_inputs, symmetric, "counts", counts)
            axes = [torch.linspace(lo, hi, c) if c > 1 else torch.tensor([(lo + hi) / 2])
                    for lo, hi, c in zip(low_t.tolist(), high_t.tolist(), counts)]
            centres = torch.cartesian_prod(*axes).reshape(-1, n_inputs)
        else:
            _require_memory(n_centres, n_inputs, symmetric, "n_centres", n_centres)
            generator = torch.Generator().manual_seed(seed)
            unit = torch.rand(n_centres, n_inputs, generator=generator, dtype=low_t.dtype)
            centres = low_t + (high_t - low_t) * unit
        if symmetric:  # close the set under c -> -c, keeping the order: the given centres, then the missing mirrors
            mirrors = -centres
            missing = (torch.cdist(mirrors, centres) > 1e-12 * (1 + centres.abs().max())).all(dim=1)
            centres = torch.cat([centres, mirrors[missing]])
        self.layout, self.symmetric = layout, symmetric
        self.n_features = centres.shape[0]
        self.register_buffer("centres", centres)
        self.register_buffer("widths", per_dimension(width, self.n_features, "width", positive=True))
        self.register_buffer("scale", per_dimension(scale, n_inputs, "scale", positive=True))
        self.centre(calibrate)

    def raw_features_and_jacobian(self, xbar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        offsets = (xbar / self.scale)[:, None, :] - self.centres  # (B, N, n)
        inverse_variance = self.widths[:, None] ** -2
        phi = torch.exp(-0.5 * (offsets * offsets * inverse_variance[None]).sum(dim=-1))
        # d phi / d xbar_i = -phi (z_i - c_i) / s^2 / scale_i
        jac = -phi[..., None] * offsets * inverse_variance[None] / self.scale
        return phi, jac

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, layout={self.layout}, symmetric={self.symmetric}"
