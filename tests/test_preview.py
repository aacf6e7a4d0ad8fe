"""``usdgonio preview``: the false-colour ray cast shows the illuminance the stage holds."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio

import usdgonio  # noqa: F401
from pxr import Gf, UsdGeom

from test_solve import analytic, assert_one_line_error, iso_file, make_stage, run, sha

LIGHT = np.array([0.3, -0.2, 1.2])


def _solved(tmp_path, camera=True):
    ies = iso_file(tmp_path)

    def cam(stage):  # straight down over the floor, 2 m up, 36 x 36 mm aperture, f = 18 mm
        c = UsdGeom.Camera.Define(stage, "/World/Cam")
        c.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 2.0))
        c.CreateFocalLengthAttr(18.0)
        c.CreateHorizontalApertureAttr(36.0)
        c.CreateVerticalApertureAttr(36.0)
    stage_path = make_stage(tmp_path / "s.usda", size=4.0, light=(ies, tuple(LIGHT)),
                            extra=cam if camera else None)
    out = tmp_path / "o.usda"
    res = run("solve", stage_path, "-o", out, "--texel-size", "0.05", "--quality", "draft", "-q",
              "--bounces", "0")
    assert res.exit_code == 0, res.stderr
    return out


def test_preview_pixels_show_the_lightmap_illuminance(tmp_path):
    from usdgonio.preview import render_preview

    out = _solved(tmp_path)
    png = tmp_path / "view.png"
    before = sha(out)
    info = render_preview(out, png, width=64)
    assert info["camera"] == "/World/Cam" and (info["width"], info["height"]) == (64, 64)
    assert sha(out) == before
    # the camera looks straight down from 2 m with a 90-degree field: pixel (r, c) sees the
    # floor at x = 2 (2 (c + .5)/64 - 1), y = -2 (2 (r + .5)/64 - 1)
    t = (np.arange(64) + 0.5) / 64 * 2 - 1
    X, Y = np.meshgrid(2.0 * t, -2.0 * t)
    pts = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    ref = analytic(pts, LIGHT, np.array([0, 0, 1.0]), lambda g: np.full_like(g, 1000.0))
    got = info["values"].ravel()
    assert np.isfinite(got).all()
    assert np.median(np.abs(got / ref - 1)) < 0.01
    img = oiio.ImageBuf(str(png))
    assert not img.has_error and img.spec().width > 64  # picture + legend


def test_preview_automatic_camera_and_cli(tmp_path):
    out = _solved(tmp_path, camera=False)
    png = tmp_path / "auto.png"
    res = run("preview", out, "-o", png, "--width", "80")
    assert res.exit_code == 0, res.stderr
    assert "camera automatic" in res.stdout and png.stat().st_size > 1000


def test_preview_errors(tmp_path):
    out = _solved(tmp_path)
    assert_one_line_error(run("preview", out, "-o", tmp_path / "v.png", "--camera", "/Nope"),
                          "/Nope", "camera")
    assert_one_line_error(run("preview", out, "-o", tmp_path / "v.jpg"), "PNG")
    assert_one_line_error(run("preview", tmp_path / "missing.usda", "-o", tmp_path / "v.png"),
                          "missing.usda")
