"""User-facing errors: each prints as one line naming the input and what is wrong."""

from __future__ import annotations

__all__ = ["UsdGonioError", "PhotometryError", "StageError"]


class UsdGonioError(Exception):
    """Base of every error the CLI reports as one line (exit status 2) instead of a traceback."""


class PhotometryError(UsdGonioError):
    """A photometric file that cannot be read.

    ``str(err)`` is ``"<path>:<line>: <message>"`` (the line is omitted when unknown).
    """

    def __init__(self, path: str, message: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        self.message = message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


class StageError(UsdGonioError):
    """A stage that cannot be opened, read for the solver (no renderable mesh, bad topology) or
    written. ``str(err)`` is ``"<file>: <problem>"`` or ``"<file>: <prim>: <problem>"``."""
