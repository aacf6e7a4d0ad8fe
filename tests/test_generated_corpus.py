"""The readers against the generated corpus of tests/data/photometry (tests/photometry_corpus.py):
every IES edition, TILT form, photometric type and symmetry, every EULUMDAT Isym, checked
against the analytic distributions the files sample (exact flux, intensity in any direction)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from radiosity.gonio import BilinearModel
from usdgonio.photometry import read_photometry

import photometry_corpus as gen  # noqa: E402

MANIFEST = json.loads((gen.ROOT / "manifest.json").read_text(encoding="utf-8"))
ENTRIES = MANIFEST["files"]
IES = [e for e in ENTRIES if e["format"] == "IES"]
LDT = [e for e in ENTRIES if e["format"] == "LDT"]
#: stored values are written with 7 significant digits
RTOL = 1e-6


def _ids(entries):
    return [e["file"].split("/")[-1] for e in entries]


def sphere_directions(n: int = 6000, seed: int = 3) -> np.ndarray:
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_committed_corpus_is_what_the_generator_writes():
    files = gen.corpus_files()
    on_disk = sorted(p.relative_to(gen.ROOT).as_posix() for p in gen.ROOT.rglob("*")
                     if p.is_file())
    assert on_disk == sorted(files)
    for rel, data in files.items():
        assert (gen.ROOT / rel).read_bytes() == data, rel


def test_corpus_covers_every_variant():
    assert {e["version"] for e in IES} == {"LM-63-1986", "LM-63-1991", "LM-63-1995",
                                          "LM-63-2002", "LM-63-2019"}
    assert {e["tilt"] for e in IES} >= {"NONE", "INCLUDE", "c_1995.tilt"}
    assert {e["type"] for e in IES} == {"A", "B", "C"}
    assert {e["symmetry"] for e in IES if e["type"] == "C"} == set(gen.SHAPES)
    assert {e["symmetry"] for e in IES if e["type"] != "C"} == {"lateral", "none"}
    assert {e["units"] for e in IES} == {"feet", "meters"}
    assert {e["isym"] for e in LDT} == {0, 1, 2, 3, 4}


@pytest.mark.parametrize("entry", ENTRIES, ids=_ids(ENTRIES))
def test_file_matches_its_analytic_distribution(entry):
    p = read_photometry(gen.ROOT / entry["file"])
    assert len(p.warnings) == len(entry["warns"]), p.warnings
    for needle, text in zip(entry["warns"], p.warnings):
        assert needle in text
    assert p.photometric_type == entry["type"] and p.symmetry == entry["symmetry"]
    assert p.scale == pytest.approx(entry["scale"], rel=1e-12)
    if entry["rated_lumens"] is None:
        assert p.absolute
    else:
        assert p.rated_lumens == pytest.approx(entry["rated_lumens"])
    # exact: the distribution is piecewise linear with its kinks on the grid
    assert p.flux_lm == pytest.approx(entry["flux_lm"], rel=RTOL)
    assert p.candela_max == pytest.approx(entry["candela_max"], rel=RTOL)
    d = sphere_directions()
    got = BilinearModel(p.table)(d)
    np.testing.assert_allclose(got, gen.intensity(entry, d), rtol=RTOL, atol=1e-9)


@pytest.mark.parametrize("entry", IES, ids=_ids(IES))
def test_ies_header_fields(entry):
    p = read_photometry(gen.ROOT / entry["file"])
    assert p.format == "IES" and p.version == entry["version"]
    assert p.values.shape == (entry["n_horiz"], entry["n_vert"])
    assert p.multiplier == pytest.approx(entry["multiplier"])
    assert p.ballast_factor == pytest.approx(entry["ballast_factor"])
    assert p.opening_m == pytest.approx(entry["opening_m"], rel=1e-6)
    if entry["tilt"] == "NONE":
        assert p.tilt is None and p.tilt_factor(45.0) == 1.0
    else:
        assert p.tilt.source == ("INCLUDE" if entry["tilt"] == "INCLUDE"
                                 else str(gen.ROOT / "ies" / entry["tilt"]))
        np.testing.assert_allclose(p.tilt.angles_deg, gen.TILT.angles_deg)
        assert p.tilt_factor(45.0) == pytest.approx((0.97 + 0.93) / 2)


@pytest.mark.parametrize("entry", LDT, ids=_ids(LDT))
def test_ldt_stored_planes(entry):
    p = read_photometry(gen.ROOT / entry["file"])
    assert p.format == "EULUMDAT"
    assert dict(p.keywords)["Isym"] == str(entry["isym"])
    assert dict(p.keywords)["Mc"] == str(entry["mc"])
    assert p.values.shape == (entry["n_stored_planes"], entry["n_vert"])
    assert [p.horizontal_deg[0], p.horizontal_deg[-1]] == entry["stored_c_range"]
    assert p.flux_lm / p.rated_lumens == pytest.approx(gen.LOR, abs=1e-3)
    lorl = 100 * p.flux_lm / (p.rated_lumens * p.multiplier)
    assert float(dict(p.keywords)["LORL_percent"]) == pytest.approx(lorl, abs=0.05)


@pytest.mark.parametrize("c,mirror", [(240.0, 300.0), (120.0, 60.0), (195.0, 345.0)])
def test_isym3_mirrors_about_c90_c270(c, mirror):
    """C' = 180 - C (never a 90 degree shift): the generated Isym 3 file at C and its image."""
    entry = next(e for e in LDT if e["isym"] == 3)
    model = BilinearModel(read_photometry(gen.ROOT / entry["file"]).table)
    g = np.radians(np.arange(5.0, 176.0, 10.0))

    def at(c_deg):
        a = np.radians(c_deg)
        return model(np.stack([np.sin(g) * np.cos(a), np.sin(g) * np.sin(a), -np.cos(g)], -1))
    np.testing.assert_allclose(at(c), at(mirror), rtol=1e-12)
    assert not np.allclose(at(c), at(c - 90.0))


