"""Final gather: indirect illuminance at arbitrary points (texels, sensors) from the hierarchy.

Each query point ``x`` (normal ``n``) is its own zero-size receiver. It walks the cluster tree and
the element quadtrees (Barnes-Hut: a sender is *traced* whole when ``radius < theta * distance``,
otherwise opened; element leaves are always used) and sums, over the accepted senders,
``E(x <- sender) * V``: the unoccluded irradiance the sender delivers times its visible share.

* **Unbiased transfer.** ``E`` is not the sender's one-point form factor times its mean exitance:
  both read low (a cluster's mean counts bright patches facing away -- a lit floor patch beside a
  dim wall -- and its one-point estimate misses the kernel's convexity; a split element's mean
  misses that its nearer part is usually the brighter one). ``E`` sums the sender's parts down to
  ``radius < FF_THETA * distance`` (0.1): sub-clusters as points with exitance-weighted
  projected-area bins, elements by the exact contour integral or a degree-2 rule weighted with
  their children's exitances (:func:`_sender_sum`). That costs form factors, not rays: at
  ``theta`` 0.3 the Slater room read -1.7 % (sensors) and -0.9 % (texels) of its indirect light
  low against ``theta`` 0.05 this way, now -0.01 % and -0.1 %.
* **Smooth.** Form factors are continuous functions of ``x``, so the result does not jump at the
  receiving surface's element borders -- the receiver's own discretisation is never used.
* **No leaks.** Visibility is traced from ``x`` itself (rays to stratified points on each sender,
  weighted by the point kernel ``cos cos / r^2`` and by the exitance under each point, so it is the
  visible share of the light), so a point behind a thin wall or next to a T-junction only sees
  what it really sees; senders behind ``x``'s tangent plane, or facing away, contribute nothing.
  Partly visible senders are opened and traced again (``vis_refine`` times); a sender all of whose
  rays are blocked is re-tested with 4x the rays first (half hidden behind a block, it can hide
  its visible half from a few rays: believed dark, a ceiling read 10 % low).
* **Deterministic.** The ray pattern on a sender is fixed (no random rotation), so neighbouring
  texels see the same samples and shadows of indirect light come out coherent, not noisy.

Lightmap texels (:func:`gather_texels`)
---------------------------------------
A lightmap has 10^5..10^6 texels and :func:`gather` costs about a millisecond per point, so
texels take the *sparse gather + interpolation* path. Indirect light varies slowly (direct light,
computed per texel elsewhere, carries the shadows):

1. **Samples.** The texels on a lattice of ``spacing`` texels (rows and columns multiple of it);
   then, coarse to fine (lattices ``spacing/2, spacing/4 .. 1``), every lattice texel with no
   sample of its own group within ``spacing`` texels -- so narrow charts and chart borders get
   samples too. Samples get the exact :func:`gather`.
2. **Interpolation** in texel coordinates (columns, rows), only between texels of the **same
   group** (the caller passes the lightmap chart of each texel): modified Shepard (Franke & Little)
   over the ``neighbours`` nearest samples, ``w = ((R - d) / (R d))^2`` with ``R`` the distance to
   the next-nearest sample (capped at ``3 spacing``) -- continuous, exact at the samples.
3. **No leaks.** A neighbour counts only if its normal is within ``max_normal_angle`` of the
   texel's and the straight segment between the two surface points is unoccluded (one Embree ray
   per pair): a partition standing on a floor chart cuts the floor's interpolation. A texel left
   with no usable neighbour gets its own exact gather.
"""

from __future__ import annotations

import numpy as np

from .formfactor import point_triangle
from .cluster import normal_bins
from .links import STRATA

__all__ = ["gather", "gather_texels", "texel_spacing", "TEXEL_SPACING_FRACTION"]


def _open(sol, pi, code):
    """Children of senders: clusters -> 2 nodes (leaf nodes -> their patch), elements -> 4."""
    tree, elem = sol.clusters, sol.elements
    out_p, out_c = [], []
    cl = code < 0
    if cl.any():
        node = -1 - code[cl]
        for kid in (tree.left[node], tree.right[node]):
            out_p.append(pi[cl])
            out_c.append(np.where(tree.left[kid] < 0, tree.patch[kid], -1 - kid))
    el = ~cl
    if el.any():
        e = code[el]
        out_p.append(np.repeat(pi[el], 4))
        out_c.append((elem.child[e][:, None] + np.arange(4)).reshape(-1))
    if not out_p:
        return pi[:0], code[:0]
    return np.concatenate(out_p), np.concatenate(out_c)


