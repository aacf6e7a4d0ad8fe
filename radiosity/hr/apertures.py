"""Small openings (apertures): holes in the input's surfaces, integrated by the final gather.

Light through an opening much smaller than the solver's elements -- a 1 cm port in a lit box,
seen from outside -- reaches a point only along the few directions the opening leaves free. The
gather's shadow rays go to stratified points on each *sender*; from outside the box every
sender behind the wall shows the opening as a spot far smaller than the spacing of those points,
so no ray finds it and the point reads 0 (a 1 cm port: 66 % mean error, most sensors 0). No
refinement of senders can find it either: nothing tells the walk which of hundreds of wholly
blocked senders hides the spot.

The opening itself is known, though: it is a **hole** of the input mesh, a closed loop of
boundary edges (edges of one face) whose spanning polygon no surface covers. :func:`find`
detects them; the gather then

* *closes* each one (its fan of triangles is added to the occluders of the gather's ordinary
  shadow rays, :attr:`Apertures.closed`), so the light through it is not counted twice, and
* *integrates* it (:func:`aperture_light`): stratified points on the opening's polygon, a shadow
  ray from the point to each, and the ray continued through the opening to the solver surface
  behind, whose leaf exitance ``B`` is the radiance ``B / pi`` arriving along it:
  ``E = sum_j B_j cos_x cos_a / (pi r_j^2) * A / m`` -- the point-to-opening form factor
  weighted by what lies behind, exact in expectation, with its own sampling error.

Only openings up to :data:`MAX_EDGES` solver patch edges across are treated so: larger ones are
found by the ordinary rays (a 20 cm port among 8 cm patches). A loop whose polygon a surface
covers (the outer border of a floor plane) is no opening; a loop that is not closed (the free
edges of a fin) or not planar is ignored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Apertures", "find", "attach", "aperture_weights", "aperture_light", "MAX_EDGES",
           "SAMPLES"]

#: Largest opening treated as an aperture, in solver patch edges (its polygon's diameter).
MAX_EDGES = 4.0
#: Stratified points per aperture and gather point.
SAMPLES = 64
#: An aperture is skipped at a point when the most light it could deliver there (its
#: form-factor bound times the brightest exitance) is below this share of the point's light.
TOL = 1e-3


@dataclass(eq=False)
class Apertures:
    """Openings found in the input (all arrays world metres).

    ``tri (t, 3, 3)`` the fan triangles closing them, ``owner (t,)`` the aperture of each;
    per aperture ``centroid (q, 3)``, unit ``normal (q, 3)``, ``area (q,)`` [m^2], ``radius
    (q,)`` [m] (largest distance of its rim from the centroid), ``samples (q, SAMPLES, 3)`` fixed
    stratified points on its polygon. ``closed``: Occluders of the input plus the fans (None
    when there are no apertures); ``open``: the input's own occluders.
    """

    tri: np.ndarray
    owner: np.ndarray
    centroid: np.ndarray
    normal: np.ndarray
    area: np.ndarray
    radius: np.ndarray
    samples: np.ndarray
    open: object = None
    closed: object = None
    #: Occluders of the solver mesh's front patches (primitive i = i-th unflipped patch): where
    #: a ray continued through an aperture lands (:func:`attach`)
    surfaces: object = None
    #: (front patches (f,) in the order of ``surfaces``, each patch's back copy (-1: none))
    front: np.ndarray | None = None
    twin: np.ndarray | None = None
    #: the solver's patch edge [m]
    edge: float = 0.0

    def __len__(self) -> int:
        return len(self.area)


def _weld(points, triangles, tol):
    q = np.round(np.asarray(points, float) / tol).astype(np.int64)
    _, first, inv = np.unique(q, axis=0, return_index=True, return_inverse=True)
    t = inv.reshape(-1)[np.asarray(triangles, np.int64)]
    ok = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 2] != t[:, 0])
    return np.asarray(points, float)[first], t[ok], ok


def _boundary_loops(tri):
    """Directed boundary edges (e, 2) (edges of exactly one face, in that face's winding) and
    a loop label per edge (-1: its component is not a simple closed loop)."""
    d = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    u = np.sort(d, axis=1)
    _, inv, cnt = np.unique(u, axis=0, return_inverse=True, return_counts=True)
    e = d[cnt[inv.reshape(-1)] == 1]
    if not len(e):      # closed: no graph (scipy.sparse.csgraph loads scipy's linear algebra)
        return e, np.zeros(0, np.int64)
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    verts, ev = np.unique(e, return_inverse=True)
    ev = ev.reshape(-1, 2)
    nv = len(verts)
    g = sp.csr_matrix((np.ones(len(e)), (ev[:, 0], ev[:, 1])), shape=(nv, nv))
    nc, lab = connected_components(g, directed=False)
    outd = np.bincount(ev[:, 0], minlength=nv)
    ind = np.bincount(ev[:, 1], minlength=nv)
    simple = np.ones(nc, bool)
    np.logical_and.at(simple, lab, (outd == 1) & (ind == 1))
    loop = lab[ev[:, 0]]
    return e, np.where(simple[loop], loop, -1)


def _samples(fan, m):
    """``m`` stratified points on the union of the triangles ``fan`` (f, 3, 3), by area."""
    from .links import STRATA

    a = 0.5 * np.linalg.norm(np.cross(fan[:, 1] - fan[:, 0], fan[:, 2] - fan[:, 0]), axis=1)
    cdf = np.concatenate([[0.0], np.cumsum(a) / a.sum()])
    s = STRATA[m]
    k = np.clip(np.searchsorted(cdf, s[:, 0], side="right") - 1, 0, len(fan) - 1)
    u = (s[:, 0] - cdf[k]) / np.maximum(cdf[k + 1] - cdf[k], 1e-300)
    v = s[:, 1]
    f = u + v > 1
    u, v = np.where(f, 1 - u, u), np.where(f, 1 - v, v)
    t = fan[k]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def find(points, triangles, occluders, max_diameter: float,
         close: bool = True) -> Apertures | None:
    """The apertures of the input mesh ``(points (n, 3), triangles (m, 3))`` [m] (module doc):
    simple closed boundary loops, planar (rim within 5 % of the diameter of the loop's plane),
    uncovered (no surface within 2 % of the diameter of the polygon's plane at half its radius,
    probed by ``occluders``) and at most ``max_diameter`` [m] across. None if there are none.
    ``close`` False: the closing occluders are not built (only counting them)."""
    pts = np.asarray(points, float).reshape(-1, 3)
    if occluders is None or not len(pts) or not (max_diameter > 0):
        return None
    diag = float(np.linalg.norm(np.ptp(pts, axis=0)))
    p, tri, _ = _weld(pts, triangles, max(1e-9, 1e-7 * diag))
    e, loop = _boundary_loops(tri)
    ids = np.unique(loop[loop >= 0])
    fans, owner, cen, nrm, area, rad, samp = [], [], [], [], [], [], []
    for q in ids:
        ed = e[loop == q]
        a, b = p[ed[:, 0]], p[ed[:, 1]]
        ln = np.linalg.norm(b - a, axis=1)
        c = ((a + b) * (0.5 * ln)[:, None]).sum(0) / max(ln.sum(), 1e-300)
        r = float(np.linalg.norm(a - c, axis=1).max())
        if not (0 < 2 * r <= max_diameter) or len(ed) < 3:
            continue
        va = 0.5 * np.cross(a - c, b - c)
        vec = va.sum(0)
        A = float(np.linalg.norm(vec))
        if not A > 0.9 * np.linalg.norm(va, axis=1).sum():     # twisted / folded: not planar
            continue
        nq = vec / A
        if np.abs((a - c) @ nq).max() > 0.05 * 2 * r:
            continue
        fan = np.stack([np.broadcast_to(c, a.shape), a, b], 1)
        # covered? probe the plane at half the radius, from 2 % of the diameter each side
        probe = c + 0.5 * (0.5 * (a + b) - c)
        if len(probe) > 64:
            probe = probe[np.linspace(0, len(probe) - 1, 64).astype(int)]
        h = 0.04 * r
        hit = occluders.occluded(probe + h * nq, probe - h * nq)
        if hit.mean() > 0.25:
            continue
        fans.append(fan)
        owner.append(np.full(len(fan), len(cen)))
        cen.append(c)
        nrm.append(nq)
        area.append(A)
        rad.append(r)
        samp.append(_samples(fan, SAMPLES))
    if not cen:
        return None
    fan = np.concatenate(fans)
    # the fans added to ``occluders`` (a union: its 10^6-triangle scene is not built again, and
    # what it holds beyond the input -- luminaire bodies -- stays)
    closed = None if not close else occluders.union(
        fan.reshape(-1, 3), np.arange(3 * len(fan)).reshape(-1, 3))
    return Apertures(fan, np.concatenate(owner), np.array(cen), np.array(nrm), np.array(area),
                     np.array(rad), np.array(samp), open=occluders, closed=closed)


def attach(ap: Apertures, mesh, surfaces) -> None:
    """Give ``ap`` the solver mesh's front patches (``surfaces``: their Occluders, primitive i =
    the i-th unflipped patch, :func:`~radiosity.hr.solver.mesh_occluders`), which patch is whose
    back copy, and the patch edge."""
    ap.surfaces = surfaces
    ap.front, ap.twin = _patch_index(mesh)
    ap.edge = float(mesh.target_length)


def _patch_index(mesh):
    """``(front, twin)``: the solver mesh's front (not flipped) patches in the order of its own
    occluders (:func:`~radiosity.hr.solver.mesh_occluders`), and each front patch's back copy
    (-1: single-sided)."""
    flipped = np.asarray(mesh.flipped, bool)
    front = np.flatnonzero(~flipped)
    twin = np.full(len(mesh.tri), -1, np.int64)
    back = np.flatnonzero(flipped)
    if len(back):
        key = {tuple(np.round(t[[0, 2, 1]].reshape(-1), 12)): i for i, t in
               zip(back, mesh.tri[back])}
        for i in front:
            j = key.get(tuple(np.round(mesh.tri[i].reshape(-1), 12)))
            if j is not None:
                twin[i] = j
    return front, twin


#: Near an aperture's rim the solver mesh is the remesher's coarser polygon, whose chords cut
#: into the opening: a continued ray that meets the *back* of a single-sided patch within this
#: many patch edges of the aperture passes it (the remesher keeps within 0.05 of the input).
SKIP = 0.1


def _landing(ap, elem, origin, dirs, skip):
    """Where rays from points on an aperture land on the solver mesh: ``(root patch (k,) facing
    the ray, -1 for none; barycentrics u, v on it)``."""
    front, twin = ap.front, ap.twin
    patch = np.full(len(origin), -1, np.int64)
    hu = np.zeros(len(origin))
    hv = np.zeros(len(origin))
    todo = np.arange(len(origin))
    start = origin
    for _ in range(2):
        hit = ap.surfaces.intersect(start, dirs[todo], full=True)
        ok = hit.primitive >= 0
        p = np.where(ok, front[np.maximum(hit.primitive, 0)], -1)
        facing = np.einsum("kc,kc->k", elem.normal[np.maximum(p, 0)], dirs[todo]) < 0
        # the back of a front patch: its double-sided copy (barycentrics swap with the copy's
        # winding), or nothing
        bk = ok & ~facing
        u, v = np.where(bk, hit.v, hit.u), np.where(bk, hit.u, hit.v)
        p = np.where(bk, np.where(p >= 0, twin[np.maximum(p, 0)], -1), p)
        through = bk & (p < 0) & (hit.t < skip)
        done = ~through
        patch[todo[done]], hu[todo[done]], hv[todo[done]] = p[done], u[done], v[done]
        if not through.any():
            break
        todo = todo[through]
        start = start[through] + (hit.t[through] + 4.0 * ap.surfaces.epsilon)[:, None] * dirs[todo]
    return patch, hu, hv


def aperture_weights(ap, elem, x, n, q, use=None):
    """Aperture ``q`` seen from points ``x`` (k, 3) facing unit ``n`` (or only the points
    ``use``): ``(point (K,), sample (K,), leaf element (K,), w (K,))`` with
    ``E(point) = sum w B(leaf)`` [lux] over its samples (module doc)."""
    from .gather import leaf_under

    use = np.arange(len(x)) if use is None else use
    m = ap.samples.shape[1]
    nq = ap.normal[q]
    s = ap.samples[q]                                           # (m, 3)
    xp, npp = x[use], n[use]
    d = s[None] - xp[:, None]                                   # (u, m, 3)
    r2 = np.einsum("umc,umc->um", d, d)
    rr = np.sqrt(r2)
    cx = np.maximum(0.0, np.einsum("uc,umc->um", npp, d)) / rr
    w = cx * (np.abs(d @ nq) / rr) / (np.pi * r2) * (ap.area[q] / m)
    ui, si = np.nonzero(w > 0)
    free = ~ap.open.occluded(xp[ui], s[si], npp[ui], None)
    ui, si = ui[free], si[free]
    dirs = d[ui, si] / rr[ui, si, None]
    patch, hu, hv = _landing(ap, elem, s[si], dirs, SKIP * ap.edge)
    ok = patch >= 0
    ui, si = ui[ok], si[ok]
    leaf = leaf_under(elem, patch[ok], np.stack([hu[ok], hv[ok]], 1))
    return use[ui], si, leaf, w[ui, si]


def aperture_light(sol, x, n, H):
    """Light through the apertures (module doc) at points ``x`` (k, 3) facing unit ``n``;
    ``H`` (k,) the point's light from the ordinary gather (decides which apertures are worth
    their rays, :data:`TOL`). Returns ``(E (k,) [lux], standard error (k,) [lux])``."""
    ap = sol.apertures
    k = len(x)
    E = np.zeros(k)
    var = np.zeros(k)
    if ap is None or not k:
        return E, var
    B_elem = np.asarray(sol.B_elem)
    b_max = float(B_elem.max()) if len(B_elem) else 0.0
    m = ap.samples.shape[1]
    for q in range(len(ap)):
        dc = ap.centroid[q] - x
        r = ap.radius[q]
        dist = np.linalg.norm(dc, axis=1)
        bound = np.minimum(1.0, ap.area[q] / (np.pi * np.maximum(dist - r, 1e-3 * r) ** 2))
        use = np.flatnonzero((np.einsum("kc,kc->k", n, dc) > -r)
                             & (np.abs(dc @ ap.normal[q]) > 1e-9 * r)
                             & (bound * b_max >= TOL * H))
        if not len(use):
            continue
        pt, _, leaf, w = aperture_weights(ap, sol.elements, x, n, q, use)
        c = w * B_elem[leaf]
        e = np.bincount(pt, c, k)
        E += e
        # the samples' spread (those that carry nothing count as zeros)
        var += np.maximum(0.0, np.bincount(pt, c * c, k) - e * e / m) * m / (m - 1)
    return E, np.sqrt(var)
