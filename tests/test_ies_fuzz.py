"""Property tests of the IES reader: damaged or odd input either reads into a sane Photometry or
raises PhotometryError, never anything else."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from usdgonio.errors import PhotometryError
from usdgonio.photometry.ies import read_ies
from usdgonio.photometry.model import Photometry

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "ies"
GENERATED = Path(__file__).resolve().parent / "data" / "photometry"

JUNK = [b"nan", b"-1", b"1e999", b"0", b"999999999", b"1e9", b"abc", b"\x00", b"\x1a", b"END",
        b"TILT=NONE", b"TILT=INCLUDE", b"-0", b"1e-320", b"360", b"90", b"180", b"-90", b",",
        b"3", b"2", b"1.5", b".", b"-", b"+", b"\r", b"\n", b"\xff\xfe", b"[MORE]", b"1e308"]
TOKEN = re.compile(rb"[^\s,]+")


def check_outcome(path: Path) -> None:
    """The property: a sane Photometry, or a PhotometryError naming the file."""
    try:
        p = read_ies(path)
    except PhotometryError as err:
        assert err.path == str(path)
        assert str(err).startswith(str(path))
        return
    assert isinstance(p, Photometry)
    cd = p.table.candela
    assert np.all(np.isfinite(cd)) and np.all(cd >= 0)
    flux = p.flux_lm
    assert np.isfinite(flux) and flux >= 0
    assert np.isfinite(p.scale) and p.scale >= 0
    assert p.values.shape == (len(p.horizontal_deg), len(p.vertical_deg))
    assert all(isinstance(w, str) for w in p.warnings)
    p.summary()


@pytest.fixture(scope="session")
def fuzz_pool(request, tmp_path_factory) -> tuple[list[bytes], Path]:
    """Corpus IES files (when the corpus is present) plus the hand-written fixtures, and a
    scratch folder holding the tilt file the fixtures refer to."""
    try:
        corpus_dir = request.getfixturevalue("corpus_dir")
        files = [f for f in sorted((corpus_dir / "ies").glob("*")) if f.suffix.lower() == ".ies"]
    except pytest.skip.Exception:
        files = []
    files += sorted(FIXTURES.glob("*.ies"))
    files += sorted((GENERATED / "ies").glob("*.ies"))  # every edition, type and TILT form
    scratch = tmp_path_factory.mktemp("ies_fuzz")
    shutil.copytree(FIXTURES / "tilt", scratch / "tilt")
    shutil.copy(GENERATED / "ies" / "c_1995.tilt", scratch)
    return [f.read_bytes() for f in files], scratch


def mutate(data: st.DataObject, raw: bytes) -> bytes:
    kind = data.draw(st.sampled_from(["flip", "truncate", "delete", "duplicate", "insert",
                                      "replace", "swap_lines"]), label="mutation")
    if not raw:
        return raw
    if kind == "flip":
        buf = bytearray(raw)
        for _ in range(data.draw(st.integers(1, 8), label="flips")):
            i = data.draw(st.integers(0, len(buf) - 1), label="at")
            buf[i] = data.draw(st.integers(0, 255), label="byte")
        return bytes(buf)
    if kind == "truncate":
        return raw[:data.draw(st.integers(0, len(raw) - 1), label="keep")]
    if kind == "swap_lines":
        lines = raw.split(b"\n")
        i = data.draw(st.integers(0, len(lines) - 1), label="i")
        j = data.draw(st.integers(0, len(lines) - 1), label="j")
        lines[i], lines[j] = lines[j], lines[i]
        return b"\n".join(lines)
    spans = [m.span() for m in TOKEN.finditer(raw)]
    if not spans:
        return raw
    # bias toward the number stream: most tokens are there anyway
    k = data.draw(st.integers(0, len(spans) - 1), label="token")
    a, b = spans[k]
    if kind == "delete":
        n = data.draw(st.integers(1, 5), label="n")
        end = spans[min(k + n, len(spans)) - 1][1]
        return raw[:a] + raw[end:]
    if kind == "duplicate":
        return raw[:b] + b" " + raw[a:b] + raw[b:]
    junk = data.draw(st.sampled_from(JUNK), label="junk")
    if kind == "insert":
        return raw[:a] + junk + b" " + raw[a:]
    return raw[:a] + junk + raw[b:]  # replace


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_mutated_files_read_or_raise_photometry_error(fuzz_pool, data):
    pool, scratch = fuzz_pool
    raw = pool[data.draw(st.integers(0, len(pool) - 1), label="file")]
    for _ in range(data.draw(st.integers(1, 3), label="rounds")):
        raw = mutate(data, raw)
    path = scratch / "mutant.ies"
    path.write_bytes(raw)
    check_outcome(path)


NUMBERS = st.one_of(
    st.integers(-400, 400).map(str),
    st.floats(-1e4, 1e4, allow_nan=False).map(lambda x: f"{x:.6g}"),
    st.sampled_from(["0", "90", "180", "360", "-90", "270", "-1", "1", "2", "3", "nan", "1e400",
                     "x", "1.10000", "0.0", ".5"]),
)


@st.composite
def synthetic_ies(draw) -> str:
    """Structurally plausible files: mostly valid headers and angle lists (so that the table
    builders are reached), each field replaced by a random number now and then."""

    def field(valid: str) -> str:
        return draw(NUMBERS) if draw(st.integers(0, 9)) == 0 else valid

    version = draw(st.sampled_from(["", "IESNA91\n", "IESNA:LM-63-1995\n", "IESNA:LM-63-2002\n",
                                    "IES:LM-63-2019\n", "IESNA:junk\n"]))
    ptype = draw(st.sampled_from(["1", "1", "1", "2", "3"]))
    vertical_sets = {
        "1": [[0, 45, 90], [0, 90, 180], [90, 135, 180], [0, 30, 60, 90, 120, 150], [10, 20]],
        "2": [[-90, 0, 90], [0, 45, 90], [-60, -30, 0, 30, 60]],
        "3": [[-90, 0, 90], [0, 45, 90], [-60, -30, 0, 30, 60]],
    }
    horizontal_sets = {
        "1": [[0], [0, 90], [0, 90, 180], [90, 180, 270], [0, 90, 180, 270, 360], [0, 120, 240],
              [0, 45], [30], [10, 350], [0, 10, 20]],
        "2": [[0, 45, 90], [-90, 0, 90], [0, 30], [0, 90], [10, 90]],
        "3": [[0, 45, 90], [-90, 0, 90], [-180, 0, 180], [0, 90]],
    }
    vertical = [field(str(a)) for a in draw(st.sampled_from(vertical_sets[ptype]))]
    horizontal = [field(str(a)) for a in draw(st.sampled_from(horizontal_sets[ptype]))]
    n_v, n_h = len(vertical), len(horizontal)
    values = draw(st.lists(st.one_of(st.integers(0, 5000).map(str),
                                     st.floats(0, 1e6).map(lambda x: f"{x:.6g}"),
                                     st.just("0"), NUMBERS),
                           min_size=n_v * n_h, max_size=n_v * n_h))
    tilt = draw(st.sampled_from(["NONE", "NONE", "INCLUDE\n1 2 0 90 1 0.5",
                                 "INCLUDE\n2 3 0 45 90 1 1 1", "tilt/mh_base_up.tlt",
                                 "missing.tlt"]))
    record1 = [field("1"), field(draw(st.sampled_from(["-1", "1000", "0"]))), field("1"),
               field(str(n_v)), field(str(n_h)), field(ptype),
               field(draw(st.sampled_from(["1", "2"]))), field("0.5"), field("-0.2"), field("0")]
    record2 = [field("1"), field(draw(st.sampled_from(["1", "1.10000", "0.9"]))), field("20")]
    extra = draw(st.lists(NUMBERS, max_size=2))
    sep = draw(st.sampled_from([" ", "\n", ",", "\r\n", "\t", " , ", "\r"]))
    numbers = sep.join(record1 + record2 + vertical + horizontal + values + extra)
    return f"{version}[TEST] fuzz\nTILT={tilt}\n{numbers}\n"


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(text=synthetic_ies())
def test_synthetic_files_read_or_raise_photometry_error(fuzz_pool, text):
    _, scratch = fuzz_pool
    path = scratch / "synthetic.ies"
    path.write_text(text, encoding="latin-1", newline="")
    check_outcome(path)
