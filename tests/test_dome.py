"""Dome lights (radiosity/dome.py): uniform and lat-long skies, occluded by the scene."""

import math
import sys

import numpy as np
import pytest

from radiosity.analytic import polygon_illuminance
from radiosity.direct import direct_illuminance
from radiosity.dome import DomeLuminaire, Portal, latlong_lookup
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


@pytest.mark.parametrize("portal, quality, rtol, mean_tol", [
    (True, "default", 2e-3, 5e-4), (False, "high", 0.03, 0.005)])
def test_daylit_room_work_plane_against_the_window_aperture(tmp_path, portal, quality, rtol,
                                                            mean_tol):
    """stages/daylit_room.usda solved for sensors on the 0.85 m work plane (direct light):
    against an independent estimate, the sky luminance integrated over the window's aperture
    (E = sum L(w) cos(theta_s) cos(theta_w) dA / r^2 over 200 x 140 points of the 2 x 1.4 m
    opening), per sensor and for the mean daylight factor. Through the window's portal at the
    default quality (measured at 20 sensors against a 400 x 280 rule,
    ``bench/dome/daylit_room.py``: max 0.010 %, mean 0.003 %); with the portal relationship
    emptied (the hemisphere quadrature) at high quality (max 2.4 %, mean +0.07 %)."""
    import csv

    from click.testing import CliRunner

    from usdgonio.cli import cli
    from usdgonio.usd import read_lights

    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    stage_path = root / "stages" / "daylit_room.usda"
    sys.path.insert(0, str(root / "stages"))
    from make_stages import window_illuminance, without_portals

    solved = stage_path if portal else without_portals(stage_path, tmp_path / "no_portal.usda")
    gx, gy = np.meshgrid(np.linspace(0.5, 4.5, 5), np.linspace(0.5, 3.5, 4), indexing="ij")
    x = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.85)])
    sensors = tmp_path / "s.csv"
    sensors.write_text("x,y,z,nx,ny,nz\n" + "".join(f"{a},{b},{c},0,0,1\n" for a, b, c in x))
    out = tmp_path / "e.csv"
    result = CliRunner().invoke(cli, ["solve", str(solved), "-o", str(tmp_path / "o.usda"),
                                      "--bounces", "0", "--no-lightmaps", "--sensors",
                                      str(sensors), "--sensors-out", str(out), "--quality", quality,
                                      "-q"])
    assert result.exit_code == 0, result.output
    with open(out) as f:
        e = np.array([float(r["E_direct"]) for r in csv.DictReader(f)])

    from pxr import Usd

    (sky,) = read_lights(Usd.Stage.Open(str(stage_path)))
    ref = window_illuminance(sky, x, 200, 140)
    np.testing.assert_allclose(e, ref, rtol=rtol)
    assert abs(e.mean() / ref.mean() - 1) < mean_tol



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


# ----------------------------------------------------------------------------------- portals
def _ceiling_portal(c=(1.0, 1.0), a=0.25):
    """A portal over ``2a x 2a`` at ``c`` in the window box's ceiling plane, sky side +z."""
    return Portal.from_corners("portal", (c[0], c[1], 2.0), (2 * a, 0, 0), (0, 2 * a, 0),
                               (0, 0, 1))


#: Receivers in the window box: floor, a wall seeing the window at grazing angles, 1 cm under
#: the window and 1 mm under the ceiling 1 cm beside the window's rim.
_X = np.array([[1.0, 1.0, 0.001], [0.5, 1.2, 0.001], [1.6, 0.4, 0.001], [1.0, 1.9, 1.0],
               [1.0, 1.0, 1.99], [0.74, 1.0, 1.999]])
_N = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, 0, 1.0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, 1.0]])


def _gradient_sky():
    """A lat-long map brightening smoothly toward its +Y pole (the engine's +x here)."""
    h, w = 64, 128
    lat = math.pi / 2 - (np.arange(h) + 0.5) * math.pi / h
    lon = math.pi - (np.arange(w) + 0.5) * 2 * math.pi / w
    return (1.0 + 2.0 * np.sin(lat))[:, None] * (1.2 + 0.3 * np.cos(lon))[None, :]