def _plane_extent(tree, node, x, n):
    """Lowest and highest height [m] of the boxes of ``node`` (k,) above the planes (x, n) (k, 3):
    the box's support function, ``n . (centre - x) -+ |n| . half-extent``."""
    half = 0.5 * (tree.hi[node] - tree.lo[node])
    s = np.einsum("kc,kc->k", tree.center[node] - x, n)
    e = np.einsum("kc,kc->k", half, np.abs(n))
    return s - e, s + e


def _traverse(sol, x, n, pi, code, theta):
    """Barnes-Hut walk from (point, sender) pairs; returns accepted (point, sender) pairs.

    A cluster is dropped when its box lies wholly behind the point's tangent plane, accepted
    whole when ``radius < theta * distance`` (and the point is outside it), else opened; an
    element is dropped when it faces away or lies wholly behind the plane, accepted when it is a
    leaf or ``radius < theta * distance``, else opened.
    """
    tree, elem = sol.clusters, sol.elements
    acc_p, acc_c = [], []
    while len(pi):
        cl = code < 0
        keep = np.zeros(len(pi), bool)
        accept = np.zeros(len(pi), bool)
        if cl.any():
            ic = np.flatnonzero(cl)
            node = -1 - code[ic]
            xp = x[pi[ic]]
            _, h = _plane_extent(tree, node, xp, n[pi[ic]])
            front = h > 0
            dist = np.linalg.norm(tree.center[node] - xp, axis=1)
            a = front & (tree.radius[node] < theta * dist) & (dist > tree.radius[node])
            keep[ic] = front
            accept[ic] = a
        if (~cl).any():
            ie = np.flatnonzero(~cl)
            e = code[ie]
            xp = x[pi[ie]]
            v = elem.verts[e]
            facing = np.einsum("kc,kc->k", elem.normal[e], xp - v[:, 0]) > 0
            above = np.einsum("kvc,kc->kv", v - xp[:, None], n[pi[ie]]).max(1) > 0
            dist = np.linalg.norm(elem.centroid[e] - xp, axis=1)
            leaf = elem.child[e] < 0
            a = leaf | (elem.radius[e] < theta * dist)
            keep[ie] = facing & above
            accept[ie] = a
        acc_p.append(pi[keep & accept])
        acc_c.append(code[keep & accept])
        op = keep & ~accept
        pi, code = _open(sol, pi[op], code[op])
    if not acc_p:
        return pi[:0], code[:0]
    return np.concatenate(acc_p), np.concatenate(acc_c)


#: Light of an accepted sender (:func:`_irradiance`) is summed over its parts, opened down to
#: ``radius < FF_THETA * distance`` (half that for a cluster straddling the point's tangent plane,
#: where the one-point estimate is only first-order accurate); visibility stays one ray set per
#: accepted sender, so this costs form factors only. Taken whole, a sender reads low three ways:
#: a cluster's mean exitance counts its bright patches facing away as facing the point (fixed by
#: exitance-weighted bins, :func:`_node_bins`: -1.3 % of the Slater room's sensor indirect light
#: at theta 0.3), its one-point estimate misses the convexity of the kernel ``cos cos / r^2``
#: over a surface seen obliquely (O((r / d)^2): -0.3 %), and a split element's mean exitance
#: misses that its part nearer the point is usually the brighter one (-0.6 % in a room lit from
#: 5 cm under the ceiling). At 0.1 what remains is below 0.15 %.
FF_THETA = 0.1

#: Split elements up to ``radius < RULE_RATIO * distance`` are summed by :func:`_three_point`
#: with their corner children's exitances (no further opening).
RULE_RATIO = 0.3


def _sorted_bins(v):
    """Bins (m, N_BINS, 3) -> (float32 copy with each node's non-zero bins first, their count
    (m,)): a node seen from a point is evaluated over its occupied bins only (axis-aligned
    geometry occupies one bin per face direction)."""
    occ = np.abs(v).sum(2) > 0
    order = np.argsort(~occ, axis=1, kind="stable")
    out = np.take_along_axis(np.asarray(v, np.float32), order[:, :, None], 1)
    return out, occ.sum(1).astype(np.int64)


