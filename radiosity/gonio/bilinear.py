"""Bilinear interpolation of the goniometric table: the baseline of Radiance, pbrt, Cycles."""

from __future__ import annotations

import numpy as np

from .model import IntensityModel
from .table import AngularTable

__all__ = ["BilinearModel", "bilinear_lookup"]


def bilinear_lookup(polar_grid: np.ndarray, plane_grid: np.ndarray, values: np.ndarray,
                    polar: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``values[plane, polar]`` on a (possibly non-uniform) grid.

    Queries outside the grid's range are 0. Angles in any consistent unit.
    """
    out = np.zeros(np.shape(polar))
    tol = 1e-9
    inside = ((polar >= polar_grid[0] - tol) & (polar <= polar_grid[-1] + tol)
              & (plane >= plane_grid[0] - tol) & (plane <= plane_grid[-1] + tol))
    p, a = polar[inside], plane[inside]
    i = np.clip(np.searchsorted(polar_grid, p, side="right") - 1, 0, polar_grid.size - 2)
    j = np.clip(np.searchsorted(plane_grid, a, side="right") - 1, 0, plane_grid.size - 2)
    t = np.clip((p - polar_grid[i]) / (polar_grid[i + 1] - polar_grid[i]), 0.0, 1.0)
    u = np.clip((a - plane_grid[j]) / (plane_grid[j + 1] - plane_grid[j]), 0.0, 1.0)
    v00, v01 = values[j, i], values[j, i + 1]
    v10, v11 = values[j + 1, i], values[j + 1, i + 1]
    out[inside] = (1 - u) * ((1 - t) * v00 + t * v01) + u * ((1 - t) * v10 + t * v11)
    return out


class BilinearModel(IntensityModel):
    """Linear in polar angle, linear in plane angle, zero outside the measured range.

    Its flux is exactly :meth:`AngularTable.flux`.
    """

    name = "bilinear"

    def _evaluate(self, directions: np.ndarray) -> np.ndarray:
        polar, plane = self.table.table_angles(directions)
        t = self.table
        return bilinear_lookup(t.polar_deg, t.plane_deg, t.candela, polar, plane)

    def flux(self) -> float:
        return self.table.flux()
