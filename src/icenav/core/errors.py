"""One exception hierarchy for icenav.

The CLI turns any :class:`IcenavError` into one line on stderr and exit status 2; anything else keeps
its traceback.  Rejected estimates are *not* exceptions: they are ``Motion(valid=False, reason=...)``.
"""

from __future__ import annotations

from pathlib import Path


class IcenavError(Exception):
    """Base class of every error icenav raises on purpose."""


class DatasetError(IcenavError):
    """A dataset file is missing, unreadable or malformed.  The message names the file."""

    def __init__(self, path: str | Path, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class FileFormatError(DatasetError):
    """A single file (TUM, CSV, YAML, image) does not follow its format."""


class ConfigError(IcenavError):
    """A configuration value or command-line argument is invalid.  The message names the field."""


class SimulationError(IcenavError):
    """The simulator cannot produce what was asked (unknown scenario, impossible geometry)."""


class FusionError(IcenavError):
    """The fusion graph cannot be solved (under-constrained or numerically indeterminate)."""


class EvaluationError(IcenavError):
    """A trajectory cannot be compared with the truth (no stamps in common, a degenerate alignment)."""
