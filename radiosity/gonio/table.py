"""Goniometric tables: luminous intensity sampled on a (polar, plane) angle grid.

Every photometric type is described by one :class:`AngularTable`. A table has its own
*canonical* spherical coordinates: the polar angle ``theta`` is measured from the table's polar
axis, which is the canonical -Z axis, and the plane angle ``phi`` turns from canonical +X toward
canonical +Y::

    d_canonical(theta, phi) = (sin theta cos phi, sin theta sin phi, -cos theta)

A fixed rotation ``R`` carries canonical directions into the light's local frame (BRIEF §1:
nadir -Z, C = 0 along +X, C = 90 along +Y), ``d_light = R @ d_canonical``. For Type C the
rotation is the identity (theta = gamma, phi = C); Type B and A tables, whose polar axes are
horizontal, only differ by ``R`` and by covering part of the plane-angle circle.

Angles are in degrees, intensities in candela, solid angles in steradian.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["AngularTable", "canonical_directions", "polar_segment_weights"]

_ANGLE_TOL_DEG = 1e-6


def canonical_directions(polar_deg: np.ndarray, plane_deg: np.ndarray) -> np.ndarray:
    """Unit vectors of the canonical frame for broadcastable polar and plane angles (degrees)."""
    theta = np.radians(polar_deg)
    phi = np.radians(plane_deg)
    sin_t = np.sin(theta)
    theta, phi, sin_t = np.broadcast_arrays(theta, phi, sin_t)
    return np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), -np.cos(theta)], axis=-1)


def polar_segment_weights(polar_deg: np.ndarray) -> np.ndarray:
    """Weights w such that sum(w * I) = integral of sin(theta) * I(theta) d theta exactly
    for the piecewise-linear interpolant of the nodal values I over the polar grid."""
    theta = np.radians(np.asarray(polar_deg, dtype=float))
    w = np.zeros_like(theta)
    if theta.size < 2:
        return w
    a, b = theta[:-1], theta[1:]
    h = b - a
    # integral over [a, b] of sin(t) * (t - a) / h dt, the weight of the node at b
    s_b = (np.sin(b) - np.sin(a)) / h - np.cos(b)
    s_a = (np.cos(a) - np.cos(b)) - s_b
    np.add.at(w, np.arange(a.size), s_a)
    np.add.at(w, np.arange(1, b.size + 1), s_b)
    return w


def _trapezoid_weights(x_deg: np.ndarray) -> np.ndarray:
    x = np.radians(np.asarray(x_deg, dtype=float))
    w = np.zeros_like(x)
    if x.size < 2:
        return w
    h = np.diff(x)
    w[:-1] += h / 2
    w[1:] += h / 2
    return w


@dataclass(frozen=True, eq=False)
class AngularTable:
    """Absolute luminous intensity [cd] on a tensor grid of canonical angles.

    Attributes
    ----------
    polar_deg : (n_polar,) strictly increasing angles from the polar axis, within [0, 180].
    plane_deg : (n_plane,) strictly increasing plane angles. A *periodic* table covers the whole
        circle and repeats its first plane as its last (``plane_deg[-1] == plane_deg[0] + 360``).
    candela : (n_plane, n_polar) intensities, finite and >= 0.
    rotation : (3, 3) proper rotation from the canonical frame to the light frame.
    periodic : whether the plane angles wrap around.

    Directions outside the measured polar or plane range have zero intensity.
    """

    polar_deg: np.ndarray
    plane_deg: np.ndarray
    candela: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    periodic: bool = True

    def __post_init__(self) -> None:
        polar = np.ascontiguousarray(self.polar_deg, dtype=float)
        plane = np.ascontiguousarray(self.plane_deg, dtype=float)
        cd = np.ascontiguousarray(self.candela, dtype=float)
        rot = np.ascontiguousarray(self.rotation, dtype=float)
        if polar.ndim != 1 or plane.ndim != 1 or polar.size < 2 or plane.size < 2:
            raise ValueError("an AngularTable needs at least 2 polar and 2 plane angles")
        if cd.shape != (plane.size, polar.size):
            raise ValueError(f"candela has shape {cd.shape}, expected {(plane.size, polar.size)}")
        if np.any(np.diff(polar) <= 0) or np.any(np.diff(plane) <= 0):
            raise ValueError("angles must be strictly increasing")
        if polar[0] < -_ANGLE_TOL_DEG or polar[-1] > 180 + _ANGLE_TOL_DEG:
            raise ValueError("polar angles must lie within [0, 180] degrees")
        if not np.all(np.isfinite(cd)) or np.any(cd < 0):
            raise ValueError("candela values must be finite and non-negative")
        if rot.shape != (3, 3) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-9) \
                or np.linalg.det(rot) < 0:
            raise ValueError("rotation must be a proper 3x3 rotation matrix")
        if self.periodic:
            if abs(plane[-1] - plane[0] - 360.0) > _ANGLE_TOL_DEG:
                raise ValueError("a periodic table must span exactly 360 degrees of plane angle")
            if not np.allclose(cd[0], cd[-1]):
                raise ValueError("a periodic table must repeat its first plane as its last")
        elif plane[-1] - plane[0] > 360.0 + _ANGLE_TOL_DEG:
            raise ValueError("plane angles span more than 360 degrees")
        polar = np.clip(polar, 0.0, 180.0)
        for name, value in (("polar_deg", polar), ("plane_deg", plane), ("candela", cd),
                            ("rotation", rot)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    # ----------------------------------------------------------------------------- geometry
    def table_angles(self, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Canonical (polar, plane) angles in degrees of light-frame unit directions (n, 3).

        Plane angles of a periodic table are wrapped into ``[plane_deg[0], plane_deg[0] + 360)``;
        for a partial table they are in (-180, 180].
        """
        d = np.asarray(directions, dtype=float) @ self.rotation  # row-wise R^T d
        polar = np.degrees(np.arccos(np.clip(-d[..., 2], -1.0, 1.0)))
        plane = np.degrees(np.arctan2(d[..., 1], d[..., 0]))
        if self.periodic:
            start = self.plane_deg[0]
            plane = start + np.mod(plane - start, 360.0)
        return polar, plane

    def in_domain(self, directions: np.ndarray) -> np.ndarray:
        """Whether light-frame unit directions (n, 3) lie in the measured angle range."""
        polar, plane = self.table_angles(directions)
        tol = 1e-9
        inside = (polar >= self.polar_deg[0] - tol) & (polar <= self.polar_deg[-1] + tol)
        if not self.periodic:
            inside &= (plane >= self.plane_deg[0] - tol) & (plane <= self.plane_deg[-1] + tol)
        return inside

    def node_directions(self) -> np.ndarray:
        """Light-frame unit directions of every grid node, shape (n_plane, n_polar, 3)."""
        d = canonical_directions(self.polar_deg[None, :], self.plane_deg[:, None])
        return d @ self.rotation.T

    def node_weights(self) -> np.ndarray:
        """Solid-angle quadrature weights [sr] of the grid nodes, shape (n_plane, n_polar).

        ``sum(weights * candela)`` is the exact integral of the bilinear interpolant (linear in
        polar angle, linear in plane angle), i.e. :meth:`flux`.
        """
        return np.outer(_trapezoid_weights(self.plane_deg), polar_segment_weights(self.polar_deg))

    def flux(self) -> float:
        """Luminous flux [lm] of the table: the integral of its bilinear interpolant."""
        return float(np.sum(self.node_weights() * self.candela))

    @property
    def candela_max(self) -> float:
        return float(self.candela.max())

    def scaled(self, factor: float) -> "AngularTable":
        """The same table with every intensity multiplied by ``factor`` (>= 0)."""
        return AngularTable(self.polar_deg, self.plane_deg, self.candela * factor,
                            self.rotation, self.periodic)
