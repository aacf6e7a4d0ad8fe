"""``usdgonio solve``: a USD stage in; illuminance lightmaps, a baked stage and sensor values out.

The pipeline is a sequence of small phases, each timed for the report (:mod:`usdgonio.report`)::

    read      open the stage, read its renderable meshes (metres, Z-up)        read_stage_scene
    lights    read its lights; measured models tabulated once per model       read_solve_lights
    sensors   sensors CSV (stage units, world) + GonioSensorGrid prims        read_sensors_csv,
                                                                               read_sensor_grids
    bake      lightmaps of direct illuminance (radiosity.bake.bake_direct):
              occluders, atlas, texels, direct + shadow edges, gutters        bake_lightmaps
    direct    direct illuminance at sensors and on PointInstancer copies      sensor_direct
    indirect  THE INTERREFLECTION HOOK: indirect lux per texel and sensor     compute_indirect
    compose   direct + indirect -> illuminance and luminance (rho E / pi) images, vertex values
    write     EXRs (lux and cd/m^2), the baked stage layers, the sensors CSV  write_outputs

Units: every engine quantity is in metres, Z-up, world space (the stage's ``metersPerUnit``,
``upAxis`` and transforms applied); illuminance E in lux; luminance ``rho E / pi`` in cd/m^2.

Indirect light plugs in at :func:`compute_indirect` only: it returns, per baked mesh, the
indirect illuminance of each texel (``MeshBake.texels`` order) and, per sensor, its indirect
illuminance; the rest of the pipeline adds it to the direct part (texels -> images and vertex
values via ``MeshBake.image_from``; sensors -> ``E_indirect`` column). It is the hierarchical
radiosity solver of ``radiosity.hr`` (default ``bounces = 1``: every bounce); ``bounces = 0``
gives direct light only. ``lightmaps = False`` skips the texels and lets the sensors' importance
drive the solve.

Distant lights (UsdLux DistantLight) are evaluated as point sources placed far away along the
light's direction (:func:`distant_as_point`): at ``1e5`` scene radii the illuminance differs from
``E_perp max(0, -n.dir)`` by less than 3e-5 relative, and shadow rays are parallel to 1e-5 rad.

The input stage is only ever opened for reading; every output is written atomically.
"""

from __future__ import annotations

import math
import re
import time
import warnings as _warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from radiosity.quality import PRESETS, preset

from .errors import UsdGonioError
from .fileio import CsvError, atomic_write, check_output_path, ensure_not_input, read_text_file

__all__ = ["SolveError", "SolveOptions", "SolveResult", "SensorSet", "PHASES",
           "solve", "read_stage_scene", "read_solve_lights", "fast_lights", "distant_as_point",
           "read_sensors_csv", "read_sensor_grids", "bake_lightmaps", "sensor_direct",
           "compute_indirect", "write_outputs", "write_sensors_csv", "memory_available_bytes",
           "SENSORS_HEADER", "SENSORS_OUT_HEADER"]

#: Phases in the order they run (keys of the report's ``seconds``).
PHASES = ("read", "lights", "sensors", "bake", "direct", "indirect", "compose", "write")
#: Header of the sensors CSV (BRIEF §5): stage units, world space, normal = where the meter faces.
SENSORS_HEADER = ("x", "y", "z", "nx", "ny", "nz")
#: Header of the results CSV: the sensor as given, then lux.
SENSORS_OUT_HEADER = SENSORS_HEADER + ("E_direct", "E_indirect", "E_total")
#: Distance of the stand-in point source of a distant light, in scene radii.
DISTANT_FACTOR = 1e5
#: Share of the memory headroom the lightmap bake may plan to use (the rest is the indirect
#: solve's, which runs while the bake's texels are held).
BAKE_SHARE = 0.5

Progress = Callable[[str, int, int], None]


class SolveError(UsdGonioError):
    """A stage that cannot be solved (no lights, a texel budget that does not fit in memory...)."""


@dataclass
class SolveOptions:
    """What ``usdgonio solve`` was asked for.

    texel_size : lightmap texel edge [m]; ``None`` = automatic for the quality.
    quality : ``draft | default | high``, a :data:`radiosity.quality.PRESETS` name.
    seed : seeds every random choice (shadow-edge samples); a solve is deterministic per seed.
    sensors, sensors_out : sensors CSV in (BRIEF §5) and results CSV out (both or neither).
    bounces : 0 = direct light only; > 0 (default) adds the interreflected light, all bounces
        (:func:`compute_indirect`).
    max_texels : cap on the total atlas texels (default: the quality's, and what fits in memory).
    uv_set : name of the lightmap UV primvar.
    preview : write the preview layer (grey-ramp displayColor, preview material binding).
    error_target : relative error target of the total illuminance (direct light is exact, so
        it bounds what the indirect light adds; default: the quality's
        :attr:`~radiosity.quality.Quality.error_target`): with lightmaps the area-weighted mean
        over the surfaces of each point's error relative to its own total, split between the
        radiosity solve and the texel gather (:meth:`~radiosity.quality.Quality.split`);
        sensors only (``lightmaps`` False): the mean relative error of the sensors' total
        illuminance.
    time_code : the time code the stage is read at (default: its ``startTimeCode``).
    default_reflectance : reflectance of faces whose material cannot be read and that have no
        ``displayColor`` (default :data:`usdgonio.stage.materials.DEFAULT_REFLECTANCE`).
    lightmaps : False = sensors only: no lightmaps are baked, and the interreflection solve is
        driven by the sensors' importance (it refines only what the sensors see, from a coarser
        solver mesh, :data:`SENSOR_PATCHES`).
    emissive_scale : luminance [cd/m^2] of an emissive material per unit of its emission's
        Rec. 709 luminance (``emissiveColor`` has no physical unit).
    look : the ``gonioLook`` variant selected in OUT: ``authored`` (the user's materials for
        final renders) or ``lightmap`` (the lightmap material for every purpose).
    scheduler : a Dask scheduler address: the texel final gather is split in chunks across its
        workers (:mod:`usdgonio.dgather`); ``None`` = local.
    memory_limit : memory the whole solve may hold [GB]; default half of the available memory
        (:class:`radiosity.memory.MemoryPlan`). Phases that would exceed it degrade (noted in
        the summary) or end in a one-line :class:`SolveError`.
    memory_source : where ``memory_limit`` comes from, for messages (default ``--memory-limit``;
        a batch job: its Dask worker's limit).
    model_cache : keep the luminaires' tabulated models and the solver mesh on disk
        (:mod:`radiosity.gonio.cache`, :mod:`radiosity.hr.mesh_cache`; ``$USDGONIO_CACHE_DIR``
        or ``$XDG_CACHE_HOME/usdgonio/models``), so a second solve does not rebuild them;
        False (``--no-cache``) builds them every time.
    """

    texel_size: float | None = None
    quality: str = "default"
    seed: int = 0
    sensors: Path | None = None
    sensors_out: Path | None = None
    bounces: int = 1
    max_texels: int | None = None
    uv_set: str = "lightmapUV"
    preview: bool = True
    error_target: float | None = None
    lightmaps: bool = True
    emissive_scale: float = 1.0
    time_code: float | None = None
    default_reflectance: float | None = None
    look: str = "authored"
    scheduler: str | None = None
    memory_limit: float | None = None
    memory_source: str | None = None
    model_cache: bool = True


