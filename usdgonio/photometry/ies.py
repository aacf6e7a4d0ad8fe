"""Reader for IES LM-63 photometric files: LM-63-1986, -1991, -1995, -2002 and -2019.

A file has two parts (research/photometry.md §2):

* the **label**, every line before the first line that starts with ``TILT=``: an optional
  version line (``IESNA91``, ``IESNA:LM-63-1995``, ``IESNA95``, ``IESNA: LM-63-2002``,
  ``IES:LM-63-2019``; none in LM-63-1986), then ``[KEYWORD] value`` lines (``[MORE]`` continues
  the previous keyword) or free text;
* the **numbers** after ``TILT=``: one stream of tokens separated by blanks, tabs, commas and any
  line breaks, read by count: the TILT block (``TILT=INCLUDE``, or the same records from the
  file named by ``TILT=<file>``), record 1 (10 numbers), record 2 (3 numbers), the vertical
  angles, the horizontal angles, and the candela values (for each horizontal angle, all
  vertical angles).

Units and conventions:

* angles in degrees; Type C: V = gamma from nadir, H = C plane angle; Types A and B: the angles
  of their own polar axes, mapped into the light frame of BRIEF §1 by
  :data:`~usdgonio.photometry.model.TYPE_ROTATIONS` (Type B: d = (cos H sin V, sin H,
  -cos H cos V); Type A: d = (sin V, cos V sin H, -cos V cos H));
* absolute candela = value x candela multiplier x ballast factor, x the ballast-lamp
  photometric factor for LM-63-1986/1991 files only (the same slot is "future use" in 1995/2002
  and the *file generation type* in 2019, never a factor);
* luminous opening converted to metres (units 1 = feet, 2 = metres), signs kept (they encode the
  shape).

Every problem with the input raises :class:`~usdgonio.errors.PhotometryError` naming the file
and, where it applies, the line; oddities that do not prevent reading are collected in
``Photometry.warnings``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import PhotometryError
from .grid import type_ab_table, type_c_symmetry, type_c_table
from .model import Photometry, Tilt

__all__ = ["read_ies", "read_tilt", "FILE_GENERATION_TYPES"]

#: LM-63-2019 file generation type codes (record 2, field 2): informative, never a factor.
FILE_GENERATION_TYPES: dict[str, str] = {
    "1.00001": "undefined",
    "1.00010": "computer simulation",
    "1.00000": "test at an unaccredited laboratory",
    "1.00100": "test at an unaccredited laboratory, lumen-scaled",
    "1.01000": "test at an unaccredited laboratory, interpolated",
    "1.01100": "test at an unaccredited laboratory, interpolated and lumen-scaled",
    "1.10000": "test at an accredited laboratory",
    "1.10100": "test at an accredited laboratory, lumen-scaled",
    "1.11000": "test at an accredited laboratory, interpolated",
    "1.11100": "test at an accredited laboratory, interpolated and lumen-scaled",
}

_KNOWN_YEARS = (1986, 1991, 1995, 2002, 2019)
_FEET_TO_M = 0.3048
#: Upper bound on any announced count (angles, tilt pairs): far above real files (<= 1000).
_MAX_COUNT = 1_000_000
_ANGLE_TOL = 1e-6

_TILT_LINE = re.compile(r"\s*TILT\s*=(.*)", re.IGNORECASE)
_KEYWORD_LINE = re.compile(r"\s*\[([^\]]*)\]\s*(.*?)\s*$")
_VERSION_LM63 = re.compile(r"\s*IES(?:NA)?\s*:?\s*LM\s*-?\s*63\s*-?\s*(\d{2}|\d{4})\b",
                           re.IGNORECASE)
_VERSION_SHORT = re.compile(r"\s*IESNA\s*:?\s*(\d{2})\s*$", re.IGNORECASE)
_VERSION_LIKE = re.compile(r"\s*(IES(NA)?\s*[:\d]|.*LM\s*-?\s*63)", re.IGNORECASE)
#: Separators of the number stream: white space (any Unicode blank), commas, DOS Ctrl-Z.
_SEPARATORS = re.compile(r"[\s,\x1a]+")
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_NON_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)


# --------------------------------------------------------------------------------- text level

def _decode(path: str, raw: bytes) -> str:
    """Bytes to text with LF line ends: UTF-8 (BOM stripped), else latin-1; Ctrl-Z kept."""
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    # NUL padding at the end of a file is harmless; NUL inside it means binary data.
    text = text.rstrip("\x00\x1a \t\n")
    if not text.strip(" \t\n\x1a\x00"):
        raise PhotometryError(path, "empty file")
    nul = text.find("\x00")
    if nul >= 0:
        raise PhotometryError(path, "NUL bytes in the file: binary data, not an IES LM-63 "
                              "text file", text.count("\n", 0, nul) + 1)
    return text


def _read_bytes(path: Path, what: str = "file") -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise PhotometryError(str(path), f"cannot read {what}: {exc.strerror or exc}") from None


class _Tokens:
    """The number stream after ``TILT=``: tokens with their 1-based line numbers."""

    def __init__(self, path: str, lines: list[str], first_line: int):
        self.path = path
        self.items: list[tuple[str, int]] = []
        for offset, line in enumerate(lines):
            number = first_line + offset
            self.items.extend((tok, number) for tok in _SEPARATORS.split(line) if tok)
        self.pos = 0
        self.last_line = first_line + max(len(lines) - 1, 0)

    @property
    def remaining(self) -> int:
        return len(self.items) - self.pos

    def line_at(self, index: int) -> int:
        return self.items[index][1]

    def error(self, message: str, index: int | None = None) -> PhotometryError:
        line = self.items[index][1] if index is not None and index < len(self.items) \
            else self.last_line
        return PhotometryError(self.path, message, line)

    def require(self, n: int, what: str) -> None:
        """Fail unless ``n`` more tokens exist (checked before anything is allocated)."""
        if self.remaining < n:
            raise PhotometryError(
                self.path, f"file ends early: {what} need {n} more numbers, only "
                f"{self.remaining} left (truncated file or wrong counts)", self.last_line)

    def _parse(self, index: int, what: str) -> float:
        token = self.items[index][0]
        if _NUMBER.fullmatch(token):
            value = float(token)
            if np.isfinite(value):
                return value
        elif not _NON_FINITE.fullmatch(token):
            raise self.error(f"{what}: {token[:40]!r} is not a number", index)
        raise self.error(f"{what}: {token[:40]!r} is not a finite number", index)

    def number(self, what: str) -> float:
        if self.remaining < 1:
            raise PhotometryError(self.path, f"file ends before the {what}", self.last_line)
        value = self._parse(self.pos, what)
        self.pos += 1
        return value

    def integer(self, what: str) -> int:
        index = self.pos
        value = self.number(what)
        if not value.is_integer():
            raise self.error(f"{what} must be an integer, got {self.items[index][0]!r}", index)
        return int(value)

    def count(self, what: str) -> int:
        """A positive integer count, bounded by :data:`_MAX_COUNT`."""
        index = self.pos
        value = self.integer(what)
        if value < 1:
            raise self.error(f"{what} must be a positive integer, got {value}", index)
        if value > _MAX_COUNT:
            raise self.error(f"{what} {value} is absurd (more than {_MAX_COUNT})", index)
        return value

    def numbers(self, n: int, what: str) -> tuple[np.ndarray, int]:
        """The next ``n`` numbers and the index of the first one."""
        self.require(n, what)
        start = self.pos
        out = np.empty(n)
        for k in range(n):
            out[k] = self._parse(start + k, what)
        self.pos += n
        return out, start


# ------------------------------------------------------------------------------------- label

def _parse_version(first_line: str, warnings: list[str]) -> tuple[str, bool]:
    """LM-63 version from the first line; returns (version, first line is a version line)."""
    match = _VERSION_LM63.match(first_line) or _VERSION_SHORT.match(first_line)
    if match:
        digits = match.group(1)
        year = int(digits) if len(digits) == 4 else \
            (1900 + int(digits) if int(digits) >= 50 else 2000 + int(digits))
        if year not in _KNOWN_YEARS:
            warnings.append(f"unknown LM-63 version year in {first_line.strip()!r}: read as "
                            f"LM-63-{year} (fields of LM-63-2002 and later)")
        return f"LM-63-{year}", True
    if _VERSION_LIKE.match(first_line):
        warnings.append(f"unrecognised version line {first_line.strip()[:60]!r}: read as "
                        "LM-63-2002")
        return "LM-63-2002", True
    return "LM-63-1986", False


def _parse_keywords(lines: list[str]) -> list[tuple[str, str]]:
    """``[KEY] value`` pairs in file order; ``[MORE]`` joins the previous value; free text
    lines are kept under the empty keyword ``""``."""
    keywords: list[tuple[str, str]] = []
    for line in lines:
        match = _KEYWORD_LINE.match(line)
        if match:
            key, value = match.group(1).strip(), match.group(2)
            if key.upper() == "MORE" and keywords:
                prev_key, prev_value = keywords[-1]
                keywords[-1] = (prev_key, f"{prev_value} {value}" if prev_value else value)
            else:
                keywords.append((key, value))
        elif line.strip():
            keywords.append(("", line.strip()))
    return keywords


def _year(version: str) -> int:
    return int(version.rsplit("-", 1)[1])


# -------------------------------------------------------------------------------------- TILT

def _read_tilt_records(tokens: _Tokens, source: str) -> Tilt:
    """Lamp-to-luminaire geometry, n, n tilt angles [deg], n multiplying factors."""
    index = tokens.pos
    geometry = tokens.integer("TILT lamp-to-luminaire geometry")
    if geometry not in (1, 2, 3):
        raise tokens.error(f"TILT lamp-to-luminaire geometry must be 1, 2 or 3, got {geometry}",
                           index)
    n = tokens.count("number of TILT angles")
    tokens.require(2 * n, f"{n} TILT angles and factors")
    angles, start = tokens.numbers(n, "TILT angle")
    bad = np.flatnonzero(np.diff(angles) <= 0)
    if bad.size:
        raise tokens.error("TILT angles must be strictly increasing "
                           f"({angles[bad[0]]:g} then {angles[bad[0] + 1]:g})",
                           start + int(bad[0]) + 1)
    factors, start = tokens.numbers(n, "TILT multiplying factor")
    bad = np.flatnonzero(factors < 0)
    if bad.size:
        raise tokens.error(f"negative TILT multiplying factor {factors[bad[0]]:g}",
                           start + int(bad[0]))
    return Tilt(geometry, angles, factors, source)


def read_tilt(path: str | Path, warnings: list[str] | None = None) -> Tilt:
    """Read a separate LM-63 tilt file (the target of ``TILT=<filename>``).

    It holds the four TILT records: lamp-to-luminaire geometry (1, 2, 3), the number n of
    pairs, n tilt angles [deg] and n multiplying factors, separated like the IES number stream.
    Extra tokens after the records are reported in ``warnings`` (if given).
    """
    path = Path(path)
    text = _decode(str(path), _read_bytes(path, "TILT file"))
    tokens = _Tokens(str(path), text.split("\n"), 1)
    tilt = _read_tilt_records(tokens, str(path))
    if tokens.remaining and warnings is not None:
        warnings.append(f"{tokens.remaining} extra token(s) after the TILT data in {path.name} "
                        "ignored")
    return tilt


def _resolve_tilt_file(ies_path: Path, name: str) -> Path | None:
    """The tilt file named in ``TILT=<name>``, relative to the IES file's folder."""
    candidates = [name]
    if "\\" in name:
        candidates.append(name.replace("\\", "/"))
    for candidate in candidates:
        p = Path(candidate)
        if not p.is_absolute():
            p = ies_path.parent / p
        if p.is_file():
            return p
    # Last resort: the bare file name next to the IES file (paths from another machine).
    p = ies_path.parent / Path(candidates[-1]).name
    return p if p.is_file() else None


