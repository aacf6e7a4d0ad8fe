"""The luminous opening of a measured luminaire as an emitting surface (issue 12).

IES LM-63 encodes the opening's shape in the signs of its width, length and height (metres in
:attr:`~usdgonio.photometry.Photometry.opening_m`, ``(width, length, height)``); the encoding
changed between the 1986/1991, 1995 and 2002/2019 editions (as tabulated in Radiance's
``ies2rad``). In the light frame the length runs along local X (C0-C180), the width along
local Y (C90-C270) and the height along Z (BRIEF §1):

=====================  ==============================  ==============================
signs (l, w, h)         1986/1991 and 1995              2002 and 2019
=====================  ==============================  ==============================
0 0 0                   point                           point
+ + 0                   rectangle                       rectangle
+ + +, 0 + +, + 0 +     box (luminous sides)            box
0 - 0                   disk, diameter -w               -
- - 0                   -                               disk (l = w), ellipse
0 - +                   vertical cylinder               -
- - +                   -                               vertical cylinder (l = w)
0 - - (1995)            sphere, diameter -w             -
- - -                   ellipsoid (1995)                sphere (l = w = h), ellipsoid
+ - - (2002)            -                               horizontal cylinder along X
- + - (2002)            -                               horizontal cylinder along Y
- 0 - (2002)            -                               vertical disk facing C0
=====================  ==============================  ==============================

Ellipses and ellipsoids become the circle, cylinder or sphere of their mean size when nearly
round (within a factor 1.5 of the mean, as ``ies2rad`` does) and boxes otherwise, with a
warning. EULUMDAT gives the luminous area's length or diameter, its width (0 = round) and the
heights of its luminous sides: a round area is a disk (a vertical cylinder with sides), else a
rectangle (a box). As in ``ies2rad``, luminous sides are only used when the distribution emits
into both hemispheres; a downlight whose opening has a height emits from its lower face,
``height/2`` below the centre.
"""

from __future__ import annotations

import math

import numpy as np

from radiosity.area import (EmitterShape, Face, box_shape, cylinder_shape, disk_shape,
                            rect_shape, sphere_shape)

__all__ = ["opening_shape"]


def _sign(x: float) -> str:
    return "-" if x < 0 else ("0" if x == 0 else "+")


def _edition(version: str) -> int:
    text = str(version)
    for year, ed in (("2019", 2002), ("2002", 2002), ("1995", 1995), ("1991", 1986),
                     ("1986", 1986)):
        if year in text:
            return ed
    return 1986


def _round(a: float, b: float) -> bool:
    mean = 0.5 * (a + b)
    return mean > 0 and 0.5 * mean < a < 1.5 * mean and 0.5 * mean < b < 1.5 * mean


def _hemispheres(table) -> tuple[bool, bool]:
    """(emits downward, emits upward) of a table (polar angles from the nadir)."""
    if table is None:
        return True, True
    polar = np.asarray(table.polar_deg, float)
    cd = np.asarray(table.candela, float)
    down = bool(np.any(cd[:, polar < 90.0 - 1e-6] > 0))
    up = bool(np.any(cd[:, polar > 90.0 + 1e-6] > 0))
    return down, up