def _node_bins(sol, weighted):
    """Projected-area bins of every cluster node in :func:`_sorted_bins` form: ``sum_k A_k n_k``
    per normal bin [m^2], or with ``weighted`` the exitance-weighted ``sum_k B_k A_k n_k`` [lm],
    so that ``sum_b max(0, V_b . d) / pi`` is the intensity [cd] the node's patches really send
    toward ``d`` -- not the node's mean exitance times its projected area, which counts bright
    patches facing away (a lit ceiling beside a dim wall, the far side of a partition) as if they
    faced ``d``. Cached on ``sol`` (the weighted form recomputed if ``sol.B_elem`` is replaced)."""
    tree = sol.clusters
    key = "_gather_wbins" if weighted else "_gather_bins"
    cache = getattr(sol, key, None)
    tag = sol.B_elem if weighted else tree
    if cache is not None and cache[0] is tag:
        return cache[1]
    if weighted:
        elem = sol.elements
        leaf = np.flatnonzero(tree.left < 0)
        lp = tree.patch[leaf]
        v = np.zeros((tree.n_nodes,) + tree.bins.shape[1:])
        v[leaf, normal_bins(elem.normal[lp])] = elem.normal[lp] * (
            elem.area[lp] * np.asarray(sol.B_elem)[lp])[:, None]
        for ids in reversed(tree.levels):
            inn = ids[tree.left[ids] >= 0]
            if len(inn):
                v[inn] = v[tree.left[inn]] + v[tree.right[inn]]
    else:
        v = tree.bins
    out = _sorted_bins(v)
    try:
        setattr(sol, key, (tag, out))
    except AttributeError:  # a read-only view: no cache
        pass
    return out


def _packed(sol):
    """Per-node and per-element geometry packed into one float row each, so one fancy index
    fetches all a test needs (cached on ``sol``). Nodes (m, 10): box centre (3), box half-extent
    (3), area centroid (3), radius. Elements (n, 17): vertices (9), normal (3), centroid (3),
    radius, area [m, m^2]."""
    tree, elem = sol.clusters, sol.elements
    cache = getattr(sol, "_gather_packed", None)
    if cache is not None and cache[0] is tree and cache[1] == elem.n:
        return cache[2], cache[3]
    NP = np.concatenate([tree.center, 0.5 * (tree.hi - tree.lo), tree.centroid,
                         tree.radius[:, None]], 1)
    EP = np.concatenate([elem.verts.reshape(-1, 9), elem.normal, elem.centroid,
                         elem.radius[:, None], elem.area[:, None]], 1)
    try:
        sol._gather_packed = (tree, elem.n, NP, EP)
    except AttributeError:
        pass
    return NP, EP


def _dot(a, b):
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _three_point(g, x, n, B=None):
    """Point-to-element transfer (k,) by the degree-2 rule on the sender: three points at
    barycentrics (2/3, 1/6, 1/6) -- the centroids of the element's three corner children -- each
    ``cos_r cos_s A / (3 pi r^2)``; ``g`` (k, 17) packed element rows (:func:`_packed`). Optional
    ``B`` (k, 3) weights each point (a child's exitance: the rule then follows a linear exitance
    gradient). For elements wholly in front of ``x`` with ``radius < 0.1 distance`` its
    form-factor error against the exact integral is below 1e-3 (mean 1e-6), at 0.3 below 4e-3
    (mean 5e-6)."""
    v0, v1, v2, m = g[:, 0:3], g[:, 3:6], g[:, 6:9], g[:, 9:12]
    c = (v0 + v1 + v2) / 6.0 - x
    out = 0.0
    for q, vq in enumerate((v0, v1, v2)):
        d = c + 0.5 * vq                                        # the rule's q-th point - x
        r2 = _dot(d, d)
        k = np.maximum(0.0, _dot(d, n)) * np.maximum(0.0, -_dot(d, m)) / (r2 * r2)
        out = out + (k if B is None else k * B[:, q])
    return out * g[:, 16] / (3.0 * np.pi)