# ------------------------------------------------------------------------------------- reader

def read_ies(path: str | Path) -> Photometry:
    """Read an IES LM-63 file into a :class:`Photometry` (absolute candela, light frame).

    Raises :class:`PhotometryError` ``"<file>:<line>: <problem>"`` on anything that is not a
    readable LM-63 file; never another exception.
    """
    path = Path(path)
    name = str(path)
    text = _decode(name, _read_bytes(path))
    lines = text.split("\n")
    warnings: list[str] = []

    tilt_row = next((i for i, line in enumerate(lines) if _TILT_LINE.match(line)), None)
    if tilt_row is None:
        raise PhotometryError(name, "no 'TILT=' line: not an IES LM-63 file")
    version, has_version_line = _parse_version(lines[0], warnings) if tilt_row > 0 \
        else ("LM-63-1986", False)
    label = lines[1 if has_version_line else 0:tilt_row]
    keywords = _parse_keywords(label)
    tilt_value = _TILT_LINE.match(lines[tilt_row]).group(1).strip()
    tilt_line_no = tilt_row + 1

    tokens = _Tokens(name, lines[tilt_row + 1:], tilt_line_no + 1)
    tilt = _read_tilt(path, tilt_value, tilt_line_no, version, tokens, warnings)

    # Record 1.
    n_lamps = tokens.number("number of lamps (record 1)")
    lumens = tokens.number("lumens per lamp (record 1)")
    index = tokens.pos
    multiplier = tokens.number("candela multiplier (record 1)")
    if multiplier < 0:
        raise tokens.error(f"candela multiplier {multiplier:g} is negative", index)
    n_vert = tokens.count("number of vertical angles")
    n_horiz = tokens.count("number of horizontal angles")
    # Fail fast on announced sizes the file cannot hold, before anything is allocated.
    needed = 5 + 3 + n_vert + n_horiz + n_vert * n_horiz
    tokens.require(needed, f"a {n_vert} x {n_horiz} table with its headers")
    index = tokens.pos
    type_code = tokens.integer("photometric type")
    if type_code not in (1, 2, 3):
        raise tokens.error(f"photometric type must be 1 (C), 2 (B) or 3 (A), got {type_code}",
                           index)
    photometric_type = {1: "C", 2: "B", 3: "A"}[type_code]
    index = tokens.pos
    units = tokens.integer("units type")
    if units not in (1, 2):
        raise tokens.error(f"units type must be 1 (feet) or 2 (metres), got {units}", index)
    to_m = _FEET_TO_M if units == 1 else 1.0
    opening_m = tuple(tokens.number(f"luminous {dim}") * to_m
                      for dim in ("width", "length", "height"))

    # Record 2.
    index = tokens.pos
    ballast_factor = tokens.number("ballast factor (record 2)")
    if ballast_factor < 0:
        raise tokens.error(f"ballast factor {ballast_factor:g} is negative", index)
    index = tokens.pos
    field2 = tokens.number("record 2, field 2")
    field2_text = tokens.items[index][0]
    input_watts = tokens.number("input watts (record 2)")
    scale = multiplier * ballast_factor * _field2_factor(version, field2, field2_text, tokens,
                                                         index, warnings)
    if scale == 0:
        warnings.append("candela multiplier x ballast factor is 0: the table is dark")

    # Angles and candela.
    vertical, v_start = tokens.numbers(n_vert, "vertical angle")
    horizontal, h_start = tokens.numbers(n_horiz, "horizontal angle")
    _check_increasing(tokens, vertical, v_start, "vertical")
    _check_increasing(tokens, horizontal, h_start, "horizontal")
    _check_ranges(tokens, photometric_type, vertical, v_start, horizontal, h_start, warnings)
    values, c_start = tokens.numbers(n_vert * n_horiz, "candela value")
    negative = np.flatnonzero(values < 0)
    if negative.size:
        k = int(negative[0])
        raise tokens.error(f"negative candela value {values[k]:g}", c_start + k)
    values = values.reshape(n_horiz, n_vert)
    if tokens.remaining:
        first, line = tokens.items[tokens.pos]
        warnings.append(f"{tokens.remaining} token(s) after the candela table ignored "
                        f"(from {first[:20]!r} at line {line})")

    with np.errstate(over="ignore", invalid="ignore"):
        candela = values * scale
    if not np.all(np.isfinite(candela)):
        raise PhotometryError(name, "candela values x multiplier overflow")
    table, symmetry, notes = _build_table(name, photometric_type, horizontal, vertical, candela)
    warnings.extend(notes)

    rated_lumens = _rated_lumens(n_lamps, lumens, warnings)
    if rated_lumens and ballast_factor > 0:
        lor = table.flux() / ballast_factor / rated_lumens
        if lor > 1.0:
            warnings.append(f"light output ratio {lor:.3f} > 1: the table holds more flux "
                            f"({table.flux() / ballast_factor:.1f} lm) than the rated lamps "
                            f"({rated_lumens:g} lm)")

    return Photometry(
        path=name, format="IES", version=version, photometric_type=photometric_type,
        symmetry=symmetry, vertical_deg=vertical, horizontal_deg=horizontal, values=values,
        scale=float(scale), table=table, rated_lumens=rated_lumens, multiplier=multiplier,
        ballast_factor=ballast_factor, input_watts=input_watts, opening_m=opening_m,
        keywords=keywords, tilt=tilt, warnings=warnings)


