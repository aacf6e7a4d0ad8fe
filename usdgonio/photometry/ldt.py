"""EULUMDAT (``.ldt``) reader.

EULUMDAT is strictly line based: one field per line, lines 1-26 a fixed header, then six lines
per lamp set, ten direct-ratio lines, the ``Mc`` C-plane angles, the ``Ng`` gamma angles and
the stored intensities in cd per 1000 lamp lumens (cd/klm), plane by plane (research/photometry.md
§4.3, §5).

============  ==================================================================================
line          field
============  ==================================================================================
1             company / manufacturer
2             Ityp: 0 no symmetry / absolute, 1 point source rotationally symmetric,
              2 linear luminaire, 3 point source with other symmetry
3             Isym: 0 none, 1 rotational, 2 about C0-C180, 3 about C90-C270, 4 both
4, 5          Mc (number of C planes over 360 deg), Dc (their step, 0 = non-equidistant) [deg]
6, 7          Ng (number of gamma angles), Dg (their step, 0 = non-equidistant) [deg]
8 - 12        measurement report number, luminaire name, luminaire number, file name, date/user
13 - 15       luminaire length/diameter, width (0 = circular), height [mm]
16 - 21       luminous area length/diameter, width, height at C0, C90, C180, C270 [mm]
22, 23        downward flux fraction DFF [%], light output ratio of the luminaire LORL [%]
24            conversion factor for the intensities
25            tilt of the luminaire during measurement [deg]
26            n, the number of lamp sets
26a - 26f     per lamp set: number of lamps (negative: absolute photometry, a software
              convention), lamp type, total lamp flux [lm], colour, colour rendering, watts [W]
then 10       direct ratios for room indices 0.6 ... 5
then Mc       C angles [deg], one per line
then Ng       gamma angles [deg], one per line
then          intensities [cd/klm] of the stored planes Mc1 .. Mc2 (below), Ng values each
============  ==================================================================================

Stored planes (1-based indices into the C list, modulo Mc):

====  =====================  ===============  =========================
Isym  symmetry               Mc1              Mc2
====  =====================  ===============  =========================
0     none                   1                Mc
1     rotational             1                1
2     bilateral 0-180        1                Mc/2 + 1
3     bilateral 90-270       3 Mc/4 + 1       Mc1 + Mc/2  (C270 ... C90)
4     quadrant               1                Mc/4 + 1
====  =====================  ===============  =========================

Absolute intensity [cd] = value [cd/klm] x flux of lamp set 1 [lm] / 1000 x conversion factor.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from ..errors import PhotometryError
from .grid import type_c_table
from .model import LampSet, Photometry

__all__ = ["read_ldt", "ISYM_SYMMETRY", "stored_plane_indices"]

HEADER_LINES = 26
LINES_PER_LAMP_SET = 6
DIRECT_RATIO_LINES = 10

#: EULUMDAT Isym -> symmetry name of :mod:`usdgonio.photometry.symmetry`.
ISYM_SYMMETRY: dict[int, str] = {
    0: "none",
    1: "rotational",
    2: "bilateral 0-180",
    3: "bilateral 90-270",
    4: "quadrant",
}

#: First and last stored plane angle [deg] each symmetry needs (mod 360).
_STORED_RANGE: dict[int, tuple[float, float]] = {2: (0.0, 180.0), 3: (270.0, 90.0), 4: (0.0, 90.0)}

_ITYP_MEANING = {0: "no symmetry", 1: "point source, rotationally symmetric",
                 2: "linear luminaire", 3: "point source, other symmetry"}

_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?\Z")
_NON_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)\Z", re.IGNORECASE)
_ANGLE_TOL_DEG = 1e-3


def stored_plane_indices(isym: int, mc: int) -> list[int]:
    """0-based indices into the C-angle list of the planes an Isym file stores (Mc1 .. Mc2)."""
    if isym == 0:
        return list(range(mc))
    if isym == 1:
        return [0]
    if isym == 2:
        return list(range(mc // 2 + 1))
    if isym == 3:
        first = 3 * mc // 4
        return [(first + i) % mc for i in range(mc // 2 + 1)]
    if isym == 4:
        return list(range(mc // 4 + 1))
    raise ValueError(f"Isym must be 0..4, got {isym}")


def _decode(data: bytes) -> str:
    """Text of the file: UTF-8 BOM stripped, UTF-8 else latin-1, line endings made ``\\n``."""
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    return text.replace("\r\n", "\n").replace("\r", "\n")


def _parse_number(token: str) -> float | None:
    """A finite float from one token (decimal comma accepted), ``None`` if it is not one."""
    if "," in token and "." not in token and token.count(",") == 1:
        token = token.replace(",", ".")
    if not _NUMBER.match(token):
        return None
    value = float(token)
    return value if math.isfinite(value) else None


class _Lines:
    """The file's lines (1-based access) and typed field readers raising PhotometryError."""

    def __init__(self, path: str, lines: list[str]):
        self.path = path
        self.lines = lines

    def __len__(self) -> int:
        return len(self.lines)

    def error(self, message: str, line: int | None) -> PhotometryError:
        return PhotometryError(self.path, message, line)

    def text(self, n: int, what: str) -> str:
        """Line ``n`` (1-based), stripped."""
        if n > len(self.lines):
            raise self.error(f"truncated file: it ends after line {len(self.lines)}, "
                             f"expected {what} here", n)
        return self.lines[n - 1].strip()

    def number(self, n: int, what: str, blank: float | None = None) -> float:
        """Line ``n`` as a finite number; a blank line gives ``blank`` if that is not None."""
        raw = self.text(n, what)
        if not raw and blank is not None:
            return blank
        return self.token_number(raw, n, what)

    def token_number(self, token: str, n: int, what: str) -> float:
        """One token of line ``n`` as a finite number."""
        value = _parse_number(token)
        if value is not None:
            return value
        if _NON_FINITE.match(token) or _NUMBER.match(token.replace(",", ".", 1)):
            raise self.error(f"{what}: {token!r} is not a finite number", n)
        shown = token if len(token) <= 40 else token[:37] + "..."
        raise self.error(f"{what}: expected a number, found {shown!r}", n)

    def count(self, n: int, what: str, minimum: int) -> int:
        """Line ``n`` as a non-negative integer count (``24`` or ``24.0``), at least ``minimum``."""
        value = self.number(n, what)
        if not float(value).is_integer():
            raise self.error(f"{what}: expected a whole number, found {self.text(n, what)!r}", n)
        if value > 1e12:
            raise self.error(f"{what} = {value:.6g}: absurdly large", n)
        count = int(value)
        if count < minimum:
            raise self.error(f"{what} = {count}: must be at least {minimum}", n)
        return count


