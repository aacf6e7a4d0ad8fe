"""Visibility between the solver's elements, traced against the exact input.

The solver mesh's chords cut through walls thinner than their sagitta (a teapot's 2 mm wall
under 10 cm patches: :mod:`.walls` splits what it can, not all): traced against the solver
mesh, a link between an element on the outside of a wall and one on its inside found no
triangle between their chords, and the cavity's elements gathered the lit outside's light (up
to 2.9 % of its exitance on a closed vessel, ``tests/test_hr_walls.py``, 0.2 % traced against
the input; under the Teapot's lid 4.6-6.6 lux where Radiance reads 0.3, 1.6-2.6 after).

:class:`InputSight` traces the links' shadow rays against the input instead, each endpoint
*lifted* first along its element's normal onto the input surface its root patch stands for --
the light of the patch is that surface's, and a chord point left inside the wall or the
vessel's solid would be shadowed by its own surface (a ball lit from outside). Which lift a
patch needs is found once per root patch from a lattice of points on it
(:func:`~.deviation.deviation_pattern`), so that the patches that need none cost no ray:

* on its input (planes), or with its input only *behind* it (a vessel's inside: its chords lie
  in the cavity, in front of the surface, and see what it sees): none;
* with its input ahead somewhere (the chords of a convex outside): the first surface ahead
  along the normal, if it faces like the patch (:func:`~.deviation.own_surface`) -- one ray a
  point;
* crossing a wall (:func:`~.walls.crossing_patches`): the nearest such surface past the far
  side of the wall (:func:`~.walls.onto_own_past_walls`) -- the first-surface rule would leave
  the chord's points that lie in the cavity there.

A point that finds no surface of its own stays where it is: traced from there against the
input, the wall it lies in shadows it both ways.
"""

from __future__ import annotations

import numpy as np

from .deviation import DEVIATION_REACH, authored_normals, deviation_pattern, own_surface
from .deviation import ray_epsilon
from .mesh import SolverMesh
from .walls import crossing_patches, onto_own_past_walls

__all__ = ["InputSight", "lift_modes", "ON_INPUT", "NONE", "AHEAD", "PAST_WALLS",
           "LIFT_BYTES_PER_RAY"]

#: A root patch has its input ahead when a lattice point finds it farther than this many ray
#: epsilons (:func:`~.deviation.ray_epsilon`): the float32 ray caster's noise on a plane.
ON_INPUT = 8.0
#: A lift lands on the first surface met along the normal if that faces within this cosine of
#: the patch (any surface not facing against it: a chamfer across a vessel's 90 degree rim meets
#: the face it leans toward at 70 degrees).
LIFT_COS = 0.2
#: Past a wall, the surface a lift lands on faces within this cosine of the patch: a crossing
#: patch of the Teapot's lid met a surface 63 degrees off nearer than its own lid underside.
PAST_COS = 0.5
#: Ray epsilons the ends of a segment are moved in front of their surfaces
#: (:meth:`InputSight.occluded`).
FRONT = 4.0
#: Lift modes of a root patch (module doc).
NONE, AHEAD, PAST_WALLS = 0, 1, 2
#: Extra working memory per shadow ray of a link-visibility batch when its endpoints are lifted
#: [bytes]: the cast subset's copies of both endpoints and the lift rays' hits (float64 points,
#: normals, distances, one endpoint at a time). Traced (tracemalloc, 16 rays on Teapot links
#: of F0 > 0): 292 B per ray against 170 through the solver mesh, which
#: :data:`~radiosity.memory.BYTES_PER_RAY` plans as 600; planned in that proportion.
LIFT_BYTES_PER_RAY = 400


def lift_modes(mesh: SolverMesh, occluders, reach: float) -> np.ndarray:
    """(n_patches,) int8: how :class:`InputSight` lifts the points of each root patch
    (:data:`NONE`, :data:`AHEAD`, :data:`PAST_WALLS`; module doc). ``reach`` [m]: the farthest
    a lattice point's own surface is looked for ahead along the patch normal."""
    tri = np.asarray(mesh.tri, float)
    k = len(tri)
    modes = np.zeros(k, np.int8)
    if k == 0 or occluders is None or not (reach > 0):
        return modes
    nrm = authored_normals(tri, np.zeros(k, bool))     # the patch's own facing, as meshed
    bary = deviation_pattern(3)
    m = len(bary)
    p = np.einsum("qj,kjc->kqc", bary, tri).reshape(-1, 3)
    nq = np.repeat(nrm, m, axis=0)
    dist = own_surface(occluders, p, nq, nq, reach, min_cos=LIFT_COS).reshape(k, m)
    ahead = (np.isfinite(dist) & (dist > ON_INPUT * ray_epsilon(occluders))).any(axis=1)
    modes[ahead] = AHEAD
    modes[crossing_patches(mesh, occluders)] = PAST_WALLS
    return modes


