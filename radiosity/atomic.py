"""Atomic output files: the one way every output of the project is written.

A file is written under a temporary name in its destination directory (so :func:`os.replace` is
atomic) and moved into place only when writing succeeded: a reader never sees a partial file and
a failed run leaves the previous file (or none) behind, with no temporary file. The file gets the
usual permissions (``0o666`` minus the umask), not :func:`tempfile.mkstemp`'s ``0o600``.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator

__all__ = ["atomic_path", "atomic_open"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, error: type[Exception] = OSError) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix, so writers that choose the format
    by extension still work); on success it replaces ``path``, on an exception it is deleted.

    A temporary file that cannot be created raises ``error("<path>: cannot write: <reason>")``.
    Nested ``atomic_path`` blocks replace their files innermost first, so enter the file that
    points at the others (e.g. a root layer) first to move it into place last.
    """
    target = Path(path)
    directory = target.parent if str(target.parent) else Path(".")
    try:
        fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=target.suffix or ".tmp",
                                    dir=directory)
    except OSError as exc:
        raise error(f"{target}: cannot write: {exc.strerror or exc}") from None
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", *, encoding: str | None = "utf-8",
                newline: str | None = "\n", error: type[Exception] = OSError) -> Iterator[IO]:
    """Open ``path`` for writing (``mode`` ``"w"`` text or ``"wb"`` binary) through
    :func:`atomic_path`; the data is flushed to disk before the file is moved into place."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open mode must be 'w' or 'wb', not {mode!r}")
    binary = mode == "wb"
    with atomic_path(path, error=error) as tmp:
        with open(tmp, mode, encoding=None if binary else encoding,
                  newline=None if binary else newline) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
