"""Goniometric plots: the data behind the polar diagram and the map, and the PNG written."""

from __future__ import annotations

import importlib.util
import struct
from pathlib import Path

import numpy as np
import pytest

from radiosity.gonio import DEFAULT_MODEL, build_model
from radiosity.gonio.table import AngularTable
from usdgonio.photometry.model import TYPE_ROTATIONS
from usdgonio.photometry.plot import (intensity_map, photometric_directions, plane_samples,
                                      plot_photometry, principal_plane_curves, save_figure_png)

REPO = Path(__file__).resolve().parents[1]
ASA = REPO / "stages" / "photometry" / "ASA_15M_R2.ies"
BEGA = REPO / "stages" / "photometry" / "arnoldusd_profile_BEGA_50804K3.ies"
from helpers import tiny_photometry  # noqa: E402

HAVE_IES_PARSER = importlib.util.find_spec("usdgonio.photometry.ies") is not None
needs_ies_parser = pytest.mark.skipif(not HAVE_IES_PARSER,
                                      reason="usdgonio.photometry.ies not written yet")


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG signature"
    assert data[12:16] == b"IHDR"
    assert data[-8:-4] == b"IEND", "PNG truncated"
    return struct.unpack(">II", data[16:24])


def lines_by_gid(fig) -> dict:
    return {line.get_gid(): line for ax in fig.axes for line in ax.get_lines() if line.get_gid()}


def linear_model(d: np.ndarray) -> np.ndarray:
    """I = 100 + 10 x + 20 y [cd]: different in each principal half-plane."""
    d = np.asarray(d, float)
    return 100.0 + 10.0 * d[..., 0] + 20.0 * d[..., 1]


# ------------------------------------------------------------------------------------ data
def test_photometric_directions_follow_the_light_frame():
    d = photometric_directions([0, 90, 90, 90, 180], [0, 0, 90, 180, 0])
    np.testing.assert_allclose(d, [[0, 0, -1], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, 0, 1]],
                               atol=1e-12)


def test_principal_plane_curves_put_c0_and_c90_on_the_right():
    gamma = np.linspace(0.0, 180.0, 37)
    c0, c90 = principal_plane_curves(linear_model, gamma)
    assert (c0.label, c90.label) == ("C0–C180", "C90–C270")
    s = np.sin(np.radians(gamma))
    # theta runs -180..0..180 deg: left half-plane (C180 / C270) first, then the right one
    np.testing.assert_allclose(c0.theta_rad, np.radians(np.r_[-gamma[::-1], gamma[1:]]))
    np.testing.assert_allclose(c0.candela, np.r_[100 - 10 * s[::-1], 100 + 10 * s[1:]])
    np.testing.assert_allclose(c90.candela, np.r_[100 - 20 * s[::-1], 100 + 20 * s[1:]])
    right = c0.theta_rad > 0
    np.testing.assert_allclose(c0.candela[right],
                               linear_model(photometric_directions(np.degrees(
                                   c0.theta_rad[right]), 0.0)))


def test_plane_samples_type_c_are_the_stored_planes():
    p = tiny_photometry()
    t = p.table
    for c_deg in (0.0, 90.0, 180.0, 270.0):
        gamma, cd = plane_samples(t, c_deg)
        row = int(np.flatnonzero(np.isclose(t.plane_deg, c_deg))[0])
        np.testing.assert_allclose(gamma, t.polar_deg, atol=1e-9)
        np.testing.assert_allclose(cd, t.candela[row], atol=1e-8)


def test_plane_samples_type_b_found_by_direction():
    """Type B nodes are located by direction: row H = 0 is the C0-C180 plane (gamma = |V|),
    row V = 0 the C90-C270 plane (gamma = |H|)."""
    h = np.arange(-90.0, 91.0, 15.0)  # lateral angle toward +Y
    v = np.arange(-90.0, 91.0, 10.0)  # vertical angle from the axis toward +X
    polar = 90.0 - h[::-1]  # canonical polar = 90 - H, plane = V
    shape_only = AngularTable(polar, v, np.ones((v.size, h.size)), TYPE_ROTATIONS["B"],
                              periodic=False)
    cd = linear_model(shape_only.node_directions())  # a function of direction only
    table = AngularTable(polar, v, cd, TYPE_ROTATIONS["B"], periodic=False)
    for c_deg, expected_gamma in ((0.0, v[v >= 0]), (180.0, -v[v <= 0][::-1]),
                                  (90.0, h[h >= 0]), (270.0, -h[h <= 0][::-1])):
        gamma, values = plane_samples(table, c_deg)
        np.testing.assert_allclose(gamma, expected_gamma, atol=1e-7)
        np.testing.assert_allclose(values, linear_model(photometric_directions(gamma, c_deg)),
                                   atol=1e-9)


