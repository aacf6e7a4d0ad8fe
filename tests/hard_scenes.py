"""Hard-case scenes of issue 10, built directly as :class:`radiosity.geometry.Scene` (world
metres, Z-up) with an isotropic point luminaire, and their analytic references.

* :func:`sphere` -- a closed icosphere lit inside: the indirect illuminance is uniform,
  ``Phi rho / (A (1 - rho))`` on the tessellated area ``A`` (every point of a sphere sees every
  area element with the same form factor ``dA / A``).
* :func:`torus` -- a closed torus lit inside its tube: only the *mean* indirect illuminance is
  known (``Phi rho / (A (1 - rho))`` in any closed enclosure of uniform rho).
* :func:`box_with_opening` -- a light in a closed box whose only opening is a square hole; the
  sensors outside see nothing but the light escaping through it.
* :func:`plate_gap` -- two parallel slabs with an air gap in a lit room; sensors in the gap at
  depths from its rim to its centre (reference: converged Radiance,
  ``bench/hard_cases/gap_reference.py``).

Shared by ``tests/test_hr_curved.py`` (fast cases) and ``bench/hard_cases/run.py`` (the sweep).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radiosity.geometry import MeshData, Scene
from radiosity.lights import IsotropicIntensity, PointLuminaire

__all__ = ["icosphere", "torus_mesh", "sphere", "torus", "HardCase", "isotropic", "ball_in_room",
           "dirty_mesh", "uv_sphere_with_port", "sphere_with_port", "point_polygon_form_factor",
           "direct_of", "area_of", "plate_gap", "GAP_DEPTHS", "capped_cylinder", "thin_walled_pot"]


@dataclass
class HardCase:
    """A scene, its luminaires, and where to read it."""

    scene: Scene
    lights: list
    points: np.ndarray          #: (k, 3) sensor positions [m], on the input surfaces
    normals: np.ndarray         #: (k, 3) unit sensor normals
    flux: float                 #: luminous flux of the lights [lm]
    area: float                 #: area of the input surfaces [m^2]
    rho: float


def isotropic(position, intensity: float) -> PointLuminaire:
    """An isotropic point luminaire of ``intensity`` [cd] (flux ``4 pi intensity`` lm)."""
    return PointLuminaire("iso", np.asarray(position, float), np.eye(3),
                          IsotropicIntensity(float(intensity)))


def direct_of(lights, default_occluders=None):
    """``direct(points, normals, occluders=default_occluders)`` [lux], shadowed by
    ``occluders`` (the signature ``radiosity.hr.solve_indirect`` passes its own to)."""
    from radiosity.direct import direct_illuminance

    def direct(points, normals, occluders=default_occluders):
        return direct_illuminance(points, normals, lights, occluders, False)

    return direct


def area_of(points, triangles) -> float:
    p = np.asarray(points, float)[np.asarray(triangles)]
    return float(0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum())


def icosphere(level: int, radius: float = 1.0):
    """Inward-facing icosphere ``(points (n, 3), triangles (m, 3))``, 20 * 4**level triangles,
    vertices on the sphere of ``radius`` [m] centred at the origin."""
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]])
    v = v / np.linalg.norm(v, axis=1)[:, None]
    for _ in range(level):
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(e, axis=0, return_inverse=True)
        mid = v[uniq].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1)[:, None]
        m = len(f)
        inv = inv.reshape(3, m) + len(v)
        v = np.concatenate([v, mid])
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        ab, bc, ca = inv
        f = np.concatenate([np.stack(s, 1) for s in ((a, ab, ca), (ab, b, bc), (ca, bc, c),
                                                       (ab, bc, ca))])
    return v * radius, f[:, [0, 2, 1]]


def torus_mesh(major: float, minor: float, n_major: int, n_minor: int):
    """Closed torus about +Z, normals facing *into* the tube: ``(points, triangles)``."""
    u = 2 * np.pi * np.arange(n_major) / n_major
    w = 2 * np.pi * np.arange(n_minor) / n_minor
    U, W = np.meshgrid(u, w, indexing="ij")
    r = major + minor * np.cos(W)
    pts = np.stack([r * np.cos(U), r * np.sin(U), minor * np.sin(W)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    a = i * n_minor + j
    b = ((i + 1) % n_major) * n_minor + j
    c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
    d = i * n_minor + (j + 1) % n_minor
    tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                          np.stack([a, c, d], -1).reshape(-1, 3)])
    # outward winding is (a, b, c) for this parametrisation: flip to face into the tube
    return pts, tri[:, [0, 2, 1]]


def _surface_samples(pts, tri, k, rng):
    """``k`` uniform random points on the triangles and their unit front normals."""
    p = pts[tri]
    ar = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    ti = rng.choice(len(tri), k, p=ar / ar.sum())
    u = rng.random((k, 2))
    f = u.sum(1) > 1
    u[f] = 1 - u[f]
    t = p[ti]
    x = t[:, 0] + u[:, :1] * (t[:, 1] - t[:, 0]) + u[:, 1:] * (t[:, 2] - t[:, 0])
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return x, n / np.linalg.norm(n, axis=1)[:, None]


def sphere(rho: float, level: int = 5, radius: float = 1.5, offset: float = 0.0,
           intensity: float = 100.0, n_sensors: int = 400, seed: int = 0) -> HardCase:
    """Closed icosphere of reflectance ``rho``, an isotropic source ``offset`` [m] from its
    centre (along +X; ``radius - offset`` from the wall), sensors on the input surface."""
    pts, tri = icosphere(level, radius)
    scene = Scene([MeshData("sphere", pts, tri, reflectance=float(rho))])
    x, n = _surface_samples(pts, tri, n_sensors, np.random.default_rng(seed))
    return HardCase(scene, [isotropic([offset, 0.0, 0.0], intensity)], x, n,
                    4 * np.pi * intensity, area_of(pts, tri), float(rho))


def torus(rho: float, major: float = 1.5, minor: float = 0.5, n_major: int = 192,
          n_minor: int = 64, intensity: float = 100.0, n_sensors: int = 400,
          seed: int = 0) -> HardCase:
    """Closed torus (tube radius ``minor``) of reflectance ``rho``, the source on the tube's
    centre circle; sensors on the input surface."""
    pts, tri = torus_mesh(major, minor, n_major, n_minor)
    scene = Scene([MeshData("torus", pts, tri, reflectance=float(rho))])
    x, n = _surface_samples(pts, tri, n_sensors, np.random.default_rng(seed))
    return HardCase(scene, [isotropic([major, 0.0, 0.0], intensity)], x, n,
                    4 * np.pi * intensity, area_of(pts, tri), float(rho))


def ball_in_room(rho: float = 0.5, level: int = 3, radius: float = 0.5,
                 intensity: float = 100.0, n_sensors: int = 600, seed: int = 1) -> HardCase:
    """A closed 3 x 2 x 2.5 m room with a ball (outward icosphere) lit from above: a curved
    surface lit from *outside*, whose remeshed chords lie inside the input ball. Closed, so
    the mean indirect illuminance over all surfaces is ``Phi rho / (A (1 - rho))``; sensors
    are uniform over all input surfaces."""
    from radiosity.geometry import box_mesh

    pts, tri = icosphere(level, radius)
    ball = MeshData("ball", pts + [1.5, 1.0, 0.8], tri[:, [0, 2, 1]], reflectance=float(rho))
    room = box_mesh("room", [0, 0, 0], [3, 2, 2.5], n=2, inward=True, reflectance=float(rho))
    scene = Scene([room, ball])
    cat = scene.concatenated()
    x, n = _surface_samples(cat.points, cat.triangles, n_sensors, np.random.default_rng(seed))
    area = sum(area_of(m.points, m.triangles) for m in scene)
    return HardCase(scene, [isotropic([1.5, 1.0, 2.0], intensity)], x, n,
                    4 * np.pi * intensity, area, float(rho))


def dirty_mesh(n_target: int, seed: int = 0, name: str = "dirty"):
    """A closed-ish torus of about ``n_target`` triangles made dirty the way assets are:
    2 % of its faces duplicated (one in four with the opposite winding), 1 % zero-area faces
    (a repeated vertex), 1 % needles (aspect ~1e4), fans of 5 fins on 50 of its edges
    (non-manifold), a hole (an open shell). Returns ``MeshData`` (outward-facing, rho 0.5)."""
    rng = np.random.default_rng(seed)
    nmin = max(8, int(np.sqrt(n_target / 6)))
    pts, tri = torus_mesh(0.6, 0.2, 3 * nmin, nmin)
    tri = tri[:, [0, 2, 1]]                         # outward
    m = len(tri)
    c = pts[tri].mean(axis=1)
    tri = tri[~((c[:, 0] > 0.55) & (np.abs(c[:, 1]) < 0.05) & (c[:, 2] > 0))]   # the hole
    dup = tri[rng.choice(len(tri), m // 50, replace=False)].copy()
    dup[::4] = dup[::4, [0, 2, 1]]
    zero = tri[rng.choice(len(tri), m // 100)].copy()
    zero[:, 2] = zero[:, 1]
    # needles: a vertex 1e-4 of an edge off the edge's line
    base = tri[rng.choice(len(tri), m // 100)]
    a, b = pts[base[:, 0]], pts[base[:, 1]]
    tip = a + 0.5 * (b - a) + 1e-4 * np.linalg.norm(b - a, axis=1)[:, None] * rng.normal(
        size=(len(a), 3))
    n0 = len(pts)
    pts = np.concatenate([pts, tip])
    needles = np.stack([base[:, 0], base[:, 1], n0 + np.arange(len(a))], 1)
    # fins: 5 triangles standing on one existing edge each
    e = tri[rng.choice(len(tri), 50, replace=False)][:, :2]
    mid = pts[e].mean(axis=1)
    fins, tips = [], []
    for k in range(5):
        off = rng.normal(size=(len(e), 3)) * 0.02
        tips.append(mid + off)
    tips = np.concatenate(tips)
    n1 = len(pts)
    pts = np.concatenate([pts, tips])
    fins = np.stack([np.tile(e[:, 0], 5), np.tile(e[:, 1], 5), n1 + np.arange(len(tips))], 1)
    all_tri = np.concatenate([tri, dup, zero, needles, fins])
    return MeshData(name, pts, all_tri, reflectance=0.5)


def uv_sphere_with_port(radius: float, port: float, n_lat: int = 48, n_lon: int = 96):
    """Inward UV sphere of ``radius`` [m] centred at the origin whose top cap is cut away: the
    opening is the regular ``n_lon``-gon of circumradius ``port / 2`` [m] in the plane
    ``z = sqrt(radius^2 - (port/2)^2)`` (planar, so its form factor is exact). Returns
    ``(points, triangles, port polygon (n_lon, 3))``."""
    th0 = np.arcsin(min(0.5 * port / radius, 1.0))
    th = np.linspace(th0, np.pi, n_lat + 1)
    ph = 2 * np.pi * np.arange(n_lon) / n_lon
    T, P = np.meshgrid(th[:-1], ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1) * radius
    pts = np.concatenate([ring.reshape(-1, 3), [[0.0, 0.0, -radius]]])
    south = len(pts) - 1
    i, j = np.meshgrid(np.arange(n_lat - 1), np.arange(n_lon), indexing="ij")
    a = i * n_lon + j
    b = i * n_lon + (j + 1) % n_lon
    c = (i + 1) * n_lon + (j + 1) % n_lon
    d = (i + 1) * n_lon + j
    quads = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                            np.stack([a, c, d], -1).reshape(-1, 3)])
    last = (n_lat - 1) * n_lon + np.arange(n_lon)
    cap = np.stack([last, (last - (n_lat - 1) * n_lon + 1) % n_lon + (n_lat - 1) * n_lon,
                    np.full(n_lon, south)], 1)
    tri = np.concatenate([quads, cap])
    # orient inward: normals toward the centre
    v = pts[tri]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    flip = (n * v.mean(axis=1)).sum(1) > 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return pts, tri, ring[0]


def point_polygon_form_factor(x, n, poly):
    """Form factor [1] from points ``x`` (k, 3) with unit normals ``n`` to the planar polygon
    ``poly`` (v, 3) wholly visible and in front (Lambert's contour formula; either winding)."""
    r = poly[None] - x[:, None]                                  # (k, v, 3)
    r /= np.linalg.norm(r, axis=2, keepdims=True)
    r2 = np.roll(r, -1, axis=1)
    g = np.cross(r, r2)
    ang = np.arctan2(np.linalg.norm(g, axis=2), (r * r2).sum(2))
    g /= np.maximum(np.linalg.norm(g, axis=2, keepdims=True), 1e-300)
    return np.abs(np.einsum("kvc,kc->k", ang[..., None] * g, n)) / (2 * np.pi)


def sphere_with_port(port: float, rho: float = 0.8, radius: float = 0.5,
                     intensity: float = 100.0, distance: float = 0.3, n_side: int = 9):
    """An integrating sphere: an isotropic source at the centre of a closed sphere with one
    small planar opening of width ``port`` [m] at the top; sensors on a ``n_side`` x
    ``n_side`` grid in the plane ``distance`` [m] above the opening, facing down, in empty
    space. The wall's exitance is uniform (integrating-sphere theory, exact for a sphere):

        B = rho (I / R^2 + E_i),  E_i = rho Phi (1 - f_d) / (A (1 - rho (1 - f))),

    ``f_d`` the share of the source's flux leaving directly, ``f = a / A`` the port's share of
    the sphere's area ``A`` (wall + port); so a sensor outside receives ``B F(y, port)``
    indirect light (``F`` the point-to-port form factor, exact by the contour formula) plus
    the direct light through the port. Returns ``(HardCase, E_indirect reference (k,))``."""
    pts, tri, poly = uv_sphere_with_port(radius, port)
    scene = Scene([MeshData("sphere", pts, tri, reflectance=float(rho))])
    wall = area_of(pts, tri)
    c = poly.mean(axis=0)
    a_port = area_of(np.concatenate([poly, [c]]),
                     np.stack([np.arange(len(poly)), (np.arange(len(poly)) + 1) % len(poly),
                               np.full(len(poly), len(poly))], 1))
    A = wall + a_port
    flux = 4 * np.pi * intensity
    # the share of the isotropic source's flux leaving directly: the port's solid angle / 4 pi
    f_d = _polygon_solid_angle(np.zeros(3), poly) / (4 * np.pi)
    e_i = rho * flux * (1 - f_d) / (A * (1 - rho * (1 - a_port / A)))
    b = rho * (intensity / radius ** 2 + e_i)
    w = np.linspace(-0.5, 0.5, n_side) * 2 * distance
    X, Y = np.meshgrid(w, w, indexing="ij")
    z = c[2] + distance
    x = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1)
    n = np.tile([0.0, 0.0, -1.0], (len(x), 1))
    ref = b * point_polygon_form_factor(x, n, poly)
    case = HardCase(scene, [isotropic([0.0, 0.0, 0.0], intensity)], x, n, flux, A, float(rho))
    return case, ref


