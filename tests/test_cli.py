"""The ``usdgonio`` command line: photometry inspect / plot / sample, errors, atomic outputs."""

from __future__ import annotations

import csv
import hashlib
import importlib.util
import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import usdgonio
import usdgonio.photometry
from radiosity.gonio import DEFAULT_MODEL, MODEL_NAMES, build_model
from usdgonio.cli import cli

from helpers import tiny_photometry as _tiny_photometry  # noqa: E402
from usdgonio.errors import PhotometryError
from usdgonio.fileio import CsvError, atomic_write, read_directions_csv

REPO = Path(__file__).resolve().parents[1]
ASA = REPO / "stages" / "photometry" / "ASA_15M_R2.ies"
BEGA = REPO / "stages" / "photometry" / "arnoldusd_profile_BEGA_50804K3.ies"
REAL_FILES = [ASA, BEGA]
HAVE_IES_PARSER = importlib.util.find_spec("usdgonio.photometry.ies") is not None
needs_ies_parser = pytest.mark.skipif(not HAVE_IES_PARSER,
                                      reason="usdgonio.photometry.ies not written yet")
TINY_WARNING = "vertical angles end at 180 with a dark upper half"


# -------------------------------------------------------------------------------- helpers
def tiny_photometry(path):
    """The shared tiny luminaire (tests/helpers.py), carrying the CLI tests' warning."""
    return _tiny_photometry(path, warnings=[TINY_WARNING])


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    """A placeholder ``tiny.ies`` whose reading is replaced by :func:`tiny_photometry`."""
    path = tmp_path / "tiny.ies"
    path.write_text("placeholder: read_photometry is monkeypatched\n")
    real_reader = usdgonio.photometry.read_photometry

    def fake_reader(p):
        return tiny_photometry(p) if Path(p).name == "tiny.ies" else real_reader(p)

    monkeypatch.setattr(usdgonio.photometry, "read_photometry", fake_reader)
    return path


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def assert_one_line_error(result, *needles):
    """Exit status 2, one error line on stderr (photometry warnings may precede it)."""
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = [ln for ln in result.stderr.splitlines()
             if not ln.startswith(("usdgonio: warning: ", "usdgonio: progress: "))]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("usdgonio: error: "), lines[0]
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def write_directions(path: Path, rows, header="dx,dy,dz") -> Path:
    text = header + "\n" + "".join(",".join(str(v) for v in row) + "\n" for row in rows)
    path.write_text(text)
    return path


def read_output(path: Path) -> tuple[list[str], list[list[str]]]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def fingerprint(path: Path) -> tuple[str, int]:
    return hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert data[12:16] == b"IHDR" and data[-8:-4] == b"IEND"
    return struct.unpack(">II", data[16:24])


COS30 = 0.8660254037844387
#: Light-frame directions: nadir, +X, +Y, zenith, then gamma 30 in the planes C0, C90, C180,
#: C270 (grid nodes of the tiny table), then off-node directions.
DIRS = [(0, 0, -1), (1, 0, 0), (0, 1, 0), (0, 0, 1),
        (0.5, 0, -COS30), (0, 0.5, -COS30), (-0.5, 0, -COS30), (0, -0.5, -COS30),
        (0.5, 0.5, -0.7071067811865476), (-0.6, 0.0, -0.8), (0.0, -0.6, -0.8),
        (0.1736481776669303, 0.0, -0.984807753012208)]


# ---------------------------------------------------------------------------------- basics
def test_version():
    result = run("--version")
    assert result.exit_code == 0
    assert result.stdout.strip() == f"usdgonio {usdgonio.__version__}"


def test_help_lists_the_photometry_commands():
    result = run("photometry", "--help")
    assert result.exit_code == 0
    for name in ("inspect", "plot", "sample"):
        assert name in result.stdout


def test_unknown_command_is_one_line():
    assert_one_line_error(run("photometry", "frobnicate"), "frobnicate")


# --------------------------------------------------------------------------------- inspect
def test_inspect_json_is_exactly_the_summary(tiny):
    result = run("photometry", "inspect", tiny, "--json")
    assert result.exit_code == 0, result.output
    expected = tiny_photometry(tiny).summary()
    assert result.stdout == json.dumps(expected) + "\n"
    data = json.loads(result.stdout)
    assert data["flux_lm"] > 0
    assert data["flux_lm"] == pytest.approx(tiny_photometry(tiny).flux_lm, abs=1e-4)
    assert data["lor"] == pytest.approx(data["flux_lm"] / 4000.0, abs=1e-5)
    assert result.stderr == f"usdgonio: warning: {tiny}: {TINY_WARNING}\n"


