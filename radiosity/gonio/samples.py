"""Measurement directions of a table, as kernel centres with their local grid spacing.

Kernel reconstructions put one kernel on each *distinct* measured direction. Grid nodes that are
the same direction are merged: the pole of a Type C table (gamma = 0 or 180 is measured once per
plane) and the repeated last plane of a periodic table. A rotationally symmetric table (one
stored plane) is replicated around the circle so that its kernels cover the sphere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .table import AngularTable, canonical_directions

__all__ = ["SampleSet", "table_samples"]

_POLE_TOL_DEG = 1e-9


@dataclass(frozen=True)
class SampleSet:
    """Distinct measured directions of a table (light frame) and their neighbourhoods.

    Attributes
    ----------
    directions : (n, 3) unit vectors, light frame.
    candela : (n,) measured intensities.
    polar_step, plane_step : (n,) local grid spacing [rad] along the polar and plane directions:
        the larger of the gaps to the two neighbours (arc length, so ``plane_step`` includes the
        ``sin(theta)`` of the ring). Poles get ``plane_step = polar_step``.
    polar_axis_tangent, plane_axis_tangent : (n, 3) unit tangents of the canonical grid lines
        at each sample (light frame), orthogonal to ``directions`` and to each other.
    node_index : (n, 2) one (plane, polar) grid node of each sample (-1 plane for replicated
        rotational samples).
    """

    directions: np.ndarray
    candela: np.ndarray
    polar_step: np.ndarray
    plane_step: np.ndarray
    polar_axis_tangent: np.ndarray
    plane_axis_tangent: np.ndarray
    node_index: np.ndarray

    def __len__(self) -> int:
        return int(self.candela.size)


def _neighbour_gaps(x: np.ndarray, periodic_span: float | None) -> np.ndarray:
    """Larger of the gaps to the previous and next node; one-sided at open ends."""
    if x.size == 1:
        return np.array([periodic_span if periodic_span else np.pi])
    d = np.diff(x)
    if periodic_span is not None:
        wrap = periodic_span - (x[-1] - x[0])
        before = np.concatenate([[wrap], d])
        after = np.concatenate([d, [wrap]])
    else:
        before = np.concatenate([[d[0]], d])
        after = np.concatenate([d, [d[-1]]])
    return np.maximum(before, after)


def table_samples(table: AngularTable, rotational_plane_step_deg: float = 10.0) -> SampleSet:
    """The distinct measured directions of ``table`` with their local spacing.

    ``rotational_plane_step_deg`` is the spacing of the planes that replicate a rotationally
    symmetric table (one distinct plane) around the circle.
    """
    polar = np.radians(table.polar_deg)
    if table.periodic:
        plane_deg = table.plane_deg[:-1]
        cd = table.candela[:-1]
        node_planes = np.arange(plane_deg.size)
        if plane_deg.size == 1:
            n = max(4, int(round(360.0 / rotational_plane_step_deg)))
            plane_deg = plane_deg[0] + np.arange(n) * (360.0 / n)
            cd = np.repeat(cd, n, axis=0)
            node_planes = np.full(n, -1)
        span = 2 * np.pi
    else:
        plane_deg, cd, node_planes, span = table.plane_deg, table.candela, \
            np.arange(table.plane_deg.size), None
    plane = np.radians(plane_deg)
    polar_gap = _neighbour_gaps(polar, None)
    plane_gap = _neighbour_gaps(plane, span)

    t_grid, p_grid = np.meshgrid(polar, plane)            # (n_plane, n_polar)
    i_grid, j_grid = np.meshgrid(np.arange(polar.size), node_planes)
    pole = (np.degrees(t_grid) < _POLE_TOL_DEG) | (np.degrees(t_grid) > 180 - _POLE_TOL_DEG)
    keep = ~pole
    # One sample per pole that the table reaches, candela averaged over the planes.
    pole_rows = []
    for at in (0.0, np.pi):
        mask = pole & np.isclose(t_grid, at, atol=np.radians(_POLE_TOL_DEG))
        if mask.any():
            i = int(i_grid[mask][0])
            pole_rows.append((at, 0.0, float(cd[mask].mean()), polar_gap[i], polar_gap[i], i))
    theta = np.concatenate([t_grid[keep], [r[0] for r in pole_rows]])
    phi = np.concatenate([p_grid[keep], [r[1] for r in pole_rows]])
    values = np.concatenate([cd[keep], [r[2] for r in pole_rows]])
    polar_step = np.concatenate([polar_gap[i_grid[keep]], [r[3] for r in pole_rows]])
    ring_plane_gap = np.broadcast_to(plane_gap[:, None], t_grid.shape)[keep] * np.sin(t_grid[keep])
    plane_step = np.concatenate([ring_plane_gap, [r[4] for r in pole_rows]])
    node_index = np.concatenate([np.stack([j_grid[keep], i_grid[keep]], axis=1),
                                 np.array([[-1, r[5]] for r in pole_rows], dtype=int)
                                 .reshape(-1, 2)]).astype(int)

    rot = table.rotation
    d_can = canonical_directions(np.degrees(theta), np.degrees(phi))
    e_theta = np.stack([np.cos(theta) * np.cos(phi), np.cos(theta) * np.sin(phi),
                        np.sin(theta)], axis=-1)
    e_phi = np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], axis=-1)
    return SampleSet(directions=d_can @ rot.T, candela=values, polar_step=polar_step,
                     plane_step=plane_step, polar_axis_tangent=e_theta @ rot.T,
                     plane_axis_tangent=e_phi @ rot.T, node_index=node_index)
