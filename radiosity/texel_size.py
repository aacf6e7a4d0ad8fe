"""The automatic texel size: as coarse as the lighting allows, never finer than the texel budget.

A lightmap is read back by bilinear lookup, so a texel size ``h`` misrepresents illuminance that
curves by about ``h^2 / 8 |E''|``. Direct light carries the fast variation (beam edges, shadow
edges; the indirect part is smooth), so the size follows the direct light's curvature, relative
to the illuminance itself:

1. ``PROBES`` points spread over the scene's surfaces by area (seeded: deterministic), the
   shadowed direct illuminance at each (every light);
2. at each probe the curvature from its nearest probes on the same surface (normals within 30
   degrees): a linear fit of their values, and how far the probe's own value lies from it
   (``|E'' | ~ 2 miss / mean squared distance``); a shadow edge between neighbours shows as a
   large miss;
3. the texel size each probe needs, ``h = sqrt(8 tol (E + floor) / |E''|)``, ``tol`` a quarter of
   the quality's error target: the error counts against the *total* illuminance, and ``floor``
   is a cautious estimate of the indirect part -- half the integrating-sphere value
   ``rho f E_mean / (1 - rho f_mean)`` (``rho`` the mean reflectance, ``E_mean`` the probes'
   mean direct light), ``f`` the share of ``ENCLOSURE_RAYS`` cosine rays from the probe that hit
   the scene (in a closed room 1, on open ground what stands on it), and at least 1 % of
   ``E_mean`` (a dark corner never asks for infinite resolution); of those sizes, the one that
   resolves all but ``UNRESOLVED`` of the area.

The result lies between the budget's size (:func:`radiosity.bake.auto_texel_size`, what the
quality's texel budget buys: the size used whenever shadow edges or beam edges cover more than
``UNRESOLVED`` of the area) and ``MAX_FACTOR`` times it, rounded down to a round number of
metres (1, 1.25, 1.5, 2, 2.5, 3, 4, 5, 6 or 8 x 10^k).
A user's explicit texel size is never changed.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import tangent_frame

__all__ = ["lighting_texel_size", "PROBES", "UNRESOLVED", "MAX_FACTOR"]

#: Probe points over the scene (their mean spacing is the scale at which curvature is seen).
PROBES = 8192
#: Share of the area (of the probes) whose light may be under-resolved by the chosen size.
UNRESOLVED = 0.005
#: The automatic size is at most this many times the texel budget's.
MAX_FACTOR = 4.0
#: Neighbouring probes of the curvature fit.
NEIGHBOURS = 8
#: Cosine-distributed rays per probe of its enclosure share (the indirect light's estimate).
ENCLOSURE_RAYS = 16


def _nice_floor(x: float) -> float:
    """Largest value of the form {1, 1.25, 1.5, 2, 2.5, 3, 4, 5, 6, 8} x 10^k that is <= x."""
    k = math.floor(math.log10(x))
    best = 10.0 ** k
    for m in (1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0):
        v = m * 10.0 ** k
        if v <= x * (1 + 1e-12):
            best = v
    return best


def _probes(scene, n: int, rng):
    """(points (n, 3), unit normals (n, 3), double-sided (n,), reflectance (n,)) spread over
    the scene's triangles by area."""
    tri, area, ds, rho = [], [], [], []
    for m in scene:
        keep = ~m.degenerate
        tri.append(np.asarray(m.points, float)[np.asarray(m.triangles)[keep]])
        area.append(np.asarray(m.areas, float)[keep])
        ds.append(np.full(int(keep.sum()), bool(m.double_sided)))
        rho.append(np.broadcast_to(np.asarray(m.reflectance, float), keep.shape)[keep])
    tri, area, ds, rho = (np.concatenate(v) for v in (tri, area, ds, rho))
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nt = cr / np.maximum(np.linalg.norm(cr, axis=1, keepdims=True), 1e-300)
    cdf = np.cumsum(area) / area.sum()
    k = np.minimum(np.searchsorted(cdf, rng.random(n)), len(tri) - 1)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    t = tri[k]
    x = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return x, nt[k], ds[k], rho[k]


