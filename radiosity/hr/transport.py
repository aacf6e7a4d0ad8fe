"""The light transport of the hierarchy: the leaf operator ``G`` and the cluster tree's pulls.

:class:`TransportOperator` is the solver's leaf transport, assembled from the links each round:
``H = G x`` maps the leaves' exitance ``x`` [lm/m^2] to their gathered indirect illuminance
``H`` [lux] (pull ``x`` up to elements and clusters, move it over the links, push it down to
the leaves), normalised on enclosed leaves (:func:`normalise`); ``rmatvec`` is its transpose
(the adjoint transport of :mod:`.importance`).

Pull operators of the cluster tree as sparse matrices: node means and *directional* node means.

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

__all__ = ["TransportOperator", "LeafTree", "normalise", "cluster_pull_matrix", "bin_pull_matrix",
           "bin_minmax", "N_BINS"]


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


class LeafTree:
    """Level lists of the element forest, for push (top-down) and pull (bottom-up) sweeps.

    ``levels[L]`` the element ids at level ``L``; ``leaves`` (L,) the leaf ids; ``anc``
    (leaves x elements) 0/1: leaf ``i`` lies in element ``j``; ``pull_m`` (elements x leaves)
    the area-weighted mean of the leaves under each element.
    """

    def __init__(self, elem):
        self.levels = [np.flatnonzero(elem.level == L) for L in range(int(elem.level.max()) + 1)]
        self.leaves = elem.leaves()
        self.anc = elem.ancestors_matrix()[self.leaves].tocsr()          # (n_leaf, n_elem)
        self.pull_m = (sp.diags(1.0 / elem.area) @ self.anc.T.multiply(
            elem.area[self.leaves][None, :])).tocsr()                       # (n_elem, n_leaf)
        self._elem = elem

    def minmax(self, leaf_value: np.ndarray):
        """Min and max (n_elem,) of a per-leaf value over the leaves under each element."""
        elem = self._elem
        vmin = np.zeros(elem.n)
        vmax = np.zeros(elem.n)
        vmin[self.leaves] = leaf_value
        vmax[self.leaves] = leaf_value
        for ids in reversed(self.levels):
            inn = ids[elem.child[ids] >= 0]
            if len(inn):
                ch = elem.child[inn][:, None] + np.arange(4)
                vmin[inn] = vmin[ch].min(1)
                vmax[inn] = vmax[ch].max(1)
        return vmin, vmax


class TransportOperator:
    """The leaf transport ``G`` of one round: ``H = G x`` [lux] from leaf exitances ``x``
    [lm/m^2] (module doc), ``G = diag(r) . Push . (Ge + Gb Cb) . Pull . diag(c)``.

    Built from ``elements``, the cluster tree ``clusters``, the ``links``
    (:class:`~radiosity.hr.links.LinkSet`: element links form ``Ge`` (elements x elements),
    cluster links ``Gb`` (elements x node bins) through their transport weights), the
    :func:`bin_pull_matrix` ``bin_pull`` and ``enclosed`` (bool per root patch): the row and
    column scales ``r``, ``c`` (:func:`normalise`) make the transport of enclosed leaves sum
    to one both ways.

    Attributes: ``tree`` (:class:`LeafTree`), ``leaves``, ``rho`` and ``area`` (L,) [m^2] of
    the leaves, ``row_scale`` and ``col_scale`` (L,).
    """

    def __init__(self, elements, clusters, links, bin_pull, enclosed: np.ndarray):
        self.tree = tree = LeafTree(elements)
        self.leaves = tree.leaves
        self.rho = elements.rho[self.leaves]
        self.area = elements.area[self.leaves]
        self.clusters = clusters
        ne = elements.n
        self._nroot = elements.n_roots
        self._root_area = elements.area[: self._nroot]
        el = links.send >= 0
        self._Ge = sp.csr_matrix((links.F[el], (links.recv[el], links.send[el])), shape=(ne, ne))
        # cluster links carry light per (node, normal bin)
        to_recv = sp.csr_matrix((links.vis, (links.recv, np.arange(len(links)))),
                                shape=(ne, len(links)))
        self._Gb = (to_recv @ links.tw).tocsr()
        self._Cb = bin_pull
        self._T = (tree.pull_m.T.tocsr(), tree.anc.T.tocsr(), self._Ge.T.tocsr(),
                   self._Gb.T.tocsr(), bin_pull.T.tocsr())
        self.row_scale, self.col_scale = normalise(self.raw_matvec, self.raw_rmatvec, self.area,
                                                   enclosed[elements.root[self.leaves]])

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.leaves), len(self.leaves))

    def raw_matvec(self, x: np.ndarray) -> np.ndarray:
        """The links' gather before normalisation: pull, transport, push."""
        be = self.tree.pull_m @ x
        return self.tree.anc @ (self._Ge @ be + self._Gb @ (self._Cb @ be[: self._nroot]))

    def raw_rmatvec(self, u: np.ndarray) -> np.ndarray:
        """The transpose of :meth:`raw_matvec`."""
        pull_t, anc_t, Ge_t, Gb_t, Cb_t = self._T
        t = anc_t @ u
        ge = Ge_t @ t
        ge[: self._nroot] += Cb_t @ (Gb_t @ t)
        return pull_t @ ge

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """``H = G x``: the leaves' indirect illuminance [lux] from their exitance ``x``."""
        return self.row_scale * self.raw_matvec(self.col_scale * x)

    def rmatvec(self, u: np.ndarray) -> np.ndarray:
        """``G^T u``, the adjoint transport."""
        return self.col_scale * self.raw_rmatvec(self.row_scale * u)

    def adjoint(self, g: np.ndarray, rtol: float = 1e-3) -> np.ndarray:
        """The importance ``y`` (L,) of a functional ``g . x`` of the leaves' exitance: the
        solution of the adjoint ``(I - G^T diag(rho)) y = g`` (GMRES to ``rtol``; light that
        reaches ``g`` after any number of bounces counts), clipped to be non-negative."""
        from scipy.sparse.linalg import LinearOperator, gmres

        L = len(self.rho)
        op = LinearOperator((L, L), matvec=lambda v: v - self.rmatvec(self.rho * v), dtype=float)
        y, _ = gmres(op, g, x0=g.copy(), rtol=rtol, atol=0.0, restart=60, maxiter=50)
        return np.maximum(y, 0.0)  # importance is non-negative; clip GMRES round-off

    def pull(self, x: np.ndarray):
        """``(B_elem (n_elem,), B_node (nodes,))`` [lm/m^2]: the area-weighted mean exitance of
        every element and every cluster node, from the leaves' ``x``."""
        be = self.tree.pull_m @ x
        bn = self.clusters.pull(be[: self._nroot], self._root_area)[0]
        return be, bn


def normalise(gather, gather_t, area, enclosed, sweeps: int = 8):
    """Row and column scales ``(r, c)`` of the leaf transport ``G`` so that ``diag(r) G diag(c)``
    has, on enclosed leaves, unit row sums (an enclosed receiver sees surfaces in every
    direction: its visible form factors sum to 1) and unit area-weighted column sums (all the
    light an enclosed sender sends lands somewhere) -- Sinkhorn's alternating scaling.

    Why: the form factors' quadrature leaves a net error of ~0.3 % per row, which ``1/(1-rho)``
    amplifies (rho 0.95 closed box: +6 % of the indirect light and of the energy balance).
    Unit row sums fix each receiver's total; unit column sums make absorbed = emitted exactly.
    """
    r = np.ones(len(area))
    c = np.ones(len(area))
    if not enclosed.any():
        return r, c
    for _ in range(sweeps):
        rs = r * gather(c)
        r = np.where(enclosed & (rs > 0), r / np.where(rs > 0, rs, 1.0), r)
        cs = c * gather_t(r * area) / area
        c = np.where(enclosed & (cs > 0), c / np.where(cs > 0, cs, 1.0), c)
    return r, c