def read_ldt(path: str | Path) -> Photometry:
    """Read a EULUMDAT file into a :class:`Photometry` in absolute candela.

    Raises :class:`PhotometryError` (``"<path>:<line>: <problem>"``) on anything that is not a
    readable EULUMDAT file; never another exception type.
    """
    path_str = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise PhotometryError(path_str, f"cannot read file: {exc.strerror or exc}") from None
    try:
        return _parse(path_str, data)
    except PhotometryError:
        raise
    except (ValueError, ArithmeticError, IndexError, MemoryError) as exc:
        # A safety net: every check above should have caught bad input with a line number.
        raise PhotometryError(path_str, f"not a readable EULUMDAT file ({exc})") from None


def _parse(path: str, data: bytes) -> Photometry:
    """The file's bytes -> Photometry; every problem raises PhotometryError with its line."""
    warnings: list[str] = []
    nul = data.find(b"\x00")
    if nul >= 0:
        line = _decode(data[:nul]).count("\n") + 1
        raise PhotometryError(path, "binary data (NUL byte): not a EULUMDAT text file", line)
    # A DOS end-of-file mark (Ctrl-Z) and trailing blank lines are not content.
    text = _decode(data).rstrip(" \t\n\x1a")
    raw_lines = text.split("\n") if text else []
    if not raw_lines:
        raise PhotometryError(path, "empty file", 1)
    f = _Lines(path, raw_lines)
    if len(f) < HEADER_LINES:
        raise f.error(f"truncated file: {len(f)} lines, the EULUMDAT header alone needs "
                      f"{HEADER_LINES}", len(f) + 1)

    # ---- header, lines 1-26
    company = f.text(1, "company")
    ityp = f.count(2, "Ityp (type indicator)", minimum=0)
    if ityp not in _ITYP_MEANING:
        raise f.error(f"Ityp (type indicator) = {ityp}: must be 0..3", 2)
    isym_value = f.number(3, "Isym (symmetry indicator)")
    if not isym_value.is_integer() or int(isym_value) not in ISYM_SYMMETRY:
        raise f.error(f"Isym (symmetry indicator) = {f.text(3, 'Isym')}: must be 0..4", 3)
    isym = int(isym_value)
    symmetry = ISYM_SYMMETRY[isym]
    mc = f.count(4, "Mc (number of C planes)", minimum=0)
    dc = f.number(5, "Dc (C-plane step)", blank=0.0)
    ng = f.count(6, "Ng (number of gamma angles)", minimum=2)
    dg = f.number(7, "Dg (gamma step)", blank=0.0)
    report_number = f.text(8, "measurement report number")
    luminaire_name = f.text(9, "luminaire name")
    luminaire_number = f.text(10, "luminaire number")
    file_name = f.text(11, "file name")
    date_user = f.text(12, "date/user")
    dims = [f.number(n, what, blank=0.0) for n, what in (
        (13, "luminaire length/diameter [mm]"), (14, "luminaire width [mm]"),
        (15, "luminaire height [mm]"), (16, "luminous area length/diameter [mm]"),
        (17, "luminous area width [mm]"), (18, "luminous area height C0 [mm]"),
        (19, "luminous area height C90 [mm]"), (20, "luminous area height C180 [mm]"),
        (21, "luminous area height C270 [mm]"))]
    dff = f.number(22, "downward flux fraction DFF [%]", blank=0.0)
    lorl = f.number(23, "light output ratio LORL [%]", blank=0.0)
    factor = f.number(24, "conversion factor for intensities")
    tilt_deg = f.number(25, "tilt during measurement [deg]", blank=0.0)
    n_sets = f.count(26, "number of lamp sets", minimum=1)

    if ityp == 1 and isym != 1:
        warnings.append(f"Ityp 1 (rotationally symmetric point source) with Isym {isym}")
    if isym == 1 and ityp not in (0, 1):
        warnings.append(f"Isym 1 (rotational) with Ityp {ityp} ({_ITYP_MEANING[ityp]})")
    if factor <= 0:
        raise f.error(f"conversion factor = {factor:g}: must be positive", 24)

    # ---- sizes: check the announced counts against the lines really present, before reading
    lamps_end = HEADER_LINES + LINES_PER_LAMP_SET * n_sets
    if lamps_end + DIRECT_RATIO_LINES > len(f):
        raise f.error(f"{n_sets} lamp sets need lines {HEADER_LINES + 1}..{lamps_end} and "
                      f"{DIRECT_RATIO_LINES} direct ratios, but the file has only {len(f)} lines",
                      26)
    c_first = lamps_end + DIRECT_RATIO_LINES + 1
    if mc == 0 and isym != 1:
        raise f.error("Mc (number of C planes) = 0: at least one plane is needed", 4)
    if c_first + mc - 1 > len(f):
        raise f.error(f"Mc = {mc} C angles need lines {c_first}..{c_first + mc - 1}, but the "
                      f"file has only {len(f)} lines", 4)
    g_first = c_first + mc
    if g_first + ng - 1 > len(f):
        raise f.error(f"Ng = {ng} gamma angles need lines {g_first}..{g_first + ng - 1}, but "
                      f"the file has only {len(f)} lines", 6)
    if isym in (3, 4) and mc % 4:
        raise f.error(f"Isym {isym} needs Mc divisible by 4, got Mc = {mc}", 4)
    if isym == 2 and mc % 2:
        raise f.error(f"Isym 2 needs an even Mc, got Mc = {mc}", 4)

    # ---- lamp sets, 6 lines each
    lamp_sets: list[LampSet] = []
    for k in range(n_sets):
        base = HEADER_LINES + LINES_PER_LAMP_SET * k
        label = f"lamp set {k + 1}"
        lamp_sets.append(LampSet(
            n_lamps=f.number(base + 1, f"{label}: number of lamps"),
            lamp_type=f.text(base + 2, f"{label}: lamp type"),
            flux_lm=f.number(base + 3, f"{label}: total luminous flux [lm]"),
            color=f.text(base + 4, f"{label}: colour appearance"),
            cri=f.text(base + 5, f"{label}: colour rendering"),
            watts=f.number(base + 6, f"{label}: wattage [W]", blank=0.0),
        ))
    flux1 = lamp_sets[0].flux_lm
    if flux1 <= 0:
        raise f.error(f"lamp set 1: total luminous flux = {flux1:g} lm, must be positive "
                      "(the intensities are per 1000 lm of lamp set 1)", HEADER_LINES + 3)
    for k, lamp in enumerate(lamp_sets):
        if lamp.n_lamps < 0:
            warnings.append(f"lamp set {k + 1}: negative number of lamps ({lamp.n_lamps:g}), "
                            "the absolute-photometry convention; intensities are still scaled "
                            "by the flux of lamp set 1")
    if n_sets > 1:
        warnings.append(f"{n_sets} lamp sets: the intensities refer to lamp set 1 "
                        f"({flux1:g} lm)")

    # ---- direct ratios (not used: a malformed one is only a warning)
    for n in range(lamps_end + 1, lamps_end + DIRECT_RATIO_LINES + 1):
        raw = f.text(n, "direct ratio")
        if raw and _parse_number(raw) is None:
            warnings.append(f"line {n}: direct ratio {raw[:40]!r} is not a number (ignored)")

    # ---- angles
    c_angles = np.array([f.number(c_first + i, f"C angle {i + 1} of {mc} [deg]")
                         for i in range(mc)], dtype=float)
    gammas = np.array([f.number(g_first + i, f"gamma angle {i + 1} of {ng} [deg]")
                       for i in range(ng)], dtype=float)
    _check_angles(f, c_angles, c_first, "C angles", 0.0, 360.0)
    _check_angles(f, gammas, g_first, "gamma angles", 0.0, 180.0)
    _check_steps(c_angles, dc, "C", warnings)
    _check_steps(gammas, dg, "gamma", warnings)
    if isym == 1 and mc == 0:
        warnings.append("Mc = 0: the single stored plane is taken as C = 0")

    plane_index = stored_plane_indices(isym, mc) if mc else [0]
    stored_c = np.array([c_angles[i] for i in plane_index]) if mc else np.zeros(1)
    if isym in _STORED_RANGE:
        want_first, want_last = _STORED_RANGE[isym]
        for angle, want, idx in ((stored_c[0], want_first, plane_index[0]),
                                 (stored_c[-1], want_last, plane_index[-1])):
            if abs((angle - want + 180.0) % 360.0 - 180.0) > _ANGLE_TOL_DEG:
                raise f.error(f"Isym {isym} stores planes C{want_first:g}..C{want_last:g}, but "
                              f"C angle {idx + 1} is {angle:g} instead of {want:g}",
                              c_first + idx)
    if isym == 0 and mc == 1:
        warnings.append("Isym 0 with a single C plane: treated as rotationally symmetric")

    # ---- intensities [cd/klm]
    n_planes = len(plane_index)
    values, next_line = _read_intensities(f, g_first + ng, n_planes, ng, warnings)
    leftover = [n for n in range(next_line, len(f) + 1) if f.lines[n - 1].strip(" \t\x1a")]
    if leftover:
        warnings.append(f"{len(leftover)} line(s) of leftover content after the intensity "
                        f"table, from line {leftover[0]} (ignored)")

    # ---- absolute table
    scale = flux1 / 1000.0 * factor
    try:
        table, notes = type_c_table(stored_c, gammas, values * scale, symmetry)
    except ValueError as exc:
        raise f.error(f"cannot build the intensity table: {exc}", None) from None
    warnings.extend(notes)

    lor_percent = table.flux() / (flux1 * factor) * 100.0
    if lorl > 0 and abs(lor_percent - lorl) > 1.0 and abs(lor_percent / lorl - 1.0) > 0.1:
        warnings.append(f"integrated light output ratio {lor_percent:.1f} % differs from the "
                        f"header LORL {lorl:g} % (line 23)")
    if lor_percent > 100.5:
        warnings.append(f"integrated light output ratio {lor_percent:.1f} % exceeds 100 %")

    # Luminous area -> opening (width, length, height) of the data model, in the order IES
    # converters use (ERCO's LDT/IES pair of the corpus: LDT length = IES width).
    opening_mm = (dims[3], dims[4], max(dims[5:9]))
    keywords = [
        ("company", company), ("Ityp", f"{ityp}"), ("Isym", f"{isym}"), ("Mc", f"{mc}"),
        ("Dc", f"{dc:g}"), ("Ng", f"{ng}"), ("Dg", f"{dg:g}"), ("report_number", report_number),
        ("luminaire_name", luminaire_name), ("luminaire_number", luminaire_number),
        ("file_name", file_name), ("date_user", date_user),
        ("luminaire_length_mm", f"{dims[0]:g}"), ("luminaire_width_mm", f"{dims[1]:g}"),
        ("luminaire_height_mm", f"{dims[2]:g}"),
        ("DFF_percent", f"{dff:g}"), ("LORL_percent", f"{lorl:g}"),
        ("tilt_deg", f"{tilt_deg:g}"),
    ]
    for lamp in lamp_sets:
        keywords += [("lamp_type", lamp.lamp_type), ("lamp_color", lamp.color),
                     ("lamp_cri", lamp.cri)]

    return Photometry(
        path=path,
        format="EULUMDAT",
        version="EULUMDAT",
        photometric_type="C",
        symmetry=symmetry,
        vertical_deg=gammas,
        horizontal_deg=stored_c,
        values=values,
        scale=scale,
        table=table,
        rated_lumens=flux1,
        multiplier=factor,
        ballast_factor=1.0,
        input_watts=lamp_sets[0].watts,
        opening_m=tuple(x / 1000.0 for x in opening_mm),
        keywords=keywords,
        tilt=None,
        lamp_sets=lamp_sets,
        warnings=warnings,
    )