def _polygon_solid_angle(o, poly):
    """Solid angle [sr] of the planar convex polygon ``poly`` seen from ``o`` (fan of
    triangles, Van Oosterom-Strackee)."""
    c = poly.mean(axis=0) - o
    total = 0.0
    for i in range(len(poly)):
        a, b = poly[i] - o, poly[(i + 1) % len(poly)] - o
        la, lb, lc = np.linalg.norm(a), np.linalg.norm(b), np.linalg.norm(c)
        num = abs(np.dot(a, np.cross(b, c)))
        den = la * lb * lc + np.dot(a, b) * lc + np.dot(a, c) * lb + np.dot(b, c) * la
        total += 2 * np.arctan2(num, den)
    return total


#: Sensor depths [m] into a plate gap, measured from its rim (:func:`plate_gap`).
GAP_DEPTHS = (0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3)


def plate_gap(gap: float, rho: float = 0.5, side: float = 0.6, thickness: float = 0.02,
              intensity: float = 100.0) -> HardCase:
    """Two horizontal square slabs (closed boxes, ``side`` x ``side`` x ``thickness`` [m]) one
    above the other with an air gap of ``gap`` [m], in the middle of a closed 3 x 3 x 2.5 m
    room; everything of reflectance ``rho``; an isotropic source of ``intensity`` [cd] at
    (1.2, 1.4, 2.2), above the slabs and off their axis, so no direct light enters the gap
    deeper than its rim. Sensors, in this order: on the lower slab's top face facing up, then
    on the upper slab's bottom face facing down, each at :data:`GAP_DEPTHS` from the rim
    (x = 1.2 + depth, y = 1.5); then two bright references -- the upper slab's top (facing up)
    and the floor at (0.5, 0.5) -- so that the point-by-point threshold (1e-3 of the scene's
    maximum) has a scale."""
    from radiosity.geometry import box_mesh

    lo = 1.5 - 0.5 * side
    z0 = 0.8
    room = box_mesh("room", [0, 0, 0], [3, 3, 2.5], n=2, inward=True, reflectance=float(rho))
    lower = box_mesh("lower", [lo, lo, z0 - thickness], [lo + side, lo + side, z0],
                     reflectance=float(rho))
    upper = box_mesh("upper", [lo, lo, z0 + gap], [lo + side, lo + side, z0 + gap + thickness],
                     reflectance=float(rho))
    scene = Scene([room, lower, upper])
    d = np.asarray(GAP_DEPTHS, float)
    d = d[d <= 0.5 * side]
    k = len(d)
    bottom = np.stack([lo + d, np.full(k, 1.5), np.full(k, z0)], 1)
    top = np.stack([lo + d, np.full(k, 1.5), np.full(k, z0 + gap)], 1)
    refs = np.array([[1.5, 1.5, z0 + gap + thickness], [0.5, 0.5, 0.0]])
    x = np.concatenate([bottom, top, refs])
    n = np.concatenate([np.tile([0.0, 0.0, 1.0], (k, 1)), np.tile([0.0, 0.0, -1.0], (k, 1)),
                        np.tile([0.0, 0.0, 1.0], (2, 1))])
    area = sum(area_of(m.points, m.triangles) for m in scene)
    return HardCase(scene, [isotropic([1.2, 1.4, 2.2], intensity)], x, n,
                    4 * np.pi * intensity, area, float(rho))


