"""Interpolation of texel samples (:mod:`radiosity.hr.texel_gather`, steps 3, 4): gradients
fitted to each sample's neighbours, modified-Shepard blends of their linear extensions, and the
along-surface visibility that keeps a blend from leaking across geometry standing on a chart.
Texel coordinates ``xyz`` (T, 3) as :func:`~radiosity.hr.texel_lattice.group_coords`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PairVisibility", "knn", "shepard_weights", "sample_gradients", "blend",
           "GRADIENT_NEIGHBOURS", "GRADIENT_RIDGE", "WORKERS"]

#: Threads of the nearest-sample queries (``cKDTree.query(workers=)``; -1: every core). Each
#: query is answered on its own, so the result does not depend on it.
WORKERS = -1

#: Samples a sample's gradient is fitted to (:func:`sample_gradients`).
GRADIENT_NEIGHBOURS = 12
#: Ridge of the gradient fit, relative to the trace of its normal matrix: a direction the
#: neighbours do not span (a row of samples along a narrow chart) gets no slope.
GRADIENT_RIDGE = 1e-3


class PairVisibility:
    """Whether texels ``a`` and ``b`` see each other along their surface: the segment between
    them, both ends lifted off the surface by the same small height (16 ray epsilons), so that
    it runs parallel to it and only geometry standing on the surface blocks it. Pairs already
    traced are remembered (the refinement passes re-test the same sample pairs)."""

    def __init__(self, sol, x, n):
        self.occ = sol.occluders
        self.x, self.n = x, n
        self.h = 16.0 * float(getattr(self.occ, "epsilon", 0.0)) if self.occ is not None else 0.0
        self.lifted = x + self.h * n if self.occ is not None else x
        self.T = len(x)
        self.keys = np.zeros(0, np.int64)
        self.vals = np.zeros(0, bool)
        self.rays = 0

    def trace(self, a, b):
        """Blocked (k,) for texel index arrays ``a``, ``b`` (k,), without memory."""
        if self.occ is None or not len(a):
            return np.zeros(len(a), bool)
        self.rays += len(a)
        return self.occ.occluded(self.lifted[a], self.lifted[b], self.n[a], self.n[b])

    def blocked(self, a, b):
        """Blocked (k,), remembered per unordered pair."""
        if self.occ is None or not len(a):
            return np.zeros(len(a), bool)
        key = np.minimum(a, b).astype(np.int64) * self.T + np.maximum(a, b)
        out = np.zeros(len(a), bool)
        known = np.zeros(len(a), bool)
        if len(self.keys):
            i = np.minimum(np.searchsorted(self.keys, key), len(self.keys) - 1)
            known = self.keys[i] == key
            out[known] = self.vals[i[known]]
        new = np.flatnonzero(~known)
        if len(new):
            uk, first = np.unique(key[new], return_index=True)
            res = self.trace(a[new[first]], b[new[first]])
            out[new] = res[np.searchsorted(uk, key[new])]
            keys = np.concatenate([self.keys, uk])
            vals = np.concatenate([self.vals, res])
            order = np.argsort(keys, kind="stable")
            self.keys, self.vals = keys[order], vals[order]
        return out


def knn(tree, sid, xyz, q, k, cap):
    """The ``k`` nearest samples of texels ``q`` (m,): sample texels (m, k), their distances
    (m, k) [texels] and the Shepard radius R (m,): the distance to the next-nearest sample,
    capped at ``cap``."""
    kq = min(k + 1, len(sid))
    d, j = tree.query(xyz[q], k=kq, workers=WORKERS)
    d = np.asarray(d, float).reshape(len(q), kq)
    j = np.asarray(j).reshape(len(q), kq)
    if kq > k:
        R = np.minimum(d[:, -1], cap)
        d, j = d[:, :-1], j[:, :-1]
    else:
        R = np.full(len(q), float(cap))
    return sid[j], d, R


def shepard_weights(vis, n, group, q, s, d, R, cos_max):
    """Modified-Shepard weights (m, k) of samples ``s`` (m, k) at texels ``q`` (m,),
    ``((R - d) / (R d))^2``: zero for a sample of another group, one whose normal differs by
    more than the limit, or one the texel does not see along the surface (``vis``, a
    :class:`PairVisibility`); and ``cut`` (m,): an otherwise usable sample was hidden --
    geometry stands on the surface within reach.

    In blocks of texels whose pairs fit one ray batch of the memory plan in force
    (:func:`radiosity.memory.ray_batch`): every texel of a lightmap at once held ~4 x 24 B of
    segment ends and normals per pair (the Teapot's 800 k texels: +160 MB at the solve's peak).
    Each row is computed on its own, so the result does not depend on the blocks."""
    from ..memory import ray_batch

    m, k = np.shape(s)
    rows = max(1, ray_batch() // max(k, 1))
    if m > rows:
        w = np.empty((m, k))
        cut = np.empty(m, bool)
        for lo in range(0, m, rows):
            sl = slice(lo, min(m, lo + rows))
            w[sl], cut[sl] = _shepard_block(vis, n, group, q[sl], s[sl], d[sl], R[sl], cos_max)
        return w, cut
    return _shepard_block(vis, n, group, q, s, d, R, cos_max)


def _shepard_block(vis, n, group, q, s, d, R, cos_max):
    d = np.maximum(d, 1e-12)
    w = (np.maximum(R[:, None] - d, 0.0) / (R[:, None] * d)) ** 2
    w[np.einsum("mc,mkc->mk", n[q], n[s]) < cos_max] = 0.0
    w[group[s] != group[q][:, None]] = 0.0
    cut = np.zeros(len(q), bool)
    ti, kj = np.nonzero(w > 0)
    if len(ti):
        blocked = vis.trace(q[ti], s[ti, kj])
        w[ti[blocked], kj[blocked]] = 0.0
        cut[ti[blocked]] = True
    return w, cut


def sample_gradients(vis, xyz, n, group, sid, E, tree, cos_max):
    """Gradient (S, 2) [lux / texel] of the indirect illuminance at each sample ``sid`` (S,) in
    texel coordinates (columns, rows): weighted least squares (weights ``1 / d^2``, a ridge of
    :data:`GRADIENT_RIDGE`) over its :data:`GRADIENT_NEIGHBOURS` nearest samples that are
    usable neighbours (same group, normal within the limit, visible along the surface). Also
    returns those neighbours (S, M) as texel indices and their usability (S, M)."""
    S = len(sid)
    kq = min(GRADIENT_NEIGHBOURS + 1, S)
    g = np.zeros((S, 2))
    if kq < 2:
        return g, np.zeros((S, 0), np.int64), np.zeros((S, 0), bool)
    d, j = tree.query(xyz[sid], k=kq, workers=WORKERS)
    d, j = d[:, 1:], j[:, 1:]                               # the first is the sample itself
    b = sid[j]                                              # (S, M) texels
    ok = (group[b] == group[sid][:, None]) & (d > 0)
    ok &= np.einsum("sc,smc->sm", n[sid], n[b]) >= cos_max
    si, mj = np.nonzero(ok)
    ok[si, mj] = ~vis.blocked(sid[si], b[si, mj])
    D = xyz[b, :2] - xyz[sid, None, :2]                     # (S, M, 2) texel offsets
    dE = E[b] - E[sid][:, None]
    om = np.where(ok, 1.0 / np.maximum(d, 1e-12) ** 2, 0.0)
    nxx = (om * D[..., 0] ** 2).sum(1)
    nxy = (om * D[..., 0] * D[..., 1]).sum(1)
    nyy = (om * D[..., 1] ** 2).sum(1)
    rx = (om * D[..., 0] * dE).sum(1)
    ry = (om * D[..., 1] * dE).sum(1)
    lam = GRADIENT_RIDGE * (nxx + nyy)
    axx, ayy = nxx + lam, nyy + lam
    det = axx * ayy - nxy * nxy
    good = det > 0
    dg = np.where(good, det, 1.0)
    g[:, 0] = np.where(good, (ayy * rx - nxy * ry) / dg, 0.0)
    g[:, 1] = np.where(good, (axx * ry - nxy * rx) / dg, 0.0)
    return g, b, ok




def blend(out, xyz, sid, g, q, s, w):
    """Texels ``q`` (m,) := the ``w``-weighted blend (m, k) of their samples ``s`` (m, k), each
    sample's value ``out[s]`` extended by its gradient ``g`` (rows of samples ``sid``; None: the
    values alone), floored at 0; written into ``out``. Returns the texels left without weight."""
    val = out[s]
    if g is not None:
        pos = np.full(len(out), -1, np.int64)
        pos[sid] = np.arange(len(sid))
        off = xyz[q, None, :2] - xyz[s, :2]                   # (m, k, 2) texel offsets
        val = np.maximum(val + np.einsum("mkc,mkc->mk", g[pos[s]], off), 0.0)
    ws = w.sum(1)
    ok = ws > 0
    out[q[ok]] = (w[ok] * val[ok]).sum(1) / ws[ok]
    return q[~ok]
