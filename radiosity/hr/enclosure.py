"""Which root patches are enclosed: every hemisphere ray from them hits the scene.

The transport of enclosed leaves is normalised to sum to one (:func:`.transport.normalise`):
exact in a closed room, where it keeps the quadrature's net error from being amplified by
``1 / (1 - rho)``.
"""

from __future__ import annotations

import numpy as np

from ..geometry import tangent_frame
from .elements import Elements
from .links import STRATA

__all__ = ["enclosed_patches", "ENCLOSURE_RAYS"]

#: Rays per root patch of the enclosure test (:func:`enclosed_patches`).
ENCLOSURE_RAYS = 64


def enclosed_patches(elem: Elements, occluders, rng: np.random.Generator) -> np.ndarray:
    """Bool per root patch: every one of :data:`ENCLOSURE_RAYS` cosine-distributed rays from
    stratified points on it hits the scene (``occluders`` None: a closed convex enclosure by
    contract, all True). A patch that passes sees less than ~5 % open sky (3 / n at 95 %
    confidence), so normalising its form factors to 1 errs by at most that much -- and in a
    closed room by nothing."""
    k = elem.n_roots
    if occluders is None:
        return np.ones(k, bool)
    n = ENCLOSURE_RAYS
    ids = np.arange(k)
    uv = (STRATA[n][None] + rng.random((k, 1, 2))) % 1.0
    p = elem.sample_points(ids, uv).reshape(-1, 3)
    u = (STRATA[n][None, :, ::-1] + rng.random((k, 1, 2))) % 1.0
    r, phi = np.sqrt(u[..., 0]), 2 * np.pi * u[..., 1]
    nrm = elem.normal[:k]
    t1, t2 = tangent_frame(nrm)
    d = (r[..., None] * np.cos(phi)[..., None] * t1[:, None]
         + r[..., None] * np.sin(phi)[..., None] * t2[:, None]
         + np.sqrt(np.maximum(0.0, 1 - r * r))[..., None] * nrm[:, None]).reshape(-1, 3)
    far = 4.0 * float(np.linalg.norm(np.ptp(elem.verts[:k].reshape(-1, 3), axis=0))) + 1.0
    t, _ = occluders.intersect(p, d, far, origin_normals=np.repeat(nrm, n, axis=0))
    return np.isfinite(t).reshape(k, n).all(axis=1)
