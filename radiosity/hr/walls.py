"""Solver patches that pass through the far side of a thin wall, split until they do not.

A root patch is a flat chord of the input surface it stands for, up to the remesher's surface
distance (5 % of the target edge) off it. Where a wall, a lid over an opening or the lip of a
vessel is thinner than that, the chord of one side passes through the other side: the outer
chords of a 2 mm wall on a 15 cm cylinder dip 9 mm into its cavity. The solver's elements
then lie in the cavity facing out; their light reaches the cavity's own elements (the solver
traces against its own mesh) and its sensors and texels (the gather traces against the input,
and an element point in the cavity is seen from there): a closed teapot under a downlight read
13-47 lux under its lid where converged Radiance reads 0.3.

:func:`split_wall_crossings` finds the patches whose plane meets input surface facing against
the patch (:func:`crossing_patches`) and splits them conformingly (their neighbours along a
split edge too), each new edge midpoint moved onto the input surface it stands for
(:func:`onto_own_past_walls`), until no patch crosses a wall or :data:`MAX_LEVELS` splits are done
(halving the edge quarters the chord's sagitta). What is left crossing is counted, so that the
error estimate can say it.
"""

from __future__ import annotations

import numpy as np

from .deviation import authored_normals, ray_epsilon
from .mesh import SolverMesh

__all__ = ["crossing_patches", "onto_own_past_walls", "split_wall_crossings", "MAX_LEVELS"]

#: An input surface faces against a patch when its normal's cosine with the patch's authored
#: normal is below this (the far side of a wall, a lid's underside over a vessel's rim).
AGAINST = -0.5
#: Hits of an in-plane segment this close to tangent (|cos| of the segment with the surface
#: normal) are contact, not crossing: a box standing on a floor touches the floor's patches
#: along its bottom face.
GRAZE = 1e-3
#: Hits this fraction of a segment's length from its ends are not crossings.
END = 1e-3
#: Splitting rounds at most (each halves the crossing patches' edges).
MAX_LEVELS = 3
#: Hits followed along one segment (past surfaces that do not decide).
STEPS = 4


def _first_decisive(occ, o, d, length, accept, eps):
    """Along segments ``o + t d`` (unit ``d``), ``0 < t < length``: the first hit whose
    ``accept(t, hit normal, ray index)`` is True, following up to :data:`STEPS` hits. Returns
    ``(t (k,) [m] inf where none, normal (k, 3))``."""
    k = len(o)
    t_out = np.full(k, np.inf)
    n_out = np.zeros((k, 3))
    start = np.full(k, eps)
    live = np.flatnonzero(length > 2 * eps)
    for _ in range(STEPS):
        if not len(live):
            break
        hit = occ.intersect(o[live] + start[live, None] * d[live], d[live],
                            np.maximum(length[live] - start[live] - eps, 0.0), full=True)
        found = np.isfinite(hit.t)
        t = start[live] + np.where(found, hit.t, 0.0)
        ok = found & accept(t, hit.normal, live)
        t_out[live[ok]] = t[ok]
        n_out[live[ok]] = hit.normal[ok]
        go = found & ~ok
        start[live[go]] = t[go] + eps
        live = live[go]
    return t_out, n_out


def crossing_patches(mesh: SolverMesh, occluders) -> np.ndarray:
    """(k,) bool: root patches whose plane meets input surface facing against them
    (:data:`AGAINST`, not merely touching it: :data:`GRAZE`), tested along their three edges
    and three medians -- a surface that crosses a triangle crosses two of its edges, one that
    pokes through its middle (a doubly curved wall) a median."""
    tri = np.asarray(mesh.tri, float)
    k = len(tri)
    if k == 0 or occluders is None:
        return np.zeros(k, bool)
    a = authored_normals(tri, mesh.flipped)
    mid = 0.5 * (tri[:, [1, 2, 0]] + tri[:, [2, 0, 1]])           # midpoint opposite vertex i
    start = np.concatenate([tri[:, 0], tri[:, 1], tri[:, 2], tri[:, 0], tri[:, 1], tri[:, 2]])
    end = np.concatenate([tri[:, 1], tri[:, 2], tri[:, 0], mid[:, 0], mid[:, 1], mid[:, 2]])
    an = np.tile(a, (6, 1))
    d = end - start
    length = np.linalg.norm(d, axis=1)
    d = d / np.maximum(length, 1e-300)[:, None]

    def against(t, nrm, idx):
        return ((np.einsum("ij,ij->i", nrm, an[idx]) < AGAINST)
                & (np.abs(np.einsum("ij,ij->i", nrm, d[idx])) > GRAZE))

    # the ends lie on the input (the remesher puts vertices there): a hit within a hair of an
    # end is the surface the patch stands on or touches (a chamfer across a pot's foot meets
    # the floor at its vertex), not a crossing
    hair = ray_epsilon(occluders) + END * length
    t, _ = _first_decisive(occluders, start + hair[:, None] * d, d, length - 2 * hair,
                           against, ray_epsilon(occluders))
    return np.isfinite(t).reshape(6, k).any(axis=0)


def onto_own_past_walls(occluders, points: np.ndarray, normals: np.ndarray, reach: np.ndarray,
                        min_cos: float = 0.5):
    """(k, 3): each point moved onto the nearest input surface along its unit normal (either
    way, within ``reach`` [m]) that faces like it (cosine > ``min_cos``) -- the surface a chord
    point stands for, found past the far side of a wall it may have crossed -- or left where it
    is when there is none."""
    p = np.asarray(points, float)
    n = np.asarray(normals, float)
    reach = np.broadcast_to(np.asarray(reach, float), (len(p),))
    best = np.full(len(p), np.inf)
    out = p.copy()
    eps = ray_epsilon(occluders)
    for sign in (1.0, -1.0):
        d = sign * n

        def own(t, nrm, idx):
            return np.einsum("ij,ij->i", nrm, n[idx]) > min_cos

        t, _ = _first_decisive(occluders, p - eps * d, d, reach + eps, own, eps)
        t = t - eps
        better = t < best
        best = np.where(better, t, best)
        out[better] = p[better] + t[better, None] * d[better]
    return out


