"""Luminaires as the solver sees them: plain objects in world space, metres, Z-up.

The USD side (``usdgonio``) builds these from a composed stage; the numeric engine only reads
them. A luminaire is a point source (far-field photometry) with a light-local frame in which the
photometric nadir is -Z and C = 0 is +X (BRIEF §1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["PointLuminaire", "DistantLuminaire", "IsotropicIntensity", "LambertianIntensity",
           "CylinderIntensity"]


@dataclass(eq=False)
class PointLuminaire:
    """A point luminaire.

    Attributes
    ----------
    name : identifier for reports (e.g. the USD prim path).
    position : (3,) world position [m], Z-up.
    rotation : (3, 3) light-local to world rotation: ``world = rotation @ local`` (its columns are
        the local axes in world space; orthonormal, det +1).
    intensity : callable, light-local unit directions ``(..., 3)`` -> candela ``(...)``; an
        :class:`~radiosity.gonio.IntensityModel`, or any function (e.g. isotropic).
    scale : dimensionless factor applied to ``intensity`` (UsdLux intensity x 2^exposure, tilt
        factor...).
    size_m : largest dimension of the luminous opening [m] (0 for a true point); far-field
        photometry is trusted beyond about 5x this distance.
    light_link, shadow_link : optional predicates on receiver/occluder names; ``None`` = all.
    """

    name: str
    position: np.ndarray
    rotation: np.ndarray
    intensity: Callable[[np.ndarray], np.ndarray]
    scale: float = 1.0
    size_m: float = 0.0
    light_link: Callable[[str], bool] | None = None
    shadow_link: Callable[[str], bool] | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.position = np.asarray(self.position, dtype=float).reshape(3)
        self.rotation = np.asarray(self.rotation, dtype=float).reshape(3, 3)

    def candela_towards(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Intensity toward world points.

        Returns ``(candela (n,), unit world directions light->point (n, 3), distances (n,) [m])``.
        """
        d = np.asarray(points, dtype=float).reshape(-1, 3) - self.position
        dist = np.linalg.norm(d, axis=1)
        safe = np.where(dist > 0, dist, 1.0)
        unit = d / safe[:, None]
        # (rotation^T unit) row-wise; einsum avoids BLAS threading overhead on (n,3)x(3,3)
        local = np.einsum("ij,jk->ik", unit, self.rotation)
        cd = self.scale * np.asarray(self.intensity(local), dtype=float)
        return np.where(dist > 0, cd, 0.0), unit, dist

    def illuminance(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Unshadowed direct illuminance [lux] at world points with unit normals (BRIEF §3).

        ``E = I(R^T d/|d|) max(0, -n . d/|d|) / |d|^2`` with ``d = x - p``.
        """
        cd, unit, dist = self.candela_towards(points)
        n = np.asarray(normals, dtype=float).reshape(-1, 3)
        cos_r = np.maximum(0.0, -np.einsum("ij,ij->i", n, unit))
        with np.errstate(divide="ignore", invalid="ignore"):
            e = cd * cos_r / (dist * dist)
        return np.where(dist > 0, e, 0.0)


# ------------------------------------------------------------------- analytic emitter shapes
@dataclass(frozen=True)
class IsotropicIntensity:
    """The same intensity ``value`` in every light-local direction (a uniform sphere emitter:
    ``value`` = its projected area pi r^2 [m^2] when multiplied by a luminance in cd/m^2)."""

    value: float

    def __call__(self, directions: np.ndarray) -> np.ndarray:
        d = np.asarray(directions, dtype=float)
        return np.full(d.shape[:-1], float(self.value))


@dataclass(frozen=True)
class LambertianIntensity:
    """A one-sided flat Lambertian emitter facing light-local -Z: ``value * max(0, -d_z)``.

    ``value`` is the intensity along -Z (for a UsdLux rect or disk light: its area [m^2], the
    luminance factor being in the luminaire's ``scale``)."""

    value: float

    def __call__(self, directions: np.ndarray) -> np.ndarray:
        d = np.asarray(directions, dtype=float)
        return float(self.value) * np.maximum(0.0, -d[..., 2])


@dataclass(frozen=True)
class CylinderIntensity:
    """A Lambertian cylinder along light-local X without end caps: its projected area toward d
    is ``2 r l sin(angle(d, X))``, so the intensity is ``value * sqrt(1 - d_x^2)`` with
    ``value = 2 r l`` [m^2] (times a luminance in the luminaire's ``scale``)."""

    value: float

    def __call__(self, directions: np.ndarray) -> np.ndarray:
        d = np.asarray(directions, dtype=float)
        return float(self.value) * np.sqrt(np.clip(1.0 - d[..., 0] ** 2, 0.0, 1.0))


# ---------------------------------------------------------------------------- distant light
@dataclass(eq=False)
class DistantLuminaire:
    """A light at infinity (sun, UsdLux DistantLight) in world space, Z-up.

    Attributes
    ----------
    name : identifier for reports (e.g. the USD prim path).
    direction : (3,) unit world direction the light travels (the light's local -Z in world).
    illuminance_lux : illuminance [lux] on a surface facing the light (normal = -direction).
    angle_deg : angular diameter of the source [deg] (soft shadows; 0 = a sharp direction).
    rotation : (3, 3) light-local to world rotation (columns: local axes in world space).
    light_link, shadow_link, metadata : as in :class:`PointLuminaire`.
    """

    name: str
    direction: np.ndarray
    illuminance_lux: float
    angle_deg: float = 0.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    light_link: Callable[[str], bool] | None = None
    shadow_link: Callable[[str], bool] | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        d = np.asarray(self.direction, dtype=float).reshape(3)
        norm = np.linalg.norm(d)
        if not np.isfinite(norm) or norm == 0:
            raise ValueError(f"{self.name}: distant light direction must be a non-zero vector")
        self.direction = d / norm
        self.rotation = np.asarray(self.rotation, dtype=float).reshape(3, 3)
        self.illuminance_lux = float(self.illuminance_lux)

    def illuminance(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Unshadowed illuminance [lux] at world points with unit normals:
        ``E = E_normal * max(0, -n . direction)`` (``points`` only set the count)."""
        n = np.asarray(normals, dtype=float).reshape(-1, 3)
        return self.illuminance_lux * np.maximum(0.0, -(n @ self.direction))
