"""Errors a user can act on: each names the key, what was expected and what was given."""

from __future__ import annotations

from typing import Mapping


class ConfigError(ValueError):
    """A value that cannot be used, raised by a module on its own argument names; the builder (experiment.py) adds
    the config key (:meth:`within`). The CLI prints it on one line and exits with code 2."""

    def __init__(self, key: str, expected: str, got: object = None):
        self.key = key
        self.expected = expected
        self.got = got
        message = f"{key}: expected {expected}"
        if got is not None:
            message += f", got {got!r}"
        super().__init__(message)

    def within(self, prefix: str) -> ConfigError:
        """The same error on ``prefix.key``: the key of the argument inside the config node ``prefix``."""
        return ConfigError(f"{prefix}.{self.key}", self.expected, self.got)


def check_gains(positive: Mapping[str, float] | None = None,
                non_negative: Mapping[str, float] | None = None) -> None:
    """Raise a ConfigError on the argument name of the first gain that is not > 0 (or >= 0: a zero switches off)."""
    for name, value in (positive or {}).items():
        if not value > 0:
            raise ConfigError(name, "a positive number", value)
    for name, value in (non_negative or {}).items():
        if not value >= 0:
            raise ConfigError(name, "a non-negative number (zero switches the term off)", value)
