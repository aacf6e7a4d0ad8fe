"""Tabulated fast path: a reconstruction sampled once on a fine tensor grid, then looked up.

The paper's future work ("tabulate the reconstructed function for interactive use") is what the
solver's inner loop needs: millions of intensity queries per pass. :class:`TabulatedModel`
evaluates a source model (by default the project's best) on a tensor grid in the table's
canonical angles - exact at the measured range's edges - and answers queries by bilinear lookup
with index arithmetic (no search).

The grid is adaptive along each angle: it starts uniform (0.5 deg x 1 deg) and every interval
whose bilinear error, estimated from the second difference across it (``|d2| / 8``, the error at
an interval's middle), exceeds ``tolerance`` x the peak is split evenly until it does not, within
a bound on the grid's size. A uniform grid fine enough for the sharpest feature of a model with
narrow supports would cost everywhere what the features need in a few intervals. Lookup on the
non-uniform axes goes through a uniform bin table (bins no wider than the narrowest interval,
so at most one node per bin: one comparison corrects the bin's interval).

Memory is planned before it is allocated (:mod:`radiosity.memory`, the plan in force): the
first grid is required of the plan (one-line :class:`~radiosity.memory.MemoryBudgetError` when it
does not fit), and the refinement's bound on the grid's size is the smaller of
:data:`MAX_VALUES` and what the plan's headroom holds at :data:`BYTES_PER_GRID_VALUE` each; a
refinement cut by it is recorded as the plan's degradation. The finished grid (8 bytes a value)
stays resident, where the later phases' plans see it.

Its error against the model it tabulates is measured at build time on a deterministic
spherical Fibonacci set and kept in :attr:`TabulatedModel.error`. Its flux is the exact
integral of its grid, scaled once to the source's flux (:meth:`IntensityModel.flux`) so the
solver emits what the model does.
"""

from __future__ import annotations

import numpy as np

from .model import IntensityModel
from .table import AngularTable, canonical_directions

__all__ = ["TabulatedModel", "fibonacci_sphere", "TOLERANCE", "MAX_VALUES",
           "BYTES_PER_GRID_VALUE"]

