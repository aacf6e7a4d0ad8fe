"""Hierarchical radiosity solve: refine links until the error estimate meets the target.

Quantities (photometric, SI): direct illuminance ``Ed`` [lux] on each leaf (from the caller's
shadowed ``direct`` callable), indirect illuminance ``H`` [lux], exitance ``B = rho (Ed + H)``
[lm/m^2]. Light is gathered over links (see :mod:`.links`), pushed down the element quadtrees and
pulled up (area-weighted means) to elements and clusters.

:class:`HierarchicalSolver` is the loop, one job per step:

* :meth:`~HierarchicalSolver.assemble` -- the round's leaf transport ``G``
  (:class:`~.transport.TransportOperator`, ``matvec`` / ``rmatvec``) from the links;
* :meth:`~HierarchicalSolver.solve` -- the linear system on the leaves,
  ``(I - diag(rho) G) x = rho Ed``, by restarted GMRES (scipy) in the area inner product -- a
  Krylov method, so reflectance 0.95 converges in tens of matrix-vector products instead of the
  hundreds a Jacobi / Gauss-Seidel sweep would need;
* :meth:`~HierarchicalSolver.estimate_errors` -- the error parts
  (:class:`~.error_estimate.ErrorEstimate`: links, direct light, residual);
* :meth:`~HierarchicalSolver.refine` -- re-test, open or split where the errors are largest
  (:mod:`.refine`), then the new links' form factors and visibility.

It starts from clusters (Barnes-Hut links between the root patches, :mod:`.cluster`) on a
hierarchy already split where the direct light varies, and stops when ``estimate <=
error_target`` or nothing can be refined. Cluster links move light per (node, normal bin)
(:mod:`.transport`); the transport of *enclosed* leaves (every hemisphere ray hits the scene,
:mod:`.enclosure`) is normalised to sum to one both ways -- the exact identities of a closed
room, so the quadrature's net error is not amplified by ``1 / (1 - rho)`` and absorbed = emitted.

With ``importance_points`` (sensor positions and normals) the error of each link is weighted by
the importance of its receiver (Smits, Arvo & Salesin 1992): how much the sensors' indirect
illuminance changes per unit exitance of that element, found by an adjoint solve. Refinement then
concentrates where the sensors look.

Visibility between elements is passed in (``visibility``, :func:`~.links.link_visibility` by
default): every link's visible fraction -- new links and re-tests -- goes through it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.sparse.linalg import LinearOperator, gmres

from .. import memory
from ..memory import peak_resident_bytes
from .cluster import ClusterTree, initial_links
from .deviation import DEVIATION_REACH, direct_on_input, mesh_occluders, patch_deviation
from .direct_light import DirectLight, with_occluders
from .elements import Elements
from .enclosure import ENCLOSURE_RAYS, enclosed_patches
from .error_estimate import ERROR_OF, ErrorEstimate, Sensors, estimate_errors
from .gaps import FLOOR as GAP_FLOOR
from .gaps import GAP_LINK_RAYS, GapErrors
from .gather import SenderTables
from .links import LinkSet, evaluate_links, link_bytes, link_visibility
from .mesh import SolverMesh, build_solver_mesh, scene_arrays
from .oracle import CONFIRM_RAYS
from .refine import Refiner, warm_start
from .sight import InputSight
from .transport import N_BINS, TransportOperator, bin_pull_matrix, cluster_pull_matrix
from .walls import split_wall_crossings

#: Splitting the patches that cross thin walls (:mod:`.walls`) may grow the solver mesh to
#: this many times its patches, no more.
WALL_PATCHES = 2

__all__ = ["solve_indirect", "HierarchicalSolver", "SolverSettings", "RoundSolution",
           "RadiositySolution", "SolveStats", "mesh_occluders", "patch_deviation"]


#: Largest Barnes-Hut opening ratio the initial links are raised to under memory pressure (a
#: cluster link then accepted at a distance of its size), in steps of :data:`THETA_STEP`.
THETA_MAX = 1.0
THETA_STEP = 1.25

#: The loop stops as *stalled* when over the last :data:`STALL_ROUNDS` rounds the estimate fell
#: by less than :data:`STALL_GAIN` of the round before them while the elements grew by less than
#: :data:`STALL_GROWTH`: rounds of re-tests that no longer buy error (the Teapot ran its 40-round
#: budget at 3.3 %, rounds 23-40 adding 316 of 128 k elements). Both conditions: while the
#: elements grow the estimate may rise for a few rounds (a coarse receiver's spread shows once it
#: splits; a 1 cm gap's rose over rounds 3-7 while its elements doubled), and while it falls the
#: rounds pay however few elements they add.
STALL_ROUNDS = 5
STALL_GAIN = 0.05
STALL_GROWTH = 0.02


@dataclass
class SolveStats:
    """What the solve spent and the error it reached."""

    root_patches: int = 0
    #: area share of the root patches found enclosed (form factors normalised to 1)
    enclosed_fraction: float = 0.0
    elements: int = 0
    leaves: int = 0
    links: int = 0
    cluster_links: int = 0
    rays: int = 0
    iterations: int = 0
    rounds: int = 0
    error_estimate: float = float("inf")
    #: the estimate by part (:meth:`ErrorEstimate.shares`)
    error_parts: dict = field(default_factory=dict)
    converged: bool = False
    stop_reason: str = ""
    #: root patches still crossing the far side of a thin wall after splitting (:mod:`.walls`)
    wall_crossings: int = 0
    #: per round ``[elements, links, estimate, seconds]``: the estimate before that round's
    #: refinement, the round's wall time [s] (its solve, estimate and refinement)
    round_log: list = field(default_factory=list)
    times: dict = field(default_factory=dict)
    peak_memory_mb: float = 0.0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _peak_mb() -> float:
    return peak_resident_bytes() / 2**20


def stalled(round_log: list, rounds: int = STALL_ROUNDS, gain: float = STALL_GAIN,
            growth: float = STALL_GROWTH) -> str | None:
    """The stop reason when refinement stopped buying error (:data:`STALL_ROUNDS`), else None.

    ``round_log``: per round ``[elements, links, estimate, ...]`` (:attr:`SolveStats.round_log`).
    The last ``rounds`` rounds are measured against the round before them (not the best ever:
    an estimate that first rose, as a gap's does while its links are found, and then fell back
    by 40 % within the window is still being bought down)."""
    if len(round_log) <= rounds:
        return None
    n0, start = round_log[-rounds - 1][0], round_log[-rounds - 1][2]
    best_since = min(r[2] for r in round_log[-rounds:])
    n = round_log[-1][0]
    if best_since > (1.0 - gain) * start and n < (1.0 + growth) * n0:
        est = round_log[-1][2]
        fell = (f"lowered it {100 * (1 - best_since / start):.2g} %"
                if best_since < start else "did not lower it")
        return (f"estimate stalled at {100 * est:.3g} % (the last {rounds} rounds {fell} and "
                f"added {n - n0} elements)")
    return None


class RadiositySolution:
    """The converged hierarchy: element exitances, links, and the final gather.

    Attributes
    ----------
    elements : :class:`~radiosity.hr.elements.Elements`; clusters : :class:`ClusterTree`.
    B_elem (n,) mean exitance of every element [lm/m^2]; B_node (m,) of every cluster node.
    leaves (L,) leaf ids; Ed_leaf, H_leaf (L,) direct / indirect illuminance [lux].
    stats : :class:`SolveStats`; error_estimate : relative error estimate of indirect light.
    """

    def __init__(self, mesh, elem, clusters, links, leaves, Ed_leaf, H_leaf, B_elem, B_node,
                 Bmin_elem, Bmax_elem, occluders, stats, solver_occluders=None, deviation=None,
                 apertures=None, unseen_openings: int = 0, Ed_vertex=None):
        self.mesh = mesh
        self.elements = elem
        self.clusters = clusters
        self.links = links
        self.leaves = leaves
        self.Ed_leaf = Ed_leaf
        self.H_leaf = H_leaf
        self.B_elem = B_elem
        self.B_node = B_node
        self.Bmin_elem = Bmin_elem
        self.Bmax_elem = Bmax_elem
        #: the exact input geometry: visibility of texels and sensors (the final gather)
        self.occluders = occluders
        #: the solver mesh's own: visibility between its elements (links, their direct light)
        self.solver_occluders = occluders if solver_occluders is None else solver_occluders
        #: (n_roots,) [m] how far each root patch lies from the input surface it stands for
        #: (:func:`patch_deviation`); the gather lifts the sample points of a sender lying
        #: behind its input onto it (:func:`~radiosity.hr.deviation.input_ahead`)
        self.deviation = deviation
        #: small openings of the input (:mod:`.apertures`), integrated by the gather; when
        #: there are any, ``occluders`` is the input with them closed
        self.apertures = apertures
        #: small openings found but not integrated (``solve_indirect(apertures=False)``): the
        #: gather's error estimate then counts wholly blocked senders as unresolved
        self.unseen_openings = int(unseen_openings)
        #: (n, 3) [lux] each element's direct light at its vertices less its mean (the linear
        #: fit through its rule's points, :meth:`DirectLight.vertex_deviation`): the gather
        #: integrates it over senders near the point (None: each element's light uniform)
        self.Ed_vertex = Ed_vertex
        self.stats = stats
        #: the final gather's tables of the senders, built on first use
        self.senders = SenderTables(elem, clusters)

    @property
    def error_estimate(self) -> float:
        return self.stats.error_estimate

    @property
    def emitted_flux(self) -> float:
        """Direct flux reaching the solver's surfaces, ``sum A Ed`` [lm]."""
        a = self.elements.area[self.leaves]
        return float((a * self.Ed_leaf).sum())

    @property
    def absorbed_flux(self) -> float:
        """``sum A (1 - rho)(Ed + H)`` over the leaves [lm]."""
        a = self.elements.area[self.leaves]
        rho = self.elements.rho[self.leaves]
        return float((a * (1 - rho) * (self.Ed_leaf + self.H_leaf)).sum())

    def gather(self, points: np.ndarray, normals: np.ndarray, **kw) -> np.ndarray:
        """Indirect illuminance [lux] at points ``(k, 3)`` [m] facing unit ``normals`` (k, 3).

        See :func:`radiosity.hr.gather.gather`.
        """
        from .gather import gather

        return gather(self, points, normals, **kw)


