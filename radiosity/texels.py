"""Rasterise a mesh's lightmap atlas into texels with world positions and normals.

Image coordinates: ``x = u W`` (columns, left to right), ``y = (1 - v) H`` (rows, top to bottom),
so texel ``(row r, col c)`` is the square ``[c, c+1] x [r, r+1]`` and its centre is
``(c + 0.5, r + 0.5)``; ``row = H - 1 - floor(v H)`` (usd.md §5.2).

Which texels get a value
------------------------
A texel is kept if its centre lies within ``reach`` texels (default sqrt 2) of some charted
triangle: the texels a chart covers (conservatively: any overlap), **plus a one-texel ring** around
it, because bilinear sampling anywhere inside a chart reads the four texels whose centres surround
the sample point. Each kept texel is owned by its nearest triangle (distance in texels, ties to the
lowest triangle index).

For each kept texel:

* ``position`` - the texel centre **clipped to its triangle** (the closest point of the triangle),
  nudged ``inset`` metres toward the triangle's centroid so it never lies exactly on an edge shared
  with a perpendicular wall (xatlas puts chart borders on texel centres). It is on the surface,
  never behind a wall: shadow rays start here.
* ``position_centre`` - the texel centre mapped through the triangle's affine UV->world map: on the
  triangle's plane, possibly just outside the triangle. Smooth (unshadowed) quantities are
  evaluated here, so the texel stores the smooth field's value at its centre and bilinear
  reconstruction is exact for fields linear across a chart border.
* ``normal`` - the triangle's unit geometric front normal; ``coverage`` - the fraction of the
  texel's area covered by charted triangles (4 x 4 point estimate; 0 for ring texels).

:func:`texel_samples` gives stratified jittered sample points inside chosen texels (each mapped onto
the nearest triangle touching that texel), for texels that straddle a shadow edge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .atlas import Atlas
from .geometry import MeshData

__all__ = ["TexelSet", "TexelSamples", "rasterize", "texel_samples", "closest_point_barycentric"]

#: Candidate (texel, triangle) pairs a rasterisation chunk enumerates at most.
_CHUNK_PAIRS = 1 << 19
#: Peak working memory per candidate pair of a chunk [bytes] (~30 float64 / int64 temporaries:
#: at 2 M pairs a chunk added ~550 MB, the Teapot bake's peak); rounded up.
BYTES_PER_PAIR = 300
#: Fewest pairs a chunk is ever cut to under a small memory plan.
_MIN_CHUNK_PAIRS = 1 << 14
_TOUCH = np.sqrt(0.5) + 1e-9  # a triangle farther than this from the centre cannot touch the texel
_SUB = 4                      # coverage sub-samples per side


@dataclass
class TexelSet:
    """Texels of one atlas image that carry a value (see module doc). Lengths are T."""

    width: int
    height: int
    rows: np.ndarray             #: (T,) int64
    cols: np.ndarray             #: (T,) int64
    triangle: np.ndarray         #: (T,) int64 owning triangle (mesh-local index)
    position: np.ndarray         #: (T, 3) clipped centre on the triangle [m]
    position_centre: np.ndarray  #: (T, 3) centre on the triangle's plane [m]
    normal: np.ndarray           #: (T, 3) unit front normal
    coverage: np.ndarray         #: (T,) in [0, 1]
    distance: np.ndarray         #: (T,) centre-to-triangle distance [texels], 0 inside
    touch_offsets: np.ndarray    #: (T+1,) CSR offsets into touch_triangles
    touch_triangles: np.ndarray  #: triangles whose area overlaps (may overlap) each texel

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def flat_index(self) -> np.ndarray:
        """(T,) ``row * width + col``."""
        return self.rows * self.width + self.cols

    def to_image(self, values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """Scatter per-texel ``values (T,)`` into an ``(H, W)`` float32 image."""
        img = np.full((self.height, self.width), fill, dtype=np.float32)
        img[self.rows, self.cols] = values
        return img


@dataclass
class TexelSamples:
    """Sample points inside texels: ``owner`` indexes the :class:`TexelSet`."""

    owner: np.ndarray     #: (S,) int64 texel index
    triangle: np.ndarray  #: (S,) int64
    position: np.ndarray  #: (S, 3) on the triangle [m]
    normal: np.ndarray    #: (S, 3)


def closest_point_barycentric(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Closest point of 2-D triangles ``(a, b, c)`` to points ``p`` (all (k, 2)).

    Returns ``(bary (k, 3) of the closest point, distance (k,), raw bary (k, 3) of p itself)``;
    the raw barycentrics are the affine coordinates of ``p`` (may be negative). Follows the
    Voronoi-region classification of Ericson, *Real-Time Collision Detection* §5.1.5.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        den = va + vb + vc
        v_in = vb / den
        w_in = vc / den
    cond = [(d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (vc <= 0) & (d1 >= 0) & (d3 <= 0),
            (d6 >= 0) & (d5 <= d6), (vb <= 0) & (d2 >= 0) & (d6 <= 0),
            (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)]
    v = np.select(cond, [0.0, 1.0, t_ab, 0.0, 0.0, 1.0 - t_bc], v_in)
    w = np.select(cond, [0.0, 0.0, 0.0, 1.0, t_ac, t_bc], w_in)
    bary = np.stack([1.0 - v - w, v, w], axis=1)
    q = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    dist = np.linalg.norm(p - q, axis=1)
    cross = ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        rv = (ap[:, 0] * ac[:, 1] - ap[:, 1] * ac[:, 0]) / cross
        rw = (ab[:, 0] * ap[:, 1] - ab[:, 1] * ap[:, 0]) / cross
    raw = np.stack([1.0 - rv - rw, rv, rw], axis=1)
    return bary, dist, raw


def _image_coords(atlas: Atlas) -> np.ndarray:
    """(m, 3, 2) triangle corners in image coordinates (x = u W, y = (1 - v) H)."""
    t = atlas.triangle_uv
    return np.stack([t[..., 0] * atlas.width, (1.0 - t[..., 1]) * atlas.height], axis=-1)


def _inside_count(px, py, a, b, c):
    """Point-in-triangle (either winding) for points (k, s) against triangles (k, 2) each."""
    def edge(p0, p1):
        return (p1[:, 0:1] - p0[:, 0:1]) * (py - p0[:, 1:2]) - (p1[:, 1:2] - p0[:, 1:2]) * (px - p0[:, 0:1])
    e0, e1, e2 = edge(a, b), edge(b, c), edge(c, a)
    return (((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))).sum(axis=1)


def _inset(pos: np.ndarray, centroid: np.ndarray, inset: float, mask: np.ndarray) -> np.ndarray:
    """Move ``pos[mask]`` by ``min(inset, half the way)`` toward ``centroid``."""
    if inset <= 0 or not mask.any():
        return pos
    out = pos.copy()
    d = centroid[mask] - pos[mask]
    ln = np.linalg.norm(d, axis=1)
    f = np.minimum(inset, 0.5 * ln) / np.where(ln > 0, ln, 1.0)
    out[mask] = pos[mask] + f[:, None] * d
    return out


def _border_triangles(mesh: MeshData, atlas: Atlas, usable: np.ndarray,
                      uv_area2: np.ndarray) -> np.ndarray:
    """Bool (m,): usable triangles touching their chart's border in UV - a vertex on an edge
    that only one usable triangle uses (vertices identified by their UV) - and, to be safe,
    triangles folded against their chart's orientation."""
    uvi = atlas.uv_index_per_corner[mesh.corners]                 # (m, 3) UV vertex ids
    t = np.flatnonzero(usable)
    e = np.sort(np.stack([uvi[t][:, [0, 1]], uvi[t][:, [1, 2]], uvi[t][:, [2, 0]]], 1), axis=2)
    key = e[..., 0] * (int(uvi.max(initial=0)) + 1) + e[..., 1]    # (k, 3)
    _, inv, cnt = np.unique(key.ravel(), return_inverse=True, return_counts=True)
    open_edge = (cnt[inv] == 1).reshape(-1, 3)
    tv = uvi[t]
    on_border = np.zeros(len(atlas.uv), bool)
    for j, (a, b) in enumerate(((0, 1), (1, 2), (2, 0))):
        on_border[tv[open_edge[:, j], a]] = True
        on_border[tv[open_edge[:, j], b]] = True
    border = np.zeros(len(usable), bool)
    border[t] = on_border[tv].any(axis=1)
    chart = atlas.chart_of_triangle[t]
    orient = np.bincount(chart, weights=np.sign(uv_area2[t]), minlength=int(chart.max(initial=0)) + 1)
    border[t] |= np.sign(uv_area2[t]) != np.sign(orient[chart])
    return border


