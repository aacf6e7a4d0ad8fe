"""Texels that read the radiosity solution directly instead of gathering (issue 11 section 1).

The texel gather (:mod:`.texel_gather`) costs a millisecond or more per sample. Where the
indirect light is a small share of a texel's total and smooth around it, the solution's own
leaf values are accurate enough for the answer: a lit ground whose indirect light is 1 % of its
total can read it 50 % wrong and stay within 0.5 %. So a texel reads the solution when

* its direct light is positive (in a shadow the indirect light is all of the answer), and
* no solver leaf of another orientation lies within ``REACH`` of its radius in front of the
  texel's plane (a box standing on the ground, a wall's foot, a plate over a gap: there the
  light changes faster than the leaves' means; a surface behind it, such as a double-sided
  surface's back copy, does not count) -- checked among the nearest leaves and, since a large
  leaf's centroid may lie beyond many small ones, among the nearest root patches (a leaf within
  ``REACH`` of its radius lies in a root patch whose centroid is within ``REACH + 1`` of the
  patch's radius), and
* its ``K`` nearest solver leaves facing its way (normals within ``max_normal_angle``, centroids
  within ``REACH`` of their radius) span, with a margin for the variation inside a leaf,

      2 (H_max - H_min) + LEAF_SHARE H_max <= tolerance max(Ed + H_min, floor)

  -- the read value's error bound, relative to the texel's total (``floor``: the darkest
  illuminance it counts against, as the solve's).

It then gets the inverse-square-distance blend of those leaves' indirect illuminance. A leaf
under an object standing on the surface (dark inside it), across a contact or a wall, or at a
shadow edge makes the spread large: those texels gather.
"""

from __future__ import annotations

import numpy as np

__all__ = ["read_solution", "K", "LEAF_SHARE", "REACH"]

#: solver leaves each texel reads
K = 4
#: the assumed relative variation of the indirect light inside one leaf (the leaves' means do
#: not show it): part of the bound however smooth the neighbours look
LEAF_SHARE = 0.25
#: a leaf counts when its centroid lies within this many of its radii of the texel
REACH = 2.0
#: texels read per chunk (~2.5 kB each while read: ~80 MB)
CHUNK = 32_768
#: root patches each texel checks for a surface of another orientation beside it
ROOTS_CHECKED = 32


def read_solution(sol, points: np.ndarray, normals: np.ndarray, direct: np.ndarray,
                  tolerance: float, floor: float = 0.0, max_normal_angle: float = 30.0):
    """``(H (T,) [lux], readable (T,) bool)`` (module doc): the solution's indirect illuminance
    at the texels that may read it (0 elsewhere), and which they are.

    ``sol`` a :class:`~.solver.RadiositySolution`; ``points`` (T, 3) [m], unit ``normals``
    (T, 3), ``direct`` (T,) [lux] the texels' direct illuminance; ``tolerance`` the relative
    error of the texel's total the read may make; ``floor`` [lux] as above.
    """
    from scipy.spatial import cKDTree

    x = np.asarray(points, float).reshape(-1, 3)
    n = np.asarray(normals, float).reshape(-1, 3)
    direct = np.asarray(direct, float).reshape(-1)
    T = len(x)
    H = np.zeros(T)
    ok = np.zeros(T, bool)
    elem = sol.elements
    leaves = np.asarray(sol.leaves)
    if T == 0 or not len(leaves) or not (tolerance > 0):
        return H, ok
    cand = np.flatnonzero(direct > 0)
    if not len(cand):
        return H, ok
    cos_max = np.cos(np.radians(max_normal_angle))
    tree = cKDTree(elem.centroid[leaves])
    roots = cKDTree(elem.centroid[:elem.n_roots])
    H_leaf = np.asarray(sol.H_leaf, float)
    for at in range(0, len(cand), CHUNK):
        part = cand[at:at + CHUNK]
        h, good = _read(tree, elem, leaves, H_leaf, x[part], n[part], direct[part], tolerance,
                        floor, cos_max)
        # (only where the leaves allow the read: the root check is the costlier query)
        g = np.flatnonzero(good)
        g = g[~_beside_roots(roots, elem, x[part[g]], n[part[g]], cos_max)]
        H[part[g]] = h[g]
        ok[part[g]] = True
    return H, ok


def _read(tree, elem, leaves, H_leaf, x, n, direct, tolerance, floor, cos_max):
    """:func:`read_solution` on one chunk of texels with direct light: ``(H, good)``."""
    # more candidates than K: some face the other way (a double-sided surface's back copy)
    m = min(4 * K, len(leaves))
    d, j = tree.query(x, k=m)
    d, j = d.reshape(len(x), m), j.reshape(len(x), m)
    facing = np.einsum("tkc,tc->tk", elem.normal[leaves[j]], n) >= cos_max
    near = d <= REACH * elem.radius[leaves[j]]
    usable = facing & near
    other = _beside(elem, leaves[j], x, n, near & ~facing).any(1)
    # the K nearest usable ones (stable: by distance)
    rank = np.cumsum(usable, axis=1)
    pick = usable & (rank <= K)
    have = (pick.sum(1) == K) & ~other
    Hl = H_leaf[j]
    hi = np.where(pick, Hl, -np.inf).max(1)
    lo = np.where(pick, Hl, np.inf).min(1)
    w = np.where(pick, 1.0 / np.maximum(d, 1e-9) ** 2, 0.0)
    val = (w * Hl).sum(1) / np.maximum(w.sum(1), 1e-300)
    bound = 2.0 * (hi - lo) + LEAF_SHARE * hi
    good = have & (bound <= tolerance * np.maximum(direct + np.maximum(lo, 0.0), floor))
    return val, good


def _beside(elem, e, x, n, cand):
    """``cand`` (T, k) of elements ``e`` (T, k) kept where the element's centroid lies in front
    of texel ``x``'s plane (normal ``n``) by more than a tenth of its radius: a surface of
    another orientation the texel sees (module doc)."""
    ahead = np.einsum("tkc,tc->tk", elem.centroid[e] - x[:, None, :], n)
    return cand & (ahead > 0.1 * elem.radius[e])


def _beside_roots(roots, elem, x, n, cos_max):
    """(T,) texels with a root patch of another orientation in front of them within ``REACH
    + 1`` of its radius (module doc)."""
    m = min(ROOTS_CHECKED, elem.n_roots)
    d, e = roots.query(x, k=m)
    d, e = d.reshape(len(x), m), e.reshape(len(x), m)
    other = np.einsum("tkc,tc->tk", elem.normal[e], n) < cos_max
    return _beside(elem, e, x, n, other & (d <= (REACH + 1) * elem.radius[e])).any(1)
