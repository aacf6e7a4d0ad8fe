"""Closed-form illuminance of uniform Lambertian emitters: the references area sources are
tested against (and the calibration of :data:`radiosity.area.ORDER_CONSTANT`).

* :func:`polygon_illuminance`: a planar polygon of luminance ``L`` [cd/m^2] seen from a receiver
  point with unit normal ``n`` (Lambert's contour formula, after clipping the polygon to the
  receiver's front half-space): ``E = L/2 sum_i angle_i (n . g_i)``, ``g_i`` the unit normal of
  the plane through the receiver and edge ``i``.
* :func:`disk_illuminance_parallel`: a disk of radius ``R`` and luminance ``L`` on a receiver
  whose plane is parallel to it, at height ``h`` and lateral offset ``s``:
  ``E = pi L / 2 (1 - (h^2 + s^2 - R^2) / sqrt((h^2 + s^2 + R^2)^2 - 4 R^2 s^2))``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["polygon_illuminance", "disk_illuminance_parallel", "clip_polygon"]


def clip_polygon(verts: np.ndarray, x: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The part of polygon ``verts (m, 3)`` in front of the plane through ``x`` with normal ``n``
    (Sutherland-Hodgman)."""
    out = []
    m = len(verts)
    for i in range(m):
        a, b = verts[i], verts[(i + 1) % m]
        da, db = float(np.dot(a - x, n)), float(np.dot(b - x, n))
        if da >= 0:
            out.append(a)
        if (da >= 0) != (db >= 0):
            t = da / (da - db)
            out.append(a + t * (b - a))
    return np.array(out).reshape(-1, 3)


def polygon_illuminance(x, n, verts, luminance: float = 1.0) -> float:
    """Illuminance [lux] at point ``x`` with unit normal ``n`` from a uniform Lambertian planar
    polygon ``verts (m, 3)`` [m] of ``luminance`` [cd/m^2] (module doc)."""
    x = np.asarray(x, float)
    n = np.asarray(n, float)
    poly = clip_polygon(np.asarray(verts, float), x, n)
    if len(poly) < 3:
        return 0.0
    total = 0.0
    for i in range(len(poly)):
        a = poly[i] - x
        b = poly[(i + 1) % len(poly)] - x
        la, lb = np.linalg.norm(a), np.linalg.norm(b)
        if la == 0 or lb == 0:
            continue
        c = np.cross(a, b)
        lc = np.linalg.norm(c)
        if lc == 0:
            continue
        angle = math.atan2(lc, float(np.dot(a, b)))
        total += angle * float(np.dot(n, c)) / lc
    return abs(0.5 * luminance * total)


def disk_illuminance_parallel(h: float, s: float, radius: float, luminance: float = 1.0) -> float:
    """Illuminance [lux] from a Lambertian disk on a parallel receiver facing it (module doc)."""
    h2, s2, r2 = h * h, s * s, radius * radius
    root = math.sqrt((h2 + s2 + r2) ** 2 - 4.0 * r2 * s2)
    return 0.5 * math.pi * luminance * (1.0 - (h2 + s2 - r2) / root)
