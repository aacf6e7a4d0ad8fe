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
computed per texel elsewhere, carries the shadows) -- except where a surface meets another:
at the foot of a box on a floor it falls by a third within a few centimetres.

1. **Lattice.** The texels on a lattice of ``spacing`` texels (rows and columns multiple of it);
   then, coarse to fine (lattices ``spacing/2, spacing/4 .. 1``), every lattice texel with no
   sample of its own group within ``spacing`` texels -- so narrow charts and chart borders get
   samples too. Samples get the exact :func:`gather`.
2. **Refinement**, where the light changes fast (texel counts relative to ``spacing``):
   * chart rims (a wall's foot, a room's corner) get a sample within ``spacing / 2`` of every
     rim texel;
   * geometry standing on a chart is found by the interpolation rays themselves (step 4: a texel
     cut off from one of its lattice samples), its foot as the texels next to a blocked
     neighbour; the foot gets a sample within ``spacing / 3`` of every foot texel, and every
     foot texel where the foot line turns (a box's corner) is sampled -- except on the dark side
     (under a closed box). Samples within ``spacing`` of such geometry use twice the shadow
     rays (4 rays per sender scatter there by ~1 %, up to 4 %);
   * then, up to 8 times, each pair of neighbouring samples whose linear extension (below)
     misses the other by more than ``4 tolerance`` (for a quadratic: ``tolerance`` at the
     midpoint) gets a sample at its midpoint -- down to neighbouring texels near standing
     geometry, to pairs ``spacing / 3`` apart elsewhere (finer pairs would chase the noise of
     the exact gather, ~1 % per texel under a desk), and at most ``budget`` times the
     lattice's samples (each pass at most half of what is left, the worst-resolved pairs
     first, so the finer pairs of a sharp contact are not starved by many mild ones).
3. **Interpolation** in texel coordinates (columns, rows), only between texels of the **same
   group** (the caller passes the lightmap chart of each texel): each sample carries a gradient
   fitted by least squares to its 12 nearest usable samples, and a texel blends the linear
   extensions ``E_i + g_i . (t - t_i)`` of its ``neighbours`` nearest samples with the modified
   Shepard weights of Franke & Little, ``w = ((R - d) / (R d))^2``, ``R`` the distance to the
   next-nearest sample (capped at ``3 spacing``). It is continuous, exact at the samples and
   reproduces linear variation -- plain Shepard (``interpolant="shepard"``) is flat at every
   sample, which shows as a staircase with the sample spacing.
4. **No leaks.** A neighbour counts only if its normal is within ``max_normal_angle`` of the
   texel's and the straight segment between the two surface points is unoccluded (one Embree ray
   per pair, both ends lifted off the surface): a partition standing on a floor chart cuts the
   floor's interpolation. A texel left with no usable neighbour tries 4x the neighbours, then
   gets its own exact gather.
