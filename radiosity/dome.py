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

**Portals** (UsdLux ``PortalLight``, :class:`Portal`): rectangles through which the dome's light
enters an interior (a window). A dome with portals lights a receiver on the transmitting side of
any portal (its local -Z half-space) **only through its portals**, as renderers use them: the
integral over the hemisphere becomes one over each portal's rectangle,

    E(x) = sum_portals integral over the rectangle of L(w) V(x, w) max(0, n . w) (w . z) / r^2 dA

(``w`` toward the point ``y`` of the portal, ``r = |y - x|``, ``z`` the portal's +Z), computed
as the rectangle's exact ``E / L`` (Lambert's contour integral, clipped to the receiver's
half-space: exact for a uniform sky) times the integrand-weighted mean of ``L V`` over a
Gauss-Legendre tensor rule in the angles under which the receiver sees the rectangle (so the
``1/r^2`` peak of a close receiver is absorbed), of order along each side from the area
lights' error bound (:func:`radiosity.area.gauss_order`, the light's ``target``; 2 to
:data:`radiosity.area.VISIBILITY_ORDER`). A ray toward a node sees the sky if it leaves the
scene (a portal over a wall, or beyond an overhang, lets nothing through). Rays to the
rectangle's corners and to the nodes probe the visibility; where they disagree, a midpoint rule
of :data:`radiosity.area.VISIBILITY_ORDER` cells (in the same angles) along the longer side,
those a shadow edge crosses split 4 x 4, gives the weighted mean of ``L V`` (soft shadows of
window frames; the rim of an opening smaller than its portal). Receivers on the other side
of every portal (outside) keep the hemisphere quadrature. Portals are assumed not to overlap as
seen from a receiver (each one's light is added); :func:`overlapping_portals` finds the pairs
that do (a duplicated portal, or one on each face of a thick wall), which the summary names.

Lightmaps (:meth:`DomeLuminaire.direct_texels`): the quadrature at a lattice of texels
``lattice_m`` apart, interpolated within each chart as the indirect light is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["DomeLuminaire", "Portal", "latlong_lookup", "overlapping_portals"]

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


def _rect_factor(x: np.ndarray, n: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """(k,) illuminance per unit luminance ``E / L`` [sr] (pi times the form factor) of a uniform
    Lambertian quadrilateral ``corners (4, 3)`` at
    receivers ``x, n`` (k, 3): Lambert's contour integral ``1/2 |sum_e angle_e n . unit(a x b)|``
    over the quadrilateral clipped to each receiver's front half-space (Sutherland-Hodgman,
    vectorised: up to 8 vertices, a slot without a vertex repeats the last one, a degenerate
    edge adding nothing)."""
    h = np.einsum("kvc,kc->kv", corners[None] - x[:, None], n)
    slots, valid = [], []
    for i in range(4):
        j = (i + 1) % 4
        hi, hj = h[:, i], h[:, j]
        slots.append(np.broadcast_to(corners[i], x.shape))
        valid.append(hi >= 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.where(hi != hj, hi / (hi - hj), 0.0)
        slots.append(corners[i] + f[:, None] * (corners[j] - corners[i]))
        valid.append(hi * hj < 0)
    poly = np.stack(slots, 1)
    ok = np.stack(valid, 1)
    # slots without a vertex repeat the last one (cyclically: the last valid one first)
    last = poly[np.arange(len(x)), 7 - np.argmax(ok[:, ::-1], axis=1)]
    for m in range(8):
        poly[:, m] = np.where(ok[:, m, None], poly[:, m], last)
        last = poly[:, m]
    a = poly - x[:, None]
    b = np.roll(a, -1, axis=1)
    c = np.cross(a, b)
    lc = np.linalg.norm(c, axis=-1)
    ang = np.arctan2(lc, np.einsum("kvc,kvc->kv", a, b))
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(lc > 0, np.einsum("kvc,kc->kv", c, n) / lc, 0.0)
    return np.where(ok.any(1), 0.5 * np.abs((ang * g).sum(1)), 0.0)


def _children(corner: np.ndarray, new: np.ndarray) -> np.ndarray:
    """Corner values (m, 4 kids, 4) of a cell's four children from its corners (m, 4) and the
    values at its new points (m, 5): edge midpoints (a+, b0) (a1, b+) (a+, b1) (a0, b+) and
    centre."""
    c00, c10, c11, c01 = corner.T
    eb0, ea1, eb1, ea0, c = new.T
    return np.stack([np.stack([c00, eb0, c, ea0], -1), np.stack([eb0, c10, ea1, c], -1),
                     np.stack([c, ea1, c11, eb1], -1), np.stack([ea0, c, eb1, c01], -1)], 1)


@dataclass(frozen=True, eq=False)
class Portal:
    """A dome's portal (UsdLux ``PortalLight``): a rectangle [m, world] of centre ``centre`` and
    edges ``u`` (its width, local X) and ``v`` (its height, local Y); ``z`` is the unit normal
    of its sky side (local +Z): light passes through it along ``-z``."""

    name: str
    centre: np.ndarray
    u: np.ndarray
    v: np.ndarray
    z: np.ndarray

    @classmethod
    def from_corners(cls, name: str, centre, u, v, z_hint) -> "Portal":
        """A portal from its centre and edges [m]; its sky side is the one of ``z_hint``."""
        u, v = np.asarray(u, float), np.asarray(v, float)
        z = np.cross(u, v)
        norm = float(np.linalg.norm(z))
        if not norm > 0:
            raise ValueError(f"{name}: a portal needs a width and a height > 0")
        z = z / norm * (1.0 if float(np.dot(z, z_hint)) >= 0 else -1.0)
        return cls(name, np.asarray(centre, float), u, v, z)

    @property
    def area(self) -> float:
        return float(np.linalg.norm(np.cross(self.u, self.v)))

    @property
    def extents(self) -> tuple[float, float]:
        return float(np.linalg.norm(self.u)), float(np.linalg.norm(self.v))

    def transmits_to(self, x: np.ndarray, n: np.ndarray) -> np.ndarray:
        """(k,) receivers on the transmitting side (-z) of the portal's plane; a receiver in the
        plane counts when it faces that side (its light through the portal is then 0)."""
        s = (x - self.centre) @ self.z
        tol = 1e-9 * max(self.extents)
        return (s < -tol) | ((s <= tol) & (n @ self.z <= 0))

    def distance(self, x: np.ndarray) -> np.ndarray:
        """(k,) distance [m] of points to the rectangle."""
        rel = x - self.centre
        su, sv = self.extents
        lu, lv = rel @ (self.u / su), rel @ (self.v / sv)
        du = np.maximum(np.abs(lu) - 0.5 * su, 0.0)
        dv = np.maximum(np.abs(lv) - 0.5 * sv, 0.0)
        return np.sqrt(du * du + dv * dv + (rel @ self.z) ** 2)

    def points(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Points (..., 3) at the parameters ``s, t`` in [0, 1]."""
        return (self.centre + (np.asarray(s)[..., None] - 0.5) * self.u
                + (np.asarray(t)[..., None] - 0.5) * self.v)


def _shared_share(a: Portal, b: Portal, occluders=None, n: int = 5) -> float:
    """Largest share of the rays from a probe receiver through ``b``'s nodes that also cross
    ``a`` toward the sky (and, given ``occluders``, leave the scene): light that each portal's
    integral counts. The probes sit inside ``b`` (3 x 3 points offset along ``-z`` by 1e-3,
    1/4 and 1 of its larger extent), on the transmitting side of both; ``n x n`` nodes."""
    s = (np.arange(n) + 0.5) / n
    nodes = b.points(*np.meshgrid(s, s, indexing="ij")).reshape(-1, 3)
    t9 = np.array([0.1, 0.5, 0.9])
    face = b.points(*np.meshgrid(t9, t9, indexing="ij")).reshape(-1, 3)
    probes = np.concatenate([face - f * max(b.extents) * b.z for f in (1e-3, 0.25, 1.0)])
    inward = np.broadcast_to(-b.z, probes.shape)
    probes = probes[a.transmits_to(probes, inward) & b.transmits_to(probes, inward)]
    if len(probes) == 0:
        return 0.0
    d = nodes[None] - probes[:, None]                    # (probes, nodes, 3) toward b
    dz = d @ a.z
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((a.centre - probes) @ a.z)[:, None] / dz    # ray parameter at a's plane
    t = np.where((dz > 0) & np.isfinite(t) & (t > 0), t, np.nan)
    rel = probes[:, None] + t[..., None] * d - a.centre
    su, sv = a.extents
    both = (np.abs(rel @ (a.u / su)) <= 0.5 * su) & (np.abs(rel @ (a.v / sv)) <= 0.5 * sv)
    if occluders is not None and both.any():
        i, j = np.nonzero(both)
        hit, _ = occluders.intersect(probes[i], d[i, j] / np.linalg.norm(d[i, j], axis=1)[:, None])
        both[i[np.isfinite(hit)], j[np.isfinite(hit)]] = False
    return float(both.mean(axis=1).max())


def overlapping_portals(portals, occluders=None) -> dict[tuple[str, str], float]:
    """Pairs of portals whose light a receiver would count twice, ``{(name, name): share}``:
    the largest share (0..1] of one portal's rays, from probes just inside it, that also cross
    the other (:func:`_shared_share`, both ways; with ``occluders``, only rays that leave the
    scene). A duplicated portal, or one on each face of a thick wall, overlaps."""
    out = {}
    portals = list(portals)
    for i, a in enumerate(portals):
        for b in portals[i + 1:]:
            share = max(_shared_share(a, b, occluders), _shared_share(b, a, occluders))
            if share > 0:
                out[(a.name, b.name)] = share
    return out


@dataclass(eq=False)
class DomeLuminaire:
    """A dome light (module doc).

    name : identifier (the prim path); scale : luminance [cd/m^2] of a uniform dome, or of a
    map value of 1; image : optional (H, W) lat-long relative luminance; rotation : (3, 3)
    light-local to world; samples : base cells of the hemisphere quadrature (``n_a x 2 n_a``);
    depth : levels a cell whose corners disagree is split to; lattice_m : lightmap sample
    spacing [m] (:meth:`direct_texels`); resolution : relative difference between the values of
    nearby receivers that the quadrature cannot resolve (its discrete split decisions), which a
    refinement oracle must not read as variation; portals : :class:`Portal` s (module doc);
    target : relative error target of the integral over a portal. ``light_link``, ``shadow_link``,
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
    portals: tuple = ()
    target: float = 1e-3  # the solve sets its quality's area_target
    portal_open: dict = field(default_factory=dict)
    portal_overlap: dict | None = None
    size_m: float = 0.0
    receivers: int = 0
    rays: int = 0

    def __post_init__(self) -> None:
        self.rotation = np.asarray(self.rotation, float).reshape(3, 3)
        if self.image is not None:
            self.image = np.asarray(self.image, float)
        # a position far overhead: code that asks which side of a surface a light is on
        self.position = self.rotation @ np.array([0.0, 1e9, 0.0])
        self.portals = tuple(self.portals)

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
        """Illuminance [lux] per receiver: through the portals on whose transmitting side it
        lies, else the hemisphere quadrature (module doc)."""
        if not self.portals or len(x) == 0:
            return self._hemisphere(x, n, occluders)
        inside = np.zeros(len(x), bool)
        for p in self.portals:
            inside |= p.transmits_to(x, n)
        if self.portal_overlap is None and occluders is not None:
            self.portal_overlap = overlapping_portals(self.portals, occluders)
        out = np.zeros(len(x))
        i = np.flatnonzero(inside)
        for p in self.portals:
            out[i] += self._through(p, x[i], n[i], occluders)
        o = np.flatnonzero(~inside)
        if len(o):
            out[o] = self._hemisphere(x[o], n[o], occluders)
        return out

    def describe(self) -> str:
        """One line for the summary: the quadrature, rays per receiver, each portal's open
        share (:meth:`open_share`), portals whose light is counted twice
        (:func:`overlapping_portals`)."""
        per = self.rays / max(1, self.receivers)
        if not self.portals:
            na, nb = self.grid()
            return (f"dome ({na} x {nb} cells split {self.depth} levels, {per:.0f} rays per "
                    f"receiver)")
        shares = ", ".join(f"{p.name} {100 * self.portal_open[p.name]:.0f} % open"
                           if p.name in self.portal_open else p.name for p in self.portals)
        twice = "".join(f"; {a} and {b} overlap, up to {100 * f:.0f} % of the light through one "
                        "counted twice" for (a, b), f in (self.portal_overlap or {}).items())
        return (f"dome through {len(self.portals)} portal(s): {shares}; {per:.0f} rays per "
                f"receiver{twice}")

    def open_share(self, p: Portal, occluders) -> float:
        """Share of a portal's area through which rays from just inside it (its -z side) leave
        the scene, from 16 strata along its longer side: 1 for a portal that matches its
        opening, less for one larger than its opening, 0 for one over a wall (which then lets
        no light through). Kept in ``portal_open`` for the summary."""
        from .area import VISIBILITY_ORDER, _mid01

        su, sv = p.extents
        mu = max(1, round(VISIBILITY_ORDER * su / max(su, sv)))
        mv = max(1, round(VISIBILITY_ORDER * sv / max(su, sv)))
        s, t = (a.ravel() for a in np.meshgrid(_mid01(mu)[0], _mid01(mv)[0], indexing="ij"))
        start = p.points(s, t) - 1e-3 * max(su, sv) * p.z
        hit, _ = occluders.intersect(start, np.broadcast_to(p.z, start.shape))
        share = float(np.isinf(hit).mean())
        self.portal_open[p.name] = share
        return share

    def _through(self, p: Portal, x: np.ndarray, n: np.ndarray, occluders) -> np.ndarray:
        """Illuminance [lux] through one portal (module doc): the rectangle's exact ``E / L``
        (Lambert's contour integral, clipped to the receiver's half-space) times the
        integrand-weighted mean of ``L V`` over a Gauss rule in the angles under which the
        receiver sees the rectangle's sides (:meth:`_angular_map`), receivers grouped by its
        orders."""
        from .area import VISIBILITY_ORDER, _gauss01, gauss_order

        out = np.zeros(len(x))
        if occluders is not None and p.name not in self.portal_open:
            self.open_share(p, occluders)
        factor = _rect_factor(x, n, p.points(np.array([0, 1, 1, 0.0]), np.array([0, 0, 1, 1.0])))
        live = np.flatnonzero(factor > 0)
        if len(live) == 0:
            return out
        x, n, factor = x[live], n[live], factor[live]
        su, sv = p.extents
        d = np.maximum(p.distance(x), 1e-3 * max(su, sv))
        nu, nv = (np.clip(gauss_order(e, d, self.target), 2, VISIBILITY_ORDER) for e in (su, sv))
        key = nu * 1000 + nv
        big = max(su, sv)
        strata = (max(1, round(VISIBILITY_ORDER * su / big)),
                  max(1, round(VISIBILITY_ORDER * sv / big)))
        # the probe's corners, a hair inside the rectangle (its rim is an opening's edge)
        eps = 1e-4
        corners = np.array([[eps, eps], [1 - eps, eps], [1 - eps, 1 - eps], [eps, 1 - eps]])
        mean = np.zeros(len(x))
        for k in np.unique(key):
            g = np.flatnonzero(key == k)
            (tu, wu), (tv, wv) = _gauss01(k // 1000), _gauss01(k % 1000)
            ta, tb = (a.ravel() for a in np.meshgrid(tu, tv, indexing="ij"))
            w0 = np.outer(wu, wv).ravel()
            step = max(1, _BLOCK // (len(w0) + 4))
            for b in range(0, len(g), step):
                r = g[b:b + step]
                st, jac = self._angular_map(p, x[r], ta[None], tb[None])
                f, lum = self._portal_kernel(p, x[r], n[r], st)
                f *= w0 * jac
                tot = f.sum(1)
                mean[r] = (f * lum).sum(1) / np.where(tot > 0, tot, 1.0)
                if occluders is None:
                    continue
                probe = np.concatenate([st, np.broadcast_to(corners, (len(r), 4, 2))], 1)
                vis = self._sky(p, x[r], n[r], probe, occluders)
                mean[r] *= vis.all(1)
                mixed = np.flatnonzero(vis.any(1) & ~vis.all(1))
                if len(mixed):  # a penumbra
                    rm = r[mixed]
                    mean[rm] = self._penumbra(p, x[rm], n[rm], *strata, occluders)
        out[live] = factor * mean
        return out

    @staticmethod
    def _angular_map(p: Portal, x, ta, tb) -> tuple[np.ndarray, np.ndarray]:
        """The portal's parameters ``(k, J, 2)`` (s, t in [0, 1]) and the Jacobian ``(k, J)`` at
        points ``ta, tb (k, J)`` of the unit square of angles, per receiver: ``a = atan((u -
        u_x) / h)`` along the width (``u_x`` the receiver's foot on the portal's plane, ``h``
        its height above it), then ``b = atan((v - v_x) / (h sec a))`` along the height, so
        ``du dv = h^2 sec^3 a sec^2 b da db`` absorbs the ``1 / r^2`` peak of a receiver close
        to the portal and a few nodes resolve the directions it sees (up to a common factor)."""
        rel = x - p.centre
        h = np.maximum(-(rel @ p.z), 1e-9 * max(p.extents))[:, None]
        su, sv = p.extents
        fu, fv = (rel @ (p.u / su))[:, None], (rel @ (p.v / sv))[:, None]
        a0, a1 = np.arctan((-0.5 * su - fu) / h), np.arctan((0.5 * su - fu) / h)
        a = a0 + (a1 - a0) * ta
        hv = h / np.cos(a)
        b0, b1 = np.arctan((-0.5 * sv - fv) / hv), np.arctan((0.5 * sv - fv) / hv)
        b = b0 + (b1 - b0) * tb
        st = np.stack([np.clip((fu + h * np.tan(a)) / su + 0.5, 0.0, 1.0),
                       np.clip((fv + hv * np.tan(b)) / sv + 0.5, 0.0, 1.0)], -1)
        return st, (a1 - a0) * h / np.cos(a) ** 2 * (b1 - b0) * hv / np.cos(b) ** 2

    def _penumbra(self, p: Portal, x, n, mu: int, mv: int, occluders) -> np.ndarray:
        """(k,) integrand-weighted mean of ``L V`` over a midpoint rule of ``mu x mv`` cells in
        the angles (:meth:`_angular_map`); a cell whose visibility differs from a neighbour's
        (a shadow edge crosses it) is replaced by 4 x 4 sub-cells."""
        k = len(x)
        ta, tb = (np.broadcast_to(a.ravel(), (k, mu * mv)) for a in np.meshgrid(
            (np.arange(mu) + 0.5) / mu, (np.arange(mv) + 0.5) / mv, indexing="ij"))
        st, jac = self._angular_map(p, x, ta, tb)
        f, lum = self._portal_kernel(p, x, n, st)
        vis = self._sky(p, x, n, st, occluders)
        den = (f * jac).reshape(k, mu, mv)
        num = den * (lum * vis).reshape(k, mu, mv)
        v = vis.reshape(k, mu, mv)
        edge = np.zeros(v.shape, bool)
        du, dv = v[:, 1:] != v[:, :-1], v[:, :, 1:] != v[:, :, :-1]
        edge[:, 1:] |= du
        edge[:, :-1] |= du
        edge[:, :, 1:] |= dv
        edge[:, :, :-1] |= dv
        r, i, j = np.nonzero(edge)
        if len(r):
            q = (np.arange(4) + 0.5) / 4
            qa, qb = (a.ravel() for a in np.meshgrid(q, q, indexing="ij"))
            sa = (i[:, None] + qa[None]) / mu
            sb = (j[:, None] + qb[None]) / mv
            st, jac = self._angular_map(p, x[r], sa, sb)
            f, lum = self._portal_kernel(p, x[r], n[r], st)
            w = f * jac / 16.0
            den[r, i, j] = w.sum(1)
            num[r, i, j] = (w * lum * self._sky(p, x[r], n[r], st, occluders)).sum(1)
        tot = den.sum((1, 2))
        return num.sum((1, 2)) / np.where(tot > 0, tot, 1.0)

    def _portal_kernel(self, p: Portal, x, n, st) -> tuple[np.ndarray, np.ndarray]:
        """(k, J) ``max(0, n.w) (w.z) / r^2`` [1/m^2] from receivers toward the portal's points
        at parameters ``st (k, J, 2)``, and the luminance [cd/m^2] arriving along those
        directions."""
        dv = p.points(st[..., 0], st[..., 1]) - x[:, None]
        r2 = np.maximum(np.einsum("kjc,kjc->kj", dv, dv), 1e-300)
        w = dv / np.sqrt(r2)[..., None]
        cos_r = np.maximum(0.0, np.einsum("kjc,kc->kj", w, n))
        cos_p = np.maximum(0.0, w @ p.z)
        return cos_r * cos_p / r2, self.luminance(w)

    def _sky(self, p: Portal, x, n, st, occluders) -> np.ndarray:
        """(k, J) whether the ray from each receiver through the portal's point at parameters
        ``st (k, J, 2)`` leaves the scene (sees the sky)."""
        k, j = st.shape[:2]
        dv = p.points(st[..., 0], st[..., 1]) - x[:, None]
        dv = dv / np.linalg.norm(dv, axis=2, keepdims=True)
        tt, _ = occluders.intersect(np.repeat(x, j, 0), dv.reshape(-1, 3),
                                    origin_normals=np.repeat(n, j, 0))
        self.rays += k * j
        return np.isinf(tt).reshape(k, j)

    def _hemisphere(self, x: np.ndarray, n: np.ndarray, occluders) -> np.ndarray:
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
