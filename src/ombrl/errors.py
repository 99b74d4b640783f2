"""User-facing errors: each says what is wrong and how to fix it; the CLI prints them without a traceback."""

from __future__ import annotations


class OmbrlError(Exception):
    """Base class of errors the user can act on."""

    def __init__(self, message: str, hint: str = "") -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        return f"{self.message}\n  hint: {self.hint}" if self.hint else self.message


class DatasetError(OmbrlError):
    """A dataset file or array is missing, malformed or inconsistent."""


class ConfigError(OmbrlError):
    """A configuration value or combination is invalid."""
