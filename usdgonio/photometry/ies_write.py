"""Writer of IES LM-63 files (1986, 1991, 1995, 2002, 2019), the inverse of :mod:`.ies`.

:func:`format_ies` lays out the label, the TILT block and the number records from plain values
(angles in degrees, stored values in file units: absolute candela = value x multiplier x ballast
factor, x record 2's ballast-lamp factor in 1986/1991 files); :func:`photometry_to_ies` turns
any :class:`~usdgonio.photometry.model.Photometry` (IES or EULUMDAT) into LM-63-2002 text whose
table reads back as the same intensity distribution. Numbers are written with 7 significant
digits (relative rounding <= 5e-7), ten to a line.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .model import Photometry, Tilt
from .symmetry import expand_planes

__all__ = ["VERSION_LINES", "format_ies", "format_tilt", "photometry_to_ies", "write_ies",
           "ies_planes"]

#: Version line per LM-63 edition (1986 files have none).
VERSION_LINES = {"LM-63-1986": None, "LM-63-1991": "IESNA91", "LM-63-1995": "IESNA:LM-63-1995",
                 "LM-63-2002": "IESNA:LM-63-2002", "LM-63-2019": "IES:LM-63-2019"}
_TYPE_CODES = {"C": 1, "B": 2, "A": 3}
_FEET_TO_M = 0.3048
_PER_LINE = 10
_MAX_VALUE_CHARS = 200  # LM-63 lines are at most 256 characters: longer values go on [MORE]
#: IES range of the stored Type C planes per symmetry (inclusive), from the full circle.
_IES_PLANE_RANGE = {"quadrant": (0.0, 90.0), "bilateral 0-180": (0.0, 180.0),
                    "bilateral 90-270": (90.0, 270.0), "none": (0.0, 360.0)}


def _num(x: float) -> str:
    text = f"{float(x):.7g}"
    return "0" if text == "-0" else text


def _rows(values: Iterable[float]) -> list[str]:
    items = [_num(v) for v in values]
    return [" ".join(items[i:i + _PER_LINE]) for i in range(0, len(items), _PER_LINE)] or [""]


def _keyword_lines(keywords: Sequence[tuple[str, str]]) -> list[str]:
    """``[KEY] value`` lines (``""`` keys: free text); long values continue on ``[MORE]``."""
    lines = []
    for key, value in keywords:
        value = " ".join(str(value).split())
        if not key:
            lines.append(value)
            continue
        chunks, current = [], ""
        for word in value.split(" "):
            if current and len(current) + 1 + len(word) > _MAX_VALUE_CHARS:
                chunks.append(current)
                current = word
            else:
                current = f"{current} {word}" if current else word
        chunks.append(current)
        lines.append(f"[{key}] {chunks[0]}".rstrip())
        lines += [f"[MORE] {chunk}" for chunk in chunks[1:]]
    return lines


def format_tilt(tilt: Tilt) -> str:
    """The four TILT records (geometry, n, angles [deg], factors), as in a tilt file."""
    return "\n".join([str(int(tilt.geometry)), str(len(tilt.angles_deg)),
                      *_rows(tilt.angles_deg), *_rows(tilt.factors)]) + "\n"


def format_ies(*, vertical_deg, horizontal_deg, values, photometric_type: str = "C",
               version: str = "LM-63-2002", keywords: Sequence[tuple[str, str]] = (),
               n_lamps: float = 1, lumens_per_lamp: float = -1.0, multiplier: float = 1.0,
               ballast_factor: float = 1.0, field2: float | None = None,
               input_watts: float = 0.0, opening_m=(0.0, 0.0, 0.0), units: str = "meters",
               tilt: Tilt | None = None, tilt_file: str | None = None) -> str:
    """LM-63 text of one luminaire.

    ``values`` is (n_horizontal, n_vertical) in file units; ``field2`` is record 2's second
    field (the ballast-lamp photometric factor in 1986/1991, 1 = "future use" in 1995/2002, the
    file generation type in 2019, default ``1.00001`` "undefined"). ``tilt`` with ``tilt_file``
    None is written ``TILT=INCLUDE``; with a file name, ``TILT=<name>`` (write the file with
    :func:`format_tilt`). ``opening_m`` is (width, length, height) in metres, written in
    ``units`` (``"feet"`` or ``"meters"``), signs kept.
    """
    if version not in VERSION_LINES:
        raise ValueError(f"unknown LM-63 version {version!r}")
    if photometric_type not in _TYPE_CODES:
        raise ValueError(f"photometric type must be A, B or C, not {photometric_type!r}")
    if units not in ("feet", "meters"):
        raise ValueError(f"units must be 'feet' or 'meters', not {units!r}")
    v = np.asarray(vertical_deg, dtype=float).ravel()
    h = np.asarray(horizontal_deg, dtype=float).ravel()
    table = np.asarray(values, dtype=float)
    if table.shape != (h.size, v.size):
        raise ValueError(f"values must be ({h.size}, {v.size}), got {table.shape}")
    if tilt_file is not None and tilt is None:
        raise ValueError("a TILT file name needs the tilt data")
    if field2 is None:
        field2 = 1.00001 if version == "LM-63-2019" else 1.0
    field2_text = f"{field2:.5f}" if version == "LM-63-2019" else _num(field2)

    lines = [VERSION_LINES[version]] if VERSION_LINES[version] else []
    lines += _keyword_lines(keywords)
    if tilt is None:
        lines.append("TILT=NONE")
    elif tilt_file is None:
        lines.append("TILT=INCLUDE")
        lines += format_tilt(tilt).splitlines()
    else:
        lines.append(f"TILT={tilt_file}")
    to_units = 1.0 / _FEET_TO_M if units == "feet" else 1.0
    lines.append(" ".join([_num(n_lamps), _num(lumens_per_lamp), _num(multiplier), str(v.size),
                           str(h.size), str(_TYPE_CODES[photometric_type]),
                           "1" if units == "feet" else "2",
                           *(_num(x * to_units) for x in opening_m)]))
    lines.append(" ".join([_num(ballast_factor), field2_text, _num(input_watts)]))
    lines += _rows(v) + _rows(h)
    for row in table:
        lines += _rows(row)
    return "\r\n".join(lines) + "\r\n"  # LM-63 asks for CR LF line ends


def ies_planes(p: Photometry) -> tuple[np.ndarray, np.ndarray]:
    """Type C planes [deg] and stored values of ``p`` laid out as LM-63 stores them for its
    symmetry (0..90, 0..180, 90..270, 0..360 or the single plane 0). EULUMDAT's C270..C90
    (Isym 3) becomes 90..270 through the mirror C' = 180 - C; values stay in ``p``'s units."""
    if p.symmetry == "rotational":
        return np.zeros(1), np.asarray(p.values, dtype=float)[:1]
    planes, values, _ = expand_planes(p.horizontal_deg, p.values, p.symmetry)
    lo, hi = _IES_PLANE_RANGE[p.symmetry]
    keep = (planes >= lo - 1e-9) & (planes <= hi + 1e-9)
    return planes[keep], values[keep]


def _eulumdat_keywords(p: Photometry) -> list[tuple[str, str]]:
    k = dict(p.keywords)
    lamp = p.lamp_sets[0] if p.lamp_sets else None
    out = [("TEST", k.get("report_number") or "unknown"),
           ("TESTLAB", k.get("company") or "unknown"),
           ("ISSUEDATE", k.get("date_user") or "unknown"),
           ("MANUFAC", k.get("company") or "unknown")]
    for key, name in (("LUMCAT", "luminaire_number"), ("LUMINAIRE", "luminaire_name")):
        if k.get(name):
            out.append((key, k[name]))
    if lamp is not None and lamp.lamp_type:
        out.append(("LAMP", lamp.lamp_type))
    out.append(("OTHER", f"translated from the EULUMDAT file {Path(p.path).name} by usdgonio; "
                         "intensities are its cd/klm values, the candela multiplier holds the "
                         "lamp flux / 1000 x the conversion factor"))
    return out


def photometry_to_ies(p: Photometry) -> str:
    """LM-63-2002 text of ``p`` whose table reads back as ``p.table`` (to 7 digits).

    IES photometry keeps its stored angles, values, factors, TILT (written ``INCLUDE``) and
    keywords; EULUMDAT photometry is Type C, TILT=NONE, values in cd/klm with the candela
    multiplier = lamp flux / 1000 x conversion factor, the lamp flux as rated lumens, and the
    luminous area as the opening (circular: negative width and length).
    """
    if p.format == "IES":
        # scale = multiplier x ballast factor (x the 1986/1991 ballast-lamp factor, which has
        # no slot in LM-63-2002): the multiplier takes everything but the ballast factor
        multiplier = p.scale / p.ballast_factor if p.ballast_factor else p.multiplier
        lumens = -1.0 if p.rated_lumens is None else p.rated_lumens
        return format_ies(vertical_deg=p.vertical_deg, horizontal_deg=p.horizontal_deg,
                          values=p.values, photometric_type=p.photometric_type,
                          keywords=[kv for kv in p.keywords if kv[0]] or
                          [("OTHER", f"rewritten from {Path(p.path).name} by usdgonio")],
                          n_lamps=1, lumens_per_lamp=lumens, multiplier=multiplier,
                          ballast_factor=p.ballast_factor, input_watts=p.input_watts or 0.0,
                          opening_m=p.opening_m, tilt=p.tilt)
    if p.photometric_type != "C":
        raise ValueError(f"{p.path}: cannot translate Type {p.photometric_type} photometry")
    planes, values = ies_planes(p)
    width, length, height = p.opening_m
    if width == 0 and length > 0:  # EULUMDAT width 0 = circular: LM-63 signs it negative
        width = length = -length
    lamp = p.lamp_sets[0] if p.lamp_sets else None
    n_lamps = lamp.n_lamps if lamp is not None and lamp.n_lamps >= 1 else 1
    flux = p.rated_lumens if p.rated_lumens else 1000.0
    return format_ies(vertical_deg=p.vertical_deg, horizontal_deg=planes, values=values,
                      photometric_type="C", keywords=_eulumdat_keywords(p), n_lamps=n_lamps,
                      lumens_per_lamp=flux / n_lamps, multiplier=p.scale,
                      input_watts=p.input_watts or 0.0, opening_m=(width, length, height))


def write_ies(path: str | os.PathLike, text: str) -> Path:
    """Write LM-63 ``text`` to ``path`` atomically (bytes as given, CR LF kept)."""
    from ..fileio import atomic_write

    with atomic_write(path, "w", encoding="utf-8", newline="") as out:
        out.write(text)
    return Path(path)
