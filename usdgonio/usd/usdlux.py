"""Plain UsdLux lights (no measured photometry) as photometric quantities.

UsdLux defines a light by the luminance L [cd/m^2 = nit] it emits (research/usd.md §2.1):
``L = intensity * 2^exposure * color * blackbody(T)? / sizeFactor?``. This module turns that into
what the solver needs, in metres (sizes through the light's local-to-engine matrix, which holds
``metersPerUnit`` and the transform's scale):

* the luminance factor ``L = intensity * 2^exposure * Y(color) * Y(blackbody)? / sizeFactor? *
  diffuse``, where ``Y`` is the Rec. 709 luminance of a linear RGB colour (0.2126, 0.7152, 0.0722;
  ``UsdLux.BlackbodyTemperatureAsRgb`` for ``enableColorTemperature``), ``sizeFactor`` the world
  surface area [m^2] when ``inputs:normalize`` is on (1 otherwise), and ``inputs:diffuse`` the
  diffuse multiplier (the solver computes diffuse transport only);
* the emitter's projected area toward each light-local direction [m^2], so that intensity
  [cd] = L x projected area:

  ============  =======================================  ==================  ================
  light          intensity I(d) / L                       flux / L            sizeFactor
  ============  =======================================  ==================  ================
  SphereLight    pi r^2 (every direction)                 4 pi^2 r^2          4 pi r^2
  DiskLight      pi r^2 max(0, -d_z)  (faces -Z)          pi^2 r^2            pi r^2
  RectLight      w h max(0, -d_z)     (faces -Z)          pi w h              w h
  CylinderLight  2 r l sqrt(1 - d_x^2) (axis X, no caps)  2 pi^2 r l          2 pi r l
  ============  =======================================  ==================  ================

  ``treatAsPoint`` sphere lights keep the power of their radius and have size 0 (a radius-0
  sphere light emits nothing unless normalised);
* **the emitting surface** (``shape``, a :class:`radiosity.area.EmitterShape` in the light's
  frame, metres): every other sphere, disk, rect and cylinder light emits from its surface with
  the luminance above in every direction (times the shaping factor of that direction), i.e.
  ``dI = L shaping(w) max(0, n . w) dA``; the solver integrates it near the light and uses the
  intensity above (its far field) beyond the light's measured switch distance
  (:mod:`radiosity.area`);
* DistantLight: illuminance on a surface facing it, ``E = L * sizeFactor_distant`` with
  ``sizeFactor_distant = pi sin^2(theta_max)`` (``theta_max`` = half the angle; 1 when 0;
  ``(2 - sin^2) pi`` beyond 90 degrees), so with ``normalize`` on ``E = intensity`` in lux;
* ShapingAPI ``focus`` (``|cos|^focus``) and an *authored* ``shaping:cone:angle`` (with
  ``cone:softness``) multiply the intensity, as the UsdLux doc defines them. ``focusTint``,
  textures and light filters are ignored (with a warning).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from radiosity.area import cylinder_shape, disk_shape, rect_shape, sphere_shape
from radiosity.lights import CylinderIntensity, IsotropicIntensity, LambertianIntensity

__all__ = ["REC709_LUMINANCE", "color_luminance", "luminance_factor", "plain_emitter",
           "ShapedIntensity", "distant_size_factor", "shaping_of"]

#: Luminance weights of linear Rec. 709 RGB.
REC709_LUMINANCE = (0.2126, 0.7152, 0.0722)


def color_luminance(rgb) -> float:
    """Rec. 709 luminance Y of a linear RGB triple."""
    r, g, b = (float(x) for x in rgb)
    return REC709_LUMINANCE[0] * r + REC709_LUMINANCE[1] * g + REC709_LUMINANCE[2] * b


def _get(prim, name, time, default):
    attr = prim.GetAttribute(name)
    if attr and attr.HasValue():
        value = attr.Get(time)
        if value is not None:
            return value
    return default


def luminance_factor(prim, time, *, with_color: bool = True) -> tuple[float, dict]:
    """``intensity * 2^exposure (* Y(color) * Y(blackbody)) * diffuse`` and its parts."""
    from pxr import UsdLux

    intensity = float(_get(prim, "inputs:intensity", time, 1.0))
    exposure = float(_get(prim, "inputs:exposure", time, 0.0))
    diffuse = float(_get(prim, "inputs:diffuse", time, 1.0))
    parts = {"intensity": intensity, "exposure": exposure, "diffuse": diffuse}
    value = intensity * 2.0 ** exposure * diffuse
    if with_color:
        y = color_luminance(_get(prim, "inputs:color", time, (1.0, 1.0, 1.0)))
        if bool(_get(prim, "inputs:enableColorTemperature", time, False)):
            kelvin = float(_get(prim, "inputs:colorTemperature", time, 6500.0))
            y *= color_luminance(UsdLux.BlackbodyTemperatureAsRgb(kelvin))
        parts["color_luminance"] = y
        value *= y
    return value, parts


def distant_size_factor(angle_deg: float) -> float:
    """UsdLux ``sizeFactor`` of a DistantLight of angular diameter ``angle_deg``."""
    theta = min(max(math.radians(float(angle_deg)) / 2.0, 0.0), math.pi)
    if theta == 0.0:
        return 1.0
    s2 = math.sin(theta) ** 2
    return s2 * math.pi if theta <= math.pi / 2 else (2.0 - s2) * math.pi


@dataclass(frozen=True)
class ShapedIntensity:
    """UsdLux ShapingAPI focus, cone and IES profile applied to a base intensity (light-local
    directions).

    ``factor = |cos a|^focus * (1 - smoothstep(a, (1 - softness) cone, cone)) * ies_scale *
    ies(d)`` for the angle a between the direction and the light axis -Z (cone in radians;
    ``None`` = no cone; ``ies``: the profile's candela toward ``d``, nadir -Z, used as a
    dimensionless multiplier of the luminance -- UsdLux ShapingAPI ``shaping:ies:file`` --
    with ``ies_scale`` one over its mean intensity under ``shaping:ies:normalize``, else 1)."""

    base: Callable[[np.ndarray], np.ndarray]
    focus: float = 0.0
    cone_rad: float | None = None
    softness: float = 0.0
    ies: Callable[[np.ndarray], np.ndarray] | None = None
    ies_scale: float = 1.0

    def __call__(self, directions: np.ndarray) -> np.ndarray:
        d = np.asarray(directions, dtype=float)
        out = np.asarray(self.base(d), dtype=float)
        if self.ies is not None:
            out = out * (self.ies_scale * np.asarray(self.ies(d), dtype=float))
        cos_a = -d[..., 2]
        if self.focus > 0:
            out = out * np.abs(cos_a) ** self.focus
        if self.cone_rad is not None:
            a = np.arccos(np.clip(cos_a, -1.0, 1.0))
            start = (1.0 - self.softness) * self.cone_rad
            if self.cone_rad > start:
                t = np.clip((a - start) / (self.cone_rad - start), 0.0, 1.0)
                out = out * (1.0 - t * t * (3.0 - 2.0 * t))
            out = np.where(a > self.cone_rad, 0.0, out)
        return out


def shaping_of(prim, time) -> tuple[dict, list[str]]:
    """Authored ShapingAPI focus / cone values (empty dict if none) and warnings."""
    shaping, warnings = {}, []
    focus = float(_get(prim, "inputs:shaping:focus", time, 0.0))
    if focus > 0:
        shaping["focus"] = focus
    cone = prim.GetAttribute("inputs:shaping:cone:angle")
    if cone and cone.HasAuthoredValue():
        shaping["cone_rad"] = math.radians(max(0.0, float(cone.Get(time))))
        shaping["softness"] = min(max(float(_get(prim, "inputs:shaping:cone:softness", time,
                                                   0.0)), 0.0), 1.0)
    tint = prim.GetAttribute("inputs:shaping:focusTint")
    if tint and tint.HasAuthoredValue() and focus > 0:
        warnings.append("inputs:shaping:focusTint is ignored")
    return shaping, warnings


def is_area_light(prim, time) -> bool:
    """A Rect, Disk or Cylinder light, or a SphereLight of radius > 0 not ``treatAsPoint``: one
    that emits from a surface (an IES profile on it is a luminance multiplier, UsdLux)."""
    type_name = prim.GetTypeName()
    if type_name == "SphereLight":
        return (float(_get(prim, "inputs:radius", time, 0.5)) > 0
                and not bool(_get(prim, "treatAsPoint", time, False)))
    return type_name in ("RectLight", "DiskLight", "CylinderLight")


def ies_multiplier(prim, time, table) -> float:
    """``ies_scale`` of a ``shaping:ies:file`` profile: one over its mean intensity over the
    solid angle its table covers (flux / solid angle, the hdEmbree reference) when
    ``shaping:ies:normalize`` is on, else 1 (the candela values multiply the luminance as
    they are)."""
    if not bool(_get(prim, "inputs:shaping:ies:normalize", time, False)):
        return 1.0
    solid = float(np.sum(table.node_weights()))
    mean = table.flux() / solid if solid > 0 else 0.0
    return 1.0 / mean if mean > 0 else 0.0


def _axis_scales(local_to_engine: np.ndarray) -> np.ndarray:
    """Lengths [m] of the light's local unit axes in the engine frame."""
    return np.linalg.norm(np.asarray(local_to_engine)[:3, :3], axis=1)  # row-vector rows


