"""The solver's error estimate: misplaced reflected flux [lm] per link, per leaf and in the solve.

Three parts (:class:`ErrorEstimate`), all in lumens of *reflected* light put in the wrong place:

* ``link`` (per link): the oracle's bound (:func:`~radiosity.hr.oracle.link_error_parts`:
  form factor, visibility, sender non-uniformity), combined per receiver (:data:`COMBINE`);
* ``direct`` (per leaf): ``rho A dEd / 2`` of the direct light's quadrature, as it feeds the
  first bounce;
* ``residual``: what the linear solve leaves, ``sum A |b - (I - rho G) x|``.

What the estimate is relative to (``error_of``):

* ``"indirect"``: each part is amplified by ``1 / (1 - rho_eff)`` (transport errors recur at
  every bounce) and the relative estimate divides by the reflected indirect flux ``sum rho A H``:
  a flux-weighted relative error of the indirect light;
* ``"total"`` (:class:`Surfaces`, a lightmap of every surface): the area-weighted mean, over
  the surfaces, of the error of each point's *total* illuminance ``Ed + H`` relative to itself
  (direct light is exact per texel, so where indirect is 1 % of the light a 50 % indirect error
  is 0.5 % of the answer; a corner lit only indirectly still needs its indirect light to the
  target). Each part is weighted by what it does to that functional: read where it lands, and
  carried by every later bounce through an adjoint solve (Smits, Arvo & Salesin 1992), as the
  sensors' importance. An area-weighted mean alone lets a large lit floor swamp a small face
  that only reflected light reaches (a box's shadowed side read 7-8 % wrong under a 2 % target),
  so the same mean over the leaves lit *mostly indirectly* (``H >= Ed``; counted as at least
  :data:`SURFACE_FLOOR` of the whole) is estimated too, and the larger of the two is the
  estimate, its parts what the refinement splits;
* with sensors (:class:`Sensors`) every part is weighted by the importance of where it lands
  (:mod:`.importance`, an adjoint solve that carries every later bounce itself) and the estimate
  is a mean relative error over the sensors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .gaps import GapErrors, GapEstimate
from .importance import element_importance, sensor_weights
from .oracle import link_error_parts
from .sender import code_node

__all__ = ["ErrorEstimate", "Sensors", "Surfaces", "estimate_errors", "COMBINE", "ERROR_OF",
           "SURFACE_FLOOR", "surface_floor"]

#: What a relative error target can be relative to (module doc).
ERROR_OF = ("indirect", "total")
#: With ``error_of="total"`` a surface's total illuminance counts as at least this share of the
#: area-weighted mean (the sensors' floor): surfaces no light reaches do not dominate the mean.
SURFACE_FLOOR = 0.05

#: How the errors of the links into one receiver combine: "rss" (root sum of squares -- the
#: link errors are independent once the cluster transport is unbiased) or "sum" (a strict bound).
COMBINE = "rss"


@dataclass
class ErrorEstimate:
    """The error parts of one round [lm] and what they are relative to.

    ``norm`` is the reflected indirect flux ``sum rho A H`` [lm] (with sensors: the functional
    ``S``, the number of sensors that see indirect light; with ``error_of="total"`` the
    functional ``J`` [m^2] of :class:`Surfaces`; both with importance-weighted parts).
    ``link`` (links,) is each link's share of its receiver's combined error;
    ``link_parts`` the oracle's three terms per link (weighted like ``link``, before combining);
    ``direct`` (leaves,) the direct light's quadrature error; ``residual`` the linear solve's.
    """

    norm: float
    link: np.ndarray
    link_parts: dict = field(default_factory=dict)
    direct: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residual: float = 0.0
    #: the relative error on surfaces seen from nearer than their size (:mod:`.gaps`), or None
    gap: GapEstimate | None = None

    @property
    def total(self) -> float:
        """All parts [lm]: ``link.sum() + direct.sum() + residual``."""
        return float(self.link.sum() + self.direct.sum() + self.residual)

    @property
    def flux_relative(self) -> float:
        """The flux-weighted relative estimate ``total / norm`` (0 when dark)."""
        return self.total / self.norm if self.norm > 0 else 0.0

    @property
    def relative(self) -> float:
        """The relative error estimate the target is met by: the larger of
        :attr:`flux_relative` and the gap estimate."""
        g = self.gap.estimate if self.gap is not None else 0.0
        return max(self.flux_relative, g)

    def shares(self) -> dict:
        """The relative estimate by part: ``links`` (split into ``links_form_factor``,
        ``links_visibility``, ``links_sender`` in proportion to the oracle's terms),
        ``direct`` and ``residual``; ``links + direct + residual`` is :attr:`flux_relative`;
        ``gaps`` the gap estimate where the scene has gaps."""
        norm = self.norm
        rel = (lambda v: float(v) / norm) if norm > 0 else (lambda v: 0.0)
        e_link = self.link.sum()
        link_sum = float(sum(v.sum() for v in self.link_parts.values())) or 1.0
        return {"links": rel(e_link),
                **{f"links_{k}": rel(v.sum() / link_sum * e_link)
                   for k, v in self.link_parts.items()},
                "direct": rel(self.direct.sum()), "residual": rel(self.residual),
                **({"gaps": self.gap.estimate} if self.gap is not None else {})}


@dataclass
class Sensors:
    """Sensors that drive the refinement through their importance (:mod:`.importance`).

    ``points`` (s, 3) [m] and unit ``normals`` (s, 3); ``occluders``, ``deviation`` and
    ``apertures`` as the final gather's (the sensors stand on the input surfaces);
    ``cluster_pull`` the :func:`~.transport.cluster_pull_matrix` of the cluster tree;
    ``direct`` (s,) [lux] their direct illuminance, if known: the error that counts is then one
    of their total light (direct is exact).
    """

    points: np.ndarray
    normals: np.ndarray
    occluders: object
    cluster_pull: object
    deviation: np.ndarray | None = None
    apertures: object = None
    direct: np.ndarray | None = None

    def importance(self, elements, clusters, op, B_elem, B_node):
        """Importance density per element for the sensors.

        Returns ``(eta (n_elem,) [1/lm], y (leaves,), S)``: ``S`` is the functional's value (the
        number of sensors that see indirect light: each is weighted by ``1 / H_s``, its own
        indirect illuminance -- ``1 / (Ed_s + H_s)``, its total, with :attr:`direct` --
        floored at 5 % of the mean so that dark sensors do not dominate), so
        ``sum(e * eta) / S`` is a mean relative error over the sensors.
        """
        pts = self.points
        sensor, code, w = sensor_weights(elements, clusters, self.occluders, pts, self.normals,
                                         deviation=self.deviation, apertures=self.apertures)
        B = np.where(code >= 0, B_elem[np.maximum(code, 0)],
                     B_node[np.maximum(code_node(code), 0)])
        H_s = np.bincount(sensor, w * B, minlength=len(pts))
        E_s = H_s if self.direct is None else H_s + self.direct
        floor = 0.05 * float(E_s.mean()) if len(E_s) else 0.0
        if floor <= 0:
            return np.zeros(elements.n), np.zeros(len(op.rho)), 0.0
        scale = 1.0 / np.maximum(E_s, floor)
        eta, y = element_importance(op, self.cluster_pull, sensor, code, w, scale)
        return eta, y, float((scale * E_s).sum())


def surface_floor(sol) -> float:
    """[lux] The illuminance below which a surface's error counts against this instead of its
    own total (``error_of="total"``): :data:`SURFACE_FLOOR` of the area-weighted mean total
    illuminance of a :class:`~.solver.RadiositySolution`'s leaves (what the solve used)."""
    return _floor(sol.elements.area[sol.leaves], sol.Ed_leaf + sol.H_leaf)