def _chunk_pairs() -> int:
    """Pairs per rasterisation chunk: :data:`_CHUNK_PAIRS`, fewer when half the headroom of the
    memory plan in force holds less (recorded as a degradation)."""
    from .memory import active, gb

    plan = active()
    if plan is None:
        return _CHUNK_PAIRS
    n = max(plan.fit(_CHUNK_PAIRS, BYTES_PER_PAIR, share=0.5), _MIN_CHUNK_PAIRS)
    if n < _CHUNK_PAIRS:
        plan.degrade("texels", f"rasterisation chunks cut to {n} texel-triangle pairs from "
                               f"{_CHUNK_PAIRS} (memory limit {gb(plan.limit)})", key="texels")
    return n


def rasterize(mesh: MeshData, atlas: Atlas, *, reach: float = np.sqrt(2.0), inset: float = 0.0,
              coverage: bool = True, progress=None) -> TexelSet:
    """Texels of ``atlas`` (for ``mesh``) with world positions and normals (module doc).

    ``inset`` [m] moves positions toward their triangle's centroid (use a few times the
    occluders' epsilon). ``coverage=False`` skips the coverage estimate (``coverage`` is then 1
    for texels a triangle may overlap, 0 for ring texels). ``progress(done, total)`` is called per
    chunk of triangles.
    """
    W, H = int(atlas.width), int(atlas.height)
    empty_i = np.zeros(0, np.int64)
    if W == 0 or H == 0 or len(mesh.triangles) == 0:
        z3 = np.zeros((0, 3))
        return TexelSet(W, H, empty_i, empty_i, empty_i, z3, z3, z3, np.zeros(0), np.zeros(0),
                        np.zeros(1, np.int64), empty_i)
    img = _image_coords(atlas)
    a2, b2, c2 = img[:, 0], img[:, 1], img[:, 2]
    uv_area2 = (b2[:, 0] - a2[:, 0]) * (c2[:, 1] - a2[:, 1]) - (b2[:, 1] - a2[:, 1]) * (c2[:, 0] - a2[:, 0])
    usable = (atlas.chart_of_triangle >= 0) & ~mesh.degenerate & (np.abs(uv_area2) > 1e-12)
    tris = np.flatnonzero(usable)
    e_ab = b2 - a2
    e_ac = c2 - a2
    with np.errstate(divide="ignore"):
        inv2a = np.where(usable, 1.0 / np.where(usable, uv_area2, 1.0), 0.0)
    edge_len = np.stack([np.linalg.norm(c2 - b2, axis=1), np.linalg.norm(a2 - c2, axis=1),
                         np.linalg.norm(b2 - a2, axis=1)], axis=1)
    alt = np.abs(uv_area2)[:, None] / np.where(edge_len > 0, edge_len, 1.0)  # altitude to edge i
    lo = img[tris].min(axis=1)
    hi = img[tris].max(axis=1)
    # Only triangles on a chart's border can be the nearest to a centre outside every triangle
    # (the closest point of a chart to an outside point lies on the chart's border), so the
    # others need only be looked at as far as they can touch a texel: on fine meshes (several
    # triangles per texel) that is ~3x fewer candidate pairs, with the same result.
    rt = np.where(_border_triangles(mesh, atlas, usable, uv_area2)[tris], reach,
                  min(reach, _TOUCH))
    c0 = np.clip(np.ceil(lo[:, 0] - rt - 0.5), 0, W - 1).astype(np.int64)
    c1 = np.clip(np.floor(hi[:, 0] + rt - 0.5), 0, W - 1).astype(np.int64)
    r0 = np.clip(np.ceil(lo[:, 1] - rt - 0.5), 0, H - 1).astype(np.int64)
    r1 = np.clip(np.floor(hi[:, 1] + rt - 0.5), 0, H - 1).astype(np.int64)
    nx = np.maximum(c1 - c0 + 1, 0)
    ny = np.maximum(r1 - r0 + 1, 0)
    counts = nx * ny
    # chunk triangles so that each chunk enumerates at most ~chunk candidate pairs (the result
    # does not depend on the chunks: each texel keeps the nearest triangle over all of them)
    chunk = _chunk_pairs()
    csum = np.cumsum(counts)
    bounds = [0]
    while bounds[-1] < len(tris):
        start = csum[bounds[-1] - 1] if bounds[-1] > 0 else 0
        nxt = int(np.searchsorted(csum, start + chunk, side="right"))
        bounds.append(max(nxt, bounds[-1] + 1))
    best_parts, touch_parts = [], []
    # sub-sample lattice, shifted by an irrational fraction so that no sample falls exactly on
    # a chart edge or a shared diagonal (xatlas aligns chart borders with texel centres)
    sub = (np.arange(_SUB) + 0.5) / _SUB
    sx, sy = [g.ravel() for g in np.meshgrid(sub + 0.0131, sub + 0.0077, indexing="ij")]
    for ci in range(len(bounds) - 1):
        sl = slice(bounds[ci], bounds[ci + 1])
        cnt = counts[sl]
        k = int(cnt.sum())
        if k == 0:
            continue
        local = np.repeat(np.arange(len(cnt)), cnt)
        first = np.repeat(np.cumsum(cnt) - cnt, cnt)
        j = np.arange(k) - first
        nxl = nx[sl][local]
        col = c0[sl][local] + j % nxl
        row = r0[sl][local] + j // nxl
        t = tris[sl][local]
        centre = np.column_stack([col + 0.5, row + 0.5])
        # affine (raw) barycentrics; signed distance to edge i's line = raw_i x altitude_i
        ta = a2[t]
        ap = centre - ta
        rv = (ap[:, 0] * e_ac[t, 1] - ap[:, 1] * e_ac[t, 0]) * inv2a[t]
        rw = (e_ab[t, 0] * ap[:, 1] - e_ab[t, 1] * ap[:, 0]) * inv2a[t]
        raw = np.column_stack([1.0 - rv - rw, rv, rw])
        sd = raw * alt[t]
        margin = sd.min(axis=1)
        reach_t = rt[sl][local]
        keep = -margin <= reach_t  # farther than reach from an edge line: farther from the triangle
        t, col, row, reach_t = t[keep], col[keep], row[keep], reach_t[keep]
        raw, margin, centre = raw[keep], margin[keep], centre[keep]
        bary = raw.copy()
        dist = np.zeros(len(t))
        out = np.flatnonzero(margin < 0)
        if len(out):
            bo, do, _ = closest_point_barycentric(centre[out], a2[t[out]], b2[t[out]], c2[t[out]])
            bary[out] = bo
            dist[out] = do
        keep = dist <= reach_t
        t, col, row, bary, dist, raw, margin = (t[keep], col[keep], row[keep], bary[keep], dist[keep],
                                                raw[keep], margin[keep])
        centre = centre[keep]
        flat = row * W + col
        # coverage sub-samples for pairs that may overlap the texel
        touch = dist <= _TOUCH
        cov = np.zeros(len(t))
        if touch.any() and not coverage:
            cov[touch] = 1.0
        elif touch.any():
            ti = np.flatnonzero(touch)
            full = margin[ti] >= _TOUCH
            cov[ti[full]] = 1.0
            ti = ti[~full]
            tt = t[ti]
            px = col[ti, None] + sx[None, :]
            py = row[ti, None] + sy[None, :]
            cov[ti] = _inside_count(px, py, a2[tt], b2[tt], c2[tt]) / float(_SUB * _SUB)
        touch_parts.append((flat[touch], t[touch], cov[touch]))
        # nearest triangle per texel within the chunk
        order = np.lexsort((t, dist, flat))
        _, first_idx = np.unique(flat[order], return_index=True)
        sel = order[first_idx]
        best_parts.append((flat[sel], t[sel], dist[sel], bary[sel], raw[sel]))
        if progress is not None:
            progress(int(bounds[ci + 1]), len(tris))
    if not best_parts:
        z3 = np.zeros((0, 3))
        return TexelSet(W, H, empty_i, empty_i, empty_i, z3, z3, z3, np.zeros(0), np.zeros(0),
                        np.zeros(1, np.int64), empty_i)
    flat = np.concatenate([p[0] for p in best_parts])
    tri = np.concatenate([p[1] for p in best_parts])
    dist = np.concatenate([p[2] for p in best_parts])
    bary = np.concatenate([p[3] for p in best_parts])
    raw = np.concatenate([p[4] for p in best_parts])
    order = np.lexsort((tri, dist, flat))
    uflat, first_idx = np.unique(flat[order], return_index=True)
    sel = order[first_idx]
    tri, dist, bary, raw = tri[sel], dist[sel], bary[sel], raw[sel]
    # touching pairs as CSR over the kept texels (uflat is sorted)
    tf = np.concatenate([p[0] for p in touch_parts])
    tt = np.concatenate([p[1] for p in touch_parts])
    tc = np.concatenate([p[2] for p in touch_parts])
    o2 = np.lexsort((tt, tf))
    tf, tt, tc = tf[o2], tt[o2], tc[o2]
    pos_in = np.searchsorted(uflat, tf)
    cover = np.minimum(np.bincount(pos_in, weights=tc, minlength=len(uflat)), 1.0)
    touch_offsets = np.concatenate([[0], np.cumsum(np.bincount(pos_in, minlength=len(uflat)))])

    P = mesh.points[mesh.triangles[tri]]  # (T, 3, 3)
    position = np.einsum("ij,ijk->ik", bary, P)
    centroid = P.mean(axis=1)
    position = _inset(position, centroid, inset, np.ones(len(tri), bool))
    position_centre = np.einsum("ij,ijk->ik", raw, P)
    normals = mesh.normals[tri]
    return TexelSet(W, H, (uflat // W).astype(np.int64), (uflat % W).astype(np.int64),
                    tri.astype(np.int64), position, position_centre, normals, cover, dist,
                    touch_offsets.astype(np.int64), tt.astype(np.int64))


def texel_samples(mesh: MeshData, atlas: Atlas, texels: TexelSet, which: np.ndarray,
                  per_side: int, seed: int, *, inset: float = 0.0) -> TexelSamples:
    """``per_side**2`` stratified jittered samples in each texel ``which`` (indices into texels).

    Each sample is mapped onto the nearest triangle among those touching its texel (and the
    texel's owner), clipped to it: every sample lies on the surface. Deterministic for a seed.
    """
    which = np.asarray(which, dtype=np.int64)
    s = int(per_side) ** 2
    if len(which) == 0 or s == 0:
        z = np.zeros(0, np.int64)
        return TexelSamples(z, z, np.zeros((0, 3)), np.zeros((0, 3)))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E1]))
    g = (np.arange(per_side)[:, None] + np.zeros(per_side)[None, :]).ravel()
    h = (np.zeros(per_side)[:, None] + np.arange(per_side)[None, :]).ravel()
    jit = rng.random((len(which), s, 2))
    sx = texels.cols[which, None] + (g[None, :] + jit[..., 0]) / per_side
    sy = texels.rows[which, None] + (h[None, :] + jit[..., 1]) / per_side
    owner = np.repeat(which, s)
    px = np.column_stack([sx.ravel(), sy.ravel()])
    # candidate triangles per texel: its touching triangles plus its owner
    off = texels.touch_offsets
    n_touch = off[which + 1] - off[which]
    ncand = n_touch + 1
    cstart = np.cumsum(ncand) - ncand
    texel_of = np.repeat(np.arange(len(which)), ncand)
    j = np.arange(int(ncand.sum())) - cstart[texel_of]
    is_owner = j == n_touch[texel_of]
    if len(texels.touch_triangles):
        src_idx = np.where(is_owner, 0, off[which][texel_of] + j)
        cand_t = np.where(is_owner, texels.triangle[which][texel_of], texels.touch_triangles[src_idx])
    else:
        cand_t = texels.triangle[which][texel_of]
    # expand samples x candidates
    sample_of = np.arange(len(owner))
    texel_pos = np.repeat(np.arange(len(which)), s)  # position in `which` of each sample
    rep = ncand[texel_pos]
    pair_sample = np.repeat(sample_of, rep)
    k = np.arange(int(rep.sum())) - np.repeat(np.cumsum(rep) - rep, rep)
    pair_tri = cand_t[np.repeat(cstart[texel_pos], rep) + k]
    img = _image_coords(atlas)
    bary, dist, _ = closest_point_barycentric(px[pair_sample], img[pair_tri, 0], img[pair_tri, 1],
                                              img[pair_tri, 2])
    order = np.lexsort((pair_tri, dist, pair_sample))
    _, fi = np.unique(pair_sample[order], return_index=True)
    sel = order[fi]
    tri = pair_tri[sel]
    P = mesh.points[mesh.triangles[tri]]
    pos = np.einsum("ij,ijk->ik", bary[sel], P)
    pos = _inset(pos, P.mean(axis=1), inset, np.ones(len(tri), bool))
    return TexelSamples(owner, tri.astype(np.int64), pos, mesh.normals[tri])