def test_inspect_human_summary(tiny):
    result = run("photometry", "inspect", tiny)
    assert result.exit_code == 0, result.output
    p = tiny_photometry(tiny)
    out = result.stdout
    assert "IES (LM-63-2002)" in out
    assert "19 x 13" in out  # V x H
    assert f"{p.flux_lm:.6g} lm" in out
    assert f"{p.candela_max:.6g} cd" in out
    assert "Rated lamp flux:" in out and "4000 lm" in out
    assert "LOR:" in out and f"{100 * p.flux_lm / 4000:.1f} %" in out
    assert "width 0.3 m, length 0.3 m, height 0 m" in out
    assert "Tilt:" in out and TINY_WARNING in out
    assert f"usdgonio: warning: {tiny}: {TINY_WARNING}" in result.stderr


def test_inspect_missing_file(tmp_path):
    missing = tmp_path / "nope.ies"
    assert_one_line_error(run("photometry", "inspect", missing), str(missing), "no such file")


def test_inspect_parse_error_is_one_line(tmp_path, monkeypatch):
    bad = tmp_path / "bad.ies"
    bad.write_text("IESNA:LM-63-2002\n")

    def failing_reader(p):
        raise PhotometryError(str(p), "expected TILT= line", line=7)

    monkeypatch.setattr(usdgonio.photometry, "read_photometry", failing_reader)
    line = assert_one_line_error(run("photometry", "inspect", bad, "--json"))
    assert line == f"usdgonio: error: {bad}:7: expected TILT= line"


def test_inspect_os_error_is_one_line(tmp_path, monkeypatch):
    locked = tmp_path / "locked.ies"
    locked.write_text("x")

    def failing_reader(p):
        raise PermissionError(13, "Permission denied", str(p))

    monkeypatch.setattr(usdgonio.photometry, "read_photometry", failing_reader)
    assert_one_line_error(run("photometry", "inspect", locked), str(locked), "Permission denied")


# ---------------------------------------------------------------------------------- sample
def test_sample_matches_the_model_row_for_row(tiny, tmp_path):
    rng = np.random.default_rng(7)
    random_dirs = rng.normal(size=(200, 3))
    random_dirs /= np.linalg.norm(random_dirs, axis=1)[:, None]
    rows = DIRS + [tuple(repr(float(x)) for x in d) for d in random_dirs]
    d_csv = write_directions(tmp_path / "d.csv", rows)
    out = tmp_path / "out.csv"
    # bilinear interpolates the table: the frame can be checked against the nodes themselves
    result = run("photometry", "sample", tiny, "--directions", d_csv, "-o", out,
                 "--model", "bilinear")
    assert result.exit_code == 0, result.output
    header, data = read_output(out)
    assert header == ["dx", "dy", "dz", "candela"]
    assert len(data) == len(rows)
    # the direction text is echoed exactly as given, in the same order
    assert [r[:3] for r in data] == [[str(v) for v in row] for row in rows]
    dirs = np.array([[float(v) for v in row] for row in rows])
    expected = build_model("bilinear", tiny_photometry(tiny).table)(dirs)
    got = np.array([float(r[3]) for r in data])
    np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-9)
    # the frame (BRIEF §1): nadir -Z is gamma 0, C0 is +X, C90 is +Y
    table = tiny_photometry(tiny).table
    assert got[0] == pytest.approx(table.candela[0, 0], rel=1e-9)
    assert got[0] == pytest.approx(1000.0, rel=1e-9)
    assert got[3] == 0.0  # zenith: dark upper half
    i30 = int(np.flatnonzero(table.polar_deg == 30)[0])
    for k, c_deg, factor in ((4, 0, 1.25), (5, 90, 1.0), (6, 180, 0.75), (7, 270, 1.0)):
        j = int(np.flatnonzero(table.plane_deg == c_deg)[0])
        assert got[k] == pytest.approx(table.candela[j, i30], rel=1e-8)
        assert got[k] == pytest.approx(1000 * COS30 * factor, rel=1e-8)
    assert result.stderr.splitlines() == [f"usdgonio: warning: {tiny}: {TINY_WARNING}"]