def _split(mesh: SolverMesh, cross: np.ndarray, occluders) -> SolverMesh:
    """One conforming split of the crossing patches (module doc)."""
    tri = np.asarray(mesh.tri, float)
    k = len(tri)
    flipped = np.asarray(mesh.flipped, bool)
    # double-sided patches are a front and a flipped copy of one triangle: split as one
    front = np.flatnonzero(~flipped)
    key = lambda t: [tuple(sorted(map(tuple, np.round(v, 12)))) for v in t]
    fkeys = {kk: i for kk, i in zip(key(tri[front]), front)}
    partner = np.array([i if not flipped[i] else fkeys.get(kk, i)
                        for i, kk in zip(range(k), key(tri))])
    cross = cross.copy()
    np.logical_or.at(cross, partner, cross.copy())
    cross = cross[partner]
    # vertices by exact coordinates (the remesher's output shares them); edges by vertex pair
    uniq, vid = np.unique(tri.reshape(-1, 3), axis=0, return_inverse=True)
    vid = vid.reshape(k, 3)
    e = np.stack([vid[:, [0, 1]], vid[:, [1, 2]], vid[:, [2, 0]]], 1)       # (k, 3, 2)
    ekey = np.sort(e, axis=2)
    ekey = ekey[..., 0] * len(uniq) + ekey[..., 1]                           # (k, 3)
    marked = np.unique(ekey[cross])
    split_edge = np.isin(ekey, marked)                                        # (k, 3)
    # each marked edge's midpoint, moved onto its own input surface along the mean normal of
    # the (front) patches beside it
    a = authored_normals(tri, flipped)
    pos = np.searchsorted(marked, ekey[split_edge])
    nsum = np.zeros((len(marked), 3))
    np.add.at(nsum, pos, np.repeat(a, 3, axis=0)[split_edge.reshape(-1)])   # front's
    lengths = np.zeros(len(marked))
    ends = uniq[e[split_edge]]                                               # (m, 2, 3)
    lengths[pos] = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    midp = np.zeros((len(marked), 3))
    midp[pos] = ends.mean(axis=1)
    nl = np.linalg.norm(nsum, axis=1)
    nrm = nsum / np.where(nl > 0, nl, 1.0)[:, None]
    ok = nl > 1e-9
    if ok.any():
        midp[ok] = onto_own_past_walls(occluders, midp[ok], nrm[ok], 0.25 * lengths[ok])
    mids = np.full((k, 3, 3), np.nan)
    mids[split_edge] = midp[pos]
    # red-green: 1, 2 or 3 split edges -> 2, 3 or 4 triangles, winding kept
    out_t, out_i = [], []
    for i in range(k):
        s = split_edge[i]
        v = tri[i]
        if not s.any():
            out_t.append(v[None])
            out_i.append(i)
            continue
        m = mids[i]                       # m[j]: midpoint of edge (j, j+1)
        if s.all():
            kids = [[v[0], m[0], m[2]], [m[0], v[1], m[1]], [m[2], m[1], v[2]],
                    [m[0], m[1], m[2]]]
        elif s.sum() == 1:
            j = int(np.flatnonzero(s)[0])
            p0, p1, p2 = v[j], v[(j + 1) % 3], v[(j + 2) % 3]
            kids = [[p0, m[j], p2], [m[j], p1, p2]]
        else:
            j = int(np.flatnonzero(~s)[0])           # the unsplit edge (j, j+1)
            p0, p1, p2 = v[j], v[(j + 1) % 3], v[(j + 2) % 3]
            m12, m20 = m[(j + 1) % 3], m[(j + 2) % 3]
            # the shorter diagonal of the quadrilateral p0 p1 m12 m20: the same for both
            # copies of a double-sided patch (their vertex orders differ)
            if np.linalg.norm(m12 - p0) <= np.linalg.norm(m20 - p1):
                kids = [[p0, p1, m12], [p0, m12, m20], [m20, m12, p2]]
            else:
                kids = [[p0, p1, m20], [p1, m12, m20], [m20, m12, p2]]
        out_t.append(np.array(kids))
        out_i.extend([i] * len(kids))
    idx = np.array(out_i)
    new = np.concatenate(out_t)
    return SolverMesh(tri=new, rho=np.asarray(mesh.rho)[idx],
                      material=np.asarray(mesh.material)[idx], flipped=flipped[idx],
                      target_length=mesh.target_length)


def split_wall_crossings(mesh: SolverMesh, occluders, max_patches: int | None = None):
    """``(mesh, crossing)``: ``mesh`` with the patches that cross a wall split (module doc), at
    most :data:`MAX_LEVELS` rounds and, with ``max_patches``, while the patch count stays under
    it; ``crossing`` how many patches still cross one (0: none)."""
    cross = crossing_patches(mesh, occluders)
    for _ in range(MAX_LEVELS):
        if not cross.any():
            break
        grown = _split(mesh, cross, occluders)
        if max_patches is not None and len(grown) > max_patches:
            break
        mesh = grown
        cross = crossing_patches(mesh, occluders)
    return mesh, int(cross.sum())
