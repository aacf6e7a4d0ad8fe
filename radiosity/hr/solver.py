"""Hierarchical radiosity solve: refine links until the error estimate meets the target.

Quantities (photometric, SI): direct illuminance ``Ed`` [lux] on each leaf (from the caller's
shadowed ``direct`` callable), indirect illuminance ``H`` [lux], exitance ``B = rho (Ed + H)``
[lm/m^2]. Light is gathered over links (see :mod:`.links`), pushed down the element quadtrees and
pulled up (area-weighted means) to elements and clusters.

The linear system on the leaves, ``(I - K) B = rho Ed`` with ``K = rho . R Push . G . Pull C``,
is solved by restarted GMRES (scipy) in the area inner product -- a Krylov method, so
reflectance 0.95 converges in tens of matrix-vector products instead of the hundreds a
Jacobi / Gauss-Seidel sweep would need. Cluster links move light per (node, normal bin)
(:mod:`.transport`). ``R`` and ``C`` are diagonal row and column scales that make the transport
of *enclosed* leaves (every hemisphere ray hits the scene) sum to one both ways -- the exact
identities of a closed room, so the quadrature's net error is not amplified by ``1 / (1 - rho)``
and absorbed = emitted (:func:`_normalise`).

Loop: link (clusters, Barnes-Hut) -> solve -> error bounds (:mod:`.oracle`), combined per
receiver as a root sum of squares -> refine the largest errors (open cluster links, split the
larger element of element links, split elements whose direct light varies) -> solve ... until
``estimate <= error_target`` or nothing can be refined.

With ``importance_points`` (sensor positions and normals) the error of each link is weighted by
the importance of its receiver (Smits, Arvo & Salesin 1992): how much the sensors' indirect
illuminance changes per unit exitance of that element, found by an adjoint solve. Refinement then
concentrates where the sensors look.
"""

from __future__ import annotations

import inspect
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, gmres

from ..memory import peak_resident_bytes
from .cluster import ClusterTree, initial_links
from .elements import Elements
from .formfactor import QUAD_BARY
from .gather import SenderTables
from .importance import element_importance, sensor_weights
from .links import STRATA, LinkSet, evaluate_links, link_visibility
from .mesh import SolverMesh, build_solver_mesh, scene_arrays
from .oracle import CONFIRM_RAYS, link_error_parts, select_largest
from .sender import code_node, tree_code
from .transport import N_BINS, bin_pull_matrix, cluster_pull_matrix

__all__ = ["solve_indirect", "RadiositySolution", "SolveStats"]

#: Rays a partly visible link whose error is mostly visibility uncertainty is re-tested up to
#: (x4 each time it is picked) before it is split.
PARTIAL_RAYS = 64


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
    error_parts: dict = field(default_factory=dict)
    converged: bool = False
    stop_reason: str = ""
    times: dict = field(default_factory=dict)
    peak_memory_mb: float = 0.0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _peak_mb() -> float:
    return peak_resident_bytes() / 2**20


class _Tree:
    """Level lists of the element forest, for push (top-down) and pull (bottom-up) sweeps."""

    def __init__(self, elem: Elements):
        self.levels = [np.flatnonzero(elem.level == L) for L in range(int(elem.level.max()) + 1)]
        self.leaves = elem.leaves()
        self.pos = np.full(elem.n, -1, np.int64)
        self.pos[self.leaves] = np.arange(len(self.leaves))
        self.anc = elem.ancestors_matrix()[self.leaves].tocsr()          # (n_leaf, n_elem)
        self.pull_m = (sp.diags(1.0 / elem.area) @ self.anc.T.multiply(
            elem.area[self.leaves][None, :])).tocsr()                       # (n_elem, n_leaf)


def _minmax_elements(elem: Elements, tree: _Tree, leaf_value: np.ndarray):
    vmin = np.zeros(elem.n)
    vmax = np.zeros(elem.n)
    vmin[tree.leaves] = leaf_value
    vmax[tree.leaves] = leaf_value
    for ids in reversed(tree.levels):
        inn = ids[elem.child[ids] >= 0]
        if len(inn):
            ch = elem.child[inn][:, None] + np.arange(4)
            vmin[inn] = vmin[ch].min(1)
            vmax[inn] = vmax[ch].max(1)
    return vmin, vmax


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
                 apertures=None, unseen_openings: int = 0):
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
        #: (:func:`patch_deviation`); the gather ignores input geometry that close to a sender
        self.deviation = deviation
        #: small openings of the input (:mod:`.apertures`), integrated by the gather; when
        #: there are any, ``occluders`` is the input with them closed
        self.apertures = apertures
        #: small openings found but not integrated (``solve_indirect(apertures=False)``): the
        #: gather's error estimate then counts wholly blocked senders as unresolved
        self.unseen_openings = int(unseen_openings)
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