def test_portal_matching_the_window_gives_the_form_factor_with_few_rays():
    """A window in a closed box and a portal matching it: the analytic form factor of the
    opening x the sky luminance (uniform sky: measured within 3e-16; a smooth lat-long sky
    against a 600 x 600 midpoint rule over the opening) with 19 times fewer rays than the
    hemisphere quadrature (measured: 813 against 15 694 for these six receivers, two of them
    about 1 cm from the opening; the hemisphere within 4.4 %)."""
    occ, window = _box_with_window()
    ref = np.array([polygon_illuminance(p, q, window, 1000.0) for p, q in zip(_X, _N)])
    hemi = DomeLuminaire("sky", 1000.0, samples=128, depth=4)
    e_hemi = direct_illuminance(_X, _N, [hemi], occ)
    dome = DomeLuminaire("sky", 1000.0, portals=(_ceiling_portal(),), target=1e-3)
    e = direct_illuminance(_X, _N, [dome], occ)
    np.testing.assert_allclose(e, ref, rtol=1e-9)
    assert dome.rays * 15 < hemi.rays
    assert np.abs(e_hemi / ref - 1).max() > 100 * np.abs(e / ref - 1).max()
    assert dome.portal_open == {"portal": 1.0}
    # a textured sky: against a fine midpoint rule over the opening
    rot = np.array([[0, 1.0, 0], [1.0, 0, 0], [0, 0, -1.0]])  # light-local +Y = world +x
    sky = DomeLuminaire("sky", 10.0, rotation=rot, image=_gradient_sky(),
                        portals=(_ceiling_portal(),), target=1e-3)
    e = direct_illuminance(_X, _N, [sky], occ)
    m = 600
    g = (np.arange(m) + 0.5) / m
    pw = np.column_stack([0.75 + 0.5 * np.repeat(g, m), 0.75 + 0.5 * np.tile(g, m),
                          np.full(m * m, 2.0)])
    brute = []
    for p, q in zip(_X, _N):
        d = pw - p
        r = np.linalg.norm(d, axis=1)
        w = d / r[:, None]
        brute.append(np.sum(sky.luminance(w) * np.maximum(0, w @ q) * w[:, 2] / r ** 2)
                     * 0.25 / m ** 2)
    far = np.array([True, True, True, True, False, False])  # the rule is coarse 1 cm away
    np.testing.assert_allclose(e[far], np.array(brute)[far], rtol=1e-3)  # the target
    np.testing.assert_allclose(e[~far], np.array(brute)[~far], rtol=0.02)


def test_portals_that_do_not_match_their_opening():
    """Light passes where a portal and an opening overlap, and only there: a portal over the
    solid ceiling lets nothing through (open share 0); one half over the window gives the
    analytic form factor of the overlap, one twice the window's size the window's (the opening's
    rim found by the penumbra rule, 16 x 16 cells refined 4 x 4 on the shadow edge: measured
    within 1.5 % and 4.0 %; open shares 1/2 and 1/4). A receiver outside, on the sky side of
    the portal, keeps the hemisphere quadrature (an unoccluded plane: pi L)."""
    occ, window = _box_with_window()
    wall = DomeLuminaire("sky", 1000.0, portals=(_ceiling_portal((0.4, 0.4), 0.2),))
    assert not direct_illuminance(_X, _N, [wall], occ).any()
    assert wall.portal_open["portal"] == 0.0
    half = DomeLuminaire("sky", 1000.0, portals=(_ceiling_portal((1.25, 1.0)),))
    overlap = np.array([(1.0, 0.75, 2.0), (1.25, 0.75, 2.0), (1.25, 1.25, 2.0), (1.0, 1.25, 2.0)])
    ref = np.array([polygon_illuminance(p, q, overlap, 1000.0) for p, q in zip(_X, _N)])
    np.testing.assert_allclose(direct_illuminance(_X, _N, [half], occ), ref, rtol=0.02)
    assert half.portal_open["portal"] == pytest.approx(0.5)
    big = DomeLuminaire("sky", 1000.0, portals=(_ceiling_portal(a=0.5),))
    ref = np.array([polygon_illuminance(p, q, window, 1000.0) for p, q in zip(_X[:5], _N[:5])])
    np.testing.assert_allclose(direct_illuminance(_X[:5], _N[:5], [big], occ), ref, rtol=0.05)
    assert big.portal_open["portal"] == pytest.approx(0.25)
    roof = direct_illuminance(np.array([[1.0, 1.0, 2.5]]), np.array([[0, 0, 1.0]]), [big], occ)
    assert roof[0] == pytest.approx(math.pi * 1000.0, rel=1e-12)


