"""Emissive surfaces: triangle meshes of uniform Lambertian luminance per triangle (UsdLux
MeshLightAPI meshes, materials with an ``emissiveColor``), in the direct term of every receiver.

An :class:`EmissiveMesh` emits from the front of each triangle (both faces when
``double_sided``) the luminance ``luminance[t]`` [cd/m^2] in every direction. Unshadowed, the
illuminance at a receiver is Lambert's contour integral per triangle (exact for a uniform
Lambertian polygon, :func:`radiosity.analytic.polygon_illuminance` vectorised); a triangle the
receiver's plane cuts is clipped to the receiver's front half-space (exact too).
Visibility is the integrand-weighted fraction of :data:`VISIBILITY_SAMPLES` points (area-
stratified over the mesh) seen from the receiver, probed first with :data:`PROBE_SAMPLES` of
them: soft shadows, as for area luminaires (:mod:`radiosity.area`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .analytic import clip_polygon, polygon_illuminance

__all__ = ["EmissiveMesh", "VISIBILITY_SAMPLES", "PROBE_SAMPLES"]

VISIBILITY_SAMPLES = 64
PROBE_SAMPLES = 8
_BLOCK = 1 << 19


def _contour(x: np.ndarray, n: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(k, T) illuminance factor (E / L) of triangles ``tri (T, 3, 3)`` at receivers ``x, n``
    (k, 3), for the whole triangle (no clipping): ``1/2 sum_e angle_e (n . unit(a x b))``."""
    a = tri[None, :, :, :] - x[:, None, None, :]                  # (k, T, 3, 3)
    b = np.roll(a, -1, axis=2)
    c = np.cross(a, b)
    lc = np.linalg.norm(c, axis=-1)
    dot = np.einsum("ktvc,ktvc->ktv", a, b)
    ang = np.arctan2(lc, dot)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(lc > 0, np.einsum("ktvc,kc->ktv", c, n) / lc, 0.0)
    return 0.5 * (ang * g).sum(axis=-1)


