"""IES LM-63 reader: the corpus against its manifest, symmetry, geometry, scale, TILT, lexical
quirks and bad input (research/photometry.md §0-§7)."""

from __future__ import annotations

import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from radiosity.gonio import BilinearModel
from usdgonio.errors import PhotometryError
from usdgonio.photometry import read_photometry
from usdgonio.photometry.ies import read_ies, read_tilt

from helpers import photometry_files  # noqa: E402

FEET = 0.3048


# ----------------------------------------------------------------------------------- helpers

def type_c_dirs(c_deg, v_deg) -> np.ndarray:
    """Light-frame directions of Type C angles (C plane, gamma from nadir -Z), broadcast."""
    c, v = np.broadcast_arrays(np.radians(c_deg), np.radians(v_deg))
    return np.stack([np.sin(v) * np.cos(c), np.sin(v) * np.sin(c), -np.cos(v)], axis=-1)


def type_b_dirs(h_deg, v_deg) -> np.ndarray:
    """Type B: d = (cos H sin V, sin H, -cos H cos V)."""
    h, v = np.broadcast_arrays(np.radians(h_deg), np.radians(v_deg))
    return np.stack([np.cos(h) * np.sin(v), np.sin(h), -np.cos(h) * np.cos(v)], axis=-1)


def type_a_dirs(h_deg, v_deg) -> np.ndarray:
    """Type A: d = (sin V, cos V sin H, -cos V cos H)."""
    h, v = np.broadcast_arrays(np.radians(h_deg), np.radians(v_deg))
    return np.stack([np.sin(v), np.cos(v) * np.sin(h), -np.cos(v) * np.cos(h)], axis=-1)


def rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0, 0, 1.0]])


def stored_candela(p) -> np.ndarray:
    """The file's values in absolute candela, (n_horizontal, n_vertical)."""
    return p.values * p.scale


def manifest_symmetry(text: str) -> str:
    """The manifest's symmetry wording mapped to Photometry.symmetry."""
    for prefix, ours in (("lateral", "lateral"), ("quadrant", "quadrant"), ("none", "none")):
        if text.startswith(prefix):
            return ours
    return text


@pytest.fixture()
def corpus_ies(corpus_dir):
    """Read a corpus IES file by its name."""
    return lambda name: read_ies(corpus_dir / "ies" / name)


# ------------------------------------------------------------------------------------ corpus

def test_corpus_file_matches_manifest(ies_entry):
    p = read_ies(ies_entry["path"])
    bf = ies_entry["ballast_factor"]
    # the manifest's flux and peak leave the ballast factor out
    deviation = p.flux_lm / (ies_entry["flux_computed_lm"] * bf) - 1.0
    assert abs(deviation) < 0.01
    assert abs(deviation) < 1e-4, "far better than 1 % expected: same integration rule"
    assert p.candela_max == pytest.approx(ies_entry["candela_max"] * bf, rel=1e-6)
    assert p.format == "IES"
    assert p.version == ies_entry["version"]
    assert p.photometric_type == ies_entry["type"]
    assert p.symmetry == manifest_symmetry(ies_entry["symmetry"])
    assert len(p.vertical_deg) == ies_entry["n_vert"]
    assert len(p.horizontal_deg) == ies_entry["n_horiz"]
    assert p.values.shape == (ies_entry["n_horiz"], ies_entry["n_vert"])
    assert p.multiplier == pytest.approx(ies_entry["multiplier"])
    assert p.ballast_factor == pytest.approx(bf)
    assert p.input_watts == pytest.approx(ies_entry["input_watts"])
    if ies_entry["lumens"] == -1:
        assert p.absolute and p.rated_lumens is None
    else:
        assert p.rated_lumens == pytest.approx(ies_entry["lumens_total_rated"])
    to_m = FEET if ies_entry["units"] == "feet" else 1.0
    assert p.opening_m == pytest.approx([x * to_m for x in ies_entry["luminous_opening_wlh"]])
    assert (p.tilt is None) == (ies_entry["tilt"] == "NONE")
    cd = p.table.candela
    assert np.all(np.isfinite(cd)) and np.all(cd >= 0)
    assert p.candela_max == pytest.approx(p.values.max() * p.scale)


