"""Ray visibility against the scene's triangles, with Embree (embreex).

One :class:`Occluders` holds one Embree scene, built once from world-space triangles [m].
A query is cut into chunks of :data:`CHUNK` rays; each chunk is prepared (recentred, offset,
cast to float32) and traced by the same worker of one persistent pool of :data:`THREADS` threads
(the compiled preparation of :meth:`Occluders.occluded`, :mod:`.visibility_kernels`, numpy and
Embree's ``run()`` all release the GIL), so preparation runs on every core too. A segment chunk
is prepared in one pass per ray into buffers each worker allocates once, compacted to the rays
that reach Embree. Results do not depend on the chunking (every ray is computed on its own), so
they are identical on one thread or many.

Precision
---------
Embree works in float32. To keep far-from-origin scenes (a site in kilometres, or georeferenced
coordinates) precise, vertices *and* ray origins are recentred on the scene's bounding-box centre
in float64 before the cast to float32.

Self-intersection is avoided by offsetting each segment endpoint along its geometric normal,
toward the side of the other endpoint, by a scale-aware epsilon:

    epsilon = max(2**-17 * R, 1e-9 m),   R = largest |coordinate| of the recentred vertices

i.e. 64 float32 ulps of the scene's largest coordinate (7.6e-6 R; a 5 km scene gets ~1.9 cm, a
5 cm one ~0.2 um). Each ray also uses at least 64 ulps of its own recentred origin's largest
coordinate (a sensor far outside the scene). Because embreex fixes ``tnear = 0``, a segment also
starts ``epsilon`` along its own direction (a surface whose plane merely contains the origin, such
as a ceiling meeting the top edge of a wall, is then not hit at t = 0), and its far end is stopped
``epsilon`` short of its (offset) target, so a target lying on a surface is never counted as its
own occluder.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

__all__ = ["Occluders", "UnionOccluders", "Hit", "CHUNK", "MIN_CHUNK", "THREADS",
           "load_compiled"]

#: Rays prepared and traced per task (~5 MB of float64 temporaries: they stay in cache).
CHUNK = 1 << 16
#: Queries of this many rays use the compiled preparation even before numba is loaded.
COMPILED_RAYS = 1 << 24
#: Smallest chunk a query is cut into to share it between the threads.
MIN_CHUNK = 1 << 12
#: Worker threads of the pool (the machine has 2 cores); 1 = everything on the calling thread.
THREADS = 2
#: Relative epsilon: 64 float32 ulps (2**-23 each) of the largest coordinate.
_REL_EPS = 2.0 ** -17
_ABS_EPS = 1e-9
_MISS = np.float32(1e37)


#: Most triangles :meth:`Occluders.convex_inside` tests for a convex region (the test is
#: triangles x vertices).
CONVEX_TRIANGLES = 20_000


def _convex_planes(p, tri, eps: float):
    """``(unit normals (m, 3), offsets (m,))`` of the triangles' planes, oriented so that every
    vertex lies on or in front of every plane (within ``eps``), or ``None`` when no orientation
    does (the triangles do not bound a convex region) or there are too many to test."""
    if not 0 < len(tri) <= CONVEX_TRIANGLES:
        return None
    v = p[tri]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    ln = np.linalg.norm(n, axis=1)
    good = ln > 0
    n = n[good] / ln[good, None]
    off = np.einsum("ij,ij->i", n, v[good, 0])
    used = p[np.unique(tri)]
    for sign in (1.0, -1.0):
        ok = True
        for s in range(0, len(n), 512):        # (512 planes x vertices) at a time
            if (sign * (used @ n[s:s + 512].T - off[s:s + 512]) < -eps).any():
                ok = False
                break
        if ok:
            # one row per distinct plane (a room of 10^3 triangles has 6): the per-point test
            # costs planes, not triangles
            planes = np.unique(np.round(sign * np.c_[n, off], 9), axis=0)
            return planes[:, :3], planes[:, 3]
    return None


class Hit(NamedTuple):
    """Full result of :meth:`Occluders.intersect` with ``full=True``."""

    t: np.ndarray          #: (k,) float64 distance [m] along the unit direction; inf on miss
    primitive: np.ndarray  #: (k,) int64 triangle index; -1 on miss
    u: np.ndarray          #: (k,) barycentric: hit = (1-u-v) p0 + u p1 + v p2
    v: np.ndarray          #: (k,)
    normal: np.ndarray     #: (k, 3) unit geometric front normal of the hit triangle (0 on miss)


_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()
_IN_WORKER = threading.local()
_BUFFERS = threading.local()


def _mark_worker() -> None:
    _IN_WORKER.active = True


def _map_chunks(fn, k: int) -> list:
    """``[fn(slice) for each chunk of range(k)]``, in order, on the shared pool: chunks of
    :data:`CHUNK` rays, or ``k / THREADS`` (at least :data:`MIN_CHUNK`) for a smaller query.

    A query issued from a pool worker itself (nested) runs on that thread, so the pool can never
    wait on itself."""
    global _POOL
    # a query of fewer than THREADS * CHUNK rays is still shared by every thread
    step = min(CHUNK, max(MIN_CHUNK, -(-k // max(THREADS, 1))))
    chunks = [slice(s, min(s + step, k)) for s in range(0, k, step)]
    if len(chunks) < 2 or THREADS < 2 or getattr(_IN_WORKER, "active", False):
        return [fn(c) for c in chunks]
    if _POOL is None:
        with _POOL_LOCK:
            if _POOL is None:
                _POOL = ThreadPoolExecutor(THREADS, thread_name_prefix="radiosity-rays",
                                           initializer=_mark_worker)
    return list(_POOL.map(fn, chunks))


def _buffers():
    """This thread's ray buffers for one chunk: float32 origins and directions (CHUNK, 3),
    tfar (CHUNK,), segment index (CHUNK,), allocated once per thread (and per CHUNK)."""
    buf = getattr(_BUFFERS, "rays", None)
    if buf is None or len(buf[2]) != CHUNK:
        buf = _BUFFERS.rays = (np.empty((CHUNK, 3), np.float32), np.empty((CHUNK, 3), np.float32),
                               np.empty(CHUNK, np.float32), np.empty(CHUNK, np.int64))
    return buf


def load_compiled() -> None:
    """Load the compiled inner loops now (numba and its cached code) and use them for every
    later query (:func:`radiosity.compiled.enable`): for a process that will load numba anyway
    (a lightmap solve's texel gather), before its first rays (the bake's direct light)."""
    from .compiled import enable

    enable()


def _preparation(k: int):
    """The segment preparation for a query of ``k`` rays: the compiled one
    (:mod:`.visibility_kernels`) once the compiled loops are on in this process
    (:func:`load_compiled`) or for :data:`COMPILED_RAYS` rays or more, else :func:`_prepare_numpy` (same rays, bit for
    bit), so that a small job (a sensor grid) never pays for numba's import and first call
    (~1.5 s of CPU)."""
    from .compiled import enabled

    if k >= COMPILED_RAYS or enabled():
        from .visibility_kernels import prepare_segments
        return prepare_segments
    return _prepare_numpy


def _prepare_numpy(o, q, n_o, n_q, has_no, has_nq, centre, eps, rel, eps_q_single, start, stop,
                   org, d, tfar, index):
    """:func:`radiosity.visibility_kernels.prepare_segments` in numpy (same arguments, same
    float32 operations in the same order, so the same rays bit for bit)."""
    f32 = np.float32
    sl = slice(start, stop)
    arrays = (o[sl], q if len(q) == 1 else q[sl]) + ((n_o[sl],) if has_no else ()) \
        + ((n_q[sl],) if has_nq else ())
    bad = 0
    for bit, a in zip((1, 2, 4, 8) if has_no else (1, 2, 8), arrays):
        bad |= 0 if np.isfinite(a).all() else bit
    if bad:
        return 0, bad

    def eps_of(p32):  # the scene's epsilon unless a point lies farther out than its vertices
        if not len(p32) or max(float(p32.max()), -float(p32.min())) * rel <= eps:
            return f32(eps)
        a = np.abs(p32.astype(np.float64)).max(axis=1)
        return np.maximum(eps, rel * a).astype(f32)

    lo = (o[sl] - centre).astype(f32)
    lq = ((q if len(q) == 1 else q[sl]) - centre).astype(f32)
    eps_o = eps_of(lo)
    eps_q = f32(eps_q_single) if eps_q_single >= 0 else eps_of(lq)
    dd = lq - lo
    if has_no:  # the origin moves toward the target's side of its surface
        n = n_o[sl].astype(f32)
        shift = n * np.where(np.einsum("ij,ij->i", n, dd) < 0, -eps_o, eps_o)[:, None]
        lo += shift
        dd -= shift
    if has_nq:  # the target moves toward the origin's side of its surface
        n = n_q[sl].astype(f32)
        dd += n * np.where(np.einsum("ij,ij->i", n, dd) > 0, -eps_q, eps_q)[:, None]
    length = np.sqrt(np.einsum("ij,ij->i", dd, dd))
    live = length > 2 * (eps_o + eps_q)
    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.where(live, eps_o / length, f32(0))
        tfar_all = np.where(live, (f32(1) - step) - eps_q / length, f32(0)).astype(f32)
    live &= tfar_all > 0
    m = int(np.count_nonzero(live))
    if m < len(live):
        idx = np.flatnonzero(live)
        dd, step, lo, tfar_all = dd[idx], step[idx], lo[idx], tfar_all[idx]
        index[:m] = idx
    else:
        index[:m] = np.arange(m)
    np.multiply(dd, step[:, None], out=org[:m])
    org[:m] += lo
    d[:m] = dd
    tfar[:m] = tfar_all
    return m, bad


def _as_rays(name: str, a, k: int | None = None, check: bool = True) -> np.ndarray:
    """``a`` as float64 (k, 3) (a (3,) row broadcast when ``k`` is given); ``check``: its values
    finite (else the compiled preparation checks them as it reads them)."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1 and arr.shape == (3,) and k is not None:
        arr = np.broadcast_to(arr, (k, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (k, 3), got {arr.shape}")
    if k is not None and len(arr) != k:
        raise ValueError(f"{name} has {len(arr)} rows, expected {k}")
    if check and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def _checked_mesh(points, triangles):
    """``(points (n,3) float64, triangles (m,3) int64, the points they use)``; ValueError for
    non-integer or out-of-range indices and non-finite used vertices."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(triangles)
    if t.size and not np.issubdtype(t.dtype, np.integer):
        raise ValueError(f"triangle indices must be integers, got {t.dtype}")
    t = t.astype(np.int64).reshape(-1, 3)
    if len(t) and (t.min() < 0 or t.max() >= len(p)):
        raise ValueError(f"triangle indices outside 0..{len(p) - 1}")
    used = p[np.unique(t)] if len(t) else np.zeros((0, 3))
    if not np.all(np.isfinite(used)):
        raise ValueError("occluder vertices contain non-finite values")
    return p, t, used


class Occluders:
    """An Embree scene of occluding triangles (world metres), built once.

    Parameters
    ----------
    points : (n, 3) world positions [m].
    triangles : (m, 3) integer indices into ``points``. Degenerate triangles are accepted
        (Embree never hits them).
    double_sided : optional (m,) bool, the triangles whose both faces are surfaces (kept as
        :attr:`double_sided`; None: all one-sided). Occlusion does not depend on it.

    Attributes
    ----------
    centre : (3,) float64 recentring offset [m] (bounding-box centre).
    scale : bounding-box diagonal [m] (0 for an empty scene).
    epsilon : endpoint offset [m] (module doc for the rule).
    rays_cast : number of rays cast so far (all queries).
    n_triangles : number of triangles.
    """

    def __init__(self, points: np.ndarray, triangles: np.ndarray,
                 double_sided: np.ndarray | None = None):
        p, t, used = _checked_mesh(points, triangles)
        if len(used):
            lo, hi = used.min(axis=0), used.max(axis=0)
        else:
            lo = hi = np.zeros(3)
        self.centre = 0.5 * (lo + hi)
        self.scale = float(np.linalg.norm(hi - lo))
        local = p - self.centre
        radius = float(np.abs(local[np.unique(t)]).max()) if len(t) else 0.0
        self.epsilon = max(_REL_EPS * radius, _ABS_EPS)
        self.n_triangles = len(t)
        self.double_sided = None if double_sided is None else \
            np.asarray(double_sided, bool).reshape(len(t))
        self.rays_cast = 0
        self._p0 = local  # float64 recentred copy for normals
        self._tri = t
        self._commit()

    def _commit(self) -> None:
        """Build the Embree scene from ``_p0`` and ``_tri``."""
        self._scene = rtcs.EmbreeScene()
        if len(self._tri):
            TriangleMesh(self._scene, np.ascontiguousarray(self._p0, dtype=np.float32),
                         np.ascontiguousarray(self._tri, dtype=np.int32))
        # commit now, on this thread (the lazy commit must not race between threads)
        self._scene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32),
                        query="OCCLUDED", dists=np.float32(0.0))

    def __getstate__(self) -> dict:
        # picklable (Dask ships a radiosity solution to its workers): all but the Embree scene,
        # rebuilt on load from the same float32 triangles, so every ray gives the same answer
        return {k: v for k, v in self.__dict__.items() if k != "_scene"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._commit()

    def union(self, points: np.ndarray, triangles: np.ndarray,
              double_sided: np.ndarray | None = None) -> "UnionOccluders":
        """These occluders plus a few more triangles (world [m]): a :class:`UnionOccluders`
        sharing this Embree scene (built once: of 10^6 input triangles it is ~200 MB), the
        extra triangles in a small scene of their own (:class:`UnionOccluders`)."""
        return UnionOccluders(self, points, triangles, double_sided)

    def _run_occluded(self, org, d, tfar) -> np.ndarray:
        """Blocked (k,) of prepared float32 rays (local frame) against the Embree scene."""
        return self._scene.run(org, d, dists=tfar, query="OCCLUDED") == 0  # 0 = occluded

    def _run_intersect(self, org, d, tfar) -> dict:
        """embreex's INTERSECT output (``output=1``) of float32 rays (local frame)."""
        return self._scene.run(org, d, dists=tfar, query="INTERSECT", output=1)

    # ------------------------------------------------------------------ helpers
    def _ray_eps(self, local_origins: np.ndarray) -> np.ndarray:
        """Per-ray epsilon [m]: the scene's, or 64 ulps of the origin's own magnitude."""
        a = np.abs(local_origins)
        return np.maximum(self.epsilon, _REL_EPS * np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2]))

    @staticmethod
    def _offset(points: np.ndarray, normals: np.ndarray, toward: np.ndarray,
                eps) -> np.ndarray:
        """Move ``points`` by ``eps`` along ``normals``, to the side ``toward - points`` is on."""
        side = np.einsum("ij,ij->i", normals, toward - points)
        sign = np.where(side < 0, -1.0, 1.0)
        return points + (sign * eps)[:, None] * normals

    # ------------------------------------------------------------------ queries
    def convex_inside(self, points: np.ndarray) -> np.ndarray | None:
        """Where visibility is certain: ``None`` unless the triangles bound a convex region (an
        empty room: every vertex on the same side of every triangle's plane, within epsilon;
        checked once, for up to :data:`CONVEX_TRIANGLES` triangles), else per point ``(k,)``
        whether it lies in that region -- then no segment from it to another point of the
        region (one on the triangles) can be blocked: the region holds the segment, and each
        triangle's plane bounds it."""
        if not hasattr(self, "_convex"):
            self._convex = None if self.n_triangles > CONVEX_TRIANGLES else \
                _convex_planes(self._p0, self._tri, self.epsilon)
        if self._convex is None:
            return None
        nrm, off = self._convex
        local = np.asarray(points, float).reshape(-1, 3) - self.centre
        return (local @ nrm.T - off >= -self.epsilon).all(axis=1)

    def occluded(self, origins: np.ndarray, targets: np.ndarray,
                 origin_normals: np.ndarray | None = None,
                 target_normals: np.ndarray | None = None) -> np.ndarray:
        """True where the open segment origin -> target is blocked by a triangle.

        ``origins`` (k, 3) and ``targets`` (k, 3) or (3,) in world metres. Where normals (unit,
        geometric) are given, that endpoint is offset by epsilon along its normal toward the other
        endpoint's side, so the surface it lies on never shadows it. The far end stops epsilon
        short of the (offset) target. Segments shorter than twice the two endpoints' epsilons
        are never occluded.
        """
        o = _as_rays("origins", origins, check=False)
        k = len(o)
        if np.shape(targets) == (3,):  # one target for all (a light): no (k, 3) copy
            q = _as_rays("targets", np.reshape(targets, (1, 3)))
            eps_q = max(self.epsilon, _REL_EPS * float(np.abs(q[0] - self.centre).max()))
        else:
            q, eps_q = _as_rays("targets", targets, k, check=False), -1.0
        none = np.zeros((1, 3))
        n_o = none if origin_normals is None else _as_rays("origin_normals", origin_normals, k,
                                                           check=False)
        n_q = none if target_normals is None else _as_rays("target_normals", target_normals, k,
                                                           check=False)
        blocked = np.zeros(k, dtype=bool)
        if not k:
            return blocked
        prepare_segments = _preparation(k)
        scene = self._scene if self.n_triangles else None

        def chunk(sl: slice):
            # each chunk prepared (module doc) into this thread's buffers, then traced
            org, d, tfar, index = _buffers()
            n_live, bad = prepare_segments(
                o, q, n_o, n_q, origin_normals is not None, target_normals is not None,
                self.centre, self.epsilon, _REL_EPS, eps_q, sl.start, sl.stop, org, d, tfar, index)
            if bad:
                return bad, 0
            if scene is not None and n_live:
                res = self._run_occluded(org[:n_live], d[:n_live], tfar[:n_live])
                if n_live == sl.stop - sl.start:
                    blocked[sl] = res
                else:
                    blocked[index[:n_live] + sl.start] = res
            return 0, n_live

        parts = _map_chunks(chunk, k)
        bad = 0
        for b, _ in parts:
            bad |= b
        for bit, name in ((1, "origins"), (2, "targets"), (4, "origin_normals"),
                          (8, "target_normals")):
            if bad & bit:
                raise ValueError(f"{name} contains non-finite values")
        self.rays_cast += sum(n for _, n in parts)
        return blocked

    def intersect(self, origins: np.ndarray, directions: np.ndarray, tmax: float | np.ndarray = np.inf,
                  *, origin_normals: np.ndarray | None = None, full: bool = False):
        """Closest hit along rays ``origins + t * directions/|directions|``, ``0 < t < tmax`` [m].

        Returns ``(t (k,) float64 [m], inf on miss; primitive (k,) int64, -1 on miss)``, or a
        :class:`Hit` when ``full``. With ``origin_normals`` the origins are offset by epsilon
        along them, to the side the direction points to (the returned ``t`` is measured from the
        offset origin).
        """
        o = _as_rays("origins", origins)
        k = len(o)
        d = _as_rays("directions", directions, k)
        norm = np.linalg.norm(d, axis=1)
        if k and norm.min() <= 0:
            raise ValueError("directions must be non-zero")
        n_o = None if origin_normals is None else _as_rays("origin_normals", origin_normals, k)
        tm = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (k,))
        t = np.full(k, np.inf)
        prim = np.full(k, -1, dtype=np.int64)
        bu = np.zeros(k)
        bv = np.zeros(k)
        nrm = np.zeros((k, 3))
        self.rays_cast += k
        if self.n_triangles and k:
            def chunk(sl: slice) -> None:
                u = d[sl] / norm[sl, None]
                lo = o[sl] - self.centre
                if n_o is not None:
                    lo = self._offset(lo, n_o[sl], lo + u, self._ray_eps(lo))
                tm32 = np.where(np.isfinite(tm[sl]), np.minimum(tm[sl], float(_MISS)),
                                float(_MISS)).astype(np.float32)
                res = self._run_intersect(lo.astype(np.float32), u.astype(np.float32), tm32)
                hit = res["primID"] >= 0
                idx = np.flatnonzero(hit) + sl.start
                t[idx] = res["tfar"][hit].astype(np.float64)
                prim[idx] = res["primID"][hit].astype(np.int64)
                bu[idx] = res["u"][hit]
                bv[idx] = res["v"][hit]
                if full and len(idx):
                    ng = res["Ng"][hit].astype(np.float64)
                    ln = np.linalg.norm(ng, axis=1)
                    nrm[idx] = ng / np.where(ln > 0, ln, 1.0)[:, None]

            _map_chunks(chunk, k)
        if full:
            return Hit(t, prim, bu, bv, nrm)
        return t, prim


