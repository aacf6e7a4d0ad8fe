"""Synthetic scaling scenes (world metres, Z-up): one fixed room, a grid of tessellated objects.

The room (8 x 6 x 3 m, inward box, floor 0.2 / walls 0.5 / ceiling 0.7, 12 triangles) stays the
same at every size; only the tessellation of its contents grows, so the input triangle count can
be dialled from ~10^3 to ~10^6 while the lit geometry (and the light's work) is unchanged:

* a 4 x 3 grid of objects on 1.9 x 1.8 m centres, centres at 0.9, 1.3 or 1.7 m above the floor
  (no contacts, no coplanar overlaps), alternating
* geodesic spheres (radius 0.4 m, reflectance 0.5; an icosahedron with every face split into
  ``f^2`` triangles, vertices projected on the sphere and welded: ``20 f^2`` triangles) and
* axis-aligned cubes (0.7 m, reflectance 0.6; ``radiosity.geometry.box_mesh`` with ``n x n``
  quads per face, i.e. ``12 n^2`` triangles, faces not welded to each other, as many exporters
  write them).

One isotropic point source of :data:`INTENSITY_CD` candela hangs 0.3 m under the ceiling's
centre; its direct illuminance is shadowed through :class:`radiosity.visibility.Occluders`
built on the *input* triangles (as ``usdgonio solve`` does).
"""

from __future__ import annotations

import numpy as np

from radiosity.geometry import MeshData, Scene, box_mesh

ROOM_LO = np.array([0.0, 0.0, 0.0])
ROOM_HI = np.array([8.0, 6.0, 3.0])
LIGHT_POS = np.array([4.0, 3.0, 2.7])
INTENSITY_CD = 1000.0
N_OBJECTS = 12
SPHERE_R = 0.4
CUBE_EDGE = 0.7
ROOM_TRIANGLES = 12


def _icosahedron():
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]])
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def geodesic_sphere(name: str, centre, radius: float, f: int, reflectance: float) -> MeshData:
    """Outward geodesic sphere of ``20 f^2`` triangles, welded (shared vertices) [m]."""
    if f < 1:
        raise ValueError(f"geodesic sphere frequency must be >= 1, got {f}")
    v, faces = _icosahedron()
    # barycentric lattice of one face: points (i, j) with i + j <= f
    ii, jj = np.meshgrid(np.arange(f + 1), np.arange(f + 1), indexing="ij")
    ok = ii + jj <= f
    ii, jj = ii[ok], jj[ok]
    index = -np.ones((f + 1, f + 1), np.int64)
    index[ii, jj] = np.arange(len(ii))
    # small triangles of the lattice: up (i,j),(i+1,j),(i,j+1) and down (i+1,j),(i+1,j+1),(i,j+1)
    ui, uj = np.meshgrid(np.arange(f), np.arange(f), indexing="ij")
    m = ui + uj <= f - 1
    up = np.stack([index[ui[m], uj[m]], index[ui[m] + 1, uj[m]], index[ui[m], uj[m] + 1]], 1)
    m2 = ui + uj <= f - 2
    dn = np.stack([index[ui[m2] + 1, uj[m2]], index[ui[m2] + 1, uj[m2] + 1],
                   index[ui[m2], uj[m2] + 1]], 1)
    local = np.concatenate([up, dn])
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    w1, w2 = ii / f, jj / f
    pts = (a[:, None] * (1 - w1 - w2)[None, :, None] + b[:, None] * w1[None, :, None]
           + c[:, None] * w2[None, :, None]).reshape(-1, 3)
    tri = (local[None] + (np.arange(len(faces)) * len(ii))[:, None, None]).reshape(-1, 3)
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    # weld the copies of edge / corner vertices (identical up to rounding)
    key = np.round(pts * 1e9).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    pts = pts[first] * radius + np.asarray(centre, float)
    tri = inv.reshape(-1)[tri]
    # icosahedron faces above are CCW seen from outside
    n = np.cross(pts[tri[:, 1]] - pts[tri[:, 0]], pts[tri[:, 2]] - pts[tri[:, 0]])
    out = (n * (pts[tri].mean(1) - centre)).sum(1) > 0
    if not out.all():
        tri[~out] = tri[~out][:, [0, 2, 1]]
    return MeshData(name, pts, tri, reflectance=reflectance)


def room() -> MeshData:
    m = box_mesh("room", ROOM_LO, ROOM_HI, 1, inward=True)
    # box_mesh face order: bottom, top, front, back, left, right; 2 triangles each
    refl = np.full(len(m.triangles), 0.5)
    refl[0:2] = 0.2
    refl[2:4] = 0.7
    m.reflectance = refl
    return m


def resolution_for(n_input: int) -> tuple[int, int]:
    """(sphere frequency f, cube quads per face edge n) so that the scene has about
    ``n_input`` triangles: 6 spheres of 20 f^2 and 6 cubes of 12 n^2 (equal shares)."""
    per = max(1.0, (n_input - ROOM_TRIANGLES) / N_OBJECTS)
    f = max(1, int(round(np.sqrt(per / 20.0))))
    n = max(1, int(round(np.sqrt(per / 12.0))))
    return f, n


def build_scene(n_input: int) -> Scene:
    """The scaling scene with about ``n_input`` input triangles (module doc)."""
    f, n = resolution_for(n_input)
    meshes = [room()]
    xs = 1.15 + 1.9 * np.arange(4)
    ys = 1.2 + 1.8 * np.arange(3)
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            z = 0.5 + 0.8 * ((i + j) % 3) / 2.0 + 0.4
            if (i + j) % 2 == 0:
                meshes.append(geodesic_sphere(f"sphere_{i}_{j}", (x, y, z), SPHERE_R, f, 0.5))
            else:
                h = CUBE_EDGE / 2
                meshes.append(box_mesh(f"cube_{i}_{j}", (x - h, y - h, z - h),
                                       (x + h, y + h, z + h), n, reflectance=0.6))
    return Scene(meshes)


def point_light(occluders):
    """Shadowed direct illuminance [lux] of the isotropic source: ``I cos / d^2 * V``."""

    def direct(p, n):
        d = p - LIGHT_POS
        r = np.linalg.norm(d, axis=1)
        e = INTENSITY_CD * np.maximum(0.0, -(n * d).sum(1) / r) / r ** 2
        if occluders is not None:
            e = np.where(occluders.occluded(p, LIGHT_POS, n, None), 0.0, e)
        return e

    return direct
