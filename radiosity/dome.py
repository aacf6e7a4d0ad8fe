"""Dome lights: radiance [cd/m^2] arriving from every direction of an infinitely distant sphere,
occluded by the scene (UsdLux DomeLight; daylight through openings).

A :class:`DomeLuminaire` has a luminance ``scale`` [cd/m^2] times an optional lat-long map of
relative luminance (``image``, (H, W), linear; its Rec. 709 luminance) in its light-local frame:
the pole is local **+Y**, longitude 0 looks along local +Z and +pi/2 along +X, the image's top
row is latitude +pi/2 and its left column longitude +pi (UsdLux DomeLight, OpenEXR lat-long;
``research/usd.md`` §2.3a). ``rotation`` maps light-local to world (engine, Z-up) directions.

Illuminance at a receiver with unit normal ``n``:

    E(x) = integral over the hemisphere of n of  L(w) V(x, w) (n . w) dw

* no occluders and a uniform dome: ``E = pi L`` exactly;
* otherwise a stratified cosine-weighted estimate over ``samples`` directions per receiver
  (``sqrt(samples/2) x 2 sqrt(samples/2)`` strata in (cos^2 theta, phi), each jittered and the
  pattern turned about n by a per-receiver angle, both from ``seed`` and the receiver's index,
  so results are deterministic): ``E = pi / N sum_k L(w_k) V_k``. A ray that leaves the scene
  (hits nothing) sees the sky. Unoccluded, the estimate is exact for a uniform dome.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["DomeLuminaire", "latlong_lookup"]

#: Receivers x directions per block.
_BLOCK = 1 << 20


def latlong_lookup(image: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a lat-long map (H, W) at light-local unit directions ``(..., 3)``."""
    h, w = image.shape
    lat = np.arcsin(np.clip(local[..., 1], -1.0, 1.0))
    lon = np.arctan2(local[..., 0], local[..., 2])
    u = (math.pi - lon) / (2.0 * math.pi) * w - 0.5          # pixel centres at i + 0.5
    v = (0.5 * math.pi - lat) / math.pi * h - 0.5
    i0 = np.floor(u)
    j0 = np.clip(np.floor(v), 0, h - 1)
    fu = u - i0
    fv = np.clip(v - j0, 0.0, 1.0)
    i0 = i0.astype(int) % w
    i1 = (i0 + 1) % w
    j0 = j0.astype(int)
    j1 = np.minimum(j0 + 1, h - 1)
    top = image[j0, i0] * (1 - fu) + image[j0, i1] * fu
    bot = image[j1, i0] * (1 - fu) + image[j1, i1] * fu
    return top * (1 - fv) + bot * fv


