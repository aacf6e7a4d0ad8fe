"""Polygon meshes to triangles, keeping each triangle's source face and face-vertex corners.

USD polygons (``faceVertexCounts`` / ``faceVertexIndices``) are split into ``count - 2``
triangles. Convex polygons (all triangles and most quads) are fanned from their first corner,
vectorised; a polygon with a reflex corner is ear-clipped in its own plane (a plain loop, run
only on those faces). The winding of the source is kept: a counter-clockwise polygon gives
counter-clockwise triangles. Faces with fewer than 3 corners give no triangle.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Triangulation", "triangulate", "face_starts"]


class Triangulation(NamedTuple):
    """Triangles of a polygon mesh.

    corners : (t, 3) int64 face-vertex corner (index into ``faceVertexIndices``) of each vertex.
    face_of_triangle : (t,) int64 source face of each triangle.
    n_reflex_faces : how many faces were non-convex (ear-clipped).
    """

    corners: np.ndarray
    face_of_triangle: np.ndarray
    n_reflex_faces: int


def face_starts(counts: np.ndarray) -> np.ndarray:
    """(f,) index of each face's first corner in ``faceVertexIndices``."""
    counts = np.asarray(counts, dtype=np.int64)
    return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if len(counts) else \
        np.zeros(0, np.int64)


def triangulate(counts: np.ndarray, indices: np.ndarray, points: np.ndarray) -> Triangulation:
    """Triangulate a polygon mesh (topology already validated: ``counts.sum() == len(indices)``,
    indices within ``points``). ``points`` (n, 3) in any frame (convexity is affine-invariant)."""
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    points = np.asarray(points, dtype=np.float64)
    starts = face_starts(counts)
    n_tri = np.maximum(counts - 2, 0)
    total = int(n_tri.sum())
    face = np.repeat(np.arange(len(counts), dtype=np.int64), n_tri)
    first_tri = np.concatenate([[0], np.cumsum(n_tri)[:-1]]).astype(np.int64) if len(counts) else \
        np.zeros(0, np.int64)
    k = np.arange(total, dtype=np.int64) - first_tri[face] + 1
    s = starts[face]
    corners = np.stack([s, s + k, s + k + 1], axis=1) if total else np.zeros((0, 3), np.int64)

    reflex_faces = _non_convex_faces(counts, indices, points, starts)
    for f in reflex_faces.tolist():
        c = int(counts[f])
        local = _ear_clip(points[indices[starts[f]:starts[f] + c]])
        corners[first_tri[f]:first_tri[f] + c - 2] = local + starts[f]
    return Triangulation(corners, face, int(len(reflex_faces)))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (faster than np.cross for large n)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _non_convex_faces(counts, indices, points, starts) -> np.ndarray:
    """Faces of 4+ corners with a reflex corner (relative to the face's Newell normal)."""
    big = np.flatnonzero(counts >= 4)
    if len(big) == 0:
        return big
    c = counts[big]
    total = int(c.sum())
    offsets = np.concatenate([[0], np.cumsum(c)[:-1]]).astype(np.int64)  # per big face
    pos = np.arange(total, dtype=np.int64) - np.repeat(offsets, c)      # corner within face
    local_start = np.repeat(starts[big], c)
    cc = np.repeat(c, c)
    corner = local_start + pos
    nxt = local_start + (pos + 1) % cc
    prv = local_start + (pos - 1) % cc
    p, pn, pp = points[indices[corner]], points[indices[nxt]], points[indices[prv]]
    newell = np.add.reduceat(_cross(p, pn), offsets, axis=0)
    e_in, e_out = p - pp, pn - p
    turn = _cross(e_in, e_out)
    scale = np.sqrt(np.einsum("ij,ij->i", e_in, e_in) * np.einsum("ij,ij->i", e_out, e_out))
    nlen = np.linalg.norm(newell, axis=1)
    unit = newell / np.where(nlen > 0, nlen, 1.0)[:, None]
    reflex = np.einsum("ij,ij->i", turn, unit[np.repeat(np.arange(len(big)), c)]) < -1e-9 * scale
    bad = np.add.reduceat(reflex.astype(np.int64), offsets) > 0
    return big[bad]


def _ear_clip(poly: np.ndarray) -> np.ndarray:
    """Ear-clip one polygon ``(c, 3)``; returns ``(c - 2, 3)`` local corner indices, wound as the
    polygon (counter-clockwise about its Newell normal)."""
    c = len(poly)
    normal = np.cross(poly, np.roll(poly, -1, axis=0)).sum(axis=0)
    length = np.linalg.norm(normal)
    if length == 0:
        return np.stack([np.zeros(c - 2, int), np.arange(1, c - 1), np.arange(2, c)], axis=1)
    normal /= length
    helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
    u = np.cross(helper, normal)
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    xy = np.stack([poly @ u, poly @ v], axis=1)  # CCW in (u, v) since u x v = normal

    def cross2(a, b, q):
        return (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0])

    remaining = list(range(c))
    out: list[tuple[int, int, int]] = []
    guard = 0
    while len(remaining) > 3 and guard < 4 * c * c:
        guard += 1
        m = len(remaining)
        found = False
        for i in range(m):
            a, b, d = remaining[i - 1], remaining[i], remaining[(i + 1) % m]
            if cross2(xy[a], xy[b], xy[d]) <= 0:
                continue  # reflex or flat corner: not an ear
            inside = False
            for q in remaining:
                if q in (a, b, d):
                    continue
                if (cross2(xy[a], xy[b], xy[q]) >= 0 and cross2(xy[b], xy[d], xy[q]) >= 0
                        and cross2(xy[d], xy[a], xy[q]) >= 0):
                    inside = True
                    break
            if not inside:
                out.append((a, b, d))
                remaining.pop(i)
                found = True
                break
        if not found:  # degenerate (self-intersecting) polygon: fan the rest
            break
    for i in range(1, len(remaining) - 1):
        out.append((remaining[0], remaining[i], remaining[i + 1]))
    return np.asarray(out, dtype=np.int64).reshape(-1, 3)
