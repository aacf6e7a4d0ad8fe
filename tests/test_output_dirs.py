"""Every output path creates its folders the way ``-o`` does (issue 14 §4), and only once the
inputs are known to be good: a failed run leaves no empty folder behind."""

from __future__ import annotations

import json

from click.testing import CliRunner

import usdgonio  # noqa: F401  (plugin registration first)
from usdgonio.cli import cli

from test_solve import iso_file, make_stage, write_sensors  # noqa: E402


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_solve_report_and_sensors_out_in_fresh_folders(tmp_path):
    ies = iso_file(tmp_path)
    stage = make_stage(tmp_path / "s.usda", size=2.0, light=(ies, (0, 0, 1.0)))
    sensors = write_sensors(tmp_path / "s.csv", [[0.0, 0.0, 0.0]], (0, 0, 1))
    out = tmp_path / "out" / "a.usda"
    report = tmp_path / "out" / "reports" / "report.json"
    results = tmp_path / "csv" / "deep" / "E.csv"
    res = run("solve", stage, "-o", out, "--report", report, "--sensors", sensors,
              "--sensors-out", results, "--quality", "draft", "--texel-size", "0.1",
              "--bounces", "0", "-q")
    assert res.exit_code == 0, res.stderr
    assert out.is_file() and results.is_file()
    assert json.loads(report.read_text())["lights"] == 1
    png = tmp_path / "pictures" / "view.png"
    res = run("preview", out, "-o", png, "--width", "32")
    assert res.exit_code == 0, res.stderr
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_failed_solve_creates_no_folder(tmp_path):
    res = run("solve", tmp_path / "missing.usda", "-o", tmp_path / "out" / "a.usda",
              "--report", tmp_path / "rep" / "r.json")
    assert res.exit_code == 2
    assert not (tmp_path / "out").exists() and not (tmp_path / "rep").exists()


def test_output_below_a_file_is_a_one_line_error(tmp_path):
    ies = iso_file(tmp_path)
    stage = make_stage(tmp_path / "s.usda", size=2.0, light=(ies, (0, 0, 1.0)))
    (tmp_path / "plain").write_text("a file, not a folder")
    res = run("solve", stage, "-o", tmp_path / "o.usda", "--report",
              tmp_path / "plain" / "r.json", "--bounces", "0")
    assert res.exit_code == 2
    assert res.stderr.startswith("usdgonio: error: ") and len(res.stderr.splitlines()) == 1
    assert "plain" in res.stderr


def test_light_add_and_photometry_outputs_in_fresh_folders(tmp_path):
    ies = iso_file(tmp_path)
    stage = make_stage(tmp_path / "s.usda", size=2.0)
    lit = tmp_path / "lit" / "s.lit.usda"
    res = run("light", "add", stage, "--photometry", ies, "-o", lit, "--position", 0, 0, 1,
              "--model", "bilinear")
    assert res.exit_code == 0, res.stderr
    assert lit.is_file()
    # the light's file is referenced relative to the new layer's folder
    assert "@../iso.ies@" in lit.read_text()
    res = run("photometry", "plot", ies, "-o", tmp_path / "plots" / "iso.png", "--model",
              "bilinear")
    assert res.exit_code == 0, res.stderr
    assert (tmp_path / "plots" / "iso.png").is_file()
    dirs = tmp_path / "d.csv"
    dirs.write_text("dx,dy,dz\n0,0,-1\n")
    res = run("photometry", "sample", ies, "--directions", dirs, "-o",
              tmp_path / "samples" / "cd.csv", "--model", "bilinear")
    assert res.exit_code == 0, res.stderr
    assert (tmp_path / "samples" / "cd.csv").read_text().splitlines()[1] == "0,0,-1,1000"