@dataclass
class SensorSet:
    """Illuminance sensors in the engine frame.

    points, normals : (n, 3) metres, Z-up, world; unit normals (the direction the meter faces).
    fields : the CSV rows' six values as written in the file (echoed in the results CSV).
    path : the GonioSensorGrid prim path (grids) or the CSV file.
    e_direct, e_indirect : (n,) lux, once computed.
    """

    path: str
    points: np.ndarray
    normals: np.ndarray
    fields: list[str] = field(default_factory=list)
    e_direct: np.ndarray | None = None
    e_indirect: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points)

    @property
    def e_total(self) -> np.ndarray:
        ind = self.e_indirect if self.e_indirect is not None else 0.0
        return self.e_direct + ind


@dataclass
class SolveResult:
    """Everything a solve produced; ``report`` is the summary :mod:`usdgonio.report` prints."""

    source: Path
    output: Path
    files: list[Path]
    lightmaps: dict[str, Path]
    geometry: object
    lights: list
    bake: object
    sensors: SensorSet | None
    grids: list[SensorSet]
    report: dict
    messages: list[str]


# ----------------------------------------------------------------------------------- read
def read_stage_scene(path: Path, time_code: float | None = None,
                     default_reflectance: float | None = None):
    """``(stage, SceneGeometry)``: the composed stage and its renderable meshes (metres, Z-up),
    read at ``time_code`` (default: the stage's start time code). USD's own warnings while
    opening (missing sublayers, payloads...) are lines of ``SceneGeometry.warnings``.

    Raises :class:`~usdgonio.stage.StageError` for a stage that does not open or holds no mesh.
    """
    from .stage import open_stage, read_scene
    from .usd.diagnostics import new_messages, usd_diagnostics

    with usd_diagnostics() as diag:
        stage = open_stage(path)
        geometry = read_scene(stage, time_code, default_reflectance=default_reflectance)
    geometry.warnings[:0] = new_messages(diag.messages, geometry.warnings)
    return stage, geometry


def _model_cache_key(model) -> int:
    return id(model)


def fast_lights(lights: list, cache: dict | None = None) -> list:
    """Lights whose measured models are swapped for their tabulated fast path.

    A :class:`radiosity.gonio.IntensityModel` that is neither tabulated nor bilinear (both are
    already fast) is wrapped in a :class:`radiosity.gonio.TabulatedModel` of itself, built once
    per distinct model object (``read_lights`` already shares one model among identical
    luminaires, so nine copies of one fixture cost one tabulation). Analytic intensities (plain
    UsdLux emitters) are kept. The lights are modified in place and returned.
    """
    from radiosity.gonio import BilinearModel, IntensityModel, TabulatedModel

    cache = {} if cache is None else cache
    for light in lights:
        model = getattr(light, "intensity", None)
        declared = light.metadata.get("model")
        if isinstance(model, TabulatedModel) and declared not in (None, *_FAST_MODELS):
            # already tabulated for the solver (the on-disk cache, cached_fast_models)
            light.metadata["evaluated_as"] = f"tabulated({declared})"
            continue
        if not isinstance(model, IntensityModel) or isinstance(model, (TabulatedModel,
                                                                       BilinearModel)):
            continue
        key = _model_cache_key(model)
        if key not in cache:
            cache[key] = (model, TabulatedModel(model.table, source=model, error_samples=0))
        light.intensity = cache[key][1]
        light.metadata["evaluated_as"] = f"tabulated({light.metadata.get('model', model.name)})"
    return lights


def emissive_lights(stage, geometry, emissive_scale: float = 1.0) -> list:
    """Emitting meshes as :class:`radiosity.emissive.EmissiveMesh` lights, taken out of
    ``geometry.not_solved``: MeshLightAPI meshes (luminance of the LightAPI rules, ``normalize``
    dividing by the mesh's world area) and meshes whose bound material has an emission (its
    Rec. 709 luminance x ``emissive_scale`` cd/m^2 per unit; UsdPreviewSurface's
    ``emissiveColor`` has no physical unit). Both are Lambertian, emitting from the front
    faces (both for ``doubleSided`` meshes). A GeomSubset-bound emission stays not solved."""
    from pxr import UsdLux

    from radiosity.emissive import EmissiveMesh

    from .usd.usdlux import luminance_factor

    records = {r.path: r for r in geometry.meshes}
    lights, keep = [], []
    for item in geometry.not_solved:
        rec = records.get(item["prim"])
        prim = stage.GetPrimAtPath(item["prim"])
        lum = None
        if rec is not None and item["kind"] == "MeshLightAPI" and prim.HasAPI(UsdLux.MeshLightAPI):
            lum, _ = luminance_factor(prim, geometry.time)
            if prim.GetAttribute("inputs:normalize").Get(geometry.time):
                area = float(rec.to_mesh_data().areas.sum())
                lum = lum / area if area > 0 else 0.0
        elif rec is not None and item["kind"] == "emissive material" and item.get("whole_mesh"):
            lum = float(item.get("luminance", 0.0)) * float(emissive_scale)
        if lum is None or not rec.writable and item["kind"] != "MeshLightAPI":
            keep.append(item)
            continue
        m = rec.to_mesh_data()
        lights.append(EmissiveMesh(item["prim"], m.points, m.triangles, lum,
                                   double_sided=bool(np.any(m.double_sided)),
                                   metadata={"prim": item["prim"], "kind": item["kind"],
                                             "luminance_nit": lum}))
    geometry.not_solved[:] = keep
    return lights


def cached_fast_models(stats: dict | None = None):
    """``build(table, name, params)`` for :func:`~usdgonio.usd.read_lights`: a measured model the
    solver tabulates comes from the on-disk cache (:func:`radiosity.gonio.cache.cached_tabulation`:
    read, or built once and stored), so it is neither rebuilt nor re-tabulated; models that are
    already fast (``tabulated``, ``bilinear``) are built as usual. ``stats`` counts hits/misses."""
    from radiosity.gonio import build_model
    from radiosity.gonio.cache import cached_tabulation

    def build(table, name: str, params: dict):
        if name in _FAST_MODELS:
            return build_model(name, table, **params)
        return cached_tabulation(table, name, params, stats=stats)

    return build


#: Models the solver evaluates as they are (no tabulation).
_FAST_MODELS = ("tabulated", "bilinear")


def read_solve_lights(stage, geometry, progress: Progress | None = None,
                      emissive_scale: float = 1.0, *, model_cache: bool = True,
                      cache_stats: dict | None = None) -> tuple[list, list[str]]:
    """The stage's lights for a solve, ``(lights, warnings)``, fast path applied (from the
    on-disk model cache unless ``model_cache`` is False: :func:`cached_fast_models`); emitting
    meshes included (:func:`emissive_lights`).

    Raises :class:`SolveError` when the stage has no emitting light, and
    :class:`~usdgonio.usd.stage.LightError` when a light's photometry does not resolve.
    """
    from .usd import LightWarning, read_lights

    lo, hi = geometry.bounds()
    size = float(np.linalg.norm(hi - lo))
    skipped: list = []
    with _warnings.catch_warnings(record=True) as caught:
        _warnings.simplefilter("always", LightWarning)
        lights = read_lights(stage, geometry.time, scene_size_m=size if size > 0 else None,
                             not_solved=skipped,
                             build=cached_fast_models(cache_stats) if model_cache else None)
    messages = [str(w.message) for w in caught if issubclass(w.category, LightWarning)]
    geometry.not_solved[:0] = skipped
    lights += emissive_lights(stage, geometry, emissive_scale)
    if not lights:
        from .report import not_solved_text

        unsolved = ""
        if geometry.not_solved:
            unsolved = f"; not solved yet: {not_solved_text(geometry.not_solved)}"
        raise SolveError(f"{geometry.source}: no light in the stage (UsdLux lights, measured or "
                         f"plain, visible, of purpose default or render){unsolved}")
    if progress:
        progress("lights", 0, len(lights))
    fast_lights(lights)
    if progress:
        progress("lights", len(lights), len(lights))
    return lights, messages


