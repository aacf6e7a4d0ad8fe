"""xatlas lightmap atlases: per-corner UVs on the user's topology, texel density, padding, cap."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.atlas import TexelBudgetError, build_atlas
from radiosity.geometry import MeshData, box_mesh, grid_mesh, merge_meshes
from radiosity.texels import rasterize


def uv_area_texels(atlas, tri_uv):
    t = tri_uv * [atlas.width, atlas.height]
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def test_room_atlas_corners_density_and_consistency():
    room = box_mesh("room", [0, 0, 0], [4, 3, 2.5], 3, inward=True)
    a = build_atlas(room, 0.05)
    assert a.uv_index_per_corner.shape == (room.n_corners,)
    assert a.uv.min() >= 0 and a.uv.max() <= 1
    # triangle UVs come from the per-corner UVs (one UV per source corner)
    np.testing.assert_array_equal(a.triangle_uv, a.uv[a.uv_index_per_corner[room.corners]])
    # texel density: sqrt(texel area / world area) = 1 / texel_size
    dens = np.sqrt(uv_area_texels(a, a.triangle_uv) / room.areas) * 0.05
    assert np.median(dens) == pytest.approx(1.0, abs=0.05)
    assert dens.min() > 0.95 and dens.max() < 1.5
    # covered texels ~ area / texel_size^2; the atlas is not wasteful
    assert a.n_texels < 2.0 * room.area / 0.05 ** 2
    assert a.texel_size == 0.05 and a.messages == []


def test_charts_do_not_share_texels_and_are_padded():
    parts = [box_mesh("b", [i * 1.3, 0, 0], [i * 1.3 + 1, 1, 1], 2) for i in range(3)]
    mesh = merge_meshes("boxes", parts)
    a = build_atlas(mesh, 0.04, padding=2)
    ts = rasterize(mesh, a)
    chart = a.chart_of_triangle
    # texels a chart's triangles may overlap: never two charts
    owner = np.repeat(np.arange(len(ts)), np.diff(ts.touch_offsets))
    ch = chart[ts.touch_triangles]
    per_texel = {}
    for o, c in zip(owner, ch):
        per_texel.setdefault(o, set()).add(c)
    assert max(len(s) for s in per_texel.values()) == 1
    # padding: two charts' covered texels are at least 2 texels apart (Chebyshev)
    img = np.full((a.height + 2, a.width + 2), -1)
    img[ts.rows[owner] + 1, ts.cols[owner] + 1] = ch
    core = img[1:-1, 1:-1]
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            sh = img[1 + dr:img.shape[0] - 1 + dr, 1 + dc:img.shape[1] - 1 + dc]
            clash = (core >= 0) & (sh >= 0) & (core != sh)
            assert not clash.any()


def test_polygons_keep_their_topology_and_single_uv_per_corner():
    """A non-planar quad grid: each quad is one source polygon with 4 corners."""
    g = grid_mesh("g", [0, 0, 0], [2, 0, 0], [0, 2, 0], 6, 6)
    rng = np.random.default_rng(0)
    x, y = g.points[:, 0], g.points[:, 1]
    g.points[:, 2] = 0.15 * np.sin(3 * x) * np.cos(2 * y) + rng.normal(0, 0.01, len(g.points))
    a = build_atlas(g, 0.02)
    assert len(a.uv_index_per_corner) == 4 * 36
    np.testing.assert_array_equal(a.triangle_uv, a.uv[a.uv_index_per_corner[g.corners]])
    assert (a.chart_of_triangle >= 0).all()


def test_degenerate_triangles_are_ignored_not_fatal():
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], float)
    tris = np.array([[0, 1, 2], [0, 2, 3], [0, 1, 4], [1, 1, 2]])  # collinear, repeated index
    m = MeshData("m", pts, tris)
    assert m.degenerate.tolist() == [False, False, True, True]
    a = build_atlas(m, 0.1)
    assert (a.chart_of_triangle[:2] >= 0).all() and (a.chart_of_triangle[2:] == -1).all()
    assert a.uv_index_per_corner.shape == (12,)
    only_bad = MeshData("bad", pts, tris[2:])
    e = build_atlas(only_bad, 0.1)
    assert e.width == 0 and e.height == 0 and e.uv_index_per_corner.shape == (6,)


def test_centimetre_and_kilometre_meshes_get_uvs():
    small = box_mesh("s", [0, 0, 0], [0.05, 0.04, 0.03], 2)  # 1 cm^2 triangles: below FLT_EPSILON? no
    a = build_atlas(small, 0.001)
    assert (a.chart_of_triangle >= 0).all()
    assert a.n_texels < 3 * small.area / 0.001 ** 2
    tiny = box_mesh("t", [0, 0, 0], [2e-4, 2e-4, 2e-4])  # 4e-8 m^2 triangles: xatlas alone drops them
    b = build_atlas(tiny, 2e-5)
    assert (b.chart_of_triangle >= 0).all()
    big = box_mesh("k", [1e5, 2e5, 0], [1e5 + 5000, 2e5 + 4000, 300], 2)
    c = build_atlas(big, 20.0)
    assert (c.chart_of_triangle >= 0).all()
    dens = np.sqrt(uv_area_texels(c, c.triangle_uv) / big.areas) * 20.0
    assert np.median(dens) == pytest.approx(1.0, abs=0.05)


def test_texel_cap_reduce_or_raise():
    room = box_mesh("room", [0, 0, 0], [4, 3, 2.5], 1, inward=True)
    with pytest.raises(TexelBudgetError, match=r"room.*GB.*cap of 100000"):
        build_atlas(room, 0.005, max_texels=100_000, on_budget="raise")
    a = build_atlas(room, 0.005, max_texels=100_000)
    assert a.n_texels <= 100_000 and a.texel_size > 0.005
    assert any("texel size raised" in m for m in a.messages)
    with pytest.raises(ValueError, match="positive"):
        build_atlas(room, 0.0)


def test_deterministic():
    room = box_mesh("room", [0, 0, 0], [4, 3, 2.5], 2, inward=True)
    a, b = build_atlas(room, 0.05), build_atlas(room, 0.05)
    np.testing.assert_array_equal(a.uv, b.uv)
    np.testing.assert_array_equal(a.uv_index_per_corner, b.uv_index_per_corner)


def test_folded_quads_split_by_xatlas_get_their_own_charts():
    """Quads folded 100 degrees along a diagonal: xatlas charts their triangles apart, which a
    faceVarying UV per corner cannot express; each such polygon gets one chart of its own,
    without overlap, orientation flips or UVs outside [0, 1]."""
    pts, tris, corners = [], [], []
    for q in range(6):
        o = np.array([q * 1.5, 0, 0.0])
        fold = np.radians(100)
        d = o + [0.5, 0.5, 0] + np.array([-0.5, 0.5, 0]) * np.cos(fold) + [0, 0, 0.7071 * np.sin(fold)]
        base = len(pts)
        pts += [o, o + [1, 0, 0], o + [1, 1, 0], d]
        tris += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
        corners += [[4 * q, 4 * q + 1, 4 * q + 2], [4 * q, 4 * q + 2, 4 * q + 3]]
    m = MeshData("fold", np.array(pts), np.array(tris), np.repeat(np.arange(6), 2), 0.5, False,
                 np.array(corners), 24)
    a = build_atlas(m, 0.02)
    assert a.repaired_faces == 6 and a.messages
    np.testing.assert_array_equal(a.triangle_uv, a.uv[a.uv_index_per_corner[m.corners]])
    assert a.uv.min() >= 0 and a.uv.max() <= 1
    t = a.triangle_uv * [a.width, a.height]
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    signed = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    assert np.all(np.sign(signed[0::2]) == np.sign(signed[1::2]))  # both halves alike: no fold-over
    dens = np.sqrt(np.abs(signed) / 2 / m.areas) * 0.02
    assert 0.8 < dens.min() and dens.max() < 1.25
    ts = rasterize(m, a)
    owner = np.repeat(np.arange(len(ts)), np.diff(ts.touch_offsets))
    ch = a.chart_of_triangle[ts.touch_triangles]
    pairs = np.unique(np.column_stack([owner, ch]), axis=0)
    assert len(np.unique(pairs[:, 0])) == len(pairs)  # no texel shared by two charts


def bumpy_sphere(nu: int, nv: int, radius: float = 1.0, bumps: float = 0.1, seed: int = 3):
    """A closed sphere of ``nu x (nv - 2)`` quads (source polygons of 4 corners) and two triangle
    fans at the poles, its radius modulated by smooth bumps (a dense, curved hero)."""
    rng = np.random.default_rng(seed)
    th = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    ph = np.linspace(0, np.pi, nv + 1)[1:-1]
    t, p = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(p) * np.cos(t), np.sin(p) * np.sin(t), np.cos(p)], -1).reshape(-1, 3)
    d = np.vstack([d, [[0, 0, 1], [0, 0, -1]]])
    k = rng.normal(size=(6, 3)) * 3
    r = radius * (1 + bumps * np.sin(d @ k.T + rng.uniform(0, 6, 6)).mean(axis=1))
    idx = np.arange(nu * (nv - 1)).reshape(nu, nv - 1)
    nxt = np.roll(idx, -1, axis=0)
    quads = np.stack([idx[:, :-1], idx[:, 1:], nxt[:, 1:], nxt[:, :-1]], -1).reshape(-1, 4)
    top, bot = idx.size, idx.size + 1
    fans = np.concatenate([np.stack([np.full(nu, top), idx[:, 0], nxt[:, 0]], -1),
                           np.stack([np.full(nu, bot), nxt[:, -1], idx[:, -1]], -1)])
    nq = len(quads)
    cq, ct = 4 * np.arange(nq)[:, None], 4 * nq + 3 * np.arange(2 * nu)[:, None]
    return MeshData("dense", d * r[:, None],
                    np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]], fans]),
                    face_of_triangle=np.concatenate([np.arange(nq), np.arange(nq),
                                                     nq + np.arange(2 * nu)]),
                    corner_of_triangle=np.concatenate([cq + [0, 1, 2], cq + [0, 2, 3],
                                                       ct + [0, 1, 2]]),
                    n_corners=4 * nq + 6 * nu)


def assert_valid_atlas(mesh, a, padding=2, folded=0.0):
    """Every triangle charted, one UV per corner inside [0, 1], no texel shared by two charts
    and the charts ``padding`` texels apart; triangles folded against their chart's orientation
    cover at most ``folded`` of the UV area."""
    assert (a.chart_of_triangle[~mesh.degenerate] >= 0).all()
    np.testing.assert_array_equal(a.triangle_uv, a.uv[a.uv_index_per_corner[mesh.corners]])
    assert a.uv.min() >= 0 and a.uv.max() <= 1
    t = a.triangle_uv * [a.width, a.height]
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    signed = (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])[~mesh.degenerate]
    chart = a.chart_of_triangle[~mesh.degenerate]
    neg = np.bincount(chart, weights=np.where(signed < 0, -signed, 0.0), minlength=a.n_charts)
    tot = np.bincount(chart, weights=np.abs(signed), minlength=a.n_charts)
    # xatlas may mirror a chart; a fold is a triangle against its chart's orientation
    assert np.minimum(neg, tot - neg).sum() <= folded * tot.sum()
    ts = rasterize(mesh, a)
    owner = np.repeat(np.arange(len(ts)), np.diff(ts.touch_offsets))
    ch = a.chart_of_triangle[ts.touch_triangles]
    pairs = np.unique(np.stack([owner, ch], 1), axis=0)
    assert np.bincount(pairs[:, 0]).max() == 1         # no texel touched by two charts
    img = np.full((a.height + 2 * padding, a.width + 2 * padding), -1)
    img[ts.rows[owner] + padding, ts.cols[owner] + padding] = ch
    core = img[padding:-padding, padding:-padding]
    for dr in range(-padding + 1, padding):
        for dc in range(-padding + 1, padding):
            sh = img[padding + dr:img.shape[0] - padding + dr, padding + dc:img.shape[1] - padding + dc]
            assert not ((core >= 0) & (sh >= 0) & (core != sh)).any()
    return signed


def _atlas_digest(atlas) -> str:
    import hashlib

    h = hashlib.sha256()
    for a in (atlas.uv, atlas.uv_index_per_corner):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _atlas_digest_in_a_new_process(nu: int, nv: int, texel_size: float) -> str:
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys; sys.path.insert(0, sys.argv[1]); "
            "from test_atlas import bumpy_sphere, build_atlas, _atlas_digest; "
            f"print(_atlas_digest(build_atlas(bumpy_sphere({nu}, {nv}), {texel_size})))")
    out = subprocess.run([sys.executable, "-c", code, str(Path(__file__).parent)],
                         capture_output=True, text=True, check=True)
    return out.stdout.strip().splitlines()[-1]


def test_dense_mesh_is_charted_on_a_proxy_into_a_valid_atlas():
    """40 k triangles at 30 per texel (a subdivided hero): charted on a decimated proxy, the
    atlas is valid on the mesh as given and keeps the texel density."""
    mesh = bumpy_sphere(200, 100)
    a = build_atlas(mesh, 0.1)
    assert 0 < a.proxy_triangles < len(mesh.triangles) / 10
    assert any("proxy" in m for m in a.messages)
    assert a.repaired_faces == 0                       # polygons are never split by the transfer
    # clamped projections at a chart's zigzag border may flip a sliver: 5e-8 of the UV area
    signed = assert_valid_atlas(mesh, a, folded=1e-5)
    uv_area = np.abs(signed).sum() / 2 * 0.1 ** 2
    assert uv_area == pytest.approx(mesh.area, rel=0.1)
    # deterministic across processes (pymeshlab's clustering emits faces in a per-process hash
    # order, which the proxy puts in a canonical one): a fresh interpreter gives the same atlas
    assert _atlas_digest_in_a_new_process(200, 100, 0.1) == _atlas_digest(a)
    # the same mesh coarse enough for its texels is charted on itself
    assert build_atlas(mesh, 0.02).proxy_triangles == 0


@pytest.mark.parametrize("nu, nv", [(200, 100), (140, 68)])
def test_a_dense_speck_is_charted_on_a_proxy_too(nu, nv):
    """A 5 cm ball of 40 k (19 k) triangles at 0.1 m texels -- a bolt, 3 texels of area: the
    third-of-a-texel grid keeps next to nothing, so the proxy is welded and collapsed instead
    of xatlas charting the dense triangles themselves (22 s / 4 s CPU and a 9 x 460 / 14 x 154
    atlas before); the atlas is valid on the mesh as given and small."""
    mesh = bumpy_sphere(nu, nv, radius=0.05)
    a = build_atlas(mesh, 0.1)
    assert a.proxy_triangles > 0
    assert_valid_atlas(mesh, a, folded=1e-4)        # measured 5e-5: slivers at chart borders
    assert a.width * a.height < 400


def test_dirty_dense_mesh_on_a_proxy_is_charted_whole():
    """The dense sphere with production dirt: duplicated faces, non-manifold fins standing on
    its edges and zero-area triangles. Every non-degenerate triangle is charted, without a texel
    shared by two charts; the sub-texel fins, mapped onto the surface they stand on, fold less
    than 0.1 % of the UV area."""
    base = bumpy_sphere(200, 100)
    rng = np.random.default_rng(5)
    tri = base.triangles
    dup = rng.choice(len(tri), 300, replace=False)
    fin_edges = tri[rng.choice(len(tri), 200, replace=False)][:, :2]
    n = len(base.points)
    tips = base.points[fin_edges].mean(axis=1) * 1.03
    fins = np.column_stack([fin_edges, n + np.arange(len(fin_edges))])
    zero = np.column_stack([tri[:100, 0], tri[:100, 0], tri[:100, 1]])
    tris = np.concatenate([tri, tri[dup], fins, zero])
    pts = np.concatenate([base.points, tips])
    mesh = MeshData("dirty", pts, tris)
    a = build_atlas(mesh, 0.1)
    assert a.proxy_triangles > 0
    assert mesh.degenerate.sum() >= 100
    assert_valid_atlas(mesh, a, folded=1e-3)


def test_polygons_with_a_degenerate_triangle_are_not_repacked():
    """Quads whose fourth index repeats the first (a zero-area triangle in each, as dirty
    exports have) stay in xatlas' charts: they used to be taken for split polygons, each then
    given a chart of its own (the atlas grew with the dirt)."""
    n = 20
    g = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    quads = np.stack([g[:-1, :-1], g[1:, :-1], g[1:, 1:], g[:-1, 1:]], -1).reshape(-1, 4)
    quads[::7, 3] = quads[::7, 0]                              # 58 quads with a null triangle
    u, v = np.meshgrid(np.linspace(0, 2, n + 1), np.linspace(0, 2, n + 1), indexing="ij")
    pts = np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)])
    nq = len(quads)
    cq = 4 * np.arange(nq)[:, None]
    mesh = MeshData("nulls", pts, np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]),
                    face_of_triangle=np.tile(np.arange(nq), 2),
                    corner_of_triangle=np.concatenate([cq + [0, 1, 2], cq + [0, 2, 3]]),
                    n_corners=4 * nq)
    assert mesh.degenerate.sum() == len(quads[::7])
    a = build_atlas(mesh, 0.02)
    assert a.repaired_faces == 0 and a.messages == []
    assert a.n_texels < 2.0 * 4.0 / 0.02 ** 2                 # not ~36 more texels per null
    assert_valid_atlas(mesh, a)