def _floor(area: np.ndarray, E: np.ndarray) -> float:
    """[lux] :data:`SURFACE_FLOOR` of the ``area``-weighted mean of ``E`` (0 without area)."""
    A = float(area.sum())
    return SURFACE_FLOOR * (float((area * E).sum()) / A) if A > 0 else 0.0


@dataclass
class Surfaces:
    """The importance of every surface for the area-weighted mean relative error of its total
    illuminance (``error_of="total"``, module doc).

    The functional is ``J = sum_l A_l s_l (Ed_l + H_l)`` over the leaves, ``s_l = 1 /
    max(E_l, floor)`` (``floor``: :data:`SURFACE_FLOOR` of the area-weighted mean ``E``), so
    ``J`` is the area that sees light and an error ``dH_l`` of leaf ``l``'s indirect light
    changes it by ``A_l s_l dH_l`` where it lands plus, once reflected, ``y . dx`` with ``y``
    the adjoint ``(I - G^T diag(rho)) y = G^T (A s)`` (the transport ``G``: ``x -> H``).
    """

    rtol: float = 1e-3

    def importance(self, op, E_leaf: np.ndarray, mask: np.ndarray | None = None):
        """``(s_elem (n_elem,) [1/lux], eta (n_elem,) [1/lux], y (L,), J [m^2])``: each element's
        area-weighted mean of ``s`` (an error ``A_R dH_R`` read where it lands counts
        ``s_elem[R]`` of it), the density of the reflected importance (a reflected error ``e``
        [lm] counts ``e eta[R]``), the leaves' importance and the functional's value; with a
        boolean ``mask`` (L,) over the leaves, of the functional over those leaves only (the
        floor stays the one of every surface)."""
        area = op.area
        floor = _floor(area, E_leaf)
        n_elem = op.tree.pull_m.shape[0]
        if not floor > 0:
            return np.zeros(n_elem), np.zeros(n_elem), np.zeros(len(area)), 0.0
        s = 1.0 / np.maximum(E_leaf, floor)
        if mask is not None:
            s = np.where(mask, s, 0.0)
        y = op.adjoint(op.rmatvec(area * s), self.rtol)
        pull = op.tree.pull_m
        return pull @ s, pull @ (y / area), y, float((area * s * E_leaf).sum())