def test_sample_model_option_and_default(tiny, tmp_path):
    d_csv = write_directions(tmp_path / "d.csv", DIRS)
    out_default = tmp_path / "default.csv"
    out_named = tmp_path / "named.csv"
    assert run("photometry", "sample", tiny, "--directions", d_csv, "-o", out_default
               ).exit_code == 0
    for name in MODEL_NAMES:
        result = run("photometry", "sample", tiny, "--directions", d_csv, "-o", out_named,
                     "--model", name)
        assert result.exit_code == 0, result.output
        _, data = read_output(out_named)
        expected = build_model(name, tiny_photometry(tiny).table)(np.array(DIRS, float))
        np.testing.assert_allclose([float(r[3]) for r in data], expected, rtol=1e-8,
                                   atol=1e-9)
    assert read_output(out_default) == read_output(tmp_path / "default.csv")
    _, default_rows = read_output(out_default)
    expected = build_model(DEFAULT_MODEL, tiny_photometry(tiny).table)(np.array(DIRS, float))
    np.testing.assert_allclose([float(r[3]) for r in default_rows], expected, rtol=1e-8)


def test_sample_normalises_with_one_warning(tiny, tmp_path):
    rows = [(0, 0, -2), (3, 0, 0), (0, 0, -1), (0.6, 0, -0.8), (1e-3, 0, -1e-3)]
    d_csv = write_directions(tmp_path / "d.csv", rows)
    out = tmp_path / "out.csv"
    result = run("photometry", "sample", tiny, "--directions", d_csv, "-o", out)
    assert result.exit_code == 0, result.output
    warnings = [ln for ln in result.stderr.splitlines() if str(d_csv) in ln]
    assert len(warnings) == 1
    assert warnings[0].startswith(f"usdgonio: warning: {d_csv}: 3 direction")
    _, data = read_output(out)
    assert [r[:3] for r in data] == [[str(v) for v in row] for row in rows]  # as given
    unit = np.array(rows, float) / np.linalg.norm(np.array(rows, float), axis=1)[:, None]
    expected = build_model(DEFAULT_MODEL, tiny_photometry(tiny).table)(unit)
    np.testing.assert_allclose([float(r[3]) for r in data], expected, rtol=1e-8)
    assert float(data[0][3]) == pytest.approx(1000.0, rel=1e-3)  # the nadir node, smoothed


def test_sample_accepts_spaces_crlf_bom_and_blank_lines(tiny, tmp_path):
    d_csv = tmp_path / "d.csv"
    d_csv.write_bytes("\ufeffdx, dy, dz\r\n0, 0, -1\r\n\r\n\t0,0,1\r\n\r\n".encode("utf-8"))
    out = tmp_path / "out.csv"
    result = run("photometry", "sample", tiny, "--directions", d_csv, "-o", out,
                 "--model", "bilinear")
    assert result.exit_code == 0, result.output
    assert out.read_text() == "dx,dy,dz,candela\n0,0,-1,1000\n0,0,1,0\n"


def test_sample_header_only_writes_header(tiny, tmp_path):
    d_csv = write_directions(tmp_path / "d.csv", [])
    out = tmp_path / "out.csv"
    assert run("photometry", "sample", tiny, "--directions", d_csv, "-o", out).exit_code == 0
    assert out.read_text() == "dx,dy,dz,candela\n"


