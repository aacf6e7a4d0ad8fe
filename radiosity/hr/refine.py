"""Refinement: which links and elements to refine for an error estimate, and the splits.

Per round the largest errors of :class:`~.error_estimate.ErrorEstimate` are refined until what
is left is half the target (:meth:`Refiner.plan`):

* a wholly blocked link is *re-tested* with four times its rays, never split (:mod:`.oracle`);
  so is a partly visible one whose error is mostly its visible fraction's uncertainty, up to
  :data:`PARTIAL_RAYS`;
* a cluster link opens its sender (the node's two children);
* an element link splits the larger of its two refinable elements -- the sender where the
  sender-spread term dominates (a split receiver's children keep its F and dB);
* a leaf whose direct light the element rule does not resolve is split.

Element size floors (:meth:`Refiner.refinable`: ``max_level`` levels below a root patch, radius
above ``2 min_radius``) and the corner floor (:meth:`Refiner.floored`) bound the hierarchy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .elements import Elements
from .oracle import CONFIRM_RAYS, select_largest
from .sender import code_node, tree_code

__all__ = ["Refiner", "Refinement", "warm_start", "PARTIAL_RAYS", "GAP_GAIN"]

#: Gap refinement (:mod:`.gaps`) stops splitting once the elements doubled without the gap
#: estimate's refinable part falling by :data:`GAP_GAIN` (judged per doubling, so that its
#: ups and downs in the first rounds do not stop it); re-tests go on. A 2 mm gap's estimate
#: fell 0.159 -> 0.153 while the elements grew 40 k -> 133 k, and the next round took them
#: to 246 k for 0.129.
GAP_GAIN = 0.25

#: Two elements *touch* (the corner floor, :meth:`Refiner.floored`, applies) when their
#: :func:`separation` is at most this share of the sum of their radii.
TOUCH = 0.01

#: Rays a partly visible link whose error is mostly visibility uncertainty is re-tested up to
#: (x4 each time it is picked) before it is split.
PARTIAL_RAYS = 64


@dataclass
class Refinement:
    """What one round refines: link ids (into the current :class:`~.links.LinkSet`) to
    ``retest`` with more rays, cluster links whose sender is opened (``open_clusters``), element
    links split at the receiver (``split_receiver``) or at the sender (``split_sender``), and
    leaf element ids split for their direct light (``split_leaves``)."""

    retest: np.ndarray
    open_clusters: np.ndarray
    split_receiver: np.ndarray
    split_sender: np.ndarray
    split_leaves: np.ndarray

    @property
    def replaced(self) -> np.ndarray:
        """The links that the new (finer) links replace."""
        return np.concatenate([self.open_clusters, self.split_receiver, self.split_sender])


def separation(elem: Elements, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k,) [m] how far apart elements ``a`` and ``b`` (k,) lie: the smaller of the nearest
    distance of ``a``'s vertices to ``b``'s plane and of ``b``'s vertices to ``a``'s plane.
    0 where they share an edge or a vertex, or one stands on the other (a crease, a
    T-junction: the kernel's 1/r singularity); the gap's width for facing plates."""
    def to_plane(p, q):
        return np.abs(np.einsum("kvc,kc->kv", elem.verts[p] - elem.centroid[q][:, None],
                                elem.normal[q])).min(1)

    return np.minimum(to_plane(a, b), to_plane(b, a))


