"""The common interface of intensity reconstructions: light-frame directions in, candela out."""

from __future__ import annotations

import abc
from typing import ClassVar

import numpy as np

from .table import AngularTable, canonical_directions

__all__ = ["IntensityModel", "integrate_sphere", "CHUNK"]

#: Directions evaluated per vectorised block; bounds temporary memory on huge queries.
CHUNK = 1 << 16


class IntensityModel(abc.ABC):
    """A luminous-intensity distribution I(d) [cd] over light-frame unit directions d.

    Subclasses implement :meth:`_evaluate` for one block of directions; :meth:`__call__`
    accepts any leading shape ``(..., 3)`` and processes it in blocks of :data:`CHUNK`.
    """

    name: ClassVar[str]
    #: Bumped when a model's values change: part of the on-disk cache key
    #: (:mod:`radiosity.gonio.cache`, which also keys on the models' source code).
    version: ClassVar[int] = 1

    def __init__(self, table: AngularTable):
        self.table = table

    @abc.abstractmethod
    def _evaluate(self, directions: np.ndarray) -> np.ndarray:
        """Intensity [cd] for unit directions of shape (n, 3)."""

    def __call__(self, directions: np.ndarray) -> np.ndarray:
        d = np.asarray(directions, dtype=float)
        if d.shape[-1] != 3:
            raise ValueError(f"directions must have shape (..., 3), got {d.shape}")
        flat = d.reshape(-1, 3)
        out = np.empty(flat.shape[0])
        for start in range(0, flat.shape[0], CHUNK):
            block = flat[start:start + CHUNK]
            out[start:start + CHUNK] = self._evaluate(block)
        return out.reshape(d.shape[:-1])

    def flux(self) -> float:
        """Luminous flux [lm], the integral of the model over the sphere.

        The default integrates numerically (:func:`integrate_sphere`); models with a closed form
        override it.
        """
        return integrate_sphere(self, self.table)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}>"


def integrate_sphere(fn, table: AngularTable, polar_step_deg: float | None = None,
                     plane_step_deg: float | None = None) -> float:
    """Integral [lm] of ``fn`` (directions -> cd) over the sphere.

    Midpoint rule in the table's canonical coordinates: cells finer than the table's own grid
    (a quarter of its smallest step, at least 0.05 deg polar and 0.25 deg plane), sin-weighted, so
    features of the measurement are resolved.
    """
    if polar_step_deg is None:
        polar_step_deg = max(0.05, min(0.5, np.min(np.diff(table.polar_deg)) / 4))
    if plane_step_deg is None:
        plane_step_deg = max(0.25, min(2.0, np.min(np.diff(table.plane_deg)) / 4))
    n_polar = int(np.ceil(180.0 / polar_step_deg))
    n_plane = int(np.ceil(360.0 / plane_step_deg))
    polar_edges = np.linspace(0.0, 180.0, n_polar + 1)
    polar_mid = 0.5 * (polar_edges[1:] + polar_edges[:-1])
    plane_mid = (np.arange(n_plane) + 0.5) * (360.0 / n_plane) - 180.0
    band = np.cos(np.radians(polar_edges[:-1])) - np.cos(np.radians(polar_edges[1:]))
    total = 0.0
    d_plane = np.radians(360.0 / n_plane)
    rows = max(1, (1 << 20) // n_plane)
    for start in range(0, n_polar, rows):
        sl = slice(start, start + rows)
        d = canonical_directions(polar_mid[sl, None], plane_mid[None, :]) @ table.rotation.T
        total += float(np.sum(fn(d) * band[sl, None]) * d_plane)
    return total