def capped_cylinder(radius: float, z0: float, z1: float, n_seg: int, n_ring: int,
                    n_cap: int = 6, outward: bool = True):
    """Closed capped cylinder about +Z ``(points, triangles)``: the side in ``n_ring`` rings of
    ``n_seg`` segments, each cap in ``n_cap`` concentric rings; normals out (``outward``) or in."""
    u = 2 * np.pi * np.arange(n_seg) / n_seg
    ring = np.stack([radius * np.cos(u), radius * np.sin(u)], 1)
    zs = np.linspace(z0, z1, n_ring + 1)
    pts = [np.concatenate([ring, np.full((n_seg, 1), z)], 1) for z in zs]
    i = np.arange(n_seg)
    j = (i + 1) % n_seg
    tri = []
    for k in range(n_ring):
        a, b = k * n_seg + i, k * n_seg + j
        tri += [np.stack([a, b, b + n_seg], 1), np.stack([a, b + n_seg, a + n_seg], 1)]
    base = (n_ring + 1) * n_seg
    for z, up in ((z0, False), (z1, True)):
        cap = [np.array([[0.0, 0.0, z]])]
        cap += [np.concatenate([ring * q / n_cap, np.full((n_seg, 1), z)], 1)
                for q in range(1, n_cap + 1)]
        ct = [np.stack([np.zeros(n_seg, np.int64), 1 + i, 1 + j], 1)]
        for q in range(1, n_cap):
            o0, o1 = 1 + (q - 1) * n_seg, 1 + q * n_seg
            ct += [np.stack([o0 + i, o1 + i, o1 + j], 1), np.stack([o0 + i, o1 + j, o0 + j], 1)]
        ct = np.concatenate(ct) + base
        tri.append(ct if up else ct[:, [0, 2, 1]])
        pts += cap
        base += 1 + n_cap * n_seg
    tri = np.concatenate(tri)
    return np.concatenate(pts), (tri if outward else tri[:, [0, 2, 1]])