def _read_tilt(path: Path, value: str, line_no: int, version: str, tokens: _Tokens,
               warnings: list[str]) -> Tilt | None:
    """The TILT data announced by ``TILT=<value>`` (None for ``NONE``)."""
    upper = value.upper()
    if upper == "NONE":
        return None
    if upper == "INCLUDE":
        return _read_tilt_records(tokens, "INCLUDE")
    if not value:
        raise PhotometryError(str(path), "'TILT=' names neither NONE, INCLUDE nor a file",
                              line_no)
    if version == "LM-63-2019":
        warnings.append("TILT=<file> is not allowed in LM-63-2019; read anyway")
    target = _resolve_tilt_file(path, value)
    if target is None:
        raise PhotometryError(str(path), f"TILT file {value!r} not found (looked in "
                              f"{path.parent})", line_no)
    return read_tilt(target, warnings)


def _field2_factor(version: str, value: float, text: str, tokens: _Tokens, index: int,
                   warnings: list[str]) -> float:
    """Multiplier from record 2, field 2: the ballast-lamp photometric factor (1986/1991),
    else 1 ("future use" in 1995/2002, file generation type in 2019)."""
    year = _year(version)
    if year <= 1991:
        if value <= 0:
            raise tokens.error(f"ballast-lamp photometric factor {value:g} must be positive",
                               index)
        return value
    if year >= 2019:
        code = f"{value:.5f}"
        if code not in FILE_GENERATION_TYPES or abs(value - float(code)) > 5e-7:
            warnings.append(f"unknown LM-63-2019 file generation type {text!r} (not a factor)")
    elif value != 1.0:
        warnings.append(f"record 2 'future use' field is {text!r}, not 1: ignored "
                        f"({version} defines no factor there)")
    return 1.0


