"""The texel sample lattice and its refinement (:mod:`radiosity.hr.texel_gather`, steps 1, 2).

Texels are addressed by (group, row, column): a group is a lightmap chart, rows and columns its
texel coordinates; distances are in texels, between groups infinite (:func:`group_coords`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["pick_samples", "group_coords", "TexelIndex", "RING8", "rim_texels", "foot_texels",
           "cover", "unresolved_midpoints", "buried_texels", "RIM_RADIUS", "FOOT_RADIUS",
           "MAX_PASSES", "MIN_PAIR", "NEAR_GEOMETRY_RAYS", "BURIED_RAYS", "BURIED_RING_DEG"]

#: Refinement (:mod:`radiosity.hr.texel_gather`, step 2). Chart rims get a sample within ``RIM_RADIUS * spacing``
#: texels of every rim texel, the foot of geometry standing on a chart one within
#: ``FOOT_RADIUS * spacing`` (and every foot texel where the foot line turns -- a box's corner);
#: then pairs of neighbouring samples the linear interpolant does not resolve to ``tolerance``
#: are bisected, at most ``MAX_PASSES`` times, away from standing geometry only while they are
#: more than ``MIN_PAIR * spacing`` texels apart.
RIM_RADIUS = 0.5
FOOT_RADIUS = 1 / 3
MAX_PASSES = 8
MIN_PAIR = 1 / 3
#: Samples added within ``spacing`` texels of geometry standing on the surface are gathered with
#: this many times the shadow rays of the lattice samples (up to 16): there many senders are
#: partly hidden, and 4 rays per sender scatter by ~1 % (up to 4 %) against 8 or 16.
NEAR_GEOMETRY_RAYS = 2

#: A texel is *buried* (its point lies inside a closed object standing on the surface: the floor
#: under a desk leg) when all of these many probe rays over its hemisphere -- the normal and a
#: ring at :data:`BURIED_RING_DEG` from it -- hit the back of a surface (:func:`buried_texels`).
BURIED_RAYS = 9
#: The probe ring's angle from the normal [deg]: grazing, so that from under a wide open sheet
#: (a table top, a bed) the ring's rays pass beside its edge, where a steeper ring hits its back.
BURIED_RING_DEG = 85.0

#: The 8 neighbours of a texel (row, column offsets): 4 edge neighbours first.
RING8 = np.array([(0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1)])


def on_lattice(rows, cols, k):
    return (rows % k == 0) & (cols % k == 0)


def group_coords(rows, cols, group, big):
    """(T, 3) texel coordinates with groups pushed ``big`` apart along a third axis."""
    return np.stack([cols.astype(float), rows.astype(float), group.astype(float) * big], 1)


def pick_samples(rows, cols, group, spacing, big):
    """Bool (T,): the sample texels (module doc, step 1)."""
    from scipy.spatial import cKDTree

    xyz = group_coords(rows, cols, group, big)
    sample = on_lattice(rows, cols, spacing)
    k = spacing
    while k > 1:
        k = max(1, k // 2)
        cand = np.flatnonzero(on_lattice(rows, cols, k) & ~sample)
        if not len(cand):
            continue
        if sample.any():
            d, _ = cKDTree(xyz[sample]).query(xyz[cand], k=1, distance_upper_bound=spacing + 1e-9)
            cand = cand[~np.isfinite(d)]
        # among the uncovered candidates keep a spacing-apart subset (greedy, in index order)
        while len(cand):
            sample[cand] = True
            # drop the candidates that became redundant: a candidate is redundant when another
            # candidate of the same group lies within ``spacing`` and has a smaller index
            tree = cKDTree(xyz[cand])
            pairs = tree.query_pairs(spacing + 1e-9, output_type="ndarray")
            if not len(pairs):
                break
            lose = np.zeros(len(cand), bool)
            lose[pairs.max(1)] = True
            # keep the first of each pair, re-test the dropped ones against the kept ones
            drop = cand[lose]
            sample[drop] = False
            d, _ = cKDTree(xyz[sample]).query(xyz[drop], k=1, distance_upper_bound=spacing + 1e-9)
            cand = drop[~np.isfinite(d)]
    return sample


class TexelIndex:
    """Texel lookup by (group, row, col): :meth:`find` returns texel indices, -1 where none."""

    def __init__(self, rows, cols, group):
        self.r0, self.c0, self.g0 = rows.min(), cols.min(), group.min()
        self.nr = int(rows.max() - self.r0) + 3
        self.nc = int(cols.max() - self.c0) + 3
        key = self._key(rows, cols, group)
        self.order = np.argsort(key, kind="stable")
        self.keys = key[self.order]

    def _key(self, rows, cols, group):
        return ((group - self.g0) * self.nr + (rows - self.r0 + 1)) * self.nc + (cols - self.c0 + 1)

    def find(self, rows, cols, group):
        ok = ((rows >= self.r0 - 1) & (rows - self.r0 + 1 < self.nr)
              & (cols >= self.c0 - 1) & (cols - self.c0 + 1 < self.nc))
        key = self._key(np.where(ok, rows, self.r0), np.where(ok, cols, self.c0), group)
        i = np.minimum(np.searchsorted(self.keys, key), len(self.keys) - 1)
        return np.where(ok & (self.keys[i] == key), self.order[i], -1)


def unresolved_midpoints(xyz, rows, cols, group, index, sid, E, g, b, ok, tree, tol, floor,
                          min_dist, scale=None):
    """Texels at the midpoints of pairs of neighbouring samples (``b``, ``ok`` from
    :func:`sample_gradients`) that the linear interpolant does not resolve: the first's linear
    extension misses the second by more than ``4 tol`` of the larger value plus ``floor`` [lux]
    (for a quadratic the blend's error at the midpoint is a quarter of that miss), the two are
    more than ``min_dist`` (T,) texels apart (the larger of the pair's two), and no sample lies
    within a quarter of their distance of the midpoint (a shorter pair resolves it). ``scale``
    (T,), default ``E``: the values the threshold is relative to (the total illuminance when
    ``E`` is the indirect part of it). Returns the texels (unique) and each one's largest miss
    over its threshold."""
    if not b.shape[1]:
        return sid[:0], np.zeros(0)
    a = np.broadcast_to(sid[:, None], b.shape)
    D = xyz[b, :2] - xyz[a, :2]
    miss = np.abs(E[a] + np.einsum("smc,sc->sm", D, g) - E[b])
    dist = np.sqrt((D ** 2).sum(-1))
    # where both samples are dark the threshold is 0 (floor 0 when most samples are dark): a
    # miss there is unresolved (inf), no miss is resolved (0) -- never 0 / 0
    S = E if scale is None else scale
    den = 4.0 * tol * np.maximum(S[a], S[b]) + floor
    ratio = np.where(den > 0, miss / np.where(den > 0, den, 1.0), np.where(miss > 0, np.inf, 0.0))
    bad = ok & (dist > np.maximum(min_dist[a], min_dist[b])) & (ratio > 1.0)
    si, mj = np.nonzero(bad)
    if not len(si):
        return sid[:0], np.zeros(0)
    pa, pb = a[si, mj], b[si, mj]
    t = index.find(np.rint(0.5 * (rows[pa] + rows[pb])).astype(np.int64),
                   np.rint(0.5 * (cols[pa] + cols[pb])).astype(np.int64), group[pa])
    keep = t >= 0
    t, dd, rr = t[keep], dist[si, mj][keep], ratio[si, mj][keep]
    if len(t):
        near, _ = tree.query(xyz[t], k=1)
        keep = near >= np.maximum(0.75, 0.25 * dd)
        t, rr = t[keep], rr[keep]
    order = np.lexsort((-rr, t))                    # by texel, largest ratio first
    t, rr = t[order], rr[order]
    first = np.ones(len(t), bool)
    first[1:] = t[1:] != t[:-1]
    return t[first], rr[first]


def rim_texels(n, rows, cols, group, index, cos_max):
    """Texels on the rim of their group: one of their 4 edge neighbours is missing, of another
    group, or faces a direction beyond the normal limit."""
    rim = np.zeros(len(rows), bool)
    for dr, dc in RING8[:4]:
        nb = index.find(rows + dr, cols + dc, group)
        bad = nb < 0
        ok = ~bad
        bad[ok] = np.einsum("kc,kc->k", n[ok], n[nb[ok]]) < cos_max
        rim |= bad
    return np.flatnonzero(rim)


def foot_texels(vis, n, rows, cols, group, index, cand, cos_max):
    """The texels among ``cand`` at the foot of geometry standing on their surface -- the
    segment to one of their 8 neighbour texels (same group, normal within the limit) is
    blocked -- and how many of the 8 are blocked (3 along a straight wall on the texel grid)."""
    t = np.repeat(cand, len(RING8))
    o = np.tile(RING8, (len(cand), 1))
    nb = index.find(rows[t] + o[:, 0], cols[t] + o[:, 1], group[t])
    ok = nb >= 0
    t, nb = t[ok], nb[ok]
    ok = np.einsum("kc,kc->k", n[t], n[nb]) >= cos_max
    t, nb = t[ok], nb[ok]
    if not len(t):
        return cand[:0], cand[:0]
    blocked = vis.trace(t, nb)
    return np.unique(t[blocked], return_counts=True)


def visibly_covered(vis, xyz, t, pool, r):
    """Bool (len(t),): texel ``t`` is in ``pool`` or sees one of its texels within ``r``
    texels along the surface."""
    from scipy.spatial import cKDTree

    cov = np.zeros(len(t), bool)
    if not len(t) or not len(pool):
        return cov
    k = min(8, len(pool))
    d, j = cKDTree(xyz[pool]).query(xyz[t], k=k, distance_upper_bound=r + 1e-9)
    d = np.asarray(d).reshape(len(t), k)
    j = np.asarray(j).reshape(len(t), k)
    ti, kj = np.nonzero(np.isfinite(d))
    other = pool[j[ti, kj]]
    free = other == t[ti]
    m = ~free
    free[m] = ~vis.trace(t[ti[m]], other[m])
    cov[ti[free]] = True
    return cov


def cover(vis, xyz, cand, sid, r):
    """A subset of the texels ``cand`` such that each of them sees a sample -- one of ``sid`` or
    of the subset -- within ``r`` texels (greedy in index order, so deterministic)."""
    from scipy.spatial import cKDTree

    cand = np.unique(np.asarray(cand, np.int64))
    cand = cand[~visibly_covered(vis, xyz, cand, sid, r)]
    chosen = []
    while len(cand):
        pairs = cKDTree(xyz[cand]).query_pairs(r + 1e-9, output_type="ndarray")
        lose = np.zeros(len(cand), bool)
        if len(pairs):
            lose[pairs.max(1)] = True
        chosen.append(cand[~lose])
        drop = cand[lose]
        cand = drop[~visibly_covered(vis, xyz, drop, np.concatenate(chosen), r)]
    return np.concatenate(chosen) if chosen else cand


def buried_texels(occ, x, n, cand):
    """The texels among ``cand`` whose point ``x`` (T, 3) [m] lies inside a closed object that
    stands on their surface (the floor under a desk leg, a wall behind a cupboard pushed against
    it): every one of :data:`BURIED_RAYS` probe rays from it (the normal ``n`` and a grazing ring
    at :data:`BURIED_RING_DEG` around it) hits the back of a surface. Such a texel has no light
    a viewer could see; its value is not a sample of the visible surface, so the caller fills it
    from its neighbours like a gutter instead of letting a bilinear lookup outside the object
    blend it in. A probe that leaves the scene or hits a front face says the texel is in the
    open (beside the object, under a table top): a texel wrongly called buried would lose the
    contact shadow the lattice refines there. Probes are cast in batches of
    :func:`radiosity.memory.ray_batch` rays."""
    from ..geometry import tangent_frame
    from ..memory import ray_batch

    cand = np.asarray(cand, np.int64)
    if occ is None or not len(cand):
        return cand[:0]
    k = BURIED_RAYS
    phi = 2 * np.pi * np.arange(k - 1) / (k - 1)
    c, s = np.cos(np.radians(BURIED_RING_DEG)), np.sin(np.radians(BURIED_RING_DEG))
    per = max(1, ray_batch() // k)
    buried = np.zeros(len(cand), bool)
    for lo in range(0, len(cand), per):
        sel = cand[lo:lo + per]
        nn = n[sel]
        u, v = tangent_frame(nn)
        ring = np.cos(phi)[None, :, None] * u[:, None] + np.sin(phi)[None, :, None] * v[:, None]
        d = np.concatenate([nn[:, None], c * nn[:, None] + s * ring], 1).reshape(-1, 3)
        hit = occ.intersect(np.repeat(x[sel], k, axis=0), d,
                            origin_normals=np.repeat(nn, k, axis=0), full=True)
        back = np.isfinite(hit.t) & (np.einsum("kc,kc->k", hit.normal, d) > 0)
        buried[lo:lo + per] = back.reshape(-1, k).all(1)
    return cand[buried]