def _as_mesh(scene, remesh: bool, target_patches: int) -> SolverMesh:
    if isinstance(scene, SolverMesh):
        return scene
    return build_solver_mesh(scene, target_patches=target_patches, remesh=remesh)


def solve_indirect(scene, direct: Callable[..., np.ndarray], occluders,
                   error_target: float = 0.02, seed: int = 0, importance_points=None,
                   progress: Callable[[str], None] | None = None, *, remesh: bool = True,
                   solver_occluders=None, apertures: bool = True,
                   target_patches: int = 1000, theta: float = 0.5, n_rays: int = 4,
                   max_level: int = 8, min_radius: float | None = None, max_rounds: int = 40,
                   max_links: int = 30_000_000,
                   direct_resolution: float = 0.0) -> RadiositySolution:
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
        builds it from a scene with ``remesh``, else ``occluders``.
    error_target : relative error target of the indirect light (a preset's
        :attr:`~radiosity.quality.Quality.error_target`).
    seed : seeds the stratified shadow-ray rotations (results are deterministic per seed).
    importance_points : optional ``(points (s,3), normals (s,3))`` of sensors: refinement is
        then driven by their importance.
    progress : optional callable receiving one-line progress messages.
    remesh, target_patches : solver-mesh options (:func:`build_solver_mesh`).
    theta : Barnes-Hut opening ratio for cluster links; n_rays : shadow rays per link.
    max_level, min_radius : element subdivision limits (levels below a root patch; smallest
        element radius [m], default 1e-4 of the scene diagonal).
    direct_resolution : relative difference between ``direct``'s values at nearby points that
        its quadrature cannot resolve (a dome's, :attr:`radiosity.dome.DomeLuminaire.resolution`);
        the direct-light error of an element counts only what exceeds it, so that the
        quadrature's steps are not refined as if they were light.
    """
    if not (error_target > 0):
        raise ValueError(f"error_target must be > 0, got {error_target!r}")
    t_start = time.perf_counter()
    times: dict = {}
    say = progress or (lambda msg: None)
    rng = np.random.default_rng(seed)
    stats = SolveStats()

    t0 = time.perf_counter()
    mesh = _as_mesh(scene, remesh, target_patches)
    times["mesh"] = time.perf_counter() - t0
    elem = Elements(mesh.tri, mesh.rho)
    keep = elem.area > 0
    if not keep.all():
        raise ValueError("solver mesh has zero-area triangles")
    diag = float(np.linalg.norm(np.ptp(mesh.tri.reshape(-1, 3), axis=0)))
    if min_radius is None:
        min_radius = 1e-4 * diag
    stats.root_patches = elem.n_roots
    gather_occ = occluders
    deviation = None
    if occluders is not None and solver_occluders is None and remesh \
            and not isinstance(scene, SolverMesh):
        solver_occluders = mesh_occluders(mesh)
        deviation = patch_deviation(mesh, occluders)
    own_occ = solver_occluders is not None and deviation is not None
    occluders = occluders if solver_occluders is None else solver_occluders
    direct = _with_occluders(direct, occluders)
    holes, unseen = None, 0
    if gather_occ is not None and not isinstance(scene, SolverMesh):
        from .apertures import MAX_EDGES, attach, find

        pts, tri = scene_arrays(scene)[:2]
        holes = find(pts, tri, gather_occ, MAX_EDGES * float(mesh.target_length),
                     close=apertures)
        if holes is not None and not apertures:
            holes, unseen = None, len(holes)
        if holes is not None:
            attach(holes, mesh, occluders if own_occ else mesh_occluders(mesh))
            gather_occ = holes.closed
            say(f"apertures: {len(holes)} small openings integrated by the gather")
    say(f"solver mesh: {elem.n_roots} root patches (target edge {mesh.target_length:.3g} m)")

    Ed = np.zeros(elem._cap)
    dEd = np.zeros(elem._cap)

    def eval_direct(ids):
        nonlocal Ed, dEd
        if len(Ed) < elem._cap:
            Ed = np.concatenate([Ed, np.zeros(elem._cap - len(Ed))])
            dEd = np.concatenate([dEd, np.zeros(elem._cap - len(dEd))])
        if len(ids) == 0:
            return
        X = np.concatenate([elem.quad_points(ids), elem.centroid[ids][:, None]], 1)
        nn = np.repeat(elem.normal[ids], 4, axis=0)
        e = np.asarray(direct(X.reshape(-1, 3), nn), float).reshape(-1, 4)
        if not np.all(np.isfinite(e)) or (e < 0).any():
            raise ValueError("direct illuminance callable returned negative or non-finite lux")
        Ed[ids] = e[:, :3].mean(1)
        # error of the mean: the degree-2 rule against the embedded centroid rule
        dEd[ids] = _beyond(Ed[ids], e[:, 3], direct_resolution)

    # corner floor: near-field element pairs (a shared edge's 1/r singularity) below this area
    # are not refined further. A strip of width h along the creases holds a share ~ h P / A of the
    # area (P crease length ~ 2 A / sqrt(A / 6) for a box); its light is then known to O(1), so
    # h = error_target sqrt(A / 6) / 4 keeps what the floor leaves unresolved to about a
    # quarter of the target.
    h_floor = 0.25 * error_target * float(np.sqrt(elem.area[: elem.n_roots].sum() / 6.0))
    a_floor = h_floor * h_floor * np.sqrt(3.0) / 4.0

    def floored(recv, send):
        """Element links whose two elements are adjacent (near field) and both tinier than
        the corner floor ``a_floor``: refining them only chases the edge singularity."""
        out = np.zeros(len(recv), bool)
        ie = np.flatnonzero(send >= 0)
        if len(ie):
            r, s_ = recv[ie], send[ie]
            d = np.linalg.norm(elem.centroid[r] - elem.centroid[s_], axis=1)
            near = d < 2.0 * (elem.radius[r] + elem.radius[s_])
            out[ie] = near & (np.maximum(elem.area[r], elem.area[s_]) < a_floor)
        return out

    def refinable(ids):
        return (elem.level[ids] < max_level) & (elem.radius[ids] > 2 * min_radius)

    t0 = time.perf_counter()
    eval_direct(np.arange(elem.n))
    _probe_roots(elem, direct, Ed, dEd, direct_resolution)
    # direct refinement: split elements whose three-point direct estimate disagrees (with
    # sensors, the importance-weighted direct error of the refinement loop does it instead, so
    # that what the sensors do not see stays coarse)
    for _ in range(0 if importance_points is not None else max_level):
        lv = elem.leaves()
        err = elem.rho[lv] * elem.area[lv] * dEd[lv] * 0.5
        total = float((elem.rho[lv] * elem.area[lv] * Ed[lv]).sum())
        ok = refinable(lv)
        sel = select_largest(np.where(ok, err, 0.0), err.sum() - 0.1 * error_target * total)
        sel = sel[err[sel] > 0]
        if len(sel) == 0:
            break
        kids = elem.subdivide(lv[sel]).reshape(-1)
        eval_direct(kids)
    times["direct"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    clusters = ClusterTree(mesh.tri, elem.normal[: elem.n_roots], elem.area[: elem.n_roots])
    r, s = initial_links(clusters, elem.centroid[: elem.n_roots], elem.normal[: elem.n_roots],
                         elem.radius[: elem.n_roots], elem.verts[: elem.n_roots], theta=theta)
    times["link"] = time.perf_counter() - t0
    say(f"initial links: {len(r)}")
    C_pull = cluster_pull_matrix(clusters) if importance_points is not None else None
    C_bin = bin_pull_matrix(clusters, elem.normal[: elem.n_roots])
    enclosed = _enclosed(elem, occluders, rng)
    stats.enclosed_fraction = float(np.average(enclosed, weights=elem.area[: elem.n_roots]))
    stats.rays += elem.n_roots * ENCLOSURE_RAYS if occluders is not None else 0

    links = LinkSet(clusters.n_nodes * N_BINS)
    t0 = time.perf_counter()
    F, dF, vis, F0, rays, tw = evaluate_links(elem, clusters, r, s, occluders, n_rays, rng)
    live = (F0 > 0) | (dF > 0)
    links.append(r[live], s[live], F[live], dF[live], vis[live], F0[live], n_rays, tw[live])
    stats.rays += rays
    times["formfactor"] = time.perf_counter() - t0
    times["solve"] = 0.0
    times["refine"] = 0.0

    imp_pts = None
    if importance_points is not None:
        ip, inn = importance_points
        imp_pts = (np.asarray(ip, float).reshape(-1, 3), np.asarray(inn, float).reshape(-1, 3))

    x_prev = None
    gm_rtol = min(1e-3, 0.05 * error_target)
    B_elem = B_node = H_leaf = None
    tree = None
    for rnd in range(max_rounds):
        stats.rounds = rnd + 1
        t0 = time.perf_counter()
        tree = _Tree(elem)
        leaves = tree.leaves
        rho_l = elem.rho[leaves]
        area_l = elem.area[leaves]
        ne = elem.n
        el = links.send >= 0
        Ge = sp.csr_matrix((links.F[el], (links.recv[el], links.send[el])), shape=(ne, ne))
        # cluster links carry light per (node, normal bin) (module transport)
        to_recv = sp.csr_matrix((links.vis, (links.recv, np.arange(len(links)))),
                                shape=(ne, len(links)))
        Gb = (to_recv @ links.tw).tocsr()
        nroot = elem.n_roots
        root_area = elem.area[:nroot]

        def pull(x):
            be = tree.pull_m @ x
            bn = clusters.pull(be[:nroot], root_area)[0]
            return be, bn

        def raw_gather(x):
            be = tree.pull_m @ x
            return tree.anc @ (Ge @ be + Gb @ (C_bin @ be[:nroot]))

        pull_t, anc_t, Ge_t, Gb_t, Cb_t = (tree.pull_m.T.tocsr(), tree.anc.T.tocsr(),
                                           Ge.T.tocsr(), Gb.T.tocsr(), C_bin.T.tocsr())

        def raw_gather_t(u):
            t = anc_t @ u
            ge = Ge_t @ t
            ge[:nroot] += Cb_t @ (Gb_t @ t)
            return pull_t @ ge

        row_s, col_s = _normalise(raw_gather, raw_gather_t, area_l, enclosed[elem.root[leaves]])

        def gathered(x):
            return row_s * raw_gather(col_s * x)

        def matvec(x):
            return x - rho_l * gathered(x)

        b = rho_l * Ed[leaves]
        # GMRES minimises the residual in the area inner product (sum A r^2, which bounds the
        # estimate's sum A |r|): unweighted, it is dominated by tiny leaves under a light's hot
        # spot (a light 1 cm from a ceiling refined without end: 1.95 M elements, estimate 3.4)
        # -- and in the unknowns y = sqrt(A) x (a similarity: the operator keeps the spectrum of
        # I - rho G, clustered around 1; W (I - rho G) alone spreads it over the leaves' area
        # range, and GMRES took hundreds of iterations a round on the Teapot)
        w_res = np.sqrt(area_l)
        op = LinearOperator((len(leaves), len(leaves)),
                            matvec=lambda y: w_res * matvec(y / w_res), dtype=float)
        if x_prev is None:
            x0 = b.copy()
        else:
            x0 = x_prev
        count = [0]
        y, info = gmres(op, w_res * b, x0=w_res * x0, rtol=gm_rtol, atol=0.0,
                        restart=60, maxiter=50, callback=lambda _r: count.__setitem__(0, count[0] + 1),
                        callback_type="pr_norm")
        x = y / w_res
        stats.iterations += count[0]
        H_leaf = gathered(x)
        resid = b - (x - rho_l * H_leaf)
        B_elem, B_node = pull(x)
        Bmin_e, Bmax_e = _minmax_elements(elem, tree, x)
        times["solve"] += time.perf_counter() - t0

        # --------------------------------------------------------------- errors
        t0 = time.perf_counter()
        norm = float((rho_l * area_l * H_leaf).sum())
        el = links.send >= 0
        B_bin = C_bin @ B_elem[:nroot]
        # sender non-uniformity: the mean absolute deviation of B over the sender (Hoelder:
        # |int (F - F_mean)(B - B_mean)| <= max|F - F_mean| * A * MAD), twice it as dB
        mad_e = _mad(tree.pull_m, x, B_elem)
        cb = C_bin.tocoo()
        mad_b = np.bincount(cb.row, cb.data * (np.abs(B_elem[cb.col] - B_bin[cb.row])
                                               + mad_e[cb.col]), minlength=C_bin.shape[0])
        F0c = np.where(links.F0 > 0, links.F0, 1.0)
        Bs = np.where(el, B_elem[np.where(el, links.send, 0)], (links.tw @ B_bin) / F0c)
        dBs = 2.0 * np.where(el, mad_e[np.where(el, links.send, 0)], (links.tw @ mad_b) / F0c)
        # relative variation of F across the sender, ~ r_S / d: a non-uniform sender is only
        # misrepresented by its mean as far as F varies over it
        s_rad = np.where(el, elem.radius[np.where(el, links.send, 0)],
                         clusters.radius[np.where(el, 0, code_node(links.send))])
        s_cen = np.where(el[:, None], elem.centroid[np.where(el, links.send, 0)],
                         clusters.centroid[np.where(el, 0, code_node(links.send))])
        dist = np.linalg.norm(s_cen - elem.centroid[links.recv], axis=1)
        # (clusters too: they send per normal bin, so the two faces of a thin wall do not mix)
        dBs = dBs * np.minimum(1.0, s_rad / np.maximum(dist, 1e-300))
        parts = link_error_parts(elem.rho[links.recv], elem.area[links.recv], Bs, dBs, links.F,
                                 links.F0, links.dF, links.vis, links.nray)
        rho_max = float(rho_l.max()) if len(rho_l) else 0.0
        if imp_pts is None:
            # transport errors recur at every bounce: amplify by 1 / (1 - rho_eff), rho_eff the
            # irradiance-weighted reflectance (exact for the uniform room, conservative when
            # light escapes); direct-light errors matter through the exitance they feed into
            # the next bounce
            irr = area_l * (Ed[leaves] + H_leaf)
            rho_eff = float((rho_l * irr).sum() / irr.sum()) if irr.sum() > 0 else 0.0
            amp = 1.0 / max(1e-3, 1.0 - rho_eff)
            w_link = np.full(len(links), amp)
            e_dir = rho_l * area_l * dEd[leaves] * 0.5 * float(rho_l.mean()) * amp
            e_res = float((area_l * np.abs(resid)).sum()) / max(1e-12, 1 - rho_max)
        else:
            # the sensors' importance (adjoint solve) carries every later bounce itself
            eta, y, norm = _importance(elem, clusters, tree, raw_gather_t, row_s, col_s, C_pull,
                                       rho_l, area_l, B_elem, B_node, imp_pts, gather_occ,
                                       deviation, holes)
            w_link = eta[links.recv]
            e_dir = rho_l * area_l * dEd[leaves] * 0.5 * eta[leaves]
            e_res = float((y * np.abs(resid)).sum())
        parts = {k: v * w_link for k, v in parts.items()}
        e_link = parts["form_factor"] + parts["visibility"] + parts["sender"]
        e_link = _marginal(e_link, links.recv, elem.n) if COMBINE == "rss" else e_link
        total = float(e_link.sum() + e_dir.sum() + e_res)
        est = total / norm if norm > 0 else 0.0
        stats.error_estimate = est
        rel = (lambda v: float(v) / norm) if norm > 0 else (lambda v: 0.0)
        link_sum = float(sum(v.sum() for v in parts.values())) or 1.0
        stats.error_parts = {"links": rel(e_link.sum()),
                             **{f"links_{k}": rel(v.sum() / link_sum * e_link.sum())
                                for k, v in parts.items()},
                             "direct": rel(e_dir.sum()), "residual": rel(e_res)}
        say(f"round {rnd + 1}: {elem.n} elements, {len(links)} links, estimate {est:.4g}")
        if est <= error_target or norm <= 0:
            stats.converged = True
            stats.stop_reason = "error target reached"
            times["refine"] += time.perf_counter() - t0
            break
        if len(links) > max_links or rnd == max_rounds - 1:
            stats.stop_reason = (f"link budget ({max_links}) exhausted" if len(links) > max_links
                                 else f"round budget ({max_rounds}) exhausted")
            times["refine"] += time.perf_counter() - t0
            break

        # --------------------------------------------------------------- refine
        is_cl = links.send < 0
        sidx = np.where(is_cl, 0, links.send)
        r_ok = refinable(links.recv)
        s_ok = np.where(is_cl, True, refinable(sidx))
        # a wholly blocked link is re-tested with more rays, never split (oracle doc); so is a
        # partly visible one whose error is mostly its visible fraction's uncertainty, up to
        # PARTIAL_RAYS: its rays cost far less than the links (form factors) and elements
        # (direct light) a split adds, and a split leaves each child the same uncertainty
        # (the Teapot: half the estimate, falling ~links^-0.2 by splitting)
        pv = parts["visibility"]
        partial = ((links.vis > 0) & (links.vis < 1) & (links.nray < PARTIAL_RAYS)
                   & (pv > parts["sender"] + parts["form_factor"]))
        retest = ((links.vis <= 0) & (links.nray < CONFIRM_RAYS)) | partial
        can = retest | ((links.vis > 0) & (is_cl | r_ok | s_ok))
        can &= ~floored(links.recv, links.send)
        d_ok = refinable(leaves)
        cand_err = np.concatenate([np.where(can, e_link, 0.0), np.where(d_ok, e_dir, 0.0)])
        # the residual is not refined away but iterated away: tighten the next solve instead
        if e_res > 0.2 * error_target * norm:
            gm_rtol = max(1e-12, 0.1 * gm_rtol)
        excess = total - e_res - 0.5 * error_target * norm
        sel = select_largest(cand_err, excess)
        sel = sel[cand_err[sel] > 0]
        # the link cap (memory, radiosity.memory) holds within the round too: a refined link
        # becomes up to 4, so refine the largest errors the room left allows
        room = (max_links - len(links)) // 4
        if len(sel) > room:
            if room <= 0:
                stats.stop_reason = f"link budget ({max_links}) exhausted"
                times["refine"] += time.perf_counter() - t0
                break
            sel = sel[np.argsort(-cand_err[sel], kind="stable")[:room]]
        if len(sel) == 0:
            stats.stop_reason = "nothing left to refine (element size floors)"
            times["refine"] += time.perf_counter() - t0
            break
        sel_l = sel[sel < len(links)]
        sel_d = leaves[sel[sel >= len(links)] - len(links)]
        sel_t = sel_l[retest[sel_l]]
        sel_l = sel_l[~retest[sel_l]]
        for m in np.unique(links.nray[sel_t]):
            ids = sel_t[links.nray[sel_t] == m]
            m4 = int(min(CONFIRM_RAYS, 4 * m))
            v = link_visibility(elem, clusters, links.recv[ids], links.send[ids], occluders,
                                m4, rng)
            stats.rays += len(ids) * m4
            links.vis[ids] = v
            links.F[ids] = links.F0[ids] * v
            links.nray[ids] = m4
        n_before = elem.n
        new_r, new_s = [], []
        # cluster links: open the sender
        cl = sel_l[is_cl[sel_l]]
        if len(cl):
            node = code_node(links.send[cl])
            for kid in (clusters.left[node], clusters.right[node]):
                new_r.append(links.recv[cl])
                new_s.append(tree_code(clusters, kid))
        # element links: split the larger refinable element
        ell = sel_l[~is_cl[sel_l]]
        if len(ell):
            rr, ss = links.recv[ell], links.send[ell]
            # the sender term falls only by splitting the sender (a split receiver's children
            # keep its F and dB): split the sender where that term dominates
            by_s = parts["sender"][ell] > parts["form_factor"][ell] + pv[ell]
            split_r = r_ok[ell] & (~s_ok[ell] | ((elem.area[rr] >= elem.area[ss]) & ~by_s))
            if split_r.any():
                kids = elem.subdivide(rr[split_r])
                uniq, inv = np.unique(rr[split_r], return_inverse=True)
                new_r.append(kids[inv].reshape(-1))
                new_s.append(np.repeat(ss[split_r], 4))
            sp_ = ~split_r
            if sp_.any():
                kids = elem.subdivide(ss[sp_])
                uniq, inv = np.unique(ss[sp_], return_inverse=True)
                new_r.append(np.repeat(rr[sp_], 4))
                new_s.append(kids[inv].reshape(-1))
        if len(sel_d):
            elem.subdivide(sel_d)
        eval_direct(np.arange(n_before, elem.n))
        keepm = np.ones(len(links), bool)
        keepm[sel_l] = False
        # links confirmed blocked carry nothing: drop them
        keepm &= ~((links.vis <= 0) & (links.nray >= CONFIRM_RAYS))
        links.keep(keepm)
        times["refine"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        if new_r:
            nr = np.concatenate(new_r)
            ns = np.concatenate(new_s)
            F, dF, vis, F0, rays, tw = evaluate_links(elem, clusters, nr, ns, occluders, n_rays,
                                                      rng)
            live = (F0 > 0) | (dF > 0)
            links.append(nr[live], ns[live], F[live], dF[live], vis[live], F0[live], n_rays,
                         tw[live])
            stats.rays += rays
        times["formfactor"] += time.perf_counter() - t0
        # warm start: every new leaf takes its old leaf ancestor's value
        old_val = np.zeros(elem.n)
        old_val[leaves] = x
        par = elem.parent
        for ids in _levels(elem):
            newk = ids[ids >= n_before]
            if len(newk):
                old_val[newk] = old_val[par[newk]]
        x_prev = old_val[elem.leaves()]

    stats.elements = elem.n
    stats.leaves = len(tree.leaves)
    stats.links = len(links)
    stats.cluster_links = int((links.send < 0).sum())
    if occluders is not None:
        stats.rays = stats.rays
    times["total"] = time.perf_counter() - t_start
    stats.times = times
    stats.peak_memory_mb = _peak_mb()
    say(f"solved: estimate {stats.error_estimate:.4g}, {stats.elements} elements, "
        f"{stats.links} links, {stats.rays} rays")
    return RadiositySolution(mesh, elem, clusters, links, tree.leaves, Ed[tree.leaves].copy(),
                             H_leaf, B_elem, B_node, Bmin_e, Bmax_e, gather_occ, stats,
                             solver_occluders=occluders, deviation=deviation, apertures=holes,
                             unseen_openings=unseen)


def _with_occluders(direct, occluders):
    """``direct`` as a 2-argument callable, shadowed by ``occluders`` if it takes them."""
    try:
        takes = "occluders" in inspect.signature(direct).parameters
    except (TypeError, ValueError):
        takes = False
    if not takes:
        return direct
    return lambda points, normals: direct(points, normals, occluders=occluders)


def mesh_occluders(mesh: SolverMesh):
    """An Embree scene of the solver mesh's own triangles (front copies once)."""
    from radiosity.visibility import Occluders

    tri = mesh.tri[~np.asarray(mesh.flipped, bool)]
    return Occluders(tri.reshape(-1, 3), np.arange(3 * len(tri)).reshape(-1, 3))


#: Largest deviation of a root patch from its input surface that :func:`patch_deviation`
#: looks for, as a fraction of the target edge (the remesher keeps it under 0.05).
DEVIATION_REACH = 0.1


def patch_deviation(mesh: SolverMesh, occluders) -> np.ndarray:
    """(n_patches,) [m]: how far each root patch lies from the input surface it stands for.

    From the centroid, the three degree-2 points and three points next to the vertices of each
    patch a ray is cast each way along its normal against the exact input (``occluders``); the
    nearest hit within :data:`DEVIATION_REACH` of the target edge on a surface of the patch's
    authored orientation (normals within 60 degrees) is a candidate (none: 0). It is the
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
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1), 1e-300)[:, None]
    authored = np.where(np.asarray(mesh.flipped, bool)[:, None], -nrm, nrm)
    corner = np.full((3, 3), 0.02) + 0.94 * np.eye(3)
    bary = np.concatenate([[[1 / 3, 1 / 3, 1 / 3]], QUAD_BARY, corner])   # (7, 3)
    m = len(bary)
    p = np.einsum("qj,kjc->kqc", bary, tri).reshape(-1, 3)
    nq = np.repeat(nrm, m, axis=0)
    na = np.repeat(authored, m, axis=0)
    dist = np.full(len(p), np.inf)
    ahead = np.zeros(len(p), bool)
    for sign in (1.0, -1.0):
        hit = occluders.intersect(p, sign * nq, reach, origin_normals=sign * nq, full=True)
        own = np.isfinite(hit.t) & (np.einsum("ij,ij->i", hit.normal, na) > 0.5)
        t = np.where(own, hit.t, np.inf)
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


#: How the errors of the links into one receiver combine: "rss" (root sum of squares -- the
#: link errors are independent once the cluster transport is unbiased) or "sum" (a strict bound).
COMBINE = "rss"


def _marginal(e: np.ndarray, recv: np.ndarray, n: int) -> np.ndarray:
    """Per-link share of its receiver's root-sum-square error: ``e_l^2 / sqrt(sum_R e^2)``, so
    the shares add up to each receiver's RSS error and rank links by what refining them saves."""
    e2 = np.bincount(recv, e * e, minlength=n)
    rss = np.sqrt(e2)[recv]
    return np.where(rss > 0, e * e / np.where(rss > 0, rss, 1.0), 0.0)


def _beyond(a: np.ndarray, b: np.ndarray, resolution: float) -> np.ndarray:
    """Twice the difference of two estimates beyond ``resolution`` of the larger."""
    return 2.0 * np.maximum(0.0, np.abs(a - b) - resolution * np.maximum(a, b))


def _probe_roots(elem: Elements, direct, Ed: np.ndarray, dEd: np.ndarray,
                 resolution: float = 0.0) -> None:
    """Widen the root patches' direct-light error with a 16-point probe (the centroids of their
    level-2 sub-triangles): a lit spot smaller than a root patch -- light through a small
    opening -- can fall between the element rule's four points, which then agree on darkness
    and never ask for a split (a 0.2 m hole's spot on 2 m ceiling patches: 1.3 % of the flux
    lost). Where the probe's mean disagrees with the rule, the patch is split."""
    from .formfactor import subdivide_triangles

    k = elem.n_roots
    sub = subdivide_triangles(elem.verts[:k], 2).reshape(k, 16, 3, 3).mean(axis=2)
    e = np.asarray(direct(sub.reshape(-1, 3), np.repeat(elem.normal[:k], 16, axis=0)),
                   float).reshape(k, 16)
    if not np.all(np.isfinite(e)) or (e < 0).any():
        raise ValueError("direct illuminance callable returned negative or non-finite lux")
    dEd[:k] = np.maximum(dEd[:k], _beyond(e.mean(1), Ed[:k], resolution))


def _mad(pull_m, x: np.ndarray, B_elem: np.ndarray) -> np.ndarray:
    """Mean absolute deviation (n_elem,) of the leaf exitances ``x`` over each element's leaves
    (area-weighted, as ``pull_m``), about the element's mean ``B_elem``."""
    pm = pull_m.tocoo()
    return np.bincount(pm.row, pm.data * np.abs(x[pm.col] - B_elem[pm.row]),
                       minlength=pull_m.shape[0])


def _normalise(gather, gather_t, area, enclosed, sweeps: int = 8):
    """Row and column scales ``(r, c)`` of the leaf transport ``G`` so that ``diag(r) G diag(c)``
    has, on enclosed leaves, unit row sums (an enclosed receiver sees surfaces in every
    direction: its visible form factors sum to 1) and unit area-weighted column sums (all the
    light an enclosed sender sends lands somewhere) -- Sinkhorn's alternating scaling.

    Why: the form factors' quadrature leaves a net error of ~0.3 % per row, which ``1/(1-rho)``
    amplifies (rho 0.95 closed box: +6 % of the indirect light and of the energy balance).
    Unit row sums fix each receiver's total; unit column sums make absorbed = emitted exactly.
    """
    r = np.ones(len(area))
    c = np.ones(len(area))
    if not enclosed.any():
        return r, c
    for _ in range(sweeps):
        rs = r * gather(c)
        r = np.where(enclosed & (rs > 0), r / np.where(rs > 0, rs, 1.0), r)
        cs = c * gather_t(r * area) / area
        c = np.where(enclosed & (cs > 0), c / np.where(cs > 0, cs, 1.0), c)
    return r, c


#: Rays per root patch of the enclosure test (:func:`_enclosed`).
ENCLOSURE_RAYS = 64


def _enclosed(elem: Elements, occluders, rng: np.random.Generator) -> np.ndarray:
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
    t1 = np.cross(nrm, np.where(np.abs(nrm[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    t2 = np.cross(nrm, t1)
    d = (r[..., None] * np.cos(phi)[..., None] * t1[:, None]
         + r[..., None] * np.sin(phi)[..., None] * t2[:, None]
         + np.sqrt(np.maximum(0.0, 1 - r * r))[..., None] * nrm[:, None]).reshape(-1, 3)
    far = 4.0 * float(np.linalg.norm(np.ptp(elem.verts[:k].reshape(-1, 3), axis=0))) + 1.0
    t, _ = occluders.intersect(p, d, far, origin_normals=np.repeat(nrm, n, axis=0))
    return np.isfinite(t).reshape(k, n).all(axis=1)


def _levels(elem: Elements):
    return [np.flatnonzero(elem.level == L) for L in range(int(elem.level.max()) + 1)]


def _importance(elem, clusters, tree, gather_t, row_s, col_s, C_pull, rho_l, area_l, B_elem,
                B_node, imp_pts, occluders, deviation=None, apertures=None):
    """Importance density per element for the sensors ``imp_pts`` (:mod:`.importance`).

    Returns ``(eta (n_elem,) [1/lm], y (leaves,), S)``: ``S`` is the functional's value (the
    number of sensors that see indirect light: each is weighted by ``1 / H_s``, its own indirect
    illuminance, floored at 5 % of the mean so that dark sensors do not dominate), so
    ``sum(e * eta) / S`` is a mean relative error over the sensors.
    """
    pts, nrm = imp_pts
    sensor, code, w = sensor_weights(elem, clusters, occluders, pts, nrm, deviation=deviation,
                                     apertures=apertures)
    B = np.where(code >= 0, B_elem[np.maximum(code, 0)], B_node[np.maximum(code_node(code), 0)])
    H_s = np.bincount(sensor, w * B, minlength=len(pts))
    floor = 0.05 * float(H_s.mean()) if len(H_s) else 0.0
    if floor <= 0:
        return np.zeros(elem.n), np.zeros(len(rho_l)), 0.0
    scale = 1.0 / np.maximum(H_s, floor)
    eta, y = element_importance(elem.n, elem.n_roots, tree.pull_m,
                                lambda u: col_s * gather_t(row_s * u), C_pull, rho_l, area_l,
                                sensor, code, w, scale)
    return eta, y, float((scale * H_s).sum())