def _check_increasing(tokens: _Tokens, angles: np.ndarray, start: int, which: str) -> None:
    bad = np.flatnonzero(np.diff(angles) <= 0)
    if bad.size:
        k = int(bad[0])
        raise tokens.error(f"{which} angles must be strictly increasing "
                           f"({angles[k]:g} then {angles[k + 1]:g})", start + k + 1)


def _check_ranges(tokens: _Tokens, photometric_type: str, vertical: np.ndarray, v_start: int,
                  horizontal: np.ndarray, h_start: int, warnings: list[str]) -> None:
    """Angle ranges per photometric type (both lists already strictly increasing)."""
    if photometric_type == "C":
        v_lo, v_hi, h_lo, h_hi = 0.0, 180.0, 0.0, 360.0
    elif photometric_type == "B":
        v_lo, v_hi, h_lo, h_hi = -90.0, 90.0, -90.0, 90.0
    else:
        v_lo, v_hi, h_lo, h_hi = -90.0, 90.0, -180.0, 180.0
    for which, angles, start, lo, hi in (("vertical", vertical, v_start, v_lo, v_hi),
                                         ("horizontal", horizontal, h_start, h_lo, h_hi)):
        out = np.flatnonzero((angles < lo - _ANGLE_TOL) | (angles > hi + _ANGLE_TOL))
        if out.size:
            k = int(out[0])
            raise tokens.error(f"{which} angle {angles[k]:g} outside [{lo:g}, {hi:g}] for "
                               f"photometric type {photometric_type}", start + k)
    if vertical.size < 2:
        raise tokens.error("a table needs at least 2 vertical angles", v_start)
    if photometric_type != "C" and horizontal.size < 2:
        raise tokens.error(f"a Type {photometric_type} table needs at least 2 horizontal "
                           "angles", h_start)
    if photometric_type == "C":
        first, last = vertical[0], vertical[-1]
        if not (np.isclose(first, 0) or np.isclose(first, 90)) or \
                not (np.isclose(last, 90) or np.isclose(last, 180)):
            warnings.append(f"vertical angles {first:g}..{last:g} are not a standard LM-63 "
                            "range: intensity outside them is taken as zero")


