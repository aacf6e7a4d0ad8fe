"""Every light of a composed stage as the solver sees it: world space, metres, Z-up.

:func:`read_lights` returns :class:`radiosity.lights.PointLuminaire` and
:class:`radiosity.lights.DistantLuminaire` objects:

* **position / rotation.** ``world_m_zup = C (metersPerUnit * world_stage)`` with ``C`` the
  identity for Z-up stages and ``(x, y, z) -> (x, -z, y)`` for Y-up ones
  (:mod:`usdgonio.frame`); ``rotation`` (column vectors, light-local -> engine) is ``C`` times the
  nearest rotation to the linear part of the light's local-to-world matrix (scale and shear
  removed, a mirroring transform made proper with a warning). In the light frame the photometric
  nadir is -Z, C0 is +X, C90 is +Y (BRIEF §1).
* **GonioLightAPI lights** (kind ``"gonio"``): ``intensity = build_model(gonio:model, table)``
  of the authored absolute table (read from ``gonio:file`` only if the table is not authored);
  ``scale = inputs:intensity * 2^inputs:exposure * gonio:multiplier * tiltFactor(gonio:tilt:angle)
  * inputs:diffuse`` (colour is ignored: the measurement is already photometric);
  ``size_m`` = the largest dimension of ``gonio:opening``. A luminous opening that is not a
  point (:mod:`usdgonio.photometry.opening`) makes it an :class:`radiosity.area.AreaLuminaire`
  whose every point emits the distribution, normalised per direction like ``ies2rad``.
* **Point-like UsdLux lights with ShapingAPI ``shaping:ies:file``** (kind ``"ies"``, BRIEF
  §5): the file's absolute candela with the same ``scale`` (``gonio:multiplier`` and tilt being
  1). ``ies:normalize`` and a non-zero ``ies:angleScale`` are ignored with a warning.
* **Area lights with ``shaping:ies:file``** (Rect, Disk, Cylinder, SphereLight of radius > 0
  not ``treatAsPoint``): as UsdLux defines it, the profile's candela toward each emission
  direction multiply the light's luminance as a dimensionless factor (divided by the
  profile's mean intensity under ``ies:normalize``), from every point of its surface.
* **Plain UsdLux lights** (sphere, disk, rect, cylinder, distant): converted as
  :mod:`usdgonio.usd.usdlux` documents (luminance x projected area); sphere (radius > 0, not
  ``treatAsPoint``), disk, rect and cylinder lights are area luminaires emitting from their
  surfaces.
* **DomeLight / DomeLight_1** (kind ``"dome"``): a :class:`radiosity.dome.DomeLuminaire`, the
  luminance of the LightAPI rules (no ``normalize``) times an optional lat-long
  ``texture:file`` (any format OpenImageIO reads), pole +Y of the dome's frame (``DomeLight_1``
  ``poleAxis`` honoured); occluded by the scene. Its ``portals`` (``PortalLight`` prims:
  ``inputs:width`` x ``inputs:height`` rectangles in their local XY plane, transmitting along
  local -Z, under their transform) become :class:`radiosity.dome.Portal` s: the dome then
  lights the interior only through them. A PortalLight no dome's ``portals`` names is ignored
  (warned). ``guideRadius`` is a display hint in UsdLux (the radius of the guide sphere a viewer
  draws): the dome stays infinitely distant, the value is kept in the metadata only.
  Geometry lights are skipped with a warning.
* **Linking.** ``light_link`` / ``shadow_link`` are ``None`` (everything) for the default
  collections (``includeRoot``, no includes, excludes or expression), else predicates on prim
  path strings from ``CollectionAPI:lightLink`` / ``:shadowLink`` membership queries;
  ``inputs:shadow:enable = false`` makes ``shadow_link`` reject every occluder.
* **Visibility.** Invisible lights and lights of purpose ``guide`` or ``proxy`` are skipped;
  inactive prims are never traversed. Lights under instances are read through instance proxies.
* **Far field.** A warning when a luminaire's size exceeds 1/5 of the scene size (``scene_size_m``,
  by default the diagonal of the stage's world bounds [m]).

Warnings are issued with :func:`warnings.warn` (category :class:`LightWarning`), one line each,
starting with the prim path.
"""

