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

Lightmap texels take the sparse path of :mod:`radiosity.hr.texel_gather`, which calls
:func:`gather` at its samples only.
"""

from __future__ import annotations

import numpy as np

from ..memory import ray_batch
from .cluster import normal_bins
from .deviation import input_ahead
from .formfactor import point_triangle, subdivide_triangles
from .links import STRATA
from .sender import code_node, root_code, tree_code

__all__ = ["gather", "traverse", "open_senders", "form_factors", "irradiance", "visibility",
           "SenderTables", "sender_tables", "kernels_for"]

#: Gathers of fewer points than this run the numpy inner loops (:mod:`.gather_numpy`), larger
#: ones the compiled ones (:mod:`.gather_kernels`): numba's import and first cached call cost
#: ~1.2 s of CPU, what the numpy loops spend on ~1000 points (~1.3 ms more per point at the
#: Slater room's default), so a sensor grid's gather does not pay for the compiler. Once numba
#: is loaded in the process (a lightmap solve's), every gather runs compiled: the texel gather's
#: many small calls (refinement samples, orphans) cost the numpy loops ~5x more.
COMPILED_POINTS = 1024
#: Whether a gather of fewer than :data:`COMPILED_POINTS` points runs compiled once the compiled
#: loops are on (:func:`radiosity.compiled.enable`).
COMPILED_ONCE_LOADED = True


def kernels_for(points: int):
    """The inner-loop module for a gather of ``points`` points (:data:`COMPILED_POINTS`), or
    the compiled one whatever the size once the compiled loops are on
    (:func:`radiosity.compiled.enable`)."""
    from ..compiled import enabled

    if points >= COMPILED_POINTS or (COMPILED_ONCE_LOADED and enabled()):
        from . import gather_kernels

        return gather_kernels
    from . import gather_numpy

    return gather_numpy


def open_senders(sol, pi, code):
    """Children of senders: clusters -> 2 nodes (leaf nodes -> their patch), elements -> 4."""
    tree, elem = sol.clusters, sol.elements
    out_p, out_c = [], []
    cl = code < 0
    if cl.any():
        node = code_node(code[cl])
        for kid in (tree.left[node], tree.right[node]):
            out_p.append(pi[cl])
            out_c.append(tree_code(tree, kid))
    el = ~cl
    if el.any():
        e = code[el]
        out_p.append(np.repeat(pi[el], 4))
        out_c.append((elem.child[e][:, None] + np.arange(4)).reshape(-1))
    if not out_p:
        return pi[:0], code[:0]
    return np.concatenate(out_p), np.concatenate(out_c)


def traverse(sol, x, n, pi, code, theta, kernels=None):
    """Barnes-Hut walk from (point, sender) pairs; returns accepted (point, sender) pairs.

    A cluster is dropped when its box lies wholly behind the point's tangent plane, accepted
    whole when ``radius < theta * distance`` (and the point is outside it), else opened; an
    element is dropped when it faces away or lies wholly behind the plane, accepted when it is a
    leaf or ``radius < theta * distance``, else opened (compiled:
    :func:`~radiosity.hr.gather_kernels.traverse_pairs`; ``kernels``: the inner-loop module,
    default :func:`kernels_for` the number of points).
    """
    tree = sol.clusters
    NP, EP = sender_tables(sol).packed()
    return (kernels or kernels_for(len(x))).traverse_pairs(np.ascontiguousarray(x, float), np.ascontiguousarray(n, float),
                                  np.asarray(pi, np.int64), np.asarray(code, np.int64), NP, EP,
                                  tree.left, tree.right, tree.patch, sol.elements.child,
                                  float(theta))


#: Light of an accepted sender (:func:`irradiance`) is summed over its parts, opened down to
#: ``radius < FF_THETA * distance`` (half that for a cluster straddling the point's tangent plane,
#: where the one-point estimate is only first-order accurate); visibility stays one ray set per
#: accepted sender, so this costs form factors only. Taken whole, a sender reads low three ways:
#: a cluster's mean exitance counts its bright patches facing away as facing the point (fixed by
#: exitance-weighted bins, :meth:`SenderTables.bins`: -1.3 % of the Slater room's sensor indirect light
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


class SenderTables:
    """The gather's tables of a solution's senders, built on first use and kept: per-node and
    per-element geometry packed into one float row each (:meth:`packed`) and the cluster nodes'
    projected-area bins (:meth:`bins`). A :class:`~radiosity.hr.solver.RadiositySolution` owns
    one (``sol.senders``); the exitance-weighted bins follow the exitances they were built from
    (rebuilt when ``B_elem`` is another array)."""

    def __init__(self, elements, clusters):
        self.elements, self.clusters = elements, clusters
        self._packed = None                                 # (element count, (NP, EP))
        self._bins = None
        self._wbins = None                                  # (B_elem it was built from, bins)
        self._cdf = None                                    # (B_elem, light_cdf)
        self._no_patterns()

    def _no_patterns(self) -> None:
        self._patterns = {}                                 # (n_rays, weighted) -> store
        self._pattern_cap = None                            # bytes all stores may hold
        self.pattern_hits = self.pattern_misses = 0

    def __getstate__(self) -> dict:
        # a solution shipped to Dask workers does not carry the kept patterns (up to 64 MB)
        return {k: v for k, v in self.__dict__.items()
                if k not in ("_patterns", "_pattern_cap", "pattern_hits", "pattern_misses")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._no_patterns()

    def patterns(self, sol, uniq, n_rays: int, weighted: bool):
        """The shadow-ray sample pattern of each sender ``uniq`` (sorted distinct codes) for
        :func:`visibility`: ``(Q, NQ, BQ, lift)`` (k, n_rays[, 3]) -- sample points [m], their
        normals, their exitance weights, the lift off a sender lying behind its input [m].

        A pattern depends on the sender alone (not on the points that see it), so it is built
        once and kept per solution: the texel gather's thousands of batches, over hundreds of
        meshes, meet the same senders again (each miss costs a walk down the leaf quadtree and,
        behind a curved input, an Embree ray per sample: on ``dirty_1e5``'s floor a quarter of
        the gather). Kept while the elements and (``weighted``) the exitances ``sol.B_elem``
        are the same arrays, in at most :data:`PATTERN_CACHE_BYTES` (less when the memory plan
        in force has less room: :data:`PATTERN_CACHE_SHARE` of its headroom) -- when full, the
        patterns are dropped and built anew. The answer is the same either way."""
        elem, tree = self.elements, self.clusters
        key = (int(n_rays), bool(weighted))
        B = sol.B_elem if weighted else None
        st = self._patterns.get(key)
        if st is None or st.B is not B or st.n_elem != elem.n:
            if st is not None:
                self._drop(key)
            if self._pattern_cap is None:
                from .. import memory

                plan = memory.active()
                self._pattern_cap = PATTERN_CACHE_BYTES if plan is None else plan.fit(
                    PATTERN_CACHE_BYTES, 1, PATTERN_CACHE_SHARE)
            st = self._patterns[key] = _PatternStore(elem.n, tree.n_nodes, n_rays, B)
        slot = st.find(uniq)
        miss = np.flatnonzero(slot < 0)
        self.pattern_hits += len(uniq) - len(miss)
        self.pattern_misses += len(miss)
        if not len(miss):
            return st.get(slot)
        new = _sample_patterns(sol, uniq[miss], n_rays, weighted)
        if len(miss) == len(uniq):
            out = new
        else:
            out = st.get(np.maximum(slot, 0))
            for o, v in zip(out, new):
                o[miss] = v
        rows = (self._pattern_cap - self._held(st)) // st.row_bytes   # this store's room
        if st.n + len(miss) > rows:                 # full: start again
            for other in self._patterns.values():
                other.clear()
            rows = self._pattern_cap // st.row_bytes
        if st.n + len(miss) <= rows:
            st.put(uniq[miss], new, rows)
        return out

    def _held(self, but=None) -> int:
        """Bytes the kept patterns hold (all stores but ``but``)."""
        return sum(st.nbytes for st in self._patterns.values() if st is not but)

    def _drop(self, key) -> None:
        del self._patterns[key]

    def packed(self):
        """Nodes (m, 10): box centre (3), box half-extent (3), area centroid (3), radius; elements
        (n, 17): vertices (9), normal (3), centroid (3), radius, area [m, m^2]."""
        tree, elem = self.clusters, self.elements
        if self._packed is None or self._packed[0] != elem.n:   # elements refined since
            NP = np.concatenate([tree.center, 0.5 * (tree.hi - tree.lo), tree.centroid,
                                 tree.radius[:, None]], 1)
            EP = np.concatenate([elem.verts.reshape(-1, 9), elem.normal, elem.centroid,
                                 elem.radius[:, None], elem.area[:, None]], 1)
            self._packed = (elem.n, (NP, EP))
        return self._packed[1]

    def bins(self, B_elem=None):
        """Projected-area bins of every cluster node in :func:`_sorted_bins` form: ``sum_k A_k
        n_k`` per normal bin [m^2], or with the element exitances ``B_elem`` the
        exitance-weighted ``sum_k B_k A_k n_k`` [lm], so that ``sum_b max(0, V_b . d) / pi`` is
        the intensity [cd] the node's patches really send toward ``d`` -- not the node's mean
        exitance times its projected area, which counts bright patches facing away (a lit
        ceiling beside a dim wall, the far side of a partition) as if they faced ``d``."""
        tree = self.clusters
        if B_elem is None:
            if self._bins is None:
                self._bins = _sorted_bins(tree.bins)
            return self._bins
        if self._wbins is not None and self._wbins[0] is B_elem:
            return self._wbins[1]
        elem = self.elements
        leaf = np.flatnonzero(tree.left < 0)
        lp = tree.patch[leaf]
        v = np.zeros((tree.n_nodes,) + tree.bins.shape[1:])
        v[leaf, normal_bins(elem.normal[lp])] = elem.normal[lp] * (
            elem.area[lp] * np.asarray(B_elem)[lp])[:, None]
        for ids in reversed(tree.levels):
            inn = ids[tree.left[ids] >= 0]
            if len(inn):
                v[inn] = v[tree.left[inn]] + v[tree.right[inn]]
        self._wbins = (B_elem, _sorted_bins(v))
        return self._wbins[1]


    def light_cdf(self, B_elem):
        """Cumulative light ``sum area x exitance`` [lm] of the root patches in the cluster
        tree's order (:attr:`ClusterTree.cum_area`'s layout), for ``B_elem`` (kept while it is
        the same array)."""
        cached = getattr(self, "_cdf", None)
        if cached is not None and cached[0] is B_elem:
            return cached[1]
        tree, elem = self.clusters, self.elements
        light = elem.area[tree.perm] * np.maximum(np.asarray(B_elem, float)[tree.perm], 0.0)
        self._cdf = (B_elem, np.concatenate([[0.0], np.cumsum(light)]))
        return self._cdf[1]


#: Most bytes a solution's kept sender sample patterns may hold (:meth:`SenderTables.patterns`:
#: 64 B per sample) and the share of the memory plan's headroom they may take, if less.
PATTERN_CACHE_BYTES = 64 << 20
PATTERN_CACHE_SHARE = 0.05


class _PatternStore:
    """Sample patterns of one ``(n_rays, weighted)`` kind, addressed by sender code: element
    ``e`` at ``slot_e[e]``, cluster node ``c`` at ``slot_c[c]`` (-1: not kept)."""

    def __init__(self, n_elem: int, n_nodes: int, n_rays: int, B):
        self.n_elem, self.n_rays, self.B = n_elem, n_rays, B
        self.slot_e = np.full(n_elem, -1, np.int64)
        self.slot_c = np.full(n_nodes, -1, np.int64)
        self.row_bytes = 8 * n_rays * 8                     # Q, NQ (3 each), BQ, lift
        self.n = 0
        self.arrays = None

    @property
    def nbytes(self) -> int:
        return 0 if self.arrays is None else sum(a.nbytes for a in self.arrays)

    def clear(self) -> None:
        self.slot_e.fill(-1)
        self.slot_c.fill(-1)
        self.n, self.arrays = 0, None

    def find(self, codes):
        el = codes >= 0
        out = np.empty(len(codes), np.int64)
        out[el] = self.slot_e[codes[el]]
        out[~el] = self.slot_c[code_node(codes[~el])]
        return out

    def get(self, slot):
        return tuple(a[slot] for a in self.arrays)

    def put(self, codes, rows, most: int) -> None:
        """Keep the patterns ``rows`` of senders ``codes``, in at most ``most`` rows."""
        m = len(codes)
        need = self.n + m
        if self.arrays is None or need > len(self.arrays[0]):
            cap = min(max(need, 2 * (0 if self.arrays is None else len(self.arrays[0])), 1024),
                      most)
            grown = tuple(np.empty((cap,) + r.shape[1:], r.dtype) for r in rows)
            if self.arrays is not None:
                for g, a in zip(grown, self.arrays):
                    g[:self.n] = a[:self.n]
            self.arrays = grown
        for a, r in zip(self.arrays, rows):
            a[self.n:need] = r
        ids = np.arange(self.n, need)
        el = codes >= 0
        self.slot_e[codes[el]] = ids[el]
        self.slot_c[code_node(codes[~el])] = ids[~el]
        self.n = need


def sender_tables(sol) -> SenderTables:
    """``sol``'s own :class:`SenderTables` (``sol.senders``), or fresh ones for a bare view of a
    hierarchy (elements, clusters) that owns none."""
    tables = getattr(sol, "senders", None)
    return tables if tables is not None else SenderTables(sol.elements, sol.clusters)


def _packed(sol):
    """:meth:`SenderTables.packed` of ``sol``."""
    return sender_tables(sol).packed()


def _three_point(g, x, n, B=None):
    """Point-to-element transfer (k,) by the degree-2 rule on the sender: three points at
    barycentrics (2/3, 1/6, 1/6) -- the centroids of the element's three corner children -- each
    ``cos_r cos_s A / (3 pi r^2)``; ``g`` (k, 17) packed element rows
    (:meth:`SenderTables.packed`). Optional ``B`` (k, 3) weights each point (a child's exitance:
    the rule then follows a linear exitance gradient). For elements wholly in front of ``x`` with ``radius < 0.1 distance`` its
    form-factor error against the exact integral is below 1e-3 (mean 1e-6), at 0.3 below 4e-3
    (mean 5e-6)."""
    g, x, n = (np.ascontiguousarray(a, float) for a in (g, x, n))
    B = np.ones((len(g), 3)) if B is None else np.ascontiguousarray(B, float)
    return kernels_for(len(g)).three_point_rows(g, x, n, B)


def _point_triangle_clear(g, x, n):
    """Exact point-to-triangle form factor (k,) for triangles wholly above the point's tangent
    plane and facing it (``g`` packed rows, :meth:`SenderTables.packed`): Lambert's contour
    integral ``|sum_edges angle_k n . (u_a x u_b) / |u_a x u_b|| / (2 pi)`` -- the formula of
    :func:`~radiosity.hr.formfactor.point_triangle` without its horizon clipping."""
    return kernels_for(len(g)).clear_rows(*(np.ascontiguousarray(a, float) for a in (g, x, n)))


def _sender_sum(sol, x, n, pi, code, weighted, kernels=None):
    """Unoccluded form factor (``weighted=False``, dimensionless) or irradiance per unit
    visibility (``weighted=True``, [lux]) of whole senders ``code`` (k,) (clusters ``< 0``,
    elements ``>= 0``) seen from points ``x[pi]`` facing ``n[pi]`` (:data:`FF_THETA`).

    Clusters are opened down to sub-clusters with ``radius < FF_THETA * distance`` (half that
    when the node's box straddles the tangent plane), each one point ``cos_r P(-w) / (pi r^2)``
    with ``P`` from :meth:`SenderTables.bins`; their patches (tree leaves) become elements. Leaf
    elements use the degree-2 rule :func:`_three_point` when smaller than ``FF_THETA`` times
    their distance and wholly above the tangent plane, else the exact horizon-clipped
    :func:`~radiosity.hr.formfactor.point_triangle`. Without ``weighted`` a split element is
    exact whole too; with it, its exitance is not uniform: up to ``RULE_RATIO`` (and wholly above
    the plane) the rule weights its three points with its corner children's exitances (shifted
    to the element's mean), else it is opened.
    """
    tables = sender_tables(sol)
    bins, nnz = tables.bins(sol.B_elem if weighted else None)
    NP, EP = tables.packed()
    tree = sol.clusters
    B = np.asarray(sol.B_elem, float) if weighted else np.zeros(1)
    return (kernels or kernels_for(len(x))).sender_sums(np.ascontiguousarray(x, float), np.ascontiguousarray(n, float),
                               np.asarray(pi, np.int64), np.asarray(code, np.int64), NP, EP,
                               bins, nnz, tree.left, tree.right, tree.patch, sol.elements.child,
                               B, bool(weighted), FF_THETA, RULE_RATIO)


def form_factors(sol, x, n, pi, code, kernels=None):
    """Unoccluded point form factors (dimensionless) of (point, sender) pairs: exact
    point-to-triangle for elements, :func:`_sender_sum` for clusters. Needs no exitance."""
    return _sender_sum(sol, x, n, pi, code, False, kernels)


def irradiance(sol, x, n, pi, code, kernels=None):
    """Unoccluded irradiance [lux] each (point, sender) pair delivers, every part of the sender
    with its own exitance (:func:`_sender_sum`), and a leaf near the point with its direct
    light's variation over it (:func:`near_leaf_variation`)."""
    return _sender_sum(sol, x, n, pi, code, True, kernels) + near_leaf_variation(sol, x, n, pi,
                                                                                 code)


#: A leaf sender whose radius is at least this share of its distance to the point delivers its
#: direct light's linear variation too (:func:`near_leaf_variation`); farther ones, where the
#: kernel is nearly linear over the leaf, as their mean.
NEAR_RATIO = 0.1
#: Midpoint subdivisions of such a leaf (each sub-triangle an exact form factor times the fit at
#: its centroid): one below ``NEAR_RATIO_FINE``, two (16 sub-triangles) at or above it.
NEAR_RATIO_FINE = 0.3
#: Barycentrics of the sub-triangles' centroids, per number of subdivisions.
_NEAR_BARY = {lv: subdivide_triangles(np.eye(3)[None], lv).mean(axis=1) for lv in (1, 2)}
#: (point, leaf) pairs whose sub-triangles are evaluated at once.
_NEAR_CHUNK = 4096


def near_leaf_variation(sol, x, n, pi, code) -> np.ndarray:
    """[lux] (k,) what the pairs' leaf senders near the point (:data:`NEAR_RATIO`) deliver beyond
    their mean exitance: ``rho`` times their direct light's variation over them
    (``sol.Ed_vertex``, linear; the exitance kept >= 0 at the leaf's mean), integrated by exact
    form factors of sub-triangles (:data:`NEAR_RATIO_FINE`). 0 for other pairs.

    A leaf's mean misplaces the light where its direct light varies and the point sees one part
    of it far more than the rest: a point on a wall 2 cm above a floor lit from a lamp 0.6 m out
    sees mostly the floor's strip along the wall, darker than the mean of the floor's leaves
    there -- +4.6 % of its indirect light at the 2 % target against the quadrature of the
    one-bounce integral, +0.3 % with the variation (``tests/test_hr_near_field.py``).
    """
    out = np.zeros(len(pi))
    dev = getattr(sol, "Ed_vertex", None)
    if dev is None or not len(pi):
        return out
    elem = sol.elements
    c = np.where(code >= 0, code, 0)
    sel = np.flatnonzero((code >= 0) & (elem.child[c] < 0))
    sel = sel[np.abs(dev[c[sel]]).max(axis=1) > 0]
    e = c[sel]
    to_x = x[pi[sel]] - elem.centroid[e]
    ratio = elem.radius[e] / np.maximum(np.linalg.norm(to_x, axis=1), 1e-300)
    facing = (to_x * elem.normal[e]).sum(1) > 0
    B = np.asarray(sol.B_elem)
    for levels, band in ((1, (ratio >= NEAR_RATIO) & (ratio < NEAR_RATIO_FINE)),
                         (2, ratio >= NEAR_RATIO_FINE)):
        bary = _NEAR_BARY[levels]
        m = len(bary)
        todo = sel[band & facing]
        for s in range(0, len(todo), _NEAR_CHUNK):
            k = todo[s:s + _NEAR_CHUNK]
            ek = c[k]
            # the exitance at each sub-triangle's centroid, kept >= 0 and rescaled to the leaf's
            # mean (clipped alone, a leaf lit at one rule point only gained 12 % of its light)
            Bk = B[ek][:, None]
            sub_B = _varied_exitance(sol, ek[:, None], bary[None])
            mean = sub_B.mean(axis=1, keepdims=True)
            d = np.where(mean > 0, sub_B * (Bk / np.where(mean > 0, mean, 1.0)), 0.0) - Bk
            F = point_triangle(np.repeat(x[pi[k]], m, axis=0), np.repeat(n[pi[k]], m, axis=0),
                               subdivide_triangles(elem.verts[ek], levels))
            out[k] = (F.reshape(-1, m) * d).sum(axis=1)
    return out


def leaf_under(elements, e, uv, barycentrics: bool = False):
    """The leaf element (K,) under each sample point: ``e`` (K,) elements, ``uv`` (K, 2) the
    point's coordinates as :meth:`Elements.sample_points` reads them (folded into the
    triangle). Walks each point down its element's quadtree by barycentrics; with
    ``barycentrics`` also the point's barycentrics (K, 3) in its leaf's vertices."""
    a, b = uv[:, 0], uv[:, 1]
    f = a + b > 1
    l1, l2 = np.where(f, 1 - a, a), np.where(f, 1 - b, b)
    l0 = 1.0 - l1 - l2
    e = np.asarray(e, np.int64).copy()
    live = np.flatnonzero(elements.child[e] >= 0)
    while len(live):
        L0, L1, L2 = l0[live], l1[live], l2[live]
        # midpoint split: corner children 0, 1, 2 where that barycentric exceeds 1/2, else the
        # middle child 3 (vertices m01, m12, m20); barycentrics in the child
        k = np.where(L0 > 0.5, 0, np.where(L1 > 0.5, 1, np.where(L2 > 0.5, 2, 3)))
        n0 = np.choose(k, [2 * L0 - 1, 2 * L0, 2 * L0, 1 - 2 * L2])
        n1 = np.choose(k, [2 * L1, 2 * L1 - 1, 2 * L1, 1 - 2 * L0])
        l0[live], l1[live], l2[live] = n0, n1, 1.0 - n0 - n1
        e[live] = elements.child[e[live]] + k
        live = live[elements.child[e[live]] >= 0]
    return (e, np.stack([l0, l1, l2], 1)) if barycentrics else e


def _leaf_exitance(sol, e, uv):
    """Exitance [lm/m^2] of the leaf element under each sample point (:func:`leaf_under`), with
    its direct light's linear variation there (``sol.Ed_vertex``; kept >= 0)."""
    if getattr(sol, "Ed_vertex", None) is None:
        return np.asarray(sol.B_elem)[leaf_under(sol.elements, e, uv)]
    return _varied_exitance(sol, *leaf_under(sol.elements, e, uv, barycentrics=True))


def _varied_exitance(sol, leaf: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """[lm/m^2] Exitance of leaves ``leaf`` at barycentrics ``bary`` (``leaf.shape + (3,)``,
    broadcast): the mean plus ``rho`` times the linear variation of the direct light
    (``sol.Ed_vertex``), kept >= 0."""
    var = sol.elements.rho[leaf] * (sol.Ed_vertex[leaf] * bary).sum(-1)
    return np.maximum(np.asarray(sol.B_elem)[leaf] + var, 0.0)


def visibility(sol, x, n, pi, code, n_rays, weighted=False, kernels=None):
    """Visible fraction (k,) of (point, sender) pairs: ``n_rays`` segments from the point to a
    fixed stratified pattern of points on the sender, weighted by ``cos cos / r^2`` -- and with
    ``weighted`` also by the exitance of the leaf element under each sample point, so that it is
    the visible share of the *light* (a bright block top seen past a dim floor), matching
    :func:`irradiance` -- an unweighted fraction where every weight is 0. The pattern depends on
    the sender only, so it is built once per distinct sender; segments of weight 0 are not
    traced, nor those of points inside a convex scene (an empty room: every pair is visible,
    :meth:`~radiosity.visibility.Occluders.convex_inside`)."""
    inside = sol.occluders.convex_inside(x)
    if inside is None or not inside[pi].any():
        return _traced(sol, x, n, pi, code, n_rays, weighted, kernels)
    vis = np.ones(len(pi))
    rest = np.flatnonzero(~inside[pi])
    if len(rest):
        vis[rest] = _traced(sol, x, n, pi[rest], code[rest], n_rays, weighted, kernels)
    return vis


def _traced(sol, x, n, pi, code, n_rays, weighted, kernels):
    """:func:`visibility` by shadow rays, in batches of at most
    :func:`radiosity.memory.ray_batch` segments (pairs times rays: the texels of a chunk near
    geometry, at 16-64 rays each, held ~1.7 GB of segments at once on the Teapot stage). A
    pair's answer does not depend on its batch (its sender's pattern is the sender's own)."""
    per = max(1, ray_batch() // n_rays)
    if len(pi) <= per:
        return _traced_batch(sol, x, n, pi, code, n_rays, weighted, kernels)
    return np.concatenate([_traced_batch(sol, x, n, pi[s:s + per], code[s:s + per], n_rays,
                                         weighted, kernels) for s in range(0, len(pi), per)])


def _traced_batch(sol, x, n, pi, code, n_rays, weighted, kernels):
    """:func:`_traced` of one batch of pairs."""
    k = len(pi)
    uniq, inv = np.unique(code, return_inverse=True)
    Q, NQ, BQ, lift = sender_tables(sol).patterns(sol, uniq, n_rays, weighted)
    w, trace, O, T, NO, NT = (kernels or kernels_for(len(x))).visibility_segments(
        x, n, np.asarray(pi, np.int64), inv.astype(np.int64), Q, NQ, BQ, lift)
    ws = w.sum(1)                   # as the visible sum below: all visible is exactly 1
    blocked = np.zeros((k, n_rays), bool)
    blocked[trace] = sol.occluders.occluded(O, T, NO, NT)
    return np.where(ws > 0, (w * ~blocked).sum(1) / np.where(ws > 0, ws, 1.0), (~blocked).mean(1))


def _sample_patterns(sol, uniq, n_rays, weighted):
    """:meth:`SenderTables.patterns` of senders ``uniq`` (sorted distinct codes: clusters
    first, then elements), built."""
    tree, elem = sol.clusters, sol.elements
    base = STRATA[n_rays]
    # sample pattern per distinct sender (sorted codes: clusters first, then elements)
    nc = int(np.searchsorted(uniq, 0))
    Q = np.empty((len(uniq), n_rays, 3))
    NQ = np.empty((len(uniq), n_rays, 3))
    dev = getattr(sol, "deviation", None)
    DQ = np.zeros((len(uniq), n_rays)) if dev is not None else None
    BQ = np.ones((len(uniq), n_rays)) if weighted else None
    uv = np.broadcast_to(base[None], (len(uniq), n_rays, 2))
    if nc:
        u = np.broadcast_to(((base[:, 0] * 0.618034 + base[:, 1]) % 1.0)[None], (nc, n_rays))
        # weighted: the patches picked by their light (area x exitance), each sample weighted by
        # its leaf's exitance over its patch's -- the visible share of the light, sampled where
        # the light is: by area, a cluster holding both faces of a thin wall (a pot's inner
        # floor and the lit floor around its foot) sent the outer face's light into the pot
        # through samples that all fell on the inner, dark one
        cdf = sender_tables(sol).light_cdf(sol.B_elem) if weighted else None
        Q[:nc], NQ[:nc], pid = tree.sample(code_node(uniq[:nc]), u, uv[:nc], cdf)
        if dev is not None:
            DQ[:nc] = dev[pid]
        if weighted:
            Bp = np.asarray(sol.B_elem, float)[pid]
            BQ[:nc] = _leaf_exitance(sol, pid.reshape(-1), uv[:nc].reshape(-1, 2)).reshape(nc, n_rays)
            BQ[:nc] = np.where(Bp > 0, BQ[:nc] / np.where(Bp > 0, Bp, 1.0), BQ[:nc])
    if nc < len(uniq):
        ue = uniq[nc:]
        Q[nc:] = elem.sample_points(ue, uv[nc:])
        NQ[nc:] = elem.normal[ue][:, None]
        if dev is not None:
            DQ[nc:] = dev[elem.root[ue]][:, None]
        if weighted:
            BQ[nc:] = _leaf_exitance(sol, np.repeat(ue, n_rays), uv[nc:].reshape(-1, 2)).reshape(-1, n_rays)
    if BQ is None:
        BQ = np.ones((len(uniq), n_rays))
    # sample points lying behind the input surface their patch stands for (a remeshed chord of a
    # ball lies inside the ball: its light leaves through the input surface) are lifted along
    # the normal onto it, so that it cannot shadow them -- at every angle, as a planar patch's
    # points lie on their input; the weights use the unlifted points
    lift = np.zeros((len(uniq), n_rays))
    behind = DQ > 0 if DQ is not None else np.zeros(lift.shape, bool)
    if behind.any():
        # within twice the patch's largest distance probed on its lattice: a sensor walk's view
        # of the solution has no mesh, and a lift must not wander to an unrelated surface
        lift[behind] = input_ahead(sol.occluders, Q[behind], NQ[behind], 2.0 * DQ[behind])
    return Q, NQ, BQ, lift


#: Extra rounds of opening partly visible senders whose visibility's sampling error exceeds
#: :data:`VIS_TOL` of the point's indirect light (:func:`gather`).
VIS_DEEP = 4
VIS_TOL = 0.01
#: A sender all of whose rays are blocked is re-tested with more rays unless it is among a
#: point's faintest such senders whose light, each times ``1 / (m + 1)`` (what an opening could
#: hide between ``m`` rays, as the error estimate counts it), sums -- over all rounds of the
#: point's gather -- to at most this share of the point's visible light. Dirty props standing
#: close together (``bench/assets``, ``dirty_1e6``, 720 texel points): the re-tests were 65 % of
#: the rays, mostly of faint
#: senders; at 0.005 the points cast 43 % (4 rays) and 50 % (8 rays) fewer rays and moved by
#: 0.004 % of their total light on average (95th percentile 0.015 %, at most 0.4 %; their
#: indirect part 0.09 % lower). None: re-test every one.
RETEST_SHARE = 0.005


def _worth_retesting(z, pi, E, vis, H, n_rays, skipped):
    """The blocked senders ``z`` to re-test (:data:`RETEST_SHARE`): at each point all but its
    faintest ones whose ``E / (n_rays + 1)``, with what earlier rounds skipped (``skipped``
    (k,) [lux], updated), sum to at most the share of its visible light."""
    seen = H + np.bincount(pi, E * vis, len(skipped))
    b = E[z] / (n_rays + 1.0)
    order = np.lexsort((b, pi[z]))                  # by point, faintest first
    zs, bs = z[order], b[order]
    p = pi[zs]
    c = np.cumsum(bs)
    start = np.searchsorted(p, p, side="left")
    before = np.concatenate([[0.0], c])[start]
    skip = skipped[p] + (c - before) <= RETEST_SHARE * seen[p]
    skipped += np.bincount(p[skip], bs[skip], len(skipped))
    return np.sort(zs[~skip])


def gather(sol, points: np.ndarray, normals: np.ndarray, theta: float = 0.3, n_rays: int = 8,
           vis_refine: int = 2, chunk: int = 256, return_error: bool = False,
           compiled: bool | None = None):
    """Indirect illuminance [lux] at ``points`` (k, 3) [m] with unit ``normals`` (k, 3).

    ``theta``: opening ratio (of what is traced as one sender; form factors are resolved finer,
    :data:`FF_THETA`); ``n_rays``: shadow rays per sender (1, 2, 4, 8 or 16; a sender all of
    whose rays are blocked is re-tested with ``max(16, 4 n_rays)``, but for the faintest,
    :data:`RETEST_SHARE`); ``vis_refine``: how many
    times partly visible senders are opened and traced again. ``chunk``: points per batch.
    ``compiled``: run the compiled inner loops (True) or the numpy ones (False); default by the
    number of points (:func:`kernels_for`), so that one gather split in parts (Dask) can keep
    the whole's choice.
    The solution's small openings (``sol.apertures``) are integrated over their area
    (:mod:`.apertures`).

    With ``return_error`` also the gather's own error estimate per point [lux] (its sampling,
    not the solution's): the root sum of squares of the partly visible senders' visibility
    standard errors ``E sqrt(v (1 - v) / m)`` and of the apertures' sampling errors, plus the
    light of the wholly blocked senders not re-tested (:data:`RETEST_SHARE`) times ``1 / (m +
    1)`` -- their visible part may hide between the ``m`` rays --, or, where the input has small
    openings the gather does not integrate (``sol.unseen_openings``), that of every wholly
    blocked sender.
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
    retest = min(m for m in STRATA if m >= max(16, 4 * n_rays))
    out = np.zeros(len(x_all))
    err_out = np.zeros(len(x_all))
    unseen = getattr(sol, "unseen_openings", 0) > 0
    kern = kernels_for(len(x_all) if compiled is None else COMPILED_POINTS * bool(compiled))
    for s in range(0, len(x_all), chunk):
        x = x_all[s:s + chunk]
        n = n_all[s:s + chunk]
        pi = np.arange(len(x))
        code = np.full(len(x), root_code(tree), np.int64)
        H = np.zeros(len(x))
        var = np.zeros(len(x))
        hidden = np.zeros(len(x))
        skipped = np.zeros(len(x))                  # blocked light left un-re-tested [lux]
        for rnd in range(vis_refine + VIS_DEEP + 1):
            pi, code = traverse(sol, x, n, pi, code, theta, kern)
            if not len(pi):
                break
            E = irradiance(sol, x, n, pi, code, kern)
            live = E > 0
            pi, code, E = pi[live], code[live], E[live]
            vis = np.ones(len(pi))
            m_ray = np.full(len(pi), n_rays)
            if sol.occluders is not None and len(pi):
                vis = visibility(sol, x, n, pi, code, n_rays, True, kern)
                # all rays blocked is the least certain verdict (a sender half hidden behind a
                # block can hide its visible half from a few rays): re-test with more rays
                z = np.flatnonzero(vis <= 0)
                if len(z) and RETEST_SHARE is not None:
                    z = _worth_retesting(z, pi, E, vis, H, n_rays, skipped)
                if len(z):
                    vis[z] = visibility(sol, x, n, pi[z], code[z], retest, True, kern)
                    m_ray[z] = retest
            # weighted visibilities may exceed 1 by rounding: their binomial variance is >= 0
            spread = np.clip(vis * (1 - vis), 0.0, None)
            openable = (code < 0) | (sol.elements.child[np.maximum(code, 0)] >= 0)
            total = H + np.bincount(pi, E * vis, len(x))
            # a leaf cannot be opened: where its visible share's sampling error matters to the
            # point (a coarse leaf seen through a small opening: 1 of 8 rays is 2x the light),
            # trace it with the most rays instead
            fine = np.flatnonzero((vis > 0) & (vis < 1) & ~openable
                                  & (E * np.sqrt(spread / n_rays)
                                     > VIS_TOL * total[pi]))
            if len(fine):
                vis[fine] = visibility(sol, x, n, pi[fine], code[fine], max(STRATA), True,
                                       kern)
                m_ray[fine] = max(STRATA)
            partly = (vis > 0) & (vis < 1) & openable
            if rnd >= vis_refine:
                # past the fixed rounds, open on only where the visible share's sampling error
                # still matters to the point: light through a small opening is a few partly
                # visible senders carrying all of it (an integrating sphere's 5 cm port seen
                # from outside: 19 % mean error with two rounds)
                spread = np.clip(vis * (1 - vis), 0.0, None)
                sd = E * np.sqrt(spread / n_rays)
                partly &= (sd > VIS_TOL * total[pi]) & (rnd < vis_refine + VIS_DEEP)
            redo = partly
            H += np.bincount(pi[~redo], (E * vis)[~redo], len(x))
            if return_error:
                d = ~redo
                var += np.bincount(pi[d], E[d] ** 2 * np.clip(vis[d] * (1 - vis[d]), 0.0, None) / m_ray[d], len(x))
                if unseen:
                    b = d & (vis <= 0)
                    hidden += np.bincount(pi[b], E[b] / (m_ray[b] + 1.0), len(x))
            pi, code = open_senders(sol, pi[redo], code[redo])
        if getattr(sol, "apertures", None) is not None:
            from .apertures import aperture_light

            ea, se = aperture_light(sol, x, n, H)
            H += ea
            var += se ** 2
        out[s:s + chunk] = H
        # blocked senders not re-tested may hide light (each E / (m + 1), as ``hidden`` counts
        # every blocked sender where the input has openings the gather does not integrate)
        err_out[s:s + chunk] = np.sqrt(var) + (hidden if unseen else skipped)
    return (out, err_out) if return_error else out

