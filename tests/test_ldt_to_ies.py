"""Measured light for every renderer (issue 14 §2): a EULUMDAT luminaire added or imported gets
an IES LM-63-2002 translation next to the output layer, written by the project's own writer,
and ``shaping:ies:file`` points at it; the translation reads back as the same table."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

import usdgonio  # noqa: F401  (plugin registration first)
from pxr import Sdf, Usd, UsdGeom, UsdLux

from radiosity.gonio import BilinearModel
from usdgonio.cli import cli
from usdgonio.photometry import read_photometry
from usdgonio.photometry.ies import read_ies
from usdgonio.photometry.ies_write import photometry_to_ies, write_ies
from usdgonio.usd import open_stage

from helpers import GENERATED_PHOTOMETRY, fibonacci_sphere  # noqa: E402
from test_light_author import make_stage, the_light, validation_issues  # noqa: E402

GENERATED_LDT = sorted((GENERATED_PHOTOMETRY / "ldt").glob("*.ldt"))
GENERATED_IES = sorted((GENERATED_PHOTOMETRY / "ies").glob("*.ies"))


def assert_same_distribution(a, b, rtol=1e-3):
    """Same intensity everywhere within ``rtol`` of each value (0.1 %), same flux and peak."""
    dirs = np.concatenate([fibonacci_sphere(4000), a.table.node_directions().reshape(-1, 3)])
    ia, ib = BilinearModel(a.table)(dirs), BilinearModel(b.table)(dirs)
    np.testing.assert_allclose(ib, ia, rtol=rtol, atol=1e-9 * a.candela_max)
    assert b.flux_lm == pytest.approx(a.flux_lm, rel=rtol)
    assert b.candela_max == pytest.approx(a.candela_max, rel=rtol)


@pytest.mark.parametrize("ldt", GENERATED_LDT, ids=[p.name for p in GENERATED_LDT])
def test_generated_ldt_round_trip(tmp_path, ldt):
    p = read_photometry(ldt)
    ies = read_ies(write_ies(tmp_path / "t.ies", photometry_to_ies(p)))
    assert ies.version == "LM-63-2002" and ies.symmetry == p.symmetry
    standard = p.vertical_deg[-1] in (90.0, 180.0)
    # LM-63 knows gamma ranges ending at 90 or 180 only: others read the same, with a note
    assert ies.warnings == ([] if standard else [w for w in ies.warnings
                                                 if "not a standard LM-63 range" in w])
    assert len(ies.warnings) == (0 if standard else 1)
    np.testing.assert_allclose(ies.table.plane_deg, p.table.plane_deg)
    np.testing.assert_allclose(ies.table.polar_deg, p.table.polar_deg)
    np.testing.assert_allclose(ies.table.candela, p.table.candela, rtol=1e-6, atol=1e-9)
    assert_same_distribution(p, ies, rtol=1e-6)
    assert ies.rated_lumens == pytest.approx(p.rated_lumens)
    assert {"TEST", "TESTLAB", "ISSUEDATE", "MANUFAC"} <= {k for k, _ in ies.keywords}


def test_real_ldt_round_trip(tmp_path, ldt_entry):
    """Every measured EULUMDAT file of the corpus (an extra: skips without the corpus)."""
    p = read_photometry(ldt_entry["path"])
    ies = read_ies(write_ies(tmp_path / "t.ies", photometry_to_ies(p)))
    assert_same_distribution(p, ies)


@pytest.mark.parametrize("src", GENERATED_IES, ids=[p.name for p in GENERATED_IES])
def test_ies_rewritten_as_2002_reads_the_same(tmp_path, src):
    """Every edition, type and TILT form rewritten as LM-63-2002 (factors folded)."""
    p = read_photometry(src)
    again = read_ies(write_ies(tmp_path / "t.ies", photometry_to_ies(p)))
    assert again.photometric_type == p.photometric_type and again.symmetry == p.symmetry
    np.testing.assert_allclose(again.table.candela, p.table.candela, rtol=1e-6, atol=1e-9)
    assert (again.tilt is None) == (p.tilt is None)
    assert again.opening_m == pytest.approx(p.opening_m, rel=1e-6)


def test_light_add_points_shaping_at_the_translation(tmp_path):
    ldt = GENERATED_PHOTOMETRY / "ldt" / "isym3_90_270.ldt"
    base = make_stage(tmp_path / "base.usda")
    out = tmp_path / "lit" / "out.usda"
    res = CliRunner().invoke(cli, ["light", "add", str(base), "--photometry", str(ldt), "-o",
                                   str(out), "--prim", "/World/L", "--position", "0", "0", "2"],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.stderr
    assert "shaping" not in res.stderr
    translation = out.parent / "isym3_90_270.ldt.ies"
    stage = open_stage(out)
    prim = stage.GetPrimAtPath("/World/L")
    shaping = UsdLux.ShapingAPI(prim)
    asset = shaping.GetShapingIesFileAttr().Get()
    assert asset.path == "./isym3_90_270.ldt.ies"
    assert asset.resolvedPath == str(translation.resolve())
    assert shaping.GetShapingIesNormalizeAttr().Get() is False
    assert prim.GetAttribute("gonio:format").Get() == "eulumdat"   # the solver's data: the LDT
    assert_same_distribution(read_photometry(ldt), read_ies(translation), rtol=1e-6)
    # the solver reads the same luminaire as before
    assert the_light(out).metadata["flux_lm"] == pytest.approx(read_photometry(ldt).flux_lm,
                                                               rel=1e-12)
    assert validation_issues(stage) == []
    first = translation.read_bytes()
    CliRunner().invoke(cli, ["light", "add", str(base), "--photometry", str(ldt), "-o",
                             str(out), "--prim", "/World/L"], catch_exceptions=False)
    assert translation.read_bytes() == first                     # deterministic


def test_light_import_translates_an_ldt_shaping_file(tmp_path):
    ldt = GENERATED_PHOTOMETRY / "ldt" / "isym4_quadrant.ldt"
    base = tmp_path / "base.usda"
    stage = Usd.Stage.CreateNew(str(base))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    light = UsdLux.SphereLight.Define(stage, "/World/Spot")
    UsdLux.ShapingAPI.Apply(light.GetPrim()).CreateShapingIesFileAttr(Sdf.AssetPath(str(ldt)))
    stage.Save()
    out = tmp_path / "imported" / "out.usda"
    res = CliRunner().invoke(cli, ["light", "import", str(base), "-o", str(out)],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.stderr
    composed = open_stage(out)
    prim = composed.GetPrimAtPath("/World/Spot")
    asset = UsdLux.ShapingAPI(prim).GetShapingIesFileAttr().Get()
    assert asset.resolvedPath == str((out.parent / "isym4_quadrant.ldt.ies").resolve())
    assert prim.GetAttribute("gonio:file").Get().resolvedPath == str(ldt.resolve())
    assert_same_distribution(read_photometry(ldt), read_ies(asset.resolvedPath), rtol=1e-6)
