"""Errors raised for bad input: one line, naming the file or setting and the problem."""

from __future__ import annotations

import sys
from pathlib import Path


class SurgactError(Exception):
    """Base of every error surgact raises on purpose (bad data, bad config)."""


class DataError(SurgactError, ValueError):
    """A data file or folder is missing or malformed.

    The message always starts with the offending path so that a user can open it directly.
    """

    def __init__(self, path: str | Path | None, problem: str) -> None:
        self.path = None if path is None else Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path is not None else problem)

    def __reduce__(self) -> tuple[type[DataError], tuple[Path | None, str]]:
        # rebuilt from its own arguments: a fold worker's error reaches the parent as it is
        # (the default rebuilds from the message alone, which fails and stalls the fold pool)
        return type(self), (self.path, self.problem)


class ConfigError(SurgactError, ValueError):
    """A configuration value is unknown or inconsistent (names the setting)."""


def error_lines(error: SurgactError) -> list[str]:
    """``error: <line>`` for each line (problem) of the error."""
    return [f"error: {line}" for line in str(error).splitlines() or [type(error).__name__]]


def report(error: SurgactError) -> None:
    """Print ``error: <line>`` on stderr for each line (problem) of the error."""
    for line in error_lines(error):
        print(line, file=sys.stderr)
