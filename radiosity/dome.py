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
* otherwise a **deterministic adaptive quadrature** of the hemisphere about n (no random
  numbers: the same receiver always gets the same value, and neighbouring receivers with one
  normal see the same directions, so a refinement oracle comparing nearby values sees the
  light's variation, not sampling noise). The hemisphere is cut into ``n_a x 2 n_a`` cells
  uniform in ``(theta, phi)`` (:meth:`DomeLuminaire.grid`), each weighted by its exact
  cosine-weighted solid angle, ``(sin^2 theta_1 - sin^2 theta_0) dphi / 2 pi``; rays are traced
  to the cells' corners and a cell's value is the mean of its corners' ``L V``. A cell is
  split in four, to ``depth`` levels, where its corners disagree (:func:`_split`): some see sky
  and some not (a shadow edge, an opening's rim), their luminances differ by more than
  :data:`SPLIT_RANGE`, or -- on the first split only -- their rays hit differently oriented
  surfaces (a crease or silhouette, behind which a thin opening seen edge-on can hide). The
  neighbours of a split base cell, and all four children when one of them disagrees, are split
  too: an opening's corner can poke into a cell between its corners. Openings that fall
  between the corners of an unsplit cell are missed (the method's bias; README).
  ``E = pi sum_cells w_c mean(L V at its corners)``. A ray that leaves the scene (hits
  nothing) sees the sky.

Lightmaps (:meth:`DomeLuminaire.direct_texels`): the quadrature at a lattice of texels
``lattice_m`` apart, interpolated within each chart as the indirect light is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["DomeLuminaire", "latlong_lookup"]

#: Receivers x directions per block.
_BLOCK = 1 << 20
#: A cell whose corner luminances differ by more than this share of the largest is split.
SPLIT_RANGE = 0.25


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


def _split(corners: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """Cells to split: some corners see light and some not (a shadow edge, the rim of an
    opening), their luminances differ by more than :data:`SPLIT_RANGE` of the largest, or their
    rays hit differently oriented surfaces (a crease or silhouette between them, behind which a
    thin opening can hide: a window seen edge-on from beside it)."""
    hi = corners.max(-1)
    lo = corners.min(-1)
    light = (hi > 0) & ((lo <= 0) | (hi - lo > SPLIT_RANGE * hi))
    return light if codes is None else light | (codes.min(-1) != codes.max(-1))


def _weight(a0, da):
    """Cosine-weighted share of the hemisphere between ``theta = a0 pi/2`` and
    ``(a0 + da) pi/2``, per unit of ``b``: ``sin^2`` of the one minus of the other."""
    return np.sin(0.5 * math.pi * (a0 + da)) ** 2 - np.sin(0.5 * math.pi * a0) ** 2


def _surface_codes(occluders) -> np.ndarray:
    """Orientation class (n_triangles,) of each occluder triangle: the dominant axis and sign
    of its normal (0..5), computed once per occluder set."""
    codes = getattr(occluders, "_dome_codes", None)
    if codes is None:
        p = occluders._p0[occluders._tri]
        nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        axis = np.abs(nrm).argmax(1)
        codes = (2 * axis + (nrm[np.arange(len(nrm)), axis] > 0)).astype(np.int8)
        occluders._dome_codes = codes
    return codes


def _children(corner: np.ndarray, new: np.ndarray) -> np.ndarray:
    """Corner values (m, 4 kids, 4) of a cell's four children from its corners (m, 4) and the
    values at its new points (m, 5): edge midpoints (a+, b0) (a1, b+) (a+, b1) (a0, b+) and
    centre."""
    c00, c10, c11, c01 = corner.T
    eb0, ea1, eb1, ea0, c = new.T
    return np.stack([np.stack([c00, eb0, c, ea0], -1), np.stack([eb0, c10, ea1, c], -1),
                     np.stack([c, ea1, c11, eb1], -1), np.stack([ea0, c, eb1, c01], -1)], 1)


@dataclass(eq=False)
class DomeLuminaire:
    """A dome light (module doc).

    name : identifier (the prim path); scale : luminance [cd/m^2] of a uniform dome, or of a
    map value of 1; image : optional (H, W) lat-long relative luminance; rotation : (3, 3)
    light-local to world; samples : base cells of the hemisphere quadrature (``n_a x 2 n_a``);
    depth : levels a cell whose corners disagree is split to; lattice_m : lightmap sample
    spacing [m] (:meth:`direct_texels`); resolution : relative difference between the values of
    nearby receivers that the quadrature cannot resolve (its discrete split decisions), which a
    refinement oracle must not read as variation. ``light_link``, ``shadow_link``,
    ``metadata`` as for point luminaires; ``receivers`` and ``rays`` count the work done.
    """

    name: str
    scale: float
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    image: np.ndarray | None = None
    samples: int = 128  # the solve sets its quality's (radiosity.quality.Quality.dome_samples)
    depth: int = 4      # ... and its dome_depth
    lattice_m: float = 0.1  # ... and its dome_lattice_m
    resolution: float = 0.03  # ... and its dome_resolution
    light_link: Callable[[str], bool] | None = None
    shadow_link: Callable[[str], bool] | None = None
    metadata: dict = field(default_factory=dict)
    size_m: float = 0.0
    receivers: int = 0
    rays: int = 0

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
            e[idx] += self._estimate(x[idx], -n[idx], occluders)
        self.receivers += len(x)
        return e, len(x)

    def direct_texels(self, points, normals, rows, cols, group, texel_size: float, occluders,
                      double_sided=False):
        """Shadowed illuminance [lux] at lightmap texels and the count of exact receivers: the
        quadrature at a lattice of texels ``lattice_m`` apart, interpolated within each chart
        ``group`` (``rows``, ``cols``: image coordinates) and refined at chart rims, at the foot
        of geometry standing on the surface and where neighbouring samples disagree -- the
        indirect light's texel gather (:func:`radiosity.hr.texel_gather.gather_texels`):
        light from a dome varies over the scale of what hides it, not of a texel."""
        from types import SimpleNamespace

        from .hr.texel_gather import gather_texels

        x = np.asarray(points, float).reshape(-1, 3)
        n = np.asarray(normals, float).reshape(-1, 3)
        spacing = max(1, int(round(self.lattice_m / max(float(texel_size), 1e-12))))
        sol = SimpleNamespace(occluders=occluders)
        counted = [0]

        def exact(_sol, p, nn, **_kw):
            counted[0] += len(p)
            return self._estimate(np.asarray(p, float), np.asarray(nn, float), occluders)

        e = gather_texels(sol, x, n, rows, cols, group, spacing=spacing, exact=exact)
        ds = np.broadcast_to(np.asarray(double_sided, bool), (len(x),))
        if ds.any():
            i = np.flatnonzero(ds)
            e[i] += gather_texels(sol, x[i], -n[i], np.asarray(rows)[i], np.asarray(cols)[i],
                                  np.asarray(group)[i], spacing=spacing, exact=exact)
        self.receivers += counted[0]
        return e, len(x)

    def grid(self) -> tuple[int, int]:
        """Base cells ``(n_a, n_b)`` of the quadrature: ``n_b = 2 n_a``, about ``samples`` cells."""
        n_a = max(2, int(round(math.sqrt(max(1, self.samples) / 2.0))))
        return n_a, 2 * n_a

    def _rays(self, x, n, frame, r, a, b, occluders):
        """Luminance times visibility (m,) from receivers ``r`` toward the points ``(a, b)``,
        and the orientation code of what each ray hit: ``a = theta / (pi / 2)`` about the
        normal, ``b = phi / 2 pi`` (module doc); ``frame`` (k, 3, 3): rows e1, e2, n."""
        st = np.sin(0.5 * math.pi * a)
        local = np.stack([st * np.cos(2.0 * math.pi * b), st * np.sin(2.0 * math.pi * b),
                          np.cos(0.5 * math.pi * a)], -1)
        d = np.einsum("mi,mij->mj", local, frame[r])
        if occluders is None:
            return self.luminance(d), np.full(len(r), -1, np.int8)
        t, prim = occluders.intersect(x[r], d, origin_normals=n[r])
        self.rays += len(r)
        out = np.zeros(len(r))
        sky = np.flatnonzero(np.isinf(t))  # a ray that leaves the scene sees the sky
        out[sky] = self.luminance(d[sky])
        return out, np.where(prim >= 0, _surface_codes(occluders)[np.maximum(prim, 0)], -1)

    def _estimate(self, x: np.ndarray, n: np.ndarray, occluders) -> np.ndarray:
        """Adaptive quadrature of the cosine-weighted hemisphere (module doc), per receiver."""
        out = np.zeros(len(x))
        if len(x) == 0:
            return out
        if self.image is None and occluders is None:
            return np.full(len(x), math.pi * float(self.scale))
        n_a, n_b = self.grid()
        nv = (n_a + 1) * n_b
        helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        e1 = np.cross(n, helper)
        e1 /= np.linalg.norm(e1, axis=1)[:, None]
        frame = np.stack([e1, np.cross(n, e1), n], 1)
        ga, gb = np.meshgrid(np.arange(n_a + 1) / n_a, np.arange(n_b) / n_b, indexing="ij")
        step = max(1, _BLOCK // (4 * nv))
        for s in range(0, len(x), step):
            idx = np.arange(s, min(s + step, len(x)))
            k = len(idx)
            r = np.repeat(idx, nv)
            val, code = self._rays(x, n, frame, r, np.tile(ga.ravel(), k),
                                   np.tile(gb.ravel(), k), occluders)
            # corners (k, n_a, n_b, 4) in the order (a0 b0) (a1 b0) (a1 b1) (a0 b1); b wraps
            cv, cc = (np.stack([v[:, :-1], v[:, 1:], np.roll(v[:, 1:], -1, 2),
                                np.roll(v[:, :-1], -1, 2)], -1)
                      for v in (val.reshape(k, n_a + 1, n_b), code.reshape(k, n_a + 1, n_b)))
            mixed = _split(cv, cc)
            # and their neighbours: an opening's corner can poke into a cell between its corners
            near = mixed.copy()
            near[:, 1:] |= mixed[:, :-1]
            near[:, :-1] |= mixed[:, 1:]
            mixed = near | np.roll(near, 1, 2) | np.roll(near, -1, 2)
            w = _weight(np.arange(n_a)[None, :, None] / n_a, 1.0 / n_a) / n_b  # (1, n_a, 1)
            out[idx] = (w * np.where(mixed, 0.0, cv.mean(-1))).sum((1, 2))
            kk, ii, jj = np.nonzero(mixed)
            self._refine(x, n, frame, idx[kk], ii / n_a, jj / n_b, 1.0 / n_a, 1.0 / n_b,
                         cv[kk, ii, jj], cc[kk, ii, jj], occluders, out)
        return math.pi * out

    def _refine(self, x, n, frame, r, a0, b0, da, db, cv, cc, occluders, out) -> None:
        """Split the cells whose corners disagree into four, to ``depth`` levels; a cell still
        mixed at the last level takes the mean of its corners (module doc)."""
        for level in range(self.depth):
            if len(r) == 0:
                return
            ha, hb = 0.5 * da, 0.5 * db
            # new points: the edge midpoints (a+, b0) (a1, b+) (a+, b1) (a0, b+), the centre
            pa = np.stack([a0 + ha, a0 + da, a0 + ha, a0, a0 + ha], 1)
            pb = np.stack([b0, b0 + hb, b0 + db, b0 + hb, b0 + hb], 1)
            m, mc = self._rays(x, n, frame, np.repeat(r, 5), pa.ravel(), pb.ravel() % 1.0,
                               occluders)
            kids, kc = (_children(p, q.reshape(-1, 5)) for p, q in ((cv, m), (cc, mc)))
            ka = np.stack([a0, a0 + ha, a0 + ha, a0], 1)
            kb = np.stack([b0, b0, b0 + hb, b0 + hb], 1)
            w = _weight(ka, ha) * hb
            # creases only split the first level: enough to catch an opening seen edge-on
            mixed = _split(kids, kc if level == 0 else None)
            mixed |= mixed.any(1, keepdims=True)  # all four, for the same reason
            np.add.at(out, r, (w * np.where(mixed, 0.0, kids.mean(-1))).sum(1))
            mi, mk = np.nonzero(mixed)
            w = w[mi, mk]
            r, a0, b0, da, db = r[mi], ka[mi, mk], kb[mi, mk], ha, hb
            cv, cc = kids[mi, mk], kc[mi, mk]
        if len(r):
            np.add.at(out, r, w * cv.mean(-1))
