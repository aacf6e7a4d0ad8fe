"""From a stage's units and up axis to the engine's frame: metres, Z-up.

USD matrices act on row vectors (``p_world = p_local @ M``). :func:`stage_to_engine` returns the
4x4 row-vector matrix that takes stage world coordinates to engine coordinates, so a prim's
local-to-engine matrix is ``local_to_world @ stage_to_engine(stage)``.

Y-up stages are turned Z-up by the proper rotation (x, y, z) -> (x, -z, y): +Y (up) becomes +Z
and +Z (toward the viewer) becomes -Y, handedness kept.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import UsdGonioError

__all__ = ["StageMetricsError", "stage_metrics", "stage_to_engine", "axis_conversion", "to_engine_points", "to_engine_vectors",
           "to_engine_rotation"]

_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0],
                          [0.0, 0.0, 1.0],
                          [0.0, -1.0, 0.0]])  # row-vector form of (x, y, z) -> (x, -z, y)


def axis_conversion(up_axis: str) -> np.ndarray:
    """3x3 row-vector rotation from a stage's up axis (``"Y"`` or ``"Z"``) to Z-up."""
    if up_axis == "Z":
        return np.eye(3)
    if up_axis == "Y":
        return _Y_UP_TO_Z_UP.copy()
    raise ValueError(f"unsupported upAxis {up_axis!r} (USD allows 'Y' or 'Z')")


class StageMetricsError(UsdGonioError):
    """A stage whose ``metersPerUnit`` or ``upAxis`` cannot be honoured (names file and field)."""


def stage_metrics(stage) -> tuple[float, str]:
    """``(metersPerUnit, upAxis)`` as USD resolves them (fallbacks included), checked.

    :class:`StageMetricsError` (one line naming the root layer and the field) for a
    ``metersPerUnit`` that is not a positive finite number, or an ``upAxis`` other than ``"Y"``
    or ``"Z"`` (the only values UsdGeom defines): either would make every length or direction
    meaningless, so there is no fallback.
    """
    from pxr import UsdGeom

    layer = stage.GetRootLayer()
    label = layer.realPath or layer.identifier
    meters = float(UsdGeom.GetStageMetersPerUnit(stage))
    if not (math.isfinite(meters) and meters > 0.0):
        raise StageMetricsError(f"{label}: metersPerUnit = {meters:g} is not a positive finite "
                                f"number of metres per stage unit")
    up = str(UsdGeom.GetStageUpAxis(stage))
    if up not in ("Y", "Z"):
        raise StageMetricsError(f"{label}: upAxis = {up!r} is not 'Y' or 'Z' (the only values "
                                f"UsdGeom defines)")
    return meters, up


def stage_to_engine(stage) -> np.ndarray:
    """4x4 row-vector matrix: stage world coordinates -> metres, Z-up (:func:`stage_metrics`
    checks the stage's metrics first)."""
    meters, up = stage_metrics(stage)
    m = np.eye(4)
    m[:3, :3] = meters * axis_conversion(up)
    return m


def to_engine_points(points: np.ndarray, local_to_engine: np.ndarray) -> np.ndarray:
    """(n, 3) local points through a 4x4 row-vector matrix."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    return p @ local_to_engine[:3, :3] + local_to_engine[3, :3]


def to_engine_vectors(normals: np.ndarray, local_to_engine: np.ndarray) -> np.ndarray:
    """(n, 3) unit normals through the inverse transpose of the linear part, renormalised."""
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    inv_t = np.linalg.inv(local_to_engine[:3, :3]).T
    out = n @ inv_t
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return out / np.where(length > 0, length, 1.0)


def to_engine_rotation(local_to_engine: np.ndarray) -> np.ndarray:
    """Column-vector rotation (local -> engine) of a 4x4 row-vector matrix, scale removed.

    Polar decomposition of the linear part: the nearest rotation, so non-uniform scale and shear
    do not tilt a luminaire. A mirroring transform (negative determinant) is kept mirrored in the
    returned matrix only through its proper part; the caller decides whether to warn.
    """
    linear = np.asarray(local_to_engine, dtype=float)[:3, :3].T  # column-vector form
    u, _, vt = np.linalg.svd(linear)
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r