def test_same_luminaire_in_both_formats():
    """The Isym 2 EULUMDAT file and the LM-63-2002 file of the same distribution agree."""
    ies = read_photometry(gen.ROOT / "ies" / "c_2002_pair_0_180.ies")
    ldt = read_photometry(gen.ROOT / "ldt" / "isym2_pair_0_180.ldt")
    assert ies.symmetry == ldt.symmetry == "bilateral 0-180"
    np.testing.assert_allclose(ies.table.plane_deg, ldt.table.plane_deg)
    np.testing.assert_allclose(ies.table.candela, ldt.table.candela, rtol=2 * RTOL)
    assert ies.flux_lm == pytest.approx(ldt.flux_lm, rel=2 * RTOL)


# ------------------------------------------- EULUMDAT header forms (the measured corpus has them too)
def _ldt(name):
    return read_photometry(gen.ROOT / "ldt" / name)


def test_ldt_single_plane_dc_zero_negative_lamps():
    p = _ldt("isym1_mc1_negative_lamps.ldt")
    kw = dict(p.keywords)
    assert p.symmetry == "rotational" and kw["Mc"] == "1" and kw["Dc"] == "0"
    assert p.lamp_sets[0].n_lamps == -1 and not p.absolute   # recorded, still scaled by set 1
    assert p.scale == pytest.approx(p.lamp_sets[0].flux_lm / 1000.0)


def test_ldt_two_lamp_sets_scale_by_set_1():
    p = _ldt("isym4_two_lamp_sets.ldt")
    assert [s.flux_lm for s in p.lamp_sets][1] == 2500.0
    assert p.rated_lumens == p.lamp_sets[0].flux_lm
    assert p.scale == pytest.approx(p.lamp_sets[0].flux_lm / 1000.0 * p.multiplier)
    assert [v for k, v in p.keywords if k == "lamp_type"] == ["LED module 1", "LED module 2"]


def test_ldt_non_equidistant_gammas_to_140_degrees():
    p = _ldt("isym2_non_equidistant_to_140.ldt")
    assert dict(p.keywords)["Dg"] == "0"
    steps = np.diff(p.vertical_deg)
    assert steps.min() == 5.0 and steps.max() == 20.0
    assert p.vertical_deg[-1] == 140.0
    down = np.array([[0.0, 0.0, 1.0]])                  # gamma 180: outside the measured range
    assert BilinearModel(p.table)(down)[0] == 0.0


def test_ies_1986_label_is_free_text():
    p = read_photometry(gen.ROOT / "ies" / "c_1986_rotational.ies")
    assert p.version == "LM-63-1986"
    assert [k for k, _ in p.keywords] == [""] and p.keywords[0][1].startswith("Synthetic")
    # the 1986 ballast-lamp photometric factor (record 2) multiplies: 2.0 x 1.0 x 0.8
    assert p.scale == pytest.approx(1.6)