def sender_spread(elements, clusters, links, bin_pull, pull_m, x: np.ndarray,
                  B_elem: np.ndarray):
    """Each link's sender exitance and its spread, ``(B_s, dB_s)`` (links,) [lm/m^2].

    ``B_s`` is the sender element's mean, or for a cluster link the mean of its (node, normal
    bin) senders weighted by the link's transport weights. ``dB_s`` is twice the mean absolute
    deviation of the leaves' ``x`` over the sender (Hoelder: ``|int (F - F_mean)(B - B_mean)| <=
    max|F - F_mean| A MAD``), times ``min(1, r_S / d)``: a non-uniform sender is only
    misrepresented by its mean as far as ``F`` varies across it (clusters too: they send per
    normal bin, so the two faces of a thin wall do not mix).
    """
    nroot = elements.n_roots
    el = links.send >= 0
    B_bin = bin_pull @ B_elem[:nroot]
    mad_e = _mad(pull_m, x, B_elem)
    cb = bin_pull.tocoo()
    mad_b = np.bincount(cb.row, cb.data * (np.abs(B_elem[cb.col] - B_bin[cb.row])
                                           + mad_e[cb.col]), minlength=bin_pull.shape[0])
    F0c = np.where(links.F0 > 0, links.F0, 1.0)
    Bs = np.where(el, B_elem[np.where(el, links.send, 0)], (links.tw @ B_bin) / F0c)
    dBs = 2.0 * np.where(el, mad_e[np.where(el, links.send, 0)], (links.tw @ mad_b) / F0c)
    s_rad = np.where(el, elements.radius[np.where(el, links.send, 0)],
                     clusters.radius[np.where(el, 0, code_node(links.send))])
    s_cen = np.where(el[:, None], elements.centroid[np.where(el, links.send, 0)],
                     clusters.centroid[np.where(el, 0, code_node(links.send))])
    dist = np.linalg.norm(s_cen - elements.centroid[links.recv], axis=1)
    dBs = dBs * np.minimum(1.0, s_rad / np.maximum(dist, 1e-300))
    return Bs, dBs


