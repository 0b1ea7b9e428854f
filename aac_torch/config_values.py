"""Config values turned into tensors, with errors that name the argument."""

from __future__ import annotations

from typing import Sequence

import torch

from aac_torch.errors import ConfigError


def holds_bool(value: object) -> bool:
    """Whether ``value`` is a bool or a (nested) list holding one: torch would read true as 1.0, which a number in a
    config never means."""
    if isinstance(value, bool):
        return True
    return isinstance(value, Sequence) and not isinstance(value, str) and any(holds_bool(item) for item in value)


def as_numbers(value: object, dtype: torch.dtype | None = None) -> torch.Tensor | None:
    """``value`` (a number, a (nested) list of numbers, a tensor) as a tensor of ``dtype`` (default: torch's), or None
    where it is not numbers: a string, ragged lists, or a bool anywhere in it."""
    if holds_bool(value):
        return None
    try:
        return torch.as_tensor(value, dtype=dtype or torch.get_default_dtype())
    except (TypeError, ValueError, RuntimeError):
        return None


def broadcast_vector(value: float | Sequence[float], size: int, key: str, what: str) -> torch.Tensor:
    """A scalar broadcast to ``size`` entries, or an explicit list of that length; ``key`` is the argument's name and
    ``what`` says what the entries are for the error message, e.g. "weights (the basis has 6 features)"."""
    vector = as_numbers(value)
    if vector is None:
        raise ConfigError(key, f"a number or a list of {size} {what}", value)
    if vector.ndim == 0:
        vector = vector.expand(size).clone()
    if vector.shape != (size,):
        raise ConfigError(key, f"a number or a list of {size} {what}", value)
    if not torch.isfinite(vector).all():
        raise ConfigError(key, f"finite {what}", value)
    return vector