@dataclass(eq=False)
class EmissiveMesh:
    """Emitting triangles (module doc). ``points (V, 3)`` world metres, ``triangles (T, 3)``,
    ``luminance (T,)`` cd/m^2; ``light_link``, ``shadow_link``, ``metadata`` as for luminaires."""

    name: str
    points: np.ndarray
    triangles: np.ndarray
    luminance: np.ndarray
    double_sided: bool = False
    light_link: Callable[[str], bool] | None = None
    shadow_link: Callable[[str], bool] | None = None
    metadata: dict = field(default_factory=dict)
    receivers: int = 0

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, float).reshape(-1, 3)
        self.triangles = np.asarray(self.triangles, np.int64).reshape(-1, 3)
        lum = np.broadcast_to(np.asarray(self.luminance, float), (len(self.triangles),))
        tri = self.points[self.triangles]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(cross, axis=1)
        keep = (area > 0) & (lum > 0)
        self._tri = tri[keep]
        self._lum = np.array(lum[keep])
        self._area = area[keep]
        self._normal = cross[keep] / (2.0 * area[keep])[:, None]
        self.luminance = np.array(lum)
        w = self._area / max(self._area.sum(), 1e-300)
        self.position = (self._tri.mean(axis=1) * w[:, None]).sum(axis=0) if len(w) else np.zeros(3)
        lo, hi = (self.points.min(axis=0), self.points.max(axis=0)) if len(self.points) else (0, 0)
        self.size_m = float(np.linalg.norm(np.asarray(hi) - np.asarray(lo)))
        self._samples = self._stratified(VISIBILITY_SAMPLES)
        self._probe = self._stratified(PROBE_SAMPLES)

    @property
    def flux_lm(self) -> float:
        """Luminous flux [lm] leaving the front faces (pi L A; both faces if double-sided)."""
        return float(np.pi * (self._lum * self._area).sum() * (2 if self.double_sided else 1))

    def _stratified(self, m: int):
        """``m`` points spread over the mesh by area (deterministic): (points, normals, tri idx,
        areas they stand for)."""
        if not len(self._area):
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int), np.zeros(0)
        cum = np.cumsum(self._area * self._lum)
        total = cum[-1]
        q = (np.arange(m) + 0.5) / m * total
        t = np.minimum(np.searchsorted(cum, q), len(cum) - 1)
        # a low-discrepancy point inside each chosen triangle (square-root mapping)
        r1 = ((np.arange(m) * 0.618034) % 1.0)
        r2 = ((np.arange(m) * 0.754878) % 1.0)
        s = np.sqrt(r1)
        bary = np.column_stack([1 - s, s * (1 - r2), s * r2])
        pts = np.einsum("mv,mvc->mc", bary, self._tri[t])
        return pts, self._normal[t], t, np.full(m, total / m)

    def _emitting_side(self, x: np.ndarray) -> np.ndarray:
        """(k, T) +1/-1 for the side of each triangle the receiver is on (0: behind, one-sided)."""
        side = np.einsum("tc,ktc->kt", self._normal, x[:, None, :] - self._tri[None, :, 0, :])
        if self.double_sided:
            return np.sign(side)
        return (side > 0).astype(float)

    def illuminance(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Unshadowed illuminance [lux] at receivers (module doc)."""
        x = np.asarray(points, float).reshape(-1, 3)
        n = np.asarray(normals, float).reshape(-1, 3)
        out = np.zeros(len(x))
        T = len(self._lum)
        if T == 0:
            return out
        step = max(1, _BLOCK // (9 * T))
        for s in range(0, len(x), step):
            sl = slice(s, s + step)
            xs, ns = x[sl], n[sl]
            f = _contour(xs, ns, self._tri)
            on = self._emitting_side(xs) != 0
            # clip where the receiver's plane cuts a triangle
            h = np.einsum("ktvc,kc->ktv", self._tri[None] - xs[:, None, None, :], ns)
            cut = (h.min(axis=-1) < 0) & (h.max(axis=-1) > 0) & on
            f = np.abs(f)
            f = np.where(h.max(axis=-1) <= 0, 0.0, f)
            for k, t in zip(*np.nonzero(cut)):
                poly = clip_polygon(self._tri[t], xs[k], ns[k])
                f[k, t] = _polygon_factor(xs[k], ns[k], poly)
            out[sl] = (np.where(on, f, 0.0) * self._lum[None, :]).sum(axis=1)
        return out

    def _pointwise(self, x, n, pts, nrm, tri_idx, wts):
        d = pts[None, :, :] - x[:, None, :]
        r2 = np.einsum("kmc,kmc->km", d, d)
        r = np.sqrt(r2)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = d / r[..., None]
            cos_r = np.maximum(0.0, np.einsum("kmc,kc->km", u, n))
            cos_s = -np.einsum("kmc,mc->km", u, nrm)
            cos_s = np.abs(cos_s) if self.double_sided else np.maximum(0.0, cos_s)
            f = np.where(r2 > 0, self._lum[tri_idx][None] * cos_r * cos_s * wts[None] / r2, 0.0)
        return f

    def direct(self, points, normals, occluders, double_sided=False, eval_points=None):
        """Shadowed illuminance [lux] at receivers and how many are lit by the mesh."""
        x = np.asarray(points, float).reshape(-1, 3)
        xe = x if eval_points is None else np.asarray(eval_points, float).reshape(x.shape)
        n = np.asarray(normals, float).reshape(-1, 3)
        ds = np.broadcast_to(np.asarray(double_sided, bool), (len(x),))
        if ds.any():  # face the emitter's centre
            flip = ds & (np.einsum("ij,ij->i", n, self.position - xe) < 0)
            n = np.where(flip[:, None], -n, n)
        e = self.illuminance(xe, n)
        lit = np.flatnonzero(e > 0)
        if occluders is not None and len(lit):
            e[lit] *= self._visibility(x[lit], xe[lit], n[lit], occluders)
        self.receivers += len(lit)
        return e, len(lit)

    def _visibility(self, x, xe, n, occluders):
        vis = np.ones(len(x))

        def fraction(idx, sample):
            pts, nrm, tri_idx, wts = sample
            f = self._pointwise(xe[idx], n[idx], pts, nrm, tri_idx, wts)
            rk, jk = np.nonzero(f > 0)
            free = np.zeros(f.shape)
            if len(rk):
                blocked = occluders.occluded(x[idx][rk], pts[jk], origin_normals=n[idx][rk],
                                             target_normals=nrm[jk])
                free[rk, jk] = ~blocked
            tot = f.sum(axis=1)
            live = (f > 0).sum(axis=1)
            nfree = ((f > 0) * free).sum(axis=1)
            v = np.where(tot > 0, (f * free).sum(axis=1) / np.where(tot > 0, tot, 1.0), 1.0)
            return v, live, nfree

        step = max(1, _BLOCK // VISIBILITY_SAMPLES)
        for s in range(0, len(x), step):
            idx = np.arange(s, min(s + step, len(x)))
            _, live, nfree = fraction(idx, self._probe)
            vis[idx] = np.where(nfree == live, 1.0, 0.0)
            mixed = (nfree > 0) & (nfree < live)
            if mixed.any():
                vis[idx[mixed]] = fraction(idx[mixed], self._samples)[0]
        return vis


def _polygon_factor(x, n, poly) -> float:
    return polygon_illuminance(x, n, poly, 1.0) if len(poly) >= 3 else 0.0