def distant_as_point(light, centre: np.ndarray, radius: float):
    """A :class:`PointLuminaire` standing in for a :class:`DistantLuminaire`.

    Placed ``DISTANT_FACTOR x radius`` from ``centre`` [m] against the light's direction, with an
    isotropic intensity ``E_perp D^2`` [cd]: over the scene the illuminance is
    ``E_perp max(0, -n.dir)`` within ~2/DISTANT_FACTOR relative. Linking is kept.
    """
    from radiosity.lights import IsotropicIntensity, PointLuminaire

    distance = DISTANT_FACTOR * max(float(radius), 1e-3)
    position = np.asarray(centre, float) - distance * light.direction
    meta = dict(light.metadata)
    meta["distant_stand_in_m"] = distance
    return PointLuminaire(light.name, position, light.rotation,
                          IsotropicIntensity(light.illuminance_lux * distance ** 2), scale=1.0,
                          size_m=0.0, light_link=light.light_link, shadow_link=light.shadow_link,
                          metadata=meta)


def _engine_lights(lights: list, geometry) -> list:
    """Point luminaires only (distant lights replaced by their stand-ins)."""
    from radiosity.lights import DistantLuminaire

    lo, hi = geometry.bounds()
    centre, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    return [distant_as_point(L, centre, radius) if isinstance(L, DistantLuminaire) else L
            for L in lights]


# -------------------------------------------------------------------------------- sensors
def read_sensors_csv(path, stage_to_engine: np.ndarray) -> SensorSet:
    """Read a sensors CSV (header ``x,y,z,nx,ny,nz``; stage units, world space) into the engine
    frame. Non-unit normals are normalised; a zero, non-finite or malformed row is a
    :class:`~usdgonio.fileio.CsvError` naming the file and line."""
    from .frame import to_engine_points, to_engine_vectors

    path = Path(path)
    lines = read_text_file(path).splitlines()
    head = next((i for i, t in enumerate(lines) if t.strip()), None)
    if head is None:
        raise CsvError(path, f"empty file; expected header {','.join(SENSORS_HEADER)!r}", 1)
    names = tuple(t.strip() for t in lines[head].split(","))
    if names != SENSORS_HEADER:
        raise CsvError(path, f"expected header {','.join(SENSORS_HEADER)!r}, got "
                             f"{lines[head].strip()!r}", head + 1)
    rows, numbers = [], []
    for i in range(head + 1, len(lines)):
        text = lines[i].strip()
        if text:
            rows.append(text.replace(" ", "").replace("\t", ""))
            numbers.append(i + 1)
    values = np.zeros((len(rows), 6))
    for k, (text, line) in enumerate(zip(rows, numbers)):
        parts = text.split(",")
        if len(parts) != 6:
            raise CsvError(path, f"expected 6 values ({','.join(SENSORS_HEADER)}), got "
                                 f"{len(parts)}", line)
        try:
            values[k] = [float(p) for p in parts]
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise CsvError(path, f"not a number: {bad or '(empty)'!r}", line) from None
        if not np.all(np.isfinite(values[k])):
            raise CsvError(path, "value is not finite", line)
        if not np.any(values[k, 3:]):
            raise CsvError(path, "zero normal: a sensor must face a direction", line)
    points = to_engine_points(values[:, :3], stage_to_engine)
    normals = to_engine_vectors(values[:, 3:], stage_to_engine)
    return SensorSet(str(path), points, normals, rows)


