"""Test helpers shared by several test files (plain functions; fixtures live in conftest.py)."""

from __future__ import annotations

import numpy as np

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


def rect_grid(o, u, v, nu, nv) -> np.ndarray:
    """(2 nu nv, 3, 3) triangles of the parallelogram o + s u + t v [m] (front = u x v)."""
    o, u, v = (np.asarray(a, float) for a in (o, u, v))
    s = np.arange(nu)[:, None] / nu
    t = np.arange(nv)[None, :] / nv
    a = (o + s[..., None] * u + t[..., None] * v).reshape(-1, 3)
    b, c, d = a + u / nu, a + u / nu + v / nv, a + v / nv
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