def test_usd_portals_are_read_with_their_transform(tmp_path):
    """PortalLight width x height in its local XY plane, under its transform (a cm, Y-up
    stage), transmitting along its local -Z; a PortalLight no dome names is ignored (warned);
    guideRadius is kept as a display hint only."""
    import warnings

    from pxr import Gf, Usd, UsdGeom, UsdLux

    from usdgonio.usd import read_lights
    from usdgonio.usd.stage import LightError

    stage = Usd.Stage.CreateNew(str(tmp_path / "p.usda"))
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    dome = UsdLux.DomeLight.Define(stage, "/Sky")
    dome.CreateGuideRadiusAttr(5000.0)
    portal = UsdLux.PortalLight.Define(stage, "/Window")
    portal.CreateWidthAttr(200.0)
    portal.CreateHeightAttr(140.0)
    UsdGeom.Xformable(portal).AddTranslateOp().Set(Gf.Vec3d(250, 160, 0))  # a +Z-facing wall
    UsdGeom.Xformable(portal).AddScaleOp().Set(Gf.Vec3f(0.5, 1.0, 1.0))
    dome.CreatePortalsRel().AddTarget(portal.GetPath())
    UsdLux.PortalLight.Define(stage, "/Stray")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        (sky,) = read_lights(stage)
    assert [str(w.message) for w in caught] == [
        "/Stray: a PortalLight that no DomeLight's portals names; ignored"]
    (p,) = sky.portals
    # engine: metres, Z-up ((x, y, z) -> (x, -z, y)); local +Z (the sky side) = stage +Z = -y
    np.testing.assert_allclose(p.centre, [2.5, 0.0, 1.6], atol=1e-12)
    np.testing.assert_allclose(p.u, [1.0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(p.v, [0, 0, 1.4], atol=1e-7)
    np.testing.assert_allclose(p.z, [0, -1.0, 0], atol=1e-12)
    assert sky.metadata["guide_radius"] == 5000.0 and sky.metadata["portals"] == ["/Window"]
    portal.GetWidthAttr().Set(0.0)
    with pytest.raises(LightError, match="/Window: inputs:width must be"):
        read_lights(stage)


def test_overlapping_portals_are_found_and_named():
    """A duplicated portal and one on each face of a 20 cm thick wall overlap (a receiver
    counts their light twice); two windows side by side on one wall, or on two walls meeting
    at a corner, do not - once the wall between them stops the rays that would pass from one
    window's inner face out through its neighbour. The summary names the overlap."""
    from radiosity.dome import overlapping_portals

    def window(name, x, y, along_x=True, z=(0, -1.0, 0)):
        u = (1.0, 0, 0) if along_x else (0, 1.0, 0)
        return Portal.from_corners(name, (x, y, 1.5), u, (0, 0, 1.0), z)

    outer, twin, inner, beside = (window("outer", 1.0, 0.0), window("twin", 1.0, 0.0),
                                  window("inner", 1.0, 0.2), window("beside", 2.5, 0.0))
    corner = window("corner", 4.0, 1.5, along_x=False, z=(1.0, 0, 0))
    # the wall's reveal between the two windows: a face at x = 1.5 across its thickness
    reveal = Occluders(np.array([[1.5, 0, 1.0], [1.5, 0.2, 1.0], [1.5, 0.2, 2.0], [1.5, 0, 2.0]]),
                       np.array([[0, 1, 2], [0, 2, 3]]))

    assert overlapping_portals([outer, beside, corner]) == {}
    assert ("inner", "beside") in overlapping_portals([inner, beside])  # the wall unseen
    found = overlapping_portals([outer, twin, inner, beside], reveal)
    assert set(found) == {("outer", "twin"), ("outer", "inner"), ("twin", "inner")}
    assert found[("outer", "twin")] == pytest.approx(1.0)
    assert 0.5 < found[("outer", "inner")] <= 1.0

    dome = DomeLuminaire("sky", 1000.0, portals=(outer, inner))
    dome.direct(np.array([[1.0, 2.0, 1.0]]), np.array([[0, -1.0, 0]]), reveal)
    assert "outer and inner overlap" in dome.describe()