from __future__ import annotations

import hashlib
import math
import warnings as _warnings
from pathlib import Path

import numpy as np

from radiosity.area import AreaLuminaire
from radiosity.lights import DistantLuminaire, PointLuminaire

from ..photometry.opening import opening_shape

from . import schema
from .stage import LightError, bad_xform_op
from .usdlux import ies_multiplier, is_area_light, luminance_factor, plain_emitter

__all__ = ["read_lights", "LightWarning", "FAR_FIELD_RATIO", "gonio_table", "stage_size_m"]

#: A luminaire larger than scene size x this ratio makes far-field photometry doubtful.
FAR_FIELD_RATIO = 0.2
_SKIPPED_TYPES = ("PortalLight", "GeometryLight")
_DOME_TYPES = ("DomeLight", "DomeLight_1")


class LightWarning(UserWarning):
    """Something about a light the solver works around (message starts with the prim path)."""


def _warn(prim_path, text: str) -> None:
    _warnings.warn(f"{prim_path}: {text}", LightWarning, stacklevel=3)


def _np(value) -> np.ndarray:
    return np.array(value, dtype=float)


# --------------------------------------------------------------------------- photometry
def gonio_table(prim, time=None):
    """The :class:`~radiosity.gonio.AngularTable` authored on a GonioLightAPI prim, or ``None``
    when its ``gonio:table:*`` arrays are not authored. :class:`LightError` if they are bad."""
    from radiosity.gonio import AngularTable

    polar = schema.get_value(prim, "gonio:table:polarAngles", time)
    plane = schema.get_value(prim, "gonio:table:planeAngles", time)
    candela = schema.get_value(prim, "gonio:table:candela", time)
    if polar is None or plane is None or candela is None or len(candela) == 0:
        return None
    polar, plane, candela = _np(polar), _np(plane), _np(candela)
    if candela.size != polar.size * plane.size:
        raise LightError(f"{prim.GetPath()}: gonio:table:candela has {candela.size} values, "
                         f"expected {plane.size} planes x {polar.size} polar angles")
    rotation = _np(schema.get_value(prim, "gonio:table:rotation", time)).reshape(3, 3)
    periodic = bool(schema.get_value(prim, "gonio:table:periodic", time))
    try:
        return AngularTable(polar, plane, candela.reshape(plane.size, polar.size), rotation,
                            periodic)
    except ValueError as exc:
        raise LightError(f"{prim.GetPath()}: bad gonio:table: {exc}") from None


def _resolved_file(prim, attr_name: str, time) -> Path:
    attr = prim.GetAttribute(attr_name)
    asset = attr.Get(time) if attr else None
    if asset is None or not asset.path:
        raise LightError(f"{prim.GetPath()}: {attr_name} is empty")
    resolved = asset.resolvedPath
    if not resolved:
        raise LightError(f"{prim.GetPath()}: {attr_name} @{asset.path}@: file not found")
    return Path(resolved)


def _read_file(prim, attr_name: str, time):
    from ..errors import PhotometryError
    from ..photometry import read_photometry

    path = _resolved_file(prim, attr_name, time)
    try:
        return read_photometry(path)
    except PhotometryError as exc:
        raise LightError(f"{prim.GetPath()}: {attr_name}: {exc}") from None


