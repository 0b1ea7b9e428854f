"""Errors a user can act on: each names the config key, what was expected and what was given."""

from __future__ import annotations


class ConfigError(ValueError):
    """A config value that cannot be used. The CLI prints it on one line and exits with code 2."""

    def __init__(self, key: str, expected: str, got: object = None):
        self.key = key
        self.expected = expected
        self.got = got
        message = f"{key}: expected {expected}"
        if got is not None:
            message += f", got {got!r}"
        super().__init__(message)
