"""Reading lights for the solver: plain UsdLux conversions, IES lights, linking, visibility."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

import usdgonio  # noqa: F401
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

from radiosity.gonio import build_model
from radiosity.lights import DistantLuminaire, PointLuminaire
from usdgonio.photometry import read_photometry
from usdgonio.usd import EditSession, LightError, LightWarning, import_ies_lights, read_lights

ROOT = Path(__file__).resolve().parents[1]
ASA = ROOT / "stages" / "photometry" / "ASA_15M_R2.ies"


def new_stage(up="Z", mpu=1.0):
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    return stage


def read(stage, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lights = read_lights(stage, **kw)
    return lights, [str(w.message) for w in caught if issubclass(w.category, LightWarning)]


def sphere_flux(fn, n_theta=256, n_phi=512) -> float:
    """Independent quadrature of intensity [cd] over the sphere: Gauss-Legendre in cos(theta)
    on each hemisphere (one-sided emitters have a kink at the horizon) times the midpoint rule
    in phi."""
    x, wx = np.polynomial.legendre.leggauss(n_theta // 2)
    mu = np.concatenate([(x - 1) / 2, (x + 1) / 2])
    w = np.concatenate([wx / 2, wx / 2])
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    s = np.sqrt(1 - mu ** 2)
    d = np.stack([s[:, None] * np.cos(phi)[None], s[:, None] * np.sin(phi)[None],
                  np.broadcast_to(mu[:, None], (n_theta, n_phi))], axis=-1)
    return float(np.sum(fn(d) * w[:, None]) * 2 * np.pi / n_phi)


def total_flux(light: PointLuminaire) -> float:
    return light.scale * sphere_flux(light.intensity)


# -------------------------------------------------------------------- plain UsdLux lights
def test_sphere_light_in_centimetres_with_scale():
    stage = new_stage(mpu=0.01)
    light = UsdLux.SphereLight.Define(stage, "/World/S")
    light.CreateRadiusAttr(10.0)              # 10 cm
    light.CreateIntensityAttr(500.0)          # nits
    light.CreateExposureAttr(1.0)
    xf = UsdGeom.Xformable(light)
    xf.AddTranslateOp().Set(Gf.Vec3d(0, 0, 250))
    xf.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))    # radius 20 cm in the world
    (lum,), notes = read(stage, scene_size_m=10.0)
    assert notes == []
    r = 0.2
    assert lum.position == pytest.approx([0, 0, 2.5])
    cd = lum.scale * lum.intensity(np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(cd, 1000.0 * math.pi * r * r, rtol=1e-6)   # L pi r^2
    assert lum.metadata["flux_lm"] == pytest.approx(total_flux(lum), rel=1e-6)
    assert lum.metadata["flux_lm"] == pytest.approx(4 * math.pi * 1000.0 * math.pi * r * r,
                                                    rel=1e-6)
    assert lum.size_m == pytest.approx(2 * r)


def test_normalized_sphere_and_treat_as_point():
    stage = new_stage()
    light = UsdLux.SphereLight.Define(stage, "/World/S")
    light.CreateRadiusAttr(0.3)
    light.CreateIntensityAttr(40.0)
    light.CreateNormalizeAttr(True)
    light.CreateTreatAsPointAttr(True)
    (lum,), _ = read(stage)
    # L = 40 / (4 pi r^2); I = L pi r^2 = 10 cd whatever the radius
    assert lum.scale * lum.intensity(np.array([0.0, 0.0, -1.0])) == pytest.approx(10.0)
    assert lum.size_m == 0.0


def test_rect_light_is_lambertian_along_minus_z():
    stage = new_stage()
    rect = UsdLux.RectLight.Define(stage, "/World/R")
    rect.CreateWidthAttr(0.5)
    rect.CreateHeightAttr(2.0)
    rect.CreateIntensityAttr(100.0)
    rect.CreateColorAttr(Gf.Vec3f(1.0, 0.0, 0.0))  # pure red: luminance 0.2126
    (lum,), _ = read(stage)
    i0 = 100.0 * 0.2126 * 1.0  # L Y(color) w h
    g = math.radians(60)
    cd = lum.scale * lum.intensity(np.array([[0, 0, -1.0], [math.sin(g), 0, -math.cos(g)],
                                             [0, 0, 1.0]]))
    np.testing.assert_allclose(cd, [i0, i0 * 0.5, 0.0], rtol=1e-12, atol=1e-12)
    assert lum.metadata["flux_lm"] == pytest.approx(math.pi * i0, rel=1e-12)
    assert total_flux(lum) == pytest.approx(math.pi * i0, rel=1e-5)


def test_disk_and_cylinder_flux_by_quadrature():
    stage = new_stage()
    disk = UsdLux.DiskLight.Define(stage, "/World/D")
    disk.CreateRadiusAttr(0.25)
    disk.CreateIntensityAttr(300.0)
    cyl = UsdLux.CylinderLight.Define(stage, "/World/C")
    cyl.CreateRadiusAttr(0.05)
    cyl.CreateLengthAttr(1.2)
    cyl.CreateIntensityAttr(800.0)
    cyl.CreateNormalizeAttr(True)
    (d, c), _ = read(stage)
    assert d.metadata["kind"] == "disk" and c.metadata["kind"] == "cylinder"
    assert d.metadata["flux_lm"] == pytest.approx(total_flux(d), rel=1e-5)
    assert c.metadata["flux_lm"] == pytest.approx(total_flux(c), rel=1e-5)
    # normalised cylinder: L = 800 / (2 pi r l); flux = L 2 pi^2 r l = 800 pi
    assert c.metadata["flux_lm"] == pytest.approx(800 * math.pi, rel=1e-12)
    # the cylinder's axis is local X: no intensity along it
    assert c.intensity(np.array([1.0, 0.0, 0.0])) == pytest.approx(0.0)


def test_distant_light_illuminance_and_direction():
    stage = new_stage(up="Y")
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(2.0e4)
    sun.CreateAngleAttr(0.53)
    UsdGeom.Xformable(sun).AddRotateXOp().Set(-90.0)  # Y-up: straight down
    norm = UsdLux.DistantLight.Define(stage, "/World/Sun2")
    norm.CreateIntensityAttr(5.0e4)
    norm.CreateNormalizeAttr(True)
    (a, b), _ = read(stage)
    assert isinstance(a, DistantLuminaire)
    np.testing.assert_allclose(a.direction, [0, 0, -1], atol=1e-12)
    theta = math.radians(0.53) / 2
    assert a.illuminance_lux == pytest.approx(2.0e4 * math.pi * math.sin(theta) ** 2)
    assert b.illuminance_lux == pytest.approx(5.0e4)  # normalize: intensity is lux
    np.testing.assert_allclose(b.direction, [0, 1, 0], atol=1e-12)  # Y-up -Z -> engine +Y
    e = b.illuminance(np.zeros((2, 3)), np.array([[0, -1.0, 0], [0, 1.0, 0]]))
    np.testing.assert_allclose(e, [5.0e4, 0.0])


def test_shaping_cone_and_focus():
    stage = new_stage()
    light = UsdLux.SphereLight.Define(stage, "/World/Spot")
    light.CreateRadiusAttr(0.1)
    shaping = UsdLux.ShapingAPI.Apply(light.GetPrim())
    shaping.CreateShapingConeAngleAttr(30.0)
    shaping.CreateShapingFocusAttr(2.0)
    (lum,), _ = read(stage)
    base = math.pi * float(np.float32(0.1)) ** 2  # the radius is a float attribute
    g = math.radians(20)
    cd = lum.intensity(np.array([[0, 0, -1.0], [math.sin(g), 0, -math.cos(g)],
                                 [math.sin(math.radians(31)), 0, -math.cos(math.radians(31))]]))
    np.testing.assert_allclose(cd, [base, base * math.cos(g) ** 2, 0.0], rtol=1e-12)


def test_unsupported_lights_are_skipped_with_a_warning():
    stage = new_stage()
    UsdLux.PortalLight.Define(stage, "/World/Portal")
    UsdLux.DomeLight.Define(stage, "/World/Dome")  # solved (radiosity/dome.py)
    UsdLux.SphereLight.Define(stage, "/World/S")
    lights, notes = read(stage)
    assert [x.name for x in lights] == ["/World/Dome", "/World/S"]
    assert any(n.startswith("/World/Portal:") and "ignored" in n for n in notes)


def test_a_table_the_kernel_model_smooths_is_named():
    # the Slater stage's downlight file reads as 8 % noise: the summary says it is smoothed
    # and how to pass through its nodes; a clean file (the office's) is not mentioned
    root = Path(__file__).resolve().parents[1] / "stages"
    _, notes = read(Usd.Stage.Open(str(root / "slater_room.usda")))
    smoothed = [n for n in notes if "measurement noise" in n]
    assert len(smoothed) == 1 and smoothed[0].startswith("/Room/Lights/L00:")
    assert "8.0%" in smoothed[0] and "16%" in smoothed[0] and 'gonio:model "bilinear"' in smoothed[0]
    _, notes = read(Usd.Stage.Open(str(root / "office.usda")))
    assert not [n for n in notes if "measurement noise" in n]


# ------------------------------------------------------------------------------ IES lights
def _ies_stage(tmp_path: Path) -> Path:
    path = tmp_path / "ies.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    light = UsdLux.SphereLight.Define(stage, "/World/IES")
    light.CreateTreatAsPointAttr(True)  # point-like: BRIEF §5 (an area light follows UsdLux)
    light.CreateIntensityAttr(3.0)
    light.CreateExposureAttr(-1.0)
    light.CreateColorAttr(Gf.Vec3f(0.2, 0.4, 0.9))  # ignored for measured photometry
    UsdGeom.Xformable(light).AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    UsdGeom.Xformable(light).AddRotateZOp().Set(40.0)
    shaping = UsdLux.ShapingAPI.Apply(light.GetPrim())
    shaping.CreateShapingIesFileAttr(Sdf.AssetPath(str(ASA)))
    stage.GetRootLayer().Save()
    return path


def test_plain_ies_light_follows_the_brief_rule_and_import_keeps_it(tmp_path):
    path = _ies_stage(tmp_path)
    from usdgonio.usd import open_stage

    (before,), _ = read(open_stage(path), model="bilinear")
    assert before.metadata["kind"] == "ies"
    assert before.scale == pytest.approx(1.5)  # 3 x 2^-1
    p = read_photometry(ASA)
    d = np.random.default_rng(3).normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    world = before.rotation @ d.T
    cd, _, _ = before.candela_towards(before.position + world.T)
    np.testing.assert_allclose(cd, 1.5 * build_model("bilinear", p.table)(d), rtol=1e-9,
                               atol=1e-9)
    out = tmp_path / "imported.usda"
    with EditSession(path, output=out) as session:
        imported, _ = import_ies_lights(session, model="bilinear")
    assert [i.prim for i in imported] == ["/World/IES"]
    (after,), _ = read(open_stage(out))
    assert after.metadata["kind"] == "gonio"
    cd_after, _, _ = after.candela_towards(after.position + world.T)
    np.testing.assert_allclose(cd_after, cd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(after.rotation, before.rotation, atol=1e-15)


def test_missing_ies_file_is_one_line_error():
    stage = new_stage()
    light = UsdLux.SphereLight.Define(stage, "/World/L")
    UsdLux.ShapingAPI.Apply(light.GetPrim()).CreateShapingIesFileAttr(
        Sdf.AssetPath("/nonexistent/x.ies"))
    with pytest.raises(LightError, match=r"^/World/L: inputs:shaping:ies:file .*not found$"):
        read_lights(stage)


def test_bad_gonio_table_is_one_line_error():
    stage = new_stage()
    prim = UsdLux.SphereLight.Define(stage, "/World/L").GetPrim()
    from usdgonio.usd import schema

    schema.add_api(prim, schema.LIGHT_API)
    schema.create_attr(prim, "gonio:table:polarAngles", [0.0, 90.0, 180.0])
    schema.create_attr(prim, "gonio:table:planeAngles", [0.0, 360.0])
    schema.create_attr(prim, "gonio:table:candela", [1.0, 2.0, 3.0, 1.0, 2.0])
    with pytest.raises(LightError, match="/World/L: gonio:table:candela has 5 values"):
        read_lights(stage)


# ------------------------------------------------------------ linking, visibility, time
def test_light_and_shadow_linking():
    stage = new_stage()
    a = UsdLux.SphereLight.Define(stage, "/World/A")
    b = UsdLux.SphereLight.Define(stage, "/World/B")
    UsdLux.LightAPI(b).GetLightLinkCollectionAPI().GetExcludesRel().AddTarget("/World/Props")
    UsdLux.ShadowAPI.Apply(b.GetPrim()).CreateShadowEnableAttr(False)
    (la, lb), _ = read(stage)
    assert la.light_link is None and la.shadow_link is None
    assert lb.light_link("/World/Props/Chair/Body") is False
    assert lb.light_link("/World/Floor") is True
    assert lb.shadow_link("/World/Floor") is False
    assert lb.metadata["shadow_enable"] is False


def test_invisible_and_guide_lights_are_skipped():
    stage = new_stage()
    UsdLux.SphereLight.Define(stage, "/World/On")
    UsdLux.SphereLight.Define(stage, "/World/Off").CreateVisibilityAttr("invisible")
    group = UsdGeom.Scope.Define(stage, "/World/Hidden")
    group.CreateVisibilityAttr("invisible")
    UsdLux.SphereLight.Define(stage, "/World/Hidden/Inside")
    UsdLux.SphereLight.Define(stage, "/World/Guide").CreatePurposeAttr("guide")
    lights, _ = read(stage)
    assert [x.name for x in lights] == ["/World/On"]


def test_time_samples_are_honoured():
    stage = new_stage()
    light = UsdLux.SphereLight.Define(stage, "/World/L")
    op = UsdGeom.Xformable(light).AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 1), 1.0)
    op.Set(Gf.Vec3d(0, 0, 3), 3.0)
    light.CreateIntensityAttr().Set(10.0, 1.0)
    light.GetIntensityAttr().Set(30.0, 3.0)
    (l2,), _ = read(stage, time=Usd.TimeCode(2.0))
    assert l2.position == pytest.approx([0, 0, 2])
    assert l2.scale == pytest.approx(20.0)


def test_mirrored_transform_gives_a_proper_rotation_and_a_warning():
    stage = new_stage()
    light = UsdLux.RectLight.Define(stage, "/World/L")
    UsdGeom.Xformable(light).AddScaleOp().Set(Gf.Vec3f(-1, 1, 1))
    (lum,), notes = read(stage)
    assert np.linalg.det(lum.rotation) == pytest.approx(1.0)
    assert any("mirrors" in n for n in notes)


def test_far_field_warning_against_scene_size():
    stage = new_stage()
    rect = UsdLux.RectLight.Define(stage, "/World/Panel")
    rect.CreateWidthAttr(1.0)
    rect.CreateHeightAttr(1.0)
    _, notes = read(stage, scene_size_m=4.0)
    assert any("far-field" in n and n.startswith("/World/Panel") for n in notes)
    _, notes = read(stage, scene_size_m=6.0)
    assert not any("far-field" in n for n in notes)
    # default: the stage's bounds (a 2 m floor and the light itself)
    mesh = UsdGeom.Mesh.Define(stage, "/World/Floor")
    mesh.CreatePointsAttr([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)])
    mesh.CreateExtentAttr([(-1, -1, 0), (1, 1, 0)])
    _, notes = read(stage)
    assert any("far-field" in n for n in notes)
