"""The solver mesh against the exact input: its own occluders, and how far its patches lie off.

A remeshed curved surface is a set of chords *inside* the input surface: traced against the
input, the elements would shadow themselves. So the solver's own tests of its mesh (the
enclosure test, the gaps' facing distances) use its own triangles (:func:`mesh_occluders`); its
links trace against the input between points lifted onto it (:mod:`.sight`, :func:`onto_input`:
the chords cut through walls thinner than their sagitta); the final gather traces against the
input, from sender sample points lifted onto the input surface wherever their patch lies
behind it (:func:`patch_deviation` marks those patches, :func:`input_ahead` lifts each point),
and the elements' direct light is shadowed as the input shadows the points they stand for
(:func:`direct_on_input`).
"""

from __future__ import annotations

import numpy as np

from .mesh import SolverMesh

__all__ = ["mesh_occluders", "patch_deviation", "own_surface", "authored_normals", "ray_epsilon",
           "input_ahead", "onto_input", "direct_on_input", "DEVIATION_REACH", "DEVIATION_ORDER"]


def mesh_occluders(mesh: SolverMesh):
    """An Embree scene of the solver mesh's own triangles (front copies once)."""
    from radiosity.visibility import Occluders

    tri = mesh.tri[~np.asarray(mesh.flipped, bool)]
    return Occluders(tri.reshape(-1, 3), np.arange(3 * len(tri)).reshape(-1, 3))


#: Largest deviation of a root patch from its input surface that :func:`patch_deviation`
#: looks for, as a fraction of the target edge (the remesher keeps it under 0.05).
DEVIATION_REACH = 0.1


#: Order of the barycentric lattice :func:`patch_deviation` probes each patch at.
DEVIATION_ORDER = 6


def deviation_pattern(order: int) -> np.ndarray:
    """((order + 1)(order + 2) / 2, 3) barycentric points: the lattice ``(i, j, k) / order``
    (``i + j + k = order``), drawn 4 % toward the centroid so that none lies on an edge."""
    i, j = np.meshgrid(np.arange(order + 1), np.arange(order + 1), indexing="ij")
    keep = i + j <= order
    b = np.stack([i[keep], j[keep], order - i[keep] - j[keep]], 1) / order
    return 0.96 * b + 0.04 / 3


def patch_deviation(mesh: SolverMesh, occluders) -> np.ndarray:
    """(n_patches,) [m]: how far each root patch lies from the input surface it stands for.

    From the points of a barycentric lattice on each patch (:data:`DEVIATION_ORDER`: 28
    points; the distance to a faceted input is piecewise linear over the patch, and its
    largest lies anywhere -- 7 points found 0.6x the largest on the median patch of a torus,
    1/6 on one in ten, and the gather lost 2.3 % of its light to senders left behind the
    input) a ray is cast each way along its normal against the exact input (``occluders``),
    from just behind the point (a surface through it is met, at 0); the first surface met
    within :data:`DEVIATION_REACH` of the target edge is a candidate if it has the patch's
    authored orientation (normals within 60 degrees), else there is none that way: the lift
    must not pass through another surface first. It is the
    patch's *own* input surface only if its distance varies over the patch -- somewhere at
    most half its largest (a sphere's chord lies ~0 from it near the corners, its sagitta at
    the centroid; a simplified patch crosses its input) -- so a parallel surface nearby (the
    other plate of a gap, a slab over a floor) does not count. The deviation is the largest
    distance; 0 for patches on planar input.
    """
    tri = np.asarray(mesh.tri, float)
    k = len(tri)
    reach = DEVIATION_REACH * float(mesh.target_length)
    if k == 0 or not (reach > 0) or occluders is None:
        return np.zeros(k)
    flipped = np.asarray(mesh.flipped, bool)[:, None]
    authored = authored_normals(tri, mesh.flipped)
    nrm = np.where(flipped, -authored, authored)
    bary = deviation_pattern(DEVIATION_ORDER)
    m = len(bary)
    p = np.einsum("qj,kjc->kqc", bary, tri).reshape(-1, 3)
    nq = np.repeat(nrm, m, axis=0)
    na = np.repeat(authored, m, axis=0)
    dist = np.full(len(p), np.inf)
    ahead = np.zeros(len(p), bool)
    for sign in (1.0, -1.0):
        t = own_surface(occluders, p, sign * nq, na, reach)
        ahead = np.where(t < dist, sign > 0, ahead)
        dist = np.minimum(dist, t)
    dist = np.where(np.isfinite(dist), dist, 0.0).reshape(k, m)
    far = dist.max(axis=1)
    own = dist.min(axis=1) <= 0.5 * far
    # only input *in front* of the patch can block what it sends; input behind it (a sphere's
    # chords seen from inside) never does, and pulling senders toward a receiver there would
    # carry them through the input surface (a grazing sender on an integrating sphere's wall
    # then shone through its own wall onto a point outside)
    dev = np.where(ahead.reshape(k, m), dist, 0.0).max(axis=1)
    return np.where(own, dev, 0.0)



