"""Renderable meshes of a composed USD stage, as plain numpy records in metres, Z-up.

:func:`read_scene` walks the composed stage (instance proxies included) and returns a
:class:`SceneGeometry`: one :class:`MeshRecord` per renderable ``UsdGeomMesh`` — and one per
PointInstancer copy of a prototype mesh — with

* points in the **engine frame** (metres, Z-up: the stage's ``metersPerUnit`` and ``upAxis``
  and every transform applied, through :mod:`usdgonio.frame`), float64;
* triangles wound counter-clockwise seen from the **front**: USD's ``rightHanded`` orientation
  is counter-clockwise; ``leftHanded`` flips it, and so does a mirroring transform (negative
  determinant), as renderers do;
* each triangle's source face (``face_of_triangle``) and face-vertex corners
  (``corner_of_triangle``: indices into the ORIGINAL ``faceVertexIndices``), so faceVarying
  primvars (lightmap UVs) can be authored on the user's own topology;
* per-triangle diffuse reflectance from the bound materials (:mod:`.materials`).

Rules: invisible prims are pruned (visibility is inherited); ``guide`` and ``proxy`` purposes
are skipped (``default`` and ``render`` kept); PointInstancer prototypes are expanded with
``ComputeInstanceTransformsAtTime`` (prototype-root transforms included, ``invisibleIds`` and
the instancer's mask honoured) and never read as geometry by themselves; ``holeIndices`` faces
give no triangle; subdivision meshes are read as their control cage (warning). Non-Mesh gprims
(Cube, Sphere, ...) are not read (warning).

Errors (:class:`~.errors.StageError`, one line naming the file and prim): a stage that does not
open, no renderable mesh, bad topology (counts that do not sum to the index count, indices out of
range, negative counts). Oddities that do not stop a solve are one-line warnings in
:attr:`SceneGeometry.warnings`: degenerate faces and triangles, non-manifold edges, subdivision
cages, unauthored stage metrics, composition errors, unreadable materials.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..frame import stage_metrics, stage_to_engine, to_engine_points
from ..usd.schema import SENSOR_GRID
from ..usd.stage import open_stage
from .errors import StageError
from .materials import ReflectanceResolver
from .triangulate import triangulate

__all__ = ["MeshRecord", "SceneGeometry", "read_scene", "open_stage", "stage_label"]

_MAX_LISTED = 5
#: Largest engine-frame coordinate accepted [m]: squared distances of float32 coordinates
#: overflow long before float32's 3.4e38, and nothing lit is 1e15 m (0.1 light-year) across.
MAX_COORDINATE_M = 1e15


@dataclass(eq=False)
class MeshRecord:
    """One renderable mesh (or one PointInstancer copy of a prototype mesh).

    Attributes
    ----------
    path : prim path of the mesh (for a PointInstancer copy: the prototype mesh's path).
    points : (n, 3) float64 engine-frame positions [m, Z-up]; all of the mesh's points, in order.
    triangles : (t, 3) int64 indices into ``points``, counter-clockwise seen from the front.
    face_of_triangle : (t,) int64 source face of each triangle.
    corner_of_triangle : (t, 3) int64 face-vertex corner (index into ``face_vertex_indices``) of
        each triangle vertex: ``face_vertex_indices[corner_of_triangle] == triangles``.
    reflectance : (t,) float64 diffuse reflectance in [0, 1) per triangle.
    face_reflectance : (f,) float64 the same per source face.
    double_sided : the mesh's ``doubleSided``.
    face_vertex_counts, face_vertex_indices : the ORIGINAL topology (int64), holes included.
    local_to_engine : (4, 4) row-vector matrix, mesh-local (stage units) -> engine frame.
    flipped : True when the winding was reversed (``leftHanded`` xor a mirroring transform).
    instancer_path, instance_index : for a PointInstancer copy, the instancer and the instance's
        index in its arrays (``protoIndices`` order); ``None`` otherwise.
    instance_roots : instanceable ancestors (outermost first) that must be de-instanced to
        author on this mesh (empty for an ordinary prim).
    subdivision_scheme : the mesh's ``subdivisionScheme`` (read as its cage unless ``"none"``).
    materials : the distinct material paths bound to its faces (``full`` purpose).
    face_material : (f,) int64 index into ``materials`` per face, -1 where none resolved.
    """

    path: str
    points: np.ndarray
    triangles: np.ndarray
    face_of_triangle: np.ndarray
    corner_of_triangle: np.ndarray
    reflectance: np.ndarray
    face_reflectance: np.ndarray
    double_sided: bool
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    local_to_engine: np.ndarray
    flipped: bool = False
    instancer_path: str | None = None
    instance_index: int | None = None
    instance_roots: tuple[str, ...] = ()
    subdivision_scheme: str = "none"
    materials: tuple[str, ...] = ()
    face_material: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def name(self) -> str:
        """Unique name: the prim path, or ``"<instancer>[<index>]<prototype mesh path>"``."""
        if self.instancer_path is None:
            return self.path
        return f"{self.instancer_path}[{self.instance_index}]{self.path}"

    @property
    def writable(self) -> bool:
        """True when a lightmap can be authored on this mesh (not a PointInstancer copy)."""
        return self.instancer_path is None

    @property
    def n_corners(self) -> int:
        """Number of face-vertex corners of the source mesh."""
        return int(len(self.face_vertex_indices))

    def to_mesh_data(self):
        """This record as a :class:`radiosity.geometry.MeshData` (arrays shared, not copied)."""
        from radiosity.geometry import MeshData

        return MeshData(name=self.name, points=self.points, triangles=self.triangles,
                        face_of_triangle=self.face_of_triangle, reflectance=self.reflectance,
                        double_sided=self.double_sided, corner_of_triangle=self.corner_of_triangle,
                        n_corners=self.n_corners,
                        metadata={"path": self.path, "instancer_path": self.instancer_path,
                                  "instance_index": self.instance_index})


@dataclass(eq=False)
class SceneGeometry:
    """The meshes of one stage read at one time code.

    source : the stage's root layer (real path, or identifier for an in-memory stage).
    meters_per_unit, up_axis : the stage's metrics as USD resolves them (fallbacks included).
    stage_to_engine : (4, 4) row-vector matrix stage world -> engine frame.
    meshes : the records, in traversal order.
    warnings : one line each, naming the prim (USD's own warnings as ``"USD: ..."``).
    time : the time code attributes were read at (NaN for USD's default time).
    materials : per bound material path, ``{"reflectance": float | None, "source": str}``
        (``None``: it could not be read and its meshes fell back; ``source`` says why).
    not_solved : light emitters the solver does not solve yet, ``{"prim", "kind", "detail"}``
        each (meshes with an emissive material here; the solve adds the lights
        :func:`usdgonio.usd.read_lights` skips: DomeLight, mesh lights...). A solve names them in
        its summary; a light-source reader that learns to solve one removes it from this list.
    """

    source: str
    meters_per_unit: float
    up_axis: str
    stage_to_engine: np.ndarray
    meshes: list[MeshRecord]
    warnings: list[str] = field(default_factory=list)
    time: float = float("nan")
    materials: dict = field(default_factory=dict)
    not_solved: list = field(default_factory=list)

    @property
    def n_triangles(self) -> int:
        return int(sum(len(m.triangles) for m in self.meshes))

    def to_scene(self):
        """All records as a :class:`radiosity.geometry.Scene`."""
        from radiosity.geometry import Scene

        return Scene(m.to_mesh_data() for m in self.meshes)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) engine-frame bounds [m] of all triangles' points."""
        used = [m.points[np.unique(m.triangles)] for m in self.meshes if len(m.triangles)]
        if not used:
            return np.zeros(3), np.zeros(3)
        allp = np.concatenate(used)
        return allp.min(axis=0), allp.max(axis=0)


# ----------------------------------------------------------------------------- opening
def stage_label(stage) -> str:
    """The file a stage was opened from (root layer real path, else its identifier)."""
    layer = stage.GetRootLayer()
    return layer.realPath or layer.identifier


# ----------------------------------------------------------------------------- reading
def read_scene(stage, time=None, *, require_meshes: bool = True,
               default_reflectance: float | None = None) -> SceneGeometry:
    """Read every renderable mesh of a composed stage (a ``Usd.Stage`` or a path to open).

    ``time`` — a number or a ``Usd.TimeCode`` — is when attributes are read; by default the
    stage's start time code (:func:`usdgonio.usd.stage.read_time`), so meshes whose points are
    only time-sampled are read at their first frame. ``default_reflectance`` replaces
    :data:`~.materials.DEFAULT_REFLECTANCE` for faces whose material cannot be read. USD's own
    warnings while reading become lines of :attr:`SceneGeometry.warnings` (``"USD: ..."``).
    Raises :class:`StageError` when the stage holds no renderable mesh (unless
    ``require_meshes`` is False) or a mesh has bad topology.
    """
    from pxr import Usd

    from ..usd.diagnostics import new_messages, usd_diagnostics
    from ..usd.stage import read_time

    with usd_diagnostics() as diag:
        if not isinstance(stage, Usd.Stage):
            stage = open_stage(stage)
        reader = _Reader(stage, read_time(stage, time), default_reflectance)
        reader.run()
    if require_meshes and not reader.meshes:
        said = reader.composition_errors + diag.messages  # the likely cause, if USD said one
        cause = f"; {said[0]}" if said else ""
        raise StageError(f"{reader.label}: no renderable mesh in the stage "
                         f"(visible UsdGeomMesh prims of purpose default or render){cause}")
    meters, up = stage_metrics(stage)
    return SceneGeometry(source=reader.label, meters_per_unit=meters, up_axis=up,
                         stage_to_engine=reader.s2e, meshes=reader.meshes,
                         warnings=new_messages(diag.messages, reader.warnings) + reader.warnings,
                         time=reader.time.GetValue(),
                         materials=reader.resolver.summary(),
                         not_solved=reader.resolver.emitters())


@dataclass
class _Topology:
    counts: np.ndarray
    indices: np.ndarray
    local_points: np.ndarray
    corners: np.ndarray          # (t, 3) unflipped, holes removed
    faces: np.ndarray            # (t,)
    left_handed: bool
    double_sided: bool
    scheme: str
    face_rho: np.ndarray
    materials: tuple[str, ...]
    face_material: np.ndarray


class _Reader:
    def __init__(self, stage, time, default_reflectance=None):
        from pxr import UsdGeom

        self.stage = stage
        self.time = time
        self.label = stage_label(stage)
        self.s2e = stage_to_engine(stage)
        self.xcache = UsdGeom.XformCache(time)
        self.meshes: list[MeshRecord] = []
        self.warnings: list[str] = []
        self.resolver = ReflectanceResolver(self.warnings, default_reflectance)
        self._subdiv: list[str] = []
        self._other_gprims: list[str] = []
        self._topology_cache: dict[str, _Topology | None] = {}
        self._warned_degenerate: set[str] = set()
        self.composition_errors: list[str] = []

    # -- traversal
    def run(self) -> None:
        from pxr import Usd, UsdGeom

        self._check_metrics()
        predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
        it = iter(Usd.PrimRange.Stage(self.stage, predicate))
        for prim in it:
            if not prim.IsA(UsdGeom.Imageable):
                continue
            if self._invisible(prim):
                it.PruneChildren()
                continue
            if prim.IsA(UsdGeom.PointInstancer):
                it.PruneChildren()
                if self._renderable_purpose(prim):
                    self._read_instancer(prim)
                continue
            if prim.IsA(UsdGeom.Mesh):
                if self._renderable_purpose(prim):
                    self._read_mesh(prim)
            elif prim.IsA(UsdGeom.Gprim) and prim.GetTypeName() != SENSOR_GRID \
                    and self._renderable_purpose(prim):  # sensor grids are read as sensors
                self._other_gprims.append(f"{prim.GetPath()} ({prim.GetTypeName()})")
        self._summary_warnings()

    def _check_metrics(self) -> None:
        from pxr import UsdGeom

        if not UsdGeom.StageHasAuthoredMetersPerUnit(self.stage):
            self.warnings.append(f"{self.label}: metersPerUnit not authored; USD's fallback "
                                 f"{UsdGeom.GetStageMetersPerUnit(self.stage)} (centimetres) used")
        if not self.stage.HasAuthoredMetadata("upAxis"):
            self.warnings.append(f"{self.label}: upAxis not authored; USD's fallback "
                                 f"{UsdGeom.GetStageUpAxis(self.stage)!r} used")
        errors = self.stage.GetCompositionErrors() or []
        self.composition_errors = [f"composition error: {' '.join(str(e).split())}"
                                   for e in errors]
        for err in errors[:_MAX_LISTED]:
            self.warnings.append(f"{self.label}: composition error: {' '.join(str(err).split())}")
        if len(errors) > _MAX_LISTED:
            self.warnings.append(f"{self.label}: {len(errors) - _MAX_LISTED} more composition "
                                 f"error(s)")

    def _summary_warnings(self) -> None:
        self.resolver.finish()
        if self._subdiv:
            listed = ", ".join(self._subdiv[:_MAX_LISTED])
            more = f" and {len(self._subdiv) - _MAX_LISTED} more" if len(self._subdiv) > \
                _MAX_LISTED else ""
            self.warnings.append(f"{len(self._subdiv)} subdivision mesh(es) read as their control "
                                 f"cage (subdivisionScheme unauthored falls back to catmullClark; "
                                 f"author 'none' for polygonal meshes): {listed}{more}")
        if self._other_gprims:
            listed = ", ".join(self._other_gprims[:_MAX_LISTED])
            more = f" and {len(self._other_gprims) - _MAX_LISTED} more" if \
                len(self._other_gprims) > _MAX_LISTED else ""
            self.warnings.append(f"{len(self._other_gprims)} non-mesh gprim(s) not read (only "
                                 f"UsdGeomMesh is): {listed}{more}")

    def _invisible(self, prim) -> bool:
        from pxr import UsdGeom

        attr = UsdGeom.Imageable(prim).GetVisibilityAttr()
        return attr.Get(self.time) == UsdGeom.Tokens.invisible

    @staticmethod
    def _renderable_purpose(prim) -> bool:
        from pxr import UsdGeom

        purpose = UsdGeom.Imageable(prim).ComputePurpose()
        return purpose in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)

    # -- meshes
    def _read_mesh(self, prim) -> None:
        topo = self._topology(prim)
        if topo is None:
            return
        l2w = np.array(self.xcache.GetLocalToWorldTransform(prim), dtype=float)
        if not np.all(np.isfinite(l2w)):
            from ..usd.stage import bad_xform_op

            raise StageError(f"{self.label}: {prim.GetPath()}: transform is not finite "
                             f"({bad_xform_op(prim, self.time)})")
        roots = tuple(str(p.GetPath()) for p in _instance_ancestors(prim))
        self.meshes.append(self._record(prim, topo, l2w @ self.s2e, roots=roots))

    def _read_instancer(self, prim) -> None:
        from pxr import Usd, UsdGeom

        pi = UsdGeom.PointInstancer(prim)
        targets = pi.GetPrototypesRel().GetForwardedTargets()
        proto_indices = np.asarray(pi.GetProtoIndicesAttr().Get(self.time) or [], dtype=np.int64)
        if len(proto_indices) == 0:
            return
        bad = (proto_indices < 0) | (proto_indices >= len(targets))
        if bad.any():
            self.warnings.append(f"{prim.GetPath()}: {int(bad.sum())} protoIndices outside "
                                 f"0..{len(targets) - 1}; those instances skipped")
        xforms = pi.ComputeInstanceTransformsAtTime(self.time, self.time,
                                                    UsdGeom.PointInstancer.IncludeProtoXform,
                                                    UsdGeom.PointInstancer.IgnoreMask)
        if xforms is None or len(xforms) != len(proto_indices):
            self.warnings.append(f"{prim.GetPath()}: instance transforms do not resolve "
                                 f"(positions/orientations/scales do not match protoIndices); "
                                 f"instancer skipped")
            return
        xforms = np.asarray(xforms, dtype=float).reshape(-1, 4, 4)
        if not np.all(np.isfinite(xforms)):
            raise StageError(f"{self.label}: {prim.GetPath()}: instance transforms are not finite"
                             f" (positions, orientations or scales hold NaN or infinity)")
        mask = pi.ComputeMaskAtTime(self.time)
        keep = ~bad if not mask else (~bad & np.asarray(mask, dtype=bool))
        instancer_l2e = np.array(self.xcache.GetLocalToWorldTransform(prim), dtype=float) @ self.s2e

        predicate = Usd.TraverseInstanceProxies(Usd.PrimIsActive & Usd.PrimIsLoaded
                                                & ~Usd.PrimIsAbstract)
        for j, target in enumerate(targets):
            proto = self.stage.GetPrimAtPath(target)
            chosen = np.flatnonzero(keep & (proto_indices == j))
            if not proto or len(chosen) == 0:
                if not proto:
                    self.warnings.append(f"{prim.GetPath()}: prototype {target} does not exist")
                continue
            meshes = []
            it = iter(Usd.PrimRange(proto, predicate))
            for sub in it:
                if sub.IsA(UsdGeom.Imageable) and self._invisible(sub):
                    it.PruneChildren()
                    continue
                if sub != proto and sub.IsA(UsdGeom.PointInstancer):
                    self.warnings.append(f"{sub.GetPath()}: nested PointInstancer inside the "
                                         f"prototype of {prim.GetPath()} not read")
                    it.PruneChildren()
                    continue
                if sub.IsA(UsdGeom.Mesh) and self._renderable_purpose(sub):
                    meshes.append(sub)
            for mesh_prim in meshes:
                topo = self._topology(mesh_prim)
                if topo is None:
                    continue
                rel = np.array(self.xcache.ComputeRelativeTransform(mesh_prim, proto)[0], float)
                for i in chosen.tolist():
                    self.meshes.append(self._record(mesh_prim, topo, rel @ xforms[i] @ instancer_l2e,
                                                    instancer=str(prim.GetPath()), index=int(i)))

    def _topology(self, prim) -> _Topology | None:
        key = str(prim.GetPath())
        if key not in self._topology_cache:
            self._topology_cache[key] = self._read_topology(prim)
        return self._topology_cache[key]

    def _where(self, prim, attr) -> str:
        """File holding the strongest opinion of ``attr`` (the root layer when unknown)."""
        try:
            stack = attr.GetPropertyStack(self.time)
            if stack:
                layer = stack[0].layer
                return layer.realPath or layer.identifier
        except Exception:  # noqa: BLE001 - the label is only for messages
            pass
        return self.label

    def _read_topology(self, prim) -> _Topology | None:
        from pxr import UsdGeom

        mesh = UsdGeom.Mesh(prim)
        path = prim.GetPath()
        counts_attr, indices_attr = mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()
        counts = np.asarray(counts_attr.Get(self.time) or [], dtype=np.int64)
        indices = np.asarray(indices_attr.Get(self.time) or [], dtype=np.int64)
        points_attr = mesh.GetPointsAttr()
        raw_points = points_attr.Get(self.time)
        points = np.asarray(raw_points if raw_points is not None else [], dtype=np.float64)
        points = points.reshape(-1, 3)
        if len(counts) == 0 or len(points) == 0:
            self.warnings.append(f"{path}: mesh has no {'faces' if len(counts) == 0 else 'points'};"
                                 f" skipped")
            return None
        if counts.min() < 0:
            raise StageError(f"{self._where(prim, counts_attr)}: {path}: faceVertexCounts has a "
                             f"negative count ({int(counts.min())})")
        if int(counts.sum()) != len(indices):
            raise StageError(f"{self._where(prim, indices_attr)}: {path}: faceVertexCounts sum to "
                             f"{int(counts.sum())} but faceVertexIndices has {len(indices)} entries")
        if len(indices) and (indices.min() < 0 or indices.max() >= len(points)):
            bad = int(np.flatnonzero((indices < 0) | (indices >= len(points)))[0])
            raise StageError(f"{self._where(prim, indices_attr)}: {path}: faceVertexIndices[{bad}]"
                             f" = {int(indices[bad])} is outside the {len(points)} points")
        if not np.all(np.isfinite(points)):
            raise StageError(f"{self._where(prim, points_attr)}: {path}: points are not all finite")

        small = counts < 3
        if small.any():
            self.warnings.append(f"{path}: {int(small.sum())} face(s) with fewer than 3 vertices "
                                 f"give no triangle")
        tri = triangulate(counts, indices, points)
        corners, faces = tri.corners, tri.face_of_triangle
        holes = np.asarray(mesh.GetHoleIndicesAttr().Get(self.time) or [], dtype=np.int64)
        if len(holes):
            out = (holes < 0) | (holes >= len(counts))
            if out.any():
                self.warnings.append(f"{path}: {int(out.sum())} holeIndices outside "
                                     f"0..{len(counts) - 1} ignored")
            is_hole = np.zeros(len(counts), dtype=bool)
            is_hole[holes[~out]] = True
            keep = ~is_hole[faces]
            corners, faces = corners[keep], faces[keep]

        orientation = mesh.GetOrientationAttr().Get(self.time)
        scheme = str(mesh.GetSubdivisionSchemeAttr().Get(self.time) or "catmullClark")
        if scheme != "none":
            self._subdiv.append(str(path))
        face_rho, mat_of_face = self.resolver.face_reflectance(prim, counts, indices, self.time)
        materials = tuple(dict.fromkeys(m for m in mat_of_face if m is not None))
        lookup = {m: i for i, m in enumerate(materials)}
        face_material = np.array([lookup.get(m, -1) if m is not None else -1
                                  for m in mat_of_face], dtype=np.int64)
        self._check_manifold(path, indices[corners])
        return _Topology(counts=counts, indices=indices, local_points=points, corners=corners,
                         faces=faces, left_handed=orientation == UsdGeom.Tokens.leftHanded,
                         double_sided=bool(mesh.GetDoubleSidedAttr().Get(self.time)),
                         scheme=scheme, face_rho=face_rho, materials=materials,
                         face_material=face_material)

    def _check_manifold(self, path, triangles: np.ndarray) -> None:
        if len(triangles) == 0:
            return
        edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]],
                                        triangles[:, [2, 0]]]), axis=1)
        edges = edges[edges[:, 0] != edges[:, 1]]
        if len(edges) == 0:
            return
        keys = np.sort(edges[:, 0] * (int(edges.max()) + 1) + edges[:, 1])
        starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
        counts = np.diff(np.r_[starts, len(keys)])
        shared = int(np.count_nonzero(counts > 2))
        if shared:
            self.warnings.append(f"{path}: {shared} non-manifold edge(s) (shared by more than two "
                                 f"triangles)")

    def _record(self, prim, topo: _Topology, l2e: np.ndarray, *, roots=(), instancer=None,
                index=None) -> MeshRecord:
        from radiosity.geometry import degenerate_triangles

        mirrored = bool(np.linalg.det(l2e[:3, :3]) < 0)
        flipped = topo.left_handed != mirrored
        corners = topo.corners[:, [0, 2, 1]] if flipped else topo.corners
        corners = np.ascontiguousarray(corners)
        triangles = topo.indices[corners]
        points = to_engine_points(topo.local_points, l2e)
        reach = float(np.abs(points).max(initial=0.0))
        if not reach <= MAX_COORDINATE_M:
            raise StageError(f"{self.label}: {prim.GetPath()}: points reach {reach:.3g} m from the "
                             f"origin, beyond the {MAX_COORDINATE_M:g} m the solver's single-"
                             f"precision ray tracing can represent (check points, transforms "
                             f"and metersPerUnit)")
        degenerate = degenerate_triangles(points, triangles)
        if degenerate.any() and str(prim.GetPath()) not in self._warned_degenerate:
            self._warned_degenerate.add(str(prim.GetPath()))
            self.warnings.append(f"{prim.GetPath()}: {int(degenerate.sum())} degenerate (zero-area)"
                                 f" triangle(s) kept but never lit")
        return MeshRecord(path=str(prim.GetPath()), points=points, triangles=triangles,
                          face_of_triangle=topo.faces, corner_of_triangle=corners,
                          reflectance=topo.face_rho[topo.faces], face_reflectance=topo.face_rho,
                          double_sided=topo.double_sided, face_vertex_counts=topo.counts,
                          face_vertex_indices=topo.indices, local_to_engine=l2e, flipped=flipped,
                          instancer_path=instancer, instance_index=index,
                          instance_roots=tuple(roots), subdivision_scheme=topo.scheme,
                          materials=topo.materials, face_material=topo.face_material)


def _instance_ancestors(prim) -> list:
    """Instanceable ancestors of an instance proxy, outermost first."""
    if not prim.IsInstanceProxy():
        return []
    out = []
    parent = prim.GetParent()
    while parent and not parent.IsPseudoRoot():
        if parent.IsInstance():
            out.append(parent)
        parent = parent.GetParent()
    return out[::-1]