def plain_emitter(prim, time, local_to_engine: np.ndarray, ies=None) -> dict | None:
    """What a plain UsdLux light emits, or ``None`` for types that are not supported.

    Returns a dict: ``kind``, ``intensity`` (callable of light-local directions, [m^2] projected
    area, shaping applied), ``scale`` (luminance factor [cd/m^2]), ``size_m``, ``flux_lm`` (before
    shaping), ``warnings``; for distant lights ``illuminance_lux`` and ``angle_deg`` instead.
    ``ies``: ``(profile, scale)`` of a ``shaping:ies:file``, the angular multiplier of the
    luminance (:class:`ShapedIntensity`; :func:`ies_multiplier`).
    """
    type_name = prim.GetTypeName()
    sx, sy, sz = _axis_scales(local_to_engine)
    warnings: list[str] = []
    lum, parts = luminance_factor(prim, time)
    normalize = bool(_get(prim, "inputs:normalize", time, False))
    if type_name == "DistantLight":
        angle = float(_get(prim, "inputs:angle", time, 0.53))
        size_factor = distant_size_factor(angle)
        e = lum if normalize else lum * size_factor
        return {"kind": "distant", "illuminance_lux": e, "angle_deg": angle,
                "warnings": warnings, "parts": parts}
    if type_name == "SphereLight":
        r = float(_get(prim, "inputs:radius", time, 0.5)) * float(np.cbrt(sx * sy * sz))
        point = bool(_get(prim, "treatAsPoint", time, False))
        projected, area, flux_per_l = math.pi * r * r, 4 * math.pi * r * r, 4 * math.pi ** 2 * r * r
        base, size = IsotropicIntensity(projected), (0.0 if point else 2 * r)
        shape = sphere_shape(r) if (not point and r > 0) else None
        kind = "sphere"
    elif type_name == "DiskLight":
        r = float(_get(prim, "inputs:radius", time, 0.5)) * math.sqrt(sx * sy)
        area = math.pi * r * r
        base, size, flux_per_l, kind = LambertianIntensity(area), 2 * r, math.pi * area, "disk"
        shape = disk_shape(r) if r > 0 else None
    elif type_name == "RectLight":
        w = float(_get(prim, "inputs:width", time, 1.0)) * sx
        h = float(_get(prim, "inputs:height", time, 1.0)) * sy
        area = w * h
        base, size, flux_per_l, kind = LambertianIntensity(area), max(w, h), math.pi * area, "rect"
        shape = rect_shape(w, h) if area > 0 else None
        tex = prim.GetAttribute("inputs:texture:file")
        if tex and tex.HasAuthoredValue() and tex.Get(time) and tex.Get(time).path:
            warnings.append("inputs:texture:file is ignored (uniform luminance assumed)")
    elif type_name == "CylinderLight":
        length = float(_get(prim, "inputs:length", time, 1.0)) * sx
        r = float(_get(prim, "inputs:radius", time, 0.5)) * math.sqrt(sy * sz)
        area = 2 * math.pi * r * length
        base, size = CylinderIntensity(2 * r * length), max(length, 2 * r)
        flux_per_l, kind = 2 * math.pi ** 2 * r * length, "cylinder"
        shape = cylinder_shape(r, length, axis="x", caps=False) if area > 0 else None
    else:
        return None
    if normalize:
        if area > 0:
            lum /= area
        else:
            warnings.append("normalize is on but the light has zero area: emits nothing")
            lum = 0.0
    elif area == 0:
        warnings.append("zero size and normalize off: the light emits nothing")
    shaping, more = shaping_of(prim, time)
    warnings += more
    if ies is not None:
        shaping["ies"], shaping["ies_scale"] = ies
    intensity = ShapedIntensity(base, **shaping) if shaping else base
    return {"kind": kind, "intensity": intensity, "scale": lum, "size_m": size,
            "flux_lm": lum * flux_per_l, "warnings": warnings, "parts": parts, "shape": shape}


