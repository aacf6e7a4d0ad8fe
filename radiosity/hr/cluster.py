"""Cluster hierarchy over the root patches: a bounding-volume tree used as one-sided clusters.

Why: linking every pair of root patches is O(k^2). Instead each receiver element links to
*clusters* of senders that are small as seen from it (a Barnes-Hut opening criterion,
``radius / distance < theta``), so the initial links number O(k log k), and the refinement
oracle opens a cluster link (replaces it by links to the two child clusters) when the light it
carries is not known precisely enough. Receivers are always elements, so light gathered over a
cluster link lands on a surface with a definite normal; a sender cluster is described by

* its total area and area-weighted mean exitance (pulled up from its patches), and
* its *projected-area function* ``P(d) = sum_k A_k max(0, n_k . d)`` (the light a uniform
  cluster sends toward ``d`` is ``B P(d) / pi`` per steradian), stored as the vector sums
  ``V_b = sum A_k n_k`` over :data:`N_BINS` bins of normal directions: ``P(d) ~ sum_b
  max(0, V_b . d)``, exact whenever the normals within a bin all face ``d`` or all face away
  (e.g. axis-aligned rooms), approximate only for bins straddling the horizon of ``d``.

References: Smits, Arvo & Greenberg 1994 (clustering for hierarchical radiosity); Sillion 1995
(volume clusters); Barnes & Hut 1986 (opening criterion).

The tree is a balanced binary split (deterministic; node 0 is the root, leaves hold exactly one
patch): every node's patches are split at the median of their centroids along the longest axis of
the centroids' bounding box (``split="median"``, the default), ties broken by a 3-D Morton order.
Compact nodes matter: the number of cluster links per receiver and tree level grows with a
node's ``radius^2 / area``, and the former split -- the median of the Morton order itself
(``split="morton"``), whose nodes are unions of octree cells strung along the curve -- gave
nodes of 2-3x that ratio and, on a 8 x 6 x 3 m room with objects, 212 initial links per patch at
3.3 k patches growing to 319 at 31.5 k, against 83 and 76 (and 76 at 243 k) for the median split
(``bench/scaling``).
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from .sender import node_code

__all__ = ["ClusterTree", "N_BINS", "normal_bins"]

#: Normal-direction bins: 6 cube faces x 4 quadrants.
N_BINS = 24


def normal_bins(n: np.ndarray) -> np.ndarray:
    """Bin index in 0..N_BINS-1 of unit normals ``(k, 3)``: dominant signed axis, quadrant."""
    n = np.asarray(n, float)
    ax = np.argmax(np.abs(n), axis=1)
    sgn = np.take_along_axis(n, ax[:, None], 1)[:, 0] < 0
    face = 2 * ax + sgn
    o1 = n[np.arange(len(n)), (ax + 1) % 3] < 0
    o2 = n[np.arange(len(n)), (ax + 2) % 3] < 0
    return (4 * face + 2 * o1 + o2).astype(np.int64)


def _spread_bits(v: np.ndarray) -> np.ndarray:
    v = v.astype(np.uint64) & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def morton_order(points: np.ndarray) -> np.ndarray:
    """Permutation sorting points (k, 3) along a 63-bit Morton curve (stable, deterministic)."""
    p = np.asarray(points, float)
    if len(p) == 0:
        return np.zeros(0, np.int64)
    lo, hi = p.min(0), p.max(0)
    ext = np.where(hi > lo, hi - lo, 1.0)
    q = np.clip(((p - lo) / ext * (2 ** 21 - 1)).astype(np.int64), 0, 2 ** 21 - 1)
    code = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1)) | (
        _spread_bits(q[:, 2]) << np.uint64(2))
    return np.argsort(code, kind="stable")


class ClusterTree:
    """Binary cluster tree over root patches.

    Parameters
    ----------
    tri : (k, 3, 3) root patch vertices [m]; normal (k, 3) unit; area (k,) [m^2].
    split : ``"median"`` (longest-axis median split, default) or ``"morton"`` (median of the
        Morton order; the former behaviour, kept for comparison) -- module doc.

    Attributes
    ----------
    perm : (k,) patches in tree order; node ``i`` covers ``perm[start[i]:end[i]]``.
    left, right : (m,) child node ids (-1 at leaves); patch (m,) patch of a leaf (-1 inside).
    lo, hi : (m, 3) bounds [m]; center (m, 3) bounds centre; radius (m,) half diagonal [m].
    centroid (m, 3) area-weighted centroid [m]; area (m,) [m^2]; bins (m, N_BINS, 3) [m^2].
    levels : list of node-id arrays, root level first.
    """

    def __init__(self, tri: np.ndarray, normal: np.ndarray, area: np.ndarray,
                 split: str = "median"):
        tri = np.asarray(tri, float)
        k = len(tri)
        if k == 0:
            raise ValueError("cluster tree: no patches")
        if split not in ("median", "morton"):
            raise ValueError(f"cluster tree: split must be 'median' or 'morton', got {split!r}")
        cen = tri.mean(axis=1)
        self.perm = morton_order(cen)
        starts, ends, lefts, rights, levels = [np.array([0])], [np.array([k])], [], [], []
        cur_s, cur_e = np.array([0]), np.array([k])
        next_id = 1
        ids = np.array([0])
        while True:
            levels.append(ids)
            inner = (cur_e - cur_s) > 1
            m = int(inner.sum())
            lf = np.full(len(ids), -1)
            rt = np.full(len(ids), -1)
            if m == 0:
                lefts.append(lf)
                rights.append(rt)
                break
            if split == "median":
                self._sort_longest_axis(cen, cur_s[inner], cur_e[inner])
            mid = (cur_s[inner] + cur_e[inner]) // 2
            lf[inner] = next_id + 2 * np.arange(m)
            rt[inner] = lf[inner] + 1
            lefts.append(lf)
            rights.append(rt)
            ns = np.stack([cur_s[inner], mid], 1).reshape(-1)
            ne = np.stack([mid, cur_e[inner]], 1).reshape(-1)
            ids = next_id + np.arange(2 * m)
            next_id += 2 * m
            starts.append(ns)
            ends.append(ne)
            cur_s, cur_e = ns, ne
        allids = np.concatenate(levels)
        nn = next_id
        self.n_nodes = nn
        self.start = np.zeros(nn, np.int64)
        self.end = np.zeros(nn, np.int64)
        self.left = np.full(nn, -1, np.int64)
        self.right = np.full(nn, -1, np.int64)
        self.start[allids] = np.concatenate(starts)
        self.end[allids] = np.concatenate(ends)
        self.left[allids] = np.concatenate(lefts)
        self.right[allids] = np.concatenate(rights)
        self.levels = levels
        leaf = self.left < 0
        self.patch = np.full(nn, -1, np.int64)
        self.patch[leaf] = self.perm[self.start[leaf]]
        self.node_of_patch = np.zeros(k, np.int64)
        self.node_of_patch[self.patch[leaf]] = np.flatnonzero(leaf)
        # bottom-up geometry
        self.lo = np.zeros((nn, 3))
        self.hi = np.zeros((nn, 3))
        self.area = np.zeros(nn)
        self.centroid = np.zeros((nn, 3))
        self.bins = np.zeros((nn, N_BINS, 3))
        lp = self.patch[leaf]
        self.lo[leaf] = tri[lp].min(axis=1)
        self.hi[leaf] = tri[lp].max(axis=1)
        self.area[leaf] = area[lp]
        self.centroid[leaf] = cen[lp] * area[lp, None]
        b = normal_bins(normal[lp])
        li = np.flatnonzero(leaf)
        self.bins[li, b] = normal[lp] * area[lp, None]
        for ids in reversed(levels):
            inn = ids[self.left[ids] >= 0]
            if len(inn) == 0:
                continue
            l, r = self.left[inn], self.right[inn]
            self.lo[inn] = np.minimum(self.lo[l], self.lo[r])
            self.hi[inn] = np.maximum(self.hi[l], self.hi[r])
            self.area[inn] = self.area[l] + self.area[r]
            self.centroid[inn] = self.centroid[l] + self.centroid[r]
            self.bins[inn] = self.bins[l] + self.bins[r]
        self.centroid /= np.where(self.area > 0, self.area, 1.0)[:, None]
        self.center = 0.5 * (self.lo + self.hi)
        self.radius = 0.5 * np.linalg.norm(self.hi - self.lo, axis=1)
        self.cum_area = np.concatenate([[0.0], np.cumsum(area[self.perm])])
        self._tri = tri
        self._normal = normal

    def _sort_longest_axis(self, cen: np.ndarray, s: np.ndarray, e: np.ndarray) -> None:
        """Reorder ``perm[s_i:e_i]`` of every node i by its patches' centroid coordinate along
        the longest axis of their bounding box (stable: ties keep the Morton order)."""
        length = e - s
        seg = np.repeat(np.arange(len(s)), length)
        first = np.concatenate([[0], np.cumsum(length)[:-1]])
        pos = np.arange(int(length.sum())) - np.repeat(first, length) + np.repeat(s, length)
        c = cen[self.perm[pos]]
        ext = np.maximum.reduceat(c, first, axis=0) - np.minimum.reduceat(c, first, axis=0)
        axis = np.argmax(ext, axis=1)
        order = np.lexsort((c[np.arange(len(pos)), axis[seg]], seg))
        self.perm[pos] = self.perm[pos[order]]

    def descendants(self, node: np.ndarray, depth: int) -> np.ndarray:
        """(L, 2**depth) descendants of ``node`` (L,) ``depth`` levels below (a leaf stands for
        itself, padded -1)."""
        cur = np.asarray(node, np.int64)[:, None]
        for _ in range(depth):
            l = np.where(cur >= 0, self.left[np.maximum(cur, 0)], -1)
            r = np.where(cur >= 0, self.right[np.maximum(cur, 0)], -1)
            leaf = (cur >= 0) & (l < 0)
            l = np.where(leaf, cur, l)
            cur = np.stack([l, r], 2).reshape(len(node), -1)
        return cur

    def bins_below(self, depth: int) -> np.ndarray:
        """(m,) the occupied normal bins of every node's descendants ``depth`` levels down,
        summed: the most transport-weight entries a cluster link from the node holds
        (:func:`~.links.geometric_form_factors`). Computed once per depth."""
        cache = self.__dict__.setdefault("_bins_below", {})
        if depth not in cache:
            count = self.bin_geometry[3]
            out = np.zeros(self.n_nodes, np.int64)
            for s in range(0, self.n_nodes, 1 << 16):
                d = self.descendants(np.arange(s, min(self.n_nodes, s + (1 << 16))), depth)
                out[s: s + len(d)] = np.where(d >= 0, count[np.maximum(d, 0)], 0).sum(1)
            cache[depth] = out
        return cache[depth]

    # ------------------------------------------------------------------ light
    @cached_property
    def bin_geometry(self):
        """Per-(node, bin) geometry of the occupied normal bins, computed once per tree.

        ``(V (m, K, 3) [m^2], centroid (m, K, 3) [m], bin (m, K) int, count (m,))``: for each
        node its occupied bins first (``count`` of them, K the most any node has): the bin's
        ``sum A_k n_k`` and area-weighted centroid. A bin seen at grazing incidence (a wall
        from a point above the room) sends light in proportion to ``V . w`` measured *from its
        own centroid*: measured from the node's centroid it read 50-90 % low on a box's walls.
        """
        nn = self.n_nodes
        leaf = self.left < 0
        lp = self.patch[leaf]
        li = np.flatnonzero(leaf)
        b_of = normal_bins(self._normal[lp])
        area = np.zeros((nn, N_BINS))
        moment = np.zeros((nn, N_BINS, 3))
        area[li, b_of] = self.area[li]
        moment[li, b_of] = self._tri[lp].mean(axis=1) * self.area[li, None]
        for ids in reversed(self.levels):
            inn = ids[self.left[ids] >= 0]
            if len(inn):
                l, r = self.left[inn], self.right[inn]
                area[inn] = area[l] + area[r]
                moment[inn] = moment[l] + moment[r]
        occupied = area > 0
        count = occupied.sum(1)
        K = int(count.max()) if nn else 0
        order = np.argsort(~occupied, axis=1, kind="stable")[:, :K]
        take = (lambda a: np.take_along_axis(a, order[:, :, None], 1))
        a_k = np.take_along_axis(area, order, 1)
        cen = take(moment) / np.where(a_k > 0, a_k, 1.0)[:, :, None]
        return take(self.bins), cen, order.astype(np.int64), count.astype(np.int64)

    def pull(self, value_of_patch: np.ndarray, area_of_patch: np.ndarray):
        """Area-weighted mean, min and max of a per-patch quantity for every node.

        Returns (mean (m,), lo (m,), hi (m,)).
        """
        nn = self.n_nodes
        mean = np.zeros(nn)
        vmin = np.zeros(nn)
        vmax = np.zeros(nn)
        leaf = self.left < 0
        lp = self.patch[leaf]
        mean[leaf] = value_of_patch[lp] * area_of_patch[lp]
        vmin[leaf] = value_of_patch[lp]
        vmax[leaf] = value_of_patch[lp]
        for ids in reversed(self.levels):
            inn = ids[self.left[ids] >= 0]
            if len(inn) == 0:
                continue
            l, r = self.left[inn], self.right[inn]
            mean[inn] = mean[l] + mean[r]
            vmin[inn] = np.minimum(vmin[l], vmin[r])
            vmax[inn] = np.maximum(vmax[l], vmax[r])
        mean /= np.where(self.area > 0, self.area, 1.0)
        return mean, vmin, vmax

    def projected_area(self, nodes: np.ndarray, d: np.ndarray) -> np.ndarray:
        """``sum_k A_k max(0, n_k . d)`` [m^2] of nodes ``(L,)`` toward unit directions ``(L, 3)``."""
        out = np.empty(len(nodes))
        step = 1 << 16
        for s in range(0, len(nodes), step):
            sl = slice(s, s + step)
            v = self.bins[nodes[sl]]
            out[sl] = np.maximum(0.0, np.einsum("lbc,lc->lb", v, d[sl])).sum(axis=1)
        return out

    def sample(self, nodes: np.ndarray, u: np.ndarray, uv: np.ndarray, cdf=None):
        """Points on the patches of nodes: area-uniform, or by ``cdf``.

        ``u`` (L, s) in [0, 1) picks the patch (a quantile of area, or of ``cdf``), ``uv``
        (L, s, 2) the point in it.
        ``cdf`` (patches + 1,): another cumulative weight over the patches in tree order
        (``cum_area``'s layout) to pick them by, e.g. their light (area times exitance); a node
        whose weight is zero is sampled by area.
        Returns (points (L, s, 3) [m], normals (L, s, 3), patch ids (L, s)).
        """
        cum = np.broadcast_to(self.cum_area, self.cum_area.shape)
        if cdf is not None:
            cdf = np.asarray(cdf, float)
            zero = cdf[self.end[nodes]] <= cdf[self.start[nodes]]
            if zero.any():     # sampled by area: each node by its own cdf, searched per row
                out = [np.empty(u.shape + (3,)), np.empty(u.shape + (3,)),
                       np.empty(u.shape, np.int64)]
                for sel, c in ((zero, None), (~zero, cdf)):
                    if sel.any():
                        for o, v in zip(out, self.sample(nodes[sel], u[sel], uv[sel], c)):
                            o[sel] = v
                return tuple(out)
            cum = cdf
        s0 = cum[self.start[nodes]]
        s1 = cum[self.end[nodes]]
        target = s0[:, None] + u * (s1 - s0)[:, None]
        pos = np.searchsorted(cum, target, side="right") - 1
        pos = np.clip(pos, self.start[nodes][:, None], self.end[nodes][:, None] - 1)
        pid = self.perm[pos]
        t = self._tri[pid]
        a, b = uv[..., 0], uv[..., 1]
        flip = a + b > 1
        a = np.where(flip, 1 - a, a)
        b = np.where(flip, 1 - b, b)
        p = t[..., 0, :] + a[..., None] * (t[..., 1, :] - t[..., 0, :]) + b[..., None] * (
            t[..., 2, :] - t[..., 0, :])
        return p, self._normal[pid], pid


def initial_links(tree: ClusterTree, centroid: np.ndarray, normal: np.ndarray,
                  radius: np.ndarray, verts: np.ndarray, theta: float = 0.5,
                  chunk: int = 2048):
    """Barnes-Hut linking of every root patch (as receiver) against the cluster tree.

    A (receiver, node) pair is accepted as a cluster link when the node is an internal node with
    ``max(r_node, r_recv) < theta * distance`` and the receiver lies outside the node's bounding
    sphere; it is dropped when the node's box lies wholly behind the receiver's plane; otherwise
    the node is opened. Leaves become element links (dropped when either triangle lies wholly
    behind the other's plane -- they cannot exchange light -- or it is the receiver itself).

    Returns (recv (L,) int64 root ids, send (L,) int64 sender codes: patch id >= 0 or -1 - node).
    Work and output are O(k log k) for k patches when patch sizes are comparable.
    """
    k = len(centroid)
    out_r, out_s = [], []
    corners = np.array([[i, j, l] for i in (0, 1) for j in (0, 1) for l in (0, 1)], float)
    for c0 in range(0, k, chunk):
        r = np.arange(c0, min(k, c0 + chunk))
        nd = np.zeros(len(r), np.int64)
        while len(r):
            leaf = tree.left[nd] < 0
            # --- leaves: element links
            if leaf.any():
                rr, pp = r[leaf], tree.patch[nd[leaf]]
                ok = pp != rr
                rr, pp = rr[ok], pp[ok]
                h1 = np.einsum("kvc,kc->kv", verts[pp] - centroid[rr][:, None], normal[rr]).max(1)
                h2 = np.einsum("kvc,kc->kv", verts[rr] - centroid[pp][:, None], normal[pp]).max(1)
                tol = 1e-9 * (radius[rr] + radius[pp])
                ok = (h1 > tol) & (h2 > tol)
                out_r.append(rr[ok])
                out_s.append(pp[ok])
            r, nd = r[~leaf], nd[~leaf]
            if not len(r):
                break
            lo, hi = tree.lo[nd], tree.hi[nd]
            cor = lo[:, None] + corners[None] * (hi - lo)[:, None]
            h = np.einsum("kvc,kc->kv", cor - centroid[r][:, None], normal[r]).max(1)
            front = h > 1e-9 * tree.radius[nd]
            r, nd = r[front], nd[front]
            dist = np.linalg.norm(tree.center[nd] - centroid[r], axis=1)
            acc = (np.maximum(tree.radius[nd], radius[r]) < theta * dist) & (
                dist > tree.radius[nd] + radius[r])
            out_r.append(r[acc])
            out_s.append(node_code(nd[acc]))
            r, nd = r[~acc], nd[~acc]
            r = np.repeat(r, 2)
            nd = np.stack([tree.left[nd[::1]], tree.right[nd]], 1).reshape(-1) if len(nd) else nd
    if not out_r:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(out_r).astype(np.int64), np.concatenate(out_s).astype(np.int64)