def thin_walled_pot(wall: float, lamp_inside: bool = False, radius: float = 0.15,
                    height: float = 0.3, rho: float = 0.6, intensity: float = 100.0,
                    n_sensors: int = 60, seed: int = 0) -> HardCase:
    """A closed capped cylinder with walls ``wall`` [m] thick (outer surface facing out, inner
    facing its cavity; 96 segments) standing on a 2 x 2 m floor (rho 0.5), an isotropic
    source of ``intensity`` [cd] 1.2 m above and off the axis -- or at the cavity's centre
    (``lamp_inside``). Sensors: ``n_sensors`` on the cavity's surfaces (inner side, inner
    floor, inner ceiling, a third each, 0.1 mm off them), then a third as many on the outer
    side: with the lamp outside the cavity's are the light that crosses the wall (truth 0)."""
    from radiosity.geometry import grid_mesh

    po, to = capped_cylinder(radius, 0.0, height, 96, 12)
    pi_, ti = capped_cylinder(radius - wall, wall, height - wall, 96, 12, outward=False)
    pot = MeshData("pot", np.concatenate([po, pi_]), np.concatenate([to, ti + len(po)]),
                   reflectance=float(rho))
    floor = grid_mesh("floor", [-1, -1, 0], [2, 0, 0], [0, 2, 0], 2, 2, reflectance=0.5)
    scene = Scene([pot, floor])
    rng = np.random.default_rng(seed)
    m = n_sensors // 3
    off = 1e-4
    ri = radius - wall - off
    a = rng.uniform(0, 2 * np.pi, m)
    z = rng.uniform(wall + 0.02, height - wall - 0.02, m)
    side = np.stack([ri * np.cos(a), ri * np.sin(a), z], 1)
    side_n = -np.stack([np.cos(a), np.sin(a), np.zeros(m)], 1)
    rr = np.sqrt(rng.uniform(0, 1, m)) * (radius - wall - 0.02)
    b = rng.uniform(0, 2 * np.pi, m)
    disc = np.stack([rr * np.cos(b), rr * np.sin(b)], 1)
    bottom = np.concatenate([disc, np.full((m, 1), wall + off)], 1)
    top = np.concatenate([disc, np.full((m, 1), height - wall - off)], 1)
    outer = np.stack([(radius + off) * np.cos(a), (radius + off) * np.sin(a), z], 1)
    x = np.concatenate([side, bottom, top, outer])
    n = np.concatenate([side_n, np.tile([0.0, 0.0, 1.0], (m, 1)), np.tile([0.0, 0.0, -1.0], (m, 1)),
                        -side_n])
    lamp = [0.0, 0.0, 0.5 * height] if lamp_inside else [0.3, 0.2, 1.2]
    area = sum(area_of(mm.points, mm.triangles) for mm in scene)
    return HardCase(scene, [isotropic(lamp, intensity)], x, n, 4 * np.pi * intensity, area,
                    float(rho))
