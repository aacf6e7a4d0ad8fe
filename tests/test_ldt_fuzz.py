"""Property test: a mutated EULUMDAT file is either read into a sane table or rejected with a
PhotometryError, never anything else (no other exception, no NaN, no negative candela)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from usdgonio.errors import PhotometryError
from usdgonio.photometry import Photometry
from usdgonio.photometry.ldt import read_ldt

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "ldt"
GENERATED = Path(__file__).resolve().parent / "data" / "photometry" / "ldt"

#: Small seeds: the synthetic Isym 3 file, plus small corpus files of each Isym when present.
_CORPUS_SEEDS = ["TX045251.LDT", "eulumdatpy_sample5_ERCO.ldt",
                 "4058075580695_FL_MAX_LUM_1200W_757_ASYM_50X110WAL.ldt",
                 "eulumdatpy_sample10_Waldmann.ldt", "luxpy_erco_33499000_1xqt32_230w.ldt"]


def _seeds() -> list[bytes]:
    seeds = [(FIXTURES / "isym3_asymmetric.ldt").read_bytes(),
             (FIXTURES / "isym3_bom_crlf.ldt").read_bytes()]
    seeds += [p.read_bytes() for p in sorted(GENERATED.glob("*.ldt"))]   # every Isym
    env = os.environ.get("USDGONIO_PHOTOMETRY")   # as tests/conftest.py
    root = Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "photometry"
    corpus = root / "ldt"
    seeds += [(corpus / name).read_bytes() for name in _CORPUS_SEEDS if (corpus / name).is_file()]
    return seeds


SEEDS = _seeds()

JUNK = [b"", b" ", b"nan", b"NaN", b"inf", b"-inf", b"1e999", b"-1", b"-0", b"0", b"1e9",
        b"999999999", b"1000000000000", b"abc", b"1,5,5", b"1.2.3", b"\x00", b"\xff\xfe",
        b"2.5e-400", b"-1e-9", b"7", b"24", b"3", b"4", b"180", b"360", b"\x1a", b"1_000"]


@st.composite
def mutated_ldt(draw) -> bytes:
    """A seed file with 1-4 mutations: line deletion, duplication, swap, junk number, byte
    flip, truncation."""
    data = draw(st.sampled_from(SEEDS))
    for _ in range(draw(st.integers(1, 4))):
        lines = data.split(b"\n")
        op = draw(st.sampled_from(["delete", "duplicate", "swap", "junk", "flip", "truncate"]))
        i = draw(st.integers(0, max(len(lines) - 1, 0)))
        if op == "delete" and lines:
            del lines[i]
        elif op == "duplicate" and lines:
            lines.insert(i, lines[i])
        elif op == "swap" and lines:
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "junk" and lines:
            lines[i] = draw(st.sampled_from(JUNK))
        data = b"\n".join(lines)
        if op == "flip" and data:
            k = draw(st.integers(0, len(data) - 1))
            data = data[:k] + bytes([draw(st.integers(0, 255))]) + data[k + 1:]
        elif op == "truncate":
            data = data[:draw(st.integers(0, len(data)))]
    return data


@pytest.fixture(scope="module")
def fuzz_path(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("ldt_fuzz") / "mutated.ldt"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=mutated_ldt())
def test_mutated_file_is_read_or_rejected_cleanly(fuzz_path, data):
    fuzz_path.write_bytes(data)
    try:
        p = read_ldt(fuzz_path)
    except PhotometryError as err:
        assert str(err).startswith(str(fuzz_path))
        assert err.message
        return
    assert isinstance(p, Photometry)
    cd = p.table.candela
    assert np.all(np.isfinite(cd)) and cd.min() >= 0
    assert math.isfinite(p.flux_lm) and p.flux_lm >= 0
    assert math.isfinite(p.scale) and p.scale > 0
    assert np.all(np.isfinite(p.values)) and p.values.min() >= 0
