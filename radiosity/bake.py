"""Direct-light lightmap baking: a plain-numpy pipeline the USD side calls.

    scene (MeshData list, world metres, Z-up) + PointLuminaires
      -> occluders (one Embree scene per distinct shadow-link set, normally one)
      -> per mesh: xatlas atlas -> texels -> exact direct illuminance with shadow rays
         (extra stratified samples in texels on a shadow edge) -> push-pull gutters
      -> per-vertex illuminance (mean over the vertex's corners of the lightmap sampled there)

Each texel's value is ``sum_L E_unshadowed_L(texel centre on its triangle's plane) x V_L``, where
``V_L`` is the fraction of the texel's shadow samples (on the surface) that see light L: one sample
(the centre clipped to the triangle) everywhere, ``per_side**2`` stratified samples where the
visibility of a light differs between 8-neighbouring texels.

The interreflection solver plugs in through :meth:`MeshBake.image_from`: add the indirect
illuminance per texel (same order as ``MeshBake.texels``) to ``MeshBake.direct`` and rebuild the
image and per-vertex values.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .area import is_area
from .atlas import BYTES_PER_TEXEL, MIN_PADDING, Atlas, TexelBudgetError, build_atlas
from .direct import direct_illuminance, near_field_mask, unshadowed_illuminance
from .geometry import MeshData, Scene
from .lightmap import fill_gutters, sample_lightmap
from .lights import PointLuminaire
from .quality import Quality, preset
from .texels import TexelSet, rasterize, texel_samples
from .visibility import Occluders

__all__ = ["bake_direct", "BakeResult", "MeshBake", "auto_texel_size", "build_occluders"]

Progress = Callable[[str, int, int], None]


def _nice_ceil(x: float) -> float:
    """Smallest value of the form {1, 2, 2.5, 5} x 10^k that is >= x."""
    k = math.floor(math.log10(x))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        v = m * 10.0 ** k
        if v >= x * (1 - 1e-12):
            return v
    return 10.0 ** (k + 1)  # pragma: no cover


def auto_texel_size(scene: Sequence[MeshData], target_texels: int) -> float:
    """Texel size [m] giving about ``target_texels`` covered texels over the scene's area,
    rounded up to a round number (1, 2, 2.5 or 5 x 10^k m)."""
    area = float(sum(m.areas[~m.degenerate].sum() for m in scene))
    if area <= 0:
        return 1.0
    return _nice_ceil(math.sqrt(area / float(target_texels)))


@dataclass
class MeshBake:
    """The bake of one mesh.

    Attributes
    ----------
    name : the mesh's name.
    atlas : its :class:`~radiosity.atlas.Atlas` (``uv``, ``uv_index_per_corner``, size).
    texels : the valued texels (positions, normals) - the hook for the indirect solver.
    direct : (T,) direct illuminance [lux] per texel of ``texels``.
    image : (H, W) float32 lightmap [lux], gutters filled (empty (0, 0) if nothing was charted).
    valid : (H, W) bool, texels with a computed value (the rest are push-pull gutter).
    corner_illuminance : (n_corners,) lightmap sampled at each face-vertex corner's UV [lux].
    vertex_illuminance : (n_points,) mean of the corner values at each point [lux].
    stats : per-mesh numbers (texels, rays, seconds per phase...).
    direct_back : double-sided meshes only, (T,): the part of ``direct`` received by the back
        face (from lights behind the front normal). ``direct`` sums both faces, which is right
        when one face is lit (the usual case, e.g. a doubleSided floor with flipped normals); a
        partition lit from both sides can be split into ``direct - direct_back`` (front) and
        ``direct_back``.
    """

    name: str
    atlas: Atlas
    texels: TexelSet
    direct: np.ndarray
    image: np.ndarray
    valid: np.ndarray
    corner_illuminance: np.ndarray
    vertex_illuminance: np.ndarray
    stats: dict = field(default_factory=dict)
    direct_back: np.ndarray | None = None

    @property
    def uv(self) -> np.ndarray:
        return self.atlas.uv

    @property
    def uv_index_per_corner(self) -> np.ndarray:
        return self.atlas.uv_index_per_corner

    def image_from(self, values: np.ndarray, mesh: MeshData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(image, corner values, vertex values)`` for per-texel ``values (T,)`` [lux]."""
        return _finish(mesh, self.atlas, self.texels, values)