class _ModelCache:
    """One model per distinct (table, model, parameters): identical luminaires share it.
    ``build(table, name, params)`` makes a model (default: :func:`radiosity.gonio.build_model`)."""

    def __init__(self, build=None):
        self._models: dict = {}
        self._build = build

    def get(self, prim, table, name: str, params: dict):
        from radiosity.gonio import build_model

        digest = hashlib.sha1()
        for array in (table.polar_deg, table.plane_deg, table.candela, table.rotation):
            digest.update(np.ascontiguousarray(array).tobytes())
        digest.update(bytes([table.periodic]))
        key = (digest.hexdigest(), name, tuple(sorted(params.items())))
        if key not in self._models:
            try:
                self._models[key] = (build_model(name, table, **params) if self._build is None
                                     else self._build(table, name, params))
            except (ValueError, TypeError) as exc:
                raise LightError(f"{prim.GetPath()}: gonio:model {name!r}: {exc}") from None
            if name == "kernel":
                _note_smoothing(prim, table, getattr(self._models[key], "noise", None))
        return self._models[key]


#: Estimated noise from which the solve says that the kernel model smooths a table: beyond it,
#: measured nodes may move by more than 5 % (NODE_BAND noise standard deviations).
NOTED_NOISE = 0.025


def _note_smoothing(prim, table, noise: float | None = None) -> None:
    """Warn when the ``kernel`` model smooths ``table`` enough to move its measured nodes
    visibly: from one coarse polar line, structure finer than the grid and noise look alike.
    ``noise``: the model's own estimate (None for a model read from the cache: estimated here,
    as the model does)."""
    from radiosity.gonio.kernels import estimate_noise
    from radiosity.gonio.mls import NODE_BAND

    if noise is None:
        noise = estimate_noise(table, mirror_pole=True)
    if noise >= NOTED_NOISE:
        _warn(prim.GetPath(), f"its table reads as {noise:.1%} measurement noise, so the kernel "
                              f"model smooths it (every measured node kept within "
                              f"{NODE_BAND * noise:.0%}); gonio:model \"bilinear\" passes through "
                              f"every node")


# ---------------------------------------------------------------------------- validation
#: Light attributes that must be finite when authored; those in _NON_NEGATIVE also >= 0.
_CHECKED = ("inputs:intensity", "inputs:exposure", "inputs:diffuse", "inputs:color",
            "inputs:colorTemperature", "inputs:radius", "inputs:width", "inputs:height",
            "inputs:length", "inputs:angle", "inputs:shaping:focus", "inputs:shaping:cone:angle",
            "inputs:shaping:cone:softness", "gonio:multiplier", "gonio:opening",
            "gonio:tilt:angle", "gonio:tilt:angles", "gonio:tilt:factors",
            "gonio:table:polarAngles", "gonio:table:planeAngles", "gonio:table:candela",
            "gonio:kernel:support")
_NON_NEGATIVE = ("inputs:intensity", "inputs:diffuse", "inputs:color", "inputs:radius",
                 "inputs:width", "inputs:height", "inputs:length", "gonio:multiplier",
                 "gonio:tilt:factors", "gonio:table:candela")
#: Largest peak intensity accepted [cd]: beyond any luminaire, and 1 mm away it would already be
#: 1e26 lux, near the float32 range of the lightmaps.
MAX_CANDELA = 1e20
#: Largest |inputs:exposure| [stops] accepted (2^1000 is near the float64 range).
MAX_EXPOSURE = 1000.0


def _shown(value) -> str:
    text = " ".join(str(value).split())
    return text if len(text) <= 40 else text[:37] + "..."


def check_light_values(prim, time) -> None:
    """:class:`LightError` naming the prim and the attribute when an authored photometric or
    size attribute of a light (:data:`_CHECKED`) is NaN or infinite, or one that cannot be
    negative is (no fallback: any guess would be a silent wrong answer)."""
    for name in _CHECKED:
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasValue():
            continue
        value = attr.Get(time)
        try:
            array = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            continue
        if not np.all(np.isfinite(array)):
            raise LightError(f"{prim.GetPath()}: {name} = {_shown(value)} is not finite")
        if name in _NON_NEGATIVE and np.any(array < 0):
            raise LightError(f"{prim.GetPath()}: {name} = {_shown(value)} is negative")
        if name == "inputs:exposure" and abs(float(array)) > MAX_EXPOSURE:
            raise LightError(f"{prim.GetPath()}: {name} = {_shown(value)} is beyond "
                             f"+-{MAX_EXPOSURE:g} stops (2^exposure overflows)")


