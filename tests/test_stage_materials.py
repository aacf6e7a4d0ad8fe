"""usdgonio.stage.materials: per-face reflectance from bound materials (BRIEF §4)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade  # noqa: E402

from usdgonio.stage import read_scene  # noqa: E402
from usdgonio.stage.materials import (MAX_REFLECTANCE, PREVIEW_SURFACE_FALLBACK,  # noqa: E402
                                      luminance, srgb_to_linear)

LUMA = (0.2126, 0.7152, 0.0722)


def new_stage():
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.Xform.Define(stage, "/World")
    return stage


def two_quads(stage, path="/World/M"):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 1, 0), (1, 1, 0), (2, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4, 4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 4, 3, 1, 2, 5, 4])
    mesh.CreateSubdivisionSchemeAttr("none")
    return mesh


def preview_material(stage, path, diffuse=None):
    mat = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/PBS")
    shader.CreateIdAttr("UsdPreviewSurface")
    if diffuse is not None:
        shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat, shader


def bind(prim, mat):
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(mat)


def face_rho(stage):
    scene = read_scene(stage)
    return scene.meshes[0], scene.warnings


def test_luminance_and_srgb():
    assert luminance((1, 1, 1)) == pytest.approx(1.0)
    assert luminance((0.8, 0.1, 0.1)) == pytest.approx(0.8 * LUMA[0] + 0.1 * LUMA[1] + 0.1 * LUMA[2])
    # IEC 61966-2-1 reference points
    assert srgb_to_linear(0.5) == pytest.approx(0.2140411, abs=1e-6)
    assert srgb_to_linear(0.04) == pytest.approx(0.04 / 12.92)
    assert srgb_to_linear(1.0) == pytest.approx(1.0)


def test_subsets_with_different_materials(tmp_path):
    stage = new_stage()
    mesh = two_quads(stage)
    grey, _ = preview_material(stage, "/World/Looks/Grey", (0.5, 0.5, 0.5))
    red, _ = preview_material(stage, "/World/Looks/Red", (0.8, 0.1, 0.1))
    bind(mesh.GetPrim(), grey)
    subset = UsdShade.MaterialBindingAPI(mesh.GetPrim()).CreateMaterialBindSubset(
        "Right", [1], UsdGeom.Tokens.face)
    bind(subset.GetPrim(), red)
    m, warnings = face_rho(stage)
    red_l = 0.8 * LUMA[0] + 0.1 * LUMA[1] + 0.1 * LUMA[2]
    np.testing.assert_allclose(m.face_reflectance, [0.5, red_l])
    np.testing.assert_allclose(m.reflectance, [0.5, 0.5, red_l, red_l])
    assert m.materials == ("/World/Looks/Grey", "/World/Looks/Red")
    assert m.face_material.tolist() == [0, 1]
    assert warnings == []


def test_connected_input_through_nodegraph_interface():
    stage = new_stage()
    mesh = two_quads(stage)
    mat, shader = preview_material(stage, "/World/Looks/M")
    graph = UsdShade.NodeGraph.Define(stage, "/World/Looks/M/Graph")
    iface = graph.CreateInput("albedo", Sdf.ValueTypeNames.Color3f)
    iface.Set(Gf.Vec3f(0.2, 0.4, 0.6))
    graph_out = graph.CreateOutput("albedoOut", Sdf.ValueTypeNames.Color3f)
    graph_out.ConnectToSource(iface)
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(graph_out)
    bind(mesh.GetPrim(), mat)
    m, _ = face_rho(stage)
    np.testing.assert_allclose(m.face_reflectance, luminance((0.2, 0.4, 0.6)))

    # and through the material's own interface input
    stage2 = new_stage()
    mesh2 = two_quads(stage2)
    mat2, shader2 = preview_material(stage2, "/World/Looks/M")
    mi = mat2.CreateInput("tint", Sdf.ValueTypeNames.Color3f)
    mi.Set(Gf.Vec3f(0.9, 0.9, 0.3))
    shader2.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(mi)
    bind(mesh2.GetPrim(), mat2)
    m2, _ = face_rho(stage2)
    np.testing.assert_allclose(m2.face_reflectance, luminance((0.9, 0.9, 0.3)))


def write_png(path, value: int, channels: int = 3):
    import OpenImageIO as oiio

    spec = oiio.ImageSpec(4, 4, channels, oiio.UINT8)
    buf = oiio.ImageBuf(spec)
    pixels = np.full((4, 4, channels), value, dtype=np.uint8)
    pixels[0, 0, :] = 255 if value < 128 else 0  # one odd texel: the mean is not the mode
    buf.set_pixels(oiio.ROI(0, 4, 0, 4, 0, 1, 0, channels), pixels)
    assert buf.write(str(path))
    return pixels


@pytest.mark.parametrize("space", ["sRGB", "raw", "auto"])
def test_texture_mean_is_linearised(tmp_path, space):
    tex_path = tmp_path / "albedo.png"
    pixels = write_png(tex_path, 128)
    stage = new_stage()
    mesh = two_quads(stage)
    mat, shader = preview_material(stage, "/World/Looks/T")
    reader = UsdShade.Shader.Define(stage, "/World/Looks/T/St")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    tex = UsdShade.Shader.Define(stage, "/World/Looks/T/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(str(tex_path)))
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
        reader.CreateOutput("result", Sdf.ValueTypeNames.Float2))
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(space)
    tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(0.5, 0.5, 0.5, 1))
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    bind(mesh.GetPrim(), mat)
    m, warnings = face_rho(stage)
    v = pixels[..., 0].astype(float) / 255.0
    if space in ("sRGB", "auto"):  # auto: an 8-bit image is sRGB
        v = srgb_to_linear(v)
    expected = 0.5 * v.mean()  # grey texels: luminance = value; then scale 0.5
    np.testing.assert_allclose(m.face_reflectance, expected, rtol=1e-6)
    assert warnings == []


def test_missing_texture_warns_and_uses_its_fallback():
    stage = new_stage()
    mesh = two_quads(stage)
    mat, shader = preview_material(stage, "/World/Looks/T")
    tex = UsdShade.Shader.Define(stage, "/World/Looks/T/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./nowhere.png"))
    tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(0.3, 0.3, 0.3, 1))
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    bind(mesh.GetPrim(), mat)
    m, warnings = face_rho(stage)
    np.testing.assert_allclose(m.face_reflectance, 0.3, rtol=1e-6)
    assert any("does not resolve" in w and "/World/Looks/T" in w for w in warnings)


def test_fallbacks_display_color_then_half():
    stage = new_stage()
    mesh = two_quads(stage)
    pv = mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform)
    pv.Set([(1, 1, 1), (0.2, 0.2, 0.2)])
    mesh_b = two_quads(stage, "/World/B")
    mesh_b.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set(
        [(0, 0, 0), (0.6, 0.6, 0.6), (0, 0, 0), (0, 0, 0), (0.6, 0.6, 0.6), (0, 0, 0)])
    two_quads(stage, "/World/C")
    meshes = {m.path: m for m in read_scene(stage).meshes}
    np.testing.assert_allclose(meshes["/World/M"].face_reflectance, [MAX_REFLECTANCE, 0.2],
                               rtol=1e-6)  # white display colour clamped below 1
    # vertex colours averaged over each quad's four corners: (0 + 0.6 + 0.6 + 0) / 4
    np.testing.assert_allclose(meshes["/World/B"].face_reflectance, [0.3, 0.3], rtol=1e-6)
    np.testing.assert_allclose(meshes["/World/C"].face_reflectance, [0.5, 0.5])


def test_preview_surface_without_diffuse_uses_spec_fallback():
    stage = new_stage()
    mesh = two_quads(stage)
    mat, _ = preview_material(stage, "/World/Looks/Empty")
    bind(mesh.GetPrim(), mat)
    m, _ = face_rho(stage)
    np.testing.assert_allclose(m.face_reflectance, PREVIEW_SURFACE_FALLBACK)


def test_unknown_surface_falls_back_to_display_color_with_one_warning():
    stage = new_stage()
    for name in ("M", "N"):
        mesh = two_quads(stage, f"/World/{name}")
        mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set([(0.4, 0.4, 0.4)])
        mat = UsdShade.Material.Define(stage, f"/World/Looks/{name}")
        shader = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/SS")
        shader.CreateIdAttr("arnold:standard_surface")
        mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
        bind(mesh.GetPrim(), mat)
    scene = read_scene(stage)
    for m in scene.meshes:
        np.testing.assert_allclose(m.face_reflectance, 0.4, rtol=1e-6)
    assert len(scene.warnings) == 1, scene.warnings
    assert scene.warnings[0].startswith("2 mesh(es) with a material that cannot be read fell "
                                        "back to displayColor")
    assert "'arnold:standard_surface'" in scene.warnings[0] and "/World/N" in scene.warnings[0]
    assert scene.materials["/World/Looks/M"]["reflectance"] is None


def test_reflectance_of_one_or_more_is_clamped_with_warning():
    stage = new_stage()
    mesh = two_quads(stage)
    mat, _ = preview_material(stage, "/World/Looks/Hot", (1.5, 1.2, 1.0))
    bind(mesh.GetPrim(), mat)
    m, warnings = face_rho(stage)
    np.testing.assert_allclose(m.face_reflectance, MAX_REFLECTANCE)
    assert any(">= 1" in w and "/World/M" in w for w in warnings)
    assert m.to_mesh_data().reflectance.max() < 1.0


def test_binding_inside_an_instance_prototype(tmp_path):
    path = tmp_path / "s.usda"
    path.write_text('''#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Z"
)
def Xform "World"
{
    def Xform "A" (instanceable = true
                   prepend references = </Proto>) {}
    def Scope "Looks"
    {
        def Material "Blue"
        {
            token outputs:surface.connect = </World/Looks/Blue/S.outputs:surface>
            def Shader "S"
            {
                uniform token info:id = "UsdPreviewSurface"
                color3f inputs:diffuseColor = (0.1, 0.2, 0.7)
                token outputs:surface
            }
        }
    }
}
class Xform "Proto" (prepend apiSchemas = ["MaterialBindingAPI"])
{
    rel material:binding = </World/Looks/Blue>
    def Mesh "Body"
    {
        uniform token subdivisionScheme = "none"
        int[] faceVertexCounts = [3]
        int[] faceVertexIndices = [0, 1, 2]
        point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
    }
}
''')
    m = read_scene(path).meshes[0]
    assert m.path == "/World/A/Body"
    np.testing.assert_allclose(m.face_reflectance, luminance((0.1, 0.2, 0.7)))


# --------------------------------------------------------------- materials as they come (issue 9)
TEAPOT = Path(__file__).resolve().parents[2] / "shared" / "assets" / "Teapot" / "Teapot.usd"


def srgb_decode_reference(v):
    """IEC 61966-2-1 decoding written out independently of the module under test."""
    v = np.asarray(v, dtype=np.float64)
    low = v / 12.92
    high = ((v + 0.055) / 1.055) ** 2.4
    return np.where(v <= 0.04045, low, high)


def test_teapot_fancy_texture_mean_independent_decode(tmp_path):
    """The Fancy teapot's diffuseColor is a 2k sRGB JPEG (sourceColorSpace unauthored = auto):
    its reflectance is the luminance of the mean decoded texel, here recomputed with Pillow."""
    if not TEAPOT.is_file():
        pytest.skip(f"shared asset not found: {TEAPOT} (../shared/assets/Teapot)")
    from PIL import Image

    stage_path = tmp_path / "teapot.usda"
    stage_path.write_text(f'''#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Y"
)
def Xform "World"
{{
    def "Teapot" (prepend references = @{TEAPOT}@
                  variants = {{ string modelVariant = "Fancy" }})
    {{
    }}
}}
''')
    scene = read_scene(stage_path)
    texture = TEAPOT.parent / "textures" / "tea_set_01_diff_2k.jpg"
    rgb = np.asarray(Image.open(texture).convert("RGB"), dtype=np.float64) / 255.0
    expected = float(srgb_decode_reference(rgb).reshape(-1, 3).mean(axis=0) @ np.array(LUMA))
    mesh = scene.meshes[0]
    assert mesh.materials == ("/World/Teapot/Materials/PorcelainFlowers",)
    # two JPEG decoders (OIIO's and Pillow's) may round a few texels differently (1e-11 here)
    np.testing.assert_allclose(mesh.face_reflectance, expected, rtol=1e-4)
    info = scene.materials["/World/Teapot/Materials/PorcelainFlowers"]
    assert info["reflectance"] == pytest.approx(expected, rel=1e-4)
    assert "texture mean" in info["source"]
    assert not [w for w in scene.warnings if "material" in w or "texture" in w], scene.warnings


def write_image(path, pixels: np.ndarray, fmt):
    import OpenImageIO as oiio

    h, w, c = pixels.shape
    buf = oiio.ImageBuf(oiio.ImageSpec(w, h, c, fmt))
    buf.set_pixels(oiio.ROI(0, w, 0, h, 0, 1, 0, c), pixels)
    assert buf.write(str(path)), buf.geterror()


def textured_stage(tex_path, space=None, scale=None, bias=None, output="rgb"):
    stage = new_stage()
    mesh = two_quads(stage)
    mat, shader = preview_material(stage, "/World/Looks/T")
    tex = UsdShade.Shader.Define(stage, "/World/Looks/T/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(str(tex_path)))
    if space is not None:
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(space)
    if scale is not None:
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*scale))
    if bias is not None:
        tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*bias))
    out_type = Sdf.ValueTypeNames.Float3 if output == "rgb" else Sdf.ValueTypeNames.Float
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        tex.CreateOutput(output, out_type))
    bind(mesh.GetPrim(), mat)
    return stage


@pytest.mark.parametrize("space", ["sRGB", "raw", "auto", None])
def test_uv_texture_colour_space_scale_and_bias(tmp_path, space):
    import OpenImageIO as oiio

    rng = np.random.default_rng(7)
    codes = rng.integers(0, 256, size=(8, 16, 3), dtype=np.uint8)
    write_image(tmp_path / "c.png", codes, oiio.UINT8)
    scale, bias = (0.5, 0.8, 0.25, 1.0), (0.05, 0.0, 0.1, 0.0)
    m, warnings = face_rho(textured_stage(tmp_path / "c.png", space, scale, bias))
    v = codes.astype(float) / 255.0
    if space != "raw":  # sRGB, and auto / unauthored on an 8-bit image
        v = srgb_decode_reference(v)
    rgb = v.reshape(-1, 3).mean(axis=0) * np.array(scale[:3]) + np.array(bias[:3])
    # scale and bias are authored as float4 (float32): 1e-6
    np.testing.assert_allclose(m.face_reflectance, rgb @ np.array(LUMA), rtol=1e-6)
    assert warnings == []


def test_float_texture_auto_is_linear_and_single_channel_output(tmp_path):
    import OpenImageIO as oiio

    rng = np.random.default_rng(3)
    lin = rng.uniform(0.0, 0.9, size=(4, 8, 3)).astype(np.float32)
    write_image(tmp_path / "c.exr", lin, oiio.FLOAT)
    m, _ = face_rho(textured_stage(tmp_path / "c.exr"))
    np.testing.assert_allclose(m.face_reflectance, lin.reshape(-1, 3).mean(0) @ np.array(LUMA),
                               rtol=1e-6)
    m, _ = face_rho(textured_stage(tmp_path / "c.exr", output="g", bias=(0, 0.1, 0, 0)))
    np.testing.assert_allclose(m.face_reflectance, lin[..., 1].mean() + 0.1, rtol=1e-6)


def mtlx_material(stage, path, shader_id, inputs: dict):
    mat = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr(shader_id)
    for name, value in inputs.items():
        if isinstance(value, tuple):
            shader.CreateInput(name, Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*value))
        else:
            shader.CreateInput(name, Sdf.ValueTypeNames.Float).Set(value)
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(shader.ConnectableAPI(), "out")
    return mat, shader


@pytest.mark.parametrize("shader_id,inputs,expected", [
    ("ND_open_pbr_surface_surfaceshader", {}, 0.8),                      # 0.8 grey x 1
    ("ND_open_pbr_surface_surfaceshader", {"base_color": (0.2, 0.4, 0.6), "base_weight": 0.5},
     0.5 * (0.2 * LUMA[0] + 0.4 * LUMA[1] + 0.6 * LUMA[2])),
    ("ND_standard_surface_surfaceshader", {}, 0.8),
    ("ND_standard_surface_surfaceshader", {"base_color": (0.9, 0.1, 0.1), "base": 0.6},
     0.6 * (0.9 * LUMA[0] + 0.1 * LUMA[1] + 0.1 * LUMA[2])),
    ("ND_UsdPreviewSurface_surfaceshader", {}, 0.18),
    ("ND_gltf_pbr_surfaceshader", {"base_color": (0.3, 0.3, 0.3)}, 0.3),
])
def test_materialx_surfaces_base_colour_times_weight(shader_id, inputs, expected):
    stage = new_stage()
    mesh = two_quads(stage)
    mat, _ = mtlx_material(stage, "/World/Looks/X", shader_id, inputs)
    bind(mesh.GetPrim(), mat)
    m, warnings = face_rho(stage)
    np.testing.assert_allclose(m.face_reflectance, expected, rtol=1e-6)
    assert warnings == []


def test_openpbr_base_colour_from_an_srgb_mtlx_image(tmp_path):
    import OpenImageIO as oiio

    rng = np.random.default_rng(11)
    codes = rng.integers(0, 256, size=(4, 4, 3), dtype=np.uint8)
    write_image(tmp_path / "b.png", codes, oiio.UINT8)
    stage = new_stage()
    mesh = two_quads(stage)
    mat, shader = mtlx_material(stage, "/World/Looks/X", "ND_open_pbr_surface_surfaceshader",
                                {"base_weight": 0.75})
    image = UsdShade.Shader.Define(stage, "/World/Looks/X/Image")
    image.CreateIdAttr("ND_image_color3")
    file_input = image.CreateInput("file", Sdf.ValueTypeNames.Asset)
    file_input.Set(Sdf.AssetPath(str(tmp_path / "b.png")))
    file_input.GetAttr().SetColorSpace("srgb_texture")
    shader.CreateInput("base_color", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        image.CreateOutput("out", Sdf.ValueTypeNames.Color3f))
    bind(mesh.GetPrim(), mat)
    m, warnings = face_rho(stage)
    rgb = srgb_decode_reference(codes / 255.0).reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(m.face_reflectance, 0.75 * rgb @ np.array(LUMA), rtol=1e-6)
    assert warnings == []
    file_input.GetAttr().SetColorSpace("lin_rec709")  # a linear colour space: texels as they are
    m, _ = face_rho(stage)
    rgb = (codes / 255.0).reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(m.face_reflectance, 0.75 * rgb @ np.array(LUMA), rtol=1e-6)


def test_mtlx_file_look_and_unknown_nodes_fall_back_in_one_warning(tmp_path):
    (tmp_path / "look.mtlx").write_text('<?xml version="1.0"?>\n<materialx version="1.38">'
                                        '</materialx>\n')
    path = tmp_path / "s.usda"
    path.write_text('''#usda 1.0
(
    metersPerUnit = 1
    upAxis = "Z"
)
def Xform "World"
{
    def Scope "Looks" (prepend references = @./look.mtlx@</MaterialX>) {}
    def Scope "Own"
    {
        def Material "Mixed"
        {
            token outputs:mtlx:surface.connect = </World/Own/Mixed/S.outputs:out>
            def Shader "S"
            {
                uniform token info:id = "ND_standard_surface_surfaceshader"
                color3f inputs:base_color.connect = </World/Own/Mixed/Mix.outputs:out>
                token outputs:out
            }
            def Shader "Mix"
            {
                uniform token info:id = "ND_mix_color3"
                color3f outputs:out
            }
        }
    }
    def Mesh "A" (prepend apiSchemas = ["MaterialBindingAPI"])
    {
        int[] faceVertexCounts = [3]
        int[] faceVertexIndices = [0, 1, 2]
        point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
        uniform token subdivisionScheme = "none"
        rel material:binding = </World/Looks/Materials/M_red>
    }
    def Mesh "B" (prepend apiSchemas = ["MaterialBindingAPI"])
    {
        int[] faceVertexCounts = [3]
        int[] faceVertexIndices = [0, 1, 2]
        point3f[] points = [(0, 0, 1), (1, 0, 1), (0, 1, 1)]
        uniform token subdivisionScheme = "none"
        rel material:binding = </World/Own/Mixed>
        color3f[] primvars:displayColor = [(0.2, 0.2, 0.2)]
    }
}
''')
    scene = read_scene(path, default_reflectance=0.3)
    rho = {m.path: m.face_reflectance for m in scene.meshes}
    np.testing.assert_allclose(rho["/World/A"], 0.3)   # no displayColor: the chosen default
    np.testing.assert_allclose(rho["/World/B"], 0.2)   # its displayColor
    fell = [w for w in scene.warnings if "fell back" in w]
    assert len(fell) == 1, scene.warnings
    assert fell[0].startswith("2 mesh(es) with a material that cannot be read fell back to "
                              "displayColor or reflectance 0.3")
    assert "MaterialX look ./look.mtlx" in fell[0] and "'ND_mix_color3'" in fell[0]
    assert scene.materials["/World/Looks/Materials/M_red"]["reflectance"] is None
    assert not any(w.startswith("USD: ") for w in scene.warnings)  # said once, by us


def test_emissive_materials_are_listed_not_solved():
    stage = new_stage()
    glow = two_quads(stage, "/World/Glow")
    mat, shader = preview_material(stage, "/World/Looks/Glow", (0.5, 0.5, 0.5))
    shader.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(2, 2, 2))
    bind(glow.GetPrim(), mat)
    pbr = two_quads(stage, "/World/Panel")
    mat2, _ = mtlx_material(stage, "/World/Looks/Panel", "ND_open_pbr_surface_surfaceshader",
                            {"emission_luminance": 500.0})
    bind(pbr.GetPrim(), mat2)
    dark = two_quads(stage, "/World/Dark")
    mat3, _ = mtlx_material(stage, "/World/Looks/Dark", "ND_open_pbr_surface_surfaceshader",
                            {"emission_color": (1.0, 1.0, 1.0)})  # luminance 0: no emission
    bind(dark.GetPrim(), mat3)
    scene = read_scene(stage)
    assert [(e["prim"], e["kind"]) for e in scene.not_solved] == [
        ("/World/Glow", "emissive material"), ("/World/Panel", "emissive material")]
    assert any(w.startswith("2 mesh(es) with an emissive material") for w in scene.warnings)


def test_udim_texture_averages_its_tiles(tmp_path):
    import OpenImageIO as oiio

    (tmp_path / "tex").mkdir()
    tiles = {1001: 40, 1002: 200, 1011: 90}
    for tile, code in tiles.items():
        write_image(tmp_path / "tex" / f"albedo.{tile}.png", np.full((4, 4, 3), code, np.uint8),
                    oiio.UINT8)
    (tmp_path / "tex" / "albedo.999.png").write_bytes(b"not a tile")  # not a UDIM tile number
    stage = textured_stage("./tex/albedo.<UDIM>.png", space="raw")
    stage.GetRootLayer().Export(str(tmp_path / "s.usda"))
    scene = read_scene(tmp_path / "s.usda")
    expected = np.mean([code / 255.0 for code in tiles.values()])
    np.testing.assert_allclose(scene.meshes[0].face_reflectance, expected, rtol=1e-9)
    assert scene.warnings == []


def test_unknown_materialx_surface_yields_to_the_universal_preview_surface():
    """A MaterialX network this module does not read (ND_mix_surfaceshader) beside a
    UsdPreviewSurface on the universal output: the preview surface is used, no warning."""
    stage = new_stage()
    mesh = two_quads(stage)
    mat, _ = preview_material(stage, "/World/Looks/Both", (0.3, 0.6, 0.1))
    mix = UsdShade.Shader.Define(stage, "/World/Looks/Both/Mix")
    mix.CreateIdAttr("ND_mix_surfaceshader")
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(mix.ConnectableAPI(), "out")
    bind(mesh.GetPrim(), mat)
    m, warnings = face_rho(stage)
    np.testing.assert_allclose(m.face_reflectance, luminance((0.3, 0.6, 0.1)), rtol=1e-6)
    assert warnings == []