def _point_triangle_clear(g, x, n):
    """Exact point-to-triangle form factor (k,) for triangles wholly above the point's tangent
    plane and facing it (``g`` packed rows, :func:`_packed`): Lambert's contour integral
    ``|sum_edges angle_k n . (u_a x u_b) / |u_a x u_b|| / (2 pi)`` -- the formula of
    :func:`~radiosity.hr.formfactor.point_triangle` without its horizon clipping."""
    u = []
    for j in range(3):
        r = g[:, 3 * j:3 * j + 3] - x
        u.append(r / np.sqrt(_dot(r, r))[:, None])
    total = 0.0
    for a, b in ((0, 1), (1, 2), (2, 0)):
        c = np.cross(u[a], u[b])
        sn = np.sqrt(_dot(c, c))
        total = total + np.arctan2(sn, _dot(u[a], u[b])) * _dot(n, c) / np.maximum(sn, 1e-300)
    return np.minimum(np.abs(total) / (2.0 * np.pi), 1.0)


def _sender_sum(sol, x, n, pi, code, weighted):
    """Unoccluded form factor (``weighted=False``, dimensionless) or irradiance per unit
    visibility (``weighted=True``, [lux]) of whole senders ``code`` (k,) (clusters ``< 0``,
    elements ``>= 0``) seen from points ``x[pi]`` facing ``n[pi]`` (:data:`FF_THETA`).

    Clusters are opened down to sub-clusters with ``radius < FF_THETA * distance`` (half that
    when the node's box straddles the tangent plane), each one point ``cos_r P(-w) / (pi r^2)``
    with ``P`` from :func:`_node_bins`; their patches (tree leaves) become elements. Leaf
    elements use the degree-2 rule :func:`_three_point` when smaller than ``FF_THETA`` times
    their distance and wholly above the tangent plane, else the exact horizon-clipped
    :func:`~radiosity.hr.formfactor.point_triangle`. Without ``weighted`` a split element is
    exact whole too; with it, its exitance is not uniform: up to ``RULE_RATIO`` (and wholly above
    the plane) the rule weights its three points with its corner children's exitances (shifted
    to the element's mean), else it is opened.
    """
    tree, elem = sol.clusters, sol.elements
    bins, nnz = _node_bins(sol, weighted)
    NP, EP = _packed(sol)
    XN = np.concatenate([x, n, _dot(x, n)[:, None]], 1)          # point, normal, x . n
    B = np.asarray(sol.B_elem) if weighted else None
    child = elem.child
    out = np.zeros(len(code))
    own = np.arange(len(code))
    cur = np.asarray(code, np.int64)
    p = np.asarray(pi, np.int64)
    while len(cur):
        nxt_c, nxt_p, nxt_o = [], [], []
        cl = cur < 0
        ic = np.flatnonzero(cl)
        if len(ic):
            node, pc, oc = -1 - cur[ic], p[ic], own[ic]
            g, xn = NP[node], XN[pc]
            xp, nq = xn[:, :3], xn[:, 3:6]
            sc = _dot(g[:, 0:3], nq) - xn[:, 6]
            ex = _dot(g[:, 3:6], np.abs(nq))
            front = sc + ex > 0
            straddle = sc - ex < 0
            d = g[:, 6:9] - xp
            r2 = _dot(d, d)
            dist = np.sqrt(r2)
            leaf = tree.left[node] < 0
            small = g[:, 9] < np.where(straddle, 0.5 * FF_THETA, FF_THETA) * dist
            pt = np.flatnonzero(front & small & ~leaf)         # one point per small node
            if len(pt):
                w = d[pt] / dist[pt, None]
                cr = np.maximum(0.0, _dot(nq[pt], w))
                nb = node[pt]
                kb = int(nnz[nb].max())
                P = np.maximum(0.0, np.einsum("kbc,kc->kb", bins[nb, :kb], -w)).sum(1)
                out += np.bincount(oc[pt], cr * P / (np.pi * r2[pt]), len(out))
            lf = np.flatnonzero(front & leaf)                  # patches: elements
            nxt_c.append(tree.patch[node[lf]])
            nxt_p.append(pc[lf])
            nxt_o.append(oc[lf])
            op = np.flatnonzero(front & ~leaf & ~small)
            for kid in (tree.left, tree.right):
                nxt_c.append(-1 - kid[node[op]])
                nxt_p.append(pc[op])
                nxt_o.append(oc[op])
        ie = np.flatnonzero(~cl)
        if len(ie):
            e, pe, oe = cur[ie], p[ie], own[ie]
            g, xn = EP[e], XN[pe]
            xp, nq = xn[:, :3], xn[:, 3:6]
            h0, h1, h2 = (_dot(g[:, 3 * j:3 * j + 3], nq) - xn[:, 6] for j in range(3))
            live = (_dot(g[:, 9:12], xp - g[:, 0:3]) > 0) & (
                np.maximum(np.maximum(h0, h1), h2) > 0)
            clear = live & (np.minimum(np.minimum(h0, h1), h2) > 0)   # wholly above the plane
            dc = g[:, 12:15] - xp
            rd2 = g[:, 15] ** 2 / _dot(dc, dc)                  # (radius / distance)^2
            leaf = child[e] < 0
            near = rd2 >= FF_THETA ** 2
            if weighted:
                ch = np.flatnonzero(~leaf & clear & (rd2 < RULE_RATIO ** 2))
                op = np.flatnonzero(~leaf & live & ~(clear & (rd2 < RULE_RATIO ** 2)))
                if len(ch):
                    # corner children's exitances, shifted to keep the element's mean: the
                    # rule then only adds how F and B co-vary over the element
                    Bq = B[child[e[ch]][:, None] + np.arange(3)]
                    Bq = Bq + (B[e[ch]] - Bq.mean(1))[:, None]
                    out += np.bincount(oe[ch], _three_point(g[ch], xp[ch], nq[ch], Bq), len(out))
                done = leaf
            else:
                op = e[:0]
                done = np.ones(len(e), bool)
            # small and clear: the rule; near and clear: the exact integral; straddling: clipped
            for kind, sel in ((0, done & clear & ~near), (1, done & clear & near),
                              (2, done & live & ~clear)):
                idx = np.flatnonzero(sel)
                if not len(idx):
                    continue
                if kind == 0:
                    fe = _three_point(g[idx], xp[idx], nq[idx])
                elif kind == 1:
                    fe = _point_triangle_clear(g[idx], xp[idx], nq[idx])
                else:
                    fe = point_triangle(xp[idx], nq[idx], g[idx, :9].reshape(-1, 3, 3))
                out += np.bincount(oe[idx], fe * B[e[idx]] if weighted else fe, len(out))
            if len(op):
                nxt_c.append((child[e[op]][:, None] + np.arange(4)).reshape(-1))
                nxt_p.append(np.repeat(pe[op], 4))
                nxt_o.append(np.repeat(oe[op], 4))
        if not nxt_c:
            break
        cur = np.concatenate(nxt_c)
        p = np.concatenate(nxt_p)
        own = np.concatenate(nxt_o)
    return out


