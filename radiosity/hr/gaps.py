"""Close-facing receivers: surfaces seen from nearer than their own size (thin gaps).

An element's exitance is one number over its area. Seen from a distance larger than its size
the final gather blurs it anyway; seen from nearer (the other plate of a 1 cm gap facing a
0.3 m patch), a point sees the exitance of the part of the element right in front of it -- and
in a gap that falls from the rim inward by orders of magnitude within a few gap widths, so the
element's mean is the rim's light and a deep point reads 10-50x too much (issue 10).

Nothing in the flux-weighted error bounds (:mod:`.oracle`) sees this: the light in a gap is a
tiny share of a room's reflected flux, and the variation of a *receiver's* irradiance over it
(from the rim's lit part to its dark inside) is no error of the link's mean. This module adds
both, only where an element is seen from nearer than its size:

* the **facing distance** ``d_f`` of an element: along its normal, from its centroid and its
  degree-2 points, the distance to the nearest surface facing back at it (normals within
  60 degrees of opposite); the element's *facing weight* ``w = clip(r / d_f - 1, 0, 1)`` is 1
  where its radius ``r`` is at least twice that distance and 0 once it is no larger (then the
  facing points blur it over more than its size, as everywhere in a room);
* the **receiver spread** of a link: how much the irradiance it delivers varies over the
  receiver -- the spread of the unoccluded point form factor over the receiver's three points
  plus ``2 F0 v (1 - v)`` for a partly visible one (the rays from the receiver's lit part
  pass, those from its shadowed part do not: the light through a gap's slit). Splitting the
  *receiver* reduces it; it vanishes where the irradiance is smooth;
* the **gap estimate**: over the close-facing elements, each link's error (the oracle's parts
  plus the receiver spread, with the receiver's own facing weight) *relative to its receiver's
  own illuminance*, area- and
  weight-averaged over the area of the close-facing root patches -- the mean relative error of
  the light on the surfaces of gaps, as a sensor or a texel there would read it. The
  illuminance is floored at :data:`FLOOR` of the largest root patch's, the point-by-point
  accuracy threshold of issue 10.

The solver reports the larger of its flux-weighted estimate and this one and refines the
largest relative errors of both. Bounded: an element stops counting once its radius reaches its
facing distance, and a receiver stops splitting where its irradiance is smooth; on a room with
no surface facing another closer than its patches' size nothing changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .formfactor import QUAD_BARY, point_triangle
from .oracle import CONFIRM_RAYS

__all__ = ["facing_distance", "facing_weight", "receiver_spread", "geometric_spread",
           "GapErrors", "GapEstimate", "FLOOR", "GAP_CONFIRM_RAYS", "GAP_LINK_RAYS"]

#: Illuminance floor of the relative errors, as a fraction of the largest root patch's mean
#: illuminance (issue 10 counts points whose reference is at least 1e-3 of the maximum).
FLOOR = 1e-3

#: Surfaces in contact are no gap: a facing surface nearer than this share of the scene's
#: diagonal (the solver's default smallest element radius) is not counted (a pot standing on
#: a floor: its bottom and the floor under it, sealed and dark, took a draft solve 6 -> 460 s
#: of refinement for their relative error against a floored illuminance).
CONTACT = 1e-4

#: Rays a link into a close-facing receiver from beyond the surface facing it gets before it is
#: believed wholly blocked (:meth:`GapErrors.confirm`), instead of :data:`~.oracle.CONFIRM_RAYS`:
#: such a receiver sees its sender only through the gap's opening, from a strip along it. A
#: 1 cm gap's links dropped after 256 rays, re-traced with 4096: a quarter of them visible,
#: carrying a fifth of the ``F0 B / 257`` counted for them (the rim and its facing strip).
GAP_CONFIRM_RAYS = 1024

#: Rays of every new link into a close-facing receiver from beyond the surface facing it
#: (:meth:`GapErrors.from_beyond`), instead of the solver's few: such a link sees its sender
#: only through the gap's opening, partly, and few rays read it high -- the few-ray estimate is
#: a ratio (kernel-weighted visible share) whose bias is large at grazing angles, and of its
#: outcomes the partly visible and the blocked ones are re-tested while an all-clear one is
#: kept. A 5 cm gap's leaf 25 cm deep got 0.79 lux from beyond where the final gather finds
#: 0.53: ten links at 4 rays read all clear that 256 rays find 30-60 % visible (the mean of 64
#: fresh 4-ray estimates: 0.47-0.70); traced with these rays from the start, each link is
#: estimated once whatever its outcome.
GAP_LINK_RAYS = CONFIRM_RAYS

_PTS = np.concatenate([[[1 / 3, 1 / 3, 1 / 3]], QUAD_BARY])      # centroid + degree-2 points


def facing_distance(elem, ids: np.ndarray, occluders, contact: float = 0.0) -> np.ndarray:
    """(len(ids),) [m] distance from elements ``ids`` along their normals to the nearest surface
    facing back at them (module doc), the smallest over the centroid and three degree-2 points;
    inf when none lies within twice the element's radius (or there are no occluders), and
    where one of its points lies in contact with it (no farther than ``contact`` [m],
    :data:`CONTACT`): sealed, dark, no gap."""
    ids = np.asarray(ids, np.int64)
    out = np.full(len(ids), np.inf)
    if len(ids) == 0 or occluders is None:
        return out
    m = len(_PTS)
    p = np.einsum("qj,kjc->kqc", _PTS, elem.verts[ids]).reshape(-1, 3)
    n = np.repeat(elem.normal[ids], m, axis=0)
    reach = np.repeat(2.0 * elem.radius[ids], m)
    hit = occluders.intersect(p, n, reach, origin_normals=n, full=True)
    back = np.isfinite(hit.t) & (np.einsum("ij,ij->i", hit.normal, n) < -0.5)
    t = np.where(back, hit.t, np.inf).reshape(-1, m)
    # an element one of whose points touches the surface facing it stands in contact (its
    # other points, a remeshed chord's width away, face it at a fraction of a millimetre)
    touching = (t <= contact).any(axis=1)
    return np.where(touching, np.inf, t.min(axis=1))


def facing_weight(radius: np.ndarray, d_f: np.ndarray) -> np.ndarray:
    """``clip(r / d_f - 1, 0, 1)``: 1 for an element at least twice its facing distance across,
    0 once it is no larger than it (module doc)."""
    with np.errstate(divide="ignore"):
        q = np.where(np.isfinite(d_f), radius / np.maximum(d_f, 1e-300), 0.0)
    return np.clip(q - 1.0, 0.0, 1.0)


def _cluster_point(tree, node, x, n):
    d = tree.centroid[node] - x
    r2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    w = d / np.sqrt(r2)[:, None]
    cr = np.maximum(0.0, np.einsum("ij,ij->i", n, w))
    return cr * tree.projected_area(node, -w) / (np.pi * r2)


def receiver_spread(elem, tree, recv, send, F0, vis, geo=None) -> np.ndarray:
    """(L,) spread over the receiver of the irradiance per unit sender exitance a link delivers
    (module doc): ``vis * mean_q |f_q - mean f| + 2 F0 v (1 - v)`` over the receiver's
    degree-2 points ``q`` (a cluster sender's ``f_q`` from its centroid and projected area,
    scaled to the link's ``F0``). ``geo``: the links' geometric part ``mean_q |f_q - mean f|``
    if known (:func:`geometric_spread`)."""
    if geo is None:
        geo = geometric_spread(elem, tree, recv, send, F0)
    # the mean absolute deviation of a visibility that is 1 on a share v of the receiver and 0
    # elsewhere (as the geometric part: a mean absolute deviation, never more than twice the
    # mean); its standard deviation sqrt(v (1 - v)) is 1/(2 sqrt v) times that, and split the
    # dim inside of a 2 mm gap, seen through its slit at v ~ 1/64, down to the element floor
    return vis * geo + 2.0 * F0 * np.clip(vis * (1 - vis), 0.0, None)


def geometric_spread(elem, tree, recv, send, F0) -> np.ndarray:
    """(L,) ``mean_q |f_q - mean f|`` of :func:`receiver_spread`: the unoccluded point form
    factor's spread over each link's receiver (it depends on the link's geometry only)."""
    L = len(recv)
    out = np.zeros(L)
    if L == 0:
        return out
    X = elem.quad_points(recv)
    n = elem.normal[recv]
    f = np.zeros((L, 3))
    ie = np.flatnonzero(send >= 0)
    if len(ie):
        tri = elem.verts[send[ie]]
        f[ie] = np.stack([point_triangle(X[ie, q], n[ie], tri) for q in range(3)], 1)
    ic = np.flatnonzero(send < 0)
    if len(ic):
        node = -1 - send[ic]
        fc = np.stack([_cluster_point(tree, node, X[ic, q], n[ic]) for q in range(3)], 1)
        mc = fc.mean(1, keepdims=True)
        f[ic] = np.where(mc > 0, fc / np.where(mc > 0, mc, 1.0), 1.0) * F0[ic, None]
    return np.abs(f - f.mean(1, keepdims=True)).mean(1)


@dataclass
class GapEstimate:
    """The gap estimate of one round (module doc): ``estimate`` the mean relative error over
    the close-facing area; ``link`` (links,) and ``leaf`` (leaves,) the refinable shares of it of
    each link and of each leaf's direct light (with ``hidden`` they add up to
    ``estimate``); ``split_receiver``
    (links,) the links whose receiver spread dominates their error (refined by splitting the
    receiver); ``suspect`` (links,) all-clear links from beyond the facing surface (re-tested)."""

    estimate: float
    link: np.ndarray
    leaf: np.ndarray
    split_receiver: np.ndarray
    suspect: np.ndarray
    #: the part of ``estimate`` from links dropped as wholly blocked (:meth:`GapErrors.dropped`),
    #: which no refinement of the remaining links reduces either
    hidden: float = 0.0

    @property
    def refinable(self) -> float:
        """The part of ``estimate`` that refinement reduces (without ``hidden``)."""
        return self.estimate - self.hidden


class GapErrors:
    """Facing distances of the elements (kept up to date as they split) and the gap estimate."""

    def __init__(self, elem, occluders, input_occluders=None):
        self.occluders = occluders
        k = elem.n_roots
        #: [m] facing surfaces no farther are in contact (:data:`CONTACT`)
        self.contact = CONTACT * float(np.linalg.norm(np.ptp(elem.verts[:k].reshape(-1, 3),
                                                              axis=0))) if k else 0.0
        self.d_f = facing_distance(elem, np.arange(elem.n), occluders, self.contact)
        #: (n_elem,) [m] the facing distance :meth:`_beyond` measures "beyond" by: an
        #: element's own, else (its probes reach only twice its radius) its parent's -- a leaf
        #: 2 cm across deep in a 5 cm gap finds no facing surface and read every sender as
        #: inside the gap, so its links from the room were traced with 4 rays and kept when
        #: all clear (25 cm deep: 0.79 lux from beyond where the final gather finds 0.53)
        self.d_beyond = self.d_f.copy()
        self._inherit(elem, np.arange(elem.n))
        #: bool per root patch: a gap of the input too (``input_occluders``, the exact
        #: surfaces, confirm it), not only of the solver mesh -- a remeshed chord across a
        #: pot's base faced the floor 2 mm off where the input stands on it, and its refinement
        #: for a gap that is not there doubled a draft solve
        self.in_input = np.ones(k, bool)
        if input_occluders is not None and input_occluders is not occluders and k:
            cand = np.flatnonzero(np.isfinite(self.d_f[:k]))
            d_in = facing_distance(elem, cand, input_occluders, self.contact)
            self.in_input[cand] = np.isfinite(d_in)
        w0 = facing_weight(elem.radius[:k], self.d_f[:k]) * self.in_input
        #: bool per root patch: seen from nearer than its size (facing weight > 0)
        self.close_roots = w0 > 0
        #: bool per root patch: facing a surface of the solver mesh nearer than its size, in
        #: contact or not, confirmed by the input or not (what the enclosure test leaves out)
        self.facing_roots = self.close_roots.copy()
        if k:
            raw = facing_distance(elem, np.arange(k), occluders)
            self.facing_roots |= facing_weight(elem.radius[:k], raw) > 0
        #: area [m^2] of the close-facing root patches: the gap estimate's denominator
        self.area = float((elem.area[:k] * w0).sum())
        # geometric spreads of the links into close-facing receivers, by link key (sorted):
        # a link's geometry never changes, and recomputing them every round was half the time
        # of a gap-refining solve
        self._keys = np.zeros(0, np.int64)
        self._geo = np.zeros(0)
        #: (n_elem,) [lux] light the links dropped as wholly blocked may still have brought
        #: each close-facing receiver (:meth:`dropped`)
        self.hidden = np.zeros(elem.n)

    @property
    def active(self) -> bool:
        return self.area > 0

    def weight(self, elem) -> np.ndarray:
        """(n_elem,) facing weights, the facing distances of new elements found first."""
        if len(self.d_f) < elem.n:
            new = np.arange(len(self.d_f), elem.n)
            d_new = facing_distance(elem, new, self.occluders, self.contact)
            self.d_f = np.concatenate([self.d_f, d_new])
            self.d_beyond = np.concatenate([self.d_beyond, d_new])
            self._inherit(elem, new)
        return facing_weight(elem.radius, self.d_f[: elem.n]) * self.in_input[elem.root]

    def errors(self, elem, tree, links, parts: dict, Bs: np.ndarray, E_elem: np.ndarray,
               leaves: np.ndarray, e_dir_leaf: np.ndarray):
        """The gap estimate and its candidates.

        ``parts`` the oracle's per-link errors [lm] (unweighted), ``Bs`` (L,) the senders' mean
        exitance, ``E_elem`` (n_elem,) each element's mean total illuminance [lux],
        ``e_dir_leaf`` (leaves,) the leaves' direct-light errors [lm].
        Returns a :class:`GapEstimate` (per receiver the link errors combine as a root sum of
        squares, as the oracle's).
        """
        L = len(links)
        w = self.weight(elem)
        if not self.active or L == 0:
            return GapEstimate(0.0, np.zeros(L), np.zeros(len(leaves)), np.zeros(L, bool),
                               np.zeros(L, bool))
        k = elem.n_roots
        floor = FLOOR * float(E_elem[:k].max()) if k else 0.0
        # a receiver counts with its root patch's weight (it is in a gap however small it
        # became: its mean is what the other side sees, blurred with its neighbours which
        # share its errors); its spread with its own (blurred away once it is no larger than
        # its facing distance)
        w_in = w[elem.root]
        on = np.flatnonzero(w_in[links.recv] > 0)
        recv_part = np.zeros(L)
        if len(on):
            r = links.recv[on]
            geo = self._geometric(elem, tree, r, links.send[on], links.F0[on])
            spread = receiver_spread(elem, tree, r, links.send[on], links.F0[on], links.vis[on],
                                     geo=geo)
            recv_part[on] = elem.rho[r] * elem.area[r] * Bs[on] * spread
        # light from beyond the facing surface reaches a close-facing receiver only through the
        # gap's opening: a link whose few rays all passed may have found only the opening
        # (a deep point in a 1 cm gap sees a wall through the slit: v ~ 0.2, all four rays
        # clear one draw in ten) -- uncertain as an all-blocked link until re-tested
        clear = np.zeros(L, bool)
        if len(on):
            sus = (links.vis[on] >= 1) & (links.nray[on] < CONFIRM_RAYS)
            clear[on] = sus & self._beyond(elem, tree, r, links.send[on])
        vis_part = parts["visibility"] + np.where(
            clear, elem.rho[links.recv] * elem.area[links.recv] * Bs * links.F0
            / (links.nray + 1.0), 0.0)
        mean_part = parts["form_factor"] + vis_part + parts["sender"]
        # the spread counts with the receiver's own facing weight: the facing points blur a
        # receiver no larger than its facing distance over more than its size, so what it
        # still spreads reaches no sensor (counted in full, the 5 cm gap's estimate read
        # 9.5 % for 2.2 % point by point, two thirds of it such spreads)
        wl = w[links.recv]
        e = mean_part + recv_part * wl
        # each receiver's root-sum-square error, shared among its links by e^2 / rss
        e2 = np.bincount(links.recv, e * e, minlength=elem.n)
        rss = np.sqrt(e2)[links.recv]
        share = np.where(rss > 0, e * e / np.where(rss > 0, rss, 1.0), 0.0)
        ref = elem.rho * elem.area * np.maximum(E_elem, floor)
        rel = np.where(ref > 0, elem.area * w_in / np.where(ref > 0, ref, 1.0), 0.0) / self.area
        link_share = share * rel[links.recv]
        leaf_share = e_dir_leaf * rel[leaves]
        hid = np.zeros(elem.n)
        hid[: min(len(self.hidden), elem.n)] = self.hidden[: elem.n]
        hidden_part = float((elem.rho * elem.area * hid * rel).sum())
        est = float(link_share.sum() + leaf_share.sum()) + hidden_part
        split_r = (recv_part * wl > mean_part) & (wl > 0)
        return GapEstimate(est, link_share, leaf_share, split_r & ~clear, clear, hidden_part)

    def dropped(self, elem, tree, links, ids: np.ndarray, B_s: np.ndarray) -> None:
        """Record links ``ids`` (senders' mean exitance ``B_s`` [lm/m^2]) as they are dropped,
        believed wholly blocked after :data:`~.oracle.CONFIRM_RAYS` rays: into a receiver
        larger than its facing distance from beyond the surface facing it, the light through
        the gap's opening may reach a strip of it no ray started in (a 2 mm gap's root patches
        see the room through ~1 % of their area: its links were dropped, and the rim got a
        third of its light; :meth:`confirm` first re-tests them with :data:`GAP_CONFIRM_RAYS`).
        Their possible light ``F0 B_s / (m + 1)`` [lux] counts in the gap estimate as
        :attr:`GapEstimate.hidden`, relative to the receiver's illuminance as the links'
        errors; not refined (re-finding them by splitting their receivers took a 2 mm gap
        900 s and 4 M links)."""
        if not self.active or len(ids) == 0:
            return
        w = self.weight(elem)
        r = links.recv[ids]
        on = np.flatnonzero(w[r] > 0)
        if len(on):
            on = on[self._beyond(elem, tree, r[on], links.send[ids[on]])]
        if len(self.hidden) < elem.n:
            self.hidden = np.concatenate([self.hidden, np.zeros(elem.n - len(self.hidden))])
        if len(on):
            i = ids[on]
            np.add.at(self.hidden, r[on], links.F0[i] * B_s[on] / (links.nray[i] + 1.0))

    def unconfirmed(self, elem, tree, links, ids: np.ndarray) -> np.ndarray:
        """The links among ``ids`` (believed wholly blocked after
        :data:`~.oracle.CONFIRM_RAYS` rays) that :meth:`confirm` re-tests first: into a
        close-facing receiver, from beyond the surface facing it, traced with fewer than
        :data:`GAP_CONFIRM_RAYS` rays."""
        ids = np.asarray(ids, np.int64)
        if not self.active or len(ids) == 0:
            return ids[:0]
        w = self.weight(elem)
        r = links.recv[ids]
        on = np.flatnonzero((w[elem.root[r]] > 0) & (links.nray[ids] < GAP_CONFIRM_RAYS))
        if len(on):
            on = on[self._beyond(elem, tree, r[on], links.send[ids[on]])]
        return ids[on]

    def confirm(self, elem, tree, links, ids: np.ndarray, visibility, occluders, rng) -> int:
        """Re-test links ``ids`` (:meth:`unconfirmed`) up to :data:`GAP_CONFIRM_RAYS` rays in
        passes of :data:`~.oracle.CONFIRM_RAYS` (``visibility``: the solver's link visibility);
        their visible fraction, ``F`` and ray count are updated in place, so those found visible
        carry their light and the rest are dropped with the tighter bound of :meth:`dropped`.
        Returns the rays cast."""
        ids = np.asarray(ids, np.int64)
        if len(ids) == 0:
            return 0
        m0 = links.nray[ids].astype(float)
        passes = max(1, GAP_CONFIRM_RAYS // CONFIRM_RAYS - 1)
        hits = links.vis[ids] * m0
        for _ in range(passes):
            hits = hits + CONFIRM_RAYS * visibility(elem, tree, links.recv[ids], links.send[ids],
                                                    occluders, CONFIRM_RAYS, rng)
        m = m0 + passes * CONFIRM_RAYS
        v = hits / m
        links.vis[ids] = v
        links.F[ids] = links.F0[ids] * v
        links.nray[ids] = m.astype(links.nray.dtype)
        return int(len(ids) * passes * CONFIRM_RAYS)

    def _inherit(self, elem, ids: np.ndarray) -> None:
        """:attr:`d_beyond` of elements ``ids`` whose own probes found no facing surface: their
        parent's (level by level, parents first, through any number of new generations)."""
        lost = ids[~np.isfinite(self.d_beyond[ids]) & (elem.parent[ids] >= 0)]
        for lv in np.unique(elem.level[lost]):
            k = lost[elem.level[lost] == lv]
            self.d_beyond[k] = self.d_beyond[elem.parent[k]]

    def from_beyond(self, elem, tree, recv, send) -> np.ndarray:
        """(L,) bool: links ``(recv, send)`` into a close-facing receiver (its root patch's
        facing weight > 0) from beyond the surface facing it -- traced with
        :data:`GAP_LINK_RAYS` rays (:meth:`~.solver.HierarchicalSolver._add_links`)."""
        recv = np.asarray(recv, np.int64)
        out = np.zeros(len(recv), bool)
        if not self.active or len(recv) == 0:
            return out
        w = self.weight(elem)
        on = np.flatnonzero(w[elem.root[recv]] > 0)
        if len(on):
            out[on] = self._beyond(elem, tree, recv[on], np.asarray(send)[on])
        return out

    def _geometric(self, elem, tree, recv, send, F0) -> np.ndarray:
        """:func:`geometric_spread` of links ``(recv, send)``, computed for new links only; the
        cache keeps the links of this call."""
        key = (recv.astype(np.int64) << 32) + (send.astype(np.int64) + (1 << 31))
        pos = np.searchsorted(self._keys, key)
        pos_c = np.minimum(pos, max(len(self._keys) - 1, 0))
        hit = (self._keys[pos_c] == key) if len(self._keys) else np.zeros(len(key), bool)
        geo = np.empty(len(key))
        geo[hit] = self._geo[pos_c[hit]]
        miss = np.flatnonzero(~hit)
        geo[miss] = geometric_spread(elem, tree, recv[miss], send[miss], F0[miss])
        order = np.argsort(key, kind="stable")
        self._keys, self._geo = key[order], geo[order]
        return geo

    def _beyond(self, elem, tree, recv, send) -> np.ndarray:
        """Whether each sender reaches farther along its receiver's normal than 1.5 times the
        receiver's facing distance (it lies beyond the surface facing the receiver)."""
        n = elem.normal[recv]
        h0 = np.einsum("ij,ij->i", elem.centroid[recv], n)
        far = np.zeros(len(recv))
        ie = np.flatnonzero(send >= 0)
        if len(ie):
            far[ie] = np.einsum("kvc,kc->kv", elem.verts[send[ie]], n[ie]).max(1)
        ic = np.flatnonzero(send < 0)
        if len(ic):
            node = -1 - send[ic]
            lo, hi = tree.lo[node], tree.hi[node]
            # the bounding box's farthest corner along n
            far[ic] = np.einsum("kc,kc->k", np.where(n[ic] > 0, hi, lo), n[ic])
        return far - h0 > 1.5 * self.d_beyond[recv]
