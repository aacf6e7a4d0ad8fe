"""EULUMDAT reader: the corpus, each Isym rule, lexical variants and bad inputs."""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest

from radiosity.gonio import BilinearModel
from usdgonio.errors import PhotometryError
from usdgonio.photometry import Photometry
from usdgonio.photometry.ldt import ISYM_SYMMETRY, read_ldt, stored_plane_indices

from helpers import photometry_files  # noqa: E402

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "ldt"

# The synthetic Isym 3 luminaire of fixtures/ldt/make_fixtures.py.
SYN_FLUX_LM, SYN_FACTOR = 2000.0, 1.5
SYN_SCALE = SYN_FLUX_LM / 1000.0 * SYN_FACTOR


def syn_cd_per_klm(c_deg: float, gamma_deg: float) -> float:
    """The synthetic luminaire's stored value at a stored plane C (in 270..360, 0..90)."""
    if gamma_deg == 0:
        return 110.0
    if gamma_deg >= 120:
        return 0.0
    return 0.5 * (100.0 + c_deg / 3.0 + (90.0 - gamma_deg))


def direction(c_deg, gamma_deg) -> np.ndarray:
    """Light-frame unit vector of Type C angles (BRIEF §1: nadir -Z, C0 +X, C90 +Y)."""
    c, g = np.radians(c_deg), np.radians(gamma_deg)
    return np.stack(np.broadcast_arrays(np.sin(g) * np.cos(c), np.sin(g) * np.sin(c),
                                        -np.cos(g)), axis=-1)


def intensity(p: Photometry, c_deg, gamma_deg) -> np.ndarray:
    """Absolute intensity [cd] of the table at Type C angles."""
    return BilinearModel(p.table)(direction(c_deg, gamma_deg))


def keyword(p: Photometry, name: str) -> str:
    return dict(p.keywords)[name]


def corpus_ldt(corpus_dir: Path, name: str) -> Photometry:
    return read_ldt(corpus_dir / "ldt" / name)


# ------------------------------------------------------------------------------------ corpus
def test_corpus_file_matches_manifest(ldt_entry):
    p = read_ldt(ldt_entry["path"])
    assert p.format == "EULUMDAT" and p.photometric_type == "C"
    assert p.flux_lm == pytest.approx(ldt_entry["flux_computed_lm"], rel=1e-3)
    assert p.candela_max == pytest.approx(ldt_entry["candela_max"], rel=1e-5, abs=1e-3)
    assert p.symmetry == ISYM_SYMMETRY[ldt_entry["isym"]]
    assert keyword(p, "Isym") == str(ldt_entry["isym"])
    assert keyword(p, "Mc") == str(ldt_entry["n_horiz"])
    assert len(p.vertical_deg) == ldt_entry["n_vert"]
    assert len(p.horizontal_deg) == ldt_entry["n_stored_planes"]
    assert p.values.shape == (ldt_entry["n_stored_planes"], ldt_entry["n_vert"])
    first, last = (float(x) for x in ldt_entry["stored_c_range"].split(".."))
    assert (p.horizontal_deg[0], p.horizontal_deg[-1]) == pytest.approx((first, last))
    assert len(p.lamp_sets) == len(ldt_entry["lamp_sets"])
    for lamp, expected in zip(p.lamp_sets, ldt_entry["lamp_sets"]):
        assert lamp.flux_lm == pytest.approx(expected["flux_lm"])
        assert lamp.n_lamps == pytest.approx(expected["n_lamps"])
    assert p.rated_lumens == pytest.approx(ldt_entry["lumens"])
    assert p.multiplier == pytest.approx(ldt_entry["multiplier"])
    assert p.scale == pytest.approx(ldt_entry["lumens"] / 1000.0 * ldt_entry["multiplier"])
    assert p.values.max() * p.scale == pytest.approx(p.candela_max)
    assert np.all(np.isfinite(p.table.candela)) and p.table.candela.min() >= 0
    assert keyword(p, "LORL_percent") == f"{ldt_entry['lorl_percent']:g}"


def test_corpus_worst_flux_deviation(manifest, corpus_dir):
    """All LDT files together: the worst relative flux deviation from the manifest (printed)."""
    deviations = {}
    for entry in manifest["files"]:
        if entry["format"] == "LDT":
            p = read_ldt(corpus_dir / entry["file"])
            deviations[entry["file"]] = p.flux_lm / entry["flux_computed_lm"] - 1.0
    worst = max(deviations, key=lambda k: abs(deviations[k]))
    print(f"\nworst LDT flux deviation: {deviations[worst]:+.2e} ({worst})")
    assert len(deviations) == 18
    assert abs(deviations[worst]) < 1e-4   # the manifest is rounded to 0.01 lm


