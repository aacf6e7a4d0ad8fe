"""Igloo partition of the sphere: which kernels can be non-zero in each cell.

The sphere is cut into rings of constant polar angle (in a chosen frame, the table's canonical
frame so that rings follow the measurement grid), each ring into cells of about equal solid angle
(about square: as long in plane angle, times sin(theta), as the ring is high). Every cell lists the
kernels whose support (a spherical cap around the kernel centre) overlaps it, so a query
evaluates the kernels of one cell only (Albin & Peroche 2003, after Noe & Peroche 2000).
"""

from __future__ import annotations

import numpy as np

__all__ = ["IglooIndex"]


class IglooIndex:
    """Cells of an igloo partition with the kernels that overlap each.

    Parameters
    ----------
    centres : (m, 3) unit kernel centres, light frame.
    radii : (m,) angular radius [rad] of each kernel's support cap.
    rotation : (3, 3) canonical-to-light rotation of the frame whose polar axis (-Z) the rings
        are centred on.
    ring_height : polar height [rad] of the rings; by default the median support radius,
        bounded to [0.25, 15] degrees.
    """

    def __init__(self, centres: np.ndarray, radii: np.ndarray, rotation: np.ndarray | None = None,
                 ring_height: float | None = None):
        centres = np.asarray(centres, dtype=float)
        radii = np.asarray(radii, dtype=float)
        if ring_height is None:
            ring_height = float(np.clip(np.median(radii), np.radians(0.25), np.radians(15.0)))
        mid, height = self._make_rings(rotation, ring_height)
        self._build_lists(centres, radii, mid, height)

    @classmethod
    def from_angular_boxes(cls, theta: np.ndarray, theta_reach: np.ndarray, phi: np.ndarray,
                           phi_reach: np.ndarray, rotation: np.ndarray | None = None,
                           ring_height: float | None = None) -> "IglooIndex":
        """An igloo over kernels whose supports are boxes in the frame's angles.

        Kernel j reaches the directions with ``|theta - theta_j| <= theta_reach_j`` and
        ``|phi - phi_j| <= phi_reach_j`` (phi circular; ``phi_reach >= pi`` for all of a ring),
        angles [rad] in the frame of ``rotation`` (polar axis -Z). Lists are exact box overlaps,
        tighter than spherical caps for the elongated supports of anisotropic grids.
        """
        self = cls.__new__(cls)
        if ring_height is None:
            ring_height = float(np.clip(np.median(theta_reach), np.radians(0.1),
                                        np.radians(15.0)))
        self._make_rings(rotation, ring_height)
        n_rings = self.ring_cells.size
        # (kernel, ring) pairs: the rings that the kernel's polar interval touches
        r0 = np.clip(np.searchsorted(self.ring_edges, theta - theta_reach, "right") - 1,
                     0, n_rings - 1)
        r1 = np.clip(np.searchsorted(self.ring_edges, theta + theta_reach, "right") - 1,
                     r0, n_rings - 1)
        kernel, ring = _expand(np.arange(theta.size), r0, r1 - r0 + 1)
        # (kernel, cell) pairs: the cells of that ring that its plane interval touches
        n = self.ring_cells[ring]
        width = 2 * np.pi / n
        reach = phi_reach[kernel]
        c0 = np.floor((phi[kernel] - reach) / width).astype(np.int64)
        c1 = np.floor((phi[kernel] + reach) / width).astype(np.int64)
        count = np.where(reach + width / 2 >= np.pi, n, np.minimum(n, c1 - c0 + 1))
        c0 = np.where(count == n, 0, c0)
        pair, offset = _expand(np.arange(kernel.size), np.zeros(kernel.size, np.int64), count)
        cell = self.ring_offset[ring[pair]] + np.mod(c0[pair] + offset, n[pair])
        kernel = kernel[pair]
        order = np.lexsort((kernel, cell))
        cell, kernel = cell[order], kernel[order]
        self.cell_ptr = np.concatenate([[0], np.cumsum(np.bincount(cell, minlength=self.n_cells))])
        self.cell_kernels = kernel.astype(np.int64)
        return self

    def _make_rings(self, rotation, ring_height: float):
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
        n_rings = max(2, int(np.ceil(np.pi / ring_height)))
        self.ring_edges = np.linspace(0.0, np.pi, n_rings + 1)
        mid = 0.5 * (self.ring_edges[1:] + self.ring_edges[:-1])
        height = np.pi / n_rings
        self.ring_cells = np.maximum(1, np.round(2 * np.pi * np.sin(mid) / height)).astype(int)
        self.ring_cells[[0, -1]] = 1  # polar caps
        self.ring_offset = np.concatenate([[0], np.cumsum(self.ring_cells)])
        self.n_cells = int(self.ring_offset[-1])
        return mid, height

    def _cell_geometry(self, mid: np.ndarray, height: float):
        """Centres (light frame) and bounding radii [rad] of all cells."""
        theta, phi, bound = [], [], []
        for r, n in enumerate(self.ring_cells):
            lo, hi = self.ring_edges[r], self.ring_edges[r + 1]
            width = 2 * np.pi / n
            if n == 1:
                # a polar cap: centred on its pole
                pole = 0.0 if r == 0 else np.pi
                theta.append(np.array([pole]))
                phi.append(np.array([0.0]))
                bound.append(np.array([height]))
                continue
            sin_max = 1.0 if lo <= np.pi / 2 <= hi else max(np.sin(lo), np.sin(hi))
            theta.append(np.full(n, mid[r]))
            phi.append((np.arange(n) + 0.5) * width)
            # triangle inequality: along the meridian, then along the ring
            bound.append(np.full(n, height / 2 + sin_max * width / 2))
        theta, phi, bound = map(np.concatenate, (theta, phi, bound))
        d = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta)],
                     axis=-1)
        return d @ self.rotation.T, bound

    def _build_lists(self, centres, radii, mid, height) -> None:
        cell_centres, cell_bound = self._cell_geometry(mid, height)
        from scipy.spatial import cKDTree  # ~1 s to import: only when a model is built

        tree = cKDTree(centres)
        reach = np.minimum(cell_bound + radii.max(), np.pi)
        chord = 2 * np.sin(reach / 2)
        candidates = tree.query_ball_point(cell_centres, chord)
        lists = []
        for c, cand in enumerate(candidates):
            cand = np.asarray(cand, dtype=np.int64)
            if cand.size:
                ang = np.arccos(np.clip(centres[cand] @ cell_centres[c], -1.0, 1.0))
                cand = np.sort(cand[ang <= cell_bound[c] + radii[cand] + 1e-12])
            lists.append(cand)
        self._store_lists(lists)

    def _store_lists(self, lists) -> None:
        counts = np.array([len(x) for x in lists], dtype=np.int64)
        self.cell_ptr = np.concatenate([[0], np.cumsum(counts)])
        self.cell_kernels = np.concatenate(lists) if counts.sum() else np.zeros(0, np.int64)

    @property
    def mean_list_length(self) -> float:
        """Average number of kernels listed per cell."""
        return float(self.cell_kernels.size / self.n_cells)

    def cell_of(self, directions: np.ndarray) -> np.ndarray:
        """Cell index of each light-frame unit direction (n, 3)."""
        d = np.asarray(directions, dtype=float) @ self.rotation
        theta = np.arccos(np.clip(-d[:, 2], -1.0, 1.0))
        ring = np.clip(np.searchsorted(self.ring_edges, theta, side="right") - 1,
                       0, self.ring_cells.size - 1)
        phi = np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * np.pi)
        n = self.ring_cells[ring]
        cell = np.minimum((phi * n / (2 * np.pi)).astype(np.int64), n - 1)
        return self.ring_offset[ring] + cell

    def pairs(self, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(query index, kernel index) of every kernel listed in each query's cell."""
        cell = self.cell_of(directions)
        start = self.cell_ptr[cell]
        count = self.cell_ptr[cell + 1] - start
        query = np.repeat(np.arange(cell.size), count)
        # position within each query's run: global arange minus the run's first position
        run_start = np.repeat(np.cumsum(count) - count, count)
        kernel = self.cell_kernels[np.repeat(start, count) + np.arange(query.size) - run_start]
        return query, kernel


def _expand(ids: np.ndarray, start: np.ndarray, count: np.ndarray):
    """Ragged ranges as pairs: ``(ids[i], start[i] + m)`` for m in ``range(count[i])``."""
    count = np.asarray(count, dtype=np.int64)
    rep = np.repeat(np.arange(ids.size), count)
    run_start = np.repeat(np.cumsum(count) - count, count)
    return ids[rep], start[rep] + np.arange(rep.size) - run_start