def test_intensity_map_is_the_model_on_the_grid():
    gamma, c, cd = intensity_map(linear_model, gamma_step_deg=5.0, c_step_deg=10.0)
    assert gamma[0] == 0 and gamma[-1] == 180 and c[0] == 0 and c[-1] == 360
    assert cd.shape == (gamma.size, c.size)
    g, cc = np.meshgrid(np.radians(gamma), np.radians(c), indexing="ij")
    np.testing.assert_allclose(cd, 100 + 10 * np.sin(g) * np.cos(cc) + 20 * np.sin(g) * np.sin(cc),
                               atol=1e-9)


# ---------------------------------------------------------------------------------- figure
def test_figure_polar_lines_are_the_model_curves_and_the_samples():
    p = tiny_photometry()
    model = build_model("bilinear", p.table)  # interpolates: curves pass through the nodes
    fig = plot_photometry(p, model)
    lines = lines_by_gid(fig)
    for curve in principal_plane_curves(model):
        line = lines[f"curve:{curve.label}"]
        np.testing.assert_allclose(line.get_xdata(), curve.theta_rad)
        np.testing.assert_allclose(line.get_ydata(), curve.candela)
    # C0 brighter than C180 at gamma 30 (I = 1000 cos g (1 +- 0.25))
    c0 = lines["curve:C0–C180"]
    theta, cd = np.asarray(c0.get_xdata()), np.asarray(c0.get_ydata())
    at = lambda deg: cd[np.argmin(np.abs(theta - np.radians(deg)))]  # noqa: E731
    assert at(30) == pytest.approx(1000 * np.cos(np.radians(30)) * 1.25, rel=1e-9)
    assert at(-30) == pytest.approx(1000 * np.cos(np.radians(30)) * 0.75, rel=1e-9)
    # measured dots: C0 on the right (+gamma), C180 on the left (-gamma)
    row0 = p.table.candela[0]
    dots = lines["samples:C0"]
    np.testing.assert_allclose(dots.get_xdata(), np.radians(p.table.polar_deg))
    np.testing.assert_allclose(dots.get_ydata(), row0)
    dots180 = lines["samples:C180"]
    np.testing.assert_allclose(dots180.get_xdata(), -np.radians(p.table.polar_deg))
    np.testing.assert_allclose(dots180.get_ydata(), p.table.candela[6])
    assert {"samples:C90", "samples:C270"} <= set(lines)


def test_figure_layout_axes_labels_and_title():
    p = tiny_photometry("/some/where/tiny.ies")
    fig = plot_photometry(p, build_model("bilinear", p.table))
    polar = next(ax for ax in fig.axes if ax.name == "polar")
    assert polar.get_theta_offset() % (2 * np.pi) == pytest.approx(1.5 * np.pi)  # gamma 0 down
    assert polar.get_theta_direction() == 1
    map_ax = next(ax for ax in fig.axes if ax.name != "polar" and ax.images)
    assert "C" in map_ax.get_xlabel() and "[°]" in map_ax.get_xlabel()
    assert "γ" in map_ax.get_ylabel() and "[°]" in map_ax.get_ylabel()
    image = map_ax.images[0].get_array()
    gamma, c, expected = intensity_map(build_model("bilinear", p.table))
    np.testing.assert_allclose(image, expected)
    assert image.max() == pytest.approx(p.candela_max, rel=1e-9)
    colorbar_labels = [ax.get_ylabel() for ax in fig.axes]
    assert any("[cd]" in label for label in colorbar_labels)
    title = fig.get_suptitle()
    assert "tiny.ies" in title and "/some/where" not in title
    assert f"{p.flux_lm:,.0f} lm" in title and f"{p.candela_max:,.0f} cd" in title


def test_save_figure_png_writes_a_valid_png(tmp_path):
    out = tmp_path / "plot.png"
    save_figure_png(plot_photometry(tiny_photometry()), out)
    width, height = png_size(out)
    assert width > 1000 and height > 500
    assert out.stat().st_size > 30_000
    assert [f.name for f in tmp_path.iterdir()] == ["plot.png"]


# ------------------------------------------------------------------------------ real files
@needs_ies_parser
@pytest.mark.parametrize("path", [ASA, BEGA], ids=lambda p: p.name)
def test_plot_real_file(path, tmp_path):
    from usdgonio.photometry import read_photometry

    p = read_photometry(path)
    model = build_model(DEFAULT_MODEL, p.table)
    fig = plot_photometry(p, model)
    lines = lines_by_gid(fig)
    c0 = lines["curve:C0–C180"]
    nadir = np.asarray(c0.get_ydata())[np.argmin(np.abs(np.asarray(c0.get_xdata())))]
    assert nadir == pytest.approx(float(model(np.array([0.0, 0.0, -1.0]))), rel=1e-12)
    # a smooth reconstruction may peak between the nodes, never far above them
    assert max(np.max(line.get_ydata()) for gid, line in lines.items()
               if gid.startswith("curve:")) <= p.candela_max * 1.02
    assert path.name in fig.get_suptitle()
    out = tmp_path / "real.png"
    save_figure_png(fig, out)
    assert png_size(out)[0] > 1000