def _check_scale(prim, scale: float, peak: float | None, what: str) -> None:
    if not math.isfinite(scale) or scale < 0:
        raise LightError(f"{prim.GetPath()}: {what} = {scale:g} is not a finite non-negative "
                         f"number")
    if peak is not None and not (peak <= MAX_CANDELA):
        raise LightError(f"{prim.GetPath()}: peak intensity {peak:.3g} cd ({what} = {scale:.3g}) "
                         f"exceeds {MAX_CANDELA:g} cd, beyond any luminaire")


# ------------------------------------------------------------------------------ geometry
def _engine_frame(prim, xform_cache, to_engine: np.ndarray, time=None):
    from ..frame import to_engine_rotation

    local_to_world = _np(xform_cache.GetLocalToWorldTransform(prim))
    if not np.all(np.isfinite(local_to_world)):
        raise LightError(f"{prim.GetPath()}: light transform is not finite "
                         f"({bad_xform_op(prim, time)})")
    if abs(np.linalg.det(local_to_world[:3, :3])) < 1e-300:
        raise LightError(f"{prim.GetPath()}: light transform is singular (a zero scale): its "
                         f"orientation is undefined")
    local_to_engine = local_to_world @ to_engine
    rotation = to_engine_rotation(local_to_engine)
    mirrored = np.linalg.det(local_to_engine[:3, :3]) < 0
    return local_to_engine, local_to_engine[3, :3].copy(), rotation, mirrored


def stage_size_m(stage, time) -> float | None:
    """Diagonal [m] of the stage's world bounds (default and render purposes), or ``None``."""
    from pxr import UsdGeom

    cache = UsdGeom.BBoxCache(time, [UsdGeom.Tokens.default_, UsdGeom.Tokens.render],
                              useExtentsHint=True)
    box = cache.ComputeWorldBound(stage.GetPseudoRoot()).ComputeAlignedRange()
    if box.IsEmpty():
        return None
    size = box.GetSize()
    return float(UsdGeom.GetStageMetersPerUnit(stage)) * math.sqrt(sum(x * x for x in size))


# ------------------------------------------------------------------------------- linking
def _collection_predicate(collection):
    from pxr import Sdf

    include_root = collection.GetIncludeRootAttr().Get()
    includes = collection.GetIncludesRel().GetTargets()
    excludes = collection.GetExcludesRel().GetTargets()
    expression = None
    get_expr = getattr(collection, "GetMembershipExpressionAttr", None)
    if get_expr is not None:
        attr = get_expr()
        expression = attr.Get() if attr and attr.HasAuthoredValue() else None
    has_expression = expression is not None and not expression.IsEmpty()
    if include_root and not includes and not excludes and not has_expression:
        return None
    query = collection.ComputeMembershipQuery()

    def included(path: str) -> bool:
        return bool(query.IsPathIncluded(Sdf.Path(path)))

    return included


def _no_occluder(path: str) -> bool:
    """Shadow-link predicate of a light with ``inputs:shadow:enable = false``."""
    return False


def _links(prim, time):
    from pxr import UsdLux

    light = UsdLux.LightAPI(prim)
    light_link = _collection_predicate(light.GetLightLinkCollectionAPI())
    shadow_link = _collection_predicate(light.GetShadowLinkCollectionAPI())
    shadow_attr = prim.GetAttribute("inputs:shadow:enable")
    shadow_enabled = True
    if shadow_attr and shadow_attr.HasValue():
        shadow_enabled = bool(shadow_attr.Get(time))
    if not shadow_enabled:
        shadow_link = _no_occluder
    return light_link, shadow_link, shadow_enabled


