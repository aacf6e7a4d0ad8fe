"""Refinement oracle: error bounds on the light each link carries, and what to refine.

Error measure: misplaced *reflected* indirect flux [lm]. For a link from sender S to receiver R
(reflectance rho_R, area A_R), with the sender's mean exitance B_S [lm/m^2] and its spread
dB_S (twice the mean absolute deviation of B over the sender's leaves -- per normal bin for
clusters -- times ``min(1, r_S / d)``: the mean misrepresents a non-uniform sender only as far
as F varies across it, and ``|int (F - F_mean)(B - B_mean)| <= max|F - F_mean| A MAD``):

    e = rho_R A_R [ B_S (dF vis + F0 u_vis) + F dB_S / 2 ]

``dF`` is the error estimate of the receiver-averaged form factor (embedded quadrature rules;
far-field term for clusters), ``F0`` the unoccluded form factor and ``u_vis`` the visibility
uncertainty of the visible fraction ``v`` estimated from the link's ``m`` rays:

* partial visibility (``0 < v < 1``): the standard error of the estimate, ``sqrt(v (1 - v) / m)``;
  it shrinks as refinement gives each shadow-boundary link its own rays, and vanishes on the
  children that come out wholly visible or wholly hidden;
* all rays passed: 0;
* all rays blocked: ``1 / (m + 1)`` (the posterior mean of ``v`` after ``m`` misses -- a small
  opening can hide between the rays) until the link has been re-tested with
  :data:`CONFIRM_RAYS` rays, then 0. Such a link is *re-tested* with four times as many rays
  each time the oracle picks it (4, 16, 64, 256), never split: splitting a blocked link only
  copies its uncertainty onto four children, which is what made occluded scenes refine
  without end. The bound is finite: a link costs at most 340 rays before it is believed blocked.

This is HSA91's "refine while the transported light rho F B A exceeds epsilon", written as a
bound on the error of that light.

Direct light on an element is a three-point average; its error is ``rho A (E_max - E_min) / 2``.

The solver's relative error estimate is the sum of these errors (plus the linear-solve residual)
divided by the total reflected indirect flux ``sum rho A H`` over the leaves.
"""

from __future__ import annotations

import numpy as np

__all__ = ["link_errors", "link_error_parts", "visibility_uncertainty", "select_largest",
           "CONFIRM_RAYS"]


#: Rays of the last re-test a wholly blocked link gets before it is believed blocked.
CONFIRM_RAYS = 256


def visibility_uncertainty(vis: np.ndarray, n_rays) -> np.ndarray:
    """Uncertainty of a visible fraction estimated from ``n_rays`` rays (scalar or per link)."""
    m = np.broadcast_to(np.asarray(n_rays, float), np.shape(vis))
    part = np.sqrt(np.clip(vis * (1 - vis), 0.0, None) / np.maximum(m, 1.0))
    blocked = np.where(m < CONFIRM_RAYS, 1.0 / (m + 1.0), 0.0)
    return np.where(vis <= 0, blocked, np.where(vis >= 1, 0.0, part))


def link_error_parts(rho_r: np.ndarray, area_r: np.ndarray, B_s: np.ndarray, dB_s: np.ndarray,
                     F: np.ndarray, F0: np.ndarray, dF: np.ndarray, vis: np.ndarray,
                     n_rays) -> dict:
    """The three terms of the per-link error bound [lm] (module doc): ``form_factor``
    (``rho A B dF v``), ``visibility`` (``rho A B F0 u_vis``) and ``sender`` (``rho A F dB / 2``)."""
    a = rho_r * area_r
    uv = visibility_uncertainty(vis, n_rays)
    return {"form_factor": a * B_s * dF * vis, "visibility": a * B_s * F0 * uv,
            "sender": 0.5 * a * F * dB_s}


def link_errors(rho_r: np.ndarray, area_r: np.ndarray, B_s: np.ndarray, dB_s: np.ndarray,
                F: np.ndarray, F0: np.ndarray, dF: np.ndarray, vis: np.ndarray,
                n_rays) -> np.ndarray:
    """Per-link error bound [lm] (module doc): the sum of :func:`link_error_parts`."""
    p = link_error_parts(rho_r, area_r, B_s, dB_s, F, F0, dF, vis, n_rays)
    return p["form_factor"] + p["visibility"] + p["sender"]


def select_largest(err: np.ndarray, excess: float) -> np.ndarray:
    """Indices of the fewest largest errors whose sum reaches ``excess`` (all if it cannot)."""
    if excess <= 0 or len(err) == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(-err, kind="stable")
    cs = np.cumsum(err[order])
    n = int(np.searchsorted(cs, excess)) + 1
    return order[: min(n, len(order))]
