"""``usdgonio light add / import / list``, and the example stages in stages/lights/."""

from __future__ import annotations

import hashlib
import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import usdgonio  # noqa: F401
from pxr import Usd, UsdLux, UsdValidation

from usdgonio.cli import cli
from usdgonio.photometry import read_photometry
from usdgonio.usd import open_stage, read_lights

ROOT = Path(__file__).resolve().parents[1]
PHOTOMETRY = ROOT / "stages" / "photometry"
LIGHTS = ROOT / "stages" / "lights"
ASA = PHOTOMETRY / "ASA_15M_R2.ies"
BEGA = PHOTOMETRY / "arnoldusd_profile_BEGA_50804K3.ies"


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def assert_one_line_error(result, *needles):
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = [ln for ln in result.stderr.splitlines() if not ln.startswith("usdgonio: warning: ")]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("usdgonio: error: ")
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture()
def room(tmp_path) -> Path:
    """A copy of the example room with the bundled photometry beside it."""
    shutil.copytree(PHOTOMETRY, tmp_path / "photometry")
    (tmp_path / "lights").mkdir()
    shutil.copy(LIGHTS / "room.usda", tmp_path / "lights" / "room.usda")
    return tmp_path / "lights" / "room.usda"


def validation_issues(stage) -> list[str]:
    ctx = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    return [f"{e.GetValidator().GetMetadata().name}: {e.GetMessage()}"
            for e in ctx.Validate(stage) if not e.HasNoError()]


