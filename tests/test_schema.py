"""The codeless usdGonio schema: generation, registration, plugin-less opens, Python mirror."""

from __future__ import annotations

import filecmp
import importlib.util
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import usdgonio  # noqa: F401  (registers the plugin before pxr.Usd builds its registry)
from pxr import Sdf, Usd, UsdGeom, UsdLux

from usdgonio.usd import schema
from usdgonio.usd.register import plugin_dir, schemas_available

ROOT = Path(__file__).resolve().parents[1]
ASA = ROOT / "stages" / "photometry" / "ASA_15M_R2.ies"


def test_regenerating_reproduces_committed_files(tmp_path):
    if importlib.util.find_spec("jinja2") is None:
        pytest.skip("jinja2 (dev dependency) not installed")
    sys.path.insert(0, str(ROOT / "schemas"))
    try:
        import generate
    finally:
        sys.path.pop(0)
    generate.generate(tmp_path)
    for name in ("plugInfo.json", "generatedSchema.usda"):
        assert filecmp.cmp(tmp_path / name, plugin_dir() / name, shallow=False), \
            f"{name} is stale: run python schemas/generate.py"


def test_pluginfo_is_a_patched_resource_plugin():
    info = json.loads((plugin_dir() / "plugInfo.json").read_text())
    (plugin,) = info["Plugins"]
    assert plugin["Type"] == "resource" and plugin["Root"] == "." \
        and plugin["ResourcePath"] == "." and "LibraryPath" not in plugin
    assert "@" not in json.dumps(info)  # no CMake placeholders left
    types = plugin["Info"]["Types"]
    assert types["UsdGonioLightAPI"]["schemaKind"] == "singleApplyAPI"
    assert types["UsdGonioLightmapAPI"]["schemaKind"] == "singleApplyAPI"
    assert types["UsdGonioBakeSettings"]["schemaKind"] == "concreteTyped"
    assert types["UsdGonioSensorGrid"]["bases"] == ["UsdGeomPointBased"]


def test_schema_files_ship_in_the_wheel():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = data["tool"]["setuptools"]["package-data"]["usdgonio"]
    assert any(p.startswith("usd/resources/") for p in patterns)
    assert "jinja2" not in " ".join(data["project"]["dependencies"])  # dev-time only


def test_registered_on_import():
    assert schemas_available()
    reg = Usd.SchemaRegistry()
    definition = reg.FindAppliedAPIPrimDefinition("GonioLightAPI")
    assert set(schema.LIGHT_ATTRS) <= set(definition.GetPropertyNames())
    assert set(reg.GetAPISchemaCanOnlyApplyToTypeNames("GonioLightAPI")) >= {"LightAPI"}
    lightmap = reg.FindAppliedAPIPrimDefinition("GonioLightmapAPI")
    assert {"gonio:lightmap:material", "gonio:lightmap:bakeSettings"} \
        <= set(lightmap.GetPropertyNames())


@pytest.mark.parametrize("table, kind", [
    (schema.LIGHT_ATTRS, "api:GonioLightAPI"),
    (schema.LIGHTMAP_ATTRS, "api:GonioLightmapAPI"),
    (schema.BAKE_ATTRS, "typed:GonioBakeSettings"),
    (schema.SENSOR_ATTRS, "typed:GonioSensorGrid"),
])
def test_python_mirror_matches_the_schema(table, kind):
    reg = Usd.SchemaRegistry()
    how, name = kind.split(":")
    definition = (reg.FindAppliedAPIPrimDefinition(name) if how == "api"
                  else reg.FindConcretePrimDefinition(name))
    for attr_name, spec in table.items():
        prop = definition.GetAttributeDefinition(attr_name)
        assert prop, attr_name
        assert str(prop.GetTypeName()) == spec.type_name, attr_name
        assert (prop.GetVariability() == Sdf.VariabilityUniform) == spec.uniform, attr_name
        fallback = definition.GetAttributeFallbackValue(attr_name)
        if spec.fallback is None:
            assert fallback is None or len(fallback) == 0, attr_name
        elif spec.type_name == "matrix3d":
            assert [list(r) for r in fallback] == [list(r) for r in spec.fallback]
        elif spec.type_name in ("double3", "int2"):
            assert tuple(fallback) == tuple(spec.fallback), attr_name
        elif spec.type_name == "float":
            assert fallback == pytest.approx(spec.fallback, rel=1e-7), attr_name
        else:
            assert fallback == spec.fallback, attr_name


def test_typed_schemas_behave():
    stage = Usd.Stage.CreateInMemory()
    grid = stage.DefinePrim("/Grid", "GonioSensorGrid")
    assert grid.IsA(UsdGeom.PointBased)
    assert grid.GetAttribute("points") and grid.GetAttribute("normals")
    bake = stage.DefinePrim("/Bake", "GonioBakeSettings")
    assert bake.IsA(Usd.Typed) and bake.GetAttribute("gonio:bake:seed").Get() == 0
    light = UsdLux.SphereLight.Define(stage, "/L").GetPrim()
    assert light.CanApplyAPI("GonioLightAPI")
    mesh = stage.DefinePrim("/M", "Mesh")
    assert not mesh.CanApplyAPI("GonioLightAPI")
    assert mesh.CanApplyAPI("GonioLightmapAPI")


