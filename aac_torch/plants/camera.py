"""A pinhole camera: the map between pixels and the normalized image coordinates the IBVS plant works in.

    pixel = f * normalized + c,        normalized = (pixel - c) / f

The paper states its IBVS experiment in pixels but gives no intrinsics. The defaults here (f = 800 px, principal
point (500, 500) px, a 1000 x 1000 px image) are this project's documented choice. Pixels are continuous coordinates,
u to the right and v down (so normalized x1 = (u - c_u) / f_u, x2 = (v - c_v) / f_v), and the image covers
[0, width] x [0, height].
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

from aac_torch.errors import ConfigError


# A focal length in pixels is a few hundred to a few thousand; outside these bounds the image features (pixels over
# the focal length) or their squares leave a float's range, and the plant's first evaluation is non-finite.
FOCAL_LENGTH_RANGE = (1e-3, 1e9)


def _pair(value: float | Sequence[float], key: str, positive: bool) -> tuple[float, float]:
    scalar = isinstance(value, (int, float)) and not isinstance(value, bool)
    try:
        if not scalar and any(isinstance(v, bool) for v in value):  # type: ignore[union-attr]
            raise TypeError
        values = [float(value)] * 2 if scalar else [float(v) for v in value]  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ConfigError(key, "a number or a pair of numbers", value) from None
    if len(values) != 2 or not all(math.isfinite(v) for v in values):
        raise ConfigError(key, "a number or a pair of finite numbers", value)
    if positive and not min(values) > 0:
        raise ConfigError(key, "positive values", value)
    return values[0], values[1]


class PinholeCamera:
    """Intrinsics of an ideal (distortion-free) pinhole camera.

    Every map works on tensors whose last dimension holds (u, v) pairs: shape (..., 2), or a flat feature vector
    (..., 2N) ordered (u_1, v_1, u_2, v_2, ...), the IBVS state layout.

    Parameters
    ----------
    focal_length : float | Sequence[float]
        The focal length f in pixels: one number, or (f_u, f_v).
    principal_point : Sequence[float]
        The principal point (c_u, c_v) in pixels.
    image_size : Sequence[float]
        The image size (width, height) in pixels; the image covers [0, width] x [0, height].
    """

    def __init__(self, focal_length: float | Sequence[float] = 800.0,
                 principal_point: Sequence[float] = (500.0, 500.0), image_size: Sequence[float] = (1000.0, 1000.0)):
        self.focal_length = _pair(focal_length, "focal_length", positive=True)
        low, high = FOCAL_LENGTH_RANGE
        if not all(low <= f <= high for f in self.focal_length):
            raise ConfigError("focal_length", f"focal lengths in [{low:g}, {high:g}] pixels", focal_length)
        self.principal_point = _pair(principal_point, "principal_point", positive=False)
        self.image_size = _pair(image_size, "image_size", positive=True)

    def _constants(self, like: torch.Tensor, last: int) -> tuple[torch.Tensor, torch.Tensor]:
        if last % 2:
            raise ValueError(f"the last dimension must hold (u, v) pairs, got size {last}")
        f = torch.tensor(self.focal_length, dtype=like.dtype, device=like.device).repeat(last // 2)
        c = torch.tensor(self.principal_point, dtype=like.dtype, device=like.device).repeat(last // 2)
        return f, c

    def to_normalized(self, pixels: torch.Tensor) -> torch.Tensor:
        """(..., 2) or (..., 2N) pixels -> the same shape in normalized coordinates."""
        pixels = torch.as_tensor(pixels, dtype=torch.get_default_dtype())
        f, c = self._constants(pixels, pixels.shape[-1])
        return (pixels - c) / f

    def to_pixels(self, normalized: torch.Tensor) -> torch.Tensor:
        """(..., 2) or (..., 2N) normalized coordinates -> the same shape in pixels."""
        normalized = torch.as_tensor(normalized, dtype=torch.get_default_dtype())
        f, c = self._constants(normalized, normalized.shape[-1])
        return normalized * f + c

    def features_from_pixels(self, pixels: torch.Tensor | Sequence[Sequence[float]]) -> torch.Tensor:
        """Points (..., N, 2) in pixels -> the IBVS state (..., 2N) = (x1_1, x2_1, x1_2, x2_2, ...)."""
        pixels = torch.as_tensor(pixels, dtype=torch.get_default_dtype())
        if pixels.ndim < 2 or pixels.shape[-1] != 2:
            raise ValueError(f"pixels must have shape (..., N, 2), got {tuple(pixels.shape)}")
        return self.to_normalized(pixels).flatten(-2)

    def pixels_from_features(self, features: torch.Tensor) -> torch.Tensor:
        """The IBVS state (..., 2N) -> points (..., N, 2) in pixels."""
        features = torch.as_tensor(features, dtype=torch.get_default_dtype())
        return self.to_pixels(features).unflatten(-1, (-1, 2))

    def inside_image(self, pixels: torch.Tensor) -> torch.Tensor:
        """Points (..., 2) in pixels -> (...) bool: inside [0, width] x [0, height]."""
        pixels = torch.as_tensor(pixels, dtype=torch.get_default_dtype())
        if pixels.shape[-1] != 2:
            raise ValueError(f"pixels must have shape (..., 2), got {tuple(pixels.shape)}")
        u, v = pixels[..., 0], pixels[..., 1]
        width, height = self.image_size
        return (u >= 0) & (u <= width) & (v >= 0) & (v <= height)

    def features_inside_image(self, features: torch.Tensor) -> torch.Tensor:
        """The IBVS state (..., 2N) -> (..., N) bool: each point inside the image."""
        return self.inside_image(self.pixels_from_features(features))

    def __repr__(self) -> str:
        return (f"PinholeCamera(focal_length={self.focal_length}, principal_point={self.principal_point}, "
                f"image_size={self.image_size})")