def _build_table(name: str, photometric_type: str, horizontal: np.ndarray,
                 vertical: np.ndarray, candela: np.ndarray):
    """Full-sphere table, symmetry label and notes from stored angles and absolute candela."""
    notes: list[str] = []
    try:
        if photometric_type == "C":
            symmetry = type_c_symmetry(horizontal)
            if symmetry == "none" and horizontal.size > 1:
                span = horizontal[-1] - horizontal[0]
                gap = 360.0 - span
                if gap > np.max(np.diff(horizontal)) * 1.01 + _ANGLE_TOL:
                    notes.append(f"horizontal angles {horizontal[0]:g}..{horizontal[-1]:g} are "
                                 "not a standard LM-63 range: read without symmetry, the "
                                 f"{gap:g} deg gap is interpolated across")
            table, more = type_c_table(horizontal, vertical, candela, symmetry)
        else:
            lateral = horizontal[0] >= 0 and horizontal.size > 1 and np.isclose(horizontal[-1], 90)
            symmetry = "lateral" if lateral else "none"
            table, more = type_ab_table(photometric_type, horizontal, vertical, candela)
    except ValueError as exc:
        raise PhotometryError(name, f"cannot build the intensity table: {exc}") from None
    return table, symmetry, notes + list(more)


def _rated_lumens(n_lamps: float, lumens: float, warnings: list[str]) -> float | None:
    """Total rated lamp flux [lm]; None for absolute photometry (lumens = -1)."""
    if lumens == -1:
        return None
    if lumens <= 0:
        warnings.append(f"lumens per lamp {lumens:g} (neither -1 nor positive): read as "
                        "absolute photometry")
        return None
    if n_lamps <= 0:
        warnings.append(f"number of lamps {n_lamps:g} is not positive: rated flux taken as "
                        "one lamp")
        return lumens
    return n_lamps * lumens