def test_lor_matches_header_lorl(ldt_entry):
    """Integral of the cd/klm table / 10 = LOR [%], close to line 23 for every corpus file."""
    p = read_ldt(ldt_entry["path"])
    lor_percent = p.flux_lm / (p.rated_lumens * p.multiplier) * 100.0
    assert lor_percent == pytest.approx(ldt_entry["lorl_percent"], abs=0.6)
    assert not any("LORL" in w for w in p.warnings)


# ------------------------------------------------------------------------------ Isym rules
@pytest.mark.parametrize("isym,mc,expected", [
    (0, 8, list(range(8))),
    (1, 144, [0]),
    (2, 24, list(range(13))),
    (3, 24, [18, 19, 20, 21, 22, 23, 0, 1, 2, 3, 4, 5, 6]),
    (4, 24, list(range(7))),
    (3, 4, [3, 0, 1]),
])
def test_stored_plane_indices(isym, mc, expected):
    assert stored_plane_indices(isym, mc) == expected


def test_isym3_synthetic_is_read_from_c270():
    p = read_ldt(FIXTURES / "isym3_asymmetric.ldt")
    assert p.symmetry == "bilateral 90-270"
    assert list(p.horizontal_deg) == [270, 285, 300, 315, 330, 345, 0, 15, 30, 45, 60, 75, 90]
    assert p.scale == pytest.approx(SYN_SCALE)
    # A direction at C = 300 gives the stored C300 value, not the one of C120 (= stored C60).
    assert intensity(p, 300, 30) == pytest.approx(SYN_SCALE * syn_cd_per_klm(300, 30))
    assert intensity(p, 300, 30) == pytest.approx(390.0)
    assert intensity(p, 120, 30) == pytest.approx(SYN_SCALE * syn_cd_per_klm(60, 30))
    # mirror about the C90-C270 plane: C' = 180 - C
    for c in (240.0, 255.0, 195.0, 135.0, 165.0):
        mirror = (180.0 - c) % 360.0
        for g in (30.0, 60.0, 90.0):
            assert intensity(p, c, g) == pytest.approx(SYN_SCALE * syn_cd_per_klm(mirror, g))
    # the stored table itself, plane by plane
    for angle, row in zip(p.horizontal_deg, p.values):
        assert list(row) == pytest.approx([syn_cd_per_klm(angle, g) for g in p.vertical_deg])
    # +Y is C90 and -Y is C270: the two sides of the road luminaire are not swapped
    assert intensity(p, 90, 60) == pytest.approx(SYN_SCALE * syn_cd_per_klm(90, 60))
    assert intensity(p, 270, 60) == pytest.approx(SYN_SCALE * syn_cd_per_klm(270, 60))
    assert intensity(p, 270, 60) > 1.3 * intensity(p, 90, 60)
    assert p.warnings == []


@pytest.mark.parametrize("path", photometry_files(["ldt/isym3_90_270.ldt"],
                                                  ["ldt/eulumdatpy_sample6_TRILUX.ldt"]))
def test_isym3_file_is_read_from_c270(path):
    p = read_ldt(path)
    assert p.symmetry == "bilateral 90-270"
    assert p.horizontal_deg[0] == 270 and p.horizontal_deg[-1] == 90
    stored = {float(c): row * p.scale for c, row in zip(p.horizontal_deg, p.values)}
    g = p.vertical_deg
    assert intensity(p, 300, g) == pytest.approx(stored[300.0])
    assert intensity(p, 240, g) == pytest.approx(stored[300.0])   # 180 - 240 = -60 = 300
    assert intensity(p, 120, g) == pytest.approx(stored[60.0])
    # the file is asymmetric enough for the C300/C120 confusion to matter
    assert np.max(np.abs(stored[300.0] - stored[60.0])) > 0.05 * p.candela_max


@pytest.mark.parametrize("path", photometry_files(["ldt/isym4_quadrant.ldt"],
                                                  ["ldt/eulumdatpy_sample10_Waldmann.ldt"]))