def _vertical_disk(diameter: float) -> EmitterShape:
    """A flat disk in the local YZ plane (facing C0, +X)."""
    return EmitterShape("vertical disk", (Face("disk", (0.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                                               (0.0, 0.0, 1.0), 0.5 * diameter),), True)


def _with_sides(kind: str, length: float, width: float, height: float, table,
                warnings: list[str]) -> EmitterShape:
    """A box or vertical cylinder, or only its face toward the hemisphere the table fills."""
    down, up = _hemispheres(table)
    if down and up:
        if kind == "box":
            return box_shape(length, width, height)
        return cylinder_shape(0.5 * width, height, axis="z", caps=True)
    z = -0.5 * height if down else 0.5 * height
    if kind == "box":
        return rect_shape(length, width, z=z)
    return disk_shape(0.5 * width, z=z)


def _describe(length: float, width: float, height: float, edition: str) -> str:
    """The opening as a user reads it in the file: signed sizes in metres and the edition."""
    return (f"luminous opening length {length:.4g} m, width {width:.4g} m, height {height:.4g} m"
            f" ({edition})")


def opening_shape(opening_m, version: str = "", fmt: str = "IES", table=None
                  ) -> tuple[EmitterShape | None, list[str]]:
    """The emitting surface of a luminous opening ``(width, length, height)`` [m] (module doc),
    ``(None, [])`` for a point source; ``warnings`` name approximations."""
    width, length, height = (float(x) for x in opening_m)
    warnings: list[str] = []
    if max(abs(width), abs(length), abs(height)) == 0:
        return None, warnings
    if str(fmt).upper().startswith("EULUMDAT") or str(fmt).lower() == "eulumdat":
        diameter_or_width, other = abs(width), abs(length)
        if other == 0:  # round luminous area
            if diameter_or_width == 0:
                return None, warnings
            if height > 0:
                return _with_sides("cylinder", 0.0, diameter_or_width, height, table,
                                   warnings), warnings
            return disk_shape(0.5 * diameter_or_width), warnings
        if height > 0:
            return _with_sides("box", other, diameter_or_width, height, table, warnings), warnings
        return rect_shape(other, diameter_or_width), warnings
    ed = _edition(version)
    l, w, h = abs(length), abs(width), abs(height)
    key = _sign(length) + _sign(width) + _sign(height)
    if key == "++0":
        return rect_shape(l, w), warnings
    if key in ("+++", "0++", "+0+"):
        return _with_sides("box", max(l, 1e-3), max(w, 1e-3), h, table, warnings), warnings
    if ed < 2002 and key == "0-0":
        return disk_shape(0.5 * w), warnings
    if ed < 2002 and key == "0-+":
        return _with_sides("cylinder", 0.0, w, h, table, warnings), warnings
    if ed == 1995 and key == "0--":
        if math.isclose(w, h, rel_tol=1e-3) or h == 0:
            return sphere_shape(0.5 * w), warnings
    if ed >= 2002 and key == "--0":
        if math.isclose(l, w, rel_tol=1e-3):
            return disk_shape(0.5 * w), warnings
    if ed >= 2002 and key == "--+":
        if math.isclose(l, w, rel_tol=1e-3):
            return _with_sides("cylinder", 0.0, w, h, table, warnings), warnings
    if ed >= 2002 and key == "---":
        if math.isclose(l, w, rel_tol=1e-3) and math.isclose(l, h, rel_tol=1e-3):
            return sphere_shape(0.5 * w), warnings
    if ed >= 2002 and key == "+--":
        return cylinder_shape(0.5 * w, l, axis="x", caps=True), warnings
    if ed >= 2002 and key == "-+-":
        return cylinder_shape(0.5 * l, w, axis="y", caps=True), warnings
    if ed >= 2002 and key == "-0-":
        return _vertical_disk(l), warnings
    # ellipses, ellipsoids and the encodings of other editions: approximate like ies2rad
    if h == 0 and _round(l or w, w or l):
        warnings.append(f"{_describe(length, width, height, version or fmt)} is an ellipse: "
                        f"modelled as a disk of their mean diameter, as ies2rad does")
        return disk_shape(0.25 * ((l or w) + (w or l))), warnings
    if l and w and h and _round(l, w) and 0.5 * (l + w + h) / 3 < h < 1.5 * (l + w + h) / 3:
        warnings.append(f"{_describe(length, width, height, version or fmt)} is an ellipsoid: "
                        f"modelled as a sphere of their mean diameter, as ies2rad does")
        return sphere_shape((l + w + h) / 6.0), warnings
    warnings.append(f"{_describe(length, width, height, version or fmt)} is not a shape this "
                    f"solver models exactly: modelled as a box")
    if h == 0:
        return rect_shape(max(l, 1e-3), max(w, 1e-3)), warnings
    return _with_sides("box", max(l, 1e-3), max(w, 1e-3), h, table, warnings), warnings
