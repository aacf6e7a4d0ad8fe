"""Links: who gathers light from whom, with form factor, its spread and visibility.

A link carries light from a *sender* (an element, or a cluster of root patches) to a *receiver*
element. Senders are one int64 each, a sender code (:mod:`radiosity.hr.sender`): an element
``>= 0`` or a cluster node ``< 0``.

For each link we store (all dimensionless):

* ``F``  -- receiver-averaged form factor times visibility: irradiance of the receiver =
  ``F * B_sender`` (B = exitance [lm/m^2]).
* ``dF`` -- error estimate of the unoccluded F: disagreement of the receiver's degree-2 rule
  with its centroid rule, plus for clusters the far-field term ``F (r/d)^2``.
* ``vis`` -- visible fraction from ``n_rays`` shadow rays between stratified points on the
  receiver and on the sender, weighted by the point-pair kernel ``cos cos / r^2``.

Form factors: exact point-to-triangle contour integral for element senders; for clusters,
``sum_b cos_r P_b(-w_b) / (pi r_b^2)`` over the occupied normal bins ``b`` of the cluster's
descendants, each from its own centroid; the light moves per (node, bin) (:mod:`.transport`).
"""

from __future__ import annotations

import numpy as np

import scipy.sparse as sp

from ..memory import BYTES_PER_LINK_BASE, BYTES_PER_RAY, BYTES_PER_TW_ENTRY, ray_batch
from .cluster import N_BINS, ClusterTree
from .elements import Elements
from .formfactor import point_triangle
from .sender import code_node
from .sight import LIFT_BYTES_PER_RAY

__all__ = ["LinkSet", "evaluate_links", "link_bytes", "STRATA"]


def _strata(n: int) -> np.ndarray:
    """n points of a rank-1 (golden-ratio) lattice in the unit square, well stratified."""
    g = (1 + 5 ** 0.5) / 2
    i = np.arange(n)
    return np.stack([(i + 0.5) / n, (i * g) % 1.0], axis=1)


STRATA = {n: _strata(n) for n in (1, 2, 4, 8, 16, 64, 256)}