@dataclass(frozen=True)
class SolverSettings:
    """The knobs of :class:`HierarchicalSolver` (see :func:`solve_indirect` for each)."""

    #: relative error target (of the indirect light, or of the total: ``error_of``)
    error_target: float = 0.02
    #: without sensors, what ``error_target`` is relative to
    #: (:data:`~.error_estimate.ERROR_OF`): ``"indirect"`` the flux-weighted indirect light,
    #: ``"total"`` the area-weighted mean of each surface's total illuminance relative to itself
    error_of: str = "indirect"
    #: Barnes-Hut opening ratio of the initial cluster links
    theta: float = 0.5
    #: shadow rays per new link
    n_rays: int = 4
    #: element subdivision limits: levels below a root patch, smallest radius [m] (None: 1e-4
    #: of the scene diagonal)
    max_level: int = 8
    min_radius: float | None = None
    max_rounds: int = 40
    max_links: int = 30_000_000
    #: relative resolution of the ``direct`` callable's own quadrature
    direct_resolution: float = 0.0
    #: refine the surfaces of thin gaps for their relative error (:mod:`.gaps`); off, the
    #: estimate still reports it (issue 10: on by default)
    refine_gaps: bool = True


@dataclass
class RoundSolution:
    """The linear solve of one round, on that round's leaves.

    ``x`` (L,) leaf exitance [lm/m^2]; ``H_leaf`` (L,) their gathered indirect illuminance
    [lux]; ``resid`` (L,) the residual ``rho Ed - (I - diag(rho) G) x`` [lm/m^2]; ``B_elem``,
    ``Bmin_elem``, ``Bmax_elem`` (n_elem,) the mean, min and max leaf exitance under every
    element; ``B_node`` (nodes,) every cluster node's mean.
    """

    x: np.ndarray
    H_leaf: np.ndarray
    resid: np.ndarray
    B_elem: np.ndarray
    B_node: np.ndarray
    Bmin_elem: np.ndarray
    Bmax_elem: np.ndarray