def _is_float(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def read_sensor_grids(stage, stage_to_engine: np.ndarray, time=None) -> list[SensorSet]:
    """Every ``GonioSensorGrid`` prim of the stage as a :class:`SensorSet` (engine frame).

    ``points`` are local to the prim (stage units); normals default to the prim's local +Z
    (the stage's up for an untransformed grid) when not authored. Grids whose points and
    normals differ in length are a :class:`SolveError`.
    """
    from pxr import Usd, UsdGeom

    from .frame import to_engine_points, to_engine_vectors
    from .usd.schema import SENSOR_GRID
    from .usd.stage import read_time

    grids = []
    time = read_time(stage, time)
    cache = UsdGeom.XformCache(time)
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if prim.GetTypeName() != SENSOR_GRID:
            continue
        pts = prim.GetAttribute("points").Get(time) if prim.GetAttribute("points") else None
        pts = np.asarray(pts if pts is not None else [], float).reshape(-1, 3)
        nattr = prim.GetAttribute("normals")
        nrm = nattr.Get(time) if nattr and nattr.HasValue() else None
        if nrm is None or len(nrm) == 0:
            nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
            up = UsdGeom.GetStageUpAxis(stage)
            if up == "Y":
                nrm = np.tile([0.0, 1.0, 0.0], (len(pts), 1))
        nrm = np.asarray(nrm, float).reshape(-1, 3)
        if len(nrm) == 1 and len(pts) > 1:
            nrm = np.repeat(nrm, len(pts), axis=0)
        if len(nrm) != len(pts):
            raise SolveError(f"{prim.GetPath()}: GonioSensorGrid has {len(pts)} points but "
                             f"{len(nrm)} normals")
        if len(pts) and not (np.all(np.isfinite(pts)) and np.all(np.isfinite(nrm))):
            raise SolveError(f"{prim.GetPath()}: GonioSensorGrid points or normals are not finite")
        if len(nrm) and np.any(np.linalg.norm(nrm, axis=1) == 0):
            raise SolveError(f"{prim.GetPath()}: GonioSensorGrid has a zero normal")
        l2e = np.array(cache.GetLocalToWorldTransform(prim), float) @ stage_to_engine
        grids.append(SensorSet(str(prim.GetPath()), to_engine_points(pts, l2e),
                               to_engine_vectors(nrm, l2e)))
    return grids


# ----------------------------------------------------------------------------------- bake
def memory_available_bytes() -> int | None:
    """Memory available to this process [bytes] (:func:`radiosity.memory.memory_available_bytes`)."""
    from radiosity.memory import memory_available_bytes as available

    return available()


def _texel_cap(options: SolveOptions, reserved: float = 0.0) -> tuple[int, int]:
    """``(cap, quality cap)``: the texel budget that fits :data:`BAKE_SHARE` of the memory
    headroom (:data:`radiosity.atlas.BYTES_PER_TEXEL` each) less ``reserved`` bytes (the
    occluders, planned before they are built), and the quality's own."""
    from radiosity import memory
    from radiosity.atlas import BYTES_PER_TEXEL
    want = int(options.max_texels if options.max_texels is not None
               else preset(options.quality).max_texels)
    plan = memory.active() or memory.MemoryPlan.default()
    cap = plan.fit(want, BYTES_PER_TEXEL, BAKE_SHARE, reserved=reserved)
    return min(want, max(cap, 4096)), want


def plan_occluders(scene) -> float:
    """Bytes the ray caster's scene of ``scene`` (all its triangles) will hold, required of the
    memory plan in force *before* it is built (one-line error when it cannot fit)."""
    from radiosity import memory

    n_tri = int(sum(len(m.triangles) for m in scene))
    need = n_tri * memory.BYTES_PER_OCCLUDER_TRIANGLE
    plan = memory.active()
    if plan is not None:
        plan.require("occluders", need, f"the ray-casting scene of {n_tri} triangles")
    return float(need)


def _check_budget(scene, options: SolveOptions, cap: int) -> None:
    """A user-given texel size that cannot fit is an error saying how much it would need."""
    from radiosity.atlas import BYTES_PER_TEXEL

    if options.texel_size is None:
        return
    ts = float(options.texel_size)
    area = float(sum(m.areas[~m.degenerate].sum() for m in scene))
    need = 1.6 * area / ts ** 2
    if need > cap:
        from radiosity import memory

        plan = memory.active()
        have = f"; memory limit {memory.gb(plan.limit)} ({plan.source})" if plan else ""
        raise SolveError(f"--texel-size {ts:g} m over {area:.4g} m^2 of surface needs about "
                         f"{need:.3g} texels (~{need * BYTES_PER_TEXEL / 1e9:.3g} GB to bake), "
                         f"over the budget of {cap} texels{have}; use a larger --texel-size "
                         f"(at least {ts * math.sqrt(need / cap):.3g} m)")


def bake_lightmaps(geometry, lights: list, options: SolveOptions,
                   progress: Progress | None = None):
    """Direct-illuminance lightmaps of every writable mesh (PointInstancer copies only occlude).

    Returns ``(BakeResult, baked_records, occluders)``: ``baked_records[i]`` is the
    :class:`~usdgonio.stage.MeshRecord` of ``BakeResult.meshes[i]``.
    """
    from radiosity.atlas import BYTES_PER_TEXEL, TexelBudgetError
    from radiosity.bake import bake_direct, build_occluders
    from radiosity.geometry import Scene

    try:
        quality = preset(options.quality)
    except ValueError as exc:
        raise SolveError(str(exc)) from None
    if options.texel_size is not None and not (options.texel_size > 0
                                               and math.isfinite(options.texel_size)):
        raise SolveError(f"--texel-size must be a positive number of metres, got "
                         f"{options.texel_size!r}")
    full = geometry.to_scene()
    records = [r for r in geometry.meshes if r.writable]
    scene = Scene(r.to_mesh_data() for r in records)
    # plan first, then allocate: the occluders' share is promised before the texels are sized
    cap, wanted = _texel_cap(options, reserved=plan_occluders(full))
    _check_budget(scene, options, cap)
    if progress:
        progress("occluders", 0, 1)
    occluders = build_occluders(full)
    try:
        result = bake_direct(scene, _engine_lights(lights, geometry), options.texel_size,
                             quality, options.seed, progress, max_texels=cap,
                             on_budget="raise" if options.texel_size is not None else "reduce",
                             occluders=occluders)
    except TexelBudgetError as exc:
        raise SolveError(str(exc)) from None
    if cap < wanted and any("texel size raised" in m for m in result.messages):
        from radiosity import memory

        plan = memory.active()
        if plan is not None:
            plan.degrade("bake", f"lightmaps cut to {cap} texels (the quality's {wanted} would "
                                 f"need {memory.gb(wanted * BYTES_PER_TEXEL)}); texel size "
                                 f"{result.texel_size:.4g} m (memory limit "
                                 f"{memory.gb(plan.limit)}, {plan.source})")
    return result, records, occluders


def no_lightmaps(geometry, options: SolveOptions, sensor_sets: list[SensorSet]):
    """``bake_lightmaps``'s result for a sensors-only solve: no baked mesh, the occluders."""
    from radiosity.bake import BakeResult, build_occluders

    if not any(len(s) for s in sensor_sets):
        raise SolveError(f"{geometry.source}: --no-lightmaps needs sensors (--sensors S.csv or a "
                         f"GonioSensorGrid prim in the stage)")
    full = geometry.to_scene()
    plan_occluders(full)
    occluders = build_occluders(full)
    stats = {"texels": 0, "atlas_texels": 0, "edge_texels": 0, "texel_size_m": 0.0, "rays": 0,
             "seconds": {}}
    return BakeResult([], 0.0, options.quality, options.seed, stats, occluders), [], occluders


def sensor_direct(sensor_sets: list[SensorSet], lights: list, geometry, occluders) -> None:
    """Direct illuminance [lux] at every sensor (single-sided meters facing their normals)."""
    from radiosity.direct import direct_illuminance

    engine = _engine_lights(lights, geometry)
    for s in sensor_sets:
        s.e_direct = (direct_illuminance(s.points, s.normals, engine, occluders, False)
                      if len(s) else np.zeros(0))


def instancer_illuminance(stage, geometry, lights: list, occluders) -> dict[str, np.ndarray]:
    """Per-instance illuminance of each PointInstancer [lux]: the area-weighted mean of the
    direct illuminance at the triangle centroids of each copy (0 for hidden instances)."""
    from pxr import UsdGeom

    from radiosity.direct import direct_illuminance

    engine = _engine_lights(lights, geometry)
    sums: dict[str, dict[int, list[float]]] = {}
    for rec in geometry.meshes:
        if rec.writable:
            continue
        m = rec.to_mesh_data()
        ok = ~m.degenerate
        area = m.areas[ok]
        acc = sums.setdefault(rec.instancer_path, {}).setdefault(rec.instance_index, [0.0, 0.0])
        if not ok.any():
            continue
        cent = m.points[m.triangles[ok]].mean(axis=1)
        e = direct_illuminance(cent, m.normals[ok], engine, occluders, m.double_sided)
        acc[0] += float((e * area).sum())
        acc[1] += float(area.sum())
    out = {}
    for path, per in sums.items():
        prim = UsdGeom.PointInstancer(stage.GetPrimAtPath(path))
        n = max(len(prim.GetProtoIndicesAttr().Get() or []), max(per) + 1)
        values = np.zeros(n)
        for i, (s, a) in per.items():
            values[i] = s / a if a > 0 else 0.0
        out[path] = values
    return out


# ------------------------------------------------------------------------------- indirect
#: Barnes-Hut opening angle of the exact final gather at sensors (smaller = more exact).
SENSOR_THETA = 0.3


#: Root patches of the solver mesh asked for by default, and the link cap without memory pressure
#: (the solver's own defaults).
TARGET_PATCHES = 1000
#: Root patches of a sensors-only solve (``--no-lightmaps``): its error target is one of the
#: sensors' total light, and the importance-driven refinement adds elements only where they
#: look, so it starts coarse (the Slater room's 169 sensors: 0.15 % mean of E_total from the
#: first round at ~250 patches, 0.03 % at 1000 for 2.5x the solve's CPU).
SENSOR_PATCHES = 250
MAX_LINKS = 30_000_000
#: Fewest root patches the solver mesh is cut to before the indirect phase gives up.
MIN_PATCHES = 100
#: Initial (Barnes-Hut) links per root patch, measured (bench/memory/costs.py): 91 on the
#: Teapot stage (207 k links over 2286 patches). A solver mesh of N patches needs room for at
#: least ``LINKS_PER_PATCH * N`` links; refinement past that is capped by the link budget.
LINKS_PER_PATCH = 100
#: Share of the memory headroom the links may take (:data:`radiosity.memory.LINK_SHARE`).
from radiosity.memory import LINK_SHARE  # noqa: E402
#: Resident memory the indirect phase's code adds whatever the scene's size [bytes], measured
#: (``bench/memory/costs.py --kinds code``), rounded up: pymeshlab's libraries on import
#: (45 MiB); numba's runtime and the gather kernels loaded from their on-disk cache (48 MiB),
#: or compiled when that cache is cold (160 MiB: LLVM's working memory, which the allocator
#: keeps; 3 min wall at a load of 11).
PYMESHLAB_BYTES = 55e6
GATHER_KERNELS_BYTES = 55e6
GATHER_COMPILE_BYTES = 180e6


def indirect_code_bytes(compiled: bool = True) -> tuple[float, str]:
    """``(bytes, what)``: the resident memory the indirect phase's libraries will add to this
    process (none for what is already loaded), and a description for messages. The plan
    measures what the process holds (its resident memory now); this is what it does not hold
    yet but will, before the first link is allocated. ``compiled`` False: the gather will not
    load its compiled kernels (a sensor grid's: :func:`radiosity.hr.gather.kernels_for`)."""
    import sys

    from radiosity import memory

    need, what = 0.0, []
    if "pymeshlab" not in sys.modules:
        need += PYMESHLAB_BYTES
        what.append("pymeshlab")
    if not compiled:
        return need, " and ".join(what)
    from radiosity.hr import gather_kernels

    state = memory.jit_state(gather_kernels)
    if state == "cached":
        need += GATHER_KERNELS_BYTES
        what.append("the compiled gather kernels")
    elif state == "cold":
        need += GATHER_COMPILE_BYTES
        what.append("compiling the gather kernels (their on-disk cache is cold)")
    return need, " and ".join(what)


def gather_compiled(options: SolveOptions, sensor_sets: list[SensorSet]) -> bool:
    """Whether the indirect phase loads the compiled gather kernels (numba): a solve with
    interreflection, unless its only gather is a sensor grid of fewer than
    :data:`radiosity.hr.gather.COMPILED_POINTS` points (:func:`radiosity.hr.gather.kernels_for`)."""
    if options.bounces <= 0:
        return False
    from radiosity.hr.gather import COMPILED_POINTS

    n = sum(len(s) for s in sensor_sets)
    return options.lightmaps or n == 0 or n >= COMPILED_POINTS


def plan_indirect(geometry, bake, compiled: bool = True) -> tuple[int, int]:
    """``(target root patches, link cap)`` of the indirect solve under the memory plan in force.

    The solver mesh needs what :func:`radiosity.hr.mesh.build_bytes` plans for the input (no
    degradation: a :class:`~radiosity.memory.MemoryBudgetError` when it cannot fit); the links get
    :data:`LINK_SHARE` of the headroom at :data:`~radiosity.memory.BYTES_PER_LINK` each. When
    those cannot hold :data:`LINKS_PER_PATCH` links for each of :data:`TARGET_PATCHES` patches,
    the solver mesh is made coarser (down to :data:`MIN_PATCHES`, else the error), as the plan's
    ``degraded`` list says. ``compiled``: as :func:`indirect_code_bytes`.
    """
    from radiosity import memory

    plan = memory.active()
    if plan is None:
        return TARGET_PATCHES, MAX_LINKS
    n_tri = int(geometry.n_triangles)
    hint = "--bounces 0 solves direct light only"
    code, code_what = indirect_code_bytes(compiled)
    also = f" and {memory.gb(code)} for {code_what}" if code else ""
    if "cold" in code_what:
        hint += "; one solve under a larger limit fills the kernels' cache for the next ones"
    from radiosity.hr.mesh import build_bytes

    memory.trim()  # the bake's freed temporaries are not held
    plan.require("indirect", build_bytes(geometry.to_scene(), TARGET_PATCHES) + code,
                 f"the solver mesh of {n_tri} input triangles{also}", hint)
    links = plan.fit(MAX_LINKS, memory.BYTES_PER_LINK, LINK_SHARE, reserved=code)
    patches = min(TARGET_PATCHES, links // LINKS_PER_PATCH)
    if patches < MIN_PATCHES:
        plan.require("indirect", MIN_PATCHES * LINKS_PER_PATCH * memory.BYTES_PER_LINK
                     / LINK_SHARE + code, f"{MIN_PATCHES * LINKS_PER_PATCH} links over "
                     f"{MIN_PATCHES} solver patches, the coarsest indirect solve{also}", hint)
        patches = MIN_PATCHES
    if patches < TARGET_PATCHES:
        plan.degrade("indirect", f"solver mesh of {patches} root patches instead of "
                                 f"{TARGET_PATCHES} (room for {links} links under the memory "
                                 f"limit {memory.gb(plan.limit)}, {plan.source}"
                                 f"{f'; {memory.gb(code)} kept for {code_what}' if code else ''})")
    return patches, links


def _with_luminaire_bodies(occluders, geometry, lights: list):
    """``occluders`` plus the luminous openings of the measured area luminaires
    (:func:`radiosity.area.luminaire_bodies`), for the interreflection only; ``occluders``
    itself when there are none. A :meth:`~radiosity.visibility.Occluders.union`: the input's
    ray-casting scene is shared, not built a second time (of 10^6 triangles it was ~0.3 GB
    more held through the indirect phase)."""
    from radiosity.area import luminaire_bodies

    tris = luminaire_bodies(lights)
    if occluders is None or not len(tris):
        return occluders
    return occluders.union(tris.reshape(-1, 3), np.arange(3 * len(tris)).reshape(-1, 3))


def _mesh_cache(options: SolveOptions):
    """The solver-mesh cache's directory (the luminaire models' one), None with ``--no-cache``."""
    if not options.model_cache:
        return None
    from radiosity.npz_cache import default_cache_dir

    return default_cache_dir()


def compute_indirect(bake, records, lights: list, geometry, occluders,
                     sensor_sets: list[SensorSet], options: SolveOptions,
                     progress: Progress | None = None
                     ) -> tuple[list[np.ndarray], list[np.ndarray], dict]:
    """THE interreflection hook: ``(indirect lux per texel of each baked mesh, indirect lux per
    sensor of each sensor set, the solver's statistics)`` (``{}`` for direct light only).

    ``bounces = 0``: zeros (direct light only). ``bounces > 0``: the hierarchical radiosity
    solver of ``radiosity.hr`` (issue 5) is asked for a solution; sensors get its exact
    ``gather(points, normals)``, lightmap texels :func:`radiosity.hr.texel_gather.gather_texels` (exact
    gather on a sparse texel lattice, interpolated within each chart, occlusion-checked).
    """
    texels = [np.zeros(len(mb.texels)) for mb in bake.meshes]
    sensors = [np.zeros(len(s)) for s in sensor_sets]
    if options.bounces <= 0:
        return texels, sensors, {}
    try:
        from radiosity.hr import solve_indirect
    except ImportError as exc:  # pragma: no cover - depends on the solver's state
        raise SolveError(f"--bounces {options.bounces}: the interreflection solver is not "
                         f"available ({exc})") from None
    from radiosity.direct import direct_illuminance

    engine = _engine_lights(lights, geometry)
    # interreflected light does not pass through a measured luminaire's opening (area.py)
    transport = _with_luminaire_bodies(occluders, geometry, engine)

    def direct(points, normals, occluders=occluders):
        # the solver passes the occluders of its own mesh for its elements (a remeshed chord
        # of a curved surface lies inside the input surface); texels and sensors keep the input;
        # luminaire bodies never shadow direct light
        occ = plain if occluders is transport else occluders
        return direct_illuminance(points, normals, engine, occ, False)

    plain = occluders

    # sensors alone: refine only what they see (importance), to the error target on their total
    # light (their direct light is exact); with lightmaps every surface counts
    seen = [s for s in sensor_sets if len(s)]
    importance = (tuple(np.concatenate([getattr(s, k) for s in seen])
                        for k in ("points", "normals", "e_direct"))
                  if seen and not options.lightmaps else None)
    error_target = (options.error_target if options.error_target is not None
                    else preset(options.quality).error_target)
    # lightmaps: the target is one of every surface's total light, shared by the solve (its
    # estimate) and the texel gather (its interpolation tolerance); sensors alone: the solve's
    # importance and their exact gather (folded below) each meet the whole of it
    solver_target, gather_tolerance = (preset(options.quality).split(error_target)
                                       if importance is None else (error_target, 0.0))
    steps = 1 + sum(1 for mb in bake.meshes if len(mb.texels)) + sum(1 for s in sensor_sets
                                                                       if len(s))
    done = 0
    if progress:
        progress("indirect", 0, steps)
    compiled = gather_compiled(options, sensor_sets)
    patches, max_links = plan_indirect(geometry, bake, compiled)
    if importance is not None:
        patches = min(patches, SENSOR_PATCHES)
    else:  # the preset's budget, not below the input's triangles (Quality.root_patches)
        patches = min(patches, max(preset(options.quality).root_patches,
                                   int(geometry.n_triangles)))
    say = (lambda msg: progress("indirect", 0, steps, msg)) if progress else None
    # a dome's quadrature steps between nearby points are not light to refine (radiosity.dome)
    resolution = max((float(getattr(L, "resolution", 0.0)) for L in engine), default=0.0)
    solution = solve_indirect(geometry.to_scene(), direct, transport, error_target=solver_target,
                              seed=options.seed, importance_points=importance, progress=say,
                              target_patches=patches, max_links=max_links,
                              direct_resolution=resolution, mesh_cache=_mesh_cache(options),
                              error_of="total")
    st = solution.stats
    if st.stop_reason.startswith("link budget") and max_links < MAX_LINKS:
        from radiosity import memory

        plan = memory.active()
        if plan is not None:
            plan.degrade("indirect", f"refinement stopped at {st.links} links (memory limit "
                                     f"{memory.gb(plan.limit)}, {plan.source}: "
                                     f"{memory.BYTES_PER_LINK} B per link); error estimate "
                                     f"{st.error_estimate:.3g} for a target of {solver_target:g}")
    from radiosity.hr.texel_gather import gather_texels, texel_spacing

    from .dgather import open_gather

    exact = open_gather(options.scheduler, solution)  # local, or split across Dask workers
    from radiosity.hr.error_estimate import surface_floor

    # the gather's tolerance counts against the light the solve's did (dark texels: its floor)
    lux_floor = surface_floor(solution)
    from radiosity.hr.texel_read import read_solution

    n_read = n_gathered = 0
    gather_err = []
    done += 1
    for i, mb in enumerate(bake.meshes):
        tx = mb.texels
        if len(tx):
            if progress:
                progress("indirect", done, steps, f"texels of {records[i].path}")
            # texels: the solution read directly where it is accurate enough for the texel's
            # total (radiosity.hr.texel_read), else exact gather on a sparse lattice,
            # interpolated within each chart
            k = texel_spacing(solution, mb.atlas.texel_size, preset(options.quality))
            chart = np.asarray(mb.atlas.chart_of_triangle)[tx.triangle]
            faces = (1, -1) if records[i].double_sided else (1,)
            # a texel's value sums its faces' light, each read or gathered against the texel's
            # total: each face gets its share of the tolerance, so that the two together keep it
            tol = gather_tolerance / len(faces)
            texels[i] = np.zeros(len(tx))
            for sign in faces:  # both faces: a flipped normal gathers the back side
                nrm = sign * tx.normal
                h, read = read_solution(solution, tx.position, nrm, mb.direct, tol, lux_floor)
                g = np.flatnonzero(~read)
                n_read += int(read.sum())
                n_gathered += len(g)
                if len(g):
                    # buried_nan: NaN at texels buried inside an object, filled like gutters
                    h[g] = gather_texels(solution, tx.position[g], nrm[g], tx.rows[g], tx.cols[g],
                                         chart[g], spacing=k, exact=exact, direct=mb.direct[g],
                                         buried_nan=True, tolerance=tol, floor=lux_floor)
                texels[i] = texels[i] + h
            done += 1
    for j, s in enumerate(sensor_sets):
        if len(s):
            if progress:
                progress("indirect", done, steps, f"sensors {s.path}")
            # the gather resolves each traced sender's light down to r < 0.1 d (gather.py), so
            # theta only sets how finely visibility is traced: 0.3 agrees with 0.05 to 0.01 %
            h, e = exact(solution, s.points, s.normals, theta=SENSOR_THETA, return_error=True)
            sensors[j] = np.asarray(h, float)
            # the target is on their total light (direct is exact)
            ed = s.e_direct
            gather_err.append((sensors[j] + ed, np.asarray(e, float)))
            done += 1
    exact.close()
    if progress:
        progress("indirect", steps, steps)
    stats = solution.stats.as_dict()
    stats["solver_target"] = float(solver_target)
    stats["gather_tolerance"] = float(gather_tolerance)
    stats["texels_read"] = n_read          # read from the solution (texel faces)
    stats["texels_gathered"] = n_gathered  # by the texel gather
    if gather_err:
        _fold_gather_error(stats, gather_err, error_target)
    if exact.stats:
        stats["split_gather"] = exact.stats
    return texels, sensors, stats


def _fold_gather_error(stats: dict, parts, error_target: float) -> None:
    """Add the sensors' gather error to the solve's estimate (in place): the mean over the
    sensors of the gather's own error estimate relative to each sensor's light ``parts[i][0]``
    (its total, direct being exact; floored at 5 % of their mean, as
    the importance weights are), ``gather_error_estimate``; the
    estimate becomes the larger of the two, and a gather that misses the target (light through
    an opening its rays cannot resolve) says so in ``stop_reason``."""
    h = np.concatenate([p[0] for p in parts])
    e = np.concatenate([p[1] for p in parts])
    floor = 0.05 * float(h.mean()) if len(h) else 0.0
    rel = float(np.mean(e / np.maximum(h, floor))) if floor > 0 else 0.0
    stats["gather_error_estimate"] = rel
    stats["error_estimate"] = max(float(stats.get("error_estimate", 0.0)), rel)
    if rel > error_target:
        stats["converged"] = False
        stats["stop_reason"] = (f"sensors: the gather's error estimate {rel:.3g} (its shadow "
                                f"rays' sampling) puts the total over the target")


# ---------------------------------------------------------------------------------- write
def _identifier(path: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_]+", "_", path.strip("/")) or "mesh"
    return name


def lightmap_directory(out: Path) -> Path:
    """Directory of the EXRs of a baked root ``out``: ``<base>.lightmaps`` beside it."""
    from .stage import baked_layer_paths

    _, _, data = baked_layer_paths(out)
    base = data.name[: -len(".gonio" + data.suffix)]
    return out.with_name(f"{base}.lightmaps")


def write_sensors_csv(path, sensors: SensorSet) -> None:
    """``x,y,z,nx,ny,nz,E_direct,E_indirect,E_total``: each sensor as given, then lux (``%.9g``),
    in the input's row order; written atomically."""
    total = sensors.e_total
    ind = sensors.e_indirect if sensors.e_indirect is not None else np.zeros(len(sensors))
    with atomic_write(path, "w") as out:
        out.write(",".join(SENSORS_OUT_HEADER) + "\n")
        for row, d, i, t in zip(sensors.fields, sensors.e_direct.tolist(), ind.tolist(),
                                total.tolist()):
            out.write(f"{row},{d:.9g},{i:.9g},{t:.9g}\n")


def write_outputs(source: Path, out: Path, bake, records, finals, instancers, lights,
                  sensors: SensorSet | None, grids: list[SensorSet], options: SolveOptions,
                  messages: list[str], progress: Progress | None = None,
                  summary: dict | None = None):
    """Write the EXRs, the baked stage and the sensors CSV; returns ``(files, lightmaps)``.
    A sensors CSV is recorded in the stage too (``GonioLightmaps/Sensors/<csv stem>``);
    ``summary`` (:func:`solve_summary`) goes on the BakeSettings prim as ``gonio:bake:*``."""
    from .stage import (BakeSettings, InstancerBake, MeshLightmap, SensorGridBake,
                        write_baked_stage, write_lightmap_exr)

    directory = lightmap_directory(out)
    if bake.meshes:
        directory.mkdir(exist_ok=True)
    bakes: dict = {}
    lightmaps: dict[str, Path] = {}
    files: list[Path] = []
    used: set[str] = set()
    for k, (mb, rec, fin) in enumerate(zip(bake.meshes, records, finals)):
        if progress:
            progress("write", k, len(bake.meshes))
        image, lum_image, vertex = fin
        if image.size == 0:
            messages.append(f"{rec.path}: no lightmap (no chartable triangle)")
            continue
        name = _identifier(rec.path)
        stem, n = name, 1
        while stem in used:
            n += 1
            stem = f"{name}_{n}"
        used.add(stem)
        illum = directory / f"{stem}.illuminance.exr"
        lum = directory / f"{stem}.luminance.exr"
        write_lightmap_exr(illum, image, None, quantity="illuminance", units="lux",
                           uv_set=options.uv_set, prim=rec.path)
        write_lightmap_exr(lum, lum_image, None, quantity="luminance", units="cd/m2",
                           uv_set=options.uv_set, prim=rec.path)
        files += [illum, lum]
        lightmaps[rec.path] = illum
        bakes[rec.path] = MeshLightmap(mb.uv, mb.uv_index_per_corner, vertex, illum, lum,
                                       (mb.atlas.width, mb.atlas.height), bake.texel_size)
    for path, values in instancers.items():
        bakes[path] = InstancerBake(values)
    grid_bakes = [SensorGridBake(g.path, g.points, g.normals, g.e_direct, g.e_indirect)
                  for g in grids]
    if sensors is not None:
        name = re.sub(r"[^A-Za-z0-9_]", "_", Path(sensors.path).stem) or "sensors"
        grid_bakes.append(SensorGridBake(f"Sensors/{'_' + name if name[0].isdigit() else name}",
                                         sensors.points, sensors.normals, sensors.e_direct,
                                         sensors.e_indirect))
    settings = BakeSettings(uv_set=options.uv_set, texel_size=bake.texel_size,
                            quality=options.quality, seed=options.seed, bounces=options.bounces,
                            lights=[L.name for L in lights],
                            solver="direct" if options.bounces <= 0 else "hierarchical",
                            output_directory=directory, extra=dict(summary or {}))
    files = write_baked_stage(source, out, bakes, settings, sensor_grids=grid_bakes,
                              preview=options.preview, look=options.look,
                              warnings=messages) + files
    if sensors is not None and options.sensors_out is not None:
        write_sensors_csv(options.sensors_out, sensors)
        files.append(Path(options.sensors_out))
    if progress:
        progress("write", len(bake.meshes), len(bake.meshes))
    return files, lightmaps


def solve_summary(options: SolveOptions, indirect: dict, seconds: float) -> dict:
    """What ``usdgonio report`` shows about a solve, recorded on its BakeSettings prim: the
    error target of the total light, its split (the radiosity solve's target, the texel gather's
    tolerance; :meth:`~radiosity.quality.Quality.split`), the solve's estimate against its
    share (relative; -1 = no estimate), its stop reason, elements and links, and the solve's
    wall time up to writing [s]."""
    indirect = indirect or {}
    estimate = indirect.get("error_estimate")
    target = options.error_target if options.error_target is not None else \
        preset(options.quality).error_target
    finite = estimate is not None and math.isfinite(float(estimate))
    return {"errorTarget": float(target) if options.bounces > 0 else 0.0,
            "solverTarget": float(indirect.get("solver_target", 0.0)),
            "gatherTolerance": float(indirect.get("gather_tolerance", 0.0)),
            "errorEstimate": float(estimate) if finite else -1.0,
            "stopReason": str(indirect.get("stop_reason") or
                              ("direct light only" if options.bounces <= 0 else "")),
            "elements": int(indirect.get("elements", 0)),
            "links": int(indirect.get("links", 0)),
            "solveSeconds": float(seconds)}


# ----------------------------------------------------------------------------------- main
def _check_paths(source: Path, out: Path, options: SolveOptions) -> None:
    from .stage import baked_layer_paths
    from .stage.errors import WritebackError

    try:
        paths = list(baked_layer_paths(out))
    except WritebackError as exc:
        raise SolveError(str(exc)) from None
    check_output_path(out)
    for p in paths + [lightmap_directory(out)]:
        ensure_not_input(p, source)
    if (options.sensors is None) != (options.sensors_out is None):
        raise SolveError("give --sensors S.csv and --sensors-out E.csv together")
    if options.sensors_out is not None:
        check_output_path(options.sensors_out)
        ensure_not_input(options.sensors_out, source, options.sensors)
        for p in paths:
            if Path(options.sensors_out).resolve() == p.resolve():
                raise SolveError(f"{options.sensors_out}: would overwrite the baked stage {p}")
    if options.bounces < 0:
        raise SolveError(f"--bounces must be >= 0, got {options.bounces}")
    if options.default_reflectance is not None and not (0 <= options.default_reflectance
                                                         <= 0.99):
        raise SolveError(f"--default-reflectance must be in [0, 0.99], got "
                         f"{options.default_reflectance!r}")
    if options.time_code is not None and not math.isfinite(options.time_code):
        raise SolveError(f"--time must be a finite time code, got {options.time_code!r}")
    if options.look != "authored" and not options.preview:
        raise SolveError(f"--look {options.look} lives in the preview layer: do not combine it "
                         f"with --no-preview-layer")
    if options.error_target is not None and not (0 < options.error_target <= 1):
        raise SolveError(f"--error-target must be in (0, 1] (a relative error), got "
                         f"{options.error_target!r}")


def solve(stage_path, out_path, options: SolveOptions | None = None,
          progress: Progress | None = None) -> SolveResult:
    """Run the whole pipeline (module doc); returns a :class:`SolveResult`.

    Every user error is a one-line :class:`~usdgonio.errors.UsdGonioError`. The solve runs
    under a :class:`radiosity.memory.MemoryPlan` (``options.memory_limit``): what it degraded
    is listed in ``report["memory"]`` and the messages; a phase that cannot fit, or an
    allocation that fails anyway, is a one-line :class:`SolveError` naming the phase. Python and
    numpy warnings raised inside become messages (``"<phase>: <warning> (<where>)"``).
    """
    from radiosity import memory

    options = options or SolveOptions()
    try:
        plan = memory.MemoryPlan.default(options.memory_limit, options.memory_source)
    except ValueError as exc:
        raise SolveError(f"--memory-limit: {exc}") from None
    where = {"phase": "read"}

    def tracked(phase: str, done: int, total: int, note: str | None = None) -> None:
        where["phase"] = phase
        if note is not None and hasattr(progress, "note"):
            progress.note(note)
        if progress:
            progress(phase, done, total)

    with memory.using(plan), _warnings.catch_warnings(record=True) as caught:
        _warnings.simplefilter("always")
        try:
            result = _solve(stage_path, out_path, options, tracked, plan, where)
        except memory.MemoryBudgetError as exc:
            raise SolveError(str(exc)) from None
        except MemoryError as exc:
            raise SolveError(_out_of_memory(where["phase"], exc, plan)) from None
        except Exception as exc:  # C++ allocators (pymeshlab) report bad_alloc as their own type
            if "bad_alloc" in str(exc):
                raise SolveError(_out_of_memory(where["phase"], exc, plan)) from None
            raise
    extra = _warning_messages(caught)
    result.messages += extra
    result.report["messages"] += extra
    return result


def _out_of_memory(phase: str, exc: BaseException, plan) -> str:
    from radiosity import memory

    detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    _, limit, why = plan.limit_now()
    return (f"{phase}: out of memory ({detail}) under the memory limit of {memory.gb(limit)} "
            f"({why}); give a larger --memory-limit, a coarser --quality or --bounces 0")


def _warning_messages(caught) -> list[str]:
    """One line per distinct Python/numpy warning caught in a solve (with its count)."""
    counts: dict[str, int] = {}
    for w in caught:
        if issubclass(w.category, (DeprecationWarning, PendingDeprecationWarning, ImportWarning)):
            continue  # for developers, hidden by Python's default filters too
        where = f"{Path(w.filename).parent.name}/{Path(w.filename).name}:{w.lineno}"
        key = f"{w.category.__name__}: {w.message} ({where})"
        counts[key] = counts.get(key, 0) + 1
    return [k if n == 1 else f"{k}, {n} times" for k, n in counts.items()]


def _solve(stage_path, out_path, options: SolveOptions, progress: Progress, plan,
           where: dict) -> SolveResult:
    """:func:`solve` under its memory plan ``plan``; ``where["phase"]`` follows the phases."""
    from .report import build_report

    source, out = Path(stage_path), Path(out_path)
    t_start = time.perf_counter()
    seconds: dict[str, float] = {}
    _check_paths(source, out, options)

    def lap(phase: str, t0: float) -> float:
        t1 = time.perf_counter()
        seconds[phase] = seconds.get(phase, 0.0) + (t1 - t0)
        return t1

    t = time.perf_counter()
    if progress:
        progress("read", 0, 1)
    stage, geometry = read_stage_scene(source, options.time_code, options.default_reflectance)
    messages = list(geometry.warnings)
    if progress:
        progress("read", 1, 1)
    t = lap("read", t)

    lights, light_msgs = read_solve_lights(stage, geometry, progress, options.emissive_scale,
                                           model_cache=options.model_cache)
    messages += light_msgs
    if options.quality in PRESETS:
        from radiosity.area import set_targets

        set_targets(lights, options.quality)  # near-field integration to the quality's target
    t = lap("lights", t)

    where["phase"] = "sensors"
    sensors = (read_sensors_csv(options.sensors, geometry.stage_to_engine)
               if options.sensors is not None else None)
    grids = read_sensor_grids(stage, geometry.stage_to_engine, geometry.time)
    sensor_sets = ([sensors] if sensors is not None else []) + grids
    t = lap("sensors", t)

    where["phase"] = "bake"
    if gather_compiled(options, sensor_sets):
        from radiosity.visibility import load_compiled

        load_compiled()  # numba comes anyway: the bake's rays take the compiled preparation
    if options.lightmaps:
        bake, records, occluders = bake_lightmaps(geometry, lights, options, progress)
    else:
        bake, records, occluders = no_lightmaps(geometry, options, sensor_sets)
    messages += bake.messages
    t = lap("bake", t)

    rays0 = occluders.rays_cast
    if progress:
        progress("direct", 0, 1)
    sensor_direct(sensor_sets, lights, geometry, occluders)
    instancers = instancer_illuminance(stage, geometry, lights, occluders)
    if progress:
        progress("direct", 1, 1)
    extra_rays = occluders.rays_cast - rays0
    t = lap("direct", t)

    texel_ind, sensor_ind, indirect_stats = compute_indirect(bake, records, lights, geometry,
                                                             occluders, sensor_sets, options,
                                                             progress)
    for s, ind in zip(sensor_sets, sensor_ind):
        # last guard: illuminance is never negative (the parts are >= 0 by construction)
        s.e_direct = np.maximum(s.e_direct, 0.0)
        s.e_indirect = np.maximum(ind, 0.0)
    t = lap("indirect", t)

    where["phase"] = "compose"
    finals = []  # per mesh: (illuminance image, luminance image, vertex illuminance)
    texel_ind = [np.maximum(ind, 0.0) for ind in texel_ind]  # NaN (buried texels) stays
    totals = []  # per mesh: total lux per texel, buried texels as filled
    for mb, rec, ind in zip(bake.meshes, records, texel_ind):
        mesh = rec.to_mesh_data()
        values = mb.direct + ind
        if ind.any():
            image, _, vertex = mb.image_from(values, mesh)
            if np.isnan(values).any():
                values = image[mb.texels.rows, mb.texels.cols].astype(float)
        else:
            image, vertex = mb.image, mb.vertex_illuminance
        totals.append(values)
        rho = mesh.reflectance[mb.texels.triangle] if len(mb.texels) else np.zeros(0)
        lum_image = mb.image_from(rho * values / math.pi, mesh)[0] if image.size else image
        # last guard: lightmaps are never negative
        finals.append((np.maximum(image, 0), np.maximum(lum_image, 0), np.maximum(vertex, 0)))
    t = lap("compose", t)

    where["phase"] = "write"
    messages += plan.degraded
    from .usd.diagnostics import new_messages, usd_diagnostics

    with usd_diagnostics() as diag:  # the written root re-composes the input: same warnings
        files, lightmaps = write_outputs(source, out, bake, records, finals, instancers, lights,
                                         sensors, grids, options, messages, progress,
                                         summary=solve_summary(options, indirect_stats,
                                                               time.perf_counter() - t_start))
    messages += new_messages(diag.messages, messages)
    t = lap("write", t)
    seconds["total"] = time.perf_counter() - t_start
    report = build_report(geometry=geometry, lights=lights, bake=bake, sensor_sets=sensor_sets,
                          seconds=seconds, extra_rays=extra_rays, options=options, output=out,
                          messages=messages, indirect=indirect_stats,
                          not_solved=geometry.not_solved, materials=geometry.materials,
                          texel_totals=totals)
    report["memory"] = plan.as_report()
    return SolveResult(source, out, files, lightmaps, geometry, lights, bake, sensors, grids,
                       report, messages)
