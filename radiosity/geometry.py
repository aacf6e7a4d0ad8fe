"""Scene geometry as the numeric engine sees it: triangle meshes in world metres, Z-up.

The USD side (``usdgonio``) flattens a composed stage into a :class:`Scene` (a list of
:class:`MeshData`); everything in ``radiosity`` works on these plain numpy arrays.

Conventions
-----------
* ``points`` are world-space positions in **metres**, **Z-up** (the stage's ``metersPerUnit``,
  ``upAxis`` and transforms already applied).
* ``triangles`` are wound counter-clockwise seen from the **front** face: the geometric normal
  ``(p1 - p0) x (p2 - p0)`` points to the front (a ``leftHanded`` USD mesh is re-wound by the
  reader). A single-sided mesh receives light on its front only; a double-sided one on both faces.
* Each triangle remembers its source polygon (``face_of_triangle``) and, optionally, which
  face-vertex *corner* of the source mesh each of its three vertices came from
  (``corner_of_triangle``, indices into the source ``faceVertexIndices``): lightmap UVs are
  authored per corner (faceVarying) on the user's own mesh, whose topology is never changed.
* Degenerate triangles (zero area: collinear or repeated vertices) are kept, so indices stay
  aligned with the source, but they are flagged (:attr:`MeshData.degenerate`) and receive nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

__all__ = ["MeshData", "Scene", "ConcatenatedScene", "triangle_normals", "triangle_areas",
           "grid_mesh", "box_mesh", "merge_meshes",
           "degenerate_triangles", "tangent_frame"]

#: A triangle is degenerate when twice its area is below this fraction of its longest edge
#: squared (a sliver thinner than 1e-10 x its length, or a zero-length triangle).
DEGENERATE_RELATIVE_AREA = 1e-10


def _cross(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    t = np.asarray(triangles, dtype=np.int64)
    if len(t) == 0:
        return np.zeros((0, 3))
    a, b, c = p[t[:, 0]], p[t[:, 1]], p[t[:, 2]]
    return np.cross(b - a, c - a)


def triangle_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit geometric (front) normals ``(m, 3)``; degenerate triangles get ``(0, 0, 0)``."""
    cr = _cross(points, triangles)
    length = np.linalg.norm(cr, axis=1)
    out = np.zeros_like(cr)
    ok = length > 0
    out[ok] = cr[ok] / length[ok, None]
    return out


def tangent_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t1, t2)`` (k, 3): unit tangents completing each unit normal ``n`` (k, 3) to a
    right-handed orthonormal frame ``(t1, t2, n)``; ``t1`` is ``n`` crossed with x (or y where
    ``n`` is within ~26 degrees of x), so the frame is a fixed function of ``n``."""
    t1 = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    return t1, np.cross(n, t1)


def triangle_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Triangle areas ``(m,)`` [m^2 when points are in metres]."""
    return 0.5 * np.linalg.norm(_cross(points, triangles), axis=1)