def enclosure(x, n, occluders, rng):
    """(n,) share of :data:`ENCLOSURE_RAYS` cosine-distributed rays from each probe that hit the
    scene."""
    if occluders is None:
        return np.ones(len(x))
    m = ENCLOSURE_RAYS
    t1, t2 = tangent_frame(n)
    u = rng.random((len(x), m, 2))
    r, phi = np.sqrt(u[..., 0]), 2 * np.pi * u[..., 1]
    d = (r[..., None] * np.cos(phi)[..., None] * t1[:, None]
         + r[..., None] * np.sin(phi)[..., None] * t2[:, None]
         + np.sqrt(np.maximum(0.0, 1 - r * r))[..., None] * n[:, None]).reshape(-1, 3)
    far = 4.0 * float(np.linalg.norm(np.ptp(x, axis=0))) + 1.0
    t, _ = occluders.intersect(np.repeat(x, m, axis=0), d, far,
                               origin_normals=np.repeat(n, m, axis=0))
    return np.isfinite(t).reshape(len(x), m).mean(1)


def needed_sizes(x, n, E, tol, floor):
    """Texel size [m] each probe's light needs (module doc, steps 2 and 3); inf where flat."""
    from scipy.spatial import cKDTree

    k = min(NEIGHBOURS + 1, len(x))
    need = np.full(len(x), np.inf)
    if k < 4:
        return need
    d, j = cKDTree(x).query(x, k=k)
    d, j = d[:, 1:], j[:, 1:]
    ok = np.einsum("pc,pkc->pk", n, n[j]) >= math.cos(math.radians(30.0))
    # linear fit E ~ a + g . (y - x) over the usable neighbours, in 3D (a ridge for the normal
    # direction, which the neighbours do not span)
    D = x[j] - x[:, None]                                         # (p, k, 3)
    w = ok.astype(float)
    A = np.concatenate([np.ones(D.shape[:2] + (1,)), D], -1)      # (p, k, 4)
    M = np.einsum("pk,pki,pkj->pij", w, A, A)
    s2 = np.where(ok, d * d, 0.0).sum(1) / np.maximum(w.sum(1), 1)
    M[:, 1:, 1:] += 1e-3 * s2[:, None, None] * np.eye(3)
    r = np.einsum("pk,pki,pk->pi", w, A, E[j])
    good = (w.sum(1) >= 4) & (s2 > 0)
    coef = np.zeros((len(x), 4))
    coef[good] = np.linalg.solve(M[good], r[good][..., None])[..., 0]
    miss = np.abs(E - coef[:, 0])
    curv = 2.0 * miss / np.maximum(s2, 1e-300)
    ref = np.maximum(E, 0.0) + floor
    with np.errstate(divide="ignore"):
        need[good] = np.sqrt(8.0 * tol * ref[good] / curv[good])
    return need


def lighting_texel_size(scene, lights, occluders, budget_size: float, error_target: float,
                        seed: int = 0) -> float:
    """Automatic texel size [m] (module doc) for meshes ``scene`` lit by ``lights`` (engine
    luminaires) with ``occluders``; ``budget_size`` the texel budget's size [m],
    ``error_target`` the quality's (relative, of the total illuminance)."""
    from .direct import direct_illuminance

    area = float(sum(np.asarray(m.areas)[~m.degenerate].sum() for m in scene))
    if not lights or not (budget_size > 0) or not (area > 0):
        return budget_size
    rng = np.random.default_rng(seed)
    x, n, ds, rho = _probes(scene, PROBES, rng)
    E = np.asarray(direct_illuminance(x, n, lights, occluders, ds), float)
    if not np.all(np.isfinite(E)) or E.max() <= 0:
        return budget_size
    f = enclosure(x, n, occluders, rng)
    mean, r = float(E.mean()), float(np.clip(rho.mean(), 0.0, 0.99))
    indirect = 0.5 * r * f * mean / (1.0 - r * float(f.mean()))
    need = needed_sizes(x, n, E, 0.25 * error_target, np.maximum(indirect, 0.01 * mean))
    # flat light needs no resolution (inf): capped first, as the quantile of infs warns
    h = float(np.quantile(np.minimum(need, MAX_FACTOR * budget_size), UNRESOLVED))
    return max(budget_size, _nice_floor(h))
