"""Authoring measured lights: schema round trips, light types, transforms in every stage frame."""

from __future__ import annotations

import hashlib
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

import usdgonio  # noqa: F401
from pxr import Gf, Usd, UsdGeom, UsdLux, UsdValidation

from radiosity.gonio import build_model
from usdgonio.photometry import read_photometry
from usdgonio.usd import EditSession, LightError, add_light, open_stage, read_lights
from usdgonio.usd.lights_author import choose_light_type
from usdgonio.usd.lights_read import gonio_table

ROOT = Path(__file__).resolve().parents[1]
ASA = ROOT / "stages" / "photometry" / "ASA_15M_R2.ies"
BEGA = ROOT / "stages" / "photometry" / "arnoldusd_profile_BEGA_50804K3.ies"
FIXTURES = ROOT / "tests" / "fixtures" / "ies"


def analytic_cd(gamma_deg, c_deg):
    """A strongly asymmetric distribution: peak toward C90 at gamma 30-60, little toward C270."""
    g, c = np.radians(gamma_deg), np.radians(c_deg)
    return 100.0 + 900.0 * np.sin(g) ** 2 * (1.0 + np.sin(c)) / 2.0 + 300.0 * np.cos(c) ** 2 \
        * np.sin(g)


def write_asymmetric_ies(path: Path) -> Path:
    """LM-63-2002 Type C file, full 0-360 planes, absolute photometry, of :func:`analytic_cd`."""
    gammas = np.arange(0, 181, 5.0)
    planes = np.arange(0, 361, 15.0)
    lines = ["IESNA:LM-63-2002", "[TEST] asymmetric analytic", "TILT=NONE",
             f"1 -1 1 {gammas.size} {planes.size} 1 2 0 0 0", "1 1 10",
             " ".join(f"{g:g}" for g in gammas), " ".join(f"{c:g}" for c in planes)]
    for c in planes:
        lines.append(" ".join(f"{analytic_cd(g, c):.6f}" for g in gammas))
    path.write_text("\n".join(lines) + "\n")
    return path


def make_stage(path: Path, up: str = "Z", mpu: float = 1.0, parent_xform=None) -> Path:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    if parent_xform is not None:
        parent_xform(UsdGeom.Xform.Define(stage, "/World/Rig"))
    stage.GetRootLayer().Save()
    return path


def the_light(path: Path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (light,) = read_lights(open_stage(path), **kw)
    return light


def directions(n=500, seed=1):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def validation_issues(stage) -> list[str]:
    ctx = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    return [f"{e.GetValidator().GetMetadata().name}: {e.GetMessage()}"
            for e in ctx.Validate(stage) if not e.HasNoError()]


# ------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("source", [ASA, BEGA, FIXTURES / "type_b_half.ies",
                                    FIXTURES / "type_a.ies", FIXTURES / "tilt_include.ies",
                                    FIXTURES / "uplight_90_180.ies"])
def test_file_schema_model_round_trip(tmp_path, source):
    base = make_stage(tmp_path / "base.usda")
    out = tmp_path / "out.usda"
    with EditSession(base, output=out) as session:
        add_light(session, source, prim_path="/World/L", model="bilinear")
    p = read_photometry(source)
    stage = open_stage(out)
    table = gonio_table(stage.GetPrimAtPath("/World/L"))
    np.testing.assert_array_equal(table.candela, p.table.candela)
    np.testing.assert_array_equal(table.rotation, p.table.rotation)
    d = directions()
    np.testing.assert_array_equal(build_model("bilinear", table)(d),
                                  build_model("bilinear", p.table)(d))
    light = the_light(out)
    # the luminaire the solver gets: default orientation is the identity in a Z-up stage
    np.testing.assert_allclose(light.rotation, np.eye(3), atol=1e-15)
    cd, _, _ = light.candela_towards(light.position + d)
    np.testing.assert_allclose(cd, p.tilt_factor(0.0) * build_model("bilinear", p.table)(d),
                               rtol=1e-12, atol=1e-9)


