"""Test helpers shared by several test files (plain functions; fixtures live in conftest.py)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from radiosity.gonio.table import AngularTable
from usdgonio.photometry.model import Photometry


def tiny_photometry(path: str = "tiny.ies", warnings: list[str] | None = None) -> Photometry:
    """A Type C luminaire, 10 deg x 30 deg grid: I = 1000 cos g (1 + 0.5 sin g cos C) below the
    horizon [cd], dark above; brighter toward C0 (+X) than C180."""
    gamma = np.arange(0.0, 181.0, 10.0)
    planes = np.arange(0.0, 361.0, 30.0)
    g, c = np.meshgrid(np.radians(gamma), np.radians(planes))
    cd = np.where(gamma[None, :] <= 90.0, 1000.0 * np.cos(g) * (1 + 0.5 * np.sin(g) * np.cos(c)),
                  0.0)
    cd = np.clip(cd, 0.0, None)
    return Photometry(path=str(path), format="IES", version="LM-63-2002", photometric_type="C",
                      symmetry="none", vertical_deg=gamma, horizontal_deg=planes, values=cd,
                      scale=1.0, table=AngularTable(gamma, planes, cd), rated_lumens=4000.0,
                      opening_m=(0.3, 0.3, 0.0), warnings=list(warnings or []))


def fibonacci_sphere(n: int) -> np.ndarray:
    """n nearly uniform unit directions."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def rect_grid(o, u, v, nu, nv) -> np.ndarray:
    """(2 nu nv, 3, 3) triangles of the parallelogram o + s u + t v [m] (front = u x v)."""
    o, u, v = (np.asarray(a, float) for a in (o, u, v))
    s = np.arange(nu)[:, None] / nu
    t = np.arange(nv)[None, :] / nv
    a = (o + s[..., None] * u + t[..., None] * v).reshape(-1, 3)
    b, c, d = a + u / nu, a + u / nu + v / nv, a + v / nv
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


# --- photometry files: the generated corpus (always there) and the measured one (an extra)

#: tests/data/photometry, written by tests/photometry_corpus.py
GENERATED_PHOTOMETRY = Path(__file__).resolve().parent / "data" / "photometry"


def photometry_corpus_root() -> Path:
    """Directory of the measured photometry corpus (manifest.json, ies/, ldt/): shared/photometry
    beside the repository clone, or ``USDGONIO_PHOTOMETRY``."""
    env = os.environ.get("USDGONIO_PHOTOMETRY")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "photometry"


CORPUS_SKIP_REASON = ("real-corpus extra: the measured photometry corpus is not at {root} (set "
                      "USDGONIO_PHOTOMETRY to run it); the generated corpus tests/data/photometry "
                      "covers every format variant")


def photometry_files(generated: list[str], corpus: list[str]) -> list:
    """``pytest.param`` paths: generated-corpus files, then measured-corpus files (those skip
    with :data:`CORPUS_SKIP_REASON` when the measured corpus is absent)."""
    root = photometry_corpus_root()
    present = (root / "manifest.json").is_file()
    params = [pytest.param(GENERATED_PHOTOMETRY / rel, id=f"generated:{Path(rel).name}")
              for rel in generated]
    params += [pytest.param(root / rel, id=f"corpus:{Path(rel).name}", marks=pytest.mark.skipif(
        not present, reason=CORPUS_SKIP_REASON.format(root=root))) for rel in corpus]
    return params
