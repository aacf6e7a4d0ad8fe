"""Pull operators of the cluster tree as sparse matrices: node means and *directional* node means.

A cluster seen from afar sends ``sum_p B_p A_p max(0, n_p . w) / (pi r^2)`` toward a receiver in
direction ``-w``. Its plain area-weighted mean exitance is the wrong weight for that sum whenever
its patches differ in brightness *and* orientation -- in a room, a cluster holding a bright
floor and dim walls sends the ceiling the floor's light, not the mean (measured on the Slater
room: cluster links read 6 % low with the plain mean). So cluster links transport light per
*normal bin* (:data:`radiosity.hr.cluster.N_BINS`): each (node, bin) carries the mean exitance of
the node's patches in that bin, weighted by the bin's own projected area toward the receiver.

Columns of the directional operator are ``node * N_BINS + bin``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .cluster import N_BINS, normal_bins

__all__ = ["cluster_pull_matrix", "bin_pull_matrix", "bin_minmax", "N_BINS"]


def _node_patch_pairs(clusters):
    """(node (P,), patch (P,)) for every patch under every node (``perm[start:end]``)."""
    length = clusters.end - clusters.start
    rows = np.repeat(np.arange(clusters.n_nodes), length)
    offset = np.repeat(clusters.start - np.concatenate([[0], np.cumsum(length)[:-1]]), length)
    return rows, clusters.perm[np.arange(int(length.sum())) + offset]


def _patch_area(clusters) -> np.ndarray:
    area = np.zeros(len(clusters.perm))
    leaf = clusters.left < 0
    area[clusters.patch[leaf]] = clusters.area[leaf]
    return area


def cluster_pull_matrix(clusters) -> sp.csr_matrix:
    """``C`` (nodes x root patches): ``C @ v`` = each node's area-weighted mean of the per-patch
    ``v`` (the mean of :meth:`ClusterTree.pull`)."""
    rows, cols = _node_patch_pairs(clusters)
    vals = _patch_area(clusters)[cols] / clusters.area[rows]
    return sp.csr_matrix((vals, (rows, cols)), shape=(clusters.n_nodes, len(clusters.perm)))


def bin_pull_matrix(clusters, normals: np.ndarray) -> sp.csr_matrix:
    """``Cb`` (nodes * N_BINS x root patches): row ``node * N_BINS + b`` is the area-weighted mean
    over the node's patches whose normal (``normals`` (k, 3) of the root patches) falls in bin
    ``b`` (empty row when none does)."""
    rows, cols = _node_patch_pairs(clusters)
    b = normal_bins(normals)[cols]
    key = rows * N_BINS + b
    area = _patch_area(clusters)[cols]
    total = np.bincount(key, area, minlength=clusters.n_nodes * N_BINS)
    return sp.csr_matrix((area / total[key], (key, cols)),
                         shape=(clusters.n_nodes * N_BINS, len(clusters.perm)))


def bin_minmax(Cb: sp.csr_matrix, value_of_patch: np.ndarray):
    """Min and max (nodes * N_BINS,) of a per-patch value over each (node, bin)'s patches
    (0 for empty bins)."""
    Cb = Cb.tocsr()
    n = Cb.shape[0]
    lo = np.zeros(n)
    hi = np.zeros(n)
    counts = np.diff(Cb.indptr)
    full = np.flatnonzero(counts)
    if len(full):
        v = value_of_patch[Cb.indices]
        starts = Cb.indptr[full]
        lo[full] = np.minimum.reduceat(v, starts)
        hi[full] = np.maximum.reduceat(v, starts)
    return lo, hi


def bin_geometry(clusters):
    """Per-(node, bin) geometry of the occupied normal bins, cached on the tree.

    Returns ``(V (m, K, 3) [m^2], centroid (m, K, 3) [m], bin (m, K) int, count (m,))``: for each
    node its occupied bins first (``count`` of them, K the most any node has): the bin's
    ``sum A_k n_k`` and area-weighted centroid. A bin seen at grazing incidence (a wall from a
    point above the room) sends light in proportion to ``V . w`` measured *from its own
    centroid*: measured from the node's centroid it read 50-90 % low on a box's walls.
    """
    cache = getattr(clusters, "_bin_geometry", None)
    if cache is not None:
        return cache
    nn = clusters.n_nodes
    leaf = clusters.left < 0
    lp = clusters.patch[leaf]
    li = np.flatnonzero(leaf)
    b_of = normal_bins(clusters._normal[lp])
    area = np.zeros((nn, N_BINS))
    moment = np.zeros((nn, N_BINS, 3))
    area[li, b_of] = clusters.area[li]
    moment[li, b_of] = clusters._tri[lp].mean(axis=1) * clusters.area[li, None]
    for ids in reversed(clusters.levels):
        inn = ids[clusters.left[ids] >= 0]
        if len(inn):
            l, r = clusters.left[inn], clusters.right[inn]
            area[inn] = area[l] + area[r]
            moment[inn] = moment[l] + moment[r]
    occupied = area > 0
    count = occupied.sum(1)
    K = int(count.max()) if nn else 0
    order = np.argsort(~occupied, axis=1, kind="stable")[:, :K]
    take = (lambda a: np.take_along_axis(a, order[:, :, None], 1))
    a_k = np.take_along_axis(area, order, 1)
    cen = take(moment) / np.where(a_k > 0, a_k, 1.0)[:, :, None]
    out = (take(clusters.bins), cen, order.astype(np.int64), count.astype(np.int64))
    clusters._bin_geometry = out
    return out