def test_isym4_quadrant(path):
    p = read_ldt(path)
    assert p.symmetry == "quadrant" and keyword(p, "Mc") == "24"
    assert list(p.horizontal_deg) == [0, 15, 30, 45, 60, 75, 90]
    g = p.vertical_deg
    c30 = p.values[2] * p.scale
    for c in (30, 150, 210, 330):
        assert intensity(p, c, g) == pytest.approx(c30)
    assert intensity(p, 90, g) == pytest.approx(intensity(p, 270, g))
    assert p.table.plane_deg.size == 25


def test_isym2_bilateral_0_180(corpus_dir):
    p = corpus_ldt(corpus_dir, "luxpy_erco_33499000_1xqt32_230w.ldt")
    assert p.symmetry == "bilateral 0-180"
    assert p.horizontal_deg[0] == 0 and p.horizontal_deg[-1] == 180
    g = p.vertical_deg
    stored = {float(c): row * p.scale for c, row in zip(p.horizontal_deg, p.values)}
    assert intensity(p, 30, g) == pytest.approx(stored[30.0])
    assert intensity(p, 330, g) == pytest.approx(stored[30.0])
    assert intensity(p, 195, g) == pytest.approx(stored[165.0])
    # an uplight: nothing below the horizon
    assert np.all(p.values[:, p.vertical_deg < 90] == 0)


def test_isym1_lists_144_planes_stores_one(corpus_dir):
    p = corpus_ldt(corpus_dir, "TX045251.LDT")
    assert p.symmetry == "rotational"
    assert keyword(p, "Mc") == "144" and keyword(p, "Dc") == "2.5"
    assert p.horizontal_deg.shape == (1,) and p.values.shape == (1, 73)
    g = p.vertical_deg
    for c in (0.0, 37.0, 181.0, 299.0):
        assert intensity(p, c, g) == pytest.approx(p.values[0] * p.scale)


def test_isym1_single_plane_dc_zero_negative_lamps(corpus_dir):
    p = corpus_ldt(corpus_dir, "eulumdatpy_sample5_ERCO.ldt")
    assert p.symmetry == "rotational"
    assert keyword(p, "Mc") == "1" and keyword(p, "Dc") == "0"
    assert p.horizontal_deg.shape == (1,)
    assert p.lamp_sets[0].n_lamps == -1          # absolute photometry convention: recorded
    assert p.rated_lumens == pytest.approx(611.9) and not p.absolute
    assert any("negative number of lamps" in w for w in p.warnings)
    assert keyword(p, "company") == "ERCO GmbH"   # BOM stripped


@pytest.mark.parametrize("path", photometry_files(["ldt/isym0_none.ldt"],
                                                  ["ldt/rzb_basic_ball_311012_002.ldt"]))
def test_isym0_full_circle(path):
    p = read_ldt(path)
    assert p.symmetry == "none"
    assert list(p.horizontal_deg) == list(np.arange(0.0, 360.0, 15.0))
    assert list(p.table.plane_deg) == list(np.arange(0.0, 361.0, 15.0))
    g = p.vertical_deg
    for k in (0, 5, 17):
        assert intensity(p, 15.0 * k, g) == pytest.approx(p.values[k] * p.scale)


@pytest.mark.parametrize("name,set1_lm,set2_lm", [
    ("eulumdatpy_sample1_Tulux.ldt", 1983.0, 2643.0),
    ("Philips_BDP100_TownGuide_two_lamp_sets.ldt", 9408.0, 10080.0),
])
def test_multiple_lamp_sets_scale_by_set_1(corpus_dir, name, set1_lm, set2_lm):
    p = corpus_ldt(corpus_dir, name)
    assert [s.flux_lm for s in p.lamp_sets] == [set1_lm, set2_lm]
    assert p.rated_lumens == set1_lm
    assert p.scale == pytest.approx(set1_lm / 1000.0 * p.multiplier)
    lorl = float(keyword(p, "LORL_percent"))
    assert p.flux_lm / set1_lm * 100 == pytest.approx(lorl, abs=0.6)
    assert [v for k, v in p.keywords if k == "lamp_type"] == [s.lamp_type for s in p.lamp_sets]


@pytest.mark.parametrize("name,zero_field", [
    ("9137350.ldt", "Dg"),
    ("PAV_I_71xy-1-072_36T5_840_FO_0.200A1_AA_PCO_NZ.ldt", "Dg"),
    ("eulumdatpy_sample9_Philips.ldt", "Dg"),
    ("Philips_BDP100_TownGuide_two_lamp_sets.ldt", "Dg"),
])
def test_non_equidistant_grids_read_from_lists(corpus_dir, name, zero_field):
    p = corpus_ldt(corpus_dir, name)
    assert keyword(p, zero_field) == "0"
    steps = np.diff(p.vertical_deg)
    assert np.all(steps > 0)
    assert steps.max() > steps.min() + 1e-9      # really non-equidistant
    assert not any("declared step" in w for w in p.warnings)