class UnionOccluders(Occluders):
    """``base`` (an :class:`Occluders`) plus extra triangles, without building ``base`` again:
    the luminaire bodies of the interreflection (``usdgonio.solve``) and the closed small
    openings of the gather (:mod:`radiosity.hr.apertures`) each added to the 10^6 triangles of
    the input held a second and third Embree scene of all of them (~200 MB each, plus their
    float64 copies). The extra triangles get a small scene of their own in ``base``'s local
    frame (its centre; epsilon the larger of ``base``'s and the one the extra vertices ask for):
    a segment is blocked when either scene blocks it, a ray hits the nearer of the two hits,
    primitives ``>= base.n_triangles`` being the extra triangles in order -- what one scene of
    all the triangles answers, the same rays prepared the same way (bit for bit when the extra
    triangles lie within ``base``'s bounding box, as a luminaire in its room does).

    Holds a reference to ``base`` (its scene is shared, not copied); pickles with it."""

    def __init__(self, base: Occluders, points: np.ndarray, triangles: np.ndarray,
                 double_sided: np.ndarray | None = None):
        p, t, used = _checked_mesh(points, triangles)
        self._base = base
        self.centre = base.centre
        local = p - self.centre
        radius = float(np.abs(local[np.unique(t)]).max()) if len(t) else 0.0
        self.epsilon = max(base.epsilon, _REL_EPS * radius, _ABS_EPS)
        if len(used):
            lo = np.minimum(used.min(axis=0), self.centre - 0.5 * base.scale)
            hi = np.maximum(used.max(axis=0), self.centre + 0.5 * base.scale)
            self.scale = max(base.scale, float(np.linalg.norm(hi - lo)))
        else:
            self.scale = base.scale
        self.n_base = base.n_triangles
        self.n_triangles = base.n_triangles + len(t)
        two_b, two_x = base.double_sided, double_sided
        if two_b is None and two_x is None:
            self.double_sided = None
        else:
            self.double_sided = np.concatenate([
                np.zeros(base.n_triangles, bool) if two_b is None else two_b,
                np.zeros(len(t), bool) if two_x is None
                else np.asarray(two_x, bool).reshape(len(t))])
        self.rays_cast = 0
        self._xp0 = local
        self._xtri = t
        self._commit()

    @property
    def _p0(self) -> np.ndarray:
        """All vertices (base's, then the extra ones), local frame: for the rare whole-scene
        use (:meth:`convex_inside` of a small scene, a dome's portals), not kept."""
        return np.concatenate([self._base._p0, self._xp0])

    @property
    def _tri(self) -> np.ndarray:
        return np.concatenate([self._base._tri, self._xtri + len(self._base._p0)])

    def _commit(self) -> None:
        self._scene = self._base._scene
        self._xscene = rtcs.EmbreeScene()
        if len(self._xtri):
            TriangleMesh(self._xscene, np.ascontiguousarray(self._xp0, dtype=np.float32),
                         np.ascontiguousarray(self._xtri, dtype=np.int32))
        self._xscene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32),
                         query="OCCLUDED", dists=np.float32(0.0))

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("_scene", "_xscene")}

    def _run_occluded(self, org, d, tfar) -> np.ndarray:
        blocked = self._base._run_occluded(org, d, tfar)
        if len(self._xtri):
            rest = np.flatnonzero(~blocked)
            if len(rest):
                blocked[rest] = self._xscene.run(org[rest], d[rest], dists=tfar[rest],
                                                 query="OCCLUDED") == 0
        return blocked

    def _run_intersect(self, org, d, tfar) -> dict:
        res = self._base._run_intersect(org, d, tfar)
        if not len(self._xtri):
            return res
        # only as far as the base's hit: a farther extra triangle is not the nearest
        near = np.where(res["primID"] >= 0, res["tfar"], tfar).astype(np.float32)
        xr = self._xscene.run(org, d, dists=near, query="INTERSECT", output=1)
        take = (xr["primID"] >= 0) & ((res["primID"] < 0) | (xr["tfar"] < res["tfar"]))
        if take.any():
            res = {k: np.array(v, copy=True) for k, v in res.items()}
            for k in ("tfar", "u", "v", "Ng", "primID"):
                if k in res and k in xr:
                    res[k][take] = xr[k][take]
            res["primID"][take] += self.n_base
        return res