def test_default_model_is_authored_and_the_named_model_is_used(tmp_path):
    from radiosity.gonio import DEFAULT_MODEL, MODEL_NAMES

    source = FIXTURES / "type_a.ies"  # a 5 x 5 table: every model builds fast on it
    base = make_stage(tmp_path / "base.usda")
    out = tmp_path / "out.usda"
    # one non-default model that builds in milliseconds (others tabulate for seconds)
    others = [name for name in ("kernel-paper", "kernel") if name in MODEL_NAMES][:1]
    if not others:
        pytest.skip("no kernel model registered")
    with EditSession(base, output=out) as session:
        add_light(session, source, prim_path="/World/Default")  # the project's default
        for name in others:
            add_light(session, source, prim_path=f"/World/{name.replace('-', '_')}", model=name)
    stage = open_stage(out)
    assert stage.GetPrimAtPath("/World/Default").GetAttribute("gonio:model").Get() \
        == DEFAULT_MODEL
    stage.GetPrimAtPath("/World/Default").SetActive(False)  # its fit is not this test's point
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lights = read_lights(stage)
    table = read_photometry(source).table
    d = directions(200)
    assert [x.metadata["model"] for x in lights] == others
    for light in lights:
        np.testing.assert_allclose(light.intensity(d),
                                   build_model(light.metadata["model"], table)(d),
                                   rtol=1e-12, atol=1e-9)


def test_tilt_factor_enters_the_scale(tmp_path):
    source = FIXTURES / "tilt_include.ies"
    p = read_photometry(source)
    assert p.tilt is not None
    angle = float(np.mean(p.tilt.angles_deg[:2]))
    base = make_stage(tmp_path / "base.usda")
    out = tmp_path / "out.usda"
    with EditSession(base, output=out) as session:
        add_light(session, source, prim_path="/World/L", model="bilinear", tilt_deg=angle,
                  multiplier=0.8)
    light = the_light(out)
    expected = 0.8 * float(np.interp(angle, p.tilt.angles_deg, p.tilt.factors))
    assert light.scale == pytest.approx(expected, rel=1e-12)
    assert light.scale != pytest.approx(0.8)  # the fixture's factor at that angle is not 1


# ------------------------------------------------------------------------------- light type
@pytest.mark.parametrize("opening, kind, size", [
    ((0, 0, 0), "point", {"radius": 0.01}),
    ((0.2, 0.6, 0), "rect", {"width": 0.6, "height": 0.2}),
    ((-0.3, -0.3, 0), "disk", {"radius": 0.15}),
    ((-0.3, 0, 0), "disk", {"radius": 0.15}),
    ((0.2, 0.2, 0.5), "sphere", {"radius": 0.25}),
])
def test_choose_light_type(opening, kind, size):
    got_kind, got_size = choose_light_type(opening)
    assert got_kind == kind
    assert got_size == pytest.approx(size)


def test_light_prim_and_usdlux_preview(tmp_path):
    base = make_stage(tmp_path / "base.usda", mpu=0.01)
    out = tmp_path / "out.usda"
    with EditSession(base, output=out) as session:
        prim, notes = add_light(session, BEGA, model="bilinear")
    assert notes == []
    stage = open_stage(out)
    prim = stage.GetPrimAtPath("/World/Lights/arnoldusd_profile_BEGA_50804K3")
    assert prim.GetTypeName() == "RectLight"  # opening 0.6 m x 0.045 m, flat
    rect = UsdLux.RectLight(prim)
    assert rect.GetWidthAttr().Get() == pytest.approx(4.5)   # cm: 0.045 m along C0 (X)
    assert rect.GetHeightAttr().Get() == pytest.approx(60.0)  # 0.6 m across C90 (Y)
    shaping = UsdLux.ShapingAPI(prim)
    assert prim.HasAPI(UsdLux.ShapingAPI)
    assert shaping.GetShapingIesFileAttr().Get().resolvedPath == str(BEGA.resolve())
    assert prim.GetAttribute("gonio:file").Get().path.startswith("../") or \
        prim.GetAttribute("gonio:file").Get().path.startswith("./")
    assert prim.GetAttribute("gonio:file").Get().resolvedPath == str(BEGA.resolve())
    assert UsdLux.LightAPI(prim).GetIntensityAttr().Get() == 1.0
    assert validation_issues(stage) == []