def _form_factors(sol, x, n, pi, code):
    """Unoccluded point form factors (dimensionless) of (point, sender) pairs: exact
    point-to-triangle for elements, :func:`_sender_sum` for clusters. Needs no exitance."""
    return _sender_sum(sol, x, n, pi, code, weighted=False)


def _irradiance(sol, x, n, pi, code):
    """Unoccluded irradiance [lux] each (point, sender) pair delivers, every part of the sender
    with its own exitance (:func:`_sender_sum`)."""
    return _sender_sum(sol, x, n, pi, code, weighted=True)


def _leaf_exitance(sol, e, uv):
    """Exitance [lm/m^2] of the leaf element under each sample point: ``e`` (K,) elements,
    ``uv`` (K, 2) the point's coordinates as :meth:`Elements.sample_points` reads them (folded
    into the triangle). Walks each point down its element's quadtree by barycentrics."""
    elem = sol.elements
    a, b = uv[:, 0], uv[:, 1]
    f = a + b > 1
    l1, l2 = np.where(f, 1 - a, a), np.where(f, 1 - b, b)
    l0 = 1.0 - l1 - l2
    e = np.asarray(e, np.int64).copy()
    live = np.flatnonzero(elem.child[e] >= 0)
    while len(live):
        L0, L1, L2 = l0[live], l1[live], l2[live]
        # midpoint split: corner children 0, 1, 2 where that barycentric exceeds 1/2, else the
        # middle child 3 (vertices m01, m12, m20); barycentrics in the child
        k = np.where(L0 > 0.5, 0, np.where(L1 > 0.5, 1, np.where(L2 > 0.5, 2, 3)))
        n0 = np.choose(k, [2 * L0 - 1, 2 * L0, 2 * L0, 1 - 2 * L2])
        n1 = np.choose(k, [2 * L1, 2 * L1 - 1, 2 * L1, 1 - 2 * L0])
        l0[live], l1[live], l2[live] = n0, n1, 1.0 - n0 - n1
        e[live] = elem.child[e[live]] + k
        live = live[elem.child[e[live]] >= 0]
    return np.asarray(sol.B_elem)[e]