@dataclass
class BakeResult:
    """Everything :func:`bake_direct` computed."""

    meshes: list[MeshBake]
    texel_size: float
    quality: str
    seed: int
    stats: dict
    occluders: Occluders | None
    messages: list[str] = field(default_factory=list)

    def sensors(self, points: np.ndarray, normals: np.ndarray,
                lights: Sequence[PointLuminaire]) -> np.ndarray:
        """Direct illuminance [lux] at sensors (single-sided meters facing their normals)."""
        return direct_illuminance(points, normals, lights, self.occluders, False)


def build_occluders(scene: Sequence[MeshData], include: Sequence[int] | None = None) -> Occluders:
    """One Embree scene of the meshes ``include`` (default all)."""
    idx = range(len(scene)) if include is None else include
    pts, tris, two, off = [], [], [], 0
    for i in idx:
        m = scene[i]
        pts.append(m.points)
        tris.append(m.triangles + off)
        two.append(np.full(len(m.triangles), bool(m.double_sided)))
        off += len(m.points)
    if not pts:
        return Occluders(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    return Occluders(np.concatenate(pts), np.concatenate(tris), np.concatenate(two))


def _shape_key(mesh: MeshData) -> tuple:
    """Topology of a mesh: equal keys are candidates for sharing one atlas (instances)."""
    return (len(mesh.points), mesh.n_corners, hash(mesh.triangles.tobytes()),
            hash(mesh.corners.tobytes()), hash(mesh.face_of_triangle.tobytes()))


def _edge_lengths(mesh: MeshData) -> np.ndarray:
    P = mesh.points[mesh.triangles]
    return np.linalg.norm(P - np.roll(P, 1, axis=1), axis=2)


def _congruent_texels(ref: MeshData, ref_lengths: np.ndarray, ref_texels: TexelSet,
                      mesh: MeshData, tol: float = 1e-6):
    """Whether ``mesh`` is ``ref`` moved rigidly (every triangle's edge lengths equal to
    ``tol`` x the longest edge: ``ref``'s atlas keeps its texel density and charts on it), and
    then ``ref_texels`` moved onto ``mesh`` (None when no single affine map carries ``ref``'s
    points onto ``mesh``'s; the texels must then be rasterised anew)."""
    lengths = _edge_lengths(mesh)
    scale = float(ref_lengths.max()) if ref_lengths.size else 0.0
    if lengths.shape != ref_lengths.shape or np.abs(lengths - ref_lengths).max(initial=0) > tol * scale:
        return False, None
    X = np.column_stack([ref.points, np.ones(len(ref.points))])
    A = np.linalg.lstsq(X, mesh.points, rcond=None)[0]            # (4, 3): rows p -> p A
    if np.abs(X @ A - mesh.points).max(initial=0) > tol * max(scale, 1e-12):
        return True, None

    def move(p):
        return p @ A[:3] + A[3]
    tx = dataclasses.replace(ref_texels, position=move(ref_texels.position),
                             position_centre=move(ref_texels.position_centre),
                             normal=mesh.normals[ref_texels.triangle])
    return True, tx


def _finish(mesh: MeshData, atlas: Atlas, texels: TexelSet, values: np.ndarray):
    """Image (gutters filled), per-corner and per-vertex values from per-texel values; a texel
    whose value is NaN (no value: buried inside an object, :mod:`radiosity.hr.texel_gather`) is
    filled like a gutter."""
    if atlas.width == 0 or atlas.height == 0:
        return (np.zeros((0, 0), np.float32), np.zeros(mesh.n_corners), np.zeros(len(mesh.points)))
    values = np.asarray(values, float)
    known = ~np.isnan(values)
    raw = texels.to_image(np.where(known, values, 0.0))
    valid = np.zeros(raw.shape, bool)
    valid[texels.rows[known], texels.cols[known]] = True
    image = fill_gutters(raw, valid)
    corner_uv = atlas.uv[atlas.uv_index_per_corner]
    corner_val = sample_lightmap(image, corner_uv)
    # per vertex: mean over the corners of charted triangles that use it
    good = atlas.chart_of_triangle >= 0
    c = mesh.corners[good].reshape(-1)
    v = mesh.triangles[good].reshape(-1)
    pair = np.unique(v * max(mesh.n_corners, 1) + c)  # each (vertex, corner) once (1-D key: fast)
    pv, pc = np.divmod(pair, max(mesh.n_corners, 1))
    s = np.bincount(pv, weights=corner_val[pc], minlength=len(mesh.points))
    n = np.bincount(pv, minlength=len(mesh.points))
    vertex_val = np.where(n > 0, s / np.maximum(n, 1), 0.0)
    return image, corner_val, vertex_val


def _edge_texels(texels: TexelSet, vis: np.ndarray) -> np.ndarray:
    """Bool (T,): texels whose visibility of a light differs from an 8-neighbour's.

    ``vis`` (L, T) with NaN where the light does not reach the texel's face at all.
    """
    H, W = texels.height, texels.width
    r, c = texels.rows + 1, texels.cols + 1
    edge_img = np.zeros((H, W), bool)
    img = np.full((H + 2, W + 2), np.nan, np.float32)
    for row in vis:
        img[r, c] = row
        me = img[1:-1, 1:-1]
        known = np.isfinite(me)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr or dc:
                    nb = img[1 + dr:H + 1 + dr, 1 + dc:W + 1 + dc]
                    # NaN != x is True: require both known
                    edge_img |= known & np.isfinite(nb) & (nb != me)
        img[r, c] = np.nan
    return edge_img[texels.rows, texels.cols]


def bake_direct(scene: Sequence[MeshData], lights: Sequence[PointLuminaire],
                texel_size: float | None = None, quality: str | Quality = "default", seed: int = 0,
                progress: Progress | None = None, *, max_texels: int | None = None,
                on_budget: str = "reduce", padding: int = MIN_PADDING,
                occluders: Occluders | None = None) -> BakeResult:
    """Bake direct-illuminance lightmaps for every mesh of ``scene``.

    Parameters
    ----------
    scene : meshes in world metres, Z-up (every mesh receives and occludes).
    lights : point luminaires (``light_link`` restricts the receivers by mesh name,
        ``shadow_link`` the occluders).
    texel_size : metres per texel; ``None``: as coarse as the lighting allows, at least the
        quality's :func:`auto_texel_size` (:func:`radiosity.texel_size.lighting_texel_size`).
    quality : a :class:`~radiosity.quality.Quality` preset or its name (``"draft" | "default" |
        "high"``); the bake reads its texel budget and shadow-edge sampling.
    seed : seeds the stratified shadow-edge samples (results are deterministic for a seed).
    progress : optional ``progress(phase, done, total)``.
    max_texels : cap on the total atlas texels (default: the quality's); ``on_budget`` =
        ``"reduce"`` raises the texel size to fit, ``"raise"`` raises
        :class:`~radiosity.atlas.TexelBudgetError` saying how much memory it would need.
    occluders : reuse an already built :class:`Occluders` of the whole scene.
    """
    q = preset(quality)
    scene = Scene(scene)
    lights = list(lights)
    cap = int(max_texels if max_texels is not None else q.max_texels)
    messages: list[str] = []
    times: dict[str, float] = {}

    def tick(phase: str, t0: float) -> float:
        t1 = time.perf_counter()
        times[phase] = times.get(phase, 0.0) + (t1 - t0)
        return t1

    def report(phase: str, done: int, total: int) -> None:
        if progress is not None:
            progress(phase, done, total)

    t = time.perf_counter()
    # --- texel size and budget
    if texel_size is None:  # as coarse as the lighting allows, within the texel budget
        from .texel_size import lighting_texel_size

        occluders = build_occluders(scene) if occluders is None else occluders
        report("direct probes", 0, 1)  # the direct light at probe points decides the size
        texel_size = lighting_texel_size(scene, lights, occluders,
                                         auto_texel_size(scene, q.target_texels),
                                         q.error_target)
    elif not (texel_size > 0 and math.isfinite(texel_size)):
        raise ValueError(f"texel size must be a positive number of metres, got {texel_size!r}")
    area = float(sum(m.areas[~m.degenerate].sum() for m in scene))
    need = 1.6 * area / texel_size ** 2
    if need > cap:
        if on_budget == "raise":
            raise TexelBudgetError(
                f"a texel size of {texel_size:.4g} m over {area:.4g} m^2 needs about {need:.3g} texels"
                f" (~{need * BYTES_PER_TEXEL / 1e9:.2g} GB to bake), over the cap of {cap};"
                f" use a larger texel size")
        new = _nice_ceil(texel_size * math.sqrt(need / cap))
        messages.append(f"texel size raised from {texel_size:.4g} m to {new:.4g} m to fit {cap} texels")
        texel_size = new

    # --- occluders: one scene per distinct shadow-link set
    report("occluders", 0, 1)
    if occluders is None:
        occluders = build_occluders(scene)
    occ_of_light: list[Occluders] = []
    cache: dict[tuple, Occluders] = {}
    for light in lights:
        if light.shadow_link is None:
            occ_of_light.append(occluders)
            continue
        key = tuple(i for i, m in enumerate(scene) if light.shadow_link(m.name))
        if key == tuple(range(len(scene))):
            occ_of_light.append(occluders)
            continue
        if key not in cache:
            cache[key] = build_occluders(scene, key)
        occ_of_light.append(cache[key])
    all_occ = [occluders] + list(cache.values())
    rays0 = sum(o.rays_cast for o in all_occ)
    report("occluders", 1, 1)
    t = tick("occluders", t)

    per_side = int(q.edge_samples_per_side)
    inset = 4.0 * occluders.epsilon
    results: list[MeshBake] = []
    near_total = 0
    area_texels: dict[str, int] = {}  # per area light: texels integrated over its surface
    shapes: dict[tuple, tuple] = {}  # instances of one prototype share its atlas and texels
    shared = 0
    for mi, mesh in enumerate(scene):
        mstats: dict = {}
        rays_before = sum(o.rays_cast for o in all_occ)
        # atlas
        report("atlas", mi, len(scene))
        used = sum(r.atlas.n_texels for r in results)
        key = _shape_key(mesh)
        texels = None
        same = False
        if key in shapes:
            ref, ref_lengths, ref_atlas, ref_texels = shapes[key]
            same, texels = _congruent_texels(ref, ref_lengths, ref_texels, mesh)
            same = same and ref_atlas.n_texels <= max(cap - used, 4096)
        if same:
            atlas = ref_atlas
            shared += 1
        else:
            atlas = build_atlas(mesh, texel_size, padding=padding,
                                max_texels=max(cap - used, 4096), on_budget=on_budget)
            messages.extend(f"{mesh.name}: {msg}" for msg in atlas.messages)
        t = tick("atlas", t)
        # texels
        report("texels", mi, len(scene))
        if texels is None or not same:
            texels = rasterize(mesh, atlas, inset=inset, coverage=False)
        if key not in shapes:
            shapes[key] = (mesh, _edge_lengths(mesh), atlas, texels)
        t = tick("texels", t)
        # direct light
        report("direct", mi, len(scene))
        mesh_lights = [i for i, L in enumerate(lights) if L.light_link is None or L.light_link(mesh.name)]
        T = len(texels)
        ds = mesh.double_sided
        mlights = [lights[i] for i in mesh_lights]
        direct = np.zeros(T)
        back = np.zeros(T) if ds else None

        def behind(L, idx=slice(None)):
            d = L.position - texels.position_centre[idx]
            return np.einsum("ij,ij->i", texels.normal[idx], d) < 0
        edge_mask = np.zeros(T, bool)
        want_edges = per_side > 0 and T > 0
        # one light at a time: memory stays O(texels) whatever the number of lights
        area_values: dict[int, np.ndarray] = {}  # area lights: soft shadows already in (area.py)
        for li in mesh_lights:
            L = lights[li]
            if hasattr(L, "direct_texels"):  # a dome: sparse lattice, interpolated (dome.py)
                chart = np.asarray(atlas.chart_of_triangle)[texels.triangle]
                e, n_area = L.direct_texels(texels.position, texels.normal, texels.rows,
                                            texels.cols, chart, atlas.texel_size,
                                            occ_of_light[li], ds)
            elif is_area(L):
                e, n_area = L.direct(texels.position, texels.normal, occ_of_light[li], ds,
                                     eval_points=texels.position_centre)
            if is_area(L):
                area_values[li] = e
                area_texels[L.name] = area_texels.get(L.name, 0) + n_area
                direct += e
                if ds:
                    back += e * behind(L)
                continue
            e = unshadowed_illuminance(texels.position_centre, texels.normal, L, ds)
            lit = np.flatnonzero(e > 0)
            if not len(lit):
                continue
            free = ~occ_of_light[li].occluded(texels.position[lit], L.position,
                                              origin_normals=texels.normal[lit])
            direct[lit] += e[lit] * free
            if ds:
                back[lit] += e[lit] * free * behind(L, lit)
            if want_edges:
                vis = np.full(T, np.nan)
                vis[lit] = free
                edge_mask |= _edge_texels(texels, vis[None, :])
        t = tick("direct", t)
        # extra samples on shadow edges: their value is recomputed from all lights
        n_edge = 0
        if want_edges and edge_mask.any():
            report("shadow edges", mi, len(scene))
            edge = np.flatnonzero(edge_mask)
            n_edge = len(edge)
            ss = texel_samples(mesh, atlas, texels, edge, per_side,
                               seed=int(np.random.SeedSequence([int(seed), mi]).generate_state(1)[0]),
                               inset=inset)
            owner_pos = np.searchsorted(edge, ss.owner)  # position of each sample's texel in `edge`
            new = np.zeros(n_edge)
            new_back = np.zeros(n_edge)
            for li in mesh_lights:
                L = lights[li]
                if li in area_values:
                    new += area_values[li][edge]
                    if ds:
                        new_back += area_values[li][edge] * behind(L, edge)
                    continue
                e = unshadowed_illuminance(texels.position_centre[edge], texels.normal[edge], L, ds)
                live = np.flatnonzero(e[owner_pos] > 0)
                if not len(live):
                    continue
                blocked = occ_of_light[li].occluded(ss.position[live], L.position,
                                                    origin_normals=ss.normal[live])
                free = np.bincount(owner_pos[live], weights=(~blocked).astype(float), minlength=n_edge)
                cnt = np.bincount(owner_pos[live], minlength=n_edge)
                contrib = e * np.where(cnt > 0, free / np.maximum(cnt, 1), 0.0)
                new += contrib
                if ds:
                    new_back += contrib * behind(L, edge)
            direct[edge] = new
            if ds:
                back[edge] = new_back
            t = tick("shadow edges", t)
        # only texels that receive light can be misjudged by far-field photometry
        near = int((near_field_mask(texels.position, mlights) & (direct > 0)).sum()) if T else 0
        near_total += near
        # images and vertices
        report("gutters", mi, len(scene))
        image, corner_val, vertex_val = _finish(mesh, atlas, texels, direct)
        valid = np.zeros(image.shape, bool)
        if image.size:
            valid[texels.rows, texels.cols] = True
        t = tick("gutters", t)
        mstats.update(texels=int(T), atlas_width=int(atlas.width), atlas_height=int(atlas.height),
                      charts=int(atlas.n_charts), edge_texels=int(n_edge), near_field_texels=near,
                      rays=int(sum(o.rays_cast for o in all_occ) - rays_before),
                      triangles=int(len(mesh.triangles)), degenerate=int(mesh.degenerate.sum()))
        results.append(MeshBake(mesh.name, atlas, texels, direct, image, valid, corner_val,
                                vertex_val, mstats, back))
        report("gutters", mi + 1, len(scene))
    if near_total:
        messages.append(f"{near_total} lit texels are closer than {5:g}x a luminaire's size to it:"
                        f" far-field photometry is approximate there")
    stats = {
        "meshes": len(scene),
        "triangles": int(sum(len(m.triangles) for m in scene)),
        "lights": len(lights),
        "texels": int(sum(r.stats["texels"] for r in results)),
        "atlas_texels": int(sum(r.atlas.n_texels for r in results)),
        "edge_texels": int(sum(r.stats["edge_texels"] for r in results)),
        "rays": int(sum(o.rays_cast for o in all_occ) - rays0),
        "texel_size_m": float(texel_size),
        "area_texels": area_texels,
        "shared_atlases": shared,
        "seconds": {k: round(v, 4) for k, v in times.items()},
    }
    return BakeResult(results, float(texel_size), q.name, int(seed), stats, occluders, messages)
