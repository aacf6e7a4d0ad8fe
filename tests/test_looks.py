"""Lightmaps any DCC picks up (issue 14 §1): the ``gonioLook`` variant set on baked meshes.

``authored`` (default) keeps the user's materials for final renders and the lightmap for the
``preview`` purpose; ``lightmap`` resolves the lightmap material for every purpose, through
plain USD (a variant selection), even where the input binds its own materials directly and
on GeomSubsets. Resolution is checked with UsdShade's own ComputeBoundMaterial, which is what
Blender's importer, usdview and Houdini call."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

import usdgonio  # noqa: F401  (plugin registration first)
from pxr import Sdf, Usd, UsdShade

from usdgonio.cli import cli
from usdgonio.stage import BakeSettings, write_baked_stage
from usdgonio.stage.errors import WritebackError
from usdgonio.stage.writeback import LOOK_VARIANT_SET, LOOKS

from test_solve import iso_file, make_stage, validation_issues  # noqa: E402
from test_stage_writeback import baked  # noqa: E402,F401  (the fixture)

PURPOSES = (UsdShade.Tokens.allPurpose, UsdShade.Tokens.full, UsdShade.Tokens.preview)
FLOOR, SUBSET, BODY = "/World/Geom/Floor", "/World/Geom/Floor/Right", "/World/Geom/Prop0/Body"


def bound(stage, path, purpose):
    mat, _ = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(path)).ComputeBoundMaterial(purpose)
    return mat.GetPath() if mat else None


def lightmap_material(stage, mesh):
    return stage.GetPrimAtPath(mesh).GetRelationship("gonio:lightmap:material").GetTargets()[0]


def test_every_baked_mesh_has_the_look_variant_set_selecting_authored(baked):
    stage = Usd.Stage.Open(str(baked["out"]))
    for mesh in (FLOOR, BODY):
        vset = stage.GetPrimAtPath(mesh).GetVariantSet(LOOK_VARIANT_SET)
        assert vset.GetVariantNames() == sorted(LOOKS)
        assert vset.GetVariantSelection() == "authored"
    # authored: the user's materials for final renders, the lightmap for the preview purpose
    assert bound(stage, FLOOR, UsdShade.Tokens.full) == Sdf.Path("/World/Looks/Grey")
    assert bound(stage, SUBSET, UsdShade.Tokens.allPurpose) == Sdf.Path("/World/Looks/Red")
    assert bound(stage, FLOOR, UsdShade.Tokens.preview) == lightmap_material(stage, FLOOR)


def test_selecting_lightmap_with_plain_usd_binds_it_for_every_purpose(baked):
    stage = Usd.Stage.Open(str(baked["out"]))
    stage.SetEditTarget(stage.GetSessionLayer())   # what a DCC's variant switch does
    for mesh in (FLOOR, BODY):
        stage.GetPrimAtPath(mesh).GetVariantSet(LOOK_VARIANT_SET).SetVariantSelection("lightmap")
    for purpose in PURPOSES:
        # the input's direct binding on the floor and on its subset lose to the look
        assert bound(stage, FLOOR, purpose) == lightmap_material(stage, FLOOR), purpose
        assert bound(stage, SUBSET, purpose) == lightmap_material(stage, FLOOR), purpose
        assert bound(stage, BODY, purpose) == lightmap_material(stage, BODY), purpose
    # and back: the user's look returns
    stage.GetPrimAtPath(FLOOR).GetVariantSet(LOOK_VARIANT_SET).SetVariantSelection("authored")
    assert bound(stage, SUBSET, UsdShade.Tokens.full) == Sdf.Path("/World/Looks/Red")


def test_write_with_the_lightmap_look_selects_it_in_the_root(baked, tmp_path):
    out = baked["out_dir"] / "scene.lightmap.usda"
    write_baked_stage(baked["src"], out, baked["bakes"], BakeSettings(texel_size=0.05),
                      look="lightmap")
    root = Sdf.Layer.FindOrOpen(str(out))
    spec = root.GetPrimAtPath(FLOOR)
    assert spec.variantSelections[LOOK_VARIANT_SET] == "lightmap"
    stage = Usd.Stage.Open(str(out))
    for purpose in PURPOSES:
        assert bound(stage, SUBSET, purpose) == lightmap_material(stage, FLOOR)
    assert validation_issues(stage) == []
    # muting the preview layer drops the look (the data stay)
    stage.MuteLayer(str(out.with_name("scene.lightmap.gonio_preview.usda")))
    assert bound(stage, FLOOR, UsdShade.Tokens.allPurpose) == Sdf.Path("/World/Looks/Grey")
    with pytest.raises(WritebackError, match="preview layer"):
        write_baked_stage(baked["src"], tmp_path / "x.usda", baked["bakes"], preview=False,
                          look="lightmap")


def test_solve_look_lightmap(tmp_path):
    ies = iso_file(tmp_path)
    stage_path = make_stage(tmp_path / "s.usda", size=2.0, light=(ies, (0, 0, 1.0)))
    out = tmp_path / "o.usda"
    res = CliRunner().invoke(cli, ["solve", str(stage_path), "-o", str(out), "--look", "lightmap",
                                   "--quality", "draft", "--texel-size", "0.1", "--bounces", "0",
                                   "-q"], catch_exceptions=False)
    assert res.exit_code == 0, res.stderr
    stage = Usd.Stage.Open(str(out))
    floor = stage.GetPrimAtPath("/World/Floor")
    assert floor.GetVariantSet(LOOK_VARIANT_SET).GetVariantSelection() == "lightmap"
    for purpose in PURPOSES:
        assert bound(stage, "/World/Floor", purpose) == lightmap_material(stage, "/World/Floor")
    assert validation_issues(stage) == []
    res = CliRunner().invoke(cli, ["solve", str(stage_path), "-o", str(out), "--look", "lightmap",
                                   "--no-preview-layer"], catch_exceptions=False)
    assert res.exit_code == 2 and "--no-preview-layer" in res.stderr
