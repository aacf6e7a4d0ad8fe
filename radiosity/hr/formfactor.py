"""Form factors between points and triangles, and between triangles (unoccluded).

Conventions: world metres; triangles are ``(k, 3, 3)`` vertex arrays wound counter-clockwise seen
from their front; a receiver is a point ``x`` with unit normal ``n`` (the side it receives on).

* :func:`point_triangle` -- the differential (point-to-area) form factor from ``x`` to a whole
  triangle, *exact* for an unoccluded planar Lambertian sender: Lambert's contour integral
  ``F = 1/(2 pi) sum_k angle_k (n . g_k)`` over the triangle's edges, after clipping the triangle
  against the receiver's tangent plane (Sutherland-Hodgman, <= 4 vertices). A sender whose front
  does not face ``x`` gives 0 (one-sided senders).
* :func:`point_disc_approx` -- ``cos cos A / (pi r^2)``, the far-field estimate (for checks).
* :func:`triangle_triangle` -- area-to-area form factor by receiver-side quadrature of the exact
  point-to-triangle integrand (degree-2 rule on a ``4^levels`` split of the receiver): for tests
  and references (reciprocity, closed forms).

References: Hanrahan, Salzman & Aupperle 1991; Baum, Rushmeier & Winget 1989 (analytic
point-to-polygon form factor with horizon clipping).
"""

from __future__ import annotations

import numpy as np

from ..compiled import enabled

__all__ = ["point_triangle", "point_disc_approx", "triangle_triangle", "QUAD_BARY",
           "subdivide_triangles"]

#: Degree-2 exact rule on a triangle: three points at barycentrics (2/3, 1/6, 1/6) and
#: permutations, equal weights 1/3. Used for receiver-side quadrature everywhere.
QUAD_BARY = np.array([[2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]])


#: Calls of at least this many rows run compiled (:func:`.gather_kernels.point_triangle_rows`,
#: the same maths, ~10x faster) once the compiled loops are on (:func:`radiosity.compiled.enable`);
#: a sensor solve, which does not load numba, keeps the numpy form.
COMPILED_ROWS = 64


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def _arc(n0, n1, n2, px, py, pz, qx, qy, qz):
    """Signed contour term ``angle(p, q) * n . (p x q)/|p x q|`` of unit vectors ``p, q``
    (component arrays, like ``n0, n1, n2``)."""
    cx = py * qz - pz * qy
    cy = pz * qx - px * qz
    cz = px * qy - py * qx
    sn = np.sqrt(cx * cx + cy * cy + cz * cz)
    ang = np.arctan2(sn, px * qx + py * qy + pz * qz)
    ok = sn > 1e-300
    return np.where(ok, ang * (n0 * cx + n1 * cy + n2 * cz) / np.where(ok, sn, 1.0), 0.0)


def _unit(px, py, pz):
    """``p / |p|`` of component arrays (a zero vector stays zero)."""
    ln = np.sqrt(px * px + py * py + pz * pz)
    ln = np.where(ln > 0, ln, 1.0)
    return px / ln, py / ln, pz / ln


def point_triangle(x: np.ndarray, n: np.ndarray, tri: np.ndarray, chunk: int = 8192) -> np.ndarray:
    """Exact unoccluded point-to-triangle form factor (dimensionless), vectorised.

    Parameters
    ----------
    x : (k, 3) receiver points [m].
    n : (k, 3) unit receiver normals.
    tri : (k, 3, 3) sender triangles (front = CCW); row ``i`` pairs with ``x[i]``.

    Returns
    -------
    (k,) F in [0, 1]: irradiance at ``x`` per unit exitance of a uniform Lambertian sender.

    The triangle is clipped to the receiver's upper half-space: each edge keeps its part above
    the tangent plane, and the contour is closed along the horizon from the exit point to the
    entry point (that arc lies in the tangent plane, so it enters the sum like any other edge).
    """
    x = np.asarray(x, dtype=float)
    n = np.asarray(n, dtype=float)
    tri = np.asarray(tri, dtype=float)
    k = len(x)
    if k >= COMPILED_ROWS and enabled():  # numba loaded anyway (a lightmap solve's)
        from .gather_kernels import point_triangle_rows

        return point_triangle_rows(np.ascontiguousarray(x), np.ascontiguousarray(n),
                                   np.ascontiguousarray(tri))
    if k > chunk:  # cache-sized pieces: ~1.6x faster than one large batch
        return np.concatenate([_point_triangle(x[s:s + chunk], n[s:s + chunk], tri[s:s + chunk])
                               for s in range(0, k, chunk)])
    return _point_triangle(x, n, tri)


