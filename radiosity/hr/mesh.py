"""The solver mesh: the scene's triangles remeshed by pymeshlab into well-shaped root patches.

Steps (research/libs.md §3):

1. **Simplify first** (:func:`simplify_scene`): a mesh with far more triangles than its area
   needs at the target edge (more than 2 x 4 x area / patch area, and more than 1000) is
   welded and collapsed by pymeshlab's quadric edge collapse to ~4x what it needs (at least
   :data:`SIMPLIFY_FLOOR` faces), on its own, material ids in face quality; copies of one
   prototype (same topology and reflectances, points related by an affine map: instances)
   share one collapse. The solver needs 10^3-10^5 patches, not the input's 10^6 triangles, and
   nothing after this step sees the input's size. The budget is global: when those floors
   would overrun it (hundreds of props, each far smaller than a patch: ``bench/assets``
   dirty_1e6 kept 55 313 root patches for a budget of 1000), the floor drops to
   :data:`SMALL_FLOOR` and each small mesh is collapsed on to the coarsest shape that,
   inflated to its area, stays within the remesher's tolerance of it (:func:`_simplify`):
   7461 root patches there, 98.9 % of the area (meshes larger than about a patch keep the floor).
2. Merge all meshes into one MeshSet (so touching objects share vertices and no T-junctions
   survive between them), carry a *material id* in face quality (the only per-face attribute
   that survives remeshing), clean (duplicate vertices, ``merge_close_vertices`` at a
   scale-aware threshold, duplicate and null faces, non-manifold edges: :func:`_weld`).
3. Split every edge longer than 4/3 of the target by midpoint subdivision as often as the
   longest needs (each remeshing iteration splits an edge at most once, so without it a 10 m
   wall of two triangles stayed at 1.25 m edges after 3 iterations whatever the budget: ~500
   room patches where 26 k were asked, ``bench/scaling``), then isotropic explicit remeshing at
   an absolute target edge length with creases (``featuredeg``) and open borders kept, passing
   **every** filter parameter explicitly (pymeshlab remembers omitted ones across calls).

A well-shaped input the budget can hold cut into similar triangles (a room of a few big
quads, an already fine patch set) skips all of this: each triangle is cut exactly on its own
barycentric grid, as finely as the budget allows (:func:`_subdivision`; neighbours cut
differently meet at T-junctions, which the solver's triangle soup does not mind), and pymeshlab
is not imported.

No step is a global repair whose cost can explode: welding is a grid, duplicate faces and
non-manifold edges are sorts (pymeshlab's "Split Vertices" raised std::bad_alloc on an
800 k-triangle asset). The budget is approximate: curved input keeps edges shorter than the
target where the remesher's surface-distance check (``maxsurfdist``, 5 % of the target)
forbids coarsening. A material is the triple (front reflectance, back reflectance,
double_sided).

Cleaning must not delete surfaces that reflect light (the occluders of texels and sensors keep
every input triangle, so a face dropped here still blocks light but absorbs it all):

* duplicate faces are merged here, not by pymeshlab's ``remove_duplicate_faces`` (it compares
  vertex *sets*): the same winding twice is one face; two opposite windings on the same vertices
  (a zero-thickness wall modelled as two single-sided faces) become one double-sided face whose
  back keeps the other face's reflectance;
* non-manifold edges (a partition standing on a floor's grid line, a fan of fins) are repaired by
  detaching every face beyond the two largest on the edge (:func:`detach_non_manifold`), never
  by removing faces. Only in a mesh being simplified are specks below 1e-3 of its mean face
  area (needles of no light) dropped.

Subdivision surfaces (``subdivisionScheme`` not ``none``) arrive as their control cage
(``usdgonio.stage``); the solver remeshes the cage like any mesh, no refinement.

The target edge length derives from the scene: ``sqrt(4 A / (sqrt(3) N))`` for a budget of N
root patches over the total area A (equilateral triangles), so the solver's cost does not follow
the input's triangle count; the hierarchy refines further where light asks for it.
Double-sided surfaces become two one-sided root patches (the second with flipped winding).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import triangle_areas

__all__ = ["SolverMesh", "build_solver_mesh", "build_bytes", "scene_arrays", "decimate"]


@dataclass(eq=False)
class SolverMesh:
    """One-sided root patches: ``tri (k, 3, 3)`` [m] CCW from the front, ``rho (k,)``, and
    ``material (k,)`` (index into the unique (front reflectance, back reflectance, double_sided)
    triples), ``flipped (k,)``
    True for the back copy of a double-sided triangle."""

    tri: np.ndarray
    rho: np.ndarray
    material: np.ndarray
    flipped: np.ndarray
    target_length: float

    def __len__(self) -> int:
        return len(self.tri)


def scene_arrays(scene):
    """(points (n,3), triangles (m,3), reflectance (m,), double_sided (m,)) of a Scene, a
    ConcatenatedScene, or anything with those attributes (world metres)."""
    if hasattr(scene, "concatenated"):
        scene = scene.concatenated()
    pts = np.asarray(scene.points, float).reshape(-1, 3)
    tri = np.asarray(scene.triangles, np.int64).reshape(-1, 3)
    refl = np.broadcast_to(np.asarray(scene.reflectance, float), (len(tri),))
    ds = np.broadcast_to(np.asarray(getattr(scene, "double_sided", False), bool), (len(tri),))
    return pts, tri, refl, ds


def _clean_triangles(pts, tri):
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    cr = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest = np.sqrt(np.max(np.stack([((b - a) ** 2).sum(1), ((c - b) ** 2).sum(1),
                                       ((a - c) ** 2).sum(1)]), axis=0))
    return (cr > 1e-10 * longest ** 2) & np.isfinite(cr)


def _merge_duplicate_faces(tri, mat_of_tri, mats):
    """Merge faces on the same three vertices (module doc): ``(tri, mats, mat_of_tri)``.

    ``tri`` (m, 3) welded vertex indices, ``mat_of_tri`` (m,) into ``mats`` (k, 3) rows
    (front rho, back rho, double_sided). Faces with a repeated vertex are dropped (null faces).
    The first face (input order) of each vertex set is kept; if a face of the opposite winding
    shares its vertices, the kept face becomes double-sided with that face's reflectance behind.
    """
    t = np.asarray(tri, np.int64).reshape(-1, 3)
    mat_of_tri = np.asarray(mat_of_tri, np.int64).reshape(-1)
    ok = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 2] != t[:, 0])
    t, mat_of_tri = t[ok], mat_of_tri[ok]
    if len(t) == 0:
        return t, mats, mat_of_tri
    i = np.arange(len(t))
    r = np.argmin(t, axis=1)
    rot = np.stack([t[i, r], t[i, (r + 1) % 3], t[i, (r + 2) % 3]], 1)   # winding kept
    flip = rot[:, 1] > rot[:, 2]
    key = np.where(flip[:, None], rot[:, [0, 2, 1]], rot)                # the vertex set
    _, grp = np.unique(_row_keys(key, int(t.max()) + 1), return_inverse=True)
    grp = grp.reshape(-1)
    n_grp = int(grp.max()) + 1
    kept = np.full(n_grp, len(t))
    np.minimum.at(kept, grp, i)                                           # first face of each set
    opposite = flip != flip[kept[grp]]
    back = np.full(n_grp, len(t))
    np.minimum.at(back, grp[opposite], i[opposite])                      # first opposite face
    keep = kept
    rows = mats[mat_of_tri[keep]].copy()
    has = back < len(t)
    if has.any():
        rows[has, 1] = mats[mat_of_tri[back[has]], 0]
        rows[has, 2] = 1.0
    new_mats, new_mat = np.unique(rows, axis=0, return_inverse=True)
    return t[keep], new_mats, new_mat.reshape(-1)


def _row_keys(rows: np.ndarray, n: int) -> np.ndarray:
    """One sortable key per row of small non-negative ints (< ``n``): a single int64 when
    ``n ** k`` fits (a plain sort, ~10x faster than ``np.unique(axis=0)``), else a void view."""
    rows = np.ascontiguousarray(rows, np.int64)
    k = rows.shape[1]
    if float(max(n, 1)) ** k < 2.0 ** 62:
        key = np.zeros(len(rows), np.int64)
        for j in range(k):
            key = key * max(n, 1) + rows[:, j]
        return key
    return rows.view(np.dtype((np.void, rows.dtype.itemsize * k))).ravel()


def detach_non_manifold(pts, tri):
    """``(points, triangles)`` made edge-manifold without removing a face: on an edge shared
    by three or more faces the two largest stay joined and every other one (a fin, a needle,
    a partition standing on a floor's grid line) gets its own copies of its vertices, an
    open piece of its own. The cost is one sort of the edges."""
    t = np.asarray(tri, np.int64).reshape(-1, 3)
    p = np.asarray(pts, float).reshape(-1, 3)
    m = len(t)
    if m == 0:
        return p, t
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    key = _row_keys(e, len(p))
    face = np.tile(np.arange(m), 3)
    area = np.tile(triangle_areas(p, t), 3)
    order = np.lexsort((-area, key))                    # by edge, largest face first
    ks = key[order]
    start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    rank = np.arange(len(ks)) - np.repeat(start, np.diff(np.r_[start, len(ks)]))
    bad = np.zeros(m, bool)
    bad[face[order][rank >= 2]] = True
    if not bad.any():
        return p, t
    k = int(bad.sum())
    t = t.copy()
    p = np.concatenate([p, p[t[bad]].reshape(-1, 3)])
    t[bad] = len(p) - 3 * k + np.arange(3 * k).reshape(k, 3)
    return p, t


#: A mesh is simplified first when it has more than twice :data:`SIMPLIFY_OVER` times the
#: triangles its area needs at the target edge (and more than twice :data:`SIMPLIFY_FLOOR`).
SIMPLIFY_OVER = 4
SIMPLIFY_FLOOR = 500
#: The floor when the meshes' floors would overrun the budget (:func:`simplify_scene`). There
#: a mesh needing fewer faces than it (a prop far smaller than a patch) is collapsed further,
#: halving its faces down to :data:`LEAST_FACES`, while its shape (inflated to its area) stays
#: within :data:`SHAPE_DEVIATION` of the target edge of it both ways (root mean square: the
#: remesher's own surface-distance tolerance) and within :data:`SHAPE_REACH` times that
#: anywhere (``deviation.DEVIATION_REACH``, the largest deviation the final gather
#: compensates), and inflating it within that distance restores its area to
#: :data:`SHAPE_AREA_TOL` (:func:`_simplify`); distances sampled at ~:data:`SHAPE_SAMPLES` points
#: each way.
SMALL_FLOOR = 64
#: A mesh counts as small when its diagonal is under this many target edges.
SMALL_SIZE = 2.0
LEAST_FACES = 8
SHAPE_DEVIATION = 0.05
SHAPE_REACH = 2.0
SHAPE_AREA_TOL = 0.01
SHAPE_SAMPLES = 2000
#: Faces of a simplified mesh below this fraction of its mean face area are dropped first
#: (at most this fraction of its area).
SPECK = 1e-3


def _instance_transform(proto: np.ndarray, pts: np.ndarray) -> np.ndarray | None:
    """(4, 3) affine map ``[p, 1] @ M`` taking the prototype's points onto ``pts``, or None if
    no affine map does (within 1e-7 of their extent)."""
    if proto.shape != pts.shape or len(pts) < 4:
        return None
    xh = np.concatenate([proto, np.ones((len(proto), 1))], axis=1)
    M, *_ = np.linalg.lstsq(xh, pts, rcond=None)
    ext = float(np.ptp(pts, axis=0).max()) if len(pts) else 0.0
    return M if float(np.abs(xh @ M - pts).max()) <= 1e-7 * max(ext, 1e-12) else None


def _weld(pts, tri, face_mat, mats):
    """Weld coincident vertices (pymeshlab, a scale-aware threshold), merge duplicate faces
    (:func:`_merge_duplicate_faces`), drop null faces, detach non-manifold edges: ``(points,
    triangles, mats, face_mat)`` -- every step linear or a sort."""
    import pymeshlab

    diag = float(np.linalg.norm(np.ptp(pts[tri].reshape(-1, 3), axis=0)))
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=pts, face_matrix=tri.astype(np.int32),
                               f_scalar_array=face_mat.astype(float)))
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_merge_close_vertices(threshold=pymeshlab.PureValue(1e-7 * diag))
    m = ms.current_mesh()
    m.compact()
    q = np.clip(np.rint(m.face_scalar_array()).astype(np.int64), 0, len(mats) - 1)
    t, mats, q = _merge_duplicate_faces(m.face_matrix(), q, mats)
    v, t = detach_non_manifold(m.vertex_matrix(), t)
    return v, t, mats, q


def _collapse(ms, target_faces: int) -> None:
    """pymeshlab's quadric edge collapse of the current mesh of ``ms`` to ``target_faces``,
    every filter parameter passed (pymeshlab remembers omitted ones across calls)."""
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(target_faces), targetperc=0.0, qualitythr=0.3, preserveboundary=False,
        boundaryweight=1.0, preservenormal=True, preservetopology=False, optimalplacement=True,
        planarquadric=True, planarweight=0.001, qualityweight=False, autoclean=True,
        selected=False)


def _area(v: np.ndarray, t: np.ndarray) -> float:
    return float(triangle_areas(v, t).sum())


def _inflate(v: np.ndarray, t: np.ndarray, area: float, reach: float) -> np.ndarray:
    """``v`` moved along the vertex normals (area-weighted face normals) by the one offset in
    ``[-reach, reach]`` [m] that gives the triangles ``t`` the ``area`` [m^2] (bisection; the
    nearest end when none does): a coarse shape's chords lie inside a curved surface, and
    inflated they stand on both sides of it with its area."""
    w = v[t]
    cr = np.cross(w[:, 1] - w[:, 0], w[:, 2] - w[:, 0])
    nv = np.zeros_like(v)
    for j in range(3):
        np.add.at(nv, t[:, j], cr)
    nv /= np.maximum(np.linalg.norm(nv, axis=1), 1e-300)[:, None]
    now = _area(v, t)
    up, down = _area(v + reach * nv, t), _area(v - reach * nv, t)
    if max(abs(up - now), abs(down - now)) <= 1e-9 * max(now, 1e-300):
        return v    # flat (a poster, a rug): moving it changes no area, only where it stands
    # the smallest offset that restores the area: from 0 toward the side that brings it
    lo, hi = (0.0, float(reach)) if now < area else (-float(reach), 0.0)
    if up < area and now < area:
        return v + hi * nv
    if down > area and now > area:
        return v + lo * nv
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if _area(v + mid * nv, t) < area:
            lo = mid
        else:
            hi = mid
    return v + 0.5 * (lo + hi) * nv


def shape_distance(ms, ref: int, v: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """(RMS, max) [m] of the two-way distance between mesh ``ref`` of the pymeshlab MeshSet
    ``ms`` and the mesh ``(v, t)``: from ``ref``'s vertices and edges to it, and from points of a
    fixed barycentric lattice on its faces (at most :data:`SHAPE_SAMPLES`) to ``ref``. No
    random face sampling: pymeshlab's comes from an unseeded generator, so the same collapse
    was judged differently by earlier calls in the process."""
    import pymeshlab

    far = pymeshlab.PureValue(1e300)
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=t.astype(np.int32)))
    k = ms.current_mesh_id()
    order = max(1, int(np.sqrt(2 * SHAPE_SAMPLES / max(len(t), 1))) - 1)
    i, j = np.meshgrid(np.arange(order + 1), np.arange(order + 1), indexing="ij")
    keep = i + j <= order
    bary = np.stack([i[keep], j[keep], order - i[keep] - j[keep]], 1) / order
    cloud = np.einsum("qj,kjc->kqc", bary, v[t]).reshape(-1, 3)
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=cloud))
    c = ms.current_mesh_id()
    d = [ms.get_hausdorff_distance(sampledmesh=ref, targetmesh=k, samplevert=True,
                                   sampleedge=True, sampleface=False, samplenum=SHAPE_SAMPLES,
                                   maxdist=far),
         ms.get_hausdorff_distance(sampledmesh=c, targetmesh=ref, samplevert=True,
                                   sampleedge=False, sampleface=False, maxdist=far)]
    for m in (c, k):
        ms.set_current_mesh(m)
        ms.delete_current_mesh()
    n = [x["n_samples"] for x in d]
    rms = float(np.sqrt(sum(x["RMS"] ** 2 * w for x, w in zip(d, n)) / max(sum(n), 1)))
    return rms, float(max(x["max"] for x in d))


def _simplify(pts, tri, face_mat, mats, target_faces: int, least_faces: int | None = None,
              max_deviation: float = 0.0):
    """Quadric edge collapse of one mesh to about ``target_faces`` (pymeshlab), material ids
    (rows of ``mats``) carried in face quality: ``(points, triangles, mats, face_mat)``. The
    mesh is welded first (:func:`_weld`), so the collapse's cost stays linear.

    With ``least_faces`` below ``target_faces`` (a prop far smaller than a patch) the collapse
    goes on, halving the face count down to ``least_faces``, for as long as the coarse shape --
    inflated to the welded mesh's area (:func:`_inflate`), so that the object reflects and
    absorbs on the area it has -- stays within ``max_deviation`` [m] of the welded mesh both
    ways (root mean square of pymeshlab's sampled Hausdorff distances; their maximum within
    :data:`SHAPE_REACH` times it: a dropped fin of dirt sticks out of any coarse shape) and
    the inflation within that reach restores the area (to :data:`SHAPE_AREA_TOL`)."""
    import pymeshlab

    v, t, mats, q = _weld(pts, tri, face_mat, mats)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=t.astype(np.int32),
                               f_scalar_array=q.astype(float)))
    ladder = least_faces is not None and least_faces < target_faces
    if ladder:   # mesh 0 stays the welded reference, mesh 1 is collapsed
        ref = _area(v, t)
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=t.astype(np.int32),
                                   f_scalar_array=q.astype(float)))
    work = ms.current_mesh_id()

    def current():
        m = ms.current_mesh()
        m.compact()
        qq = np.clip(np.rint(m.face_scalar_array()).astype(np.int64), 0, len(mats) - 1)
        vv, tt = m.vertex_matrix(), m.face_matrix().astype(np.int64)
        if ladder and len(tt):
            vv = _inflate(vv, tt, ref, max_deviation)
        return vv, tt, mats, qq

    def close(vv, tt) -> bool:
        rms, top = shape_distance(ms, 0, vv, tt)
        ms.set_current_mesh(work)
        return rms <= max_deviation and top <= SHAPE_REACH * max_deviation

    _collapse(ms, target_faces)
    best = current()
    n = len(best[1])
    while ladder and n // 2 >= least_faces:
        n //= 2
        _collapse(ms, n)
        cand = current()
        if (len(cand[1]) == 0 or abs(_area(cand[0], cand[1]) / ref - 1) > SHAPE_AREA_TOL
                or not close(cand[0], cand[1])):
            break
        best = cand
    return best


def decimate(pts, tri, target_faces: int, cell: float | None = None):
    """``(points, triangles)`` of one mesh collapsed to about ``target_faces`` by quadric edge
    collapse (one material): the proxy a dense mesh's lightmap atlas is charted on
    (:mod:`radiosity.atlas`). Without ``cell`` the mesh is welded first (:func:`_weld`); with
    ``cell`` [m] it is first clustered on a grid of that spacing instead (pymeshlab's vertex
    clustering, linear: a 312 k-triangle hero to 755 faces in 0.5 s instead of 6.7 s), which
    also welds; the collapse then starts from what the grid resolves."""
    import pymeshlab

    tri = np.asarray(tri, np.int64).reshape(-1, 3)
    pts = np.asarray(pts, float).reshape(-1, 3)
    if cell is None:
        v, t, _, _ = _simplify(pts, tri, np.zeros(len(tri), np.int64),
                               np.array([[0.5, 0.5, 0.0]]), int(target_faces))
        return v, t
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=pts, face_matrix=tri.astype(np.int32)))
    ms.meshing_decimation_clustering(threshold=pymeshlab.PureValue(float(cell)))
    c = ms.current_mesh()
    c.compact()
    # the clustering emits its faces in hash order (differs run to run): sorted, each rotated
    # to its smallest index (winding kept), so the collapse and the atlas are deterministic
    v = np.array(c.vertex_matrix(), float).reshape(-1, 3)
    t = np.asarray(c.face_matrix(), np.int64).reshape(-1, 3)
    if len(t) == 0:  # the whole mesh inside a few cells
        return v, t
    r = np.argmin(t, axis=1)
    i = np.arange(len(t))
    t = np.stack([t[i, r], t[i, (r + 1) % 3], t[i, (r + 2) % 3]], 1)
    t = t[np.lexsort(t.T[::-1])]
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=t.astype(np.int32)))
    if len(t) > target_faces:
        _collapse(ms, target_faces)
    m = ms.current_mesh()
    m.compact()
    return m.vertex_matrix(), m.face_matrix().astype(np.int64)


def _simplify_plan(meshes: list, target_length: float):
    """``(parts, small)`` of :func:`simplify_scene`: per mesh ``(points, clean triangles,
    reflectance, double_sided, triangle areas, faces its area wants, whether it is small: its
    diagonal under :data:`SMALL_SIZE` target edges)``, and whether the small-mesh floor is in
    force (for the small meshes)."""
    patch_area = np.sqrt(3) / 4 * target_length ** 2
    parts = []
    for m in meshes:
        pts = np.asarray(m.points, float).reshape(-1, 3)
        tri = np.asarray(m.triangles, np.int64).reshape(-1, 3)
        refl = np.broadcast_to(np.asarray(m.reflectance, float), (len(tri),))
        good = _clean_triangles(pts, tri)
        tri, refl = tri[good], refl[good]
        a = triangle_areas(pts, tri)
        size = float(np.linalg.norm(np.ptp(pts[tri].reshape(-1, 3), axis=0))) if len(tri) else 0.0
        parts.append((pts, tri, refl, bool(getattr(m, "double_sided", False)), a,
                      SIMPLIFY_OVER * a.sum() / patch_area, size < SMALL_SIZE * target_length))
    total = sum(p[4].sum() for p in parts) / patch_area
    kept = sum(min(len(p[1]), max(p[5], SIMPLIFY_FLOOR)) for p in parts)
    small = kept > SIMPLIFY_OVER * total
    return parts, small


#: Working memory of the solver-mesh build [bytes]: per input triangle, the concatenated arrays
#: every build holds; per triangle of the largest mesh simplified at once (pymeshlab's weld and
#: quadric collapse: ~720 B measured on a 300 k-triangle dirty mesh); per triangle the remesher
#: is given at once (the merged mesh: pymeshlab's cleaning and isotropic remeshing).
#: ``bench/assets`` dirty_1e6 (1.06 M triangles, largest mesh 312 k): 386 MB measured, 522 MB
#: planned.
BYTES_PER_SCENE_TRIANGLE = 200
BYTES_PER_SIMPLIFIED_TRIANGLE = 1000
BYTES_PER_REMESHED_TRIANGLE = 2000


def build_bytes(scene, target_patches: int = 3000) -> float:
    """Planned peak working memory [bytes] of :func:`build_solver_mesh` on ``scene`` (a list of
    meshes or a :class:`~radiosity.geometry.Scene`) for a budget of ``target_patches``, before
    anything is built: the meshes simplified one at a time (:func:`simplify_scene`) cost what the
    largest of them does, the remesher what it is given (the simplified meshes and the others)."""
    meshes = list(scene)
    n_tri = sum(len(np.asarray(m.triangles).reshape(-1, 3)) for m in meshes)
    if not meshes:
        return 0.0
    parts, small = _simplify_plan(meshes, _target_length(meshes, target_patches))
    largest, remeshed = 0, 0.0
    for part in parts:
        target = max(part[5], SMALL_FLOOR if small and part[6] else SIMPLIFY_FLOOR)
        if len(part[1]) > 2 * target:
            largest = max(largest, len(part[1]))
            remeshed += target
        else:
            remeshed += len(part[1])
    return (n_tri * BYTES_PER_SCENE_TRIANGLE + max(largest * BYTES_PER_SIMPLIFIED_TRIANGLE,
                                                   remeshed * BYTES_PER_REMESHED_TRIANGLE))


def _patch_edge(area: float, patches: int) -> float:
    """The edge [m] of ``patches`` equilateral triangles covering ``area`` [m^2]."""
    return float(np.sqrt(4 * area / (np.sqrt(3) * max(1, patches))))


def _target_length(meshes: list, target_patches: int) -> float:
    """The target edge [m] of ``target_patches`` equilateral patches over the meshes' area."""
    area = sum(_area(np.asarray(m.points, float).reshape(-1, 3),
                     np.asarray(m.triangles, np.int64).reshape(-1, 3)) for m in meshes)
    return _patch_edge(area, target_patches)


def simplify_scene(scene, target_length: float):
    """The scene's meshes as concatenated ``(points, triangles, material rows)`` (a row per
    triangle: front reflectance, back reflectance, double-sided; :func:`_merge_duplicate_faces`),
    each mesh with far more triangles than its area needs at ``target_length`` [m] simplified
    first by quadric edge collapse (module doc). Copies of one prototype (the same topology
    and reflectances, points related by an affine map: instances) share its simplification.

    The budget is global: when the meshes' floors (:data:`SIMPLIFY_FLOOR` faces each, or all
    their triangles) would hold more than :data:`SIMPLIFY_OVER` times the whole budget -- many
    small meshes -- the floor of each mesh about a patch's size or smaller (its diagonal under
    :data:`SMALL_SIZE` target edges) drops to :data:`SMALL_FLOOR` and it goes on to the
    coarsest shape within :data:`SHAPE_DEVIATION` of the target edge (:func:`_simplify`).
    Larger meshes keep their floor: a 3 m sphere under a lamp 0.1 m above its top, collapsed to
    16 faces and inflated, came 13 cm nearer the lamp and the indirect light of 50 sensors read
    3.5x a finer solve's.
    Returns None when nothing needed simplifying (the caller keeps the input arrays)."""
    meshes = list(scene) if isinstance(scene, list) else None
    if not meshes or not (target_length > 0):
        return None
    parts, small = _simplify_plan(meshes, target_length)
    done: dict = {}
    out, changed = [], False
    for pts, tri, refl, ds, a, want, tiny in parts:
        ladder = small and tiny
        target = max(want, SMALL_FLOOR if ladder else SIMPLIFY_FLOOR)
        if len(tri) <= 2 * target:
            out.append((pts, tri, np.stack([refl, refl, np.full(len(tri), float(ds))], 1)))
            continue
        key = (len(pts), len(tri), hash(tri.tobytes()), hash(np.ascontiguousarray(refl).tobytes()))
        hit = None
        for proto_pts, res in done.get(key, []):
            M = _instance_transform(proto_pts, pts)
            if M is not None:
                hit = (res[0] @ M[:3] + M[3], res[1], res[2])
                break
        if hit is None:
            # a mesh this dense carries slivers of no light (needles, specks): dropped here
            # so they do not stay as islands the collapse cannot touch
            big = a >= SPECK * a.mean()
            tri, refl = tri[big], refl[big]
            vals, mat = np.unique(refl, return_inverse=True)
            rows = np.stack([vals, vals, np.full(len(vals), float(ds))], 1)
            least = int(max(want, LEAST_FACES)) if ladder else None
            sp, st, mats, sm = _simplify(pts, tri, mat.reshape(-1), rows, int(target), least,
                                         SHAPE_DEVIATION * target_length)
            res = (sp, st, mats[sm])
            done.setdefault(key, []).append((pts, res))
            hit = res
        out.append(hit)
        changed = True
    if not changed:
        return None
    off = np.cumsum([0] + [len(o[0]) for o in out])
    return (np.concatenate([o[0] for o in out]),
            np.concatenate([o[1] + off[i] for i, o in enumerate(out)]),
            np.concatenate([o[2] for o in out]))


def _halvings(pts, tri, split_len: float) -> int:
    """Midpoint-subdivision passes that bring the longest edge of ``tri`` under ``split_len``."""
    v = pts[tri]
    longest = float(np.sqrt(((v - np.roll(v, 1, axis=1)) ** 2).sum(-1).max()))
    if not (split_len > 0) or longest <= split_len:
        return 0
    return min(MAX_HALVINGS, int(np.ceil(np.log2(longest / split_len))))


#: Cap on the midpoint-subdivision passes before remeshing (2**-20 of the longest input edge).
MAX_HALVINGS = 20
#: Worst triangle shape (``4 sqrt(3) area / sum of squared edges``: 1 equilateral, 0.87 a
#: square's half) an input may have to be kept as root patches without remeshing.
KEEP_SHAPE = 0.5


#: An input is cut (:func:`_subdivision`) when the budget holds this many times its triangles;
#: a finer one is kept whole when no edge would be split, else remeshed.
COARSE = 4
#: Longest edge a subdivided input may keep, in units of the remesher's split length (4/3 of
#: the target): room for a coarser split when the finest would exceed the patch budget.
SPLIT_SLACK = 1.5


def _subdivision(pts, tri, target_patches: int, target_length: float):
    """Pieces per edge ``n`` (m,) that cut the input into ``sum n**2`` similar triangles within
    the patch budget, their edges below :data:`SPLIT_SLACK` times the remesher's split length
    (4/3 of the target, as short as the budget allows) -- or None when the input needs the
    remesher: a triangle not well shaped, two faces on the same vertices (merging those needs
    the weld), or no split within the budget. A planar, well-shaped input (a room of a few big
    quads) is then cut exactly, and pymeshlab is not even imported."""
    v = pts[tri]
    edge = np.sqrt(((v - np.roll(v, 1, axis=1)) ** 2).sum(-1))
    area = triangle_areas(pts, tri)
    ids = np.unique(pts, axis=0, return_inverse=True)[1].reshape(-1)[tri]
    if not ((4 * np.sqrt(3) * area >= KEEP_SHAPE * (edge ** 2).sum(1)).all()
            and len(np.unique(np.sort(ids, axis=1), axis=0)) == len(tri)):
        return None
    longest = edge.max(1)
    split = 4.0 / 3.0 * target_length
    if COARSE * len(tri) > target_patches:   # a patch set already: kept whole, or remeshed
        return (np.ones(len(tri), np.int64)
                if len(tri) <= target_patches and longest.max() <= split else None)
    for s in split * np.geomspace(1.0, SPLIT_SLACK, 9):
        n = np.maximum(1, np.ceil(longest / s - 1e-9)).astype(np.int64)
        if int((n ** 2).sum()) <= target_patches:
            return n
    return None


def _subdivide(pts, tri, n):
    """Triangle soup ``(points, triangles, parent (k,))`` cutting triangle ``t`` of ``pts[tri]``
    into ``n[t]**2`` similar triangles of the same winding (the barycentric grid of step
    ``1 / n[t]``)."""
    v = pts[tri]
    out, parent = [], []
    for k in np.unique(n):
        i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        i, j = i.ravel(), j.ravel()
        up, dn = i + j <= k - 1, i + j <= k - 2
        # grid corners (i, j) along (b - a, c - a): upward (i,j) (i+1,j) (i,j+1), downward
        # (i+1,j) (i+1,j+1) (i,j+1)
        cij = np.concatenate([np.stack([np.stack([i, j], 1), np.stack([i + 1, j], 1),
                                        np.stack([i, j + 1], 1)], 1)[up],
                              np.stack([np.stack([i + 1, j], 1), np.stack([i + 1, j + 1], 1),
                                        np.stack([i, j + 1], 1)], 1)[dn]]) / k
        w = np.concatenate([1 - cij.sum(-1, keepdims=True), cij], -1)      # (k*k, 3, 3)
        sel = np.flatnonzero(n == k)
        out.append(np.einsum("scw,twx->tscx", w, v[sel]).reshape(-1, 3, 3))
        parent.append(np.repeat(sel, len(w)))
    soup = np.concatenate(out)
    return soup.reshape(-1, 3), np.arange(3 * len(soup)).reshape(-1, 3), np.concatenate(parent)


def build_solver_mesh(scene, target_patches: int = 3000, target_length: float | None = None,
                      remesh: bool = True, iterations: int = 3,
                      featuredeg: float = 30.0, cache_dir=None) -> SolverMesh:
    """Remesh ``scene`` into root patches (module doc); with ``cache_dir`` (a directory) the
    result is read from / stored in its on-disk cache (:mod:`.mesh_cache`).

    Parameters
    ----------
    scene : Scene / ConcatenatedScene (world metres, Z-up).
    target_patches : budget N deciding the target edge length when ``target_length`` is None.
    target_length : absolute target edge [m]; overrides ``target_patches``.
    remesh : False keeps the input triangles (degenerate ones dropped) -- for tests and for
        meshes that are already well shaped.
    """
    if cache_dir is not None:
        from .mesh_cache import cached_solver_mesh

        params = {"target_patches": int(target_patches), "remesh": bool(remesh),
                  "target_length": None if target_length is None else float(target_length),
                  "iterations": int(iterations), "featuredeg": float(featuredeg)}
        return cached_solver_mesh(scene, build_solver_mesh, cache_dir, params)
    pts, tri, refl, ds = scene_arrays(scene)
    good = _clean_triangles(pts, tri)
    tri, refl, ds = tri[good], refl[good], ds[good]
    if len(tri) == 0:
        raise ValueError("solver mesh: the scene has no non-degenerate triangles")
    keys = np.stack([refl, refl, ds.astype(float)], 1)
    mats, mat_of_tri = np.unique(keys, axis=0, return_inverse=True)
    mat_of_tri = mat_of_tri.reshape(-1)
    if target_length is None:
        target_length = _patch_edge(_area(pts, tri), target_patches)
    simple = simplify_scene(scene, target_length) if remesh else None
    cut = (_subdivision(pts, tri, target_patches, target_length)
           if remesh and simple is None else None)
    if cut is not None:  # a well-shaped input cut exactly (:func:`_subdivision`)
        pts, tri, parent = _subdivide(pts, tri, cut)
        mat_of_tri = mat_of_tri[parent]
        remesh = False
    if simple is not None:
        pts, tri, rows = simple
        mats, mat_of_tri = np.unique(rows, axis=0, return_inverse=True)
        mat_of_tri = mat_of_tri.reshape(-1)
    if remesh:
        import pymeshlab

        # weld, merge duplicate faces by hand (module doc: pymeshlab's remove_duplicate_faces
        # would delete one side of a wall modelled as two opposite faces), detach non-manifold
        # edges ("Remove Faces" would delete a partition standing on a floor's grid line from
        # the solver while the occluders keep it; "Split Vertices" raised std::bad_alloc on an
        # 800 k-triangle asset)
        pts, tri, mats, mat_of_tri = _weld(pts, tri, mat_of_tri, mats)
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=pts, face_matrix=tri.astype(np.int32),
                                   f_scalar_array=mat_of_tri.astype(float)))
        # each remeshing iteration splits an edge at most once, so a coarse input (a 10 m wall
        # of two triangles) would stay at longest / 2**iterations whatever the budget: first
        # halve every edge longer than the remesher's own split length (4/3 of the target),
        # as often as the longest edge needs (planar faces stay exact, face quality inherited)
        split_len = 4.0 / 3.0 * float(target_length)
        n_sub = _halvings(pts, tri, split_len)
        if n_sub:
            ms.meshing_surface_subdivision_midpoint(
                iterations=n_sub, threshold=pymeshlab.PureValue(split_len), selected=False)
        ms.meshing_isotropic_explicit_remeshing(
            iterations=int(iterations), adaptive=False, selectedonly=False,
            targetlen=pymeshlab.PureValue(float(target_length)), featuredeg=float(featuredeg),
            checksurfdist=True, maxsurfdist=pymeshlab.PureValue(0.05 * float(target_length)),
            splitflag=True, collapseflag=True, swapflag=True, smoothflag=True,
            reprojectflag=True)
        m = ms.current_mesh()
        pts = m.vertex_matrix()
        tri = m.face_matrix().astype(np.int64)
        mat_of_tri = np.rint(m.face_scalar_array()).astype(np.int64)
        mat_of_tri = np.clip(mat_of_tri, 0, len(mats) - 1)
        good = _clean_triangles(pts, tri)
        tri, mat_of_tri = tri[good], mat_of_tri[good]
    verts = pts[tri]
    rho = mats[mat_of_tri, 0]
    two = mats[mat_of_tri, 2] > 0.5
    back = verts[two][:, [0, 2, 1]]
    allv = np.concatenate([verts, back])
    return SolverMesh(tri=allv, rho=np.concatenate([rho, mats[mat_of_tri[two], 1]]),
                      material=np.concatenate([mat_of_tri, mat_of_tri[two]]),
                      flipped=np.concatenate([np.zeros(len(verts), bool), np.ones(int(two.sum()), bool)]),
                      target_length=float(target_length))