def estimate_errors(elements, clusters, links, op, sol, Ed_leaf: np.ndarray,
                    dEd_leaf: np.ndarray, bin_pull, sensors: Sensors | None = None,
                    gaps: GapErrors | None = None, error_of: str = "indirect") -> ErrorEstimate:
    """The :class:`ErrorEstimate` of a solved round (module doc).

    ``op`` is the round's :class:`~.transport.TransportOperator`; ``sol`` its solution (``x``
    leaf exitance [lm/m^2], ``H_leaf`` [lux], ``resid`` the linear residual, ``B_elem``,
    ``B_node``); ``Ed_leaf``, ``dEd_leaf`` [lux] the leaves' direct light and its error;
    ``bin_pull`` the :func:`~.transport.bin_pull_matrix`; ``gaps`` the scene's close-facing
    surfaces (:class:`~.gaps.GapErrors`: adds their relative error, ``ErrorEstimate.gap``);
    ``error_of`` what the estimate is relative to without sensors (:data:`ERROR_OF`, module doc).
    """
    if error_of not in ERROR_OF:
        raise ValueError(f"error_of must be one of {ERROR_OF}, got {error_of!r}")
    rho_l, area_l = op.rho, op.area
    norm = float((rho_l * area_l * sol.H_leaf).sum())
    Bs, dBs = sender_spread(elements, clusters, links, bin_pull, op.tree.pull_m, sol.x,
                            sol.B_elem)
    parts = link_error_parts(elements.rho[links.recv], elements.area[links.recv], Bs, dBs,
                             links.F, links.F0, links.dF, links.vis, links.nray)
    gap = None
    if gaps is not None and gaps.active:
        gap = gaps.errors(elements, clusters, links, parts, Bs,
                          op.tree.pull_m @ (Ed_leaf + sol.H_leaf), op.leaves,
                          rho_l * area_l * dEd_leaf * 0.5)
    rho_max = float(rho_l.max()) if len(rho_l) else 0.0
    if sensors is None and error_of == "total":
        rho_r = elements.rho[links.recv]
        black = rho_r <= 0
        if black.any():
            # a black receiver reflects nothing, but its lux is read: its links' error as
            # irradiance, A_R dH_R
            irr = link_error_parts(np.ones(int(black.sum())), elements.area[links.recv[black]],
                                   Bs[black], dBs[black], links.F[black], links.F0[black],
                                   links.dF[black], links.vis[black], links.nray[black])
            for k in parts:
                parts[k] = parts[k].copy()
                parts[k][black] = irr[k]
        E_leaf = Ed_leaf + sol.H_leaf
        found = []
        norm_all = 0.0
        # every surface, then those lit mostly indirectly (module doc): the binding one counts
        for mask in (None, sol.H_leaf >= Ed_leaf):
            if mask is not None and not mask.any():
                break
            s_elem, eta, y, J = Surfaces().importance(op, E_leaf, mask)
            norm_all = J if mask is None else norm_all
            norm = max(J, SURFACE_FLOOR * norm_all)
            # the parts are reflected flux rho_R A_R dH_R; read where they land they count as
            # the irradiance error A_R dH_R (a black surface's lux too), reflected through eta
            w_link = np.where(black, s_elem[links.recv],
                              s_elem[links.recv] / np.where(black, 1.0, rho_r)
                              + eta[links.recv])
            found.append(_weighted(norm, parts, w_link, links.recv, elements.n,
                                   rho_l * area_l * dEd_leaf * 0.5 * eta[op.leaves],
                                   float((y * np.abs(sol.resid)).sum()), gap))
        return max(found, key=lambda e: e.flux_relative)
    if sensors is None:
        # transport errors recur at every bounce: amplify by 1 / (1 - rho_eff), rho_eff the
        # irradiance-weighted reflectance (exact for the uniform room, conservative when
        # light escapes); direct-light errors matter through the exitance they feed into
        # the next bounce
        irr = area_l * (Ed_leaf + sol.H_leaf)
        rho_eff = float((rho_l * irr).sum() / irr.sum()) if irr.sum() > 0 else 0.0
        amp = 1.0 / max(1e-3, 1.0 - rho_eff)
        w_link = np.full(len(links), amp)
        # a leaf's direct-light error dx = rho dEd / 2 [lm/m^2] misplaces dx * reach [lm] of
        # the next bounce's reflected flux, reach = G^T (rho A): what its links carry to
        # surfaces that reflect it. Closed, that is rho_seen A; in the open most of a ground
        # patch's light leaves the scene (taken as rho_mean A, the ground of a 14 m open
        # scene split to 600 k elements for light nobody receives)
        e_dir = rho_l * dEd_leaf * 0.5 * np.maximum(op.rmatvec(rho_l * area_l), 0.0) * amp
        e_res = float((area_l * np.abs(sol.resid)).sum()) / max(1e-12, 1 - rho_max)
    else:
        eta, y, norm = sensors.importance(elements, clusters, op, sol.B_elem, sol.B_node)
        w_link = eta[links.recv]
        e_dir = rho_l * area_l * dEd_leaf * 0.5 * eta[op.leaves]
        e_res = float((y * np.abs(sol.resid)).sum())
    return _weighted(norm, parts, w_link, links.recv, elements.n, e_dir, e_res, gap)


def _weighted(norm, parts, w_link, recv, n, e_dir, e_res, gap) -> ErrorEstimate:
    """The :class:`ErrorEstimate` of the oracle's link ``parts`` weighted by ``w_link``, the
    per-leaf direct-light errors ``e_dir`` and the residual's ``e_res``, relative to ``norm``."""
    parts = {k: v * w_link for k, v in parts.items()}
    e_link = parts["form_factor"] + parts["visibility"] + parts["sender"]
    e_link = _marginal(e_link, recv, n) if COMBINE == "rss" else e_link
    return ErrorEstimate(norm=norm, link=e_link, link_parts=parts, direct=e_dir, residual=e_res,
                         gap=gap)


def _marginal(e: np.ndarray, recv: np.ndarray, n: int) -> np.ndarray:
    """Per-link share of its receiver's root-sum-square error: ``e_l^2 / sqrt(sum_R e^2)``, so
    the shares add up to each receiver's RSS error and rank links by what refining them saves."""
    e2 = np.bincount(recv, e * e, minlength=n)
    rss = np.sqrt(e2)[recv]
    return np.where(rss > 0, e * e / np.where(rss > 0, rss, 1.0), 0.0)


def _mad(pull_m, x: np.ndarray, B_elem: np.ndarray) -> np.ndarray:
    """Mean absolute deviation (n_elem,) of the leaf exitances ``x`` over each element's leaves
    (area-weighted, as ``pull_m``), about the element's mean ``B_elem``."""
    pm = pull_m.tocoo()
    return np.bincount(pm.row, pm.data * np.abs(x[pm.col] - B_elem[pm.row]),
                       minlength=pull_m.shape[0])