# ---------------------------------------------------------------------------------- read
def _dome(prim, time, rotation, light_link, shadow_link, meta, stage_up, xform_cache,
          to_engine):
    """A :class:`radiosity.dome.DomeLuminaire` of a DomeLight (``usdlux.dome_emitter``)."""
    from radiosity.dome import DomeLuminaire

    from .usdlux import dome_emitter

    try:
        info = dome_emitter(prim, time, stage_up)
    except (OSError, FileNotFoundError, ValueError) as exc:
        raise LightError(f"{prim.GetPath()}: {exc}") from None
    for text in info["warnings"]:
        _warn(prim.GetPath(), text)
    _check_scale(prim, info["luminance"], None, "luminance [nit]")
    meta.update(info["parts"])
    meta.update(kind="dome", file=info["file"], luminance_nit=info["luminance"])
    guide = prim.GetAttribute("guideRadius")
    if guide and guide.HasAuthoredValue():  # a viewer's guide sphere, not lighting (module doc)
        meta["guide_radius"] = float(guide.Get(time))
    portals = _portals(prim, time, xform_cache, to_engine)
    meta["portals"] = [p.name for p in portals]
    return DomeLuminaire(str(prim.GetPath()), info["luminance"], rotation @ info["pole"],
                         info["image"], light_link=light_link, shadow_link=shadow_link,
                         metadata=meta, portals=portals)


def _portals(dome, time, xform_cache, to_engine) -> list:
    """The :class:`radiosity.dome.Portal` s a dome's ``portals`` relationship names (module
    doc); targets that are not visible PortalLights are ignored with a warning."""
    from radiosity.dome import Portal

    rel = dome.GetRelationship("portals")
    out = []
    for target in (rel.GetForwardedTargets() if rel else []):
        prim = dome.GetStage().GetPrimAtPath(target)
        if not prim or prim.GetTypeName() != "PortalLight":
            _warn(dome.GetPath(), f"portals: <{target}> is not a PortalLight; ignored")
            continue
        if _is_skipped(prim, time):
            _warn(dome.GetPath(), f"portals: <{target}> is invisible or a guide; ignored")
            continue
        size = []
        for name in ("inputs:width", "inputs:height"):
            attr = prim.GetAttribute(name)
            value = float(attr.Get(time)) if attr and attr.HasValue() else 1.0
            if not (math.isfinite(value) and value > 0):
                raise LightError(f"{target}: {name} must be a finite number > 0, got {value:g}")
            size.append(value)
        check_light_values(prim, time)
        m = _engine_frame(prim, xform_cache, to_engine, time)[0]
        local = np.array([[0, 0, 0, 1.0], [size[0], 0, 0, 0], [0, size[1], 0, 0], [0, 0, 1.0, 0]])
        centre, u, v, z = (local @ m)[:, :3]
        out.append(Portal.from_corners(str(target), centre, u, v, z))
    return out


def _luminaire(path, position, rotation, intensity, scale, size_m, light_link, shadow_link,
               meta, shape):
    """An :class:`AreaLuminaire` when the light has an emitting surface, else a point one."""
    if shape is None:
        return PointLuminaire(path, position, rotation, intensity, scale=scale, size_m=size_m,
                              light_link=light_link, shadow_link=shadow_link, metadata=meta)
    return AreaLuminaire(path, position, rotation, intensity, scale=scale,
                         size_m=max(size_m, shape.size_m), light_link=light_link,
                         shadow_link=shadow_link, metadata=meta, shape=shape)


def _is_skipped(prim, time) -> bool:
    from pxr import UsdGeom

    imageable = UsdGeom.Imageable(prim)
    if not imageable:
        return False
    if imageable.ComputeVisibility(time) == UsdGeom.Tokens.invisible:
        return True
    return imageable.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)