def _check_angles(f: _Lines, angles: np.ndarray, first_line: int, what: str,
                  low: float, high: float) -> None:
    """Angles [deg] must lie in [low, high] and increase strictly."""
    for i, a in enumerate(angles):
        if a < low - _ANGLE_TOL_DEG or a > high + _ANGLE_TOL_DEG:
            raise f.error(f"{what}: {a:g} deg is outside [{low:g}, {high:g}]", first_line + i)
    steps = np.diff(angles)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise f.error(f"{what} not increasing: {angles[i]:g} deg follows {angles[i - 1]:g} deg",
                      first_line + i)


def _check_steps(angles: np.ndarray, step: float, what: str, warnings: list[str]) -> None:
    """Warn when a declared equidistant step (Dc, Dg > 0) disagrees with the listed angles."""
    if step > 0 and angles.size > 1:
        expected = angles[0] + step * np.arange(angles.size)
        if not np.allclose(angles, expected, atol=0.01):
            warnings.append(f"{what} angles are not spaced by the declared step {step:g} deg; "
                            "the listed angles are used")


def _read_intensities(f: _Lines, first_line: int, n_planes: int, ng: int,
                      warnings: list[str]) -> tuple[np.ndarray, int]:
    """(n_planes, ng) stored intensities [cd/klm] from ``first_line`` on.

    One value per line is the rule; several blank-separated values on a line are accepted.
    Returns the values and the first line after the table (a line partly used counts as used).
    """
    needed = n_planes * ng
    remaining = len(f) - first_line + 1
    # Cheap bound before allocating: each value needs at least one character and a separator.
    available_chars = sum(len(line) + 1 for line in f.lines[first_line - 1:])
    if needed > available_chars:
        raise f.error(f"truncated file: {n_planes} planes x {ng} gammas = {needed} intensities "
                      f"expected from line {first_line}, but only {max(remaining, 0)} lines "
                      "remain", first_line)
    values = np.empty(needed)
    k = 0
    n = first_line
    while k < needed:
        if n > len(f):
            raise f.error(f"truncated file: intensity table has {k} of {needed} values "
                          f"({n_planes} planes x {ng} gammas)", n)
        tokens = f.lines[n - 1].split()
        if not tokens:
            raise f.error(f"intensity {k + 1} of {needed}: blank line where a value is "
                          "expected", n)
        if k + len(tokens) > needed:
            extra = k + len(tokens) - needed
            warnings.append(f"line {n}: {extra} value(s) after the last intensity (ignored)")
        for token in tokens[:needed - k]:
            plane, gamma = divmod(k, ng)
            v = f.token_number(token, n, f"intensity (plane {plane + 1}, gamma {gamma + 1})")
            if v < 0:
                raise f.error(f"negative intensity {v:g} cd/klm (plane {plane + 1}, gamma "
                              f"{gamma + 1})", n)
            values[k] = v
            k += 1
        n += 1
    return values.reshape(n_planes, ng), n