def _visibility(sol, x, n, pi, code, n_rays, weighted=False):
    """Visible fraction (k,) of (point, sender) pairs: ``n_rays`` segments from the point to a
    fixed stratified pattern of points on the sender, weighted by ``cos cos / r^2`` -- and with
    ``weighted`` also by the exitance of the leaf element under each sample point, so that it is
    the visible share of the *light* (a bright block top seen past a dim floor), matching
    :func:`_irradiance` -- an unweighted fraction where every weight is 0. The pattern depends on
    the sender only, so it is built once per distinct sender; segments of weight 0 are not
    traced."""
    tree, elem = sol.clusters, sol.elements
    k = len(pi)
    base = STRATA[n_rays]
    # sample pattern per distinct sender (sorted codes: clusters first, then elements)
    uniq, inv = np.unique(code, return_inverse=True)
    nc = int(np.searchsorted(uniq, 0))
    Q = np.empty((len(uniq), n_rays, 3))
    NQ = np.empty((len(uniq), n_rays, 3))
    BQ = np.ones((len(uniq), n_rays)) if weighted else None
    uv = np.broadcast_to(base[None], (len(uniq), n_rays, 2))
    if nc:
        u = np.broadcast_to(((base[:, 0] * 0.618034 + base[:, 1]) % 1.0)[None], (nc, n_rays))
        Q[:nc], NQ[:nc], pid = tree.sample(-1 - uniq[:nc], u, uv[:nc])
        if weighted:
            BQ[:nc] = _leaf_exitance(sol, pid.reshape(-1), uv[:nc].reshape(-1, 2)).reshape(nc, n_rays)
    if nc < len(uniq):
        ue = uniq[nc:]
        Q[nc:] = elem.sample_points(ue, uv[nc:])
        NQ[nc:] = elem.normal[ue][:, None]
        if weighted:
            BQ[nc:] = _leaf_exitance(sol, np.repeat(ue, n_rays), uv[nc:].reshape(-1, 2)).reshape(-1, n_rays)
    q, nq = Q[inv], NQ[inv]
    xp = x[pi]
    npp = n[pi]
    d = q - xp[:, None]
    r2 = np.maximum(np.einsum("lsc,lsc->ls", d, d), 1e-300)
    w = (np.maximum(0.0, np.einsum("lc,lsc->ls", npp, d))
         * np.maximum(0.0, -np.einsum("lsc,lsc->ls", nq, d)) / (r2 * r2))
    if weighted:
        w = w * BQ[inv]
    ws = w.sum(1)
    trace = (w > 0) | (ws <= 0)[:, None]
    if trace.all():
        blocked = sol.occluders.occluded(np.repeat(xp, n_rays, 0), q.reshape(-1, 3),
                                         np.repeat(npp, n_rays, 0), nq.reshape(-1, 3))
        blocked = blocked.reshape(k, n_rays)
    else:
        li, si = np.nonzero(trace)
        blocked = np.zeros((k, n_rays), bool)
        blocked[li, si] = sol.occluders.occluded(xp[li], q[li, si], npp[li], nq[li, si])
    return np.where(ws > 0, (w * ~blocked).sum(1) / np.where(ws > 0, ws, 1.0), (~blocked).mean(1))


