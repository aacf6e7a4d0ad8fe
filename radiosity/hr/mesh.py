"""The solver mesh: the scene's triangles remeshed by pymeshlab into well-shaped root patches.

Steps (research/libs.md §3): merge all meshes into one MeshSet (so touching objects share
vertices and no T-junctions survive between them), carry a *material id* in face quality (the only
per-face attribute that survives remeshing), clean (duplicate vertices, ``merge_close_vertices``
at a scale-aware threshold, duplicate faces, null faces, non-manifold edges), split every edge
longer than 4/3 of the target by midpoint subdivision as often as the longest needs (each
remeshing iteration splits an edge at most once, so without it a 10 m wall of two triangles
stayed at 1.25 m edges after 3 iterations whatever the budget: ~500 room patches where 26 k were
asked, ``bench/scaling``), then isotropic
explicit remeshing at an absolute target edge length with creases (``featuredeg``) and open
borders kept, passing **every** filter parameter explicitly (pymeshlab remembers omitted ones).
The budget is approximate: curved input keeps edges shorter than the target where the
remesher's surface-distance check (``maxsurfdist``, 5 % of the target) forbids coarsening.
A material is the triple (front reflectance, back reflectance, double_sided).

Cleaning must not delete surfaces that reflect light (the occluders keep every input triangle,
so a face dropped here still blocks light but absorbs it all):

* duplicate faces are merged here, not by pymeshlab's ``remove_duplicate_faces`` (it compares
  vertex *sets*): the same winding twice is one face; two opposite windings on the same vertices
  (a zero-thickness wall modelled as two single-sided faces) become one double-sided face whose
  back keeps the other face's reflectance;
* non-manifold edges (a partition standing on a floor's grid line, a fan of fins) are repaired by
  splitting vertices, never by removing faces.

The target edge length derives from the scene: ``sqrt(4 A / (sqrt(3) N))`` for a budget of N
root patches over the total area A (equilateral triangles), so the solver's cost does not follow
the input's triangle count; the hierarchy refines further where light asks for it.
Double-sided surfaces become two one-sided root patches (the second with flipped winding).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SolverMesh", "build_solver_mesh", "scene_arrays"]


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
    _, grp = np.unique(key, axis=0, return_inverse=True)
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


def _face_signature(pts, tri) -> np.ndarray:
    """(m, 6): centroid and mean squared coordinates of each face [m, m^2] (order-free)."""
    v = np.asarray(pts, float)[np.asarray(tri, np.int64)]
    return np.concatenate([v.mean(axis=1), (v * v).mean(axis=1)], axis=1)


def _halvings(pts, tri, split_len: float) -> int:
    """Midpoint-subdivision passes that bring the longest edge of ``tri`` under ``split_len``."""
    v = pts[tri]
    longest = float(np.sqrt(((v - np.roll(v, 1, axis=1)) ** 2).sum(-1).max()))
    if not (split_len > 0) or longest <= split_len:
        return 0
    return min(MAX_HALVINGS, int(np.ceil(np.log2(longest / split_len))))


#: Cap on the midpoint-subdivision passes before remeshing (2**-20 of the longest input edge).
MAX_HALVINGS = 20


def build_solver_mesh(scene, target_patches: int = 3000, target_length: float | None = None,
                      remesh: bool = True, iterations: int = 3,
                      featuredeg: float = 30.0) -> SolverMesh:
    """Remesh ``scene`` into root patches (module doc).

    Parameters
    ----------
    scene : Scene / ConcatenatedScene (world metres, Z-up).
    target_patches : budget N deciding the target edge length when ``target_length`` is None.
    target_length : absolute target edge [m]; overrides ``target_patches``.
    remesh : False keeps the input triangles (degenerate ones dropped) -- for tests and for
        meshes that are already well shaped.
    """
    pts, tri, refl, ds = scene_arrays(scene)
    good = _clean_triangles(pts, tri)
    tri, refl, ds = tri[good], refl[good], ds[good]
    if len(tri) == 0:
        raise ValueError("solver mesh: the scene has no non-degenerate triangles")
    keys = np.stack([refl, refl, ds.astype(float)], 1)
    mats, mat_of_tri = np.unique(keys, axis=0, return_inverse=True)
    mat_of_tri = mat_of_tri.reshape(-1)
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    total_area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    if target_length is None:
        target_length = float(np.sqrt(4 * total_area / (np.sqrt(3) * max(1, target_patches))))
    if remesh:
        import pymeshlab

        diag = float(np.linalg.norm(np.ptp(pts[tri].reshape(-1, 3), axis=0)))
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=pts, face_matrix=tri.astype(np.int32),
                                   f_scalar_array=mat_of_tri.astype(float)))
        ms.meshing_remove_duplicate_vertices()
        ms.meshing_merge_close_vertices(threshold=pymeshlab.PureValue(1e-7 * diag))
        # duplicate and null faces by hand (module doc: pymeshlab's remove_duplicate_faces would
        # delete one side of a wall modelled as two opposite faces)
        m = ms.current_mesh()
        m.compact()
        pts = m.vertex_matrix()
        tri, mats, mat_of_tri = _merge_duplicate_faces(
            m.face_matrix(), np.clip(np.rint(m.face_scalar_array()).astype(np.int64), 0,
                                     len(mats) - 1), mats)
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=pts, face_matrix=tri.astype(np.int32),
                                   f_scalar_array=mat_of_tri.astype(float)))
        ms.meshing_remove_null_faces()
        # "Remove Faces" would delete a partition standing on a floor's grid line from the
        # solver while the occluders keep it (its light lost): split the vertices instead. That
        # filter moves faces without their quality, so each face gets its material back by its
        # position (vertex centroid and mean squared coordinates: unique once duplicates merged)
        m = ms.current_mesh()
        m.compact()
        before = _face_signature(m.vertex_matrix(), m.face_matrix())
        quality = m.face_scalar_array().copy()
        ms.meshing_repair_non_manifold_edges(method="Split Vertices")
        m = ms.current_mesh()
        m.compact()
        v_split, f_split = m.vertex_matrix(), m.face_matrix()
        from scipy.spatial import cKDTree

        _, j = cKDTree(before).query(_face_signature(v_split, f_split))
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v_split, face_matrix=f_split,
                                   f_scalar_array=quality[j]))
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