# --------------------------------------------------------------------------------- dome
#: DomeLight_1 ``poleAxis = Z`` (or ``scene`` in a Z-up stage): the dome's +Y pole turned to +Z.
_POLE_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
#: Longest side [px] a dome map is resampled to (a lat-long lookup needs no more).
DOME_MAX_WIDTH = 2048


def dome_image(path: str) -> np.ndarray:
    """Relative luminance (H, W) of a lat-long map: Rec. 709 luminance of its linear RGB (8-bit
    images are decoded from sRGB; one channel is taken as is). OpenImageIO reads any format."""
    import OpenImageIO as oiio

    from ..stage.materials import srgb_to_linear

    buf = oiio.ImageBuf(path)
    if buf.has_error:
        raise OSError(buf.geterror())
    spec = buf.spec()
    if spec.width > DOME_MAX_WIDTH:
        h = max(1, int(round(spec.height * DOME_MAX_WIDTH / spec.width)))
        buf = oiio.ImageBufAlgo.resize(buf, roi=oiio.ROI(0, DOME_MAX_WIDTH, 0, h, 0, 1, 0,
                                                          spec.nchannels))
    eight_bit = spec.format.basetype == oiio.UINT8
    px = np.asarray(buf.get_pixels(oiio.FLOAT), dtype=float)
    if buf.has_error or px.size == 0:
        raise OSError(buf.geterror() or "empty image")
    px = px.reshape(px.shape[0], px.shape[1], -1)
    rgb = px[..., :3] if px.shape[2] >= 3 else np.repeat(px[..., :1], 3, axis=2)
    if eight_bit:
        rgb = srgb_to_linear(np.clip(rgb, 0.0, 1.0))
    y = rgb @ np.array(REC709_LUMINANCE)
    return np.maximum(y, 0.0)