def degenerate_triangles(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Boolean ``(m,)``: zero-area triangles (see :data:`DEGENERATE_RELATIVE_AREA`)."""
    p = np.asarray(points, dtype=float)
    t = np.asarray(triangles, dtype=np.int64)
    if len(t) == 0:
        return np.zeros(0, dtype=bool)
    a, b, c = p[t[:, 0]], p[t[:, 1]], p[t[:, 2]]
    longest2 = np.max(np.stack([((b - a) ** 2).sum(1), ((c - b) ** 2).sum(1),
                                ((a - c) ** 2).sum(1)]), axis=0)
    twice_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    return ~(twice_area > DEGENERATE_RELATIVE_AREA * longest2) | ~np.isfinite(twice_area)


@dataclass(eq=False)
class MeshData:
    """One receiving/occluding triangle mesh in world metres, Z-up.

    Attributes
    ----------
    name : identifier (e.g. the USD prim path); used in messages and for light linking.
    points : (n, 3) float64 world positions [m].
    triangles : (m, 3) int64 indices into ``points``, CCW seen from the front.
    face_of_triangle : (m,) int64 index of the source polygon face of each triangle.
    reflectance : (m,) float in [0, 1], diffuse reflectance per triangle (a scalar broadcasts).
    double_sided : True if both faces receive (and reflect) light.
    corner_of_triangle : (m, 3) int64 or None; source face-vertex corner of each triangle vertex
        (index into the source ``faceVertexIndices``). ``None`` means the source mesh *is* these
        triangles: corner ``3 * i + j`` is vertex ``j`` of triangle ``i``.
    n_corners : number of face-vertex corners of the source mesh (``len(faceVertexIndices)``);
        defaults to ``3 * m`` when ``corner_of_triangle`` is None, else to its max + 1.
    metadata : free-form dict carried along (the USD side stores what it needs to write back).
    """

    name: str
    points: np.ndarray
    triangles: np.ndarray
    face_of_triangle: np.ndarray | None = None
    reflectance: np.ndarray | float = 0.5
    double_sided: bool = False
    corner_of_triangle: np.ndarray | None = None
    n_corners: int | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.points = np.ascontiguousarray(np.asarray(self.points, dtype=np.float64).reshape(-1, 3))
        tri = np.asarray(self.triangles)
        if tri.size and not np.issubdtype(tri.dtype, np.integer):
            raise ValueError(f"mesh {self.name!r}: triangle indices must be integers, got {tri.dtype}")
        self.triangles = np.ascontiguousarray(tri.astype(np.int64).reshape(-1, 3))
        m, n = len(self.triangles), len(self.points)
        if not np.all(np.isfinite(self.points)):
            bad = int(np.flatnonzero(~np.isfinite(self.points).all(axis=1))[0])
            raise ValueError(f"mesh {self.name!r}: point {bad} is not finite")
        if m and (self.triangles.min() < 0 or self.triangles.max() >= n):
            bad = int(np.flatnonzero((self.triangles < 0).any(1) | (self.triangles >= n).any(1))[0])
            raise ValueError(f"mesh {self.name!r}: triangle {bad} indexes a point outside 0..{n - 1}")
        if self.face_of_triangle is None:
            self.face_of_triangle = np.arange(m, dtype=np.int64)
        self.face_of_triangle = np.asarray(self.face_of_triangle, dtype=np.int64).reshape(-1)
        if len(self.face_of_triangle) != m:
            raise ValueError(f"mesh {self.name!r}: face_of_triangle has {len(self.face_of_triangle)}"
                             f" entries for {m} triangles")
        refl = np.broadcast_to(np.asarray(self.reflectance, dtype=np.float64), (m,)).copy()
        if m and (not np.all(np.isfinite(refl)) or refl.min() < 0 or refl.max() > 1):
            raise ValueError(f"mesh {self.name!r}: reflectance must lie in [0, 1]")
        self.reflectance = refl
        self.double_sided = bool(self.double_sided)
        if self.corner_of_triangle is None:
            if self.n_corners is None:
                self.n_corners = 3 * m
        else:
            c = np.asarray(self.corner_of_triangle, dtype=np.int64).reshape(-1, 3)
            if len(c) != m:
                raise ValueError(f"mesh {self.name!r}: corner_of_triangle has {len(c)} rows for"
                                 f" {m} triangles")
            if self.n_corners is None:
                self.n_corners = int(c.max()) + 1 if m else 0
            if m and (c.min() < 0 or c.max() >= self.n_corners):
                raise ValueError(f"mesh {self.name!r}: corner_of_triangle outside 0..{self.n_corners - 1}")
            self.corner_of_triangle = c
        self.n_corners = int(self.n_corners)

    # -- derived quantities (computed on demand; meshes are small enough)
    @property
    def corners(self) -> np.ndarray:
        """(m, 3) source face-vertex corner of each triangle vertex (see class doc)."""
        if self.corner_of_triangle is not None:
            return self.corner_of_triangle
        return np.arange(3 * len(self.triangles), dtype=np.int64).reshape(-1, 3)

    @property
    def normals(self) -> np.ndarray:
        """(m, 3) unit front normals (zero for degenerate triangles)."""
        return triangle_normals(self.points, self.triangles)

    @property
    def areas(self) -> np.ndarray:
        """(m,) triangle areas [m^2]."""
        return triangle_areas(self.points, self.triangles)

    @property
    def degenerate(self) -> np.ndarray:
        """(m,) bool: zero-area triangles, kept for index alignment but never lit."""
        return degenerate_triangles(self.points, self.triangles)

    @property
    def area(self) -> float:
        """Total surface area [m^2] (one side)."""
        return float(self.areas.sum())

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo (3,), hi (3,)) axis-aligned bounds [m] of the points used by triangles."""
        used = self.points[np.unique(self.triangles)] if len(self.triangles) else self.points
        if len(used) == 0:
            return np.zeros(3), np.zeros(3)
        return used.min(axis=0), used.max(axis=0)


class ConcatenatedScene(NamedTuple):
    """All meshes of a :class:`Scene` merged into one indexed triangle set."""

    points: np.ndarray            #: (N, 3) float64 [m]
    triangles: np.ndarray         #: (M, 3) int64 into ``points``
    mesh_of_triangle: np.ndarray  #: (M,) int64 index of the mesh in the scene
    triangle_offsets: np.ndarray  #: (len(scene) + 1,) first global triangle of each mesh
    point_offsets: np.ndarray     #: (len(scene) + 1,) first global point of each mesh
    reflectance: np.ndarray       #: (M,) float
    double_sided: np.ndarray      #: (M,) bool


class Scene(list):
    """A list of :class:`MeshData` (world metres, Z-up)."""

    def concatenated(self) -> ConcatenatedScene:
        """Merge the meshes; triangle ``t`` of mesh ``i`` becomes ``triangle_offsets[i] + t``."""
        npts = np.array([len(m.points) for m in self], dtype=np.int64)
        ntri = np.array([len(m.triangles) for m in self], dtype=np.int64)
        poff = np.concatenate([[0], np.cumsum(npts)]).astype(np.int64)
        toff = np.concatenate([[0], np.cumsum(ntri)]).astype(np.int64)
        if len(self) == 0:
            return ConcatenatedScene(np.zeros((0, 3)), np.zeros((0, 3), np.int64),
                                     np.zeros(0, np.int64), toff, poff, np.zeros(0), np.zeros(0, bool))
        points = np.concatenate([m.points for m in self])
        triangles = np.concatenate([m.triangles + poff[i] for i, m in enumerate(self)])
        mesh_id = np.repeat(np.arange(len(self), dtype=np.int64), ntri)
        refl = np.concatenate([m.reflectance for m in self])
        ds = np.repeat(np.array([m.double_sided for m in self], dtype=bool), ntri)
        return ConcatenatedScene(points, triangles, mesh_id, toff, poff, refl, ds)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo (3,), hi (3,)) bounds of all meshes [m]; zeros for an empty scene."""
        bs = [m.bounds() for m in self if len(m.triangles)]
        if not bs:
            return np.zeros(3), np.zeros(3)
        return np.min([b[0] for b in bs], axis=0), np.max([b[1] for b in bs], axis=0)

    def size(self) -> np.ndarray:
        """(3,) extent ``hi - lo`` of the bounds [m]."""
        lo, hi = self.bounds()
        return hi - lo

    def diagonal(self) -> float:
        """Length of the bounding-box diagonal [m]."""
        return float(np.linalg.norm(self.size()))

    @property
    def n_triangles(self) -> int:
        return int(sum(len(m.triangles) for m in self))


# ---------------------------------------------------------------- simple shapes (tests, benches)
def grid_mesh(name: str, origin, edge_u, edge_v, n_u: int = 1, n_v: int = 1, *,
              reflectance: float = 0.5, double_sided: bool = False) -> MeshData:
    """A planar parallelogram ``origin + s edge_u + t edge_v`` (s, t in [0, 1]) of ``n_u x n_v``
    quads, each split in two triangles; front normal ``edge_u x edge_v``. Each quad is one source
    polygon (4 corners), so ``corner_of_triangle`` maps into ``4 n_u n_v`` corners."""
    o, eu, ev = (np.asarray(a, dtype=float) for a in (origin, edge_u, edge_v))
    s = np.linspace(0.0, 1.0, n_u + 1)
    t = np.linspace(0.0, 1.0, n_v + 1)
    S, T = np.meshgrid(s, t, indexing="ij")
    pts = o + S.reshape(-1, 1) * eu + T.reshape(-1, 1) * ev
    idx = np.arange((n_u + 1) * (n_v + 1)).reshape(n_u + 1, n_v + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    nq = len(a)
    tris = np.empty((2 * nq, 3), np.int64)
    tris[0::2] = np.stack([a, b, c], 1)
    tris[1::2] = np.stack([a, c, d], 1)
    q = np.arange(nq)
    corners = np.empty((2 * nq, 3), np.int64)
    corners[0::2] = np.stack([4 * q, 4 * q + 1, 4 * q + 2], 1)
    corners[1::2] = np.stack([4 * q, 4 * q + 2, 4 * q + 3], 1)
    return MeshData(name, pts, tris, np.repeat(q, 2), reflectance, double_sided, corners, 4 * nq)


def merge_meshes(name: str, parts: Sequence[MeshData]) -> MeshData:
    """One mesh made of several (their polygons and corners renumbered in order)."""
    pts, tris, faces, corners = [], [], [], []
    po = fo = co = 0
    for m in parts:
        pts.append(m.points)
        tris.append(m.triangles + po)
        faces.append(m.face_of_triangle + fo)
        corners.append(m.corners + co)
        po += len(m.points)
        fo += int(m.face_of_triangle.max()) + 1 if len(m.face_of_triangle) else 0
        co += m.n_corners
    return MeshData(name, np.concatenate(pts), np.concatenate(tris), np.concatenate(faces),
                    np.concatenate([m.reflectance for m in parts]), parts[0].double_sided,
                    np.concatenate(corners), co)


def box_mesh(name: str, lo, hi, n: int = 1, *, inward: bool = False, reflectance: float = 0.5,
             double_sided: bool = False) -> MeshData:
    """An axis-aligned box of 6 faces (each ``n x n`` quads); normals point out (in if ``inward``)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dx, dy, dz = np.diag(hi - lo)
    faces = [  # (origin, edge_u, edge_v) with edge_u x edge_v pointing outward
        (lo, dy, dx), (lo + dz, dx, dy),          # bottom (-Z), top (+Z)
        (lo, dx, dz), (lo + dy, dz, dx),          # front (-Y), back (+Y)
        (lo, dz, dy), (lo + dx, dy, dz),          # left (-X), right (+X)
    ]
    parts = []
    for o, eu, ev in faces:
        if inward:
            eu, ev = ev, eu
        parts.append(grid_mesh(name, o, eu, ev, n, n, reflectance=reflectance))
    m = merge_meshes(name, parts)
    m.double_sided = bool(double_sided)
    return m