class HierarchicalSolver:
    """The hierarchical radiosity loop on a solver mesh (module doc).

    Parameters
    ----------
    mesh : :class:`~radiosity.hr.mesh.SolverMesh`.
    direct : ``(points (k,3) [m], unit normals (k,3)) -> lux (k,)``, the shadowed direct light
        on the solver's elements (:func:`~.direct_light.with_occluders` binds occluders).
    occluders : :class:`radiosity.visibility.Occluders` for visibility between the elements
        (links, the enclosure test), or None when nothing can be occluded.
    settings : :class:`SolverSettings`.
    seed : seeds the stratified shadow-ray rotations.
    sensors : optional ``(points (s,3) [m], normals (s,3)[, direct lux (s,)])``: refinement
        driven by their importance (then the direct-light pre-refinement is left to the loop);
        with their direct light the error target is one of their total light.
    gather_occluders, deviation, apertures, unseen_openings : what the final gather of the
        :class:`RadiositySolution` traces against (the input), each root patch's deviation from
        it (:func:`~.deviation.patch_deviation`), the small openings it integrates
        (:mod:`.apertures`) and how many it does not; the sensors use the same.
    visibility : ``(elements, clusters, recv, send, occluders, n_rays, rng) -> vis (L,)``, the
        links' visible fraction (:func:`~.links.link_visibility`).
    link_occluders : what the links' visibility traces against (default ``occluders``; a
        remeshed scene's: the input, :class:`~.sight.InputSight`).
    progress : optional callable receiving one-line progress messages.
    started : :func:`time.perf_counter` value the ``total`` time counts from (default: now).

    Use :meth:`run`, or the steps: :meth:`start`, then per round :meth:`assemble`,
    :meth:`solve`, :meth:`estimate_errors`, :meth:`refine`.
    """

    def __init__(self, mesh: SolverMesh, direct: Callable[..., np.ndarray], occluders,
                 settings: SolverSettings = SolverSettings(), *, seed: int = 0, sensors=None,
                 gather_occluders=None, deviation=None, apertures=None, unseen_openings: int = 0,
                 visibility=link_visibility, progress: Callable[[str], None] | None = None,
                 started: float | None = None, link_occluders=None):
        self._started = time.perf_counter() if started is None else started
        self.mesh = mesh
        self.settings = settings
        self.occluders = occluders
        self.gather_occluders = gather_occluders
        self.deviation = deviation
        self.apertures = apertures
        self.unseen_openings = int(unseen_openings)
        self.visibility = visibility
        self.link_occluders = occluders if link_occluders is None else link_occluders
        self.say = progress or (lambda msg: None)
        self.rng = np.random.default_rng(seed)
        self.stats = SolveStats()
        self.times = self.stats.times
        self.elements = elem = Elements(mesh.tri, mesh.rho)
        if not (elem.area > 0).all():
            raise ValueError("solver mesh has zero-area triangles")
        self.stats.root_patches = elem.n_roots
        min_radius = settings.min_radius
        if min_radius is None:
            diag = float(np.linalg.norm(np.ptp(mesh.tri.reshape(-1, 3), axis=0)))
            min_radius = 1e-4 * diag
        self.refiner = Refiner(elem, settings.error_target, settings.max_level, min_radius,
                               settings.max_links, refine_gaps=settings.refine_gaps)
        self.direct = DirectLight(elem, direct, settings.direct_resolution)
        self.sensor_points = None
        if sensors is not None:
            ip, inn, *ed = sensors
            self.sensor_points = (np.asarray(ip, float).reshape(-1, 3),
                                  np.asarray(inn, float).reshape(-1, 3),
                                  np.asarray(ed[0], float).reshape(-1) if ed else None)
        self.clusters: ClusterTree | None = None
        self.links: LinkSet | None = None
        self.sensors: Sensors | None = None
        self.gaps: GapErrors | None = None
        #: the next solve's start values (None: ``rho Ed``), set by :meth:`refine`
        self.x_start: np.ndarray | None = None
        #: GMRES relative tolerance, tightened when the residual matters to the estimate
        self.gmres_rtol = min(1e-3, 0.05 * settings.error_target)

    # ------------------------------------------------------------------------ the loop
    def run(self) -> "RadiositySolution":
        """:meth:`start`, then rounds of assemble, solve, estimate and refine until the target
        is met or a budget (rounds, links, element size floors) stops it."""
        s = self.settings
        stats = self.stats
        self.start()
        for rnd in range(s.max_rounds):
            stats.rounds = rnd + 1
            t_round = t0 = time.perf_counter()
            op = self.assemble()
            sol = self.solve(op)
            self.times["solve"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            errors = self.estimate_errors(op, sol)
            est = errors.relative
            stats.error_estimate = est
            stats.error_parts = errors.shares()
            self.times["estimate"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            stats.round_log.append([int(self.elements.n), int(len(self.links)), float(est)])
            self.say(f"round {rnd + 1}: {self.elements.n} elements, {len(self.links)} links, "
                     f"estimate {est:.4g}")
            if errors.norm <= 0 and (sol.x < 0).any():
                # no norm because the solution is not physical (dirty_1e5 at round 9: GMRES
                # returned exitances down to -20 214 lm/m^2, the mean total illuminance came out
                # <= 0, and the estimate read 5e-5, "target reached"); a norm of 0 otherwise
                # means no light reaches anything that reflects it: nothing to solve
                stop = (f"estimate undefined: the linear solve returned negative exitance "
                        f"(down to {float(sol.x.min()):.3g} lm/m^2 at "
                        f"{int((sol.x < 0).sum())} leaves)")
            elif est <= s.error_target or errors.norm <= 0:
                stats.converged = True
                stop = "error target reached"
            elif len(self.links) > s.max_links:
                stop = f"link budget ({s.max_links}) exhausted"
            elif rnd == s.max_rounds - 1:
                stop = f"round budget ({s.max_rounds}) exhausted"
            else:
                stop = stalled(stats.round_log)
                if stop and errors.gap is not None and errors.gap.estimate >= est:
                    stop += " - set by the thin gaps' relative error"
                stop = stop or self.refine(op, sol, errors, started=t0)
            if stop:
                if stats.wall_crossings:
                    # the estimate cannot see light through a wall the mesh crosses
                    stop += (f"; {stats.wall_crossings} solver patches still cross a thin "
                             f"wall (light may leak through it)")
                stats.stop_reason = stop
                self.times["refine"] += time.perf_counter() - t0
                stats.round_log[-1].append(time.perf_counter() - t_round)
                break
            stats.round_log[-1].append(time.perf_counter() - t_round)
        return self.solution(op, sol)

    def start(self) -> None:
        """The direct light on the root patches (split where it varies, unless sensors drive
        the refinement), the cluster tree, the initial links and the enclosure test."""
        elem, s, stats = self.elements, self.settings, self.stats
        t0 = time.perf_counter()
        self.direct.evaluate(np.arange(elem.n))
        self.direct.probe_roots()
        # with sensors, the importance-weighted direct error of the refinement loop does it
        # instead, so that what the sensors do not see stays coarse. Not for a target on every
        # surface's total light: left to the loop, an open scene's ground stayed coarse
        # (test_hr_open's: 500 instead of 5500 elements at 1 %, mean error 0.55 % instead of
        # 0.32 %) and the faces beside it lit only by it read 11 % off instead of 7 %
        self.refiner.refine_direct(self.direct, 0 if self.sensor_points is not None
                                   else s.max_level)
        self.times["direct"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        nr = elem.n_roots
        self.clusters = clusters = ClusterTree(self.mesh.tri, elem.normal[:nr], elem.area[:nr])
        r, sd = self._initial_links(clusters, s.theta)
        self.times["link"] = time.perf_counter() - t0
        self.say(f"initial links: {len(r)}")
        if self.sensor_points is not None:
            pts, nrm, ed = self.sensor_points
            self.sensors = Sensors(pts, nrm, occluders=self.gather_occluders, direct=ed,
                                   cluster_pull=cluster_pull_matrix(clusters),
                                   deviation=self.deviation, apertures=self.apertures)
        #: (nodes * N_BINS x root patches) the directional cluster pull (:mod:`.transport`)
        self.bin_pull = bin_pull_matrix(clusters, elem.normal[:nr])
        #: the surfaces seen from nearer than their size (:mod:`.gaps`)
        self.gaps = GapErrors(elem, self.occluders, self.gather_occluders)
        #: bool per root patch (:func:`~.enclosure.enclosed_patches`), close-facing ones left
        #: out: a gap's light reaches the room through cluster links whose members share one
        #: visibility, so their transport's column sums are no quadrature noise to normalise
        #: away (kept in, a 5 cm gap read +85 % deep inside; left out, +12 %)
        self.enclosed = (enclosed_patches(elem, self.occluders, self.rng)
                         & ~self.gaps.facing_roots)
        stats.enclosed_fraction = float(np.average(self.enclosed, weights=elem.area[:nr]))
        stats.rays += nr * ENCLOSURE_RAYS if self.occluders is not None else 0

        self.links = LinkSet(clusters.n_nodes * N_BINS)
        t0 = time.perf_counter()
        self._link_light(elem.rho[:nr] * self.direct.Ed[:nr])
        self._add_links(r, sd)
        self.times["formfactor"] = time.perf_counter() - t0
        self.times["solve"] = 0.0
        self.times["refine"] = 0.0
        self.times["estimate"] = 0.0

    # ------------------------------------------------------------------------ the steps
    def assemble(self) -> TransportOperator:
        """The leaf transport of the current hierarchy and links."""
        return TransportOperator(self.elements, self.clusters, self.links, self.bin_pull,
                                 self.enclosed)

    def solve(self, op: TransportOperator) -> RoundSolution:
        """Solve ``(I - diag(rho) G) x = rho Ed`` on ``op``'s leaves, from :attr:`x_start`."""
        leaves, rho_l, area_l = op.leaves, op.rho, op.area
        b = rho_l * self.direct.Ed[leaves]
        # GMRES minimises the residual in the area inner product (sum A r^2, which bounds the
        # estimate's sum A |r|): unweighted, it is dominated by tiny leaves under a light's hot
        # spot (a light 1 cm from a ceiling refined without end: 1.95 M elements, estimate 3.4)
        # -- and in the unknowns y = sqrt(A) x (a similarity: the operator keeps the spectrum of
        # I - rho G, clustered around 1; W (I - rho G) alone spreads it over the leaves' area
        # range, and GMRES took hundreds of iterations a round on the Teapot)
        w_res = np.sqrt(area_l)
        x0 = b.copy() if self.x_start is None else self.x_start
        w_res = w_res * self._gap_scale(leaves, area_l, x0)

        def system(x):
            return x - rho_l * op.matvec(x)

        lin = LinearOperator(op.shape, matvec=lambda y: w_res * system(y / w_res), dtype=float)
        count = [0]
        y, _ = gmres(lin, w_res * b, x0=w_res * x0, rtol=self.gmres_rtol, atol=0.0,
                     restart=60, maxiter=50,
                     callback=lambda _r: count.__setitem__(0, count[0] + 1),
                     callback_type="pr_norm")
        x = y / w_res
        self.stats.iterations += count[0]
        H_leaf = op.matvec(x)
        resid = b - (x - rho_l * H_leaf)
        B_elem, B_node = op.pull(x)
        Bmin, Bmax = op.tree.minmax(x)
        return RoundSolution(x=x, H_leaf=H_leaf, resid=resid, B_elem=B_elem, B_node=B_node,
                             Bmin_elem=Bmin, Bmax_elem=Bmax)

    def _gap_scale(self, leaves: np.ndarray, area_l: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """(L,) extra weight of each leaf's residual in the linear solve: 1, and on the
        surfaces of thin gaps (:mod:`.gaps`) the room's mean exitance over the leaf's own
        (floored at :data:`~.gaps.FLOOR` of the largest), times ``sqrt(room area / gap area)``.

        A gap's light is a tiny part of the room's: a residual small for the room is all of a
        gap's (a 1 cm gap 10 cm deep read 2x its light, unchanged by any refinement of its
        links, because GMRES met its tolerance before it moved the gap's exitances). Weighted
        so, each gap leaf's residual counts relative to its own exitance -- a diagonal
        similarity, so the solution is the same, only what "converged" means changes."""
        out = np.ones(len(leaves))
        g = self.gaps
        if g is None or not g.active or len(leaves) == 0:
            return out
        on = g.close_roots[self.elements.root[leaves]]
        if not on.any() or on.all():
            return out
        x_ref = float(np.average(np.abs(x0[~on]), weights=area_l[~on]))
        if not x_ref > 0:
            return out
        floor = GAP_FLOOR * float(np.abs(x0).max())
        rel = x_ref / np.maximum(np.abs(x0[on]), max(floor, 1e-300))
        out[on] = np.maximum(1.0, rel * np.sqrt(area_l[~on].sum() / area_l[on].sum()))
        return out

    def estimate_errors(self, op: TransportOperator, sol: RoundSolution) -> ErrorEstimate:
        """The error parts of the round (:func:`~.error_estimate.estimate_errors`)."""
        leaves = op.leaves
        return estimate_errors(self.elements, self.clusters, self.links, op, sol,
                               self.direct.Ed[leaves], self.direct.dEd[leaves], self.bin_pull,
                               self.sensors, self.gaps, error_of=self.settings.error_of)

    def refine(self, op: TransportOperator, sol: RoundSolution, errors: ErrorEstimate,
               started: float | None = None) -> str | None:
        """Refine the largest errors (:meth:`.Refiner.plan`): re-test, open and split, evaluate
        the new elements' direct light and the new links; the next solve starts from ``sol``.
        Returns the reason to stop when nothing can be refined, else None. ``started``: the
        :func:`time.perf_counter` value the ``refine`` time counts from (default: now)."""
        t0 = time.perf_counter() if started is None else started
        elem, links = self.elements, self.links
        # the residual is not refined away but iterated away: tighten the next solve instead
        if errors.residual > 0.2 * self.settings.error_target * errors.norm:
            self.gmres_rtol = max(1e-12, 0.1 * self.gmres_rtol)
        plan = self.refiner.plan(links, errors, op.leaves)
        if isinstance(plan, str):
            return plan
        self._link_light(sol.B_elem[:elem.n_roots])
        self._retest(plan.retest)
        n_before = elem.n
        new_r, new_s = self.refiner.split(links, self.clusters, plan)
        self.direct.evaluate(np.arange(n_before, elem.n))
        keep = np.ones(len(links), bool)
        keep[plan.replaced] = False
        # links confirmed blocked carry nothing: drop them
        dead = np.flatnonzero(keep & (links.vis <= 0) & (links.nray >= CONFIRM_RAYS))
        if self.gaps is not None and len(dead):
            # (into a gap's faces from beyond it: only after more rays, :meth:`.GapErrors.confirm`)
            self.stats.rays += self.gaps.confirm(
                elem, self.clusters, links, self.gaps.unconfirmed(elem, self.clusters, links, dead),
                self.visibility, self.link_occluders, self.rng)
            dead = dead[links.vis[dead] <= 0]
            code = links.send[dead]
            B_s = np.where(code >= 0, sol.B_elem[np.maximum(code, 0)],
                           sol.B_node[np.maximum(-1 - code, 0)])
            self.gaps.dropped(elem, self.clusters, links, dead, B_s)
        keep[dead] = False
        links.keep(keep)
        self.times["refine"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        if len(new_r):
            self._add_links(new_r, new_s)
        self.times["formfactor"] += time.perf_counter() - t0
        self.x_start = warm_start(elem, op.leaves, sol.x, n_before)
        return None

    def solution(self, op: TransportOperator, sol: RoundSolution) -> "RadiositySolution":
        """The :class:`RadiositySolution` of the last round (and the final stats)."""
        stats, elem, links = self.stats, self.elements, self.links
        stats.elements = elem.n
        stats.leaves = len(op.leaves)
        stats.links = len(links)
        stats.cluster_links = int((links.send < 0).sum())
        self.times["total"] = time.perf_counter() - self._started
        stats.peak_memory_mb = _peak_mb()
        self.say(f"solved: estimate {stats.error_estimate:.4g}, {stats.elements} elements, "
                 f"{stats.links} links, {stats.rays} rays")
        return RadiositySolution(self.mesh, elem, self.clusters, links, op.leaves,
                                 self.direct.Ed[op.leaves].copy(), sol.H_leaf, sol.B_elem,
                                 sol.B_node, sol.Bmin_elem, sol.Bmax_elem, self.gather_occluders,
                                 stats, solver_occluders=self.occluders,
                                 deviation=self.deviation, apertures=self.apertures,
                                 unseen_openings=self.unseen_openings,
                                 Ed_vertex=self.direct.vertex_deviation(np.arange(elem.n)))

    # ------------------------------------------------------------------------ visibility
    def _initial_links(self, clusters: ClusterTree, theta: float):
        """The Barnes-Hut links of the root patches (:func:`~.cluster.initial_links`), planned
        before any is evaluated: under the memory plan in force, when their planned memory
        (:func:`~.links.link_bytes`) exceeds :data:`~radiosity.memory.LINK_SHARE` of the
        headroom, the opening ratio is raised (fewer, coarser cluster links: the refinement
        opens them where it matters, within its link budget) up to :data:`THETA_MAX`, and the
        plan's summary says so; beyond that, one line (:class:`~radiosity.memory.MemoryBudgetError`)
        names the phase, the need and the limit -- before minutes of form factors."""
        elem = self.elements
        nr = elem.n_roots
        args = (clusters, elem.centroid[:nr], elem.normal[:nr], elem.radius[:nr], elem.verts[:nr])
        r, sd = initial_links(*args, theta=theta)
        plan = memory.active()
        if plan is None:
            return r, sd
        memory.trim()  # what the mesh build and the direct light freed is not held
        need = first = link_bytes(clusters, sd)
        n_first = len(r)
        room = memory.LINK_SHARE * plan.headroom()
        th = theta
        while need > room and th < THETA_MAX:
            th = min(THETA_MAX, th * THETA_STEP)
            r, sd = initial_links(*args, theta=th)
            need = link_bytes(clusters, sd)
        if need > room:
            plan.require("indirect", need / memory.LINK_SHARE,
                         f"{len(r)} initial links over {nr} root patches at the coarsest opening "
                         f"ratio {th:.3g}", "--bounces 0 solves direct light only")
        if th != theta:
            plan.degrade("indirect", f"initial links at opening ratio {th:.3g} instead of "
                                     f"{theta:g}: {len(r)} instead of {n_first} over {nr} root "
                                     f"patches ({memory.gb(first)} would exceed the "
                                     f"{memory.gb(room)} the links may take under the memory "
                                     f"limit {memory.gb(plan.limit)}, {plan.source})")
            self.say(f"initial links: opening ratio raised to {th:.3g} (memory plan)")
        return r, sd

    def _link_light(self, exitance: np.ndarray) -> None:
        """The root patches' exitance the links' cluster samples are drawn by, when their
        occluders take it (:meth:`.sight.InputSight.set_light`)."""
        set_light = getattr(self.link_occluders, "set_light", None)
        if set_light is not None:
            set_light(exitance)

    def _add_links(self, recv: np.ndarray, send: np.ndarray) -> None:
        """Evaluate new links (form factors, visibility) and keep those that carry light; links
        into a thin gap's faces from beyond it with :data:`~.gaps.GAP_LINK_RAYS` rays."""
        far = (self.gaps.from_beyond(self.elements, self.clusters, recv, send)
               if self.gaps is not None else np.zeros(len(recv), bool))
        for group, n_rays in ((~far, self.settings.n_rays), (far, GAP_LINK_RAYS)):
            if not group.any():
                continue
            r, sd = recv[group], send[group]
            F, dF, vis, F0, rays, tw = evaluate_links(self.elements, self.clusters, r, sd,
                                                      self.link_occluders, n_rays, self.rng,
                                                      visibility=self.visibility)
            live = (F0 > 0) | (dF > 0)
            self.links.append(r[live], sd[live], F[live], dF[live], vis[live], F0[live],
                              n_rays, tw[live])
            self.stats.rays += rays

    def _retest(self, ids: np.ndarray) -> None:
        """Re-test links ``ids`` with four times their rays (at most :data:`CONFIRM_RAYS`)."""
        links = self.links
        # ray counts are re-read after each pass: a link raised to one that is also in the set
        # is re-tested again in the same round
        for m in np.unique(links.nray[ids]):
            sel = ids[links.nray[ids] == m]
            m4 = int(min(CONFIRM_RAYS, 4 * m))
            v = self.visibility(self.elements, self.clusters, links.recv[sel], links.send[sel],
                                self.link_occluders, m4, self.rng)
            self.stats.rays += len(sel) * m4
            links.vis[sel] = v
            links.F[sel] = links.F0[sel] * v
            links.nray[sel] = m4


#: Rebuilds of the solver mesh, each for a smaller budget, when its initial links cannot fit
#: in :data:`REBUILD_MARGIN` of the memory plan's room for links even at :data:`THETA_MAX`
#: (:func:`_mesh_for_links`): the solver's own data (its occluders, the patch deviation, the
#: apertures, the direct light) is allocated between this check and the links.
MESH_REBUILDS = 3
REBUILD_MARGIN = 0.8
#: Initial links per root patch at the default opening ratio, at most (``bench/assets``
#: dirty_1e6: 144): below this many times the root patches' link cost no check is needed.
LINKS_PER_ROOT_BOUND = 200


def _mesh_for_links(scene, mesh: SolverMesh, target_patches: int, mesh_cache, say) -> SolverMesh:
    """``mesh``, or the solver mesh rebuilt for a smaller budget (at most
    :data:`MESH_REBUILDS` times) when the memory plan in force cannot hold its initial links even
    at the coarsest opening ratio :data:`THETA_MAX` (:func:`~.links.link_bytes`): the links
    follow the root patches, so fewer patches is the degradation left. The plan's summary says
    so; :meth:`HierarchicalSolver._initial_links` then picks the opening ratio, or gives the
    one-line error."""
    plan = memory.active()
    if plan is None:
        return mesh
    memory.trim()
    room = memory.LINK_SHARE * plan.headroom()
    if len(mesh) * LINKS_PER_ROOT_BOUND * memory.BYTES_PER_LINK <= room:
        return mesh
    first, budget, need, need0 = len(mesh), int(target_patches), 0.0, None
    for _ in range(MESH_REBUILDS + 1):
        elem = Elements(mesh.tri, mesh.rho)
        tree = ClusterTree(mesh.tri, elem.normal, elem.area)
        _, sd = initial_links(tree, elem.centroid, elem.normal, elem.radius, elem.verts,
                              theta=THETA_MAX)
        need = link_bytes(tree, sd)
        need0 = need if need0 is None else need0
        del elem, tree, sd
        if need <= REBUILD_MARGIN * room or budget <= 1:
            break
        # the root patches follow the budget less than linearly (small props keep their
        # coarsest shapes: dirty_1e6 7342 at 1000, 5305 at 400): cut by the ratio squared
        budget = max(1, int(budget * min(1.0, REBUILD_MARGIN * room / need) ** 2))
        say(f"solver mesh: rebuilt for a budget of {budget} patches (memory plan)")
        mesh = build_solver_mesh(scene, target_patches=budget, remesh=True, cache_dir=mesh_cache)
        memory.trim()
        room = memory.LINK_SHARE * plan.headroom()
    if len(mesh) != first:
        plan.degrade("indirect", f"solver mesh rebuilt for a budget of {budget} patches: "
                                 f"{len(mesh)} root patches instead of {first} (the initial links "
                                 f"of {first} would need {memory.gb(need0)} even at opening ratio "
                                 f"{THETA_MAX:g}, over the {memory.gb(room)} the links may take "
                                 f"under the memory limit {memory.gb(plan.limit)}, {plan.source})")
    return mesh


def solve_indirect(scene, direct: Callable[..., np.ndarray], occluders,
                   error_target: float = 0.02, seed: int = 0, importance_points=None,
                   progress: Callable[[str], None] | None = None, *, remesh: bool = True,
                   solver_occluders=None, apertures: bool = True,
                   target_patches: int = 1000, theta: float = 0.5, n_rays: int = 4,
                   max_level: int = 8, min_radius: float | None = None, max_rounds: int = 40,
                   max_links: int = 30_000_000, direct_resolution: float = 0.0,
                   visibility=link_visibility, refine_gaps: bool = True,
                   mesh_cache=None, error_of: str = "indirect") -> RadiositySolution:
    """Solve the interreflected (indirect) light of a scene to a relative error target.

    Parameters
    ----------
    scene : :class:`radiosity.geometry.Scene` (world metres, Z-up), a ConcatenatedScene, or a
        ready :class:`~radiosity.hr.mesh.SolverMesh`.
    direct : callable ``(points (k,3) [m], unit normals (k,3)[, occluders]) -> lux (k,)``, the
        *shadowed* direct illuminance (all luminaires) on surfaces facing ``normals``. If it
        takes an ``occluders`` argument it is called with the solver's own (below): the
        elements lie on the solver mesh, and a remeshed chord of a curved surface lies inside
        the input surface, which would shadow it (a ball lit from outside: 4 % of a lamp's
        flux lost, 9 % in a torus lit inside its tube).
    occluders : :class:`radiosity.visibility.Occluders` of the scene's exact geometry, or None
        when nothing can be occluded (a closed convex enclosure seen from inside). The final
        gather (texels, sensors: points on the input surfaces) traces against it.
    apertures : find the input's small openings (:mod:`.apertures`) and let the gather integrate
        the light through them (False: only the gather's ordinary shadow rays find it).
    solver_occluders : Occluders for visibility between the solver's own elements (links,
        direct light, enclosure test); default: built from the solver mesh when this call
        builds it from a scene with ``remesh``, else ``occluders``. When built so, the links
        trace against ``occluders`` instead, from points lifted onto the input
        (:class:`~.sight.InputSight`), and the elements' direct light is the input's
        (:func:`~.deviation.direct_on_input`).
    error_target : relative error target of the indirect light, or with ``error_of="total"``
        of the surfaces' total illuminance (the solver's share of a preset's
        :attr:`~radiosity.quality.Quality.error_target`, :meth:`~radiosity.quality.Quality.split`).
    error_of : ``"indirect"`` (flux-weighted relative error of the indirect light) or
        ``"total"`` (area-weighted mean relative error of each surface's total illuminance
        ``Ed + H``, direct being exact: :class:`~.error_estimate.Surfaces`); sensors with their
        direct light always count their total.
    seed : seeds the stratified shadow-ray rotations (results are deterministic per seed).
    importance_points : optional ``(points (s,3), normals (s,3)[, direct lux (s,)])`` of
        sensors: refinement is then driven by their importance. With their direct illuminance
        ``error_target`` is the mean relative error of their *total* illuminance (direct is
        exact, so where indirect is a small share of it the solve may be that much coarser).
    progress : optional callable receiving one-line progress messages.
    remesh, target_patches : solver-mesh options (:func:`build_solver_mesh`).
    mesh_cache : directory of the on-disk solver-mesh cache (:mod:`.mesh_cache`), or None.
    theta : Barnes-Hut opening ratio for cluster links; n_rays : shadow rays per link.
    max_level, min_radius : element subdivision limits (levels below a root patch; smallest
        element radius [m], default 1e-4 of the scene diagonal).
    direct_resolution : relative difference between ``direct``'s values at nearby points that
        its quadrature cannot resolve (a dome's, :attr:`radiosity.dome.DomeLuminaire.resolution`);
        the direct-light error of an element counts only what exceeds it, so that the
        quadrature's steps are not refined as if they were light.
    refine_gaps : also refine the surfaces of thin gaps for their relative error (the gap
        estimate, :mod:`.gaps`) until it meets the target or splitting stops paying
        (:data:`~.refine.GAP_GAIN`); on by default (a 1 cm gap: ~80 s instead of 5 s, 3.8 % /
        9.8 % point by point instead of 74 % / 433 %; nothing on a scene without surfaces
        facing closer than their patches' size). Off, the estimate still includes it, so a gap
        left unresolved is reported unmet.
    visibility : the links' visible fraction, :func:`~radiosity.hr.links.link_visibility`'s
        signature (a bench may pass an instrumented one).
    """
    if not (error_target > 0):
        raise ValueError(f"error_target must be > 0, got {error_target!r}")
    if error_of not in ERROR_OF:
        raise ValueError(f"error_of must be one of {ERROR_OF}, got {error_of!r}")
    t_start = time.perf_counter()
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    mesh = scene if isinstance(scene, SolverMesh) else build_solver_mesh(
        scene, target_patches=target_patches, remesh=remesh, cache_dir=mesh_cache)
    if remesh and not isinstance(scene, SolverMesh):
        mesh = _mesh_for_links(scene, mesh, target_patches, mesh_cache, say)
    wall_crossings = 0
    if occluders is not None and remesh and not isinstance(scene, SolverMesh):
        # chords through the far side of a thin wall put elements where the wall hides them
        mesh, wall_crossings = split_wall_crossings(mesh, occluders,
                                                    max_patches=WALL_PATCHES * len(mesh))
    t_mesh = time.perf_counter() - t0
    gather_occ, deviation = occluders, None
    if occluders is not None and solver_occluders is None and remesh \
            and not isinstance(scene, SolverMesh):
        solver_occluders = mesh_occluders(mesh)
        deviation = patch_deviation(mesh, occluders)
    own_occ = solver_occluders is not None and deviation is not None
    elem_occ = occluders if solver_occluders is None else solver_occluders
    holes, unseen = None, 0
    if gather_occ is not None and not isinstance(scene, SolverMesh):
        from .apertures import MAX_EDGES, attach, find

        pts, tri = scene_arrays(scene)[:2]
        holes = find(pts, tri, gather_occ, MAX_EDGES * float(mesh.target_length),
                     close=apertures)
        if holes is not None and not apertures:
            holes, unseen = None, len(holes)
        if holes is not None:
            attach(holes, mesh, elem_occ if own_occ else mesh_occluders(mesh))
            gather_occ = holes.closed
            say(f"apertures: {len(holes)} small openings integrated by the gather")
    settings = SolverSettings(error_target=error_target, theta=theta, n_rays=n_rays,
                              max_level=max_level, min_radius=min_radius, max_rounds=max_rounds,
                              max_links=max_links, direct_resolution=direct_resolution,
                              refine_gaps=refine_gaps, error_of=error_of)
    link_occ = None
    if own_occ:
        # links traced against the input: the mesh's chords cut through thin walls
        link_occ = InputSight(mesh, occluders)
    elem_direct = with_occluders(direct, elem_occ)
    if own_occ and elem_direct is not direct:
        # shadowed as the input shadows the points the elements stand for
        elem_direct = direct_on_input(direct, occluders,
                                      DEVIATION_REACH * float(mesh.target_length))
    solver = HierarchicalSolver(mesh, elem_direct, elem_occ, settings,
                                seed=seed, sensors=importance_points, gather_occluders=gather_occ,
                                deviation=deviation, apertures=holes, unseen_openings=unseen,
                                visibility=visibility, progress=progress, started=t_start,
                                link_occluders=link_occ)
    solver.times["mesh"] = t_mesh
    solver.stats.wall_crossings = wall_crossings
    say(f"solver mesh: {solver.elements.n_roots} root patches "
        f"(target edge {mesh.target_length:.3g} m)")
    return solver.run()
