"""Errors of the stage reader and writer (one line each, naming the file and the prim)."""

from __future__ import annotations

from ..errors import StageError, UsdGonioError

__all__ = ["StageError", "WritebackError"]


class WritebackError(UsdGonioError):
    """Baked results that cannot be written back: a bake that does not match its mesh, an output
    path that would overwrite an input, an unwritable directory."""
