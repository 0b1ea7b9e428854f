"""Errors a user can act on: each names the key, what was expected and what was given."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Mapping


class ConfigError(ValueError):
    """A value that cannot be used, raised by a module on its own argument names; the builder (experiment.py) adds
    the config key (:meth:`within`). The CLI prints it on one line and exits with code 2."""

    def __init__(self, key: str, expected: str, got: object = None):
        self.key = key
        self.expected = expected
        self.got = got
        message = f"{key}: expected {expected}"
        if got is not None:  # a tensor or an array as its nested list: on one line
            message += f", got {(got.tolist() if callable(getattr(got, 'tolist', None)) else got)!r}"
        super().__init__(message)

    def within(self, prefix: str) -> ConfigError:
        """The same error on ``prefix.key``: the key of the argument inside the config node ``prefix``."""
        return ConfigError(f"{prefix}.{self.key}", self.expected, self.got)


def one_line(error: BaseException) -> str:
    """``Type: first line of the message`` (the type alone for an empty message): the cause, on one line."""
    text = str(error).strip()
    return f"{type(error).__name__}: {text.splitlines()[0]}" if text else type(error).__name__


def dtype_name(dtype: object) -> str:
    """A torch dtype as the configs write it: ``float64``, not ``torch.float64``."""
    return str(dtype).removeprefix("torch.")


def described(value: object) -> str:
    """A value as an error's "got" part: a tensor (or an array) as its shape and dtype, ``(2, 3) in float64``;
    anything else as its type's name. (Duck-typed: this module imports no torch, for the commands that need none.)"""
    if hasattr(value, "shape") and hasattr(value, "dtype"):
        return f"{tuple(value.shape)} in {dtype_name(value.dtype)}"
    return type(value).__name__


def number_of(value: object) -> float | None:
    """``value`` as a float, or None where it is not a number (a bool, a string, a list)."""
    if isinstance(value, (bool, str, bytes)):  # float("3") reads a string: a quoted number is a config's mistake
        return None
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        return None


def check_gains(positive: Mapping[str, float] | None = None,
                non_negative: Mapping[str, float] | None = None) -> None:
    """Raise a ConfigError on the argument name of the first gain that is not a finite number > 0 (or >= 0: a zero
    switches the term off). An infinite gain is refused: the laws would turn it into NaN at the first step."""
    for name, value in (positive or {}).items():
        number = number_of(value)
        if number is None or not 0 < number < math.inf:
            raise ConfigError(name, "a positive, finite number", value)
    for name, value in (non_negative or {}).items():
        number = number_of(value)
        if number is None or not 0 <= number < math.inf:
            raise ConfigError(name, "a non-negative, finite number", value)


def check_finite(**values: object) -> None:
    """Raise a ConfigError on the first argument that is not a finite number."""
    for name, value in values.items():
        number = number_of(value)
        if number is None or not math.isfinite(number):
            raise ConfigError(name, "a finite number", value)


def check_count(name: str, value: object, minimum: int = 1, maximum: int = 2 ** 31 - 1) -> int:
    """``value`` as an int, or a ConfigError on ``name`` unless it is an integer in [minimum, maximum] (a float with
    an integral value is taken: a yaml ``1e3``)."""
    number = number_of(value)
    if number is None or not number.is_integer() or not minimum <= number <= maximum:
        raise ConfigError(name, f"an integer in [{minimum}, {maximum}]", value)
    return int(number)


SEED_RANGE = (-2 ** 63, 2 ** 64 - 1)


def check_seed(value: object, key: str = "seed") -> int:
    """``value`` as a seed: an integer that torch's generators take (``manual_seed``'s range); a ConfigError on
    ``key`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, int) or not SEED_RANGE[0] <= value <= SEED_RANGE[1]:
        raise ConfigError(key, f"an integer from {SEED_RANGE[0]} to {SEED_RANGE[1]} (64 bits)", value)
    return value


class OneLineParser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage text), exit code 2: the project's commands but aac-run."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)