# -------------------------------------------------------------------------------- frames
@pytest.mark.parametrize("up, mpu", [("Z", 1.0), ("Y", 1.0), ("Z", 0.01), ("Y", 0.01)])
def test_asymmetric_luminaire_hangs_down_in_every_frame(tmp_path, up, mpu):
    ies = write_asymmetric_ies(tmp_path / "asym.ies")
    base = make_stage(tmp_path / "base.usda", up=up, mpu=mpu)
    height_m = 2.5
    position = (0.0, 0.0, height_m / mpu) if up == "Z" else (0.0, height_m / mpu, 0.0)
    out = tmp_path / "out.usda"
    with EditSession(base, output=out) as session:
        add_light(session, ies, prim_path="/World/L", position=position, model="bilinear")
    light = the_light(out)
    np.testing.assert_allclose(light.position, [0, 0, height_m], atol=1e-9)
    # nodes of the table: bilinear reproduces the analytic values exactly there
    for gamma, c in [(30, 90), (30, 270), (45, 0), (60, 180), (0, 0), (90, 90)]:
        g, cr = math.radians(gamma), math.radians(c)
        world_dir = np.array([math.sin(g) * math.cos(cr), math.sin(g) * math.sin(cr),
                              -math.cos(g)])  # engine frame: C0 = +X, C90 = +Y, nadir down
        cd, _, _ = light.candela_towards(light.position + 3.0 * world_dir)
        assert cd[0] == pytest.approx(analytic_cd(gamma, c), rel=1e-6), (gamma, c)
    # illuminance on the floor below, against E = I cos(theta) / d^2 of the analytic truth
    x, y = 0.0, height_m * math.tan(math.radians(30))
    e = light.illuminance(np.array([[x, y, 0.0]]), np.array([[0.0, 0.0, 1.0]]))[0]
    d = math.hypot(height_m, y)
    assert e == pytest.approx(analytic_cd(30, 90) * math.cos(math.radians(30)) / d ** 2,
                              rel=1e-6)


def _stage_to_engine(up, mpu, v):
    v = np.asarray(v, dtype=float) * mpu
    return v if up == "Z" else np.array([v[0], -v[2], v[1]])


@pytest.mark.parametrize("up, mpu", [("Z", 1.0), ("Y", 0.01)])
def test_aim_points_the_nadir_at_the_target(tmp_path, up, mpu):
    ies = write_asymmetric_ies(tmp_path / "asym.ies")
    base = make_stage(tmp_path / "base.usda", up=up, mpu=mpu)
    pos, aim = (np.array([100.0, 250.0, 0.0]), np.array([300.0, 0.0, 50.0])) if up == "Y" \
        else (np.array([1.0, 2.0, 2.5]), np.array([3.0, -1.0, 0.5]))
    out = tmp_path / "out.usda"
    with EditSession(base, output=out) as session:
        add_light(session, ies, prim_path="/World/L", position=pos, aim=aim, model="bilinear")
    light = the_light(out)
    np.testing.assert_allclose(light.position, _stage_to_engine(up, mpu, pos), atol=1e-9)
    want = _stage_to_engine(up, mpu, aim - pos)
    want /= np.linalg.norm(want)
    np.testing.assert_allclose(light.rotation @ [0, 0, -1], want, atol=1e-12)
    cd, _, _ = light.candela_towards(_stage_to_engine(up, mpu, aim)[None])
    # at the pole, arccos turns 1e-16 rounding into ~1e-8 rad of gamma: ~3e-6 cd here
    assert cd[0] == pytest.approx(analytic_cd(0, 0), rel=1e-6)
    assert np.linalg.det(light.rotation) == pytest.approx(1.0)


