"""Dome lights (radiosity/dome.py): uniform and lat-long skies, occluded by the scene."""

import math

import numpy as np
import pytest

from radiosity.analytic import polygon_illuminance
from radiosity.direct import direct_illuminance
from radiosity.dome import DomeLuminaire, latlong_lookup
from radiosity.visibility import Occluders


def _quad(p0, p1, p2, p3):
    return [p0, p1, p2, p3], [[0, 1, 2], [0, 2, 3]]


def _mesh(quads):
    pts, tris = [], []
    for q in quads:
        v, t = _quad(*q)
        tris += [[a + len(pts) for a in tri] for tri in t]
        pts += v
    return Occluders(np.array(pts, float), np.array(tris))


def _box_with_window(a=0.25):
    """A closed 2 m box whose ceiling has a 2a x 2a window in its middle."""
    lo, hi, c = 0.0, 2.0, 1.0
    q = [((lo, lo, lo), (hi, lo, lo), (hi, hi, lo), (lo, hi, lo)),          # floor
         ((lo, lo, lo), (hi, lo, lo), (hi, lo, hi), (lo, lo, hi)),          # walls
         ((lo, hi, lo), (hi, hi, lo), (hi, hi, hi), (lo, hi, hi)),
         ((lo, lo, lo), (lo, hi, lo), (lo, hi, hi), (lo, lo, hi)),
         ((hi, lo, lo), (hi, hi, lo), (hi, hi, hi), (hi, lo, hi)),
         # the ceiling around the window
         ((lo, lo, hi), (hi, lo, hi), (hi, c - a, hi), (lo, c - a, hi)),
         ((lo, c + a, hi), (hi, c + a, hi), (hi, hi, hi), (lo, hi, hi)),
         ((lo, c - a, hi), (c - a, c - a, hi), (c - a, c + a, hi), (lo, c + a, hi)),
         ((c + a, c - a, hi), (hi, c - a, hi), (hi, c + a, hi), (c + a, c + a, hi))]
    window = np.array([(c - a, c - a, hi), (c + a, c - a, hi), (c + a, c + a, hi),
                       (c - a, c + a, hi)])
    return _mesh(q), window


def test_unoccluded_uniform_dome_gives_pi_l():
    dome = DomeLuminaire("sky", 1500.0, samples=256)
    rng = np.random.default_rng(0)
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    x = rng.uniform(-1, 1, (50, 3))
    assert np.allclose(dome.illuminance(x, n), math.pi * 1500.0)
    # sampled with an occluder that blocks nothing the receivers face: still exact
    floor = _mesh([((-5, -5, -2), (5, -5, -2), (5, 5, -2), (-5, 5, -2))])
    up = np.tile([0.0, 0.0, 1.0], (50, 1))
    e, _ = dome.direct(x, up, floor)
    assert np.allclose(e, math.pi * 1500.0)


def test_half_black_dome_gives_the_analytic_half():
    h, w = 64, 128
    image = np.ones((h, w))
    image[: h // 2] = 0.0  # the upper half (latitude > 0, toward the pole +Y) is black
    dome = DomeLuminaire("sky", 100.0, image=image, samples=8192)
    x = np.zeros((3, 3))
    n = np.array([[0, 1.0, 0], [0, -1.0, 0], [1.0, 0, 0]])  # pole up, pole down, horizon
    e = dome.illuminance(x, n)
    np.testing.assert_allclose(e, [0.0, math.pi * 100.0, math.pi * 50.0], rtol=5e-3, atol=0.5)


def test_latlong_orientation():
    # a map with one bright column: longitude +pi/2 looks along local +X (research/usd.md 2.3a)
    h, w = 32, 64
    image = np.zeros((h, w))
    image[:, w // 4] = 1.0  # u = 0.25 + half a texel: longitude pi - 2 pi (0.25) = +pi/2
    v = latlong_lookup(image, np.array([[1.0, 0.0, 0.0], [-1.0, 0, 0], [0, 0, 1.0]]))
    assert v[0] > 0.4 and v[1] == 0 and v[2] == 0


def test_window_in_a_closed_box_gets_the_form_factor_times_the_sky():
    occ, window = _box_with_window()
    lum = 1000.0
    dome = DomeLuminaire("sky", lum, samples=16384)
    x = np.array([[1.0, 1.0, 0.001], [0.5, 1.2, 0.001], [1.6, 0.4, 0.001], [1.0, 1.9, 1.0]])
    n = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, 0, 1.0], [0, -1.0, 0]])
    e = direct_illuminance(x, n, [dome], occ)
    ref = np.array([polygon_illuminance(p, q, window, lum) for p, q in zip(x, n)])
    np.testing.assert_allclose(e, ref, rtol=0.02)
    assert np.mean(np.abs(e / ref - 1)) <= 0.01
    # deterministic
    np.testing.assert_array_equal(e, direct_illuminance(x, n, [dome], occ))