@pytest.mark.parametrize("text, line, needle", [
    ("x,y,z\n0,0,-1\n", 1, "header"),
    ("dx,dy\n0,0\n", 1, "header"),
    ("0,0,-1\n1,0,0\n", 1, "header"),
    ("", 1, "empty"),
    ("dx,dy,dz\n0,0,-1\n1,0,abc\n", 3, "'abc'"),
    ("dx,dy,dz\n0,0,-1\n0,1,0\n\n1,,0\n", 5, "(empty)"),
    ("dx,dy,dz\n0,0,-1\n1,0\n", 3, "expected 3 values"),
    ("dx,dy,dz\n0,0,-1\n1,0,0,5\n", 3, "got 4"),
    ("dx,dy,dz\n1,0,0,5\n0,1,0,5\n", 2, "got 4"),
    ("dx,dy,dz\n0,0,-1\n0,0,0\n", 3, "zero"),
    ("dx,dy,dz\n0,0,-1\nnan,0,1\n", 3, "not finite"),
    ("dx,dy,dz\n0,0,-1\n1,inf,0\n", 3, "not finite"),
])
def test_sample_bad_csv(tiny, tmp_path, text, line, needle):
    d_csv = tmp_path / "dirs.csv"
    d_csv.write_text(text)
    out = tmp_path / "out.csv"
    before = fingerprint(d_csv), fingerprint(tiny)
    result = run("photometry", "sample", tiny, "--directions", d_csv, "-o", out)
    assert_one_line_error(result, f"{d_csv}:{line}:", needle)
    assert len(result.stderr.splitlines()) == 1  # the CSV is checked before the photometry
    assert not out.exists()
    assert sorted(f.name for f in tmp_path.iterdir()) == ["dirs.csv", "tiny.ies"]
    assert (fingerprint(d_csv), fingerprint(tiny)) == before


def test_sample_error_keeps_existing_output(tiny, tmp_path):
    d_csv = tmp_path / "dirs.csv"
    d_csv.write_text("dx,dy,dz\n0,0,-1\n1,0,zz\n")
    out = tmp_path / "out.csv"
    out.write_text("previous result\n")
    assert_one_line_error(run("photometry", "sample", tiny, "--directions", d_csv, "-o", out),
                          f"{d_csv}:3:")
    assert out.read_text() == "previous result\n"


def test_sample_unknown_model(tiny, tmp_path):
    d_csv = write_directions(tmp_path / "d.csv", DIRS)
    out = tmp_path / "out.csv"
    line = assert_one_line_error(run("photometry", "sample", tiny, "--directions", d_csv,
                                     "-o", out, "--model", "no-such-model"),
                                 "--model", "no-such-model")
    assert DEFAULT_MODEL in line  # the choices are listed
    assert not out.exists()


def test_sample_missing_inputs(tiny, tmp_path):
    out = tmp_path / "out.csv"
    missing_csv = tmp_path / "absent.csv"
    assert_one_line_error(run("photometry", "sample", tiny, "--directions", missing_csv,
                              "-o", out), str(missing_csv))
    missing_ies = tmp_path / "absent.ies"
    d_csv = write_directions(tmp_path / "d.csv", DIRS)
    assert_one_line_error(run("photometry", "sample", missing_ies, "--directions", d_csv,
                              "-o", out), str(missing_ies))
    assert not out.exists()
    assert_one_line_error(run("photometry", "sample", tiny, "-o", out), "--directions")


def test_sample_unwritable_output(tiny, tmp_path):
    d_csv = write_directions(tmp_path / "d.csv", DIRS)
    (tmp_path / "plain").write_text("a file, not a folder")
    out = tmp_path / "plain" / "dir" / "out.csv"   # missing folders are created, not this one
    assert_one_line_error(run("photometry", "sample", tiny, "--directions", d_csv, "-o", out),
                          str(out))
    assert_one_line_error(run("photometry", "sample", tiny, "--directions", d_csv,
                              "-o", tmp_path), str(tmp_path), "directory")


def test_output_may_not_overwrite_an_input(tiny, tmp_path):
    d_csv = write_directions(tmp_path / "d.csv", DIRS)
    before = fingerprint(d_csv), fingerprint(tiny)
    assert_one_line_error(run("photometry", "sample", tiny, "--directions", d_csv, "-o", d_csv),
                          str(d_csv), "input")
    assert_one_line_error(run("photometry", "plot", tiny, "-o", tiny), str(tiny), "input")
    assert (fingerprint(d_csv), fingerprint(tiny)) == before


