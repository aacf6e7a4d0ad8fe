"""Tabulated fast path: a reconstruction sampled once on a fine uniform grid, then looked up.

The paper's future work ("tabulate the reconstructed function for interactive use") is what the
solver's inner loop needs: millions of intensity queries per pass. :class:`TabulatedModel`
evaluates a source model (by default the project's best) on a uniform grid in the table's
canonical angles - exact at the measured range's edges - and answers queries by bilinear lookup
with index arithmetic (no search). Its error against the model it tabulates is measured at build
time on a deterministic spherical Fibonacci set and kept in :attr:`TabulatedModel.error`.
"""

from __future__ import annotations

import numpy as np

from .model import IntensityModel
from .table import AngularTable, canonical_directions

__all__ = ["TabulatedModel", "fibonacci_sphere"]


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) nearly uniform, deterministic unit directions (spherical Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = np.pi * (1.0 + 5 ** 0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


class TabulatedModel(IntensityModel):
    """A source model tabulated on a uniform (polar, plane) grid, bilinear lookup.

    Parameters
    ----------
    table : the measurement (its range and frame define the grid).
    source : the model to tabulate (an :class:`IntensityModel`), or a registered model name.
    polar_step_deg, plane_step_deg : grid steps [deg] (rounded so the range divides evenly).
    error_samples : directions used to measure the tabulation error (0 to skip).
    **source_params : parameters of the source model when ``source`` is a name.

    Attributes
    ----------
    grid : the tabulated :class:`AngularTable`; its :meth:`~AngularTable.flux` is this model's
        flux, exactly.
    error : ``{"rms": ..., "max": ...}``, the tabulation error relative to the source's peak.
    """

    name = "tabulated"

    def __init__(self, table: AngularTable, source: IntensityModel | str = "kernel",
                 polar_step_deg: float = 0.5, plane_step_deg: float = 1.0,
                 error_samples: int = 20000, **source_params):
        super().__init__(table)
        if polar_step_deg <= 0 or plane_step_deg <= 0:
            raise ValueError("tabulation steps must be positive")
        if isinstance(source, str):
            from . import build_model  # late: the registry imports this module

            source = build_model(source, table, **source_params)
        self.source = source
        self.source_name = getattr(source, "name", None)
        p0, p1 = float(table.polar_deg[0]), float(table.polar_deg[-1])
        a0 = float(table.plane_deg[0])
        a1 = a0 + 360.0 if table.periodic else float(table.plane_deg[-1])
        n_polar = max(2, int(np.ceil((p1 - p0) / polar_step_deg)) + 1)
        rotational = table.periodic and np.allclose(table.candela, table.candela[:1])
        n_plane = 2 if rotational else max(2, int(np.ceil((a1 - a0) / plane_step_deg)) + 1)
        polar = np.linspace(p0, p1, n_polar)
        plane = np.linspace(a0, a1, n_plane)
        d = canonical_directions(polar[None, :], plane[:, None]) @ table.rotation.T
        values = np.asarray(source(d.reshape(-1, 3))).reshape(n_plane, n_polar)
        if table.periodic:
            values[-1] = values[0]  # the same directions: keep the table exactly periodic
        self._set_grid(polar, plane, values)
        self.error = self._measure_error(error_samples) if error_samples else {}

    @classmethod
    def from_grid(cls, table: AngularTable, polar_deg: np.ndarray, plane_deg: np.ndarray,
                  values: np.ndarray, source_name: str | None = None) -> "TabulatedModel":
        """A tabulation already computed (e.g. read from :mod:`radiosity.gonio.cache`): grid
        angles [deg] and ``values (n_plane, n_polar)`` [cd] as :attr:`grid` holds them. It has
        no :attr:`source` (and no :attr:`error`)."""
        self = cls.__new__(cls)
        IntensityModel.__init__(self, table)
        self.source = None
        self.source_name = source_name
        self._set_grid(np.asarray(polar_deg, float), np.asarray(plane_deg, float),
                       np.asarray(values, float))
        self.error = {}
        return self

    def _set_grid(self, polar: np.ndarray, plane: np.ndarray, values: np.ndarray) -> None:
        t = self.table
        self.grid = AngularTable(polar, plane, values, t.rotation, t.periodic)
        n_plane, n_polar = values.shape
        self._origin = np.array([polar[0], plane[0]])
        self._step = np.array([(polar[-1] - polar[0]) / (n_polar - 1),
                               (plane[-1] - plane[0]) / (n_plane - 1)])
        self._flat = np.ascontiguousarray(values).reshape(-1)
        self._n_polar, self._n_plane = n_polar, n_plane

    def _measure_error(self, n: int) -> dict:
        d = fibonacci_sphere(n)
        ref = np.asarray(self.source(d))
        peak = float(ref.max()) or 1.0
        diff = self(d) - ref
        return {"rms": float(np.sqrt(np.mean(diff ** 2)) / peak),
                "max": float(np.max(np.abs(diff)) / peak), "samples": int(n)}

    def _evaluate(self, directions: np.ndarray) -> np.ndarray:
        c = directions @ self.table.rotation  # canonical
        polar = np.degrees(np.arccos(np.clip(-c[:, 2], -1.0, 1.0)))
        plane = np.degrees(np.arctan2(c[:, 1], c[:, 0]))
        if self.table.periodic:
            plane = np.mod(plane - self._origin[1], 360.0)
        else:
            plane = plane - self._origin[1]
        x = (polar - self._origin[0]) / self._step[0]
        y = plane / self._step[1]
        tol = 1e-9
        inside = (x >= -tol) & (x <= self._n_polar - 1 + tol) & (y >= -tol) \
            & (y <= self._n_plane - 1 + tol)
        i = np.clip(x.astype(np.int64), 0, self._n_polar - 2)
        j = np.clip(y.astype(np.int64), 0, self._n_plane - 2)
        t = np.clip(x - i, 0.0, 1.0)
        u = np.clip(y - j, 0.0, 1.0)
        base = j * self._n_polar + i
        f = self._flat
        v = (1 - u) * ((1 - t) * f[base] + t * f[base + 1]) \
            + u * ((1 - t) * f[base + self._n_polar] + t * f[base + self._n_polar + 1])
        return np.where(inside, v, 0.0)

    def flux(self) -> float:
        """Exact integral [lm] of the tabulated interpolant."""
        return self.grid.flux()