@dataclass(eq=False)
class DomeLuminaire:
    """A dome light (module doc).

    name : identifier (the prim path); scale : luminance [cd/m^2] of a uniform dome, or of a
    map value of 1; image : optional (H, W) lat-long relative luminance; rotation : (3, 3)
    light-local to world; samples : directions per receiver; seed : of the strata jitter.
    ``light_link``, ``shadow_link``, ``metadata`` as for point luminaires.
    """

    name: str
    scale: float
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    image: np.ndarray | None = None
    samples: int = 512  # the solve sets its quality's (radiosity.quality.Quality.dome_samples)
    seed: int = 0
    light_link: Callable[[str], bool] | None = None
    shadow_link: Callable[[str], bool] | None = None
    metadata: dict = field(default_factory=dict)
    size_m: float = 0.0
    receivers: int = 0

    def __post_init__(self) -> None:
        self.rotation = np.asarray(self.rotation, float).reshape(3, 3)
        if self.image is not None:
            self.image = np.asarray(self.image, float)
        # a position far overhead: code that asks which side of a surface a light is on
        self.position = self.rotation @ np.array([0.0, 1e9, 0.0])

    def luminance(self, world_dirs: np.ndarray) -> np.ndarray:
        """Luminance [cd/m^2] arriving from world unit directions ``(..., 3)``."""
        if self.image is None:
            return np.full(world_dirs.shape[:-1], float(self.scale))
        local = world_dirs @ self.rotation
        return float(self.scale) * latlong_lookup(self.image, local)

    def mean_luminance(self) -> float:
        """Mean luminance over the sphere [cd/m^2] (solid-angle weighted)."""
        if self.image is None:
            return float(self.scale)
        h = self.image.shape[0]
        lat = math.pi / 2 - (np.arange(h) + 0.5) * math.pi / h
        wts = np.cos(lat)
        return float(self.scale) * float((self.image.mean(axis=1) * wts).sum() / wts.sum())

    def illuminance(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Unshadowed illuminance [lux] (every direction of the receiver's hemisphere seen)."""
        return self._estimate(np.asarray(points, float).reshape(-1, 3),
                              np.asarray(normals, float).reshape(-1, 3), None)

    def direct(self, points, normals, occluders, double_sided=False, eval_points=None):
        """Shadowed illuminance [lux] at receivers and their count; double-sided receivers
        gather the side their normal faces (a dome is on both sides of every surface)."""
        x = np.asarray(points, float).reshape(-1, 3)
        n = np.asarray(normals, float).reshape(-1, 3)
        e = self._estimate(x, n, occluders)
        ds = np.broadcast_to(np.asarray(double_sided, bool), (len(x),))
        if ds.any():
            idx = np.flatnonzero(ds)
            e[idx] += self._estimate(x[idx], -n[idx], occluders, salt=1)
        self.receivers += len(x)
        return e, len(x)

    def _directions(self, n: np.ndarray, index: np.ndarray, salt: int) -> np.ndarray:
        """(k, N, 3) stratified cosine-weighted directions about each normal."""
        n_theta = max(1, int(round(math.sqrt(self.samples / 2.0))))
        n_phi = max(1, int(round(self.samples / n_theta)))
        rng = np.random.default_rng([int(self.seed), int(salt),
                                     int(index[0]) if len(index) else 0, len(index)])
        k = len(n)
        i = np.arange(n_theta)[None, :, None]
        j = np.arange(n_phi)[None, None, :]
        a = ((i + rng.random((k, n_theta, n_phi))) / n_theta).reshape(k, -1)  # sin^2 theta
        b = ((j + rng.random((k, n_theta, n_phi))) / n_phi).reshape(k, -1) + rng.random((k, 1))
        sin_t = np.sqrt(a)
        cos_t = np.sqrt(np.clip(1.0 - a, 0.0, 1.0))
        phi = 2.0 * math.pi * b
        helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        e1 = np.cross(n, helper)
        e1 /= np.linalg.norm(e1, axis=1)[:, None]
        e2 = np.cross(n, e1)
        return ((sin_t * np.cos(phi))[..., None] * e1[:, None]
                + (sin_t * np.sin(phi))[..., None] * e2[:, None] + cos_t[..., None] * n[:, None])

    def _estimate(self, x: np.ndarray, n: np.ndarray, occluders, salt: int = 0) -> np.ndarray:
        out = np.zeros(len(x))
        if len(x) == 0:
            return out
        if self.image is None and occluders is None:
            return np.full(len(x), math.pi * float(self.scale))
        m = max(1, self.samples)
        step = max(1, _BLOCK // m)
        for s in range(0, len(x), step):
            idx = np.arange(s, min(s + step, len(x)))
            d = self._directions(n[idx], idx, salt)
            lum = self.luminance(d)
            if occluders is not None:
                k, m_ = d.shape[:2]
                origins = np.repeat(x[idx], m_, axis=0)
                t, _ = occluders.intersect(origins, d.reshape(-1, 3),
                                           origin_normals=np.repeat(n[idx], m_, axis=0))
                lum = lum * np.isinf(t).reshape(k, m_)
            out[idx] = math.pi * lum.mean(axis=1)
        return out