def authored_normals(tri: np.ndarray, flipped: np.ndarray) -> np.ndarray:
    """(k, 3) unit normals of solver triangles ``tri`` (k, 3, 3) as their input was authored: a
    ``flipped`` (back) copy of a double-sided surface reversed."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
    return np.where(np.asarray(flipped, bool)[:, None], -n, n)


def ray_epsilon(occluders) -> float:
    """Offset [m] behind a point from which a ray meets a surface through the point: the
    occluders' endpoint epsilon, at least 1e-7 of the scene's size."""
    return float(max(getattr(occluders, "epsilon", 0.0),
                     1e-7 * max(getattr(occluders, "scale", 1.0), 1e-3)))


def own_surface(occluders, points: np.ndarray, directions: np.ndarray, facing: np.ndarray,
                reach, eps: float | None = None, min_cos: float = 0.5) -> np.ndarray:
    """(k,) [m]: distance along unit ``directions`` from each point to the first input surface
    met from just behind it (a surface through the point is met at 0) within ``reach``, if that
    faces like ``facing`` (cosine > ``min_cos``; either way on a double-sided triangle,
    ``occluders.double_sided``: the solver's back copy of it faces the other way); inf where
    there is none. The first surface or none: a floor patch reaching under a thin-walled box
    meets the box's bottom first, touching it, not the box's inner floor 2 mm up (lifted to
    that, the floor shone into the box)."""
    eps = ray_epsilon(occluders) if eps is None else eps
    hit = occluders.intersect(points - eps * directions, directions, reach + eps, full=True)
    cos = np.einsum("ij,ij->i", hit.normal, facing)
    two = getattr(occluders, "double_sided", None)
    if two is not None and len(two):
        back = two[np.clip(hit.primitive, 0, None)] & (hit.primitive >= 0)
        cos = np.where(back, np.abs(cos), cos)
    own = np.isfinite(hit.t) & (cos > min_cos)
    return np.where(own, np.maximum(hit.t - eps, 0.0), np.inf)


def input_ahead(occluders, points: np.ndarray, normals: np.ndarray, reach) -> np.ndarray:
    """(k,) [m]: how far each sender sample point lies behind the input surface it stands for,
    along its unit normal, within ``reach`` [m] (a number or one per point; :func:`own_surface`
    ahead; 0 where there is none): the height the
    gather lifts it by, so that its own input surface cannot shadow it. Per point, not the
    patch's largest: lifted by that, the points of a saddle patch (a torus's inner equator)
    floated above the convex input and were seen past it (unit exitance gathered up to 1.03)."""
    p = np.asarray(points, float).reshape(-1, 3)
    n = np.asarray(normals, float).reshape(-1, 3)
    reach = np.broadcast_to(np.asarray(reach, float), (len(p),))
    if not len(p) or occluders is None or not np.any(reach > 0):
        return np.zeros(len(p))
    t = own_surface(occluders, p, n, n, reach)
    return np.where(np.isfinite(t), t, 0.0)


def onto_input(occluders, points: np.ndarray, normals: np.ndarray, reach: float,
               min_cos: float = 0.5) -> np.ndarray:
    """(k, 3): each point of a solver element moved along its unit normal onto the input
    surface it stands for -- the first surface met either way from just behind it (within
    ``reach`` [m]) if that faces like the element (cosine > ``min_cos``), the nearer of the two
    ways -- or left where it is (planar input: it is already there)."""
    p = np.asarray(points, float).reshape(-1, 3)
    n = np.asarray(normals, float).reshape(-1, 3)
    if not len(p) or occluders is None or not (reach > 0):
        return p
    best = np.full(len(p), np.inf)
    step = np.zeros(len(p))
    for sign in (1.0, -1.0):
        t = own_surface(occluders, p, sign * n, n, reach, min_cos=min_cos)
        better = t < best
        best = np.where(better, t, best)
        step = np.where(better, sign * t, step)
    return p + step[:, None] * n


def direct_on_input(direct, occluders, reach: float):
    """The solver elements' direct light [lux]: ``direct(points, normals, occluders=None)``
    unshadowed on the element (so the flux onto a closed solver surface is the lamp's), times
    the share of it the *input* lets through at the input point the element stands for
    (:func:`onto_input`: ``direct`` there with ``occluders`` over ``direct`` there unshadowed;
    a soft shadow's fraction, not only 0 or 1). Not the solver mesh's own shadows: where the mesh
    is coarser than what shades it -- a lid's overhanging rim cut off by its chords -- its own
    triangles let the lamp see the vessel's rim under the lid, and that light went into the
    vessel; and not both (an area luminaire's penumbra counted twice lost 10 % of the light
    reflected by the Teapot)."""
    def on_input(points, normals):
        e = np.asarray(direct(points, normals, occluders=None), float)
        lit = np.flatnonzero(e > 0)
        if len(lit):
            q = onto_input(occluders, points[lit], normals[lit], reach)
            shadowed = np.asarray(direct(q, normals[lit], occluders=occluders), float)
            free = np.asarray(direct(q, normals[lit], occluders=None), float)
            e[lit] *= np.where(free > 0, np.clip(shadowed / np.where(free > 0, free, 1.0),
                                                 0.0, 1.0), 0.0)
        return e

    return on_input