def _point_triangle(x: np.ndarray, n: np.ndarray, tri: np.ndarray) -> np.ndarray:
    # component-major (vertex, coordinate, row): every operation runs on contiguous (k,)
    # arrays, ~1.4x faster than row-major (k, 3) with its broadcasts and transposes
    k = len(x)
    if k == 0:
        return np.zeros(0)
    T = tri.transpose(1, 2, 0)
    R = T - x.T[None]                                            # (3, 3, k) relative to x
    n0, n1, n2 = np.ascontiguousarray(n.T)
    e1 = T[1] - T[0]
    e2 = T[2] - T[0]
    front = ((e1[1] * e2[2] - e1[2] * e2[1]) * R[0, 0] + (e1[2] * e2[0] - e1[0] * e2[2]) * R[0, 1]
             + (e1[0] * e2[1] - e1[1] * e2[0]) * R[0, 2]) < 0     # x in front of the sender
    d = R[:, 0] * n0 + R[:, 1] * n1 + R[:, 2] * n2               # (3, k) heights above the plane
    scale = np.abs(R).reshape(9, k).max(axis=0) + 1e-300
    above = d > 1e-12 * scale
    U = [_unit(*R[v]) for v in range(3)]
    total = np.zeros(k)
    exit_p = entry_p = (np.zeros(k),) * 3
    crossing = np.zeros(k, dtype=bool)
    for e in range(3):
        a, b = e, (e + 1) % 3
        aa, ab = above[a], above[b]
        cross = aa != ab
        da, db = d[a], d[b]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(cross, da / (da - db), 0.0)
        iu = _unit(*(R[a] + t * (R[b] - R[a])))
        start = [np.where(aa, U[a][c], iu[c]) for c in range(3)]
        end = [np.where(ab, U[b][c], iu[c]) for c in range(3)]
        total += np.where(aa | ab, _arc(n0, n1, n2, *start, *end), 0.0)
        ex = aa & ~ab
        en = ~aa & ab
        exit_p = [np.where(ex, iu[c], exit_p[c]) for c in range(3)]
        entry_p = [np.where(en, iu[c], entry_p[c]) for c in range(3)]
        crossing |= cross
    total += np.where(crossing, _arc(n0, n1, n2, *exit_p, *entry_p), 0.0)
    f = np.abs(total) / (2 * np.pi)
    ok = front & above.any(axis=0)
    return np.where(ok, np.minimum(f, 1.0), 0.0)


