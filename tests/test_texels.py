"""Texel rasterisation: positions on the surface, conservative coverage, ring, samples."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.atlas import build_atlas
from radiosity.geometry import box_mesh
from radiosity.lightmap import texel_centre_uv, uv_to_texel
from radiosity.texels import closest_point_barycentric, rasterize, texel_samples


@pytest.fixture(scope="module")
def room():
    mesh = box_mesh("room", [0, 0, 0], [2, 1.5, 1.2], 3, inward=True)
    atlas = build_atlas(mesh, 0.04)
    return mesh, atlas, rasterize(mesh, atlas, inset=1e-6)


def random_surface_points(mesh, k, rng):
    a = mesh.areas
    tri = rng.choice(len(a), k, p=a / a.sum())
    r1, r2 = rng.random(k), rng.random(k)
    s = np.sqrt(r1)
    bary = np.column_stack([1 - s, s * (1 - r2), s * r2])
    return tri, bary


def test_closest_point_matches_brute_force():
    rng = np.random.default_rng(0)
    k = 300
    a, b, c = rng.normal(size=(3, k, 2))
    p = rng.normal(size=(k, 2)) * 2
    bary, dist, raw = closest_point_barycentric(p, a, b, c)
    assert np.all(bary >= -1e-12) and np.allclose(bary.sum(1), 1)
    # brute force over a dense barycentric lattice
    g = np.linspace(0, 1, 121)
    u, v = np.meshgrid(g, g, indexing="ij")
    ok = u + v <= 1
    u, v = u[ok], v[ok]
    pts = a[:, None] + u[None, :, None] * (b - a)[:, None] + v[None, :, None] * (c - a)[:, None]
    brute = np.linalg.norm(pts - p[:, None], axis=2).min(axis=1)
    assert np.all(dist <= brute + 1e-12)
    assert np.all(dist >= brute - 0.02 * np.linalg.norm(b - a, axis=1).max())
    np.testing.assert_allclose(raw[:, :1] * a + raw[:, 1:2] * b + raw[:, 2:] * c, p, atol=1e-9)


def test_positions_lie_on_their_triangles(room):
    mesh, atlas, ts = room
    P = mesh.points[mesh.triangles[ts.triangle]]
    # on the plane
    off = np.einsum("ij,ij->i", ts.position - P[:, 0], ts.normal)
    assert np.abs(off).max() < 1e-9
    # inside the triangle (the clipped centre), barycentrics in [0, 1]
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    rel = ts.position - P[:, 0]
    G = np.stack([e1, e2], axis=2)
    bc = np.linalg.solve(np.einsum("kji,kjl->kil", G, G), np.einsum("kji,kj->ki", G, rel)[..., None])[..., 0]
    assert bc.min() > -1e-9 and (bc.sum(1)).max() < 1 + 1e-9
    # texels whose centre is inside keep it exactly; the unclipped centre is on the plane
    inside = ts.distance == 0
    np.testing.assert_allclose(ts.position[inside], ts.position_centre[inside], atol=1e-5)
    off_c = np.einsum("ij,ij->i", ts.position_centre - P[:, 0], ts.normal)
    assert np.abs(off_c).max() < 1e-9
    np.testing.assert_allclose(ts.normal, mesh.normals[ts.triangle])


def test_centre_maps_back_to_texel_centre_uv(room):
    mesh, atlas, ts = room
    P = mesh.points[mesh.triangles[ts.triangle]]
    U = atlas.triangle_uv[ts.triangle]
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    G = np.stack([e1, e2], axis=2)
    rel = ts.position_centre - P[:, 0]
    bc = np.linalg.solve(np.einsum("kji,kjl->kil", G, G), np.einsum("kji,kj->ki", G, rel)[..., None])[..., 0]
    uv = U[:, 0] + bc[:, :1] * (U[:, 1] - U[:, 0]) + bc[:, 1:] * (U[:, 2] - U[:, 0])
    np.testing.assert_allclose(uv, texel_centre_uv(ts.rows, ts.cols, atlas.width, atlas.height), atol=1e-6)


def test_coverage_and_bilinear_footprint(room):
    mesh, atlas, ts = room
    # coverage integrates to the charts' area in texels (~ surface area / texel_size^2)
    tx = atlas.triangle_uv * [atlas.width, atlas.height]
    e1, e2 = tx[:, 1] - tx[:, 0], tx[:, 2] - tx[:, 0]
    uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    assert ts.coverage.sum() == pytest.approx(uv_area, rel=2e-3)
    assert uv_area == pytest.approx(mesh.area / atlas.texel_size ** 2, rel=0.05)
    assert ts.coverage.max() <= 1 and (ts.coverage == 0).sum() > 0  # the ring
    # every random surface point's four bilinear texels carry a value (conservative + ring)
    rng = np.random.default_rng(1)
    tri, bary = random_surface_points(mesh, 5000, rng)
    uv = np.einsum("ij,ijk->ik", bary, atlas.triangle_uv[tri])
    have = np.zeros((atlas.height, atlas.width), bool)
    have[ts.rows, ts.cols] = True
    x = uv[:, 0] * atlas.width - 0.5
    y = (1 - uv[:, 1]) * atlas.height - 0.5
    for dx in (0, 1):
        for dy in (0, 1):
            c = np.clip(np.floor(x).astype(int) + dx, 0, atlas.width - 1)
            r = np.clip(np.floor(y).astype(int) + dy, 0, atlas.height - 1)
            assert have[r, c].all()
    # the texel containing each point is owned by a triangle of the same chart
    r, c = uv_to_texel(uv, atlas.width, atlas.height)
    idx = np.full((atlas.height, atlas.width), -1)
    idx[ts.rows, ts.cols] = np.arange(len(ts))
    owner = ts.triangle[idx[r, c]]
    assert np.all(atlas.chart_of_triangle[owner] == atlas.chart_of_triangle[tri])


def test_border_texel_is_clipped_onto_the_surface():
    """A single right triangle: texels along its hypotenuse have centres off the triangle; their
    positions are clipped onto it (never beyond it, e.g. behind a wall standing at the edge),
    while the unclipped centres continue its plane."""
    from radiosity.geometry import MeshData
    tri = MeshData("t", [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    atlas = build_atlas(tri, 0.05)
    ts = rasterize(tri, atlas, inset=1e-4)
    outside = ts.distance > 1e-3
    assert outside.sum() > 15
    p, c = ts.position, ts.position_centre
    assert np.all(p[:, :2] >= -1e-12) and np.all(p[:, 0] + p[:, 1] <= 1 + 1e-12)
    assert np.all(c[outside, 0] + c[outside, 1] > 1 + 1e-4)    # beyond the hypotenuse
    gap = 1 - p[outside, 0] - p[outside, 1]                   # clipped just inside it
    assert gap.min() > 0 and gap.max() < 2e-4
    assert np.abs(p[:, 2]).max() == 0 and np.abs(c[:, 2]).max() == 0


def test_texel_samples_are_stratified_deterministic_and_on_surface(room):
    mesh, atlas, ts = room
    which = np.arange(0, len(ts), 37)
    s1 = texel_samples(mesh, atlas, ts, which, 3, seed=4)
    s2 = texel_samples(mesh, atlas, ts, which, 3, seed=4)
    s3 = texel_samples(mesh, atlas, ts, which, 3, seed=5)
    assert len(s1.owner) == 9 * len(which)
    np.testing.assert_array_equal(s1.position, s2.position)
    assert not np.array_equal(s1.position, s3.position)
    P = mesh.points[mesh.triangles[s1.triangle]]
    assert np.abs(np.einsum("ij,ij->i", s1.position - P[:, 0], s1.normal)).max() < 1e-9
    # samples stay within about one texel of their texel's position
    assert np.linalg.norm(s1.position - ts.position[s1.owner], axis=1).max() < 1.5 * np.sqrt(2) * 0.04
    # interior texels: the 9 samples of a texel spread over it (stratified)
    inner = np.flatnonzero(ts.distance[which] == 0)[:50]
    for i in inner[:10]:
        pts = s1.position[s1.owner == which[i]]
        assert np.ptp(pts, axis=0).max() > 0.4 * 0.04