def gather(sol, points: np.ndarray, normals: np.ndarray, theta: float = 0.3, n_rays: int = 8,
           vis_refine: int = 2, chunk: int = 256) -> np.ndarray:
    """Indirect illuminance [lux] at ``points`` (k, 3) [m] with unit ``normals`` (k, 3).

    ``theta``: opening ratio (of what is traced as one sender; form factors are resolved finer,
    :data:`FF_THETA`); ``n_rays``: shadow rays per sender (1, 2, 4, 8 or 16; a sender all of
    whose rays are blocked is re-tested with ``max(16, 4 n_rays)``); ``vis_refine``: how many
    times partly visible senders are opened and traced again. ``chunk``: points per batch.
    """
    x_all = np.asarray(points, float).reshape(-1, 3)
    n_all = np.asarray(normals, float).reshape(-1, 3)
    if len(x_all) != len(n_all):
        raise ValueError(f"gather: {len(x_all)} points but {len(n_all)} normals")
    if not (np.all(np.isfinite(x_all)) and np.all(np.isfinite(n_all))):
        raise ValueError("gather: points and normals must be finite")
    ln = np.linalg.norm(n_all, axis=1)
    if len(ln) and ln.min() <= 0:
        raise ValueError("gather: zero normal")
    n_all = n_all / ln[:, None]
    if n_rays not in STRATA:
        raise ValueError(f"gather: n_rays must be one of {sorted(STRATA)}")
    tree = sol.clusters
    root_code = tree.patch[0] if tree.left[0] < 0 else -1
    retest = min(m for m in STRATA if m >= max(16, 4 * n_rays))
    out = np.zeros(len(x_all))
    for s in range(0, len(x_all), chunk):
        x = x_all[s:s + chunk]
        n = n_all[s:s + chunk]
        pi = np.arange(len(x))
        code = np.full(len(x), root_code, np.int64)
        H = np.zeros(len(x))
        for rnd in range(vis_refine + 1):
            pi, code = _traverse(sol, x, n, pi, code, theta)
            if not len(pi):
                break
            E = _irradiance(sol, x, n, pi, code)
            live = E > 0
            pi, code, E = pi[live], code[live], E[live]
            vis = np.ones(len(pi))
            if sol.occluders is not None and len(pi):
                vis = _visibility(sol, x, n, pi, code, n_rays, weighted=True)
                # all rays blocked is the least certain verdict (a sender half hidden behind a
                # block can hide its visible half from a few rays): re-test with more rays
                z = np.flatnonzero(vis <= 0)
                if len(z):
                    vis[z] = _visibility(sol, x, n, pi[z], code[z], retest, weighted=True)
            openable = (code < 0) | (sol.elements.child[np.maximum(code, 0)] >= 0)
            redo = (vis > 0) & (vis < 1) & openable & (rnd < vis_refine)
            H += np.bincount(pi[~redo], (E * vis)[~redo], len(x))
            pi, code = _open(sol, pi[redo], code[redo])
        out[s:s + chunk] = H
    return out


#: Texel sample spacing per quality, as a fraction of the solver mesh's root-patch edge
#: (:attr:`SolverMesh.target_length`): indirect light is resolved by the hierarchy at about that
#: scale or finer where refinement asked for it.
TEXEL_SPACING_FRACTION = {"draft": 1 / 3, "default": 1 / 4, "high": 1 / 6}


def texel_spacing(sol, texel_size: float, quality: str = "default") -> int:
    """Sample lattice step [texels] for :func:`gather_texels`: ``fraction(quality) x root-patch
    edge / texel_size`` (``texel_size`` [m]), at least 1, at most 32."""
    if quality not in TEXEL_SPACING_FRACTION:
        raise ValueError(f"texel_spacing: unknown quality {quality!r}")
    if not (texel_size > 0):
        raise ValueError(f"texel_spacing: texel size must be > 0, got {texel_size!r}")
    edge = float(getattr(sol.mesh, "target_length", 0.0) or 0.0)
    k = TEXEL_SPACING_FRACTION[quality] * edge / float(texel_size)
    return int(np.clip(np.floor(k), 1, 32))


def _lattice(rows, cols, k):
    return (rows % k == 0) & (cols % k == 0)


def _group_coords(rows, cols, group, big):
    """(T, 3) texel coordinates with groups pushed ``big`` apart along a third axis."""
    return np.stack([cols.astype(float), rows.astype(float), group.astype(float) * big], 1)


