"""Python mirror of the usdGonio schema (``schemas/schema.usda``): names, value types, defaults.

Readers and writers use these tables so that they work the same with or without the plugin
registered: a stage opened where the plugin is unknown keeps every authored value but loses the
schema fallbacks (research/usd.md §1.6), so everything is authored explicitly and read through
``prim.GetAttribute``. Membership in an API schema is read from the composed ``apiSchemas``
list-op, which survives plugin-less opens.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["LIGHT_API", "LIGHTMAP_API", "BAKE_SETTINGS", "SENSOR_GRID", "AttrSpec", "LIGHT_ATTRS",
           "LIGHTMAP_ATTRS", "BAKE_ATTRS", "SENSOR_ATTRS", "has_api", "add_api",
           "create_attr", "get_value"]

LIGHT_API = "GonioLightAPI"
LIGHTMAP_API = "GonioLightmapAPI"
BAKE_SETTINGS = "GonioBakeSettings"
SENSOR_GRID = "GonioSensorGrid"


@dataclass(frozen=True)
class AttrSpec:
    """One schema attribute: Sdf value type name (e.g. ``"double[]"``), uniform or varying,
    and the schema's fallback (``None`` for none)."""

    type_name: str
    uniform: bool = True
    fallback: Any = None


_I3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

#: GonioLightAPI attributes (see the schema doc strings for meaning and units).
LIGHT_ATTRS: dict[str, AttrSpec] = {
    "gonio:file": AttrSpec("asset", uniform=False),
    "gonio:format": AttrSpec("token", fallback="ies"),
    "gonio:formatVersion": AttrSpec("string", fallback=""),
    "gonio:photometricType": AttrSpec("token", fallback="C"),
    "gonio:symmetry": AttrSpec("string", fallback="none"),
    "gonio:table:polarAngles": AttrSpec("double[]"),
    "gonio:table:planeAngles": AttrSpec("double[]"),
    "gonio:table:candela": AttrSpec("double[]"),
    "gonio:table:periodic": AttrSpec("bool", fallback=True),
    "gonio:table:rotation": AttrSpec("matrix3d", fallback=_I3),
    "gonio:multiplier": AttrSpec("double", fallback=1.0),
    "gonio:file:candelaMultiplier": AttrSpec("double", fallback=1.0),
    "gonio:file:ballastFactor": AttrSpec("double", fallback=1.0),
    "gonio:ratedFlux": AttrSpec("double", fallback=-1.0),
    "gonio:flux": AttrSpec("double", fallback=0.0),
    "gonio:candelaMax": AttrSpec("double", fallback=0.0),
    "gonio:opening": AttrSpec("double3", fallback=(0.0, 0.0, 0.0)),
    "gonio:tilt:geometry": AttrSpec("int", fallback=0),
    "gonio:tilt:angles": AttrSpec("double[]"),
    "gonio:tilt:factors": AttrSpec("double[]"),
    "gonio:tilt:angle": AttrSpec("double", fallback=0.0),
    "gonio:model": AttrSpec("token", fallback="bilinear"),
    "gonio:kernel:degree": AttrSpec("int", fallback=0),
    "gonio:kernel:support": AttrSpec("double", fallback=0.0),
    "gonio:kernel:weights": AttrSpec("double[]"),
    "gonio:igloo:resolution": AttrSpec("int", fallback=0),
}

#: GonioLightmapAPI attributes (relationships gonio:lightmap:material / :bakeSettings aside).
LIGHTMAP_ATTRS: dict[str, AttrSpec] = {
    "gonio:lightmap:uvSet": AttrSpec("token", fallback="lightmapUV"),
    "gonio:lightmap:file": AttrSpec("asset", uniform=False),
    "gonio:lightmap:luminanceFile": AttrSpec("asset", uniform=False),
    "gonio:lightmap:resolution": AttrSpec("int2", fallback=(0, 0)),
    "gonio:lightmap:texelSize": AttrSpec("float", fallback=0.0),
}

#: GonioBakeSettings attributes (relationships gonio:bake:targets / :lights aside).
BAKE_ATTRS: dict[str, AttrSpec] = {
    "gonio:bake:texelSize": AttrSpec("float", fallback=0.05),
    "gonio:bake:quality": AttrSpec("token", fallback="default"),
    "gonio:bake:seed": AttrSpec("int", fallback=0),
    "gonio:bake:errorTarget": AttrSpec("float", fallback=0.01),
    "gonio:bake:uvSet": AttrSpec("token", fallback="lightmapUV"),
}

#: GonioSensorGrid's own attributes (points and normals come from PointBased).
SENSOR_ATTRS: dict[str, AttrSpec] = {
    "gonio:sensor:illuminance": AttrSpec("float[]", uniform=False),
    "gonio:sensor:illuminanceDirect": AttrSpec("float[]", uniform=False),
    "gonio:sensor:illuminanceIndirect": AttrSpec("float[]", uniform=False),
}

_ALL = {**LIGHT_ATTRS, **LIGHTMAP_ATTRS, **BAKE_ATTRS, **SENSOR_ATTRS}


def has_api(prim, name: str) -> bool:
    """Whether API schema ``name`` is applied to ``prim`` (works without the plugin)."""
    if name in prim.GetAppliedSchemas():
        return True
    op = prim.GetMetadata("apiSchemas")
    return op is not None and name in op.ApplyOperations([])


def add_api(prim, name: str) -> None:
    """Apply API schema ``name`` (``AddAppliedSchema``: also works without the plugin)."""
    if not has_api(prim, name):
        prim.AddAppliedSchema(name)


def create_attr(prim, name: str, value=None):
    """Create (or get) schema attribute ``name`` with its schema type and variability, and
    author ``value`` when given."""
    from pxr import Sdf

    spec = _ALL[name]
    attr = prim.CreateAttribute(name, Sdf.ValueTypeNames.Find(spec.type_name), custom=False,
                                variability=Sdf.VariabilityUniform if spec.uniform
                                else Sdf.VariabilityVarying)
    if value is not None:
        attr.Set(value)
    return attr


def get_value(prim, name: str, time=None):
    """Value of schema attribute ``name`` at ``time``, else the schema fallback (``None`` when
    the attribute is absent and has no fallback)."""
    from pxr import Usd

    attr = prim.GetAttribute(name)
    if attr and attr.HasValue():
        value = attr.Get(Usd.TimeCode.Default() if time is None else time)
        if value is not None:
            return value
    return _ALL[name].fallback