class LinkSet:
    """Struct-of-arrays link list (receiver, sender, F, dF, vis, F0 = unoccluded F, nray = rays
    the visibility was estimated from).

    Appending is amortised: the arrays grow by doubling their capacity (the attributes are views
    of the filled part, writable in place), and appended transport-weight blocks are stacked
    only when ``tw`` is read, so a refinement round costs what it adds, not the whole list.
    """

    _names = ("recv", "send", "F", "dF", "vis", "F0", "nray")
    _dtypes = (np.int64, np.int64, float, float, float, float, np.int64)

    def __init__(self, n_cols: int = 0):
        self._n = 0
        self._buf = {name: np.zeros(0, dt) for name, dt in zip(self._names, self._dtypes)}
        #: (L, nodes * N_BINS) sparse transport weights of cluster links (:mod:`.transport`)
        self._tw = [sp.csr_matrix((0, n_cols))]
        self._n_cols = n_cols

    def __len__(self) -> int:
        return self._n

    def __getattr__(self, name):
        if name in LinkSet._names:
            return self.__dict__["_buf"][name][: self.__dict__["_n"]]
        raise AttributeError(name)

    def __setattr__(self, name, value):
        if name in LinkSet._names:
            self._buf[name][: self._n] = value
        else:
            object.__setattr__(self, name, value)

    @property
    def tw(self) -> sp.csr_matrix:
        if len(self._tw) > 1:
            self._tw = [sp.vstack(self._tw, format="csr")]
        return self._tw[0]

    @tw.setter
    def tw(self, value) -> None:
        self._tw = [value.tocsr()]

    def append(self, recv, send, F, dF, vis, F0, nray, tw=None) -> None:
        k = len(recv)
        nray = np.broadcast_to(np.asarray(nray, np.int64), np.shape(recv))
        need = self._n + k
        if need > len(self._buf["recv"]):
            cap = max(need, 2 * len(self._buf["recv"]), 1024)
            for name in self._names:
                old = self._buf[name]
                grown = np.zeros(cap, old.dtype)
                grown[: self._n] = old[: self._n]
                self._buf[name] = grown
        for name, val in zip(self._names, (recv, send, F, dF, vis, F0, nray)):
            self._buf[name][self._n: need] = val
        self._n = need
        if tw is None:
            tw = sp.csr_matrix((k, self._n_cols))
        self._tw.append(tw.tocsr())

    def keep(self, mask: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        tw = self.tw[idx]
        for name in self._names:
            self._buf[name][: len(idx)] = self._buf[name][idx]
        self._n = len(idx)
        self._tw = [tw]


def _split_rule(rtri: np.ndarray, n: np.ndarray, stri: np.ndarray, levels: int) -> np.ndarray:
    """Receiver-averaged exact point-to-triangle F with the degree-2 rule on 4**levels pieces."""
    from .formfactor import QUAD_BARY, subdivide_triangles

    k = len(rtri)
    m = 4 ** levels
    sub = subdivide_triangles(rtri, levels)                     # (k*m, 3, 3), equal areas
    pts = np.einsum("qj,kjc->kqc", QUAD_BARY, sub).reshape(k, m * 3, 3)
    nn = np.broadcast_to(n[:, None], pts.shape)
    st = np.broadcast_to(stri[:, None], (k, m * 3, 3, 3))
    f = point_triangle(pts.reshape(-1, 3), nn.reshape(-1, 3), st.reshape(-1, 3, 3))
    return f.reshape(k, -1).mean(1)


def _cluster_point_ff(tree: ClusterTree, node: np.ndarray, x: np.ndarray, n: np.ndarray):
    """Point form factor of whole clusters seen from points: ``cos_r P(-w) / (pi r^2)``."""
    d = tree.centroid[node] - x
    r2 = np.einsum("ij,ij->i", d, d)
    w = d / np.sqrt(r2)[:, None]
    cr = np.maximum(0.0, np.einsum("ij,ij->i", n, w))
    return cr * tree.projected_area(node, -w) / (np.pi * r2)


#: Cluster links evaluate their form factor over the cluster's descendants this many (binary)
#: levels down, each occupied normal bin of each descendant as one point at its own centroid with
#: its own projected area, so the far-field error (r/d)^2 of a cluster link is about
#: 2**-CLUSTER_DEPTH of a one-point estimate. Measured on the Slater room after the first
#: round (134k links): indirect bias -0.93 / -0.54 / -0.31 % at depth 1 / 2 / 3 (-5.7 % with
#: one point per node and its plain mean exitance).
CLUSTER_DEPTH = 3


def link_bytes(tree: ClusterTree, send: np.ndarray) -> float:
    """Planned peak memory [bytes] of evaluating and keeping links from senders ``send``
    (before any is evaluated): :data:`~radiosity.memory.BYTES_PER_LINK_BASE` each, plus
    :data:`~radiosity.memory.BYTES_PER_TW_ENTRY` per transport-weight entry of the cluster
    links -- at most one per occupied normal bin of each descendant
    :data:`CLUSTER_DEPTH` levels down (:func:`geometric_form_factors`), counted per node once."""
    send = np.asarray(send, np.int64)
    entries = float(tree.bins_below(CLUSTER_DEPTH)[code_node(send[send < 0])].sum())
    return len(send) * float(BYTES_PER_LINK_BASE) + entries * BYTES_PER_TW_ENTRY


def geometric_form_factors(elem: Elements, tree: ClusterTree, recv: np.ndarray,
                           send: np.ndarray, directional: bool = False):
    """Unoccluded (F, error estimate dF) of links, no visibility. Returns two (L,) arrays.

    Elements: F is the three-point (degree-2) receiver average of the exact point-to-triangle
    form factor; dF = |F - F(centroid)| min(1, (r_R + r_S)/d), the embedded lower-order rule's
    disagreement reduced by the order the degree-2 rule gains.
    Clusters: F sums the point estimates of the descendants :data:`CLUSTER_DEPTH` levels down,
    averaged over the receiver's three points; dF = receiver-rule disagreement + F (r/d)^2 with
    r the largest descendant radius.
    With ``directional``, also the cluster links' transport weights ``tw`` (L x nodes*N_BINS,
    sparse; rows of element links empty): ``F`` split over the descendants' normal bins, so that
    ``tw @ B_bin`` is the light the link carries (:mod:`.transport`).
    """
    L = len(recv)
    F = np.zeros(L)
    dF = np.zeros(L)
    if L == 0:
        return (F, dF, sp.csr_matrix((0, tree.n_nodes * N_BINS))) if directional else (F, dF)
    X = elem.quad_points(recv)                       # (L, 3, 3)
    n = elem.normal[recv]
    c = elem.centroid[recv]
    is_el = send >= 0
    ie = np.flatnonzero(is_el)
    if len(ie):
        tri = elem.verts[send[ie]]
        fq = np.stack([point_triangle(X[ie, q], n[ie], tri) for q in range(3)], 1)
        f1 = point_triangle(c[ie], n[ie], tri)
        F[ie] = fq.mean(1)
        # |F3 - F1| estimates the centroid rule's error; the degree-2 rule gains one order of
        # (size / distance) over it (capped at 1 for adjacent elements)
        dist = np.linalg.norm(elem.centroid[send[ie]] - c[ie], axis=1)
        ratio = np.minimum(1.0, (elem.radius[recv[ie]] + elem.radius[send[ie]])
                           / np.maximum(dist, 1e-300))
        dF[ie] = np.abs(F[ie] - f1) * ratio
        # near field (adjacent / close elements, where the integrand is near-singular): the
        # degree-2 rule on the receiver split 4 and 16 ways; error = their disagreement
        near = np.flatnonzero(ratio > 0.5)
        if len(near):
            idx = ie[near]
            f12 = _split_rule(elem.verts[recv[idx]], n[idx], tri[near], 1)
            f48 = _split_rule(elem.verts[recv[idx]], n[idx], tri[near], 2)
            F[idx] = f48
            dF[idx] = np.abs(f48 - f12)
    ic = np.flatnonzero(~is_el)
    tw_r, tw_c, tw_v = [], [], []
    if len(ic):
        node = code_node(send[ic])
        desc = tree.descendants(node, CLUSTER_DEPTH)
        fq = np.zeros((len(ic), 3))
        f1 = np.zeros(len(ic))
        rmax = np.zeros(len(ic))
        xs = X[ic]
        ns_ = n[ic]
        cs = c[ic]
        V, bcen, bid, bcount = tree.bin_geometry
        for j in range(desc.shape[1]):
            dj = desc[:, j]
            ok = np.flatnonzero(dj >= 0)
            if not len(ok):
                continue
            dn = dj[ok]
            # each occupied normal bin of the descendant is one point at its own centroid,
            # with its own projected area (module transport)
            kb = int(bcount[dn].max())
            Vb, cb, live = V[dn, :kb], bcen[dn, :kb], np.arange(kb)[None] < bcount[dn][:, None]
            kq = np.zeros((len(ok), kb))
            for q in range(4):
                d = cb - (xs[ok, q] if q < 3 else cs[ok])[:, None]
                r2 = np.maximum(np.einsum("lbc,lbc->lb", d, d), 1e-300)
                f = (np.maximum(0.0, np.einsum("lc,lbc->lb", ns_[ok], d))
                     * np.maximum(0.0, -np.einsum("lbc,lbc->lb", Vb, d)) / (np.pi * r2 * r2))
                f = np.where(live, f, 0.0)
                if q < 3:
                    kq += f / 3.0
                else:
                    f1[ok] += f.sum(1)
            fq[ok, 0] += kq.sum(1)
            li, bi = np.nonzero(kq > 0)
            tw_r.append(ic[ok][li])
            tw_c.append(dn[li] * N_BINS + bid[dn[li], bi])
            tw_v.append(kq[li, bi])
            dist = np.linalg.norm(tree.centroid[dn] - cs[ok], axis=1)
            rmax[ok] = np.maximum(rmax[ok], tree.radius[dn] / np.maximum(dist, 1e-300))
        F[ic] = fq[:, 0]
        dF[ic] = np.abs(F[ic] - f1) + F[ic] * rmax ** 2
    if not directional:
        return F, dF
    cat = (lambda a, dt: np.concatenate(a).astype(dt) if a else np.zeros(0, dt))
    tw = sp.csr_matrix((cat(tw_v, float), (cat(tw_r, np.int64), cat(tw_c, np.int64))),
                       shape=(L, tree.n_nodes * N_BINS))
    return F, dF, tw


def link_visibility(elem: Elements, tree: ClusterTree, recv: np.ndarray, send: np.ndarray,
                    occluders, n_rays: int, rng: np.random.Generator) -> np.ndarray:
    """Kernel-weighted visible fraction (L,) from ``n_rays`` segments per link, cast in batches
    of at most :func:`radiosity.memory.ray_batch` rays (~600 B of working memory per ray).

    The random rotations of every link's strata are drawn first, so the result does not depend
    on the batch size (nor, through it, on the memory available). With occluders that
    ``lift`` the endpoints (:class:`~radiosity.hr.sight.InputSight`: the input), each segment
    runs between its endpoints lifted onto the input surfaces their root patches stand for;
    the kernel weights stay those of the elements' own points."""
    L = len(recv)
    if L == 0 or occluders is None:
        return np.ones(L)
    is_el = send >= 0
    ie, ic = np.flatnonzero(is_el), np.flatnonzero(~is_el)
    rot = np.zeros((L, 7))                  # receiver (2), element sender (2), cluster (1 + 2)
    rot[:, 0:2] = rng.random((L, 2))
    rot[ie, 2:4] = rng.random((len(ie), 2))
    rot[ic, 4:5] = rng.random((len(ic), 1))
    rot[ic, 5:7] = rng.random((len(ic), 2))
    lift = getattr(occluders, "lift", None)
    per = max(1, (ray_batch(BYTES_PER_RAY + LIFT_BYTES_PER_RAY) if lift is not None
                  else ray_batch()) // n_rays)
    out = np.empty(L)
    for s in range(0, L, per):
        sl = slice(s, min(L, s + per))
        out[sl] = _link_visibility(elem, tree, recv[sl], send[sl], occluders, n_rays, rot[sl])
    return out


def _link_visibility(elem, tree, recv, send, occluders, n_rays, rot) -> np.ndarray:
    """:func:`link_visibility` of one batch, ``rot`` (L, 7) its links' random rotations."""
    L = len(recv)
    base = STRATA[n_rays][None]
    p = elem.sample_points(recv, (base + rot[:, None, 0:2]) % 1.0)          # (L, s, 3)
    np_ = np.broadcast_to(elem.normal[recv][:, None], p.shape)
    q = np.zeros_like(p)
    nq = np.zeros_like(p)
    is_el = send >= 0
    ie = np.flatnonzero(is_el)
    if len(ie):
        q[ie] = elem.sample_points(send[ie], (base + rot[ie, None, 2:4]) % 1.0)
        nq[ie] = elem.normal[send[ie]][:, None]
    ic = np.flatnonzero(~is_el)
    if len(ic):
        u = (STRATA[n_rays][None, :, 0] + rot[ic, 4:5]) % 1.0
        by_light = getattr(occluders, "light_cdf", None)
        qq, nn, pid = tree.sample(code_node(send[ic]), u, (base + rot[ic, None, 5:7]) % 1.0,
                                  by_light(tree) if by_light is not None else None)
        q[ic] = qq
        nq[ic] = nn
    d = q - p
    r2 = np.einsum("lsc,lsc->ls", d, d)
    r2 = np.maximum(r2, 1e-300)
    w = (np.maximum(0.0, np.einsum("lsc,lsc->ls", np_, d))
         * np.maximum(0.0, -np.einsum("lsc,lsc->ls", nq, d)) / (r2 * r2))
    del d, r2
    wsum = w.sum(1)
    # a segment of zero kernel weight does not enter the visible fraction (unless none of its
    # link's has any): it is not cast, nor are its ends lifted
    cast = np.flatnonzero(((w > 0) | (wsum <= 0)[:, None]).reshape(-1))
    p = p.reshape(-1, 3)[cast]
    q = q.reshape(-1, 3)[cast]
    np_ = np_.reshape(-1, 3)[cast]
    nq = nq.reshape(-1, 3)[cast]
    lift = getattr(occluders, "lift", None)
    if lift is not None:
        # the patch each endpoint lies on: the receiver's and element senders' root patches,
        # the cluster samples' own
        qp = np.zeros((L, n_rays), np.int64)
        if len(ie):
            qp[ie] = elem.root[send[ie]][:, None]
        if len(ic):
            qp[ic] = pid
        pp = np.broadcast_to(elem.root[recv][:, None], (L, n_rays)).reshape(-1)[cast]
        p = lift(p, np_, pp)
        q = lift(q, nq, qp.reshape(-1)[cast])
    blocked = np.zeros(L * n_rays, bool)
    blocked[cast] = occluders.occluded(p, q, np_, nq)
    blocked = blocked.reshape(L, n_rays)
    vis_w = np.where(wsum > 0, (w * ~blocked).sum(1) / np.where(wsum > 0, wsum, 1.0),
                     (~blocked).mean(1))
    return vis_w


def evaluate_links(elem: Elements, tree: ClusterTree, recv: np.ndarray, send: np.ndarray,
                   occluders, n_rays: int, rng: np.random.Generator, chunk: int = 1 << 17,
                   visibility=link_visibility):
    """Form factors with visibility (``visibility``: :func:`link_visibility`'s signature) for
    new links, in chunks.

    Returns (F (L,), dF (L,), vis (L,), F0 (L,) unoccluded, rays cast, tw (L x nodes*N_BINS)
    the cluster links' unoccluded transport weights). Links with zero unoccluded form factor and
    zero spread carry nothing; their rays are skipped.
    """
    L = len(recv)
    dF = np.zeros(L)
    vis = np.ones(L)
    F0 = np.zeros(L)
    tws = []
    rays = 0
    # the near-field rule holds ~48 points per link: keep a chunk's form factors within what
    # a ray batch may take (radiosity.memory); visibility is one call over all live links, so
    # its random strata -- and the result -- do not depend on the chunking
    chunk = max(1024, min(chunk, ray_batch() // 8))
    for s in range(0, L, chunk):
        sl = slice(s, min(L, s + chunk))
        f, df, tw = geometric_form_factors(elem, tree, recv[sl], send[sl], directional=True)
        F0[sl] = f
        dF[sl] = df
        tws.append(tw)
    live = np.flatnonzero((F0 > 0) | (dF > 0))
    if len(live) and occluders is not None:
        vis[live] = visibility(elem, tree, recv[live], send[live], occluders, n_rays, rng)
        rays += len(live) * n_rays
    F = F0 * vis
    tw = sp.vstack(tws, format="csr") if tws else sp.csr_matrix((0, tree.n_nodes * N_BINS))
    return F, dF, vis, F0, rays, tw