_PLUGINLESS = r"""
import json, sys
from pxr import Usd, UsdGeom
stage = Usd.Stage.Open(sys.argv[1])
out = {"registered": Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("GonioLightAPI")
       is not None}
for prim in stage.Traverse():
    op = prim.GetMetadata("apiSchemas")
    values = {}
    for attr in prim.GetAttributes():
        if attr.GetName().startswith("gonio:") and attr.HasAuthoredValue():
            values[attr.GetName()] = repr(attr.Get())
    out[str(prim.GetPath())] = {"apiSchemas": list(op.ApplyOperations([])) if op else [],
                               "type": prim.GetTypeName(),
                               "isPoints": prim.IsA(UsdGeom.Points),
                               "values": values}
print(json.dumps(out))
"""


def _authored_stage(tmp_path: Path) -> Path:
    from usdgonio.usd import EditSession, add_light

    base = tmp_path / "base.usda"
    stage = Usd.Stage.CreateNew(str(base))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    grid = stage.DefinePrim("/World/Sensors", "GonioSensorGrid")
    UsdGeom.PointBased(grid).CreatePointsAttr([(0, 0, 0), (1, 0, 0)])
    schema.create_attr(grid, "gonio:sensor:illuminance", [12.5, 7.25])
    bake = stage.DefinePrim("/World/Bake", "GonioBakeSettings")
    for name, spec in schema.BAKE_ATTRS.items():
        schema.create_attr(bake, name, spec.fallback)
    stage.WriteFallbackPrimTypes()
    stage.GetRootLayer().Save()
    out = tmp_path / "lit.usda"
    with EditSession(base, output=out) as session:
        add_light(session, ASA, position=(0, 0, 2), model="bilinear")
    return out


def test_stage_opens_without_the_plugin_and_keeps_every_value(tmp_path):
    path = _authored_stage(tmp_path)
    # in this process (plugin registered): every authored gonio value
    stage = Usd.Stage.Open(str(path))
    here = {}
    for prim in stage.Traverse():
        here[str(prim.GetPath())] = {a.GetName(): repr(a.Get()) for a in prim.GetAttributes()
                                     if a.GetName().startswith("gonio:") and a.HasAuthoredValue()}
    # a fresh interpreter that never imports usdgonio: the plugin is unknown there
    proc = subprocess.run([sys.executable, "-c", _PLUGINLESS, str(path)], capture_output=True,
                          text=True, check=True, cwd=tmp_path)
    assert proc.stderr == ""  # opens silently
    there = json.loads(proc.stdout)
    assert there["registered"] is False
    light = there["/World/Lights/ASA_15M_R2"]
    assert "GonioLightAPI" in light["apiSchemas"]
    assert set(light["values"]) == set(schema.LIGHT_ATTRS)  # every value explicit
    for prim_path, values in here.items():
        assert there[prim_path]["values"] == values, prim_path
    assert there["/World/Sensors"]["type"] == "GonioSensorGrid"
    assert there["/World/Sensors"]["isPoints"] is True  # fallbackPrimTypes
    assert set(there["/World/Bake"]["values"]) == set(schema.BAKE_ATTRS)


_LATE = r"""
import sys, json, warnings
from pxr import Usd
stage = Usd.Stage.Open(sys.argv[1])      # builds the schema registry before usdgonio
import usdgonio
from usdgonio.usd import read_lights
from usdgonio.usd.register import schemas_available
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    (light,) = read_lights(stage)
print(json.dumps({"live": schemas_available(), "kind": light.metadata["kind"],
                  "flux": light.metadata["flux_lm"], "peak": light.metadata["candela_max"]}))
"""


def test_reader_works_when_registration_came_too_late(tmp_path):
    path = _authored_stage(tmp_path)
    proc = subprocess.run([sys.executable, "-c", _LATE, str(path)], capture_output=True,
                          text=True, check=True, cwd=ROOT)
    result = json.loads(proc.stdout)
    assert result["live"] is False  # the documented OpenUSD limitation
    from usdgonio.photometry import read_photometry

    p = read_photometry(ASA)
    assert result["kind"] == "gonio"
    assert result["flux"] == pytest.approx(p.flux_lm, rel=1e-12)
    assert result["peak"] == pytest.approx(p.candela_max, rel=1e-12)


def test_dcc_route_pxr_pluginpath_name(tmp_path):
    """What a DCC does: no usdgonio import, only PXR_PLUGINPATH_NAME pointing at the plugin."""
    import os

    env = dict(os.environ, PXR_PLUGINPATH_NAME=str(plugin_dir()))
    code = ("from pxr import Usd; print(Usd.SchemaRegistry()"
            ".FindAppliedAPIPrimDefinition('GonioLightAPI') is not None)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, env=env, cwd=tmp_path)
    assert proc.stdout.strip() == "True"
