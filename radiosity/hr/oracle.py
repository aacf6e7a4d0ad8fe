"""Refinement oracle: error bounds on the light each link carries, and what to refine.

Error measure: misplaced *reflected* indirect flux [lm]. For a link from sender S to receiver R
(reflectance rho_R, area A_R), with the sender's mean exitance B_S [lm/m^2] and its spread
dB_S (max - min over the sender's leaves, times ``min(1, r_S / d)``: the mean misrepresents a
non-uniform sender only as far as F varies across it):

    e = rho_R A_R [ B_S (dF vis + F0 u_vis) + F dB_S / 2 ]

``dF`` is the error estimate of the receiver-averaged form factor (embedded quadrature rules;
far-field term for clusters), ``F0`` the unoccluded form factor and ``u_vis`` the visibility uncertainty:
``2 min(v, 1 - v)`` for partial visibility, ``1/(n_rays + 1)`` when every ray was blocked (a small
opening can hide between the rays), 0 when all rays passed. This is HSA91's "refine while the
transported light rho F B A exceeds epsilon", written as a bound on the error of that light.

Direct light on an element is a three-point average; its error is ``rho A (E_max - E_min) / 2``.

The solver's relative error estimate is the sum of these errors (plus the linear-solve residual)
divided by the total reflected indirect flux ``sum rho A H`` over the leaves.
"""

from __future__ import annotations

import numpy as np

__all__ = ["link_errors", "select_largest"]


def visibility_uncertainty(vis: np.ndarray, n_rays: int) -> np.ndarray:
    """Uncertainty of a visible fraction estimated from ``n_rays`` rays (see module doc)."""
    part = 2 * np.minimum(vis, 1 - vis)
    return np.where(vis <= 0, 1.0 / (n_rays + 1), part)


def link_errors(rho_r: np.ndarray, area_r: np.ndarray, B_s: np.ndarray, dB_s: np.ndarray,
                F: np.ndarray, F0: np.ndarray, dF: np.ndarray, vis: np.ndarray,
                n_rays: int) -> np.ndarray:
    """Per-link error bound [lm] (module doc)."""
    uv = visibility_uncertainty(vis, n_rays)
    return rho_r * area_r * (B_s * (dF * vis + F0 * uv) + 0.5 * F * dB_s)


def select_largest(err: np.ndarray, excess: float) -> np.ndarray:
    """Indices of the fewest largest errors whose sum reaches ``excess`` (all if it cannot)."""
    if excess <= 0 or len(err) == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(-err, kind="stable")
    cs = np.cumsum(err[order])
    n = int(np.searchsorted(cs, excess)) + 1
    return order[: min(n, len(order))]
