"""usdgonio.stage.writeback and lightmap_io: baked layers over the untouched input."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pxr")
from pxr import Sdf, Usd, UsdGeom, UsdShade  # noqa: E402

from usdgonio.stage import (BakeSettings, InstancerBake, MeshLightmap, SensorGridBake,  # noqa: E402
                            WritebackError, read_lightmap_exr, read_scene, sample_lightmap,
                            uv_to_texel, write_baked_stage, write_lightmap_exr, write_sensor_grid)
from usdgonio.stage.lightmap_io import fill_gutters  # noqa: E402

SOURCE = '''#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Z"
)

def Xform "World" (
    kind = "component"
)
{
    def Scope "Looks"
    {
        def Material "Grey"
        {
            token outputs:surface.connect = </World/Looks/Grey/PBS.outputs:surface>
            def Shader "PBS"
            {
                uniform token info:id = "UsdPreviewSurface"
                color3f inputs:diffuseColor = (0.5, 0.5, 0.5)
                token outputs:surface
            }
        }
        def Material "Red"
        {
            token outputs:surface.connect = </World/Looks/Red/PBS.outputs:surface>
            def Shader "PBS"
            {
                uniform token info:id = "UsdPreviewSurface"
                color3f inputs:diffuseColor = (0.8, 0.1, 0.1)
                token outputs:surface
            }
        }
    }
    def Xform "Geom"
    {
        def Mesh "Floor" (
            prepend apiSchemas = ["MaterialBindingAPI"]
        )
        {
            uniform token subdivisionScheme = "none"
            int[] faceVertexCounts = [4, 4]
            int[] faceVertexIndices = [0, 1, 4, 3, 1, 2, 5, 4]
            point3f[] points = [(0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 1, 0), (1, 1, 0), (2, 1, 0)]
            float3[] extent = [(0, 0, 0), (2, 1, 0)]
            color3f[] primvars:displayColor = [(0.5, 0.5, 0.5), (0.1, 0.1, 0.1)] (
                interpolation = "faceVarying"
            )
            int[] primvars:displayColor:indices = [0, 0, 0, 0, 1, 1, 1, 1]
            rel material:binding = </World/Looks/Grey>
            uniform token subsetFamily:materialBind:familyType = "nonOverlapping"
            def GeomSubset "Right" (
                prepend apiSchemas = ["MaterialBindingAPI"]
            )
            {
                uniform token elementType = "face"
                uniform token familyName = "materialBind"
                int[] indices = [1]
                rel material:binding = </World/Looks/Red>
            }
        }
        def Xform "Prop0" (
            instanceable = true
            prepend references = </PropProto>
        )
        {
            double3 xformOp:translate = (0.5, 0.5, 0)
            uniform token[] xformOpOrder = ["xformOp:translate"]
        }
        def PointInstancer "Scatter"
        {
            rel prototypes = [</World/Geom/Scatter/Prototypes/Pebble>]
            int[] protoIndices = [0, 0, 0]
            point3f[] positions = [(0, 0, 1), (1, 0, 1), (2, 0, 1)]
            def Scope "Prototypes"
            {
                def Mesh "Pebble"
                {
                    uniform token subdivisionScheme = "none"
                    int[] faceVertexCounts = [3]
                    int[] faceVertexIndices = [0, 1, 2]
                    point3f[] points = [(0, 0, 0), (0.1, 0, 0), (0, 0.1, 0)]
                    float3[] extent = [(0, 0, 0), (0.1, 0.1, 0)]
                }
            }
        }
    }
}

class Xform "PropProto"
{
    def Mesh "Body"
    {
        uniform token subdivisionScheme = "none"
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(0, 0, 0.1), (0.2, 0, 0.1), (0.2, 0.2, 0.1), (0, 0.2, 0.1)]
        float3[] extent = [(0, 0, 0.1), (0.2, 0.2, 0.1)]
    }
}
'''

RES = (32, 16)  # width, height


def field(u, v):
    """A smooth 'illuminance' over UV space [lux]: bilinear sampling reproduces it exactly."""
    return 100.0 + 50.0 * u + 20.0 * v


def texel_centre_image(width, height):
    cols = (np.arange(width) + 0.5) / width
    rows = 1.0 - (np.arange(height) + 0.5) / height  # row 0 is the top (v near 1)
    return field(cols[None, :], rows[:, None])


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    base = tmp_path_factory.mktemp("wb")
    src_dir, out_dir = base / "src", base / "out"
    (src_dir).mkdir()
    (out_dir / "lightmaps").mkdir(parents=True)
    src = src_dir / "scene.usda"
    src.write_text(SOURCE, encoding="utf-8")
    before = {p.name: sha(p) for p in src_dir.iterdir()}
    scene = read_scene(src)
    bakes, expect = {}, {}
    for m in scene.meshes:
        if not m.writable:
            continue
        # planar lightmap UVs kept inside (0.1, 0.9): one UV per corner
        corner_points = m.points[m.face_vertex_indices]
        lo, hi = corner_points.min(0), corner_points.max(0)
        span = np.where(hi - lo > 0, hi - lo, 1.0)
        uv = 0.1 + 0.8 * ((corner_points - lo) / span)[:, :2]
        name = m.path.strip("/").replace("/", "_")
        img = texel_centre_image(*RES)
        ill = write_lightmap_exr(out_dir / "lightmaps" / f"{name}.illuminance.exr", img,
                                 prim=m.path)
        lum = write_lightmap_exr(out_dir / "lightmaps" / f"{name}.luminance.exr",
                                 img * 0.5 / np.pi, quantity="luminance", units="nits",
                                 prim=m.path)
        vert = 10.0 + np.arange(len(m.points), dtype=float)
        bakes[m.path] = MeshLightmap(uv=uv, uv_indices=np.arange(m.n_corners),
                                     vertex_illuminance=vert, illuminance_file=ill,
                                     luminance_file=lum, resolution=RES, texel_size=0.05)
        expect[m.path] = (uv, vert)
    bakes["/World/Geom/Scatter"] = InstancerBake(np.array([1.0, 2.0, 3.0]))
    grid = SensorGridBake("/World/Sensors", np.array([(0.5, 0.5, 0.75), (1.5, 0.5, 0.75)]),
                          np.array([(0, 0, 1.0), (0, 0, 1.0)]), np.array([120.0, 80.0]))
    warnings: list[str] = []
    out = out_dir / "scene.baked.usda"
    paths = write_baked_stage(src, out, bakes, BakeSettings(texel_size=0.05, seed=7),
                              sensor_grids=[grid], warnings=warnings)
    return dict(src=src, src_dir=src_dir, out=out, out_dir=out_dir, paths=paths, before=before,
                expect=expect, warnings=warnings, bakes=bakes)


def test_layer_stack_and_root_metadata(baked):
    root, preview, data = baked["paths"]
    assert root == baked["out"] and all(p.is_file() for p in baked["paths"])
    layer = Sdf.Layer.FindOrOpen(str(root))
    assert list(layer.subLayerPaths) == ["./scene.gonio_preview.usda", "./scene.gonio.usda",
                                         "../src/scene.usda"]
    assert layer.defaultPrim == "World"
    assert layer.pseudoRoot.GetInfo("metersPerUnit") == 1.0
    assert layer.pseudoRoot.GetInfo("upAxis") == "Z"
    assert not layer.rootPrims  # the root holds no opinions of its own
    assert baked["warnings"] == []
    # atomic writes leave no temporary files behind
    assert sorted(p.name for p in baked["out_dir"].iterdir()) == [
        "lightmaps", "scene.baked.usda", "scene.gonio.usda", "scene.gonio_preview.usda"]


def test_input_bytes_unchanged_and_nothing_added(baked):
    after = {p.name: sha(p) for p in baked["src_dir"].iterdir()}
    assert after == baked["before"]


def test_usd_validation_reports_nothing(baked):
    from pxr import UsdValidation

    stage = Usd.Stage.Open(str(baked["out"]))
    ctx = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    issues = [f"{e.GetValidator().GetMetadata().name}: {e.GetMessage()}"
              for e in ctx.Validate(stage) if not e.HasNoError()]
    assert issues == []


def test_data_layer_values(baked):
    stage = Usd.Stage.Open(str(baked["out"]))
    for path, (uv, vert) in baked["expect"].items():
        prim = stage.GetPrimAtPath(path)
        assert not prim.IsInstanceProxy()
        pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("lightmapUV")
        assert pv.GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray
        assert pv.GetInterpolation() == UsdGeom.Tokens.faceVarying and pv.IsIndexed()
        np.testing.assert_allclose(np.asarray(pv.ComputeFlattened()), uv, rtol=1e-6)
        ill = UsdGeom.PrimvarsAPI(prim).GetPrimvar("illuminance")
        assert ill.GetInterpolation() == UsdGeom.Tokens.vertex
        np.testing.assert_allclose(np.asarray(ill.Get()), vert)
        assert "GonioLightmapAPI" in prim.GetMetadata("apiSchemas").GetAddedOrExplicitItems()
        uv_set = prim.GetAttribute("gonio:lightmap:uvSet")
        assert uv_set.Get() == "lightmapUV" and uv_set.GetVariability() == Sdf.VariabilityUniform
        assert uv_set.GetTypeName() == Sdf.ValueTypeNames.Token
        assert tuple(prim.GetAttribute("gonio:lightmap:resolution").Get()) == RES
        assert prim.GetAttribute("gonio:lightmap:texelSize").Get() == pytest.approx(0.05)
        assert prim.GetAttribute("gonio:lightmap:units").Get() == "lux"
        for name in ("file", "luminanceFile"):
            asset = prim.GetAttribute(f"gonio:lightmap:{name}").Get()
            assert asset.path.startswith("./lightmaps/") and Path(asset.resolvedPath).is_file()
        mat_path = prim.GetRelationship("gonio:lightmap:material").GetTargets()[0]
        assert UsdShade.Material(stage.GetPrimAtPath(mat_path))
        assert str(mat_path).startswith("/World/GonioLightmaps/Looks/")
        settings = prim.GetRelationship("gonio:lightmap:bakeSettings").GetTargets()
        assert settings == [Sdf.Path("/World/GonioLightmaps/BakeSettings")]
    bs = stage.GetPrimAtPath("/World/GonioLightmaps/BakeSettings")
    assert bs.GetTypeName() == "GonioBakeSettings"
    assert bs.GetAttribute("gonio:bake:seed").Get() == 7
    assert bs.GetAttribute("gonio:bake:uvSet").Get() == "lightmapUV"


def test_deinstancing_only_in_the_output(baked):
    out = Usd.Stage.Open(str(baked["out"]))
    src = Usd.Stage.Open(str(baked["src"]))
    assert src.GetPrimAtPath("/World/Geom/Prop0").IsInstance()
    assert not out.GetPrimAtPath("/World/Geom/Prop0").IsInstance()
    assert src.GetPrimAtPath("/World/Geom/Prop0/Body").IsInstanceProxy()


def test_point_instancer_gets_per_instance_illuminance(baked):
    stage = Usd.Stage.Open(str(baked["out"]))
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Geom/Scatter")).GetPrimvar("illuminance")
    assert pv.GetInterpolation() == UsdGeom.Tokens.vertex
    np.testing.assert_allclose(np.asarray(pv.Get()), [1, 2, 3])


def test_lightmap_material_network(baked):
    stage = Usd.Stage.Open(str(baked["out"]))
    prim = stage.GetPrimAtPath("/World/Geom/Floor")
    mat = UsdShade.Material(stage.GetPrimAtPath(
        prim.GetRelationship("gonio:lightmap:material").GetTargets()[0]))
    surf, _, _ = mat.ComputeSurfaceSource()
    assert surf.GetShaderId() == "UsdPreviewSurface"
    src_attr = surf.GetInput("emissiveColor").GetValueProducingAttributes()[0]
    tex = UsdShade.Shader(src_attr.GetPrim())
    assert tex.GetShaderId() == "UsdUVTexture"
    assert tex.GetInput("file").Get().path == \
        prim.GetAttribute("gonio:lightmap:luminanceFile").Get().path
    assert tex.GetInput("sourceColorSpace").Get() == "raw"
    reader = UsdShade.Shader(tex.GetInput("st").GetValueProducingAttributes()[0].GetPrim())
    assert reader.GetShaderId() == "UsdPrimvarReader_float2"
    varname = reader.GetInput("varname")
    assert varname.GetTypeName() == Sdf.ValueTypeNames.String and varname.Get() == "lightmapUV"
    assert tuple(surf.GetInput("diffuseColor").Get()) == (0, 0, 0)


def test_preview_binding_resolves_and_full_purpose_is_unchanged(baked):
    stage = Usd.Stage.Open(str(baked["out"]))
    floor = stage.GetPrimAtPath("/World/Geom/Floor")
    subset = stage.GetPrimAtPath("/World/Geom/Floor/Right")
    lm = floor.GetRelationship("gonio:lightmap:material").GetTargets()[0]

    def bound(prim, purpose):
        mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial(purpose)
        return mat.GetPath() if mat else None

    assert bound(floor, UsdShade.Tokens.preview) == lm
    assert bound(subset, UsdShade.Tokens.preview) == lm
    assert bound(floor, UsdShade.Tokens.full) == Sdf.Path("/World/Looks/Grey")
    assert bound(subset, UsdShade.Tokens.full) == Sdf.Path("/World/Looks/Red")
    body = stage.GetPrimAtPath("/World/Geom/Prop0/Body")
    assert bound(body, UsdShade.Tokens.preview) == \
        body.GetRelationship("gonio:lightmap:material").GetTargets()[0]
    # the preview display colour replaces an indexed faceVarying one cleanly
    dc = UsdGeom.PrimvarsAPI(floor).GetPrimvar("displayColor")
    assert dc.GetInterpolation() == UsdGeom.Tokens.vertex and not dc.IsIndexed()
    grey = np.asarray(dc.ComputeFlattened())[:, 0]
    vert = baked["expect"]["/World/Geom/Floor"][1]
    assert np.all(np.diff(grey[np.argsort(vert)]) >= 0) and grey.max() <= 1.0
    # muting the look layer keeps the data and restores the user's look
    stage.MuteLayer(str(baked["paths"][1]))
    floor = stage.GetPrimAtPath("/World/Geom/Floor")
    assert bound(floor, UsdShade.Tokens.preview) == Sdf.Path("/World/Looks/Grey")
    assert UsdGeom.PrimvarsAPI(floor).GetPrimvar("illuminance").Get() is not None


def test_lightmap_readback_through_written_uvs(baked):
    """Sampling the written EXR through the authored UVs gives the field at those UVs; a wrong
    V flip would not (the field varies with v)."""
    stage = Usd.Stage.Open(str(baked["out"]))
    rng = np.random.default_rng(3)
    for path in baked["expect"]:
        prim = stage.GetPrimAtPath(path)
        uv = np.asarray(UsdGeom.PrimvarsAPI(prim).GetPrimvar("lightmapUV").ComputeFlattened())
        values, meta = read_lightmap_exr(prim.GetAttribute("gonio:lightmap:file").Get()
                                         .resolvedPath)
        assert meta["units"] == "lux" and meta["prim"] == path
        assert values.shape == (RES[1], RES[0])
        # random points inside each face: barycentric mixes of its corner UVs
        w = rng.dirichlet(np.ones(len(uv)), size=50)
        pts = w @ uv
        np.testing.assert_allclose(sample_lightmap(values, pts), field(pts[:, 0], pts[:, 1]),
                                   rtol=1e-6)
        flipped = sample_lightmap(values[::-1], pts)
        assert np.max(np.abs(flipped - field(pts[:, 0], pts[:, 1]))) > 1.0


def test_uv_to_texel_convention():
    rows, cols = uv_to_texel(np.array([(0.0, 0.0), (0.99, 0.99), (0.5, 0.26)]), 4, 4)
    assert rows.tolist() == [3, 0, 2] and cols.tolist() == [0, 3, 2]


def test_gutter_fill_keeps_covered_texels_and_fills_the_rest(tmp_path):
    h, w = 16, 16
    img = texel_centre_image(w, h)
    cover = np.zeros((h, w), bool)
    cover[4:12, 3:9] = True
    filled = fill_gutters(img, cover)
    np.testing.assert_array_equal(filled[cover], img[cover].astype(np.float32))
    lo, hi = img[cover].min(), img[cover].max()
    assert np.all(filled[~cover] >= lo - 1e-3) and np.all(filled[~cover] <= hi + 1e-3)
    path = write_lightmap_exr(tmp_path / "m.exr", img, cover)
    back, _ = read_lightmap_exr(path)
    np.testing.assert_allclose(back, filled, rtol=1e-7)
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())


def test_plugin_free_process_keeps_the_values(baked):
    code = r'''
import json, sys
from pxr import Usd, UsdGeom
stage = Usd.Stage.Open(sys.argv[1])
prim = stage.GetPrimAtPath("/World/Geom/Floor")
grid = stage.GetPrimAtPath("/World/Sensors")
out = {
    "usdgonio_loaded": any(m.startswith("usdgonio") for m in sys.modules),
    "registered": Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("GonioLightmapAPI") is not None,
    "api": list(prim.GetMetadata("apiSchemas").GetAddedOrExplicitItems()),
    "uv": [list(v) for v in UsdGeom.PrimvarsAPI(prim).GetPrimvar("lightmapUV").ComputeFlattened()],
    "interp": UsdGeom.PrimvarsAPI(prim).GetPrimvar("illuminance").GetInterpolation(),
    "ill": list(prim.GetAttribute("primvars:illuminance").Get()),
    "res": list(prim.GetAttribute("gonio:lightmap:resolution").Get()),
    "file": prim.GetAttribute("gonio:lightmap:file").Get().path,
    "grid_type": grid.GetTypeName(), "grid_is_points": grid.IsA(UsdGeom.Points),
    "grid_total": list(grid.GetAttribute("gonio:sensor:illuminance").Get()),
}
print(json.dumps(out))
'''
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    run = subprocess.run([sys.executable, "-c", code, str(baked["out"])], capture_output=True,
                         text=True, env=env, timeout=120, cwd=str(baked["out_dir"]))
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout.strip().splitlines()[-1])
    assert not got["usdgonio_loaded"] and not got["registered"]
    assert "GonioLightmapAPI" in got["api"]
    uv, vert = baked["expect"]["/World/Geom/Floor"]
    np.testing.assert_allclose(got["uv"], uv, rtol=1e-6)
    np.testing.assert_allclose(got["ill"], vert)
    assert got["interp"] == "vertex" and got["res"] == list(RES)
    assert got["file"] == "./lightmaps/World_Geom_Floor.illuminance.exr"
    assert got["grid_type"] == "GonioSensorGrid" and got["grid_is_points"]
    np.testing.assert_allclose(got["grid_total"], [120.0, 80.0])


def test_sensor_grid_in_a_y_up_centimetre_stage():
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    parent = UsdGeom.Xform.Define(stage, "/World")
    parent.AddTranslateOp().Set((10.0, 0.0, 0.0))
    grid = SensorGridBake("/World/Grid", np.array([(1.0, 2.0, 3.0)]), np.array([(0.0, 0.0, 1.0)]),
                          np.array([5.0]), np.array([1.5]))
    prim = write_sensor_grid(stage, grid)
    # engine (x, y, z) m, Z-up -> Y-up cm world (100 x, 100 z, -100 y); minus the parent's 10 cm
    np.testing.assert_allclose(np.asarray(prim.GetAttribute("points").Get()), [(90, 300, -200)],
                               rtol=1e-6)
    np.testing.assert_allclose(np.asarray(prim.GetAttribute("normals").Get()), [(0, 1, 0)],
                               atol=1e-7)
    assert list(prim.GetAttribute("gonio:sensor:illuminance").Get()) == [6.5]
    assert list(prim.GetAttribute("gonio:sensor:illuminanceDirect").Get()) == [5.0]
    assert list(prim.GetAttribute("gonio:sensor:illuminanceIndirect").Get()) == [1.5]


def test_bad_bakes_and_outputs_are_one_line_errors(baked, tmp_path):
    good = baked["bakes"]["/World/Geom/Floor"]
    short = MeshLightmap(good.uv, good.uv_indices[:-1], good.vertex_illuminance,
                         good.illuminance_file, good.luminance_file, RES, 0.05)
    out = tmp_path / "o.usda"
    with pytest.raises(WritebackError, match="/World/Geom/Floor: lightmap uv_indices has 7"):
        write_baked_stage(baked["src"], out, {"/World/Geom/Floor": short})
    with pytest.raises(WritebackError, match="no such prim"):
        write_baked_stage(baked["src"], out, {"/World/Nope": good})
    with pytest.raises(WritebackError, match="not a Mesh"):
        write_baked_stage(baked["src"], out, {"/World/Geom": good})
    with pytest.raises(WritebackError, match="overwrite the input"):
        write_baked_stage(baked["src"], baked["src"], {})
    with pytest.raises(WritebackError, match="must end in"):
        write_baked_stage(baked["src"], tmp_path / "o.txt", {})
    assert not out.exists() and sha(baked["src"]) == baked["before"]["scene.usda"]
