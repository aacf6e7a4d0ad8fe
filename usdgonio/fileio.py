"""File helpers for the command line: atomic output files and the directions CSV.

Outputs are written to a temporary file in the destination directory and moved into place with
:func:`os.replace`, so a reader never sees a partial file and a failed run leaves the previous
file (or no file) behind. Inputs are only ever opened for reading.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from radiosity.atomic import atomic_open

from .errors import UsdGonioError

__all__ = ["CsvError", "atomic_write", "check_output_path", "prepare_output_path",
           "ensure_not_input", "DirectionsCsv",
           "read_directions_csv", "read_text_file", "write_sampled_csv", "DIRECTIONS_HEADER",
           "SAMPLED_HEADER", "UNIT_TOLERANCE"]

#: Header of the light-local directions CSV (``usdgonio photometry sample --directions``).
DIRECTIONS_HEADER = ("dx", "dy", "dz")
#: Header of the sampled intensities CSV: the directions as given, then candela.
SAMPLED_HEADER = ("dx", "dy", "dz", "candela")
#: Directions whose norm differs from 1 by more than this are normalised (with a warning).
UNIT_TOLERANCE = 1e-6


class CsvError(UsdGonioError):
    """A CSV input that cannot be used; ``str(err)`` is ``"<path>:<line>: <message>"``."""

    def __init__(self, path: str | os.PathLike, message: str, line: int | None = None):
        self.path = os.fspath(path)
        self.line = line
        self.message = message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


# --------------------------------------------------------------------------- atomic writes
def atomic_write(path: str | os.PathLike, mode: str = "w", *, encoding: str | None = "utf-8",
                 newline: str | None = "\n"):
    """Open ``path`` for writing through a temporary file, replaced into place on success
    (:func:`radiosity.atomic.atomic_open`); ``mode`` is ``"w"`` (text) or ``"wb"`` (binary).
    A directory, or a directory that cannot be written, raises :class:`UsdGonioError` naming
    ``path``."""
    target = Path(path)
    if target.is_dir():
        raise UsdGonioError(f"{target}: is a directory")
    return atomic_open(target, mode, encoding=encoding, newline=newline, error=UsdGonioError)


def check_output_path(path: str | os.PathLike) -> Path:
    """Fail early (:class:`UsdGonioError`) if ``path`` cannot be an output file: its directory
    is missing or it is a directory itself. Nothing is created."""
    target = Path(path)
    if target.is_dir():
        raise UsdGonioError(f"{target}: is a directory")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise UsdGonioError(f"{target}: cannot write: directory {parent} does not exist")
    return target


def prepare_output_path(path: str | os.PathLike) -> Path:
    """Create the missing folders of an output file (like ``mkdir -p``), then
    :func:`check_output_path`. Call it once the inputs are known to exist, so a run that fails
    on its input leaves no empty folders behind. A path component that is a file raises
    :class:`UsdGonioError`."""
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsdGonioError(f"{target}: cannot create directory {parent}: "
                            f"{exc.strerror or exc}") from None
    return check_output_path(target)


def ensure_not_input(output: str | os.PathLike, *inputs: str | os.PathLike) -> None:
    """Raise :class:`UsdGonioError` if ``output`` is one of ``inputs`` (inputs are never modified)."""
    out = Path(output)
    for item in inputs:
        src = Path(item)
        same = False
        try:
            same = out.exists() and src.exists() and os.path.samefile(out, src)
        except OSError:
            same = False
        if same or out.resolve() == src.resolve():
            raise UsdGonioError(f"{out}: output would overwrite the input file {src}")


# ---------------------------------------------------------------------------- directions CSV
@dataclass(frozen=True)
class DirectionsCsv:
    """Directions read from a CSV file.

    Attributes
    ----------
    path : the file read.
    fields : (n,) the data rows as given, whitespace removed (``"dx,dy,dz"`` text), in file order.
    directions : (n, 3) unit vectors (light-local frame), normalised where needed.
    line_numbers : (n,) 1-based line number of each row in the file.
    n_normalised : how many rows had a norm differing from 1 by more than :data:`UNIT_TOLERANCE`.
    """

    path: str
    fields: list[str]
    directions: np.ndarray
    line_numbers: np.ndarray
    n_normalised: int


def read_text_file(path: Path) -> str:
    """A UTF-8 text input (BOM allowed); unreadable or non-UTF-8 files are a :class:`CsvError`."""
    try:
        data = path.read_bytes()
    except IsADirectoryError:
        raise CsvError(path, "is a directory") from None
    except OSError as exc:
        raise CsvError(path, f"cannot read file: {exc.strerror or exc}") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise CsvError(path, "not UTF-8 text", line) from None


def _find_bad_row(path: Path, rows: list[str], line_numbers: np.ndarray, ncol: int) -> None:
    """Raise the :class:`CsvError` of the first malformed row (slow path, after numpy failed)."""
    for text, line in zip(rows, line_numbers):
        values = text.split(",")
        if len(values) != ncol:
            raise CsvError(path, f"expected {ncol} values ({','.join(DIRECTIONS_HEADER)}), "
                                 f"got {len(values)}", int(line))
        for name, value in zip(DIRECTIONS_HEADER, values):
            try:
                float(value)
            except ValueError:
                shown = value.strip() or "(empty)"
                raise CsvError(path, f"{name}: not a number: {shown!r}", int(line)) from None


def read_directions_csv(path: str | os.PathLike) -> DirectionsCsv:
    """Read a ``dx,dy,dz`` CSV of light-local directions.

    The header must be exactly ``dx,dy,dz`` (spaces around names allowed); every other non-blank
    line is one direction of three numbers. Vectors must be finite and non-zero; the others are
    normalised. Raises :class:`CsvError` (``"<path>:<line>: <message>"``) on bad input.
    Parsing is vectorised (numpy), so millions of rows take about a second.
    """
    path = Path(path)
    lines = read_text_file(path).splitlines()
    header_index = next((i for i, text in enumerate(lines) if text.strip()), None)
    if header_index is None:
        raise CsvError(path, f"empty file; expected header {','.join(DIRECTIONS_HEADER)!r}", 1)
    header = [name.strip() for name in lines[header_index].split(",")]
    if tuple(header) != DIRECTIONS_HEADER:
        raise CsvError(path, f"expected header {','.join(DIRECTIONS_HEADER)!r}, got "
                             f"{lines[header_index].strip()!r}", header_index + 1)

    body = lines[header_index + 1:]
    while body and not body[-1].strip():
        body.pop()
    first_line = header_index + 2
    if all(text and not text.isspace() for text in body):
        rows = body
        line_numbers = np.arange(first_line, first_line + len(rows))
    else:  # blank lines inside the data are skipped
        kept = [(first_line + i, text) for i, text in enumerate(body) if text.strip()]
        rows = [text for _, text in kept]
        line_numbers = np.array([line for line, _ in kept], dtype=int)
    if any(" " in text or "\t" in text for text in rows):
        rows = [text.replace(" ", "").replace("\t", "") for text in rows]

    ncol = len(DIRECTIONS_HEADER)
    if not rows:
        return DirectionsCsv(str(path), [], np.zeros((0, ncol)), line_numbers.astype(int), 0)
    try:
        values = np.loadtxt(rows, delimiter=",", dtype=float, comments=None, ndmin=2)
    except ValueError as exc:
        _find_bad_row(path, rows, line_numbers, ncol)
        raise CsvError(path, f"cannot parse: {exc}") from None
    if values.shape[1] != ncol:
        _find_bad_row(path, rows, line_numbers, ncol)
        raise CsvError(path, f"expected {ncol} columns, got {values.shape[1]}")

    finite = np.isfinite(values).all(axis=1)
    if not finite.all():
        bad = int(np.argmin(finite))
        raise CsvError(path, f"direction is not finite: {rows[bad]}", int(line_numbers[bad]))
    norms = np.linalg.norm(values, axis=1)
    if np.any(norms == 0):
        bad = int(np.argmax(norms == 0))
        raise CsvError(path, f"zero direction vector: {rows[bad]}", int(line_numbers[bad]))
    off_unit = np.abs(norms - 1.0) > UNIT_TOLERANCE
    directions = values / norms[:, None]
    return DirectionsCsv(str(path), rows, directions, line_numbers, int(np.count_nonzero(off_unit)))


def write_sampled_csv(path: str | os.PathLike, fields: list[str], candela: np.ndarray) -> None:
    """Write ``dx,dy,dz,candela`` atomically: each row's direction text as given, then its
    intensity [cd] with 9 significant digits (``%.9g``), in the same order."""
    candela = np.asarray(candela, dtype=float)
    if len(fields) != candela.shape[0]:
        raise ValueError(f"{len(fields)} rows but {candela.shape[0]} intensities")
    header = ",".join(SAMPLED_HEADER)
    with atomic_write(path, "w") as out:
        out.write(header + "\n")
        block = 1 << 16
        for start in range(0, len(fields), block):
            rows = fields[start:start + block]
            values = candela[start:start + block].tolist()
            out.write("".join(f"{row},{value:.9g}\n" for row, value in zip(rows, values)))