def _pick_samples(rows, cols, group, spacing, big):
    """Bool (T,): the sample texels (module doc, step 1)."""
    from scipy.spatial import cKDTree

    xyz = _group_coords(rows, cols, group, big)
    sample = _lattice(rows, cols, spacing)
    k = spacing
    while k > 1:
        k = max(1, k // 2)
        cand = np.flatnonzero(_lattice(rows, cols, k) & ~sample)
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


def gather_texels(sol, points: np.ndarray, normals: np.ndarray, rows: np.ndarray,
                  cols: np.ndarray, group: np.ndarray, spacing: int = 8, neighbours: int = 4,
                  max_normal_angle: float = 30.0, info: dict | None = None,
                  **gather_kw) -> np.ndarray:
    """Indirect illuminance [lux] at lightmap texels by sparse gather + interpolation (module doc).

    Parameters
    ----------
    sol : the :class:`~radiosity.hr.solver.RadiositySolution`.
    points (T, 3) [m], normals (T, 3) unit: each texel's surface point and the normal it faces.
    rows, cols (T,) int: the texel's image coordinates; group (T,) int: its interpolation group
        (the lightmap chart); values are interpolated only between texels of one group.
    spacing : sample lattice step [texels] (1 = exact gather at every texel).
    neighbours : samples per texel in the Shepard interpolation.
    max_normal_angle : [deg] neighbours whose normal differs more are not used.
    info : optional dict receiving ``samples``, ``orphans`` (texels gathered exactly because no
        neighbour was usable) and ``rays`` (interpolation visibility rays).
    gather_kw : passed to :func:`gather` for the samples (default ``n_rays=4``).
    """
    from scipy.spatial import cKDTree

    x = np.asarray(points, float).reshape(-1, 3)
    n = np.asarray(normals, float).reshape(-1, 3)
    T = len(x)
    rows = np.asarray(rows, np.int64).reshape(-1)
    cols = np.asarray(cols, np.int64).reshape(-1)
    group = np.asarray(group, np.int64).reshape(-1)
    if not (len(n) == len(rows) == len(cols) == len(group) == T):
        raise ValueError(f"gather_texels: {T} points, {len(n)} normals, {len(rows)} rows, "
                         f"{len(cols)} cols, {len(group)} groups: lengths differ")
    spacing = int(spacing)
    if spacing < 1:
        raise ValueError(f"gather_texels: spacing must be >= 1, got {spacing}")
    if neighbours < 1:
        raise ValueError(f"gather_texels: neighbours must be >= 1, got {neighbours}")
    gather_kw.setdefault("n_rays", 4)
    stats = {"samples": T, "orphans": 0, "rays": 0}
    if T == 0 or spacing == 1:
        out = gather(sol, x, n, **gather_kw) if T else np.zeros(0)
        if info is not None:
            info.update(stats)
        return out
    ln = np.linalg.norm(n, axis=1)
    if ln.min() <= 0 or not np.all(np.isfinite(ln)):
        raise ValueError("gather_texels: zero or non-finite normal")
    n = n / ln[:, None]

    big = 8.0 * (float(max(np.ptp(rows), np.ptp(cols))) + 4.0 * spacing + 1.0)
    sample = _pick_samples(rows, cols, group, spacing, big)
    sid = np.flatnonzero(sample)
    out = np.zeros(T)
    out[sid] = gather(sol, x[sid], n[sid], **gather_kw)

    other = np.flatnonzero(~sample)
    if len(other):
        xyz = _group_coords(rows, cols, group, big)
        kq = min(neighbours + 1, len(sid))
        d, j = cKDTree(xyz[sid]).query(xyz[other], k=kq)
        d = d.reshape(len(other), kq)
        j = j.reshape(len(other), kq)
        cap = 3.0 * spacing
        if kq > neighbours:
            R = np.minimum(d[:, -1], cap)
            d, j = d[:, :-1], j[:, :-1]
        else:
            R = np.full(len(other), cap)
        s = sid[j]                                                  # (m, K) sample texels
        d = np.maximum(d, 1e-12)
        w = (np.maximum(R[:, None] - d, 0.0) / (R[:, None] * d)) ** 2
        cos_max = np.cos(np.radians(max_normal_angle))
        w[np.einsum("mc,mkc->mk", n[other], n[s]) < cos_max] = 0.0
        w[group[s] != group[other][:, None]] = 0.0
        live = w > 0
        if sol.occluders is not None and live.any():
            ti, kj = np.nonzero(live)
            a, b = other[ti], s[ti, kj]
            # both ends lifted off their (common) surface by the same small height, so the
            # segment runs parallel to it: only geometry standing on the surface blocks it
            h = 16.0 * float(getattr(sol.occluders, "epsilon", 0.0))
            blocked = sol.occluders.occluded(x[a] + h * n[a], x[b] + h * n[b], n[a], n[b])
            stats["rays"] = int(len(a))
            w[ti[blocked], kj[blocked]] = 0.0
        ws = w.sum(1)
        ok = ws > 0
        out[other[ok]] = (w[ok] * out[s[ok]]).sum(1) / ws[ok]
        orphan = other[~ok]
        if len(orphan):
            out[orphan] = gather(sol, x[orphan], n[orphan], **gather_kw)
        stats["orphans"] = int(len(orphan))
    stats["samples"] = int(len(sid))
    if info is not None:
        info.update(stats)
    return out