def dome_emitter(prim, time, stage_up: str) -> dict:
    """A DomeLight's luminance [cd/m^2] (LightAPI rules without ``normalize``), its lat-long
    map (or ``None``), the extra rotation of a ``DomeLight_1`` pole, and warnings."""
    lum, parts = luminance_factor(prim, time)
    warnings: list[str] = []
    image, path = None, None
    tex = prim.GetAttribute("inputs:texture:file")
    asset = tex.Get(time) if tex and tex.HasValue() else None
    if asset is not None and asset.path:
        path = asset.resolvedPath
        if not path:
            raise FileNotFoundError(f"inputs:texture:file @{asset.path}@: file not found")
        fmt = str(_get(prim, "inputs:texture:format", time, "automatic"))
        if fmt not in ("automatic", "latlong"):
            warnings.append(f"inputs:texture:format {fmt!r} is not supported (lat-long only): "
                            f"the map is read as lat-long")
        image = dome_image(path)
    pole = np.eye(3)
    if prim.GetTypeName() == "DomeLight_1":
        axis = str(_get(prim, "poleAxis", time, "scene"))
        if axis == "Z" or (axis == "scene" and stage_up == "Z"):
            pole = _POLE_TO_Z
    return {"luminance": lum, "image": image, "file": path, "pole": pole,
            "warnings": warnings, "parts": parts}