def _gonio_light(prim, time, cache: _ModelCache, override: str | None) -> dict:
    from radiosity.gonio import DEFAULT_MODEL

    table = gonio_table(prim, time)
    if table is None:  # only the file is authored
        photometry = _read_file(prim, "gonio:file", time)
        table = photometry.table
    model_name = override or str(schema.get_value(prim, "gonio:model", time) or DEFAULT_MODEL)
    params = {}
    degree = int(schema.get_value(prim, "gonio:kernel:degree", time) or 0)
    support = float(schema.get_value(prim, "gonio:kernel:support", time) or 0.0)
    if override is None and degree > 0:
        params["degree"] = degree
    if override is None and support > 0:
        params["support"] = support
    model = cache.get(prim, table, model_name, params)
    tilt_factor = 1.0
    angles = schema.get_value(prim, "gonio:tilt:angles", time)
    factors = schema.get_value(prim, "gonio:tilt:factors", time)
    if angles is not None and factors is not None and len(angles) > 0:
        if len(angles) != len(factors):
            raise LightError(f"{prim.GetPath()}: gonio:tilt:angles and gonio:tilt:factors "
                             f"differ in length ({len(angles)} vs {len(factors)})")
        tilt_angle = float(schema.get_value(prim, "gonio:tilt:angle", time))
        tilt_factor = float(np.interp(tilt_angle, _np(angles), _np(factors)))
    multiplier = float(schema.get_value(prim, "gonio:multiplier", time))
    opening = _np(schema.get_value(prim, "gonio:opening", time))
    file_attr = prim.GetAttribute("gonio:file")
    asset = file_attr.Get(time) if file_attr else None
    version = str(schema.get_value(prim, "gonio:formatVersion", time) or "")
    fmt = str(schema.get_value(prim, "gonio:format", time) or "ies")
    shape, shape_warnings = opening_shape(opening, version,
                                          "EULUMDAT" if fmt == "eulumdat" else "IES", table)
    for text in shape_warnings:
        _warn(prim.GetPath(), text)
    return {"kind": "gonio", "table": table, "model": model, "model_name": model_name,
            "factor": multiplier * tilt_factor, "size_m": float(np.max(np.abs(opening))),
            "file": asset.path if asset is not None else None,
            "tilt_factor": tilt_factor, "multiplier": multiplier, "shape": shape}


def _ies_light(prim, time, cache: _ModelCache, model_name: str) -> dict:
    photometry = _read_file(prim, "inputs:shaping:ies:file", time)
    path = prim.GetPath()
    normalize = prim.GetAttribute("inputs:shaping:ies:normalize")
    if normalize and normalize.HasValue() and bool(normalize.Get(time)):
        _warn(path, "shaping:ies:normalize is ignored: the file's absolute candela are used")
    angle_scale = prim.GetAttribute("inputs:shaping:ies:angleScale")
    if angle_scale and angle_scale.HasValue() and float(angle_scale.Get(time)) != 0.0:
        _warn(path, "shaping:ies:angleScale is not supported and is ignored")
    model = cache.get(prim, photometry.table, model_name, {})
    shape, shape_warnings = opening_shape(photometry.opening_m, photometry.version,
                                          photometry.format, photometry.table)
    for text in shape_warnings:
        _warn(path, text)
    return {"kind": "ies", "table": photometry.table, "model": model,
            "model_name": model_name, "factor": 1.0,
            "size_m": float(max(abs(x) for x in photometry.opening_m)),
            "file": prim.GetAttribute("inputs:shaping:ies:file").Get(time).path,
            "tilt_factor": 1.0, "multiplier": 1.0, "shape": shape}


def _area_ies(prim, time, cache: _ModelCache, model_name: str) -> tuple:
    """``(profile, scale)`` of an area light's ``shaping:ies:file``: a luminance multiplier
    (UsdLux ShapingAPI; :func:`.usdlux.ies_multiplier`), not photometry."""
    photometry = _read_file(prim, "inputs:shaping:ies:file", time)
    angle_scale = prim.GetAttribute("inputs:shaping:ies:angleScale")
    if angle_scale and angle_scale.HasValue() and float(angle_scale.Get(time)) != 0.0:
        _warn(prim.GetPath(), "shaping:ies:angleScale is not supported and is ignored")
    return (cache.get(prim, photometry.table, model_name, {}),
            ies_multiplier(prim, time, photometry.table))