def _point_triangle_reference(x: np.ndarray, n: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Exact unoccluded point-to-triangle form factor (dimensionless), vectorised.

    Parameters
    ----------
    x : (k, 3) receiver points [m].
    n : (k, 3) unit receiver normals.
    tri : (k, 3, 3) sender triangles (front = CCW); row ``i`` pairs with ``x[i]``.

    Returns
    -------
    (k,) F in [0, 1]: the fraction of the light leaving a uniform Lambertian sender's front
    (per unit exitance) that arrives per unit area at ``x`` -- i.e. irradiance = F * exitance.
    """
    x = np.asarray(x, dtype=float)
    n = np.asarray(n, dtype=float)
    tri = np.asarray(tri, dtype=float)
    k = len(x)
    if k == 0:
        return np.zeros(0)
    # one-sided sender: x must be in front of the sender's plane
    ns = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    front = _dot(ns, x - tri[:, 0]) > 0
    rel = tri - x[:, None, :]                       # (k, 3, 3) vertices relative to x
    d = _dot(rel, n[:, None, :])                    # (k, 3) heights above the tangent plane
    scale = np.max(np.abs(rel), axis=(1, 2)) + 1e-300
    tiny = 1e-12 * scale
    inside = d > tiny[:, None]
    # candidate contour: v0, I01, v1, I12, v2, I20 (cyclic order preserved)
    cand = np.zeros((k, 6, 3))
    valid = np.zeros((k, 6), dtype=bool)
    for e in range(3):
        a, b = e, (e + 1) % 3
        cand[:, 2 * e] = rel[:, a]
        valid[:, 2 * e] = inside[:, a]
        cross = inside[:, a] != inside[:, b]
        da, db = d[:, a], d[:, b]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(cross, da / (da - db), 0.0)
        cand[:, 2 * e + 1] = rel[:, a] + t[:, None] * (rel[:, b] - rel[:, a])
        valid[:, 2 * e + 1] = cross
    # compact the valid vertices to the front (stable), pad with the first vertex
    order = np.argsort(~valid, axis=1, kind="stable")
    cand = np.take_along_axis(cand, order[:, :, None], axis=1)
    count = valid.sum(axis=1)
    poly = cand[:, :4].copy()
    first = poly[:, 0]
    for j in range(4):
        pad = j >= count
        poly[pad, j] = first[pad]
    length = np.linalg.norm(poly, axis=2)
    unit = poly / np.where(length > 0, length, 1.0)[:, :, None]
    nxt = np.roll(unit, -1, axis=1)
    cr = np.cross(unit, nxt)
    sin = np.linalg.norm(cr, axis=2)
    cos = np.clip(_dot(unit, nxt), -1.0, 1.0)
    ang = np.arctan2(sin, cos)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(sin > 1e-300, _dot(cr, n[:, None, :]) / sin, 0.0)
    f = np.abs((ang * g).sum(axis=1)) / (2 * np.pi)
    ok = front & (count >= 3)
    return np.where(ok, np.minimum(f, 1.0), 0.0)


def point_disc_approx(x: np.ndarray, n: np.ndarray, c: np.ndarray, ns: np.ndarray,
                      area: np.ndarray) -> np.ndarray:
    """Far-field point-to-area estimate ``max(0,cos_r) max(0,cos_s) A / (pi r^2)``.

    ``x, n`` (k, 3) receiver; ``c, ns`` (k, 3) sender centroid and unit normal; ``area`` (k,).
    """
    d = np.asarray(c, float) - np.asarray(x, float)
    r2 = _dot(d, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        cr = np.maximum(0.0, _dot(n, d)) / np.sqrt(r2)
        cs = np.maximum(0.0, -_dot(ns, d)) / np.sqrt(r2)
        f = cr * cs * area / (np.pi * r2)
    return np.where(r2 > 0, f, 0.0)


def subdivide_triangles(tri: np.ndarray, levels: int = 1) -> np.ndarray:
    """Split each triangle ``(k, 3, 3)`` 1 -> 4 by edge midpoints, ``levels`` times.

    Returns ``(k * 4**levels, 3, 3)``; children keep their parent's winding and are grouped by
    parent (parent ``i`` owns rows ``i*4**levels .. (i+1)*4**levels - 1``).
    """
    t = np.asarray(tri, dtype=float)
    for _ in range(levels):
        v0, v1, v2 = t[:, 0], t[:, 1], t[:, 2]
        m01, m12, m20 = 0.5 * (v0 + v1), 0.5 * (v1 + v2), 0.5 * (v2 + v0)
        t = np.stack([np.stack([v0, m01, m20], 1), np.stack([m01, v1, m12], 1),
                      np.stack([m20, m12, v2], 1), np.stack([m01, m12, m20], 1)], axis=1)
        t = t.reshape(-1, 3, 3)
    return t


def triangle_triangle(recv: np.ndarray, send: np.ndarray, levels: int = 4) -> float:
    """Area-to-area form factor F(recv -> send) of two triangles ``(3, 3)``, unoccluded.

    The sender is integrated exactly (contour integral), the receiver with the degree-2 rule on
    ``4**levels`` sub-triangles. Converges as the receiver split is refined, also for adjacent
    triangles (integrable 1/r singularity at a shared edge).
    """
    sub = subdivide_triangles(np.asarray(recv, float)[None], levels)
    nrm = np.cross(sub[:, 1] - sub[:, 0], sub[:, 2] - sub[:, 0])
    area = 0.5 * np.linalg.norm(nrm, axis=1)
    nrm = nrm / (2 * area)[:, None]
    pts = np.einsum("qj,kjc->kqc", QUAD_BARY, sub).reshape(-1, 3)
    nn = np.repeat(nrm, 3, axis=0)
    s = np.broadcast_to(np.asarray(send, float), (len(pts), 3, 3))
    f = point_triangle(pts, nn, s).reshape(-1, 3).mean(axis=1)
    return float((f * area).sum() / area.sum())
