"""Config values turned into tensors, with errors that name the argument."""

from __future__ import annotations

from typing import Sequence

import torch

from aac_torch.errors import ConfigError


def broadcast_vector(value: float | Sequence[float], size: int, key: str, what: str) -> torch.Tensor:
    """A scalar broadcast to ``size`` entries, or an explicit list of that length; ``key`` is the argument's name and
    ``what`` says what the entries are for the error message, e.g. "weights (the basis has 6 features)"."""
    if isinstance(value, bool) or (isinstance(value, Sequence) and any(isinstance(item, bool) for item in value)):
        raise ConfigError(key, f"a number or a list of {size} {what}", value)  # torch would take true as 1.0
    try:
        vector = torch.as_tensor(value, dtype=torch.get_default_dtype())
    except (TypeError, ValueError):
        raise ConfigError(key, f"a number or a list of {size} {what}", value) from None
    if vector.ndim == 0:
        vector = vector.expand(size).clone()
    if vector.shape != (size,):
        raise ConfigError(key, f"a number or a list of {size} {what}", value)
    if not torch.isfinite(vector).all():
        raise ConfigError(key, f"finite {what}", value)
    return vector