def test_worst_flux_deviation_is_tiny(corpus_dir, manifest):
    """All IES files at once: report the worst relative flux deviation from the manifest."""
    deviations = {}
    for entry in manifest["files"]:
        if entry["format"] != "IES":
            continue
        p = read_ies(corpus_dir / entry["file"])
        ref = entry["flux_computed_lm"] * entry["ballast_factor"]
        deviations[Path(entry["file"]).name] = p.flux_lm / ref - 1.0
    assert len(deviations) == 40
    worst = max(deviations, key=lambda k: abs(deviations[k]))
    print(f"worst IES flux deviation vs manifest: {worst} {deviations[worst]:+.2e}")
    assert abs(deviations[worst]) < 1e-4


@pytest.mark.parametrize("path", photometry_files(["ies/c_2002_bilateral_90_270.ies"],
                                                  ["ies/cucalc_1.IES"]))
def test_read_photometry_dispatches_ies(path):
    assert read_photometry(path).flux_lm == pytest.approx(read_ies(path).flux_lm)


def test_ballast_factor_scales_candela(corpus_ies):
    p = corpus_ies("AV_2_17_MDR_ASR.ies")
    assert p.ballast_factor == pytest.approx(1.26)
    assert p.scale == pytest.approx(p.multiplier * 1.26)
    assert p.candela_max == pytest.approx(492.0 * 1.26)
    # LOR is a test-condition ratio: flux / BF / rated = 0.878, so no LOR warning
    assert not any("light output ratio" in w for w in p.warnings)


def test_multiplier_and_relative_photometry(corpus_ies):
    p = corpus_ies("rp_display.ies")  # LM-63-1986, cd/klm with multiplier 4.1
    assert p.version == "LM-63-1986" and p.scale == pytest.approx(4.1)
    assert p.rated_lumens == pytest.approx(4100)
    assert p.candela_max == pytest.approx(p.values.max() * 4.1)
    assert [k for k, _ in p.keywords] == [""] * len(p.keywords)  # free-text label
    assert p.keywords[0][1].startswith("ERCO Leuchten GmbH")


def test_lor_above_one_warns(corpus_ies):
    p = corpus_ies("UNS_2_54T5HO.ies")
    assert any("light output ratio 1.12" in w for w in p.warnings)


def test_keyword_containing_tilt_in_corpus(corpus_ies):
    p = corpus_ies("cucalc_4.IES")  # [LAMP] ... TILTED, and latin-1 bytes
    assert p.tilt is None
    lamp = dict(p.keywords)["LAMP"]
    assert "TILTED" in lamp and "30-DEGREES FROM VERTICAL" in lamp  # [MORE] joined
    # the latin-1 no-break space (0xA0) before the value is a blank: stripped
    assert dict(p.keywords)["LUMCAT"].startswith("BAYLED78W+GDBAYLED78FP")


def test_latin1_label_text(corpus_ies):
    p = corpus_ies("Indoor_60W_120G_5300LM_5000K_OVNI.ies")  # 0xB0, not valid UTF-8
    assert dict(p.keywords)["LUMINAIRE"] == "HIGHBAY OVNI 60W 5300LM 5000K 120\u00b0"


def test_corpus_tilt_include(corpus_ies):
    p = corpus_ies("lidrs_iesna2002_example_typec.ies")
    assert p.version == "LM-63-2002"  # "IESNA: LM-63-2002" with a space
    assert p.tilt is not None and p.tilt.source == "INCLUDE" and p.tilt.geometry == 1
    np.testing.assert_allclose(p.tilt.angles_deg, np.arange(0, 181, 15))
    assert p.tilt.factors.min() == pytest.approx(0.87) and p.tilt.factors.max() == 1.0
    assert p.tilt_factor(0) == 1.0
    assert p.tilt_factor(90) == pytest.approx(0.98)
    assert p.tilt_factor(37.5) == pytest.approx((0.94 + 0.90) / 2)
    assert p.values.shape == (3, 5) and p.candela_max == 100000.0
    [(key, other)] = [(k, v) for k, v in p.keywords if k == "OTHER"]
    assert other.endswith("in down light applications.")


def test_trailing_end_and_ctrl_z_in_corpus(corpus_ies):
    p = corpus_ies("rp_defined_diffuse.ies")
    assert any("'END'" in w for w in p.warnings)
    assert p.values.shape == (1, 19)


# ---------------------------------------------------------------------------------- symmetry

