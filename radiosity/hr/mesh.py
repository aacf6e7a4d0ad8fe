"""The solver mesh: the scene's triangles remeshed by pymeshlab into well-shaped root patches.

Steps (research/libs.md §3): merge all meshes into one MeshSet (so touching objects share
vertices and no T-junctions survive between them), carry a *material id* in face quality (the only
per-face attribute that survives remeshing), clean (duplicate vertices/faces, null faces,
``merge_close_vertices`` at a scale-aware threshold, non-manifold edges), then isotropic explicit
remeshing at an absolute target edge length with creases (``featuredeg``) and open borders kept,
passing **every** filter parameter explicitly (pymeshlab remembers omitted ones). A material is
the pair (reflectance, double_sided).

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
    ``material (k,)`` (index into the unique (reflectance, double_sided) pairs), ``flipped (k,)``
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
    keys = np.stack([refl, ds.astype(float)], 1)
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
        ms.meshing_remove_duplicate_faces()
        ms.meshing_remove_null_faces()
        ms.meshing_merge_close_vertices(threshold=pymeshlab.PureValue(1e-7 * diag))
        ms.meshing_repair_non_manifold_edges(method="Remove Faces")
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
    two = mats[mat_of_tri, 1] > 0.5
    back = verts[two][:, [0, 2, 1]]
    allv = np.concatenate([verts, back])
    return SolverMesh(tri=allv, rho=np.concatenate([rho, rho[two]]),
                      material=np.concatenate([mat_of_tri, mat_of_tri[two]]),
                      flipped=np.concatenate([np.zeros(len(verts), bool), np.ones(int(two.sum()), bool)]),
                      target_length=float(target_length))