class Refiner:
    """Refinement limits and choices on ``elements`` for a relative ``error_target``.

    ``max_level`` levels below a root patch and a smallest radius ``min_radius`` [m]; at most
    ``max_links`` links (memory, :mod:`radiosity.memory`).
    """

    def __init__(self, elements: Elements, error_target: float, max_level: int,
                 min_radius: float, max_links: int, refine_gaps: bool = False):
        self.elements = elements
        #: refine for the gap estimate too (:mod:`.gaps`; else it is only reported)
        self.refine_gaps = bool(refine_gaps)
        self.error_target = float(error_target)
        self.max_level = int(max_level)
        self.min_radius = float(min_radius)
        self.max_links = int(max_links)
        #: whether the gap estimate still splits (False once splitting stopped paying,
        #: :data:`GAP_GAIN`); its re-tests go on
        self.gap_splits = True
        self._gap_last: tuple[int, float] | None = None
        # corner floor: near-field element pairs (a shared edge's 1/r singularity) below this
        # area are not refined further. A strip of width h along the creases holds a share
        # ~ h P / A of the area (P crease length ~ 2 A / sqrt(A / 6) for a box); its light is
        # then known to O(1), so h = error_target sqrt(A / 6) / 4 keeps what the floor leaves
        # unresolved to about a quarter of the target.
        h_floor = 0.25 * error_target * float(np.sqrt(elements.area[: elements.n_roots].sum()
                                                      / 6.0))
        #: [m^2] near-field element links with both elements smaller are not refined
        self.corner_area = h_floor * h_floor * np.sqrt(3.0) / 4.0

    def refinable(self, ids: np.ndarray) -> np.ndarray:
        """Bool per element: above the level and size floors."""
        elem = self.elements
        return (elem.level[ids] < self.max_level) & (elem.radius[ids] > 2 * self.min_radius)

    def floored(self, recv: np.ndarray, send: np.ndarray) -> np.ndarray:
        """Element links whose two elements are adjacent (near field) and both tinier than
        :attr:`corner_area`: refining them only chases the edge singularity."""
        elem = self.elements
        out = np.zeros(len(recv), bool)
        ie = np.flatnonzero(send >= 0)
        if len(ie):
            r, s_ = recv[ie], send[ie]
            d = np.linalg.norm(elem.centroid[r] - elem.centroid[s_], axis=1)
            near = d < 2.0 * (elem.radius[r] + elem.radius[s_])
            small = np.maximum(elem.area[r], elem.area[s_]) < self.corner_area
            cand = np.flatnonzero(near & small)
            # only where the two touch: across a gap the kernel is bounded (1 / (pi d^2)) and
            # refining converges once the elements are no larger than the gap -- floored, a
            # 2 mm gap's facing links stopped at 14 mm edges (7x the gap)
            touch = separation(elem, r[cand], s_[cand]) <= TOUCH * (
                elem.radius[r[cand]] + elem.radius[s_[cand]])
            out[ie[cand[touch]]] = True
        return out

    def refine_direct(self, direct, rounds: int) -> None:
        """Split the leaves whose direct light (:class:`~.direct_light.DirectLight` ``direct``)
        the element rule does not resolve, up to ``rounds`` times, until the direct-light error
        ``sum rho A dEd / 2`` is a tenth of the target of the reflected direct flux."""
        elem = self.elements
        for _ in range(rounds):
            lv = elem.leaves()
            Ed, dEd = direct.Ed, direct.dEd
            err = elem.rho[lv] * elem.area[lv] * dEd[lv] * 0.5
            total = float((elem.rho[lv] * elem.area[lv] * Ed[lv]).sum())
            ok = self.refinable(lv)
            sel = select_largest(np.where(ok, err, 0.0),
                                 err.sum() - 0.1 * self.error_target * total)
            sel = sel[err[sel] > 0]
            if len(sel) == 0:
                break
            kids = elem.subdivide(lv[sel]).reshape(-1)
            direct.evaluate(kids)

    def plan(self, links, errors, leaves: np.ndarray) -> Refinement | str:
        """The :class:`Refinement` of the fewest largest errors of ``errors`` (an
        :class:`~.error_estimate.ErrorEstimate` of ``links`` and the current ``leaves``) that
        bring the estimate down to half the target, or the reason nothing can be refined."""
        is_cl = links.send < 0
        sidx = np.where(is_cl, 0, links.send)
        r_ok = self.refinable(links.recv)
        s_ok = np.where(is_cl, True, self.refinable(sidx))
        parts = errors.link_parts
        # a wholly blocked link is re-tested with more rays, never split (oracle doc); so is a
        # partly visible one whose error is mostly its visible fraction's uncertainty, up to
        # PARTIAL_RAYS: its rays cost far less than the links (form factors) and elements
        # (direct light) a split adds, and a split leaves each child the same uncertainty
        # (the Teapot: half the estimate, falling ~links^-0.2 by splitting)
        pv = parts["visibility"]
        gap = errors.gap if self.refine_gaps else None
        if gap is not None and not gap.estimate > 0:
            # no gap (none in the scene, or none left): nothing of it applies, not even the
            # cap on a round's splits
            gap = None
        if gap is not None:
            self._gap_progress(gap)
        # a link whose light varies over a close-facing receiver more than it is uncertain
        # splits the receiver; an all-clear one from beyond the facing surface is re-tested
        # (module gaps)
        by_r = (r_ok & gap.split_receiver if gap is not None and self.gap_splits
                else np.zeros(len(links), bool))
        partial = ((links.vis > 0) & (links.vis < 1) & (links.nray < PARTIAL_RAYS)
                   & (pv > parts["sender"] + parts["form_factor"]) & ~by_r)
        retest = ((links.vis <= 0) & (links.nray < CONFIRM_RAYS)) | partial
        if gap is not None:
            retest |= gap.suspect
        can = retest | ((links.vis > 0) & (is_cl | r_ok | s_ok))
        can &= ~self.floored(links.recv, links.send)
        d_ok = self.refinable(leaves)
        cand_err = np.concatenate([np.where(can, errors.link, 0.0),
                                   np.where(d_ok, errors.direct, 0.0)])
        # the residual is not refined away but iterated away (the solver tightens its solve)
        excess = errors.total - errors.residual - 0.5 * self.error_target * errors.norm
        sel = (select_largest(cand_err, excess) if errors.flux_relative > self.error_target
               else np.zeros(0, np.int64))
        # each selection's share of its own estimate ranks it against the other's
        key = cand_err / max(errors.total, 1e-300)
        if gap is not None and gap.refinable > 0.5 * self.error_target:
            g_can = can if self.gap_splits else can & retest
            g_err = np.concatenate([np.where(g_can, gap.link, 0.0),
                                    np.where(d_ok & self.gap_splits, gap.leaf, 0.0)])
            g_sel = select_largest(g_err, gap.refinable - 0.5 * self.error_target)
            # (all of them when the excess cannot be reached: only those with an error)
            sel = np.union1d(sel, g_sel[g_err[g_sel] > 0])
            key = np.maximum(key, g_err / (gap.estimate - gap.hidden))
        sel = sel[key[sel] > 0]
        if gap is not None and self.gap_splits:
            # a gap's splits at most double the elements a round, so that the doubling test
            # (GAP_GAIN) stops them before one round multiplies them (2 mm: 47 k -> 246 k)
            cap = max(256, self.elements.n // 4)
            split = sel[(sel >= len(links)) | ~retest[np.minimum(sel, len(links) - 1)]]
            if len(split) > cap:
                drop = split[np.argsort(-key[split], kind="stable")[cap:]]
                sel = np.setdiff1d(sel, drop)
        # the link cap holds within the round too: a refined link becomes up to 4, so refine
        # the largest errors the room left allows
        room = (self.max_links - len(links)) // 4
        if len(sel) > room:
            if room <= 0:
                return f"link budget ({self.max_links}) exhausted"
            sel = sel[np.argsort(-key[sel], kind="stable")[:room]]
        if len(sel) == 0:
            if errors.gap is not None and errors.gap.estimate > self.error_target:
                why = (" (refine_gaps off)" if not self.refine_gaps else "" if self.gap_splits
                       else " (splitting them stopped paying)")
                return f"thin gaps unresolved: their relative error {errors.gap.estimate:.3g}" + why
            return "nothing left to refine (element size floors)"
        sel_l = sel[sel < len(links)]
        sel_d = leaves[sel[sel >= len(links)] - len(links)]
        sel_t = sel_l[retest[sel_l]]
        sel_l = sel_l[~retest[sel_l]]
        by_recv = sel_l[by_r[sel_l]]
        sel_l = sel_l[~by_r[sel_l]]
        ell = sel_l[~is_cl[sel_l]]
        rr, ss = links.recv[ell], links.send[ell]
        # the sender term falls only by splitting the sender (a split receiver's children keep
        # its F and dB): split the sender where that term dominates
        by_s = parts["sender"][ell] > parts["form_factor"][ell] + pv[ell]
        split_r = r_ok[ell] & (~s_ok[ell] | ((self.elements.area[rr] >= self.elements.area[ss])
                                             & ~by_s))
        return Refinement(retest=sel_t, open_clusters=sel_l[is_cl[sel_l]],
                          split_receiver=np.concatenate([by_recv, ell[split_r]]),
                          split_sender=ell[~split_r],
                          split_leaves=sel_d)

    def _gap_progress(self, gap) -> None:
        """Stop the gap's splits once they stopped paying (:data:`GAP_GAIN`)."""
        n, g = self.elements.n, gap.refinable
        if self._gap_last is None:
            self._gap_last = (n, g)
            return
        n0, g0 = self._gap_last
        if g >= g0:
            # judged from the estimate's last high: while coarse receivers split, their spread
            # first shows (a 2 cm gap's estimate rose for four rounds)
            self._gap_last = (n, g)
        elif self.gap_splits and n >= 2 * n0:
            if g > (1.0 - GAP_GAIN) * g0:
                self.gap_splits = False
            self._gap_last = (n, g)

    def split(self, links, clusters, plan: Refinement):
        """Subdivide what ``plan`` says; returns the new links' ``(receivers, senders)``
        (sender codes, :mod:`.sender`) that replace ``plan.replaced``."""
        elem = self.elements
        new_r, new_s = [], []
        cl = plan.open_clusters
        if len(cl):
            node = code_node(links.send[cl])
            for kid in (clusters.left[node], clusters.right[node]):
                new_r.append(links.recv[cl])
                new_s.append(tree_code(clusters, kid))
        ids = plan.split_receiver
        if len(ids):
            rr, ss = links.recv[ids], links.send[ids]
            kids = elem.subdivide(rr)
            _, inv = np.unique(rr, return_inverse=True)
            new_r.append(kids[inv].reshape(-1))
            new_s.append(np.repeat(ss, 4))
        ids = plan.split_sender
        if len(ids):
            rr, ss = links.recv[ids], links.send[ids]
            kids = elem.subdivide(ss)
            _, inv = np.unique(ss, return_inverse=True)
            new_r.append(np.repeat(rr, 4))
            new_s.append(kids[inv].reshape(-1))
        if len(plan.split_leaves):
            elem.subdivide(plan.split_leaves)
        if not new_r:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(new_r), np.concatenate(new_s)


def warm_start(elements: Elements, leaves: np.ndarray, x: np.ndarray, n_before: int
               ) -> np.ndarray:
    """The leaves' start values after a split: every new leaf (id ``>= n_before``) takes the
    value ``x`` of its old leaf ancestor (``leaves``: the leaves before the split)."""
    old_val = np.zeros(elements.n)
    old_val[leaves] = x
    par = elements.parent
    for L in range(int(elements.level.max()) + 1):
        ids = np.flatnonzero(elements.level == L)
        newk = ids[ids >= n_before]
        if len(newk):
            old_val[newk] = old_val[par[newk]]
    return old_val[elements.leaves()]