def test_sample_a_million_directions(tiny, tmp_path):
    """A million rows go through in order, exactly echoed (the fast path; speed: bench/)."""
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(1_000_000, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    d_csv = tmp_path / "d.csv"
    np.savetxt(d_csv, dirs, delimiter=",", header="dx,dy,dz", comments="", fmt="%.17g")
    out = tmp_path / "out.csv"
    result = run("photometry", "sample", tiny, "--directions", d_csv, "-o", out,
                 "--model", "tabulated")
    assert result.exit_code == 0, result.output
    got = np.loadtxt(out, delimiter=",", skiprows=1)
    assert got.shape == (1_000_000, 4)
    np.testing.assert_array_equal(got[:, :3], dirs)  # %.17g text round-trips exactly
    expected = build_model("tabulated", tiny_photometry(tiny).table)(dirs)
    np.testing.assert_allclose(got[:, 3], expected, rtol=1e-8, atol=1e-9)


# ------------------------------------------------------------------------------------ plot
def test_plot_writes_a_png(tiny, tmp_path):
    out = tmp_path / "plot.png"
    before = fingerprint(tiny)
    result = run("photometry", "plot", tiny, "-o", out)
    assert result.exit_code == 0, result.output
    width, height = png_size(out)
    assert width > 1000 and 500 < height < width
    assert out.stat().st_size > 30_000
    assert fingerprint(tiny) == before
    assert sorted(f.name for f in tmp_path.iterdir()) == ["plot.png", "tiny.ies"]


def test_plot_errors(tiny, tmp_path):
    out = tmp_path / "plot.png"
    assert_one_line_error(run("photometry", "plot", tiny, "-o", out, "--model", "nope"), "nope")
    assert_one_line_error(run("photometry", "plot", tmp_path / "gone.ies", "-o", out),
                          "gone.ies")
    assert_one_line_error(run("photometry", "plot", tiny), "-o")
    assert not out.exists()


# ------------------------------------------------------------------------------- fileio
def test_atomic_write_failure_leaves_nothing(tmp_path):
    target = tmp_path / "result.csv"
    with pytest.raises(RuntimeError):
        with atomic_write(target) as f:
            f.write("partial")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_write(target) as f:
            f.write("partial")
            raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["result.csv"]
    with atomic_write(target) as f:
        f.write("new")
    assert target.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["result.csv"]
    mask = os.umask(0)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask


def test_read_directions_csv_reports_line_numbers(tmp_path):
    d = tmp_path / "d.csv"
    d.write_text("dx,dy,dz\n0,0,-1\n\n0,1,0\n1,x,0\n")
    with pytest.raises(CsvError) as err:
        read_directions_csv(d)
    assert str(err.value) == f"{d}:5: dy: not a number: 'x'"
    d.write_text("dx,dy,dz\n0,0,-1\n\n0,2,0\n")
    parsed = read_directions_csv(d)
    assert parsed.fields == ["0,0,-1", "0,2,0"]
    assert parsed.line_numbers.tolist() == [2, 4]
    assert parsed.n_normalised == 1
    np.testing.assert_allclose(parsed.directions, [[0, 0, -1], [0, 1, 0]])


# ------------------------------------------------------------------------- real IES files
@needs_ies_parser
@pytest.mark.parametrize("path", REAL_FILES, ids=lambda p: p.name)
def test_inspect_real_file_json(path):
    from usdgonio.photometry import read_photometry

    before = fingerprint(path)
    result = run("photometry", "inspect", path, "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)  # exactly one JSON object on stdout
    p = read_photometry(path)
    assert data == json.loads(json.dumps(p.summary()))
    assert data["format"] == "IES" and data["photometric_type"] == "C"
    assert data["flux_lm"] > 0
    assert data["flux_lm"] == pytest.approx(p.flux_lm, abs=1e-3)
    assert data["candela_max"] == pytest.approx(p.candela_max, abs=1e-3)
    assert fingerprint(path) == before


@needs_ies_parser
def test_inspect_real_files_known_headers():
    asa = json.loads(run("photometry", "inspect", ASA, "--json").stdout)
    assert asa["version"] == "LM-63-2002" and asa["absolute"] is False
    assert asa["rated_lumens"] == pytest.approx(13000.0)
    assert 0 < asa["lor"] <= 1.0
    bega = json.loads(run("photometry", "inspect", BEGA, "--json").stdout)
    assert bega["absolute"] is True and bega["rated_lumens"] is None and bega["lor"] is None
    assert (bega["n_vertical"], bega["n_horizontal"]) == (73, 37)
    human = run("photometry", "inspect", BEGA).stdout
    assert "absolute photometry" in human and "73 x 37" in human


@needs_ies_parser
@pytest.mark.parametrize("path", REAL_FILES, ids=lambda p: p.name)
def test_sample_real_file(path, tmp_path):
    from usdgonio.photometry import read_photometry

    p = read_photometry(path)
    rng = np.random.default_rng(11)
    dirs = rng.normal(size=(500, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    dirs[0] = (0.0, 0.0, -1.0)
    d_csv = tmp_path / "d.csv"
    np.savetxt(d_csv, dirs, delimiter=",", header="dx,dy,dz", comments="", fmt="%.17g")
    out = tmp_path / "out.csv"
    result = run("photometry", "sample", path, "--directions", d_csv, "-o", out,
                 "--model", "bilinear")
    assert result.exit_code == 0, result.output
    got = np.loadtxt(out, delimiter=",", skiprows=1)
    np.testing.assert_array_equal(got[:, :3], dirs)
    np.testing.assert_allclose(got[:, 3], build_model("bilinear", p.table)(dirs), rtol=1e-8,
                               atol=1e-9)
    # nadir: the table's gamma = 0 value (Type C: polar 0 of every plane)
    assert p.table.polar_deg[0] == 0.0
    assert got[0, 3] == pytest.approx(p.table.candela[0, 0], rel=1e-8)
    assert got[:, 3].max() <= p.candela_max * (1 + 1e-8)


@needs_ies_parser
@pytest.mark.parametrize("path", REAL_FILES, ids=lambda p: p.name)
def test_plot_real_file(path, tmp_path):
    out = tmp_path / f"{path.stem}.png"
    result = run("photometry", "plot", path, "-o", out)
    assert result.exit_code == 0, result.output
    assert png_size(out)[0] > 1000


# ------------------------------------------------------------------------------ subprocess
def _subprocess(*args, script=True):
    exe = shutil.which("usdgonio") if script else None
    command = [exe] if exe else [sys.executable, "-m", "usdgonio"]
    return subprocess.run(command + [str(a) for a in args], capture_output=True, text=True,
                          cwd=REPO, timeout=120)


@pytest.mark.skipif(shutil.which("usdgonio") is None,
                    reason="console script not installed (pip install -e .)")
def test_console_script_version():
    proc = subprocess.run(["usdgonio", "--version"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"usdgonio {usdgonio.__version__}"


def test_python_dash_m_version_and_error(tmp_path):
    proc = _subprocess("--version", script=False)
    assert proc.returncode == 0 and proc.stdout.strip() == f"usdgonio {usdgonio.__version__}"
    missing = tmp_path / "missing.ies"
    proc = _subprocess("photometry", "inspect", missing, script=False)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"usdgonio: error: {missing}: no such file"]
    assert proc.stdout == ""


def test_console_script_bad_model_and_missing_file(tmp_path):
    proc = _subprocess("photometry", "sample", ASA, "--directions", tmp_path / "d.csv",
                       "-o", tmp_path / "o.csv", "--model", "nope")
    assert proc.returncode == 2 and len(proc.stderr.splitlines()) == 1
    assert "nope" in proc.stderr and "Traceback" not in proc.stderr
    proc = _subprocess("photometry", "plot", tmp_path / "x.ies", "-o", tmp_path / "x.png")
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"usdgonio: error: {tmp_path / 'x.ies'}: no such file"]
    assert list(tmp_path.iterdir()) == []


@needs_ies_parser
def test_console_script_real_file_end_to_end(tmp_path):
    from usdgonio.photometry import read_photometry

    proc = _subprocess("photometry", "inspect", ASA, "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["flux_lm"] == pytest.approx(read_photometry(ASA).flux_lm,
                                                               abs=1e-3)
    d_csv = write_directions(tmp_path / "d.csv", DIRS)
    out = tmp_path / "out.csv"
    proc = _subprocess("photometry", "sample", ASA, "--directions", d_csv, "-o", out)
    assert proc.returncode == 0, proc.stderr
    got = np.loadtxt(out, delimiter=",", skiprows=1)
    expected = build_model(DEFAULT_MODEL, read_photometry(ASA).table)(np.array(DIRS, float))
    np.testing.assert_allclose(got[:, 3], expected, rtol=1e-8, atol=1e-9)
    png = tmp_path / "asa.png"
    proc = _subprocess("photometry", "plot", ASA, "-o", png)
    assert proc.returncode == 0, proc.stderr
    assert png_size(png)[0] > 1000