def lights_of(path: Path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_lights(open_stage(path), **kw)


# ------------------------------------------------------------------------------------ add
def test_add_writes_a_new_layer_over_the_input(room):
    before = sha(room)
    out = room.with_name("lit.usda")
    ies = room.parent.parent / "photometry" / "ASA_15M_R2.ies"
    result = run("light", "add", room, "--photometry", ies, "--position", 0, 0, 2.9,
                 "--aim", 1, 0, 0, "--model", "bilinear", "-o", out)
    assert result.exit_code == 0, result.output
    assert "/World/Lights/ASA_15M_R2" in result.stdout
    assert sha(room) == before
    text = out.read_text()
    assert "@./room.usda@" in text and "@../photometry/ASA_15M_R2.ies@" in text
    (light,) = lights_of(out)
    np.testing.assert_allclose(light.position, [0, 0, 2.9])
    want = np.array([1.0, 0.0, -2.9]) / np.hypot(1.0, 2.9)
    np.testing.assert_allclose(light.rotation @ [0, 0, -1], want, atol=1e-12)
    assert validation_issues(open_stage(out)) == []


def test_add_in_place_is_explicit(room):
    ies = room.parent.parent / "photometry" / "ASA_15M_R2.ies"
    result = run("light", "add", room, "--photometry", ies, "--model", "bilinear")
    assert_one_line_error(result, "-o OUT", "--in-place")
    result = run("light", "add", room, "--photometry", ies, "--model", "bilinear", "--in-place")
    assert result.exit_code == 0, result.output
    assert "GonioLightAPI" in room.read_text()
    assert sorted(p.name for p in room.parent.iterdir()) == ["room.usda"]


@pytest.mark.parametrize("args, needles", [
    (["--photometry", "{tmp}/none.ies"], ["none.ies", "no such"]),
    (["--photometry", "{bad_ies}"], ["bad.ies"]),
    (["--photometry", "{asa}", "--prim", "/World/Geom/Floor"],
     ["/World/Geom/Floor", "not a UsdLux light"]),
    (["--photometry", "{asa}", "--aim", "0", "0", "0", "--rotate", "0", "0", "0"],
     ["exclude"]),
    (["--photometry", "{asa}", "--prim", "not a path"], ["not an absolute prim path"]),
])
def test_add_errors_are_one_line(room, tmp_path, args, needles):
    bad = tmp_path / "bad.ies"
    bad.write_text("IESNA:LM-63-2002\nTILT=NONE\n1 -1 1 3\n")
    subst = {"tmp": str(tmp_path), "bad_ies": str(bad), "asa": str(ASA)}
    args = [a.format(**subst) for a in args]
    out = tmp_path / "out.usda"
    result = run("light", "add", room, *args, "--model", "bilinear", "-o", out)
    assert_one_line_error(result, *needles)
    assert not out.exists()


def test_stage_errors_are_one_line(tmp_path):
    junk = tmp_path / "junk.usda"
    junk.write_text("this is not usda\n")
    assert_one_line_error(run("light", "list", junk), "junk.usda", "cannot open stage")
    assert_one_line_error(run("light", "list", tmp_path / "nope.usda"), "nope.usda", "no such")
    assert_one_line_error(run("light", "add", junk, "--photometry", ASA, "-o",
                              tmp_path / "o.usda"), "junk.usda")
    good = tmp_path / "good.usda"
    good_stage = Usd.Stage.CreateNew(str(good))
    good_stage.GetRootLayer().Save()
    assert_one_line_error(run("light", "add", good, "--photometry", ASA, "-o", good),
                          "overwrite the input")
    assert_one_line_error(run("light", "add", good, "--photometry", ASA, "-o",
                              tmp_path / "o.txt"), "not a USD file name")


# ---------------------------------------------------------------------------- import/list
def test_import_then_list(tmp_path):
    shutil.copytree(PHOTOMETRY, tmp_path / "photometry")
    shutil.copytree(LIGHTS, tmp_path / "lights")
    src = tmp_path / "lights" / "plain_ies.usda"
    out = tmp_path / "lights" / "imported.usda"
    result = run("light", "import", src, "--model", "bilinear", "-o", out)
    assert result.exit_code == 0, result.output
    assert "1 light(s) imported" in result.stdout
    stage = open_stage(out)
    prim = stage.GetPrimAtPath("/World/Lights/Downlight")
    assert "GonioLightAPI" in prim.GetAppliedSchemas()
    assert prim.GetAttribute("gonio:file").Get().path == "../photometry/ASA_15M_R2.ies"
    result = run("light", "list", out, "--json")
    assert result.exit_code == 0, result.output
    rows = {row["prim"]: row for row in json.loads(result.stdout)}
    p = read_photometry(ASA)
    down = rows["/World/Lights/Downlight"]
    assert down["kind"] == "gonio"
    assert down["flux_lm"] == pytest.approx(p.flux_lm)
    assert down["candela_max"] == pytest.approx(p.candela_max)
    assert down["position_m"] == pytest.approx([-1.5, 0, 2.9])
    assert down["aim"] == pytest.approx([0, 0, -1])
    assert rows["/World/Lights/Panel"]["kind"] == "rect"
    text = run("light", "list", out).stdout
    assert text.splitlines()[0].split()[:3] == ["prim", "kind", "file"]
    assert "/World/Lights/Downlight" in text


def test_import_reports_missing_files(tmp_path):
    shutil.copy(LIGHTS / "plain_ies.usda", tmp_path / "plain_ies.usda")
    shutil.copy(LIGHTS / "room.usda", tmp_path / "room.usda")  # photometry not copied
    result = run("light", "import", tmp_path / "plain_ies.usda", "-o", tmp_path / "o.usda")
    assert_one_line_error(result, "/World/Lights/Downlight", "not found")
    assert not (tmp_path / "o.usda").exists()


# ------------------------------------------------------------------------- example stages
EXAMPLES = ["room_asa.usda", "room_asa_bega.usda", "office_bega.usda",
            "plain_ies_imported.usda"]


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_stages_validate_and_read(name):
    stage = open_stage(LIGHTS / name)
    assert validation_issues(stage) == []
    lights = lights_of(LIGHTS / name, model="bilinear")
    gonio = [x for x in lights if x.metadata["kind"] == "gonio"]
    assert gonio
    for light in gonio:
        prim = stage.GetPrimAtPath(light.name)
        assert prim.HasAPI(UsdLux.ShapingAPI)
        assert prim.GetAttribute("gonio:file").Get().resolvedPath  # relative paths resolve


def test_example_office_is_centimetres_y_up():
    (light,) = lights_of(LIGHTS / "office_bega.usda", model="bilinear")
    np.testing.assert_allclose(light.position, [0, 0, 2.8], atol=1e-9)
    np.testing.assert_allclose(light.rotation @ [0, 0, -1], [0, 0, -1], atol=1e-12)
    assert light.metadata["flux_lm"] == pytest.approx(read_photometry(BEGA).flux_lm)
