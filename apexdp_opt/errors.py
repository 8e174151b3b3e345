"""Error hierarchy: every message names the file, line and field where it can."""
from __future__ import annotations


class ApexError(Exception):
    """Base class of every error the toolkit raises on purpose."""


class AssetError(ApexError):
    """A data file is missing, malformed, or holds an impossible value."""

    def __init__(self, path: object, message: str, line: int | None = None, field: str | None = None):
        where = f"{path}"
        if line is not None:
            where += f":{line}"
        if field is not None:
            where += f" ({field})"
        super().__init__(f"{where}: {message}")
        self.path, self.line, self.field = path, line, field


class ModelError(ApexError):
    """A car, track or problem that the model cannot represent."""


class SolverError(ApexError):
    """A solver is unavailable or was asked for something it cannot do."""