"""

from __future__ import annotations

import numpy as np

from ..quality import preset
from .formfactor import point_triangle
from .cluster import normal_bins
from .links import STRATA

__all__ = ["gather", "gather_texels", "texel_spacing"]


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
    dev = getattr(sol, "deviation", None)
    DQ = np.zeros((len(uniq), n_rays)) if dev is not None else None
    BQ = np.ones((len(uniq), n_rays)) if weighted else None
    uv = np.broadcast_to(base[None], (len(uniq), n_rays, 2))
    if nc:
        u = np.broadcast_to(((base[:, 0] * 0.618034 + base[:, 1]) % 1.0)[None], (nc, n_rays))
        Q[:nc], NQ[:nc], pid = tree.sample(-1 - uniq[:nc], u, uv[:nc])
        if dev is not None:
            DQ[:nc] = dev[pid]
        if weighted:
            BQ[:nc] = _leaf_exitance(sol, pid.reshape(-1), uv[:nc].reshape(-1, 2)).reshape(nc, n_rays)
    if nc < len(uniq):
        ue = uniq[nc:]
        Q[nc:] = elem.sample_points(ue, uv[nc:])
        NQ[nc:] = elem.normal[ue][:, None]
        if dev is not None:
            DQ[nc:] = dev[elem.root[ue]][:, None]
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
    if dev is not None:
        q = _pull_back(q, nq, d, r2, DQ[inv])
    if trace.all():
        blocked = sol.occluders.occluded(np.repeat(xp, n_rays, 0), q.reshape(-1, 3),
                                         np.repeat(npp, n_rays, 0), nq.reshape(-1, 3))
        blocked = blocked.reshape(k, n_rays)
    else:
        li, si = np.nonzero(trace)
        blocked = np.zeros((k, n_rays), bool)
        blocked[li, si] = sol.occluders.occluded(xp[li], q[li, si], npp[li], nq[li, si])
    return np.where(ws > 0, (w * ~blocked).sum(1) / np.where(ws > 0, ws, 1.0), (~blocked).mean(1))


#: Extra rounds of opening partly visible senders whose visibility's sampling error exceeds
#: :data:`VIS_TOL` of the point's indirect light (:func:`gather`).
VIS_DEEP = 4
VIS_TOL = 0.01


def _pull_back(q, nq, d, r2, dev):
    """Sender sample points ``q`` (k, s, 3) moved toward the receiver so that the input
    surface a remeshed sender patch stands for (within ``dev`` [m] of it, along its normal)
    cannot block the segment: by ``dev / cos`` (cos floored at 0.2), at most half the way."""
    if not (dev > 0).any():
        return q
    r = np.sqrt(r2)
    cos = np.maximum(-np.einsum("lsc,lsc->ls", nq, d) / r, 0.2)
    t = np.minimum(dev / cos, 0.5 * r) / r
    return q - t[..., None] * d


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
        for rnd in range(vis_refine + VIS_DEEP + 1):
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
            total = H + np.bincount(pi, E * vis, len(x))
            # a leaf cannot be opened: where its visible share's sampling error matters to the
            # point (a coarse leaf seen through a small opening: 1 of 8 rays is 2x the light),
            # trace it with the most rays instead
            fine = np.flatnonzero((vis > 0) & (vis < 1) & ~openable
                                  & (E * np.sqrt(vis * (1 - vis) / n_rays)
                                     > VIS_TOL * total[pi]))
            if len(fine):
                vis[fine] = _visibility(sol, x, n, pi[fine], code[fine], max(STRATA),
                                        weighted=True)
            partly = (vis > 0) & (vis < 1) & openable
            if rnd >= vis_refine:
                # past the fixed rounds, open on only where the visible share's sampling error
                # still matters to the point: light through a small opening is a few partly
                # visible senders carrying all of it (an integrating sphere's 5 cm port seen
                # from outside: 19 % mean error with two rounds)
                sd = E * np.sqrt(vis * (1 - vis) / n_rays)
                partly &= (sd > VIS_TOL * total[pi]) & (rnd < vis_refine + VIS_DEEP)
            redo = partly
            H += np.bincount(pi[~redo], (E * vis)[~redo], len(x))
            pi, code = _open(sol, pi[redo], code[redo])
        out[s:s + chunk] = H
    return out


def texel_spacing(sol, texel_size: float, quality="default") -> int:
    """Sample lattice step [texels] for :func:`gather_texels`: the preset's
    :attr:`~radiosity.quality.Quality.texel_spacing_fraction` x root-patch edge
    (:attr:`SolverMesh.target_length`) / ``texel_size`` [m], at least 1, at most 32."""
    fraction = preset(quality).texel_spacing_fraction
    if not (texel_size > 0):
        raise ValueError(f"texel_spacing: texel size must be > 0, got {texel_size!r}")
    edge = float(getattr(sol.mesh, "target_length", 0.0) or 0.0)
    k = fraction * edge / float(texel_size)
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


# ------------------------------------------------------------------- texel interpolation
#: Refinement (module doc, step 2). Chart rims get a sample within ``RIM_RADIUS * spacing``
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
#: Samples a sample's gradient is fitted to (:func:`_sample_gradients`).
GRADIENT_NEIGHBOURS = 12
#: Ridge of the gradient fit, relative to the trace of its normal matrix: a direction the
#: neighbours do not span (a row of samples along a narrow chart) gets no slope.
GRADIENT_RIDGE = 1e-3

#: The 8 neighbours of a texel (row, column offsets): 4 edge neighbours first.
_RING8 = np.array([(0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1)])


class _TexelIndex:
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


class _PairVisibility:
    """Whether texels ``a`` and ``b`` see each other along their surface: the segment between
    them, both ends lifted off the surface by the same small height (16 ray epsilons), so that
    it runs parallel to it and only geometry standing on the surface blocks it. Pairs already
    traced are remembered (the refinement passes re-test the same sample pairs)."""

    def __init__(self, sol, x, n):
        self.occ = sol.occluders
        self.x, self.n = x, n
        self.h = 16.0 * float(getattr(self.occ, "epsilon", 0.0)) if self.occ is not None else 0.0
        self.T = len(x)
        self.keys = np.zeros(0, np.int64)
        self.vals = np.zeros(0, bool)
        self.rays = 0

    def trace(self, a, b):
        """Blocked (k,) for texel index arrays ``a``, ``b`` (k,), without memory."""
        if self.occ is None or not len(a):
            return np.zeros(len(a), bool)
        x, n, h = self.x, self.n, self.h
        self.rays += len(a)
        return self.occ.occluded(x[a] + h * n[a], x[b] + h * n[b], n[a], n[b])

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


def _knn(tree, sid, xyz, q, k, cap):
    """The ``k`` nearest samples of texels ``q`` (m,): sample texels (m, k), their distances
    (m, k) [texels] and the Shepard radius R (m,): the distance to the next-nearest sample,
    capped at ``cap``."""
    kq = min(k + 1, len(sid))
    d, j = tree.query(xyz[q], k=kq)
    d = np.asarray(d, float).reshape(len(q), kq)
    j = np.asarray(j).reshape(len(q), kq)
    if kq > k:
        R = np.minimum(d[:, -1], cap)
        d, j = d[:, :-1], j[:, :-1]
    else:
        R = np.full(len(q), float(cap))
    return sid[j], d, R


def _shepard_weights(vis, n, group, q, s, d, R, cos_max):
    """Modified-Shepard weights (m, k) of samples ``s`` (m, k) at texels ``q`` (m,),
    ``((R - d) / (R d))^2``: zero for a sample of another group, one whose normal differs by
    more than the limit, or one the texel does not see along the surface (``vis``, a
    :class:`_PairVisibility`); and ``cut`` (m,): an otherwise usable sample was hidden --
    geometry stands on the surface within reach."""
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


def _sample_gradients(vis, xyz, n, group, sid, E, tree, cos_max):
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
    d, j = tree.query(xyz[sid], k=kq)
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


def _unresolved_midpoints(xyz, rows, cols, group, index, sid, E, g, b, ok, tree, tol, floor,
                          min_dist):
    """Texels at the midpoints of pairs of neighbouring samples (``b``, ``ok`` from
    :func:`_sample_gradients`) that the linear interpolant does not resolve: the first's linear
    extension misses the second by more than ``4 tol`` of the larger value plus ``floor`` [lux]
    (for a quadratic the blend's error at the midpoint is a quarter of that miss), the two are
    more than ``min_dist`` (T,) texels apart (the larger of the pair's two), and no sample lies
    within a quarter of their distance of the midpoint (a shorter pair resolves it). Returns the
    texels (unique) and each one's largest miss over its threshold."""
    if not b.shape[1]:
        return sid[:0], np.zeros(0)
    a = np.broadcast_to(sid[:, None], b.shape)
    D = xyz[b, :2] - xyz[a, :2]
    miss = np.abs(E[a] + np.einsum("smc,sc->sm", D, g) - E[b])
    dist = np.sqrt((D ** 2).sum(-1))
    # where both samples are dark the threshold is 0 (floor 0 when most samples are dark): a
    # miss there is unresolved (inf), no miss is resolved (0) -- never 0 / 0
    den = 4.0 * tol * np.maximum(E[a], E[b]) + floor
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


def _rim_texels(n, rows, cols, group, index, cos_max):
    """Texels on the rim of their group: one of their 4 edge neighbours is missing, of another
    group, or faces a direction beyond the normal limit."""
    rim = np.zeros(len(rows), bool)
    for dr, dc in _RING8[:4]:
        nb = index.find(rows + dr, cols + dc, group)
        bad = nb < 0
        ok = ~bad
        bad[ok] = np.einsum("kc,kc->k", n[ok], n[nb[ok]]) < cos_max
        rim |= bad
    return np.flatnonzero(rim)


def _foot_texels(vis, n, rows, cols, group, index, cand, cos_max):
    """The texels among ``cand`` at the foot of geometry standing on their surface -- the
    segment to one of their 8 neighbour texels (same group, normal within the limit) is
    blocked -- and how many of the 8 are blocked (3 along a straight wall on the texel grid)."""
    t = np.repeat(cand, len(_RING8))
    o = np.tile(_RING8, (len(cand), 1))
    nb = index.find(rows[t] + o[:, 0], cols[t] + o[:, 1], group[t])
    ok = nb >= 0
    t, nb = t[ok], nb[ok]
    ok = np.einsum("kc,kc->k", n[t], n[nb]) >= cos_max
    t, nb = t[ok], nb[ok]
    if not len(t):
        return cand[:0], cand[:0]
    blocked = vis.trace(t, nb)
    return np.unique(t[blocked], return_counts=True)


def _visibly_covered(vis, xyz, t, pool, r):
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


def _cover(vis, xyz, cand, sid, r):
    """A subset of the texels ``cand`` such that each of them sees a sample -- one of ``sid`` or
    of the subset -- within ``r`` texels (greedy in index order, so deterministic)."""
    from scipy.spatial import cKDTree

    cand = np.unique(np.asarray(cand, np.int64))
    cand = cand[~_visibly_covered(vis, xyz, cand, sid, r)]
    chosen = []
    while len(cand):
        pairs = cKDTree(xyz[cand]).query_pairs(r + 1e-9, output_type="ndarray")
        lose = np.zeros(len(cand), bool)
        if len(pairs):
            lose[pairs.max(1)] = True
        chosen.append(cand[~lose])
        drop = cand[lose]
        cand = drop[~_visibly_covered(vis, xyz, drop, np.concatenate(chosen), r)]
    return np.concatenate(chosen) if chosen else cand


def gather_texels(sol, points: np.ndarray, normals: np.ndarray, rows: np.ndarray,
                  cols: np.ndarray, group: np.ndarray, spacing: int = 8, neighbours: int = 4,
                  max_normal_angle: float = 30.0, info: dict | None = None,
                  interpolant: str = "linear", refine: bool = True, tolerance: float = 0.01,
                  budget: float = 2.0, exact=None, **gather_kw) -> np.ndarray:
    """Indirect illuminance [lux] at lightmap texels by sparse gather + interpolation (module doc).

    Parameters
    ----------
    sol : the :class:`~radiosity.hr.solver.RadiositySolution`.
    points (T, 3) [m], normals (T, 3) unit: each texel's surface point and the normal it faces.
    rows, cols (T,) int: the texel's image coordinates; group (T,) int: its interpolation group
        (the lightmap chart); values are interpolated only between texels of one group.
    spacing : sample lattice step [texels] (1 = exact gather at every texel).
    neighbours : samples blended per texel.
    max_normal_angle : [deg] neighbours whose normal differs more are not used.
    info : optional dict receiving ``samples`` (exact gathers at samples, refinement included),
        ``refined`` (of them, added by the refinement: ``rim`` + ``foot`` + ``bisected``),
        ``orphans`` (texels gathered exactly because no neighbour was usable) and ``rays``
        (interpolation visibility rays).
    interpolant : ``"linear"`` (default): each sample's value extended by its fitted gradient,
        so linear variation is reproduced; ``"shepard"``: the samples' values alone (modified
        Shepard: flat at every sample, a staircase with the sample spacing; no bisection).
    refine : add samples at chart rims, at the foot of geometry standing on the surface and
        where neighbouring samples disagree (module doc, step 2); False: the lattice only.
    tolerance : relative error of the linear blend at which a pair of samples is bisected
        (estimated from the samples' gradients); 0 turns bisection off.
    budget : bisection adds at most ``budget`` times the lattice's samples (the worst-resolved
        pairs first), so noise in the exact gather cannot make the cost run away.
    exact : the exact gather, ``exact(sol, points, normals, **gather_kw)`` (default
        :func:`gather`; e.g. one split across Dask workers, :mod:`usdgonio.dgather`).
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
    if interpolant not in ("linear", "shepard"):
        raise ValueError(f"gather_texels: interpolant must be 'linear' or 'shepard', "
                         f"got {interpolant!r}")
    if not (tolerance >= 0):
        raise ValueError(f"gather_texels: tolerance must be >= 0, got {tolerance!r}")
    if not (budget >= 0):
        raise ValueError(f"gather_texels: budget must be >= 0, got {budget!r}")
    gather_kw.setdefault("n_rays", 4)
    exact = gather if exact is None else exact
    stats = {"samples": T, "refined": 0, "rim": 0, "foot": 0, "bisected": 0, "orphans": 0,
             "rays": 0}
    if T == 0 or spacing == 1:
        out = exact(sol, x, n, **gather_kw) if T else np.zeros(0)
        if info is not None:
            info.update(stats)
        return out
    ln = np.linalg.norm(n, axis=1)
    if ln.min() <= 0 or not np.all(np.isfinite(ln)):
        raise ValueError("gather_texels: zero or non-finite normal")
    n = n / ln[:, None]
    cos_max = np.cos(np.radians(max_normal_angle))
    cap = 3.0 * spacing
    vis = _PairVisibility(sol, x, n)

    big = 8.0 * (float(max(np.ptp(rows), np.ptp(cols))) + 4.0 * spacing + 1.0)
    xyz = _group_coords(rows, cols, group, big)
    sample = _pick_samples(rows, cols, group, spacing, big)
    sid = np.flatnonzero(sample)
    n_lattice = len(sid)
    out = np.zeros(T)
    out[sid] = exact(sol, x[sid], n[sid], **gather_kw)
    tree = cKDTree(xyz[sid])

    # every texel's neighbours among the lattice samples; a texel cut off from one of them has
    # geometry standing on its surface within reach
    q0 = np.flatnonzero(~sample)
    s0, d0, R0 = _knn(tree, sid, xyz, q0, neighbours, cap)
    w0, cut = _shepard_weights(vis, n, group, q0, s0, d0, R0, cos_max)
    flagged = q0[cut]

    near_geometry = np.zeros(T, bool)
    if len(flagged):
        dd, _ = cKDTree(xyz[flagged]).query(xyz, k=1, distance_upper_bound=spacing + 1e-9)
        near_geometry = np.isfinite(dd)
    fine_kw = dict(gather_kw, n_rays=min(16, NEAR_GEOMETRY_RAYS * int(gather_kw["n_rays"])))
    refined = 0

    def add(new, why):
        """Exact samples at texels ``new``; counted in ``stats[why]``."""
        nonlocal sid, tree, refined
        new = new[~sample[new]]
        stats[why] += int(len(new))
        if not len(new):
            return
        fine = near_geometry[new]
        for sel, kw in ((new[fine], fine_kw), (new[~fine], gather_kw)):
            if len(sel):
                out[sel] = exact(sol, x[sel], n[sel], **kw)
        sample[new] = True
        refined += len(new)
        sid = np.flatnonzero(sample)
        tree = cKDTree(xyz[sid])

    index = _TexelIndex(rows, cols, group) if refine else None
    if refine:
        # chart rims: the light changes fastest where a surface meets another (a wall's foot)
        rim = _rim_texels(n, rows, cols, group, index, cos_max)
        add(_cover(vis, xyz, rim, sid, max(1, int(round(RIM_RADIUS * spacing)))), "rim")
    if refine and len(flagged):
        # the foot of geometry standing on the surface: texels next to a blocked neighbour,
        # among those within one texel of a cut-off texel
        t = np.repeat(flagged, len(_RING8) + 1)
        o = np.tile(np.vstack([[0, 0], _RING8]), (len(flagged), 1))
        near = index.find(rows[t] + o[:, 0], cols[t] + o[:, 1], group[t])
        foot, count = _foot_texels(vis, n, rows, cols, group, index,
                                   np.unique(near[near >= 0]), cos_max)
        # the dark side (under a closed box) needs no samples: drop foot texels whose usable
        # first-pass neighbours are all dark
        floor = 1e-3 * float(np.median(out[sample]))
        pos = np.full(T, -1, np.int64)
        pos[q0] = np.arange(len(q0))
        pf = pos[foot]
        m = pf >= 0
        wf, sf = w0[pf[m]], s0[pf[m]]
        dark = np.zeros(len(foot), bool)
        dark[m] = (wf > 0).any(1) & (np.where(wf > 0, out[sf], 0.0).max(1) <= floor)
        foot, count = foot[~dark], count[~dark]
        # where the foot line turns (a box's corner) the light changes within a texel
        add(_cover(vis, xyz, foot[count != 3], sid, 1), "foot")
        add(_cover(vis, xyz, foot, sid, max(1, int(round(FOOT_RADIUS * spacing)))), "foot")

    g = None
    # bisection: down to neighbouring texels near geometry standing on the surface (contact
    # shadows are sharp there), to MIN_PAIR * spacing elsewhere (the light's own gradients are
    # no sharper, and finer pairs would chase the exact gather's noise); at most ``budget``
    # times the lattice's samples
    min_pair = np.where(near_geometry, 1.5, max(1.5, MIN_PAIR * spacing))
    most = int(np.ceil(budget * n_lattice))
    if interpolant == "linear":
        for it in range(MAX_PASSES + 1):
            g, b, okb = _sample_gradients(vis, xyz, n, group, sid, out, tree, cos_max)
            if not refine or tolerance <= 0 or it == MAX_PASSES:
                break
            floor = 1e-3 * float(np.median(out[sid]))
            new, ratio = _unresolved_midpoints(xyz, rows, cols, group, index, sid, out, g, b,
                                               okb, tree, tolerance, floor, min_pair)
            keep = ~sample[new]
            new, ratio = new[keep], ratio[keep]
            room = most - stats["bisected"]
            if it < MAX_PASSES - 1:
                room = (room + 1) // 2              # keep half for the finer pairs
            if len(new) > room:                     # the worst-resolved first
                new = new[np.argsort(-ratio, kind="stable")[:max(room, 0)]]
            if not len(new):
                break
            add(new, "bisected")

    def blend(q, s, w):
        val = out[s]
        if g is not None:
            pos = np.full(T, -1, np.int64)
            pos[sid] = np.arange(len(sid))
            off = xyz[q, None, :2] - xyz[s, :2]                   # (m, k, 2) texel offsets
            val = np.maximum(val + np.einsum("mkc,mkc->mk", g[pos[s]], off), 0.0)
        ws = w.sum(1)
        ok = ws > 0
        out[q[ok]] = (w[ok] * val[ok]).sum(1) / ws[ok]
        return q[~ok]

    # final blend over the final samples; texels whose neighbours did not change keep their
    # first-pass weights
    q = np.flatnonzero(~sample)
    if len(q):
        if refined:
            s, d, R = _knn(tree, sid, xyz, q, neighbours, cap)
            pos = np.full(T, -1, np.int64)
            pos[q0] = np.arange(len(q0))
            same = np.all(s0[pos[q]] == s, axis=1)
            w = np.zeros(s.shape)
            w[same] = w0[pos[q[same]]]
            ch = np.flatnonzero(~same)
            if len(ch):
                w[ch], _ = _shepard_weights(vis, n, group, q[ch], s[ch], d[ch], R[ch], cos_max)
        else:
            s, w = s0, w0
        orphan = blend(q, s, w)
        if len(orphan) and len(sid) > neighbours:
            # second chance with more neighbours (dense samples across a wall can crowd out
            # the usable ones), then the exact gather
            s, d, R = _knn(tree, sid, xyz, orphan, min(4 * neighbours, len(sid) - 1), 4.0 * cap)
            w, _ = _shepard_weights(vis, n, group, orphan, s, d, R, cos_max)
            orphan = blend(orphan, s, w)
        if len(orphan):
            out[orphan] = exact(sol, x[orphan], n[orphan], **gather_kw)
        stats["orphans"] = int(len(orphan))
    stats.update(samples=int(sample.sum()), refined=int(refined), rays=int(vis.rays))
    if info is not None:
        info.update(stats)
    return out