def test_usd_dome_light_with_a_latlong_map(tmp_path):
    import OpenImageIO as oiio
    from pxr import Sdf, Usd, UsdGeom, UsdLux

    from usdgonio.usd import read_lights

    h, w = 32, 64
    img = np.ones((h, w, 3), np.float32)
    img[: h // 2] = 0.0  # the sky's upper half black
    path = tmp_path / "sky.exr"
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(w, h, 3, oiio.FLOAT))
    out.write_image(img)
    out.close()
    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    UsdGeom.SetStageUpAxis(stage, "Y")  # the classic dome's pole is +Y: here the stage's up
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    dome = UsdLux.DomeLight.Define(stage, "/Sky")
    dome.CreateIntensityAttr(2.0)
    dome.CreateExposureAttr(1.0)
    dome.CreateTextureFileAttr(Sdf.AssetPath(str(path)))
    stage.Save()
    lights = read_lights(stage)
    assert len(lights) == 1 and isinstance(lights[0], DomeLuminaire)
    sky = lights[0]
    sky.samples = 4096
    up = np.array([[0.0, 0.0, 1.0]])      # engine Z-up = the stage's +Y = the dark pole
    down = -up
    assert sky.illuminance(np.zeros((1, 3)), up)[0] == pytest.approx(0.0, abs=0.05)
    assert sky.illuminance(np.zeros((1, 3)), down)[0] == pytest.approx(4.0 * math.pi, rel=5e-3)


def test_daylit_room_work_plane_against_the_window_aperture(tmp_path):
    """stages/daylit_room.usda solved for sensors on the 0.85 m work plane (direct light):
    against an independent estimate, the sky luminance integrated over the window's aperture
    (E = sum L(w) cos(theta_s) cos(theta_w) dA / r^2 over 200 x 140 points of the 2 x 1.4 m
    opening), per sensor and for the mean daylight factor, at high quality (measured at 20
    sensors: max 2.7 %, mean -0.14 %; default quality: max 4.1 %, mean -0.17 %)."""
    import csv

    from click.testing import CliRunner

    from usdgonio.cli import cli
    from usdgonio.usd import read_lights

    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    stage_path = root / "stages" / "daylit_room.usda"
    gx, gy = np.meshgrid(np.linspace(0.5, 4.5, 5), np.linspace(0.5, 3.5, 4), indexing="ij")
    x = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.85)])
    sensors = tmp_path / "s.csv"
    sensors.write_text("x,y,z,nx,ny,nz\n" + "".join(f"{a},{b},{c},0,0,1\n" for a, b, c in x))
    out = tmp_path / "e.csv"
    result = CliRunner().invoke(cli, ["solve", str(stage_path), "-o", str(tmp_path / "o.usda"),
                                      "--bounces", "0", "--no-lightmaps", "--sensors",
                                      str(sensors), "--sensors-out", str(out), "--quality", "high",
                                      "-q"])
    assert result.exit_code == 0, result.output
    with open(out) as f:
        e = np.array([float(r["E_direct"]) for r in csv.DictReader(f)])

    from pxr import Usd

    (sky,) = read_lights(Usd.Stage.Open(str(stage_path)))
    u = (np.arange(200) + 0.5) / 200
    v = (np.arange(140) + 0.5) / 140
    wu, wv = np.meshgrid(1.5 + 2.0 * u, 0.9 + 1.4 * v, indexing="ij")
    pw = np.column_stack([wu.ravel(), np.zeros(wu.size), wv.ravel()])
    da = 2.0 * 1.4 / wu.size
    ref = []
    for p in x:
        d = pw - p
        r = np.linalg.norm(d, axis=1)
        w = d / r[:, None]
        ref.append(float(np.sum(sky.luminance(w) * w[:, 2] * np.abs(w[:, 1]) / r ** 2) * da))
    ref = np.array(ref)
    np.testing.assert_allclose(e, ref, rtol=0.03)
    assert abs(e.mean() / ref.mean() - 1) < 0.005


def test_lightmap_lattice_against_the_closed_form():
    """direct_texels (the quadrature on a 0.1 m lattice, interpolated within the chart) on the
    window box's floor, 1 cm texels, one chart, against the window's closed form at 400 texels:
    measured mean 0.64 %, max 7.2 %, bias -0.17 % from 996 exact evaluations for 38 416 texels
    (the quadrature at every texel: 0.76 %, 11 %, -0.48 %)."""
    occ, window = _box_with_window()
    dome = DomeLuminaire("sky", 1000.0, samples=128, depth=4, lattice_m=0.1)
    k = 196
    rows, cols = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    x = np.column_stack([0.02 + 0.01 * cols.ravel(), 0.02 + 0.01 * rows.ravel(),
                         np.full(k * k, 0.001)])
    n = np.tile([0, 0, 1.0], (len(x), 1))
    e, count = dome.direct_texels(x, n, rows.ravel(), cols.ravel(), np.zeros(k * k, int), 0.01,
                                  occ)
    assert count == k * k and dome.receivers < 0.05 * k * k  # few exact evaluations
    pick = np.random.default_rng(0).choice(k * k, 400, replace=False)
    ref = np.array([polygon_illuminance(p, q, window, 1000.0) for p, q in zip(x[pick], n[pick])])
    rel = e[pick] / ref - 1
    assert np.mean(np.abs(rel)) < 0.01 and np.max(np.abs(rel)) < 0.1 and abs(np.mean(rel)) < 0.005