def test_gamma_range_not_to_180(corpus_dir):
    p = corpus_ldt(corpus_dir, "Philips_BDP100_TownGuide_two_lamp_sets.ldt")
    assert p.vertical_deg[-1] == pytest.approx(140.0)
    assert intensity(p, 0.0, 160.0) == 0.0      # outside the measured range: dark


def test_header_fields_synthetic():
    p = read_ldt(FIXTURES / "isym3_asymmetric.ldt")
    # luminous area length, width, max height [m] (LDT length = IES width, as ERCO converts)
    assert p.opening_m == pytest.approx((0.500, 0.150, 0.012))
    assert p.input_watts == pytest.approx(25.5)
    assert p.rated_lumens == SYN_FLUX_LM and p.multiplier == SYN_FACTOR
    kw = dict(p.keywords)
    assert kw["company"] == "Synthetic Photometry Lab"
    assert kw["luminaire_name"] == "Asymmetric road test luminaire"
    assert kw["luminaire_number"] == "SYN-3"
    assert kw["report_number"] == "TEST-001"
    assert kw["date_user"] == "2025-01-01 usdgonio"
    assert kw["lamp_type"] == "LED module"
    assert kw["DFF_percent"] == "95" and kw["tilt_deg"] == "0"
    assert p.lamp_sets[0].color == "4000 K" and p.lamp_sets[0].cri == "80"
    assert p.flux_lm / (p.rated_lumens * p.multiplier) == pytest.approx(0.711, rel=1e-3)


# ---------------------------------------------------------------------------- lexical forms
@pytest.mark.parametrize("name", ["isym3_cr_only.ldt", "isym3_bom_crlf.ldt",
                                  "isym3_decimal_comma.ldt", "isym3_packed.ldt"])
def test_lexical_variants_read_the_same(name):
    ref = read_ldt(FIXTURES / "isym3_asymmetric.ldt")
    p = read_ldt(FIXTURES / name)
    np.testing.assert_array_equal(p.values, ref.values)
    np.testing.assert_array_equal(p.horizontal_deg, ref.horizontal_deg)
    np.testing.assert_array_equal(p.vertical_deg, ref.vertical_deg)
    np.testing.assert_allclose(p.table.candela, ref.table.candela)
    assert p.scale == ref.scale and p.opening_m == ref.opening_m
    company = dict(p.keywords)["company"]
    assert company.startswith("Synthetic") and "\ufeff" not in company


def test_latin1_header_text_kept():
    p = read_ldt(FIXTURES / "isym3_cr_only.ldt")
    assert dict(p.keywords)["company"] == "Synthetic Lichttechnik \u00b0 GmbH"


def test_several_values_per_line_and_leftover_warned():
    p = read_ldt(FIXTURES / "isym3_packed.ldt")
    assert any("leftover" in w for w in p.warnings)


def test_extra_values_on_last_intensity_line_warned(tmp_path):
    lines = (FIXTURES / "isym3_asymmetric.ldt").read_text().splitlines()
    lines[-1] += " 7 8"
    path = tmp_path / "extra.ldt"
    path.write_text("\n".join(lines) + "\n")
    p = read_ldt(path)
    assert any("2 value(s) after the last intensity" in w for w in p.warnings)


@pytest.mark.parametrize("src", photometry_files(["ldt/isym2_non_equidistant_to_140.ldt"],
                                                 ["ldt/TX045251.LDT"]))
@pytest.mark.parametrize("transform", ["cr", "crlf_bom", "decimal_comma", "trailing_blank"])
def test_file_lexical_variants(tmp_path, transform, src):
    ref = read_ldt(src)
    text = src.read_bytes().decode("ascii").replace("\r\n", "\n")
    if transform == "cr":
        data = text.replace("\n", "\r").encode()
    elif transform == "crlf_bom":
        data = b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode()
    elif transform == "decimal_comma":
        data = "\n".join(line.replace(".", ",") if line.strip().replace(".", "").isdigit()
                         else line for line in text.split("\n")).encode()
        assert data.count(b",") > 100
    else:
        data = (text.rstrip("\n") + "\x1a\n\n   \n\x1a").encode()
    path = tmp_path / f"TX_{transform}.ldt"
    path.write_bytes(data)
    p = read_ldt(path)
    np.testing.assert_array_equal(p.values, ref.values)
    assert p.flux_lm == pytest.approx(ref.flux_lm)
    assert p.warnings == ref.warnings


