"""What every ``usdgonio`` command shares: the program name, the one-line error and warning
format, and the ``--model`` choices (read without importing the models)."""

from __future__ import annotations

from pathlib import Path

import click

__all__ = ["PROG", "EXIT_ERROR", "error_line", "warn", "model_names", "default_model",
           "os_error_message"]

PROG = "usdgonio"
#: Exit status of every reported error (bad input, bad option, unreadable/unwritable file).
EXIT_ERROR = 2


def model_names() -> tuple[str, ...]:
    """The ``--model`` choices."""
    from radiosity.gonio import MODEL_NAMES

    return MODEL_NAMES


def default_model() -> str:
    """The default ``--model``."""
    from radiosity.gonio import DEFAULT_MODEL

    return DEFAULT_MODEL


def _one_line(text: str) -> str:
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


def error_line(message: str) -> str:
    """The stderr line of an error."""
    return f"{PROG}: error: {_one_line(message)}"


def warn(path: str | Path, text: str) -> None:
    """Print ``usdgonio: warning: <path>: <text>`` on stderr."""
    click.echo(f"{PROG}: warning: {path}: {_one_line(text)}", err=True)


def os_error_message(exc: OSError) -> str:
    """``<file>: <reason>`` of an :class:`OSError` (the reason alone if it names no file)."""
    reason = exc.strerror or str(exc)
    if exc.filename is not None:
        return f"{exc.filename}: {reason}"
    return reason
