"""An IES profile on a plain UsdLux area light (ShapingAPI ``shaping:ies:file``) as UsdLux
defines it: the profile's candela toward each emission direction multiply the light's luminance,
from every point of its surface (divided by the profile's mean intensity under
``shaping:ies:normalize``); point-like lights keep the file's absolute candela (BRIEF §5)."""

from __future__ import annotations


import numpy as np
import pytest

from radiosity.area import AreaLuminaire
from radiosity.direct import direct_illuminance

PEAK = 100.0  # cd: the profile is PEAK cos^2(gamma), gamma from nadir, 0..90 deg


def _ies(path):
    gammas = np.arange(0, 91, 1.0)
    cd = PEAK * np.cos(np.radians(gammas)) ** 2
    lines = ["IESNA:LM-63-2002", "[TEST] cos^2 profile", "TILT=NONE",
             f"1 -1 1 {len(gammas)} 1 1 2 0 0 0", "1 1 0",
             " ".join(f"{g:g}" for g in gammas), "0", " ".join(f"{c:.9g}" for c in cd)]
    path.write_text("\n".join(lines) + "\n")
    return path


def _stage(tmp_path, kind, normalize=False):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

    stage = Usd.Stage.CreateNew(str(tmp_path / f"{kind}.usda"))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    if kind == "rect":
        light = UsdLux.RectLight.Define(stage, "/L")
        light.CreateWidthAttr(0.4)
        light.CreateHeightAttr(0.2)
    else:
        light = UsdLux.SphereLight.Define(stage, "/L")
        light.CreateTreatAsPointAttr(True)
    light.CreateIntensityAttr(50.0)
    UsdGeom.Xformable(light).AddTranslateOp().Set(Gf.Vec3d(0, 0, 2.0))  # emits along -Z
    shaping = UsdLux.ShapingAPI.Apply(light.GetPrim())
    shaping.CreateShapingIesFileAttr(Sdf.AssetPath(str(_ies(tmp_path / "cos2.ies"))))
    if normalize:
        shaping.CreateShapingIesNormalizeAttr(True)
    stage.Save()
    return stage


def _brute_force(x, n, lum, w=0.4, h=0.2, z=2.0, k=400):
    """E = sum over the rectangle of L ies(gamma) cos(gamma) cos(theta_r) / r^2 dA (midpoints)."""
    u = (np.arange(k) + 0.5) / k - 0.5
    px, py = np.meshgrid(u * w, u * h, indexing="ij")
    src = np.column_stack([px.ravel(), py.ravel(), np.full(k * k, z)])
    out = []
    for p, q in zip(x, n):
        d = p - src
        r = np.linalg.norm(d, axis=1)
        cos_e = np.clip(-d[:, 2] / r, 0, None)  # emission angle from the light's -Z axis
        cos_r = np.clip(-(d @ q) / r, 0, None)
        out.append(np.sum(lum * PEAK * cos_e ** 2 * cos_e * cos_r / r ** 2) * w * h / (k * k))
    return np.array(out)


@pytest.mark.parametrize("normalize", [False, True], ids=["raw", "normalize"])
def test_ies_on_a_rect_light_multiplies_its_luminance(tmp_path, normalize):
    from usdgonio.usd import read_lights

    (light,) = read_lights(_stage(tmp_path, "rect", normalize), model="bilinear",
                           scene_size_m=10.0)
    assert isinstance(light, AreaLuminaire) and light.metadata["kind"] == "rect"
    x = np.array([[0, 0, 0.0], [0.8, 0.3, 0.0], [2.0, 0, 0.0], [0.1, 0, 1.7], [0.3, 0, 1.9]])
    n = np.tile([0, 0, 1.0], (len(x), 1))
    e = direct_illuminance(x, n, [light], None)
    # raw: the candela values are the multiplier; normalize: over the mean intensity of the
    # profile over the hemisphere it covers, PEAK / 3
    lum = 50.0 / (PEAK / 3.0) if normalize else 50.0
    ref = _brute_force(x, n, lum)
    np.testing.assert_allclose(e, ref, rtol=2e-3)
    assert light.area_receivers == len(x)  # all integrated over the surface


def test_ies_on_a_point_light_stays_photometric(tmp_path):
    from usdgonio.usd import read_lights

    (light,) = read_lights(_stage(tmp_path, "point"), model="bilinear", scene_size_m=10.0)
    assert light.metadata["kind"] == "ies"
    # BRIEF §5: the file's absolute candela x intensity, E = I / d^2 straight below
    e = direct_illuminance(np.zeros((1, 3)), np.array([[0, 0, 1.0]]), [light], None)
    assert e[0] == pytest.approx(50.0 * PEAK / 4.0, rel=1e-6)
