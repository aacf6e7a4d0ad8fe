"""Exact direct illuminance from point luminaires, with shadow rays (BRIEF §3).

    E_d(x) = sum over lights of  I(R^T d/|d|) max(0, -n.d/|d|) / |d|^2 * V(x, p),   d = x - p

for receivers at world points ``x`` [m] with unit geometric normals ``n``. A **double-sided**
receiver is lit on whichever face looks at the light (its normal is flipped toward the light); a
single-sided one only on its front. Visibility ``V`` is one shadow ray from ``x`` (offset along
``n`` toward the light, :class:`~radiosity.visibility.Occluders`) to the light's position; rays are
only cast where the unshadowed illuminance is positive.

Sensors (illuminance meters) use the same function: a meter faces its normal and is single-sided.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .lights import PointLuminaire
from .visibility import Occluders

__all__ = ["unshadowed_illuminance", "light_visibility", "direct_per_light", "direct_illuminance",
           "near_field_mask", "NEAR_FIELD_FACTOR"]

#: Far-field photometry is trusted beyond this many luminous-opening sizes (BRIEF §3).
NEAR_FIELD_FACTOR = 5.0


def _prep(points, normals, double_sided):
    x = np.asarray(points, dtype=float).reshape(-1, 3)
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    if n.shape != x.shape:
        raise ValueError(f"normals shape {n.shape} does not match points {x.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(n))):
        raise ValueError("receiver points or normals are not finite")
    ds = np.broadcast_to(np.asarray(double_sided, dtype=bool), (len(x),))
    return x, n, ds


def _facing_normals(x: np.ndarray, n: np.ndarray, ds: np.ndarray, light: PointLuminaire) -> np.ndarray:
    """Normals flipped toward the light where the receiver is double-sided."""
    if not ds.any():
        return n
    toward = light.position - x
    flip = ds & (np.einsum("ij,ij->i", n, toward) < 0)
    return np.where(flip[:, None], -n, n)


def unshadowed_illuminance(points: np.ndarray, normals: np.ndarray, light: PointLuminaire,
                           double_sided: bool | np.ndarray = False) -> np.ndarray:
    """Unshadowed illuminance [lux] from one light at points with unit normals, (k,)."""
    x, n, ds = _prep(points, normals, double_sided)
    return light.illuminance(x, _facing_normals(x, n, ds, light))


def light_visibility(points: np.ndarray, normals: np.ndarray | None, light: PointLuminaire,
                     occluders: Occluders | None) -> np.ndarray:
    """1.0 where the segment point -> light is free, 0.0 where blocked, (k,).

    ``normals`` are the receivers' geometric normals (the ray origin is offset along them toward
    the light); ``None`` casts from the points themselves (free-space sensors).
    """
    x = np.asarray(points, dtype=float).reshape(-1, 3)
    if occluders is None or len(x) == 0:
        return np.ones(len(x))
    blocked = occluders.occluded(x, light.position, origin_normals=normals)
    return np.where(blocked, 0.0, 1.0)


def direct_per_light(points: np.ndarray, normals: np.ndarray, lights: Sequence[PointLuminaire],
                     occluders: Occluders | None, receivers_double_sided: bool | np.ndarray = False,
                     *, eval_points: np.ndarray | None = None) -> np.ndarray:
    """Direct illuminance [lux] per light, ``(len(lights), k)``.

    ``eval_points`` (optional, (k, 3)): where the *unshadowed* term is evaluated, when it differs
    from where shadow rays start (a lightmap texel's centre on its triangle's plane vs the centre
    clipped onto the triangle). ``occluders=None`` gives unshadowed illuminance.
    """
    from .area import is_area

    x, n, ds = _prep(points, normals, receivers_double_sided)
    xe = x if eval_points is None else np.asarray(eval_points, dtype=float).reshape(x.shape)
    out = np.zeros((len(lights), len(x)))
    for i, light in enumerate(lights):
        if is_area(light):  # integrated over its surface near it, soft shadows (area.py)
            out[i] = light.direct(x, n, occluders, ds, eval_points=xe)[0]
            continue
        e = light.illuminance(xe, _facing_normals(xe, n, ds, light))
        lit = np.flatnonzero(e > 0)
        if len(lit) and occluders is not None:
            e[lit] *= light_visibility(x[lit], n[lit], light, occluders)
        out[i] = e
    return out


def direct_illuminance(points: np.ndarray, normals: np.ndarray, lights: Sequence[PointLuminaire],
                       occluders: Occluders | None, receivers_double_sided: bool | np.ndarray = False,
                       *, eval_points: np.ndarray | None = None) -> np.ndarray:
    """Total direct illuminance [lux] at points with unit normals, (k,) (module doc)."""
    if len(lights) == 0:
        return np.zeros(len(np.asarray(points).reshape(-1, 3)))
    return direct_per_light(points, normals, lights, occluders, receivers_double_sided,
                            eval_points=eval_points).sum(axis=0)


def near_field_mask(points: np.ndarray, lights: Sequence[PointLuminaire],
                    factor: float = NEAR_FIELD_FACTOR) -> np.ndarray:
    """True where a point is closer than ``factor`` x a light's luminous size to that light
    (area luminaires are integrated over their surface there, so they never count)."""
    from .area import is_area

    x = np.asarray(points, dtype=float).reshape(-1, 3)
    near = np.zeros(len(x), dtype=bool)
    for light in lights:
        if light.size_m > 0 and not is_area(light):
            near |= np.linalg.norm(x - light.position, axis=1) < factor * light.size_m
    return near