# ---------------------------------------------------------------------------------- bad input
BAD = [
    ("bad_truncated.ldt", 93, "truncated"),
    ("bad_nan.ldt", 79, "not a finite number"),
    ("bad_inf.ldt", 79, "not a finite number"),
    ("bad_negative.ldt", 82, "negative intensity"),
    ("bad_c_not_increasing.ldt", 48, "C angles not increasing"),
    ("bad_mc_absurd.ldt", 4, "Mc = 1000000000"),
    ("bad_isym7.ldt", 3, "Isym"),
    ("bad_non_numeric_ng.ldt", 6, "expected a number"),
    ("bad_gamma_range.ldt", 71, "outside [0, 180]"),
    ("bad_lamp_flux_zero.ldt", 29, "must be positive"),
    ("bad_isym3_mc_not_div4.ldt", 4, "divisible by 4"),
    ("bad_empty.ldt", 1, "empty file"),
    ("bad_garbage.ldt", 1, "binary data"),
    ("bad_garbage_text.ldt", 6, "truncated"),
]


@pytest.mark.parametrize("name,line,phrase", BAD, ids=[b[0] for b in BAD])
def test_bad_input_names_file_line_and_problem(name, line, phrase):
    with pytest.raises(PhotometryError) as info:
        read_ldt(FIXTURES / name)
    err = info.value
    assert type(err) is PhotometryError
    assert name in str(err)
    assert f":{line}:" in str(err)
    assert phrase in str(err)
    assert err.line == line


def _synthetic_lines() -> list[str]:
    return (FIXTURES / "isym3_asymmetric.ldt").read_text().splitlines()


@pytest.mark.parametrize("line,value,phrase", [
    (4, "1000000000", "Mc = 1000000000"),
    (6, "1000000000", "Ng = 1000000000"),
    (26, "1000000000", "1000000000 lamp sets"),
    (4, "1e300", "absurdly large"),
])
def test_absurd_counts_fail_fast(tmp_path, line, value, phrase):
    lines = _synthetic_lines()
    lines[line - 1] = value
    path = tmp_path / "absurd.ldt"
    path.write_text("\n".join(lines) + "\n")
    start = time.perf_counter()
    with pytest.raises(PhotometryError, match=re.escape(phrase)) as info:
        read_ldt(path)
    assert time.perf_counter() - start < 1.0
    assert f":{line}:" in str(info.value)


def test_absurd_mc_fixture_fails_fast():
    start = time.perf_counter()
    with pytest.raises(PhotometryError):
        read_ldt(FIXTURES / "bad_mc_absurd.ldt")
    assert time.perf_counter() - start < 1.0


@pytest.mark.parametrize("line,value,phrase", [
    (2, "9", "Ityp"),
    (2, "1.5", "whole number"),
    (3, "2.5", "Isym"),
    (5, "abc", "Dc"),
    (6, "1", "at least 2"),
    (24, "0", "conversion factor"),
    (24, "", "conversion factor"),
    (26, "0", "at least 1"),
    (29, "-2000", "must be positive"),
    (29, "", "total luminous flux"),
    (70, "25", "gamma angles not increasing"),
    (43, "-15", "outside [0, 360]"),
    (49, "91", "instead of 90"),        # Isym 3 stores C270 ... C90
])
def test_header_validation(tmp_path, line, value, phrase):
    lines = _synthetic_lines()
    lines[line - 1] = value
    path = tmp_path / "edited.ldt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PhotometryError, match=re.escape(phrase)) as info:
        read_ldt(path)
    assert f"edited.ldt:{line}:" in str(info.value)


def test_blank_line_inside_intensity_table(tmp_path):
    lines = _synthetic_lines()
    lines.insert(80, "")
    path = tmp_path / "blank.ldt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PhotometryError, match="blank line") as info:
        read_ldt(path)
    assert ":81:" in str(info.value)


def test_missing_file():
    with pytest.raises(PhotometryError, match="cannot read file"):
        read_ldt(FIXTURES / "does_not_exist.ldt")


@pytest.mark.parametrize("path", photometry_files(["ldt/isym1_rotational.ldt"],
                                                  ["ldt/TX045251.LDT"]))
def test_read_photometry_dispatches_ldt(path):
    from usdgonio.photometry import read_photometry

    p = read_photometry(path)
    assert p.format == "EULUMDAT"