def read_lights(stage, time=None, *, scene_size_m: float | None = None,
                model: str | None = None, not_solved: list | None = None, build=None) -> list:
    """Every emitting light of ``stage`` at ``time`` (a number or ``Usd.TimeCode``; default: the
    stage's start time code, :func:`usdgonio.usd.stage.read_time`).

    ``not_solved``, if given, receives ``{"prim", "kind", "detail"}`` for each light skipped
    here (GeometryLight, a PortalLight no dome names, mesh lights - which
    :mod:`usdgonio.solve` then turns into emitting surfaces), so a solve can name them in its
    summary. Domes are read with their portals (:mod:`radiosity.dome`).

    ``scene_size_m`` [m] sets the far-field check (default: the stage's bounds). ``model``, if
    given, replaces every light's reconstruction (e.g. ``"bilinear"`` for a quick look);
    otherwise GonioLightAPI lights use their ``gonio:model`` and plain UsdLux IES lights
    ``radiosity.gonio.DEFAULT_MODEL``. ``build(table, name, params)``, if given, makes each
    distinct model instead of :func:`radiosity.gonio.build_model` (the solver's cached fast path).

    Returns :class:`PointLuminaire` (point-like and area lights as far-field point sources) and
    :class:`DistantLuminaire` objects in traversal order, in metres, world space, Z-up. Each
    carries ``metadata`` with ``prim``, ``kind`` (``gonio``, ``ies``, ``sphere``, ``disk``,
    ``rect``, ``cylinder``, ``distant``), ``file``, ``flux_lm`` (scaled) and ``candela_max``
    (scaled; point luminaires), ``shadow_enable`` and the UsdLux inputs used. Raises
    :class:`LightError` on a light whose photometry cannot be read, or whose values or
    transform are not finite (:func:`check_light_values`), one line naming prim and attribute.
    """
    from pxr import Usd, UsdGeom, UsdLux

    from radiosity.gonio import DEFAULT_MODEL

    from ..frame import stage_to_engine
    from .stage import read_time

    ies_model = model or DEFAULT_MODEL
    time = read_time(stage, time)
    to_engine = stage_to_engine(stage)
    xform_cache = UsdGeom.XformCache(time)
    models = _ModelCache(build)
    lights: list = []
    sized: list[tuple[str, float]] = []
    predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    portal_prims: list[str] = []
    portal_paths: set[str] = set()
    for prim in Usd.PrimRange.Stage(stage, predicate):
        if not prim.HasAPI(UsdLux.LightAPI):
            continue
        path = str(prim.GetPath())
        if _is_skipped(prim, time):
            continue
        type_name = prim.GetTypeName()
        gonio = schema.has_api(prim, schema.LIGHT_API)
        ies_attr = prim.GetAttribute("inputs:shaping:ies:file")
        ies_value = ies_attr.Get(time) if ies_attr and ies_attr.HasValue() else None
        has_ies = ies_value is not None and bool(ies_value.path)
        if type_name == "PortalLight" and not gonio and not has_ies:
            portal_prims.append(path)  # a dome's, or warned below
            continue
        if not gonio and not has_ies and (type_name in _SKIPPED_TYPES
                                          or prim.HasAPI(UsdLux.MeshLightAPI)
                                          or type_name == "Mesh"):
            _warn(path, f"{type_name or 'mesh'} lights are not supported yet; skipped")
            if not_solved is not None:
                kind = "MeshLightAPI" if prim.HasAPI(UsdLux.MeshLightAPI) else type_name
                not_solved.append({"prim": path, "kind": kind or "mesh light",
                                   "detail": "light type not solved yet"})
            continue
        check_light_values(prim, time)
        local_to_engine, position, rotation, mirrored = _engine_frame(prim, xform_cache,
                                                                      to_engine, time)
        if mirrored:
            _warn(path, "the light's transform mirrors space; its proper rotation is used")
        light_link, shadow_link, shadow_enabled = _links(prim, time)
        meta = {"prim": path, "type": type_name, "shadow_enable": shadow_enabled}
        if type_name in _DOME_TYPES and not gonio and not has_ies:
            lights.append(_dome(prim, time, rotation, light_link, shadow_link, meta,
                                UsdGeom.GetStageUpAxis(stage), xform_cache, to_engine))
            portal_paths.update(lights[-1].metadata["portals"])
            continue
        area_ies = has_ies and not gonio and is_area_light(prim, time)
        if gonio or (has_ies and not area_ies):
            info = (_gonio_light(prim, time, models, model) if gonio
                    else _ies_light(prim, time, models, ies_model))
            lum, parts = luminance_factor(prim, time, with_color=False)
            scale = lum * info["factor"]
            _check_scale(prim, scale, scale * info["table"].candela_max,
                         "inputs:intensity x 2^inputs:exposure x inputs:diffuse"
                         + (" x gonio:multiplier x tilt factor" if gonio else ""))
            meta.update(parts)
            meta.update(kind=info["kind"], file=info["file"], model=info["model_name"],
                        tilt_factor=info["tilt_factor"], multiplier=info["multiplier"],
                        flux_lm=scale * info["table"].flux(),
                        candela_max=scale * info["table"].candela_max)
            meta.update(shape=info["shape"].name if info["shape"] is not None else "point")
            lights.append(_luminaire(path, position, rotation, info["model"], scale,
                                     info["size_m"], light_link, shadow_link, meta,
                                     info["shape"]))
            if info["size_m"] > 0:
                sized.append((path, info["size_m"]))
            continue
        ies = _area_ies(prim, time, models, ies_model) if area_ies else None
        emitter = plain_emitter(prim, time, local_to_engine, ies)
        if emitter is None:
            _warn(path, f"light type {type_name or '(none)'} is not supported; skipped")
            if not_solved is not None:
                not_solved.append({"prim": path, "kind": type_name or "(untyped light)",
                                   "detail": "light type not supported"})
            continue
        for text in emitter["warnings"]:
            _warn(path, text)
        if emitter["kind"] == "distant":
            _check_scale(prim, emitter["illuminance_lux"], None, "illuminance [lux]")
        else:
            _check_scale(prim, emitter["scale"], None, "luminance [nit]")
            _check_scale(prim, emitter["flux_lm"], None, "flux [lm]")
        meta.update(emitter["parts"])
        meta.update(kind=emitter["kind"], file=None)
        if emitter["kind"] == "distant":
            direction = rotation @ np.array([0.0, 0.0, -1.0])
            meta.update(illuminance_lux=emitter["illuminance_lux"])
            lights.append(DistantLuminaire(path, direction, emitter["illuminance_lux"],
                                           emitter["angle_deg"], rotation, light_link,
                                           shadow_link, meta))
            continue
        peak = emitter["scale"] * float(getattr(emitter["intensity"], "value",
                                                getattr(getattr(emitter["intensity"], "base",
                                                                None), "value", 0.0)))
        shape = emitter.get("shape")
        meta.update(flux_lm=emitter["flux_lm"], candela_max=peak,
                    shape=shape.name if shape is not None else "point")
        lights.append(_luminaire(path, position, rotation, emitter["intensity"],
                                 emitter["scale"], emitter["size_m"], light_link, shadow_link,
                                 meta, shape))
        if emitter["size_m"] > 0:
            sized.append((path, emitter["size_m"]))

    for path in portal_prims:
        if path not in portal_paths:
            _warn(path, "a PortalLight that no DomeLight's portals names; ignored")
            if not_solved is not None:
                not_solved.append({"prim": path, "kind": "PortalLight",
                                   "detail": "not among any DomeLight's portals"})
    if sized:
        size = scene_size_m if scene_size_m is not None else stage_size_m(stage, time)
        if size is not None and size > 0:
            for path, luminaire_size in sized:
                if luminaire_size > FAR_FIELD_RATIO * size:
                    _warn(path, f"luminous size {luminaire_size:.3g} m exceeds 1/5 of the scene "
                                f"size {size:.3g} m: far-field photometry is doubtful")
    return lights