@pytest.mark.parametrize("path", photometry_files(
    ["ies/c_2002_bilateral_90_270.ies"],
    ["ies/02a7562c650498ebb301153dbbf59207.ies", "ies/PMO_1_32_9LS_ASY.ies"]))
def test_symmetry_90_270_mirrors_about_the_90_270_plane(path):
    p = read_ies(path)
    assert p.symmetry == "bilateral 90-270"
    assert p.horizontal_deg[0] == 90 and p.horizontal_deg[-1] == 270
    model = BilinearModel(p.table)
    cd = stored_candela(p)
    c = p.horizontal_deg[:, None]
    v = p.vertical_deg[None, :]
    np.testing.assert_allclose(model(type_c_dirs(c, v)), cd, rtol=1e-9, atol=1e-9)
    mirrored = model(type_c_dirs(180.0 - c, v))  # C' = 180 - C, not a 90 degree shift
    np.testing.assert_allclose(mirrored, cd, rtol=1e-9, atol=1e-9)
    shifted = model(type_c_dirs(c - 90.0, v))
    assert not np.allclose(shifted, cd), "the file is asymmetric: a shift must differ"


def test_symmetry_quadrant_two_planes(corpus_ies):
    p = corpus_ies("rp_display.ies")
    assert p.symmetry == "quadrant" and list(p.horizontal_deg) == [0.0, 90.0]
    model = BilinearModel(p.table)
    cd = stored_candela(p)
    v = p.vertical_deg[None, :]
    for k, c in enumerate(p.horizontal_deg):
        for image in (c, -c, 180.0 - c, 180.0 + c):
            np.testing.assert_allclose(model(type_c_dirs(image, v))[0], cd[k], rtol=1e-9,
                                       atol=1e-9)
    for between in (45.0, 135.0, 225.0, 315.0):  # linear in C between 0 and 90
        np.testing.assert_allclose(model(type_c_dirs(between, v))[0], cd.mean(axis=0),
                                   rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("path", photometry_files(["ies/c_1986_rotational.ies"],
                                                  ["ies/LTD_REFL_100M_SP.ies"]))
def test_symmetry_rotational(path):
    p = read_ies(path)
    assert p.symmetry == "rotational"
    model = BilinearModel(p.table)
    cd = stored_candela(p)[0]
    for c in (0.0, 33.0, 90.0, 181.5, 300.0):
        np.testing.assert_allclose(model(type_c_dirs(c, p.vertical_deg)), cd, rtol=1e-9)


@pytest.mark.parametrize("path", photometry_files(["ies/c_1995_bilateral_0_180.ies"],
                                                  ["ies/ASA_15M_R2.ies"]))
def test_symmetry_bilateral_0_180(path):
    p = read_ies(path)
    assert p.symmetry == "bilateral 0-180" and p.horizontal_deg[-1] == 180
    model = BilinearModel(p.table)
    cd = stored_candela(p)
    c = p.horizontal_deg[:, None]
    v = p.vertical_deg[None, :]
    np.testing.assert_allclose(model(type_c_dirs(c, v)), cd, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(model(type_c_dirs(360.0 - c, v)), cd, rtol=1e-9, atol=1e-9)


def test_full_circle_with_disagreeing_0_and_360_planes(corpus_ies):
    p = corpus_ies("OutdoorRoadway_IES_OS_8988-2022_03_AM01_60W_4000K.ies")
    assert p.symmetry == "none" and p.horizontal_deg[0] == 0 and p.horizontal_deg[-1] == 360
    cd = stored_candela(p)
    assert not np.allclose(cd[0], cd[-1])
    assert any("C=0 deg differ" in w for w in p.warnings)
    model = BilinearModel(p.table)
    v = p.vertical_deg
    np.testing.assert_allclose(model(type_c_dirs(0.0, v)), (cd[0] + cd[-1]) / 2, rtol=1e-9)
    k = 7  # any interior plane is taken as stored
    np.testing.assert_allclose(model(type_c_dirs(p.horizontal_deg[k], v)), cd[k], rtol=1e-9)


def test_open_range_0_350_wraps(ies_fixtures):
    p = read_ies(ies_fixtures / "open_0_350.ies")
    assert p.symmetry == "none" and p.horizontal_deg[-1] == 350
    assert not any("standard" in w for w in p.warnings)  # a 10 deg gap on a 10 deg grid
    model = BilinearModel(p.table)
    cd = stored_candela(p)
    v = p.vertical_deg
    np.testing.assert_allclose(model(type_c_dirs(355.0, v)), (cd[-1] + cd[0]) / 2)
    np.testing.assert_allclose(model(type_c_dirs(-5.0, v)), (cd[-1] + cd[0]) / 2)
    np.testing.assert_allclose(model(type_c_dirs(120.0, v)), cd[12])


# ------------------------------------------------------------------------------- orientation

def test_maxwell_cie_and_iesna_exports_coincide_after_90_degrees(corpus_ies):
    cie = corpus_ies("MAXWELL-8-T4_LUXEON_5050_MEASURED_CIE.IES")
    iesna = corpus_ies("MAXWELL-8-T4_LUXEON_5050_MEASURED_IESNA.ies")
    rng = np.random.default_rng(7)
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    grid = type_c_dirs(np.arange(0, 360, 5.0)[:, None], np.arange(0, 91, 3.0)[None, :])
    d = np.concatenate([d, grid.reshape(-1, 3)])
    m_cie, m_iesna = BilinearModel(cie.table), BilinearModel(iesna.table)
    # H_IESNA = C_CIE - 90 deg: the IESNA intensity at azimuth phi is the CIE one at phi + 90
    expected = m_cie(d @ rot_z(90.0).T)
    np.testing.assert_allclose(m_iesna(d), expected, rtol=1e-9, atol=1e-9)
    assert not np.allclose(m_iesna(d), m_cie(d), rtol=1e-3), "the pair must not coincide as is"
    assert np.max(expected) > 0.5 * cie.candela_max


# ------------------------------------------------------------------------------ Type B and A

@pytest.mark.parametrize("path", photometry_files(
    ["ies/b_2002_lateral.ies", "ies/b_2019_none.ies"],
    ["ies/cucalc_flood_2.2.ies", "ies/OFL_150Q_120_LP_WH.ies"]))
def test_type_b_geometry(path):
    p = read_ies(path)
    assert p.photometric_type == "B"
    model = BilinearModel(p.table)
    cd = stored_candela(p)
    h = p.horizontal_deg[:, None]
    v = p.vertical_deg[None, :]
    keep = np.abs(p.horizontal_deg) < 90  # H = +-90 is the pole of the Type B system
    got = model(type_b_dirs(h, v))
    np.testing.assert_allclose(got[keep], cd[keep], rtol=1e-9, atol=1e-9)
    if p.symmetry == "lateral":  # H 0..90 stored: -H mirrors it
        np.testing.assert_allclose(model(type_b_dirs(-h, v))[keep], cd[keep], rtol=1e-9,
                                   atol=1e-9)
    # the back half of the polar-axis system is dark
    assert np.all(model(-type_b_dirs(h[keep], v[:, 1:-1])) == 0)


def test_type_b_vertical_0_90_warns(ies_fixtures):
    p = read_ies(ies_fixtures / "type_b_half.ies")
    assert p.photometric_type == "B" and p.symmetry == "lateral"
    assert any("0..90" in w for w in p.warnings)
    model = BilinearModel(p.table)
    cd = stored_candela(p)
    h, v = p.horizontal_deg[:3, None], p.vertical_deg[None, :]
    np.testing.assert_allclose(model(type_b_dirs(h, v)), cd[:3])
    np.testing.assert_allclose(model(type_b_dirs(-h, v)), cd[:3])
    assert np.all(model(type_b_dirs(h, -v[:, 1:])) == 0)  # V < 0 is not measured: dark


def test_type_a_geometry(ies_fixtures):
    p = read_ies(ies_fixtures / "type_a.ies")
    assert p.photometric_type == "A" and p.symmetry == "none"
    model = BilinearModel(p.table)
    cd = stored_candela(p)
    h = p.horizontal_deg[:, None]
    v = p.vertical_deg[None, :]
    np.testing.assert_allclose(model(type_a_dirs(h, v)), cd, rtol=1e-12)
    # bilinear in (H, V) between nodes: H = -67.5, V = 15 lies between rows 0/1, columns 2/3
    mid = model(type_a_dirs(-67.5, 15.0))
    assert mid == pytest.approx(cd[0:2, 2:4].mean())
    assert model(type_a_dirs(0.0, 75.0)) == 0.0  # beyond the measured elevation


# ---------------------------------------------------------------------------------- scale

def test_lm63_2019_file_generation_type_is_not_a_factor(ies_fixtures):
    p = read_ies(ies_fixtures / "lm63_2019_accredited.ies")
    assert p.version == "LM-63-2019"
    assert p.scale == 2.0  # multiplier 2 x ballast 1, not x 1.1
    assert p.candela_max == 200.0 and p.absolute
    assert p.warnings == []
    assert dict(p.keywords)["FILEGENINFO"].startswith("the 1.10000 code")


def test_lm63_1991_ballast_lamp_photometric_factor_scales(ies_fixtures):
    p = read_ies(ies_fixtures / "lm63_1991_blpf.ies")
    assert p.version == "LM-63-1991"
    assert p.scale == pytest.approx(1.5 * 0.95 * 0.9)
    assert p.candela_max == pytest.approx(100 * 1.5 * 0.95 * 0.9)
    assert p.rated_lumens == 2000.0 and not p.absolute
    assert p.opening_m == pytest.approx((1 * FEET, 2 * FEET, 0.5 * FEET))
    assert p.input_watts == 40.0


def test_future_use_field_is_ignored_from_1995(ies_fixtures, tmp_path):
    text = (ies_fixtures / "lm63_1991_blpf.ies").read_text().replace("IESNA91",
                                                                      "IESNA:LM-63-1995")
    path = tmp_path / "future_use.ies"
    path.write_text(text)
    p = read_ies(path)
    assert p.scale == pytest.approx(1.5 * 0.95)
    assert any("future use" in w for w in p.warnings)


def test_unknown_2019_generation_code_warns(ies_fixtures, tmp_path):
    path = tmp_path / "code.ies"
    path.write_text((ies_fixtures / "lm63_2019_accredited.ies").read_text()
                    .replace("1.10000", "1.23456"))
    p = read_ies(path)
    assert p.scale == 2.0
    assert any("file generation type" in w for w in p.warnings)


# ------------------------------------------------------------------------------------- TILT

def test_tilt_from_separate_file_relative_to_the_ies_folder(ies_fixtures, tmp_path,
                                                           monkeypatch):
    monkeypatch.chdir(tmp_path)  # resolution must not depend on the working directory
    p = read_ies(ies_fixtures / "tilt_external.ies")
    assert p.tilt is not None and p.tilt.geometry == 1
    assert Path(p.tilt.source).resolve() == (ies_fixtures / "tilt" / "mh_base_up.tlt").resolve()
    np.testing.assert_allclose(p.tilt.angles_deg, [0, 15, 30, 45, 60, 75, 90])
    assert p.tilt_factor(0) == 1.0
    assert p.tilt_factor(30) == pytest.approx(0.95)
    assert p.tilt_factor(37.5) == pytest.approx(0.925)
    assert p.tilt_factor(120) == pytest.approx(0.80)  # clamped
    assert p.candela_max == 1000.0  # the tilt factor is not baked into the table
    assert p.summary()["tilt"]["factors"][2] == pytest.approx(0.95)


def test_read_tilt_directly(ies_fixtures):
    tilt = read_tilt(ies_fixtures / "tilt" / "mh_base_up.tlt")
    assert tilt.factor(45) == pytest.approx(0.90)


def test_tilt_include_wrapped_over_lines(ies_fixtures):
    p = read_ies(ies_fixtures / "tilt_include.ies")
    assert p.tilt.source == "INCLUDE" and p.tilt.geometry == 3
    np.testing.assert_allclose(p.tilt.angles_deg, [0, 30, 60, 90])
    np.testing.assert_allclose(p.tilt.factors, [1.0, 0.9, 0.8, 0.7])
    assert p.tilt_factor(45) == pytest.approx(0.85)
    assert p.candela_max == 1000.0


def test_no_tilt_factor_is_one(ies_fixtures):
    assert read_ies(ies_fixtures / "commas.ies").tilt_factor(40) == 1.0


def test_missing_tilt_file(ies_fixtures, tmp_path):
    path = tmp_path / "lonely.ies"
    path.write_bytes((ies_fixtures / "tilt_external.ies").read_bytes())
    with pytest.raises(PhotometryError) as err:
        read_ies(path)
    msg = str(err.value)
    assert "lonely.ies:5:" in msg and "mh_base_up.tlt" in msg and "not found" in msg


def test_bad_tilt_file_names_the_tilt_file(ies_fixtures, tmp_path):
    (tmp_path / "tilt").mkdir()
    (tmp_path / "tilt" / "mh_base_up.tlt").write_text("1\n3\n0 45 30\n1 0.9 0.8\n")
    path = tmp_path / "t.ies"
    path.write_bytes((ies_fixtures / "tilt_external.ies").read_bytes())
    with pytest.raises(PhotometryError) as err:
        read_ies(path)
    assert "mh_base_up.tlt:3:" in str(err.value) and "increasing" in str(err.value)


# --------------------------------------------------------------------------- vertical ranges

def test_uplight_90_to_180(ies_fixtures):
    p = read_ies(ies_fixtures / "uplight_90_180.ies")
    model = BilinearModel(p.table)
    assert model(type_c_dirs(0.0, 180.0)) == 500.0
    assert np.all(model(type_c_dirs(np.arange(0, 360, 30.0), 45.0)) == 0.0)
    assert model(type_c_dirs(10.0, 135.0)) == pytest.approx(300.0)
    # independent flux: 2 pi * integral of I(gamma) sin(gamma) on a fine grid
    g = np.linspace(np.pi / 2, np.pi, 200001)
    i = np.interp(g, np.radians(p.vertical_deg), stored_candela(p)[0])
    f = i * np.sin(g)
    flux = 2 * np.pi * float(np.sum((f[1:] + f[:-1]) / 2 * np.diff(g)))
    assert p.flux_lm == pytest.approx(flux, rel=1e-8)


# --------------------------------------------------------------------------------- lexical

def test_cr_only_and_commas_read_like_plain_files(ies_fixtures):
    cr = read_ies(ies_fixtures / "cr_only.ies")
    commas = read_ies(ies_fixtures / "commas.ies")
    for p in (cr, commas):
        np.testing.assert_array_equal(p.vertical_deg, [0, 45, 90])
        np.testing.assert_array_equal(p.horizontal_deg, [0, 90])
        np.testing.assert_array_equal(p.values, [[100, 80, 0], [200, 150, 0]])
        assert p.absolute and p.symmetry == "quadrant" and p.warnings == []
    assert cr.version == "LM-63-1995"
    assert dict(cr.keywords)["MANUFAC"] == "usdgonio (classic Mac line ends)"


def test_cr_only_line_numbers(ies_fixtures, tmp_path):
    path = tmp_path / "cr_bad.ies"
    path.write_bytes((ies_fixtures / "cr_only.ies").read_bytes().replace(b"200 150", b"200 x5"))
    with pytest.raises(PhotometryError) as err:
        read_ies(path)
    assert "cr_bad.ies:10:" in str(err.value) and "'x5' is not a number" in str(err.value)


def test_keyword_line_containing_tilt(ies_fixtures):
    p = read_ies(ies_fixtures / "keyword_tilted.ies")
    assert p.tilt is None and p.values.shape == (1, 3)
    kw = dict(p.keywords)
    assert kw["LAMP"] == "THREE WHITE LEDS, TILTED 30-DEGREES FROM VERTICAL, TILT=30 IN THE " \
                        "DATASHEET"
    assert ("", "TILTED free text line") in p.keywords


def test_trailing_end_and_ctrl_z(ies_fixtures):
    p = read_ies(ies_fixtures / "trailing_end_ctrlz.ies")
    assert p.version == "LM-63-1986"
    assert p.keywords[0] == ("", "LUM650 hand-written 1986 file, nine label lines in the "
                                 "original format")
    np.testing.assert_array_equal(p.values, [[100, 80, 0]])
    assert len(p.warnings) == 1 and "'END'" in p.warnings[0] and "line 24" in p.warnings[0]


def test_bom_latin1_and_mixed_line_endings(tmp_path):
    base = BASE.replace("[TEST] BAD", "[TEST] caf\u00e9 \u00b0")
    utf8 = tmp_path / "bom.ies"
    utf8.write_bytes(b"\xef\xbb\xbf" + base.encode("utf-8"))
    latin = tmp_path / "latin.ies"
    latin.write_bytes(base.replace("\n", "\r\n", 3).encode("latin-1"))
    for path in (utf8, latin):
        p = read_ies(path)
        assert p.version == "LM-63-2002"
        assert dict(p.keywords)["TEST"] == "caf\u00e9 \u00b0"
        np.testing.assert_array_equal(p.values, [[100, 80, 0], [200, 150, 0]])


@pytest.mark.parametrize("first_line, version, warns", [
    ("IESNA91", "LM-63-1991", False),
    ("IESNA:LM-63-1995", "LM-63-1995", False),
    ("IESNA95", "LM-63-1995", False),
    ("IESNA: LM-63-2002", "LM-63-2002", False),
    ("   IESNA:LM-63-2002  ", "LM-63-2002", False),
    ("IES:LM-63-2019", "LM-63-2019", False),
    ("IESNA:LM-63-2031", "LM-63-2031", True),
    ("IESNA:SOMETHING", "LM-63-2002", True),
])
def test_version_tags(tmp_path, first_line, version, warns):
    path = tmp_path / "v.ies"
    path.write_text(BASE.replace("IESNA:LM-63-2002", first_line, 1))
    p = read_ies(path)
    assert p.version == version
    assert any("version" in w for w in p.warnings) == warns
    assert p.keywords[0] == ("TEST", "BAD")  # the version line is not a label line


def test_no_version_line_is_1986(tmp_path):
    path = tmp_path / "v.ies"
    path.write_text(BASE.replace("IESNA:LM-63-2002\n", "Some Company  BY: LAB/123\n", 1))
    p = read_ies(path)
    assert p.version == "LM-63-1986" and p.keywords[0] == ("", "Some Company  BY: LAB/123")


# ------------------------------------------------------------------------------- bad input

BASE = """IESNA:LM-63-2002
[TEST] BAD
TILT=NONE
1 -1 1 3 2 1 2 0 0 0
1 1 20
0 45 90
0 90
100 80 0
200 150 0
"""


def _replace_line(number: int, new: str | None) -> str:
    lines = BASE.split("\n")
    if new is None:
        del lines[number - 1]
    else:
        lines[number - 1] = new
    return "\n".join(lines)


BAD_CASES = [
    # (id, file text, line in the message or None, phrase)
    ("truncated", _replace_line(9, None), 8, "file ends early"),
    ("truncated-header", "IESNA:LM-63-2002\nTILT=NONE\n1 -1 1 3\n", 3, "file ends before"),
    ("non-numeric", _replace_line(9, "200 12x 0"), 9, "'12x' is not a number"),
    ("nan", _replace_line(9, "200 nan 0"), 9, "not a finite number"),
    ("inf", _replace_line(8, "100 inf 0"), 8, "not a finite number"),
    ("overflow", _replace_line(8, "100 1e999 0"), 8, "not a finite number"),
    ("negative-candela", _replace_line(9, "200 -150 0"), 9, "negative candela"),
    ("v-not-increasing", _replace_line(6, "0 90 45"), 6, "strictly increasing"),
    ("v-repeated", _replace_line(6, "0 45 45"), 6, "strictly increasing"),
    ("h-not-increasing", _replace_line(7, "90 0"), 7, "strictly increasing"),
    ("v-outside-type-c", _replace_line(6, "0 45 190"), 6, "outside [0, 180]"),
    ("v-negative-type-c", _replace_line(6, "-10 45 90"), 6, "outside [0, 180]"),
    ("h-outside-type-c", _replace_line(7, "0 400"), 7, "outside [0, 360]"),
    ("v-outside-type-b", _replace_line(4, "1 -1 1 3 2 2 2 0 0 0").replace("0 45 90", "-100 0 90"),
     6, "outside [-90, 90]"),
    ("v-outside-type-a", _replace_line(4, "1 -1 1 3 2 3 2 0 0 0").replace("0 45 90", "0 45 95"),
     6, "outside [-90, 90]"),
    ("count-fraction", _replace_line(4, "1 -1 1 3.5 2 1 2 0 0 0"), 4, "must be an integer"),
    ("count-zero", _replace_line(4, "1 -1 1 0 2 1 2 0 0 0"), 4, "positive integer"),
    ("count-negative", _replace_line(4, "1 -1 1 3 -2 1 2 0 0 0"), 4, "positive integer"),
    ("count-word", _replace_line(4, "1 -1 1 three 2 1 2 0 0 0"), 4, "'three' is not a number"),
    ("count-one-vertical", _replace_line(4, "1 -1 1 1 2 1 2 0 0 0").replace("0 45 90\n", "0\n")
     .replace("100 80 0\n200 150 0", "100\n200"), 6, "at least 2 vertical angles"),
    ("type-4", _replace_line(4, "1 -1 1 3 2 4 2 0 0 0"), 4, "photometric type"),
    ("type-0", _replace_line(4, "1 -1 1 3 2 0 2 0 0 0"), 4, "photometric type"),
    ("units-3", _replace_line(4, "1 -1 1 3 2 1 3 0 0 0"), 4, "units type"),
    ("negative-multiplier", _replace_line(4, "1 -1 -1 3 2 1 2 0 0 0"), 4, "multiplier"),
    ("negative-ballast", _replace_line(5, "-1 1 20"), 5, "ballast factor"),
    ("empty", "", None, "empty file"),
    ("blank", " \n\r\n\t\n", None, "empty file"),
    ("no-tilt-line", "IESNA:LM-63-2002\n[TEST] x\n1 -1 1 3 2 1 2 0 0 0\n", None, "no 'TILT='"),
    ("tilt-empty", _replace_line(3, "TILT="), 3, "neither NONE, INCLUDE nor a file"),
    ("tilt-include-short", _replace_line(3, "TILT=INCLUDE\n1 100 0 45"), 10, "file ends"),
    ("tilt-include-geometry", _replace_line(3, "TILT=INCLUDE\n7 2 0 90 1 1"), 4, "geometry"),
    ("tilt-include-angles", _replace_line(3, "TILT=INCLUDE\n1 2 90 0 1 1"), 4, "increasing"),
    ("tilt-include-negative", _replace_line(3, "TILT=INCLUDE\n1 2 0 90 1 -1"), 4, "negative"),
]


@pytest.mark.parametrize("case", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_input_raises_photometry_error(tmp_path, case):
    _, text, line, phrase = case
    path = tmp_path / "bad_input.ies"
    path.write_text(text, newline="")
    with pytest.raises(PhotometryError) as err:
        read_ies(path)
    msg = str(err.value)
    assert err.value.path == str(path) and msg.startswith(str(path))
    assert "bad_input.ies" in msg
    if line is not None:
        assert f"bad_input.ies:{line}:" in msg
        assert err.value.line == line
    else:
        assert err.value.line is None
    assert phrase in msg


def test_binary_garbage(tmp_path):
    nul = tmp_path / "nul.ies"
    nul.write_bytes(b"IESNA:LM-63-2002\n\x00\x01\x02\xff\nTILT=NONE\n")
    with pytest.raises(PhotometryError, match=r"nul\.ies:2: NUL bytes"):
        read_ies(nul)
    noise = tmp_path / "noise.ies"
    noise.write_bytes(bytes(np.random.default_rng(3).integers(1, 256, 4096, dtype=np.uint8)))
    with pytest.raises(PhotometryError, match="noise.ies"):
        read_ies(noise)
    # NUL padding after the data is harmless
    padded = tmp_path / "padded.ies"
    padded.write_bytes(BASE.encode() + b"\x00" * 64)
    assert read_ies(padded).values.shape == (2, 3)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(PhotometryError, match="missing.ies: cannot read file"):
        read_ies(tmp_path / "missing.ies")
    with pytest.raises(PhotometryError, match="cannot read file"):
        read_ies(tmp_path)


@pytest.mark.parametrize("counts, phrase", [("1000000000 1", "absurd"),
                                            ("100000 100000", "ends early"),
                                            ("1e9 1e9", "absurd")])
def test_huge_announced_table_fails_fast(tmp_path, counts, phrase):
    path = tmp_path / "huge.ies"
    path.write_text(_replace_line(4, f"1 -1 1 {counts} 1 2 0 0 0"))
    tracemalloc.start()
    start = time.perf_counter()
    try:
        with pytest.raises(PhotometryError, match=phrase):
            read_ies(path)
        elapsed = time.perf_counter() - start
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert elapsed < 1.0
    assert peak < 10_000_000  # nothing sized by the announced counts was allocated


def test_leftover_tokens_warn(tmp_path):
    path = tmp_path / "extra.ies"
    path.write_text(BASE + "1 2 3\n")
    p = read_ies(path)
    assert p.values.shape == (2, 3)
    assert any("3 token(s) after the candela table" in w and "line 10" in w for w in p.warnings)