def test_rotate_is_rotatexyz_in_stage_space(tmp_path):
    ies = write_asymmetric_ies(tmp_path / "asym.ies")
    base = make_stage(tmp_path / "base.usda")
    out = tmp_path / "out.usda"
    with EditSession(base, output=out) as session:
        add_light(session, ies, prim_path="/World/L", position=(0, 0, 3), rotate=(90, 0, 0),
                  model="bilinear")
    light = the_light(out)
    # rotateX(90): local -Z -> +Y, local +Y -> +Z
    np.testing.assert_allclose(light.rotation @ [0, 0, -1], [0, 1, 0], atol=1e-7)
    np.testing.assert_allclose(light.rotation @ [0, 1, 0], [0, 0, 1], atol=1e-7)


def test_world_position_under_a_transformed_parent(tmp_path):
    def rig(xform):
        xform.AddTranslateOp().Set(Gf.Vec3d(5, -2, 1))
        xform.AddRotateZOp().Set(30.0)
        xform.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))

    ies = write_asymmetric_ies(tmp_path / "asym.ies")
    base = make_stage(tmp_path / "base.usda", parent_xform=rig)
    out = tmp_path / "out.usda"
    with EditSession(base, output=out) as session:
        add_light(session, ies, prim_path="/World/Rig/L", position=(1, 1, 3), aim=(1, 4, 0),
                  model="bilinear")
    light = the_light(out)
    np.testing.assert_allclose(light.position, [1, 1, 3], atol=1e-9)
    want = np.array([0, 3, -3]) / math.sqrt(18)
    np.testing.assert_allclose(light.rotation @ [0, 0, -1], want, atol=1e-9)


# ------------------------------------------------------------------------- edits and errors
def test_input_is_never_modified_and_in_place_is_opt_in(tmp_path):
    base = make_stage(tmp_path / "base.usda")
    before = hashlib.sha256(base.read_bytes()).hexdigest()
    with EditSession(base, output=tmp_path / "a.usda") as session:
        add_light(session, ASA, model="bilinear")
    assert hashlib.sha256(base.read_bytes()).hexdigest() == before
    layer_text = (tmp_path / "a.usda").read_text()
    assert "@./base.usda@" in layer_text and "GonioLightAPI" in layer_text
    with EditSession(base, in_place=True) as session:
        add_light(session, ASA, prim_path="/World/InPlace", model="bilinear")
    assert "GonioLightAPI" in base.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.usda", "base.usda"]  # no temps
    assert open_stage(base).GetPrimAtPath("/World/InPlace")


def test_failed_edit_writes_nothing(tmp_path):
    base = make_stage(tmp_path / "base.usda")
    out = tmp_path / "out.usda"
    with pytest.raises(LightError):
        with EditSession(base, output=out) as session:
            add_light(session, ASA, prim_path="/World/A", model="bilinear")
            add_light(session, tmp_path / "missing.ies")
    assert not out.exists()


def test_existing_light_is_updated_other_prims_refused(tmp_path):
    path = make_stage(tmp_path / "base.usda")
    stage = Usd.Stage.Open(str(path))
    UsdLux.DiskLight.Define(stage, "/World/Disk")
    stage.DefinePrim("/World/Cube", "Cube")
    stage.GetRootLayer().Save()
    out = tmp_path / "out.usda"
    with EditSession(path, output=out) as session:
        prim, _ = add_light(session, ASA, prim_path="/World/Disk", model="bilinear")
        assert prim.GetTypeName() == "DiskLight"
        with pytest.raises(LightError, match="/World/Cube: exists and is a Cube"):
            add_light(session, ASA, prim_path="/World/Cube")
        with pytest.raises(LightError, match="not an absolute prim path"):
            add_light(session, ASA, prim_path="World/bad path")
    assert the_light(out).metadata["kind"] == "gonio"


def test_default_paths_are_unique(tmp_path):
    base = make_stage(tmp_path / "base.usda")
    out = tmp_path / "out.usda"
    with EditSession(base, output=out) as session:
        a, _ = add_light(session, ASA, model="bilinear")
        b, _ = add_light(session, ASA, model="bilinear")
    assert str(a.GetPath()) == "/World/Lights/ASA_15M_R2"
    assert str(b.GetPath()) == "/World/Lights/ASA_15M_R2_1"
