"""bake_direct end to end (numeric side): lightmap readback vs direct evaluation, shadows,
leaks, hard cases, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.atlas import TexelBudgetError
from radiosity.bake import auto_texel_size, bake_direct
from radiosity.direct import direct_illuminance
from radiosity.geometry import MeshData, box_mesh, grid_mesh
from radiosity.lightmap import read_lightmap, sample_lightmap, write_lightmap
from radiosity.lights import PointLuminaire


def iso(cd):
    return lambda d: np.full(np.shape(d)[:-1], float(cd))


def surface_points(mesh, k, rng, tri=None):
    a = mesh.areas * ~mesh.degenerate
    if tri is None:
        tri = rng.choice(len(a), k, p=a / a.sum())
    r1, r2 = rng.random(len(tri)), rng.random(len(tri))
    s = np.sqrt(r1)
    bary = np.column_stack([1 - s, s * (1 - r2), s * r2])
    pts = np.einsum("ij,ijk->ik", bary, mesh.points[mesh.triangles[tri]])
    return tri, bary, pts


def near_border(mb, tri, bary, texels=1.0):
    """Points within ``texels`` of their chart's border (distance to the triangle's UV edges
    that are not shared with another triangle of the chart)."""
    uvt = mb.atlas.triangle_uv[tri] * [mb.atlas.width, mb.atlas.height]
    p = np.einsum("ij,ijk->ik", bary, uvt)
    d = np.full(len(tri), np.inf)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a, b = uvt[:, i], uvt[:, j]
        e = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, e) / np.einsum("ij,ij->i", e, e), 0, 1)
        d = np.minimum(d, np.linalg.norm(p - (a + t[:, None] * e), axis=1))
    return d < texels


@pytest.fixture(scope="module")
def room_bake(tmp_path_factory):
    """A 4 x 3 x 2.5 m room (inward box) with a block on the floor, one isotropic light."""
    room = box_mesh("room", [0, 0, 0], [4, 3, 2.5], 2, inward=True)
    block = box_mesh("block", [1.5, 1.0, 0.0], [2.3, 1.8, 0.7], 1)
    light = PointLuminaire("L", [2.2, 1.6, 2.3], np.eye(3), iso(1200.0))
    res = bake_direct([room, block], [light], texel_size=0.04, quality="default", seed=3)
    out = tmp_path_factory.mktemp("maps")
    files = []
    for mb in res.meshes:
        files.append(write_lightmap(out / f"{mb.name}.exr", mb.image, mb.valid, prim=f"/World/{mb.name}"))
    return [room, block], light, res, files


def test_lightmap_readback_matches_direct_evaluation(room_bake):
    meshes, light, res, files = room_bake
    rng = np.random.default_rng(11)
    for mesh, mb, f in zip(meshes, res.meshes, files):
        lm = read_lightmap(f)
        np.testing.assert_array_equal(lm.image[mb.valid], mb.image[mb.valid])
        tri, bary, pts = surface_points(mesh, 4000, rng)
        uv = np.einsum("ij,ijk->ik", bary, mb.atlas.triangle_uv[tri])
        got = sample_lightmap(lm.image, uv)
        ref = direct_illuminance(pts, mesh.normals[tri], [light], res.occluders)
        lit = ref > 1.0
        assert lit.sum() > 500
        rel = np.abs(got[lit] - ref[lit]) / ref[lit]
        assert np.median(rel) < 0.01, mesh.name
        # points within one texel of a chart border (gutters and ring in the footprint)
        border = near_border(mb, tri, bary) & lit
        assert border.sum() > 100
        rel_b = np.abs(got[border] - ref[border]) / ref[border]
        assert np.median(rel_b) < 0.01, mesh.name
        # dark points stay dark where no shadow edge is near: the block's underside, the
        # floor under the block
        dark = ref == 0
        if dark.any():
            assert np.median(got[dark]) < 0.01 * np.median(ref[lit])


def test_floor_texels_match_point_over_plane(room_bake):
    """Floor texel values (centres inside the floor, away from the block's shadow) are
    E = I cos(theta) / d^2 at the texel centre: within 0.5% (isotropic source)."""
    meshes, light, res, _ = room_bake
    mb = res.meshes[0]
    ts = mb.texels
    floor = (np.abs(ts.normal[:, 2] - 1) < 1e-9) & (ts.distance == 0)
    p = ts.position_centre[floor]
    d = np.linalg.norm(p - light.position, axis=1)
    truth = 1200.0 * (light.position[2] - p[:, 2]) / d ** 3
    got = mb.direct[floor]
    # texels the block's shadow cannot reach: outside the block's shadow footprint on the floor
    x0, x1, y0, y1 = 1.5, 2.3, 1.0, 1.8
    far = (p[:, 0] < x0 - 1.3) | (p[:, 0] > x1 + 1.3) | (p[:, 1] < y0 - 1.3) | (p[:, 1] > y1 + 1.3)
    assert far.sum() > 1000
    np.testing.assert_allclose(got[far], truth[far], rtol=5e-3)


def test_shadow_edge_texels_are_fractional_and_inside_outside(room_bake):
    meshes, light, res, _ = room_bake
    mb = res.meshes[0]
    assert mb.stats["edge_texels"] > 50
    ts = mb.texels
    floor = (np.abs(ts.normal[:, 2] - 1) < 1e-9) & (ts.distance == 0)
    p = ts.position_centre[floor]
    d = np.linalg.norm(p - light.position, axis=1)
    truth_u = 1200.0 * (light.position[2] - p[:, 2]) / d ** 3
    frac = mb.direct[floor] / truth_u
    # some texels straddle the shadow edge: fraction strictly between 0 and 1
    assert ((frac > 0.05) & (frac < 0.95)).sum() > 20
    # the geometric shadow of the block's top face (z = 0.7) on the floor: the point under the
    # block's top edge x = 2.3 projects, from the light at x = 2.2, to x = 2.2 + 0.1 * 2.3/1.6
    xs = 2.2 + (2.3 - 2.2) * 2.3 / (2.3 - 0.7)
    # sensors just inside / outside that edge, on the floor at y = 1.4 (middle of the block)
    pts = np.array([[xs - 0.01, 1.4, 0.0], [xs + 0.01, 1.4, 0.0]])
    e = direct_illuminance(pts, [[0, 0, 1.0]] * 2, [light], res.occluders)
    assert e[0] == 0 and e[1] > 100


def test_no_light_leak_through_a_thin_wall():
    """A floor running under a 2 mm wall; the light is on one side only. Texels whose centre is
    on the dark side read 0, though texels (4 cm) are 20x thicker than the wall."""
    floor = grid_mesh("floor", [0, 0, 0], [2, 0, 0], [0, 1, 0])
    wall = box_mesh("wall", [0.999, -5, 0], [1.001, 6, 10])
    light = PointLuminaire("L", [0.5, 0.5, 1.0], np.eye(3), iso(100.0))
    res = bake_direct([floor, wall], [light], texel_size=0.04, quality="default")
    mb = res.meshes[0]
    x = mb.texels.position_centre[:, 0]
    dark_side = x > 1.001
    lit_side = x < 0.999
    assert dark_side.sum() > 200 and lit_side.sum() > 200
    assert np.all(mb.direct[dark_side] == 0)
    assert np.all(mb.direct[lit_side & (x < 0.95)] > 0)
    # the wall's far face gets nothing, its near face is lit
    mw = res.meshes[1]
    far_face = mw.texels.normal[:, 0] > 0.5
    near_face = mw.texels.normal[:, 0] < -0.5
    assert np.all(mw.direct[far_face] == 0)
    assert np.median(mw.direct[near_face & (mw.texels.position[:, 2] < 2)]) > 1


def test_single_and_double_sided_inverted_meshes():
    """A ceiling-like plate with normals pointing up, lit from below: single-sided reads 0,
    double-sided reads E = I cos / d^2 on its (back) face."""
    plate1 = grid_mesh("single", [0, 0, 2], [1, 0, 0], [0, 1, 0], 2, 2)  # normal +Z
    plate2 = grid_mesh("double", [2, 0, 2], [1, 0, 0], [0, 1, 0], 2, 2, double_sided=True)
    light = PointLuminaire("L", [1.5, 0.5, 1.0], np.eye(3), iso(100.0))
    res = bake_direct([plate1, plate2], [light], texel_size=0.05, quality="draft")
    assert np.all(res.meshes[0].direct == 0) and np.all(res.meshes[0].vertex_illuminance == 0)
    ts = res.meshes[1].texels
    p = ts.position_centre
    d = np.linalg.norm(p - light.position, axis=1)
    np.testing.assert_allclose(res.meshes[1].direct, 100.0 * 1.0 / d ** 3, rtol=1e-9)
    assert res.meshes[0].direct_back is None
    np.testing.assert_array_equal(res.meshes[1].direct_back, res.meshes[1].direct)  # all on the back


def test_partition_lit_from_both_sides_splits_front_and_back():
    wall = grid_mesh("wall", [0, -1, 0], [0, 2, 0], [0, 0, 2], 2, 2, double_sided=True)  # normal +X
    front = PointLuminaire("F", [1.0, 0, 1.0], np.eye(3), iso(100.0))
    backl = PointLuminaire("B", [-2.0, 0, 1.0], np.eye(3), iso(100.0))
    res = bake_direct([wall], [front, backl], texel_size=0.05, quality="draft")
    mb = res.meshes[0]
    p = mb.texels.position_centre
    df = np.linalg.norm(p - front.position, axis=1)
    db = np.linalg.norm(p - backl.position, axis=1)
    np.testing.assert_allclose(mb.direct - mb.direct_back, 100.0 * 1.0 / df ** 3, rtol=1e-9)
    np.testing.assert_allclose(mb.direct_back, 100.0 * 2.0 / db ** 3, rtol=1e-9)


def test_degenerate_triangles_and_empty_inputs():
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], float)
    m = MeshData("m", pts, [[0, 1, 2], [0, 2, 3], [0, 1, 4], [1, 1, 2]])
    bad = MeshData("only_bad", pts, [[0, 1, 4]])
    light = PointLuminaire("L", [0.5, 0.5, 1.0], np.eye(3), iso(100.0))
    res = bake_direct([m, bad], [light], texel_size=0.05, quality="draft")
    mb = res.meshes[0]
    assert np.all(np.isfinite(mb.image)) and mb.image.max() > 0
    assert np.all(np.isfinite(mb.vertex_illuminance))
    assert res.meshes[1].image.shape == (0, 0) and res.meshes[1].stats["texels"] == 0
    empty = bake_direct([], [light], quality="draft")
    assert empty.meshes == [] and empty.stats["texels"] == 0
    nolight = bake_direct([m], [], texel_size=0.05, quality="draft")
    assert np.all(nolight.meshes[0].image == 0)


@pytest.mark.parametrize("scale", [0.01, 1000.0])
def test_scale_invariance_cm_and_km(scale):
    """The same room at centimetre and kilometre scale, the light's intensity scaled by s^2:
    the same illuminance (within 0.5%), and still no self-shadowing."""
    room = box_mesh("room", np.zeros(3), np.array([4, 3, 2.5]) * scale, 2, inward=True)
    light = PointLuminaire("L", np.array([1.2, 1.7, 2.0]) * scale, np.eye(3), iso(500.0 * scale ** 2))
    res = bake_direct([room], [light], texel_size=0.08 * scale, quality="draft")
    mb = res.meshes[0]
    ts = mb.texels
    p = ts.position_centre / scale
    d = np.linalg.norm(p - light.position / scale, axis=1)
    cos = np.einsum("ij,ij->i", ts.normal, (light.position / scale - p)) / d
    truth = 500.0 * np.maximum(cos, 0) / d ** 2
    inside = ts.distance == 0
    np.testing.assert_allclose(mb.direct[inside], truth[inside], rtol=5e-3)
    assert np.all(mb.direct[inside & (truth > 0)] > 0)


def test_per_vertex_illuminance_on_a_fine_floor():
    floor = grid_mesh("floor", [-2, -2, 0], [4, 0, 0], [0, 4, 0], 20, 20)
    light = PointLuminaire("L", [0.3, 0.1, 1.5], np.eye(3), iso(300.0))
    res = bake_direct([floor], [light], texel_size=0.02, quality="draft")
    v = res.meshes[0].vertex_illuminance
    d = np.linalg.norm(floor.points - light.position, axis=1)
    truth = 300.0 * 1.5 / d ** 3
    np.testing.assert_allclose(v, truth, rtol=0.01)


def test_deterministic_progress_and_stats():
    room = box_mesh("room", [0, 0, 0], [3, 2, 2], 1, inward=True)
    block = box_mesh("block", [1, 0.5, 0], [1.6, 1.2, 0.8], 1)
    light = PointLuminaire("L", [1.5, 1.0, 1.9], np.eye(3), iso(500.0))
    calls = []
    a = bake_direct([room, block], [light], texel_size=0.05, seed=1,
                    progress=lambda ph, d, t: calls.append((ph, d, t)))
    b = bake_direct([room, block], [light], texel_size=0.05, seed=1)
    c = bake_direct([room, block], [light], texel_size=0.05, seed=2)
    for x, y in zip(a.meshes, b.meshes):
        np.testing.assert_array_equal(x.image, y.image)
    diff = a.meshes[0].direct != c.meshes[0].direct
    assert diff.any()  # the seed moves the shadow-edge samples ...
    edge_like = (a.meshes[0].direct > 0) & (a.meshes[0].direct < c.meshes[0].direct.max())
    assert diff.sum() <= a.meshes[0].stats["edge_texels"] and edge_like.any()  # ... only those
    phases = {p for p, _, _ in calls}
    assert {"occluders", "atlas", "texels", "direct", "shadow edges", "gutters"} <= phases
    s = a.stats
    assert s["meshes"] == 2 and s["lights"] == 1 and s["triangles"] == 24
    assert s["texels"] == sum(len(m.texels) for m in a.meshes)
    assert s["rays"] >= s["texels"] * 0.3
    assert set(s["seconds"]) >= {"atlas", "texels", "direct"}


def test_texel_budget_and_auto_size():
    room = box_mesh("room", [0, 0, 0], [4, 3, 2.5], 1, inward=True)
    light = PointLuminaire("L", [2, 1.5, 2.4], np.eye(3), iso(100.0))
    with pytest.raises(TexelBudgetError, match=r"GB"):
        bake_direct([room], [light], texel_size=0.001, max_texels=10_000_000, on_budget="raise")
    r = bake_direct([room], [light], texel_size=0.001, max_texels=50_000, quality="draft")
    assert r.texel_size > 0.001 and any("raised" in m for m in r.messages)
    assert r.stats["atlas_texels"] <= 50_000
    ts = auto_texel_size([room], 250_000)
    assert ts in (0.01, 0.02, 0.025, 0.05) and room.area / ts ** 2 <= 250_000
    with pytest.raises(ValueError, match="quality"):
        bake_direct([room], [light], quality="ultra")


def test_light_and_shadow_links():
    floor = grid_mesh("floor", [0, 0, 0], [2, 0, 0], [0, 2, 0])
    card = grid_mesh("card", [0.5, 1.5, 1.0], [1, 0, 0], [0, -1, 0])
    free = PointLuminaire("free", [1, 1, 2.0], np.eye(3), iso(100.0),
                          shadow_link=lambda name: name != "card")
    only_card = PointLuminaire("cardonly", [1, 1, 2.0], np.eye(3), iso(100.0),
                               light_link=lambda name: name == "card")
    res = bake_direct([floor, card], [free, only_card], texel_size=0.05, quality="draft")
    f = res.meshes[0]
    p = f.texels.position_centre
    d = np.linalg.norm(p - free.position, axis=1)
    # the floor sees `free` unshadowed (the card does not cast its shadow), not `cardonly`
    np.testing.assert_allclose(f.direct, 100.0 * 2.0 / d ** 3, rtol=1e-9)


def test_light_one_centimetre_above_the_floor():
    """Texel values are exact at texel centres even where E varies by 10^4 across the floor."""
    floor = grid_mesh("floor", [-1, -1, 0], [2, 0, 0], [0, 2, 0], 4, 4)
    light = PointLuminaire("L", [0.013, -0.021, 0.01], np.eye(3), iso(50.0), size_m=0.004)
    res = bake_direct([floor], [light], texel_size=0.02, quality="default")
    ts = res.meshes[0].texels
    p = ts.position_centre
    d = np.linalg.norm(p - light.position, axis=1)
    np.testing.assert_allclose(res.meshes[0].direct, 50.0 * 0.01 / d ** 3, rtol=1e-9)
    assert res.meshes[0].direct.max() > 1e5 and res.stats["edge_texels"] == 0
    assert any("far-field" in m for m in res.messages)  # texels within 5 x 4 mm of the light


def test_scene_concatenation_bounds_and_validation():
    from radiosity.geometry import Scene
    a = grid_mesh("a", [0, 0, 0], [1, 0, 0], [0, 1, 0], 2, 1, reflectance=0.2)
    b = box_mesh("b", [2, 0, 0], [3, 1, 1], double_sided=True, reflectance=0.7)
    sc = Scene([a, b])
    cat = sc.concatenated()
    assert len(cat.triangles) == len(a.triangles) + len(b.triangles) == sc.n_triangles
    np.testing.assert_array_equal(cat.triangle_offsets, [0, 4, 16])
    np.testing.assert_array_equal(cat.points[cat.triangles[4:]], b.points[b.triangles])
    assert cat.reflectance[:4].tolist() == [0.2] * 4 and np.all(cat.reflectance[4:] == 0.7)
    assert not cat.double_sided[:4].any() and cat.double_sided[4:].all()
    assert cat.mesh_of_triangle.tolist() == [0] * 4 + [1] * 12
    lo, hi = sc.bounds()
    np.testing.assert_array_equal(lo, [0, 0, 0])
    np.testing.assert_array_equal(hi, [3, 1, 1])
    assert sc.diagonal() == pytest.approx(np.sqrt(11))
    assert a.area == pytest.approx(1.0) and b.area == pytest.approx(6.0)
    with pytest.raises(ValueError, match="'m'.*outside"):
        MeshData("m", np.zeros((3, 3)), [[0, 1, 3]])
    with pytest.raises(ValueError, match="not finite"):
        MeshData("m", [[0, 0, np.nan], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(ValueError, match="reflectance"):
        MeshData("m", np.eye(3), [[0, 1, 2]], reflectance=1.5)
    with pytest.raises(ValueError, match="corner_of_triangle"):
        MeshData("m", np.eye(3), [[0, 1, 2]], corner_of_triangle=[[0, 1, 2]], n_corners=2)


def test_instances_share_their_prototype_atlas_and_texels():
    """A rigidly moved copy of a mesh (an instance) reuses its atlas and texel raster: the moved
    texels are those a fresh rasterisation of the copy with that atlas gives, and its lightmap
    is its own (lit from where the copy is). A scaled copy is not shared."""
    from radiosity.texels import rasterize

    block = box_mesh("block", [0, 0, 0], [0.6, 0.4, 0.3], 2)
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    topo = dict(triangles=block.triangles, face_of_triangle=block.face_of_triangle,
                corner_of_triangle=block.corner_of_triangle, n_corners=block.n_corners)
    moved = MeshData("copy", block.points @ R.T + [2.0, 0.5, 0.0], **topo)
    scaled = MeshData("scaled", block.points * 1.5 + [-2.0, 0, 0], **topo)
    floor = grid_mesh("floor", [-4, -4, 0], [8, 0, 0], [0, 8, 0], 4, 4)
    light = PointLuminaire("L", [0.5, 0.3, 2.0], np.eye(3), iso(800.0))
    res = bake_direct([floor, block, moved, scaled], [light], texel_size=0.02, seed=1)
    assert res.stats["shared_atlases"] == 1
    mb_block, mb_copy, mb_scaled = res.meshes[1:]
    assert mb_copy.atlas is mb_block.atlas and mb_scaled.atlas is not mb_block.atlas
    fresh = rasterize(moved, mb_copy.atlas, inset=4.0 * res.occluders.epsilon, coverage=False)
    tx = mb_copy.texels
    assert np.array_equal(fresh.rows, tx.rows) and np.array_equal(fresh.triangle, tx.triangle)
    assert np.abs(fresh.position - tx.position).max() < 1e-9
    assert np.abs(fresh.position_centre - tx.position_centre).max() < 1e-9
    assert np.abs(fresh.normal - tx.normal).max() < 1e-12
    # its own light (shadow-edge texels are supersampled, so compare the typical texel)
    e = direct_illuminance(tx.position, tx.normal, [light], res.occluders, False)
    assert np.median(np.abs(mb_copy.direct - e) / np.maximum(e, 1e-9)) < 1e-6
    assert not np.allclose(mb_copy.direct.mean(), mb_block.direct.mean(), rtol=1e-3)
