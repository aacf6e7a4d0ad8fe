"""Lighting reports (issue 14 §3): ``solve --sensors`` records its sensors in the baked stage,
``usdgonio report`` reads everything from there; the statistics against analytic truth, the
requirement check, and the page as a real browser (headless Chromium) shows it."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
from click.testing import CliRunner

import usdgonio  # noqa: F401  (plugin registration first)
from pxr import Usd

from usdgonio.cli import cli
from usdgonio.report_html import (CHROMIUM_FLAGS, GridResult, find_chromium, grid_stats,
                                  parse_requirement, render_html)

from test_solve import ISO_CD, analytic, iso_file, make_stage, write_sensors  # noqa: E402

HEIGHT = 1.5
XS = np.linspace(-0.75, 0.75, 4)
YS = np.linspace(-0.5, 0.5, 3)


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """An isotropic 1000 cd point 1.5 m over a floor, a 4 x 3 sensor lattice on the floor."""
    tmp = tmp_path_factory.mktemp("report")
    ies = iso_file(tmp)
    stage = make_stage(tmp / "s.usda", size=3.0, light=(ies, (0.2, 0.1, HEIGHT)))
    pts = np.array([(x, y, 0.0) for y in YS for x in XS])
    sensors = write_sensors(tmp / "desk.csv", pts, (0, 0, 1))
    out = tmp / "out" / "room.usda"
    html_path = tmp / "out" / "room.html"
    res = run("solve", stage, "-o", out, "--sensors", sensors, "--sensors-out", tmp / "E.csv",
              "--quality", "draft", "--texel-size", "0.1", "--bounces", "0", "-q",
              "--report-html", html_path, "--require", "100:0.5")
    assert res.exit_code == 0, res.stderr
    truth = analytic(pts, np.array([0.2, 0.1, HEIGHT]), np.array([0, 0, 1.0]),
                     lambda g: np.full_like(g, ISO_CD))
    return dict(tmp=tmp, out=out, html=html_path, truth=truth, stdout=res.stdout, points=pts)


def test_csv_sensors_are_recorded_in_the_stage(solved):
    stage = Usd.Stage.Open(str(solved["out"]))
    prim = stage.GetPrimAtPath("/World/GonioLightmaps/Sensors/desk")
    assert prim.GetTypeName() == "GonioSensorGrid"
    values = np.asarray(prim.GetAttribute("gonio:sensor:illuminance").Get())
    np.testing.assert_allclose(values, solved["truth"], rtol=1e-5)
    csv = np.loadtxt(solved["tmp"] / "E.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(values, csv[:, -1], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(prim.GetAttribute("points").Get()), solved["points"],
                               atol=1e-6)
    settings = stage.GetPrimAtPath("/World/GonioLightmaps/BakeSettings")
    assert settings.GetAttribute("gonio:bake:solveSeconds").Get() > 0
    assert settings.GetAttribute("gonio:bake:stopReason").Get() == "direct light only"


def test_statistics_against_analytic_truth(solved):
    t = solved["truth"]
    s = grid_stats(t)
    assert s["em"] == pytest.approx(t.mean()) and s["u0"] == pytest.approx(t.min() / t.mean())
    assert s["ud"] == pytest.approx(t.min() / t.max())
    # the report run by solve printed the grid's numbers and the verdict
    line = next(ln for ln in solved["stdout"].splitlines() if "Sensors/desk" in ln)
    assert f"Em {t.mean():.4g} lx" in line and f"Emin {t.min():.4g}" in line
    assert line.endswith("PASS") == (t.mean() >= 100 and t.min() / t.mean() >= 0.5)


def test_report_command_reads_the_stage_and_checks_requirements(solved):
    t = solved["truth"]
    out = solved["tmp"] / "reports" / "r.html"
    just_below = f"{t.mean() * 0.999:.6g}:{t.min() / t.mean() * 0.999:.6g}"
    just_above = f"desk={t.mean() * 1.001:.6g}:0.1"
    res = run("report", solved["out"], "-o", out, "--require", just_below)
    assert res.exit_code == 0, res.stderr
    assert res.stdout.splitlines()[0].endswith("PASS")
    page = out.read_text()
    assert f"{t.mean():.4g}" in page and f"{t.min() / t.mean():.3g}" in page
    assert "data:image/png;base64," in page and "/Lights/L" in page
    res = run("report", solved["out"], "-o", out, "--require", just_below, "--require",
              just_above)
    assert res.stdout.splitlines()[0].endswith("FAIL")
    assert "badge fail" in out.read_text()


def test_report_errors_are_one_line(solved, tmp_path):
    for args, needle in ((["--require", "500"], "Em:U0"), (["--require", "500:1.5"], "U0"),
                         (["--require", "nogrid=500:0.6"], "no sensor grid")):
        res = run("report", solved["out"], "-o", tmp_path / "r.html", *args)
        assert res.exit_code == 2 and needle in res.stderr, res.stderr
        assert len(res.stderr.splitlines()) == 1
    plain = make_stage(tmp_path / "plain.usda", size=1.0)
    res = run("report", plain, "-o", tmp_path / "r.html")
    assert res.exit_code == 2 and "GonioBakeSettings" in res.stderr
    assert not (tmp_path / "r.html").exists()
    assert run("report", solved["out"], "-o", tmp_path / "r.txt").exit_code == 2


def test_parse_requirement():
    r = parse_requirement("/Room/Grid=500:0.6")
    assert (r.em, r.u0, r.grid) == (500.0, 0.6, "/Room/Grid")
    assert parse_requirement("300:0.4").grid is None


def test_scattered_and_single_point_grids_render():
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.random(30) * 4, rng.random(30) * 3, np.full(30, 0.8)])
    wall = np.column_stack([np.zeros(6), np.linspace(0, 2, 6), np.linspace(0.5, 2, 6)])
    grids = [GridResult("/A/Scattered", pts, np.tile([0, 0, 1.0], (30, 1)), pts[:, 0] * 100,
                        pts[:, 0] * 90, pts[:, 0] * 10),
             GridResult("/A/Wall", wall, np.tile([1.0, 0, 0], (6, 1)), np.arange(6.0) + 1,
                        np.arange(6.0), np.ones(6)),
             GridResult("/A/One", pts[:1], np.array([[0, 0, 1.0]]), np.array([250.0]),
                        np.array([250.0]), np.zeros(1))]
    page = render_html({"stage": "x.usda", "settings": {}, "grids": grids, "lights": []})
    assert page.count("data:image/png;base64,") == 3 and "/A/Wall" in page


@pytest.mark.skipif(find_chromium() is None,
                    reason="Chromium not on PATH (Debian: apt-get install chromium): the report "
                           "is not looked at in a real browser")
def test_report_in_headless_chromium(solved, tmp_path):
    """The page loads in Chromium and the plot decodes and shows its false colours (a
    screenshot); the PDF prints."""
    import OpenImageIO as oiio

    exe = find_chromium()
    shot = tmp_path / "shot.png"
    profile = tmp_path / "profile"
    profile.mkdir()
    subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--hide-scrollbars",
                    "--window-size=1100,1600", f"--screenshot={shot}", solved["html"].as_uri()],
                   check=True, timeout=120, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    img = oiio.ImageBuf(str(shot)).get_pixels(oiio.FLOAT)[..., :3]
    assert img.shape[:2] == (1600, 1100)
    saturation = img.max(axis=2) - img.min(axis=2)
    assert np.mean(saturation > 0.4) > 0.02, "no false-colour plot visible"
    pdf = tmp_path / "r.pdf"
    res = run("report", solved["out"], "-o", pdf)
    assert res.exit_code == 0, res.stderr
    assert pdf.read_bytes()[:5] == b"%PDF-"
    shutil.rmtree(profile, ignore_errors=True)
