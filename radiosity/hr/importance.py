"""Importance of the hierarchy's elements for a set of sensors (Smits, Arvo & Salesin 1992).

When only sensors are asked for, the error that matters is the error of *their* indirect
illuminance, not the whole scene's. The sensors read the leaves' exitance ``x`` [lm/m^2] through
the final gather, ``H_s = sum_j w_sj B_j`` (``w = F V``: point form factor times visibility, from
sensor ``s`` to element or cluster ``j``; ``B`` pulled from ``x``), so the quantity of interest is
the linear functional ``S = g . x`` with

    S = sum_s H_s / H_ref_s          (mean relative indirect error over the sensors)

and ``x`` solves ``(I - M) x = rho E_d``, ``M = diag(rho) G`` (G: the links' gather, pushed to the
leaves). An error ``dH_i`` of leaf ``i``'s gathered irradiance changes ``S`` by
``y_i rho_i dH_i`` where the *importance* ``y`` solves the adjoint system ``(I - M^T) y = g``:
light that reaches a sensor after any number of bounces counts, light nobody looks at does not.

The refinement oracle bounds each link's error as misplaced reflected flux
``e = rho_R A_R dH_R`` [lm] spread evenly over receiver ``R``; its effect on ``S`` is
``e * eta_R`` with ``eta_R`` the area-weighted mean of ``y_i / A_i`` over ``R``'s leaves
[1/lm] -- :func:`element_importance` returns that density for every element.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from .gather import SenderTables, form_factors, open_senders, traverse, visibility
from .sender import code_node, root_code

__all__ = ["sensor_weights", "element_importance"]


def sensor_weights(elements, clusters, occluders, points: np.ndarray, normals: np.ndarray,
                   theta: float = 0.3, n_rays: int = 4, vis_refine: int = 1, deviation=None,
                   apertures=None):
    """The sensors' gather as weights: ``(sensor (P,), sender code (P,), w (P,))`` with
    ``H_s = sum w B(code)`` -- element senders ``code >= 0``, cluster nodes ``-1 - code``.

    The same walk as :func:`radiosity.hr.gather.gather` (Barnes-Hut ``theta``, ``n_rays``
    visibility rays, partly visible senders opened ``vis_refine`` times) without the exitance.
    ``occluders`` and ``deviation`` as the solution's (the sensors stand on the input); with
    ``apertures`` (:mod:`.apertures`) the light through the small openings, as leaf elements.
    """
    view = SimpleNamespace(elements=elements, clusters=clusters, occluders=occluders,
                           deviation=deviation, senders=SenderTables(elements, clusters))
    x = np.asarray(points, float).reshape(-1, 3)
    n = np.asarray(normals, float).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1)[:, None]
    pi = np.arange(len(x))
    code = np.full(len(x), root_code(clusters), np.int64)
    out_p, out_c, out_w = [], [], []
    for rnd in range(vis_refine + 1):
        pi, code = traverse(view, x, n, pi, code, theta)
        if not len(pi):
            break
        F = form_factors(view, x, n, pi, code)
        live = F > 0
        pi, code, F = pi[live], code[live], F[live]
        vis = np.ones(len(pi))
        if occluders is not None and len(pi):
            vis = visibility(view, x, n, pi, code, n_rays)
        openable = (code < 0) | (elements.child[np.maximum(code, 0)] >= 0)
        redo = (vis > 0) & (vis < 1) & openable & (rnd < vis_refine)
        done = ~redo & (vis > 0)
        out_p.append(pi[done])
        out_c.append(code[done])
        out_w.append((F * vis)[done])
        pi, code = open_senders(view, pi[redo], code[redo])
    for q in range(len(apertures) if apertures is not None else 0):
        from .apertures import aperture_weights

        pt, _, leaf, wa = aperture_weights(apertures, elements, x, n, q)
        out_p.append(pt)
        out_c.append(leaf)
        out_w.append(wa)
    if not out_p:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(out_p), np.concatenate(out_c), np.concatenate(out_w)


def element_importance(op, C, sensor: np.ndarray, code: np.ndarray, w: np.ndarray,
                       scale: np.ndarray, rtol: float = 1e-3):
    """Importance density ``eta`` (n_elem,) [1/lm] and leaf importance ``y`` (L,) (module doc).

    ``op`` the round's :class:`~.transport.TransportOperator` (its adjoint solves for ``y``);
    ``C`` the :func:`~.transport.cluster_pull_matrix` (sensors read cluster node means);
    ``(sensor, code, w)`` from :func:`sensor_weights`; ``scale`` (sensors,) the weight of each
    sensor in the functional (``1 / H_ref``).
    """
    pull_m = op.tree.pull_m
    n_elem = pull_m.shape[0]
    ws = w * scale[sensor]
    el = code >= 0
    g_elem = np.bincount(code[el], ws[el], minlength=n_elem)
    g_node = np.bincount(code_node(code[~el]), ws[~el], minlength=C.shape[0])
    g_elem[:C.shape[1]] += C.T @ g_node
    y = op.adjoint(pull_m.T @ g_elem, rtol)
    return pull_m @ (y / op.area), y