class InputSight:
    """The links' occluders (:func:`~.links.link_visibility`): the exact input ``occluders``,
    with :meth:`lift` moving the rays' endpoints onto the input surfaces their root patches
    stand for (module doc). ``reach`` [m]: how far a lift looks, either way (default
    :data:`~.deviation.DEVIATION_REACH` of the target edge)."""

    def __init__(self, mesh: SolverMesh, occluders, reach: float | None = None):
        self.input = occluders
        self.reach = (DEVIATION_REACH * float(mesh.target_length) if reach is None
                      else float(reach))
        #: (n_patches,) the lift mode of each root patch (:func:`lift_modes`)
        self.modes = lift_modes(mesh, occluders, self.reach)
        #: (n_patches,) [lm/m^2] the root patches' exitance the cluster samples are drawn by
        #: (:meth:`set_light`; None: by area)
        self.light = None
        self._cdf = None
        self.epsilon = getattr(occluders, "epsilon", 0.0)
        self.scale = getattr(occluders, "scale", 1.0)
        self.double_sided = getattr(occluders, "double_sided", None)

    def set_light(self, exitance) -> None:
        """Draw the cluster senders' samples by light, ``area x exitance`` (n_patches,)
        [lm/m^2] of the root patches -- the solve's current one. A link's one visibility
        stands for all of the cluster's light; drawn by area, a cluster holding the lit floor
        around a vessel's foot and the dark floor inside it (one normal bin) sent the floor's
        light into the vessel through samples that fell on the inner floor, seen from there."""
        self.light = None if exitance is None else np.maximum(np.asarray(exitance, float), 0.0)
        self._cdf = None

    def light_cdf(self, tree):
        """Cumulative light of the root patches in ``tree``'s order
        (:attr:`~.cluster.ClusterTree.cum_area`'s layout) for
        :meth:`~.cluster.ClusterTree.sample`, or None (by area)."""
        if self.light is None:
            return None
        if self._cdf is None or self._cdf[0] is not tree:
            w = np.diff(tree.cum_area) * self.light[tree.perm]
            self._cdf = (tree, np.concatenate([[0.0], np.cumsum(w)]))
        return self._cdf[1]

    def lift(self, points: np.ndarray, normals: np.ndarray, patch: np.ndarray) -> np.ndarray:
        """``points`` (..., 3) of root patches ``patch`` (...) moved along their unit
        ``normals`` onto the input surface they stand for (same shape); points of patches on
        their input and points that find no surface of their own are returned unmoved."""
        shape = np.shape(points)
        p = np.asarray(points, float).reshape(-1, 3)
        n = np.asarray(normals, float).reshape(-1, 3)
        mode = self.modes[np.asarray(patch, np.int64).reshape(-1)]
        out = p.copy()
        ahead = np.flatnonzero(mode == AHEAD)
        if len(ahead):
            t = own_surface(self.input, p[ahead], n[ahead], n[ahead], self.reach,
                            min_cos=LIFT_COS)
            out[ahead] += np.where(np.isfinite(t), t, 0.0)[:, None] * n[ahead]
        past = np.flatnonzero(mode == PAST_WALLS)
        if len(past):
            out[past] = onto_own_past_walls(self.input, p[past], n[past],
                                            np.full(len(past), self.reach), PAST_COS)
        return out.reshape(shape)

    def occluded(self, origins, targets, origin_normals, target_normals):
        """(k,) bool: the segments between (lifted, :meth:`lift`) ``origins`` and ``targets``
        (k, 3) blocked by the input, each end moved :data:`FRONT` ray epsilons along its
        element's unit normal first: in *front* of the surface it lies on, the side its light
        leaves or arrives by -- not toward the other end, as
        :meth:`~radiosity.visibility.Occluders.occluded` offsets them: lifted onto the two
        faces of a wall, a cavity point and a point outside whose chords faced each other were
        joined through the wall's inside."""
        eps = FRONT * ray_epsilon(self.input)
        o = np.asarray(origins, float) + eps * np.asarray(origin_normals, float)
        t = np.asarray(targets, float) + eps * np.asarray(target_normals, float)
        return self.input.occluded(o, t)
