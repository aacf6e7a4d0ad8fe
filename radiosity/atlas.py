"""Lightmap UV atlases with xatlas, on the user's own mesh (its topology is never changed).

One atlas (one image) per mesh. xatlas charts and packs the mesh's triangles; its vertex
splitting at seams is translated back to **per face-vertex corner** UVs of the source mesh, i.e.
an indexed faceVarying primvar: ``uv (k, 2)`` values and ``uv_index_per_corner (n_corners,)``.

Texel density is given in world units: ``texel_size`` metres per texel. xatlas is fed the mesh
recentred and divided by ``texel_size`` with ``texels_per_unit = 1``, so its absolute-area
degeneracy threshold (FLT_EPSILON, libs.md §2) applies in texel^2 and a centimetre-sized mesh is
not dropped. Charts are separated by ``padding`` texels (>= 2) of gutter.

**Dense meshes** (many more triangles than texels: a subdivided hero, a scan) are charted on a
proxy. xatlas' chart growing costs about faces x boundary edges^2 per chart, so its work grows
with the triangles per texel: a 31 k-triangle bumpy sphere at 35 triangles per texel took 8.8 s
CPU, at 4 per texel 1.8 s, and a 312 k-triangle hero ran for more than 5 CPU minutes. A mesh
with more than :data:`PROXY_OVER` triangles per texel of its area (and more than
:data:`PROXY_MIN_TRIANGLES`) is decimated (quadric edge collapse after a vertex clustering at a
third of a texel, :func:`radiosity.hr.mesh.decimate`; a speck of a few texels, which the grid
would empty, is welded and collapsed instead) to :data:`PROXY_TRIANGLES_PER_TEXEL` (at least
:data:`PROXY_MIN_FACES` faces), xatlas charts
and packs the proxy, and the mesh's own polygons take the proxy's charts: each polygon the chart
of the nearest proxy triangle facing its way, each of its vertices the UV of its closest point on
that chart (clamped barycentrics of the proxy triangle's UVs). A polygon keeps one chart and
every corner one UV; the mesh's topology is untouched. The transferred UVs stay inside their
chart's packed region, whose gutter is one texel wider than asked (a polygon reaching across a
concave chart border spans less than a texel).

UV convention (usd.md §5.2): ``(0, 0)`` is the lower-left corner of the image; texel column
``floor(u W)``, row ``H - 1 - floor(v H)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import xatlas

from .geometry import MeshData, tangent_frame

__all__ = ["Atlas", "build_atlas", "TexelBudgetError", "MIN_PADDING", "PROXY_OVER"]

MIN_PADDING = 2
#: Longest chart boundary xatlas may grow [texels] (see :func:`_run_xatlas`).
MAX_CHART_BOUNDARY = 100.0
#: Working memory of a bake per atlas texel [bytes] (positions, normals, ids, samples, image).
BYTES_PER_TEXEL = 200
#: A mesh with more triangles than this many per texel of its area is charted on a proxy.
PROXY_OVER = 4.0
#: Triangles per texel of that proxy (its edges ~1.5 texels: chart borders stay texel-exact).
PROXY_TRIANGLES_PER_TEXEL = 1.0
#: ... and never a proxy for fewer triangles than this (xatlas is fast there whatever the density:
#: 0.2 s CPU for 3.5 k triangles; 4.3 s for 19 k on a 5 cm bumpy ball, where the proxy takes 1 s).
PROXY_MIN_TRIANGLES = 5_000
#: Proxy charts smaller than this [texels^2] take no polygon (islands that the weld detached at
#: non-manifold edges, coincident with the surface; fins, specks): what stands there is mapped
#: onto the nearest larger chart, sub-texel pieces reading the lightmap of what they stand on.
PROXY_MIN_CHART = 4.0
#: Fewest faces a proxy is collapsed to.
PROXY_MIN_FACES = 256
#: Nearest proxy triangles examined per query point.
PROXY_CANDIDATES = 8
#: Query points per batch of the transfer (bounds its (batch, candidates, 3, 3) temporaries).
PROXY_BATCH = 1 << 15


class TexelBudgetError(ValueError):
    """The requested texel density would exceed the texel cap."""


@dataclass
class Atlas:
    """A mesh's lightmap parametrisation.

    Attributes
    ----------
    uv : (k, 2) float64 UV values in [0, 1] (lower-left origin).
    uv_index_per_corner : (n_corners,) int64 index into ``uv`` of each source face-vertex corner.
    width, height : image size [texels] (0 x 0 when no triangle could be charted).
    texel_size : metres per texel actually used (may exceed the request when the cap reduced it).
    triangle_uv : (m, 3, 2) UVs of each triangle's corners (convenience, from the two above).
    chart_of_triangle : (m,) int64 chart id; -1 for triangles xatlas ignored (degenerate).
    n_charts : number of charts.
    utilization : fraction of the image covered by charts (xatlas' estimate).
    repaired_faces : number of source polygons whose triangles xatlas put in different charts
        (strongly non-planar polygons); each was flattened onto its mean plane and given its own
        chart below xatlas' charts, so that every corner keeps a single UV.
    messages : human-readable notes (e.g. the texel size was raised to fit the cap).
    proxy_triangles : triangles of the proxy the charts were made on (0: the mesh itself).
    """

    uv: np.ndarray
    uv_index_per_corner: np.ndarray
    width: int
    height: int
    texel_size: float
    triangle_uv: np.ndarray
    chart_of_triangle: np.ndarray
    n_charts: int
    utilization: float
    repaired_faces: int = 0
    messages: list[str] = field(default_factory=list)
    proxy_triangles: int = 0

    @property
    def n_texels(self) -> int:
        return int(self.width) * int(self.height)


def _run_xatlas(points: np.ndarray, triangles: np.ndarray, texel_size: float, padding: int,
                brute_force: bool):
    centred = (points - points.mean(axis=0)) / texel_size
    atlas = xatlas.Atlas()
    atlas.add_mesh(np.ascontiguousarray(centred, dtype=np.float32),
                   np.ascontiguousarray(triangles, dtype=np.uint32))
    co = xatlas.ChartOptions()
    # xatlas' chart growing re-measures a chart's boundary for every face it adds: on finely
    # tessellated curved meshes (triangles smaller than a texel) that is quadratic and took
    # 9 s for a 30 k-triangle sphere; bounding a chart's boundary (in texels: the mesh is fed
    # in texel units) takes 1.1 s for ~1.3x the atlas texels. Planar charts are not affected.
    co.max_boundary_length = MAX_CHART_BOUNDARY
    po = xatlas.PackOptions()
    po.texels_per_unit = 1.0
    po.resolution = 0
    po.padding = int(padding)
    po.bilinear = True
    po.bruteForce = bool(brute_force)
    atlas.generate(chart_options=co, pack_options=po)
    vmapping, indices, uvs = atlas[0]
    _, chart_idx = atlas.get_mesh_vertex_assignment(0)
    return atlas, np.asarray(vmapping, np.int64), np.asarray(indices, np.int64), \
        np.asarray(uvs, np.float64), np.asarray(chart_idx, np.int64)


def _direct_charts(mesh: MeshData, keep: np.ndarray, ts: float, padding: int,
                   brute_force: bool):
    """xatlas on the mesh's own triangles ``keep``: ``(w, h, tri_tex (m, 3, 2) [texels], chart
    (m,), n_charts, utilization)``; ``tri_tex``/``chart`` None for an empty atlas."""
    atlas, vmap, idx, uvs, chart_v = _run_xatlas(mesh.points, mesh.triangles[keep], ts, padding,
                                                 brute_force)
    w, h = int(atlas.width), int(atlas.height)
    if w == 0 or h == 0:
        return w, h, None, None, 0, 0.0
    if not np.array_equal(vmap[idx], mesh.triangles[keep]):
        raise ValueError(f"mesh {mesh.name!r}: xatlas changed the triangle order (unexpected)")
    m = len(mesh.triangles)
    tri_tex = np.zeros((m, 3, 2))  # texel units (x = u W, y = v H)
    tri_tex[keep] = uvs[idx] * [w, h]
    chart = np.full(m, -1, np.int64)
    cv = chart_v[idx]  # (kept, 3)
    chart_ok = (cv != 0xFFFFFFFF).all(axis=1)
    chart[keep[chart_ok]] = cv[chart_ok, 0]
    tri_tex[chart < 0] = 0.0
    return w, h, tri_tex, chart, int(atlas.chart_count), float(np.mean(atlas.utilization))


def _nearest_on(points: np.ndarray, tree, keys: np.ndarray, tri_pts: np.ndarray,
                normals: np.ndarray | None = None, penalty: float = 0.0,
                group: np.ndarray | None = None, query_group: np.ndarray | None = None):
    """For each query point, the closest of its :data:`PROXY_CANDIDATES` nearest proxy
    triangles (``tree`` over their centroids, query ``keys`` in the tree's coordinates):
    ``(triangle (n,), barycentrics (n, 3))``. With ``normals`` (n, 3) and the proxy's unit
    normals (``tri_pts`` then (p, 4, 3), normal last) a triangle facing away costs ``penalty``
    [m] x (1 - cos) more. With ``group`` (p,) and ``query_group`` (n,) only triangles of the
    query's group are taken (the tree must rank them first). In batches of
    :data:`PROXY_BATCH` points."""
    from .texels import closest_point_barycentric  # 3-D safe: only its raw barycentrics are 2-D

    n = len(points)
    k = min(PROXY_CANDIDATES, tree.n)
    best = np.empty(n, np.int64)
    bary = np.empty((n, 3))
    for lo in range(0, n, PROXY_BATCH):
        hi = min(n, lo + PROXY_BATCH)
        _, cand = tree.query(keys[lo:hi], k=k)
        cand = np.asarray(cand, np.int64).reshape(hi - lo, k)
        T = tri_pts[cand.reshape(-1)]
        p = np.repeat(points[lo:hi], k, axis=0)
        with np.errstate(all="ignore"):
            b, d, _ = closest_point_barycentric(p, T[:, 0], T[:, 1], T[:, 2])
        cost = d.reshape(hi - lo, k)
        if normals is not None:
            cos = np.einsum("ij,ij->i", T[:, 3], np.repeat(normals[lo:hi], k, axis=0))
            cost = cost + penalty * (1.0 - cos.reshape(hi - lo, k))
        if group is not None:
            cost = np.where(group[cand] == query_group[lo:hi, None], cost, np.inf)
        j = np.argmin(cost, axis=1)
        r = np.arange(hi - lo)
        best[lo:hi] = cand[r, j]
        bary[lo:hi] = b.reshape(hi - lo, k, 3)[r, j]
    return best, bary


def _proxy_charts(mesh: MeshData, keep: np.ndarray, ts: float, padding: int,
                  brute_force: bool, target: int):
    """Charts of ``mesh`` made on a ``target``-triangle proxy (module doc); same return as
    :func:`_direct_charts` plus the proxy's triangle count; None when the proxy is next to
    empty (the caller charts the mesh itself)."""
    from scipy.spatial import cKDTree

    from .hr.mesh import decimate

    # a grid of a third of a texel first: the proxy's edges are ~1.5 texels
    pv, pt = decimate(mesh.points, mesh.triangles[keep], target, cell=ts / 3.0)
    if len(pt) < PROXY_MIN_FACES // 4:
        # a speck of a mesh (a bolt: a few texels of area): the grid kept next to nothing, so
        # it is welded and collapsed instead (xatlas on its own dense triangles took 22 s CPU
        # for a 40 k-triangle 5 cm ball, and its atlas was 9 x 460 texels for 3 of area)
        pv, pt = decimate(mesh.points, mesh.triangles[keep], target)
    if len(pt) == 0:
        return None
    atlas, vmap, idx, uvs, chart_v = _run_xatlas(pv, pt, ts, padding + 1, brute_force)
    w, h = int(atlas.width), int(atlas.height)
    if w == 0 or h == 0:
        return w, h, None, None, 0, 0.0, len(pt)
    if not np.array_equal(vmap[idx], pt):
        raise ValueError(f"mesh {mesh.name!r}: xatlas changed the triangle order (unexpected)")
    cv = chart_v[idx]
    good = np.flatnonzero((cv != 0xFFFFFFFF).all(axis=1))
    pchart = cv[good, 0].astype(np.int64)
    ptex = uvs[idx[good]] * [w, h]                                   # (g, 3, 2) texels
    e1, e2 = ptex[:, 1] - ptex[:, 0], ptex[:, 2] - ptex[:, 0]
    chart_area = np.bincount(pchart, weights=0.5 * np.abs(e1[:, 0] * e2[:, 1]
                                                           - e1[:, 1] * e2[:, 0]))
    big = chart_area[pchart] >= PROXY_MIN_CHART
    if big.any():
        good, pchart, ptex = good[big], pchart[big], ptex[big]
    P = pv[pt[good]]                                                 # (g, 3, 3) m
    pn = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    pn /= np.maximum(np.linalg.norm(pn, axis=1, keepdims=True), 1e-300)
    cen = P.mean(axis=1)

    # each polygon: the chart of the nearest proxy triangle facing its way
    T = mesh.triangles[keep]
    V = mesh.points[T]
    cr = np.cross(V[:, 1] - V[:, 0], V[:, 2] - V[:, 0])              # 2 x area x normal
    wa = np.linalg.norm(cr, axis=1)
    face = mesh.face_of_triangle[keep]
    faces, fidx = np.unique(face, return_inverse=True)
    fidx = fidx.reshape(-1)
    nf = len(faces)
    fa = np.maximum(np.bincount(fidx, weights=wa, minlength=nf), 1e-300)
    fc = np.stack([np.bincount(fidx, weights=wa * V[:, :, i].mean(axis=1), minlength=nf)
                   for i in range(3)], -1) / fa[:, None]
    fn = np.stack([np.bincount(fidx, weights=cr[:, i], minlength=nf) for i in range(3)], -1)
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    tree3 = cKDTree(cen)
    near, _ = _nearest_on(fc, tree3, fc, np.concatenate([P, pn[:, None]], axis=1), fn, ts)
    chart_of_face = pchart[near]
    tchart = chart_of_face[fidx]                                     # (kept,)

    # each (vertex, chart): the UV of its closest point on that chart; a 4th coordinate keeps
    # the tree's nearest centroids inside the chart
    big = 10.0 * (float(np.ptp(pv, axis=0).max()) + float(np.ptp(mesh.points[T.reshape(-1)],
                                                                   axis=0).max()) + 1.0)
    n_v = len(mesh.points)
    key = T.astype(np.int64) + n_v * tchart[:, None]                 # (kept, 3)
    pairs, pinv = np.unique(key.reshape(-1), return_inverse=True)
    pv_id, pc = pairs % n_v, pairs // n_v
    tree4 = cKDTree(np.column_stack([cen, pchart * big]))
    q = mesh.points[pv_id]
    # a chart with fewer triangles than the candidates lends a neighbour's: masked
    tri_of, b = _nearest_on(q, tree4, np.column_stack([q, pc * big]), P, group=pchart,
                            query_group=pc)
    uv_pair = np.einsum("ij,ijk->ik", b, ptex[tri_of])
    m = len(mesh.triangles)
    tri_tex = np.zeros((m, 3, 2))
    tri_tex[keep] = uv_pair[pinv.reshape(-1)].reshape(-1, 3, 2)
    chart = np.full(m, -1, np.int64)
    chart[keep] = tchart
    return (w, h, tri_tex, chart, int(atlas.chart_count), float(np.mean(atlas.utilization)),
            len(pt))


def _split_faces(mesh: MeshData, tri_tex: np.ndarray, corner_tex: np.ndarray,
                 good: np.ndarray) -> np.ndarray:
    """Source polygons whose charted (``good``) triangles xatlas put in different charts (a
    shared corner got two different UVs). Returns their face ids. A degenerate triangle has no
    UV of its own yet (it takes its corners' later), so it never makes its polygon split: it
    did, and every polygon of a dirty mesh holding a zero-area triangle got a chart of its own
    (~36 texels each: 1117 of them on the 10^6 stage's hero)."""
    rows = np.flatnonzero(good)
    ref = corner_tex[mesh.corners[rows].reshape(-1)]
    bad = np.flatnonzero(np.abs(tri_tex[rows].reshape(-1, 2) - ref).max(axis=1) > 1e-4)
    return np.unique(mesh.face_of_triangle[rows[bad // 3]])


def _pack_split_faces(mesh: MeshData, faces: np.ndarray, texel_size: float, padding: int,
                      width: int, y0: float, tri_tex: np.ndarray, chart: np.ndarray,
                      first_chart: int, areas: np.ndarray) -> tuple[int, int]:
    """Give each split polygon its own chart, below the xatlas charts: the polygon is flattened
    onto its mean plane (the area-weighted normal of its triangles, Newell's normal), which keeps
    every triangle's orientation for folds under 180 degrees, scaled to the requested texel density
    (area-preserving on average), and
    shelf-packed in rows starting at texel row ``y0``. Updates ``tri_tex``/``chart`` in place;
    returns the (width, height) of the packed region in texels. ``faces`` sorted, unique;
    ``areas`` the mesh's triangle areas [m^2]. Vectorised over the polygons (there can be
    thousands on a finely tessellated curved mesh); only the shelf walk is a scalar loop."""
    fot = mesh.face_of_triangle
    tris = np.flatnonzero(np.isin(fot, faces))
    group = np.searchsorted(faces, fot[tris])           # polygon of each triangle, 0..F-1
    order = np.argsort(group, kind="stable")
    tris, group = tris[order], group[order]
    nf = len(faces)
    P = mesh.points[mesh.triangles[tris]]                # (k, 3, 3)
    cr = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    n = np.stack([np.bincount(group, weights=cr[:, i], minlength=nf) for i in range(3)], -1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    e1, e2 = tangent_frame(n)
    xy = np.stack([np.einsum("ijk,ik->ij", P, e1[group]),
                   np.einsum("ijk,ik->ij", P, e2[group])], -1) / texel_size   # (k, 3, 2)
    e1x, e2x = xy[:, 1] - xy[:, 0], xy[:, 2] - xy[:, 0]
    flat = np.bincount(group, weights=0.5 * np.abs(e1x[:, 0] * e2x[:, 1] - e1x[:, 1] * e2x[:, 0]),
                       minlength=nf)
    true = np.bincount(group, weights=areas[tris], minlength=nf) / texel_size ** 2
    # keep the texel density: the projection shrinks folded polygons
    scale = np.where(flat > 0, np.sqrt(true / np.where(flat > 0, flat, 1.0)), 1.0)
    xy *= scale[group, None, None]
    starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])
    lo = np.minimum.reduceat(xy.min(axis=1), starts)     # (F, 2)
    xy -= lo[group, None, :]
    hi = np.maximum.reduceat(xy.max(axis=1), starts)
    size = np.ceil(hi).astype(np.int64) + 1 + 2 * padding
    rank = np.argsort(-size[:, 1], kind="stable")        # tallest first
    wmax = max(int(width), int(size[:, 0].max()))
    offset = np.zeros((nf, 2))
    x = y = shelf = 0
    for i, (sx, sy) in zip(rank.tolist(), size[rank].tolist()):
        if x + sx > wmax:
            x, y, shelf = 0, y + shelf, 0
        # xatlas aligns chart borders with texel centres; do the same (+0.5)
        offset[i] = (x + padding + 0.5, y0 + y + padding + 0.5)
        x += sx
        shelf = max(shelf, sy)
    tri_tex[tris] = xy + offset[group, None, :]
    chart_id = np.empty(nf, np.int64)
    chart_id[rank] = first_chart + np.arange(nf)
    chart[tris] = chart_id[group]
    return wmax, y + shelf


def build_atlas(mesh: MeshData, texel_size: float, *, padding: int = MIN_PADDING,
                max_texels: int = 1 << 24, on_budget: str = "reduce",
                brute_force: bool = False, proxy: bool = True) -> Atlas:
    """Chart and pack ``mesh`` into one lightmap image.

    Parameters
    ----------
    mesh : the receiving mesh (world metres).
    texel_size : requested metres per texel (> 0).
    padding : gutter between charts [texels], at least :data:`MIN_PADDING`.
    max_texels : cap on ``width * height``.
    on_budget : ``"reduce"`` raises the texel size until the atlas fits the cap (noted in
        ``messages``); ``"raise"`` raises :class:`TexelBudgetError` saying how much it would need.
    brute_force : xatlas' slower, tighter packing.
    proxy : chart a mesh denser than :data:`PROXY_OVER` triangles per texel on a decimated
        proxy (module doc); False: always on its own triangles.
    """
    if not (texel_size > 0 and math.isfinite(texel_size)):
        raise ValueError(f"mesh {mesh.name!r}: texel size must be a positive number of metres,"
                         f" got {texel_size!r}")
    if on_budget not in ("reduce", "raise"):
        raise ValueError(f"on_budget must be 'reduce' or 'raise', got {on_budget!r}")
    padding = max(int(padding), MIN_PADDING)
    m = len(mesh.triangles)
    messages: list[str] = []
    ok = ~mesh.degenerate
    areas = mesh.areas
    area = float(areas[ok].sum())
    empty = Atlas(np.zeros((1, 2)), np.zeros(mesh.n_corners, np.int64), 0, 0, texel_size,
                  np.zeros((m, 3, 2)), np.full(m, -1, np.int64), 0, 0.0, 0, messages)
    if area <= 0:
        return empty

    def need(ts: float) -> float:  # rough estimate of the packed atlas [texels]
        return 1.6 * area / ts ** 2 + 4.0 * padding * math.sqrt(area) / ts * 4

    ts = float(texel_size)
    if need(ts) > 4 * max_texels:  # hopeless before even trying: do not let xatlas run away
        if on_budget == "raise":
            raise TexelBudgetError(_budget_message(mesh.name, ts, need(ts), max_texels))
        ts0 = ts
        while need(ts) > max_texels:
            ts *= 1.1
        messages.append(f"texel size raised from {ts0:.4g} m to {ts:.4g} m to fit {max_texels} texels")

    # xatlas gets the non-degenerate triangles only (it would ignore the others anyway)
    keep = np.flatnonzero(ok)
    proxy_tris = 0
    for _attempt in range(6):
        target = int(math.ceil(PROXY_TRIANGLES_PER_TEXEL * area / ts ** 2))
        charted = None
        if proxy and len(keep) > max(PROXY_OVER * area / ts ** 2, PROXY_MIN_TRIANGLES):
            charted = _proxy_charts(mesh, keep, ts, padding, brute_force,
                                    max(target, PROXY_MIN_FACES))
        if charted is not None:
            w, h, tri_tex, chart, n_charts, util, proxy_tris = charted
        else:
            w, h, tri_tex, chart, n_charts, util = _direct_charts(mesh, keep, ts, padding,
                                                                  brute_force)
            proxy_tris = 0
        if w * h <= max_texels:
            break
        if on_budget == "raise":
            raise TexelBudgetError(_budget_message(mesh.name, ts, w * h, max_texels))
        new = ts * math.sqrt(w * h / max_texels) * 1.02
        messages.append(f"texel size raised from {ts:.4g} m to {new:.4g} m: the atlas was {w}x{h}"
                        f" texels, over the cap of {max_texels}")
        ts = new
    else:  # pragma: no cover - geometric growth always converges
        raise TexelBudgetError(_budget_message(mesh.name, ts, w * h, max_texels))

    if w == 0 or h == 0:
        empty.texel_size = ts
        return empty
    if proxy_tris:
        messages.append(f"{len(keep)} triangles ({len(keep) * ts ** 2 / area:.3g} per texel) "
                        f"charted on a {proxy_tris}-triangle proxy")

    corners = mesh.corners
    good = chart >= 0

    def corner_values() -> np.ndarray:
        c = np.zeros((mesh.n_corners, 2))  # a corner no charted triangle uses gets (0, 0)
        c[corners[good].reshape(-1)] = tri_tex[good].reshape(-1, 2)
        return c

    corner_tex = corner_values()
    split = _split_faces(mesh, tri_tex, corner_tex, good)
    if len(split):
        w2, extra = _pack_split_faces(mesh, split, ts, padding, w, h, tri_tex, chart, n_charts,
                                      areas)
        n_charts += len(split)
        w, h = w2, h + extra + padding
        corner_tex = corner_values()
        messages.append(f"{len(split)} polygon(s) that xatlas split across charts were given"
                        f" their own charts")
        if w * h > max_texels and on_budget == "raise":
            raise TexelBudgetError(_budget_message(mesh.name, ts, w * h, max_texels))
    # degenerate / uncharted triangles: their corners take the UV already given to that corner
    tri_tex[~good] = corner_tex[corners[~good]]
    corner_uv = corner_tex / [w, h]
    tri_uv = tri_tex / [w, h]
    # indexed faceVarying: unique UV values
    uv, inverse = np.unique(corner_uv, axis=0, return_inverse=True)
    return Atlas(uv=uv, uv_index_per_corner=inverse.reshape(-1).astype(np.int64), width=w, height=h,
                 texel_size=ts, triangle_uv=tri_uv, chart_of_triangle=chart,
                 n_charts=n_charts, utilization=util,
                 repaired_faces=int(len(split)), messages=messages, proxy_triangles=proxy_tris)


def _budget_message(name: str, ts: float, texels: float, cap: int) -> str:
    gb = texels * BYTES_PER_TEXEL / 1e9
    return (f"mesh {name!r}: a texel size of {ts:.4g} m needs about {texels:.3g} texels"
            f" (~{gb:.2g} GB to bake), over the cap of {cap}; use a larger texel size")