#: Estimated bilinear error per interval, relative to the peak, that the grid refines below.
TOLERANCE = 1e-4
#: Most grid values (float64) the refinement may reach: 2^21 values, 16 MB per luminaire.
MAX_VALUES = 1 << 21
#: Peak working memory of a tabulation pass per grid value [bytes]: the refined grid and the one
#: it replaces (8 + 8), the new nodes' directions, canonical and in the light frame (24 + 24), the
#: source's values there (8); rounded up. The source's own evaluation blocks come on top (bounded
#: by its block size: ~0.1 GB measured for the default model on the bench's 5 x 15 deg lobe).
BYTES_PER_GRID_VALUE = 80
_MAX_SPLIT = 16  # an interval is split into at most this many per refinement pass
_PASSES = 2


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) nearly uniform, deterministic unit directions (spherical Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = np.pi * (1.0 + 5 ** 0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


class TabulatedModel(IntensityModel):
    """A source model tabulated on an adaptive (polar, plane) tensor grid, bilinear lookup.

    Parameters
    ----------
    table : the measurement (its range and frame define the grid).
    source : the model to tabulate (an :class:`IntensityModel`), or a registered model name.
    polar_step_deg, plane_step_deg : the starting uniform steps [deg] (rounded so the range
        divides evenly).
    tolerance : estimated bilinear error per interval, relative to the peak, below which the
        grid is refined (0: the uniform grid only); within :data:`MAX_VALUES` values.
    keep_flux : scale the grid so its flux equals the source's :meth:`~IntensityModel.flux`.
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
                 tolerance: float = TOLERANCE, keep_flux: bool = True,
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
        from .. import memory  # the plan in force, if any

        plan = memory.active()
        what = f"tabulating the {self.source_name or 'intensity'} model of a luminaire"
        if plan is not None:
            plan.require("lights", polar.size * plane.size * BYTES_PER_GRID_VALUE,
                         f"{what} on {polar.size} x {plane.size} values")
        values = self._sample(polar, plane)
        for _ in range(_PASSES if tolerance > 0 else 0):
            tol = tolerance * max(float(values.max()), 1e-300)
            cap = MAX_VALUES if plan is None else max(
                polar.size * plane.size, plan.fit(MAX_VALUES, BYTES_PER_GRID_VALUE))
            new_polar = _refined(polar, values, tol, cap // plane.size)
            new_plane = plane if rotational else _refined(plane, values.T, tol,
                                                          cap // new_polar.size)
            if cap < MAX_VALUES:
                want = _refined(polar, values, tol, MAX_VALUES // plane.size)
                want_plane = plane if rotational else _refined(plane, values.T, tol,
                                                               MAX_VALUES // want.size)
                if want.size * want_plane.size > new_polar.size * new_plane.size:
                    plan.degrade("lights", f"{what}: grid refined to {new_polar.size} x "
                                           f"{new_plane.size} values instead of {want.size} x "
                                           f"{want_plane.size} (memory limit "
                                           f"{memory.gb(plan.limit)}, {plan.source})",
                                 key=f"tabulation {id(self)}")
            if new_polar.size == polar.size and new_plane.size == plane.size:
                break
            values = self._resample(polar, plane, values, new_polar, new_plane)
            polar, plane = new_polar, new_plane
        if keep_flux:
            grid_flux = AngularTable(polar, plane, values, table.rotation, table.periodic).flux()
            if grid_flux > 0:
                values = values * (float(source.flux()) / grid_flux)
        self._set_grid(polar, plane, values)
        self.error = self._measure_error(error_samples) if error_samples else {}

    def _sample(self, polar: np.ndarray, plane: np.ndarray) -> np.ndarray:
        """The source at the grid's nodes, (n_plane, n_polar) [cd]."""
        t = self.table
        d = canonical_directions(polar[None, :], plane[:, None]) @ t.rotation.T
        values = np.asarray(self.source(d.reshape(-1, 3))).reshape(plane.size, polar.size)
        if t.periodic:
            values[-1] = values[0]  # the same directions: keep the table exactly periodic
        return values

    def _resample(self, polar, plane, values, new_polar, new_plane) -> np.ndarray:
        """The source on a refined grid (old nodes a subset of the new): only new nodes are
        evaluated."""
        old_i = np.searchsorted(new_polar, polar)
        old_j = np.searchsorted(new_plane, plane)
        out = np.empty((new_plane.size, new_polar.size))
        out[np.ix_(old_j, old_i)] = values
        new_rows = np.setdiff1d(np.arange(new_plane.size), old_j)
        new_cols = np.setdiff1d(np.arange(new_polar.size), old_i)
        t = self.table
        for rows, cols in ((new_rows, np.arange(new_polar.size)), (old_j, new_cols)):
            if rows.size and cols.size:
                d = canonical_directions(new_polar[cols][None, :], new_plane[rows][:, None])
                out[np.ix_(rows, cols)] = np.asarray(self.source(
                    (d @ t.rotation.T).reshape(-1, 3))).reshape(rows.size, cols.size)
        if t.periodic:
            out[-1] = out[0]
        return out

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
        self._axes = (_Axis(self.grid.polar_deg), _Axis(self.grid.plane_deg))
        self._flat = np.ascontiguousarray(self.grid.candela).reshape(-1)
        self._n_polar = polar.size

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
        origin = self.grid.plane_deg[0]
        if self.table.periodic:
            plane = origin + np.mod(plane - origin, 360.0)
        i, t, in_polar = self._axes[0].locate(polar)
        j, u, in_plane = self._axes[1].locate(plane)
        base = j * self._n_polar + i
        f = self._flat
        v = (1 - u) * ((1 - t) * f[base] + t * f[base + 1]) \
            + u * ((1 - t) * f[base + self._n_polar] + t * f[base + self._n_polar + 1])
        return np.where(in_polar & in_plane, v, 0.0)

    def flux(self) -> float:
        """Exact integral [lm] of the tabulated interpolant."""
        return self.grid.flux()


class _Axis:
    """Interval lookup on a sorted, possibly non-uniform axis [deg] by index arithmetic: a
    uniform bin table no finer than needed (bins no wider than the narrowest interval)."""

    def __init__(self, x: np.ndarray):
        self.x = x
        self.inv_gap = 1.0 / np.diff(x)
        self.bin = float(np.min(np.diff(x)))
        n_bins = int(np.ceil((x[-1] - x[0]) / self.bin)) + 1
        starts = x[0] + self.bin * np.arange(n_bins)
        self.first = np.clip(np.searchsorted(x, starts, side="right") - 1, 0, x.size - 2)

    def locate(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(interval index, fraction in [0, 1], inside the range) of angles q [deg]."""
        x, tol = self.x, 1e-9
        inside = (q >= x[0] - tol) & (q <= x[-1] + tol)
        b = np.clip(((q - x[0]) / self.bin).astype(np.int64), 0, self.first.size - 1)
        i = self.first[b]
        i = np.minimum(i + (q >= x[np.minimum(i + 1, x.size - 1)]), x.size - 2)
        return i, np.clip((q - x[i]) * self.inv_gap[i], 0.0, 1.0), inside


def _refined(x: np.ndarray, values: np.ndarray, tol: float, max_nodes: int) -> np.ndarray:
    """Axis ``x`` [deg] with each interval split evenly into as many parts as its estimated
    bilinear error asks (``values`` (..., x.size) sampled on it; the error at an interval's
    middle ~ |second difference| / 8, and falls with the square of the split), at most
    ``max_nodes`` nodes in all (the tolerance is loosened to fit)."""
    v = np.asarray(values, dtype=float).reshape(-1, x.size)
    h = np.diff(x)
    if x.size < 3:
        return x
    # second divided difference at interior nodes, scaled to each interval: h^2 |f''| / 8
    d2 = np.abs(2 * (v[:, 2:] - v[:, 1:-1]) / h[1:] - 2 * (v[:, 1:-1] - v[:, :-2]) / h[:-1]) \
        / (h[1:] + h[:-1])
    curv = d2.max(axis=0)
    node = np.concatenate([curv[:1], curv, curv[-1:]])
    interval = np.maximum(node[:-1], node[1:]) * h ** 2 / 8
    parts = np.ones(h.size, dtype=np.int64)
    while True:
        ask = np.clip(np.ceil(np.sqrt(interval / tol)), 1, _MAX_SPLIT).astype(np.int64)
        if x.size + np.sum(ask - 1) <= max_nodes:
            parts = ask
            break
        tol *= 2
    if np.all(parts == 1):
        return x
    pieces = [np.linspace(a, b, k, endpoint=False) for a, b, k in zip(x[:-1], x[1:], parts)]
    return np.concatenate(pieces + [x[-1:]])
