"""Area luminaires: emitters with a surface, integrated over it per receiver (issue 12).

A :class:`AreaLuminaire` is a :class:`~radiosity.lights.PointLuminaire` (its ``intensity`` is the
far-field distribution, candela toward light-local directions) plus an :class:`EmitterShape` in
its light-local frame [m]. Every surface point ``y`` (area element ``dA``, outward normal
``n_y``) sends toward a light-local unit direction ``w`` the intensity

    dI(y, w) = scale * I(w) * g(y, w) dA,    g = max(0, n_y . w) / A_proj(w)   (closed / curved)
                                             g = 1 / A                          (flat shapes)

where ``A_proj(w) = integral of max(0, n_y . w) dA`` is the shape's projected area toward ``w``.
Summed over the surface, the intensity in every direction is exactly the far-field ``I(w)``:
this is the convention of Radiance's ``ies2rad`` for measured luminous openings (brightness =
candela / projected area), and it is also UsdLux's luminance rule, since a UsdLux area light's
far-field intensity is its luminance times its projected area (``usdgonio.usd.usdlux``), so
``dI = L(w) max(0, n.w) dA``. A flat shape with ``A_proj = A |w_z|`` gives ``g = 1/A`` (a flat
measured opening emits from both faces what the table holds in each hemisphere).

Direct illuminance at a receiver ``x`` with unit normal ``n``:

    E(x) = sum_j scale I(w_j) g_j a_j max(0, -n . w_j) / r_j^2 * V(x, y_j),  w_j = (x - y_j) / r_j

over quadrature nodes ``y_j`` of weight ``a_j``. **Order.** Each face is a tensor rule (Gauss-
Legendre along lengths and radii, the periodic trapezoid rule around circles) whose order along a
parameter of extent ``s`` follows the error bound of Gauss quadrature for an integrand analytic
in an ellipse: the nearest singularity of ``1/r^2`` lies at the receiver's distance ``d`` from
the face, so ``err <= C rho^(-2n)`` with ``rho = 2d/s + sqrt((2d/s)^2 + 1)``; ``C`` was measured
(:data:`ORDER_CONSTANT`, ``bench/lights/order_constant.py``; tests check the bound against closed
forms). **Switch.** Receivers farther than :attr:`AreaLuminaire.switch_m` from the centre use the
point model (one shadow ray); the switch distance is *measured* per light: the smallest distance
(in multiples of the size) beyond which the point model and the area integral agree within
``target / 2`` on 1000 receivers all around the light. **Visibility** is sampled over the
opening: a probe of rays to each face's corners (rim points of round faces); where the probe
rays disagree, a midpoint rule of :data:`VISIBILITY_ORDER` strata along each face's longer
parameter (proportionally fewer along the shorter) weighted by the integrand (a ratio
estimator), so area sources cast soft shadows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .lights import PointLuminaire

__all__ = ["Face", "EmitterShape", "AreaLuminaire", "is_area", "gauss_order", "ORDER_CONSTANT",
           "VISIBILITY_ORDER", "DEFAULT_TARGET", "set_targets", "rect_shape", "disk_shape",
           "sphere_shape", "cylinder_shape", "box_shape", "luminaire_bodies"]

#: Measured constant of the Gauss error bound ``err <= C rho^(-2n)`` (relative to the face's
#: illuminance; see the module doc).
ORDER_CONSTANT = 25.0
#: Largest order per parameter (receivers closer than ~1 % of a face's size to it saturate it).
MAX_ORDER = 48
#: Allowed orders (receivers are grouped by their orders).
_ORDERS = np.array([1, 2, 3, 4, 5, 6, 8, 10, 12, 16, 20, 24, 32, 40, 48])
#: Visibility nodes along a face's longer parameter where the probe finds a penumbra.
VISIBILITY_ORDER = 16
#: Default relative target of the near-field integration (the solve sets its quality's).
DEFAULT_TARGET = 1e-3
#: Distances (in sizes) tried when measuring the switch to the point model.
_SWITCH_STEPS = (1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0, 48.0, 64.0, 96.0, 128.0)
#: Entries of a (receivers x nodes) block evaluated at once.
_BLOCK = 1 << 19


def gauss_order(extent: np.ndarray, distance: np.ndarray, target: float) -> np.ndarray:
    """Order of the rule along a parameter of length ``extent`` [m] for receivers ``distance``
    [m] from the face, for a relative error ``target`` (module doc), rounded up to an allowed
    order."""
    q = 2.0 * np.maximum(distance, 1e-12) / max(float(extent), 1e-300)
    rho = q + np.sqrt(q * q + 1.0)
    n = np.ceil(math.log(ORDER_CONSTANT / target) / (2.0 * np.log(rho)))
    n = np.clip(n, 1, MAX_ORDER)
    return _ORDERS[np.searchsorted(_ORDERS, n)]


def _ring_order(rho: np.ndarray, z: np.ndarray, radius: float, log_c: float) -> np.ndarray:
    """Order of the periodic trapezoid rule around a circle of ``radius`` [m] for receivers at
    axial distance ``rho`` and height ``z`` [m] (its error decays like ``exp(-n A)``,
    :meth:`AreaLuminaire._orders`)."""
    rho = np.maximum(rho, 1e-9 * radius)
    cosh_a = (rho ** 2 + radius ** 2 + z ** 2) / (2.0 * rho * radius)
    imag = np.arccosh(np.maximum(cosh_a, 1.0 + 1e-12))
    n = np.clip(np.ceil(log_c / imag), 1, MAX_ORDER)
    return _ORDERS[np.searchsorted(_ORDERS, n)]


def _gauss01(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1]."""
    t, w = np.polynomial.legendre.leggauss(int(n))
    return 0.5 * (t + 1.0), 0.5 * w


def _mid01(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint rule on [0, 1]: n equal strata."""
    return (np.arange(n) + 0.5) / n, np.full(n, 1.0 / n)


def _ends01(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ends of [0, 1] (and n - 2 points between): probes that reach a face's rims."""
    t = np.linspace(0.0, 1.0, max(int(n), 2))
    return t, np.full(len(t), 1.0 / len(t))


def _ring(n: int) -> np.ndarray:
    """Angles of the n-point periodic trapezoid rule (offset by half a step)."""
    return 2.0 * math.pi * (np.arange(n) + 0.5) / n


@dataclass(frozen=True)
class Face:
    """One emitting face in light-local coordinates [m].

    ``kind``: ``quad`` (a x b rectangle spanned by ``u``, ``v``), ``disk`` (radius ``a`` in the
    ``u``, ``v`` plane), ``sphere`` (radius ``a``), ``tube`` (a cylinder's side: length ``a``
    along ``u``, radius ``b``). ``normal`` is the outward normal of flat faces (``u x v``).
    """

    kind: str
    centre: tuple
    u: tuple
    v: tuple
    a: float
    b: float = 0.0

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.u, self.v)

    @property
    def extents(self) -> tuple[float, float]:
        """Lengths [m] of its two parameters (for the order rule)."""
        if self.kind == "quad":
            return self.a, self.b
        if self.kind == "disk":
            return self.a, 2.0 * math.pi * self.a
        if self.kind == "sphere":
            return 2.0 * self.a, 2.0 * math.pi * self.a
        return self.a, 2.0 * math.pi * self.b  # tube

    @property
    def half_box(self) -> np.ndarray:
        """Half extents along (u, v, normal) of the face's bounding box [m]."""
        if self.kind == "quad":
            return np.array([self.a / 2, self.b / 2, 0.0])
        if self.kind == "disk":
            return np.array([self.a, self.a, 0.0])
        if self.kind == "sphere":
            return np.array([self.a, self.a, self.a])
        return np.array([self.a / 2, self.b, self.b])

    @property
    def radius(self) -> float:
        """Radius [m] of the face's bounding sphere about its centre."""
        if self.kind == "quad":
            return 0.5 * math.hypot(self.a, self.b)
        if self.kind == "tube":
            return math.hypot(0.5 * self.a, self.b)
        return self.a

    @property
    def min_orders(self) -> tuple[int, int]:
        """Smallest orders: a sphere's cap or a tube's arc is never integrated with fewer than
        3 x 4 or 5 nodes (the projected-area factor varies over them whatever the distance)."""
        return {"sphere": (3, 4), "tube": (1, 5), "disk": (1, 2)}.get(self.kind, (1, 1))

    @property
    def area(self) -> float:
        return {"quad": self.a * self.b, "disk": math.pi * self.a ** 2,
                "sphere": 4 * math.pi * self.a ** 2,
                "tube": 2 * math.pi * self.a * self.b}[self.kind]

    def nodes(self, nu: int, nv: int, xl: np.ndarray | None = None, midpoint: bool = False
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(points (K|1, J, 3), outward normals (K|1, J, 3), weights [m^2] (K|1, J))`` of the
        ``nu x nv`` rule. Flat faces have one rule for all receivers; a sphere or a tube is
        integrated over the part each receiver (light-local points ``xl (K, 3)``) sees - the cap
        or arc inside its horizon - so the integrand has no kink at the silhouette.
        ``midpoint``: equal strata instead of Gauss nodes (visibility samples); ``"ends"``: the
        ends of each parameter (the probe: rays to a face's rims and corners)."""
        rule = {False: _gauss01, True: _mid01, "ends": _ends01}[midpoint]
        c, u, v = (np.asarray(x, float) for x in (self.centre, self.u, self.v))
        w_ = self.normal
        s, ws = rule(nu)
        if self.kind == "quad":
            t, wt = rule(nv)
            S, T = np.meshgrid(s - 0.5, t - 0.5, indexing="ij")
            pts = c + (S.reshape(-1, 1) * self.a) * u + (T.reshape(-1, 1) * self.b) * v
            nrm = np.broadcast_to(w_, pts.shape)
            wts = np.outer(ws, wt).reshape(-1) * self.a * self.b
            return pts[None], np.array(nrm)[None], wts[None]
        if self.kind == "disk":
            phi = _ring(nv)
            r = self.a * s
            pts = c + (np.outer(r, np.cos(phi)).reshape(-1, 1) * u
                       + np.outer(r, np.sin(phi)).reshape(-1, 1) * v)
            nrm = np.broadcast_to(w_, pts.shape)
            wts = np.outer(self.a * r * ws, np.full(nv, 2 * math.pi / nv)).reshape(-1)
            return pts[None], np.array(nrm)[None], wts[None]
        xl = np.asarray(xl, float).reshape(-1, 3)
        rel = xl - c
        if self.kind == "sphere":
            dist = np.linalg.norm(rel, axis=1)
            inside = dist <= self.a
            axis = rel / np.where(inside, 1.0, dist)[:, None]
            axis[inside] = (0.0, 0.0, 1.0)
            e1, e2 = _perpendiculars(axis)
            lo = np.where(inside, 1.0, self.a / np.where(inside, 1.0, dist))  # cos of the horizon
            cos_t = lo[:, None] + (1.0 - lo)[:, None] * s[None, :]            # (K, nu)
            sin_t = np.sqrt(np.clip(1.0 - cos_t ** 2, 0.0, 1.0))
            phi = _ring(nv)
            ct = np.repeat(cos_t, nv, axis=1)
            st = np.repeat(sin_t, nv, axis=1)
            cp = np.tile(np.cos(phi), nu)[None, :]
            sp = np.tile(np.sin(phi), nu)[None, :]
            d = (st * cp)[..., None] * e1[:, None] + (st * sp)[..., None] * e2[:, None] \
                + ct[..., None] * axis[:, None]
            wts = ((1.0 - lo)[:, None] * np.repeat(ws, nv)[None, :]) * (2 * math.pi / nv) \
                * self.a ** 2
            return c + self.a * d, d, wts
        # tube: axis u, radius b; the arc each receiver sees, at every point along the axis
        perp = rel - np.outer(rel @ u, u)
        rho = np.linalg.norm(perp, axis=1)
        inside = rho <= self.b
        p_hat = perp / np.where(inside, 1.0, rho)[:, None]
        p_hat[inside] = v
        q_hat = np.cross(u, p_hat)
        alpha = np.where(inside, 0.0, np.arccos(np.clip(self.b / np.where(inside, 1.0, rho),
                                                        -1.0, 1.0)))
        t, wt = rule(nv)
        phi = (2.0 * t[None, :] - 1.0) * alpha[:, None]                       # (K, nv)
        ph = np.tile(phi, (1, nu))
        x = np.repeat((s - 0.5) * self.a, nv)
        d = np.cos(ph)[..., None] * p_hat[:, None] + np.sin(ph)[..., None] * q_hat[:, None]
        pts = c + x[None, :, None] * u + self.b * d
        wts = np.outer(ws, wt).reshape(-1)[None, :] * (2.0 * alpha)[:, None] * self.a * self.b
        return pts, d, wts


def _perpendiculars(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing each row of ``axis (K, 3)`` to an orthonormal frame."""
    helper = np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    return e1, np.cross(axis, e1)


@dataclass(frozen=True)
class EmitterShape:
    """The emitting surface of an area luminaire, light-local [m].

    ``flat``: one flat face (``g = 1/A`` for every point: both faces emit what the intensity
    holds; a one-sided UsdLux rect or disk has an intensity that is zero behind it). Otherwise
    ``g = max(0, n . w) / A_proj(w)`` with ``A_proj`` the analytic projected area of the faces.
    ``name`` says which shape it is (for reports).
    """

    name: str
    faces: tuple
    flat: bool

    @property
    def area(self) -> float:
        return float(sum(f.area for f in self.faces))

    @property
    def size_m(self) -> float:
        """Diameter of the bounding sphere about the light's origin [m]."""
        r = 0.0
        for f in self.faces:
            c = np.asarray(f.centre, float)
            r = max(r, float(np.linalg.norm(c)) + f.radius)
        return 2.0 * r

    def projected_area(self, w: np.ndarray) -> np.ndarray:
        """Projected area [m^2] of the faces toward light-local unit directions ``w (..., 3)``
        (faces seen from outside; a convex shape's faces do not hide each other)."""
        out = np.zeros(w.shape[:-1])
        for f in self.faces:
            if f.kind == "sphere":
                out = out + math.pi * f.a ** 2
            elif f.kind == "tube":
                ax = w @ np.asarray(f.u, float)
                out = out + 2.0 * f.a * f.b * np.sqrt(np.clip(1.0 - ax * ax, 0.0, 1.0))
            else:
                out = out + f.area * np.maximum(0.0, w @ f.normal)
        return out


def rect_shape(width: float, height: float, *, z: float = 0.0, normal_sign: float = -1.0
               ) -> EmitterShape:
    """Flat ``width`` (local X) x ``height`` (local Y) rectangle at height ``z``, facing
    ``normal_sign`` Z."""
    u = (1.0, 0.0, 0.0)
    v = (0.0, -1.0, 0.0) if normal_sign < 0 else (0.0, 1.0, 0.0)
    return EmitterShape("rect", (Face("quad", (0.0, 0.0, z), u, v, float(width), float(height)),),
                        True)


def disk_shape(radius: float, *, z: float = 0.0) -> EmitterShape:
    """Flat disk of ``radius`` in the local XY plane at height ``z`` (facing -Z)."""
    return EmitterShape("disk", (Face("disk", (0.0, 0.0, z), (1.0, 0.0, 0.0), (0.0, -1.0, 0.0),
                                      float(radius)),), True)


def sphere_shape(radius: float) -> EmitterShape:
    """Sphere of ``radius`` about the origin."""
    return EmitterShape("sphere", (Face("sphere", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0),
                                        (0.0, 1.0, 0.0), float(radius)),), False)


def cylinder_shape(radius: float, length: float, *, axis: str = "x", caps: bool = False
                   ) -> EmitterShape:
    """Cylinder of ``radius`` and ``length`` about the origin, along local ``axis`` (``x``: a
    UsdLux CylinderLight, no caps; ``z``: an LM-63 vertical cylinder, with caps; ``y``)."""
    u, v = {"x": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)), "y": ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
            "z": ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0))}[axis]
    faces = [Face("tube", (0.0, 0.0, 0.0), u, v, float(length), float(radius))]
    if caps:
        un = np.asarray(u)
        e1 = np.asarray(v)
        e2 = np.cross(un, e1)
        half = 0.5 * float(length)
        # outward normals +-u: (e1, e2) has normal +u, (e2, e1) has normal -u
        faces.append(Face("disk", tuple(half * un), tuple(e1), tuple(e2), float(radius)))
        faces.append(Face("disk", tuple(-half * un), tuple(e2), tuple(e1), float(radius)))
    return EmitterShape("cylinder", tuple(faces), False)


def box_shape(lx: float, ly: float, lz: float) -> EmitterShape:
    """Closed box ``lx x ly x lz`` about the origin (six outward faces)."""
    hx, hy, hz = 0.5 * lx, 0.5 * ly, 0.5 * lz
    X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
    nY, nZ = (0.0, -1.0, 0.0), (0.0, 0.0, -1.0)
    faces = (Face("quad", (0.0, 0.0, -hz), X, nY, lx, ly),   # bottom, normal -Z
             Face("quad", (0.0, 0.0, hz), X, Y, lx, ly),     # top, +Z
             Face("quad", (hx, 0.0, 0.0), Y, Z, ly, lz),     # +X
             Face("quad", (-hx, 0.0, 0.0), nY, Z, ly, lz),   # -X
             Face("quad", (0.0, hy, 0.0), Z, X, lz, lx),     # +Y
             Face("quad", (0.0, -hy, 0.0), nZ, X, lz, lx))   # -Y
    return EmitterShape("box", faces, False)


#: segments around a round face when it is tessellated as an occluder
_BODY_SEGMENTS = 24


def _face_triangles(f: Face) -> np.ndarray:
    """(m, 3, 3) light-local triangles covering face ``f`` (round faces as polygons)."""
    c, u, v = (np.asarray(x, float) for x in (f.centre, f.u, f.v))
    ring = 2.0 * np.pi * np.arange(_BODY_SEGMENTS + 1) / _BODY_SEGMENTS
    cos, sin = np.cos(ring)[:, None], np.sin(ring)[:, None]
    if f.kind == "quad":
        a, b = 0.5 * f.a * u, 0.5 * f.b * v
        q = np.array([c - a - b, c + a - b, c + a + b, c - a + b])
        return np.array([q[[0, 1, 2]], q[[0, 2, 3]]])
    if f.kind == "disk":
        rim = c + f.a * (cos * u + sin * v)
        return np.stack([np.broadcast_to(c, rim[:-1].shape), rim[:-1], rim[1:]], axis=1)
    if f.kind == "tube":
        w = np.cross(u, v)
        rim = f.b * (cos * v + sin * w)
        lo, hi = c - 0.5 * f.a * u + rim, c + 0.5 * f.a * u + rim
        return np.concatenate([np.stack([lo[:-1], lo[1:], hi[1:]], axis=1),
                               np.stack([lo[:-1], hi[1:], hi[:-1]], axis=1)])
    # sphere: latitude bands
    w = np.cross(u, v)
    lat = np.linspace(0.0, np.pi, _BODY_SEGMENTS // 2 + 1)
    grid = c + f.a * (np.sin(lat)[:, None, None] * (cos * u + sin * v)[None]
                      + np.cos(lat)[:, None, None] * w)
    a, b, cc, d = grid[:-1, :-1], grid[:-1, 1:], grid[1:, 1:], grid[1:, :-1]
    return np.concatenate([np.stack([a, b, cc], -2).reshape(-1, 3, 3),
                           np.stack([a, cc, d], -2).reshape(-1, 3, 3)])


def luminaire_bodies(lights) -> np.ndarray:
    """(m, 3, 3) world triangles [m] of the luminous openings of the **measured** area
    luminaires of ``lights`` (photometry files: metadata ``kind`` ``gonio`` or ``ies``).

    A measured luminaire's luminous opening is a face of its housing: interreflected light does
    not pass through it. These triangles join the occluders of the *interreflection* (the
    solver's transport and the final gather), black (they absorb what reaches them) - as
    Radiance's ``ies2rad`` makes the opening opaque ``light`` surfaces. The direct term keeps
    the scene's occluders (a light's body never shadows its own light; one luminaire's body
    does not shadow another's direct light: not modelled). UsdLux lights stay transparent."""
    tris = []
    for light in lights:
        if not isinstance(light, AreaLuminaire) or (light.metadata or {}).get("kind") not in (
                "gonio", "ies"):
            continue
        for f in light.shape.faces:
            tris.append(light.position + _face_triangles(f) @ light.rotation.T)
    return np.concatenate(tris) if tris else np.zeros((0, 3, 3))


def set_targets(lights, quality) -> None:
    """Give every area luminaire of ``lights`` the target of ``quality`` (a preset or its name:
    :attr:`radiosity.quality.Quality.area_target`) and every dome its quadrature
    (:attr:`radiosity.quality.Quality.dome_samples`, ``dome_depth``; through portals the
    area target)."""
    from .dome import DomeLuminaire
    from .quality import preset

    q = preset(quality)
    for light in lights:
        if isinstance(light, AreaLuminaire):
            light.target = q.area_target
        elif isinstance(light, DomeLuminaire):
            light.samples, light.depth = q.dome_samples, q.dome_depth
            light.lattice_m, light.target = q.dome_lattice_m, q.area_target
            # through portals a Gauss rule: nearby receivers differ by at most its target
            light.resolution = q.area_target if light.portals else q.dome_resolution


def is_area(light) -> bool:
    """True for lights that compute their own shadowed direct term, ``light.direct(points,
    normals, occluders, double_sided, eval_points) -> (lux, receivers)``: area luminaires
    (integrated over their surface) and domes (:mod:`radiosity.dome`)."""
    return callable(getattr(light, "direct", None))


@dataclass(eq=False)
class AreaLuminaire(PointLuminaire):
    """A luminaire with an emitting surface (module doc).

    Extra attributes: ``shape`` (:class:`EmitterShape`, light-local metres), ``target`` (relative
    error target of the near-field integration and of the switch to the point model), and the
    counters ``area_receivers`` (receivers integrated over the surface so far).
    """

    shape: EmitterShape | None = None
    target: float = DEFAULT_TARGET
    area_receivers: int = 0
    _switch: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.shape is None:
            raise ValueError(f"{self.name}: an area luminaire needs a shape")
        if not self.size_m:
            self.size_m = self.shape.size_m

    # ---------------------------------------------------------------- the switch distance
    @property
    def switch_m(self) -> float:
        """Distance [m] from the centre beyond which the point model is used (measured per light
        and target, for the current ``intensity``)."""
        key = (id(self.intensity), float(self.target))
        if key not in self._switch:
            self._switch.clear()
            self._switch[key] = self._measure_switch()
        return self._switch[key]

    def _measure_switch(self) -> float:
        size = self.shape.size_m
        if size <= 0:
            return 0.0
        k = 1000  # receivers on a Fibonacci sphere, facing the light
        i = np.arange(k) + 0.5
        z = 1.0 - 2.0 * i / k
        phi = math.pi * (1.0 + 5.0 ** 0.5) * i
        r = np.sqrt(1.0 - z * z)
        dirs_local = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
        dirs = dirs_local @ self.rotation.T
        ok_from = None
        for q in reversed(_SWITCH_STEPS):
            x = self.position + q * size * dirs
            n = -dirs
            e_point = PointLuminaire.illuminance(self, x, n)
            e_area = self._near_unshadowed(x, n)
            peak = float(np.max(np.abs(e_point))) if len(e_point) else 0.0
            if peak <= 0:
                ok_from = q
                continue
            err = float(np.max(np.abs(e_area - e_point))) / peak
            if err > 0.5 * self.target:  # half: directions between the samples may be worse
                break
            ok_from = q
        # never reached (a cylinder without caps seen along its axis converges at first order
        # only): always integrate over the surface
        return ok_from * size if ok_from is not None else math.inf

    # ------------------------------------------------------------------ integration
    def _local(self, x: np.ndarray) -> np.ndarray:
        return (x - self.position) @ self.rotation

    def _orders(self, xl: np.ndarray, target: float) -> np.ndarray:
        """(k, 2 * n_faces) orders per receiver (light-local points) and face parameter.

        Lengths and radii: the receiver's distance to the face's bounding box against the
        parameter's extent (module doc). Angles: the imaginary part ``A`` of the angle at which
        ``1/r^2`` is singular, ``cosh A = (rho^2 + R^2 + z^2) / (2 rho R)`` for a receiver at
        axial distance ``rho`` and height ``z`` from a circle of radius ``R``, against the
        angular range (the periodic rule converges like ``exp(-n A)``). A sphere's cap is
        integrated in cos(theta) from the horizon to the pole; the nearest singularity of
        ``1/r^2`` lies ``(d - R)^2 / (2 d R)`` beyond the pole."""
        cols = []
        log_c = math.log(ORDER_CONSTANT / target)
        for f in self.shape.faces:
            rel = xl - np.asarray(f.centre, float)
            axes = np.column_stack([f.u, f.v, f.normal])
            loc = rel @ axes
            d = np.linalg.norm(np.maximum(np.abs(loc) - f.half_box, 0.0), axis=1)
            d = np.maximum(d, 1e-3 * max(f.extents))
            su, sv = f.extents
            mu, mv = f.min_orders
            if f.kind == "quad":
                nu, nv = gauss_order(su, d, target), gauss_order(sv, d, target)
            elif f.kind == "disk":
                rho = np.hypot(loc[:, 0], loc[:, 1])
                nu = gauss_order(f.a, d, target)
                nv = _ring_order(rho, loc[:, 2], f.a, log_c)
            elif f.kind == "sphere":
                dist = np.maximum(np.linalg.norm(rel, axis=1), f.a * (1 + 1e-6))
                span = 1.0 - f.a / dist
                beyond = (dist - f.a) ** 2 / (2.0 * dist * f.a)
                nu = gauss_order(1.0, beyond / np.maximum(span, 1e-12), target)
                nv = np.full(len(xl), 4)
            else:  # tube: along the axis, then the visible arc
                rho = np.hypot(loc[:, 1], loc[:, 2])
                ax = np.maximum(np.abs(loc[:, 0]) - 0.5 * f.a, 0.0)
                nu = gauss_order(su, d, target)
                rho_s = np.maximum(rho, f.b * (1 + 1e-6))
                cosh_a = (rho_s ** 2 + f.b ** 2 + ax ** 2) / (2.0 * rho_s * f.b)
                imag = np.arccosh(np.maximum(cosh_a, 1.0))
                alpha = np.arccos(np.clip(f.b / rho_s, -1.0, 1.0))
                nv = gauss_order(1.0, imag / np.maximum(2.0 * alpha, 1e-12), target)
            if not self.shape.flat and f.kind in ("quad", "disk"):
                # a face of a closed shape: the projected area's |w . axis| terms have a kink
                # in the directions along the face; receivers over it see them inside the face
                over = np.all(np.abs(loc[:, :2]) <= 1.5 * f.half_box[:2], axis=1)
                mu, mv = np.where(over, 12, mu), np.where(over, 16 if f.kind == "disk" else 12,
                                                          mv)
            cols += [np.maximum(nu, mu), np.maximum(nv, mv)]
        return np.column_stack(cols)

    def _nodes(self, orders: tuple, xl: np.ndarray, midpoint: bool = False):
        """World nodes (K|1, J, 3), light-local normals (K|1, J, 3) and weights (K|1, J) of a
        rule (orders per face) for light-local receivers ``xl (K, 3)``."""
        pts, nrm, wts = [], [], []
        k = len(xl)
        for f, (nu, nv) in zip(self.shape.faces, zip(orders[0::2], orders[1::2])):
            p, n, w = f.nodes(int(nu), int(nv), xl, midpoint)
            if len(p) != k:
                p, n, w = (np.broadcast_to(a, (k,) + a.shape[1:]) for a in (p, n, w))
            pts.append(p)
            nrm.append(n)
            wts.append(w)
        if len(pts) == 1:
            p, n, w = pts[0], nrm[0], wts[0]
        else:
            p, n, w = (np.concatenate(a, axis=1) for a in (pts, nrm, wts))
        return self.position + p @ self.rotation.T, n, w

    def _kernel(self, xe: np.ndarray, n: np.ndarray, world: np.ndarray, nodal_n: np.ndarray,
                wts: np.ndarray) -> np.ndarray:
        """(k, J) illuminance [lux] each node sends to each receiver (unshadowed)."""
        d = xe[:, None, :] - world
        r2 = np.einsum("kjc,kjc->kj", d, d)
        r = np.sqrt(r2)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = d / r[..., None]
        w = np.where(np.isfinite(w), w, 0.0)
        wl = np.einsum("kjc,cd->kjd", w, self.rotation)
        cd = self.scale * np.asarray(self.intensity(wl), float)
        if self.shape.flat:
            g = np.broadcast_to(wts / self.shape.area, r.shape)
        else:
            face = np.maximum(0.0, np.einsum("kjc,kjc->kj", wl,
                                             np.broadcast_to(nodal_n, wl.shape)))
            proj = self.shape.projected_area(wl)
            with np.errstate(divide="ignore", invalid="ignore"):
                g = np.where(proj > 0, face * wts / proj, 0.0)
        cos_r = np.maximum(0.0, -np.einsum("kjc,kc->kj", w, n))
        with np.errstate(divide="ignore", invalid="ignore"):
            e = cd * g * cos_r / r2
        return np.where(r2 > 0, e, 0.0)

    def _groups(self, xe: np.ndarray, target: float):
        orders = self._orders(self._local(xe), target)
        # one integer key per row (np.unique over rows is a slow lexicographic sort): each
        # column's rank among its distinct values, mixed radix (<= 15 values per column)
        key = np.zeros(len(orders), np.int64)
        for col in orders.T:
            values, rank = np.unique(col, return_inverse=True)
            key = key * len(values) + rank.reshape(-1)
        _, first, inv = np.unique(key, return_index=True, return_inverse=True)
        inv = inv.reshape(-1)
        members = np.argsort(inv, kind="stable")
        bounds = np.searchsorted(inv[members], np.arange(len(first) + 1))
        for g, row in enumerate(first):
            yield tuple(int(v) for v in orders[row]), members[bounds[g]:bounds[g + 1]]

    def _blocks(self, idx: np.ndarray, n_nodes: int):
        step = max(1, _BLOCK // max(n_nodes, 1))
        for s in range(0, len(idx), step):
            yield idx[s:s + step]

    def _near_unshadowed(self, xe: np.ndarray, n: np.ndarray) -> np.ndarray:
        out = np.zeros(len(xe))
        for key, idx in self._groups(xe, self.target):
            n_nodes = sum(a * b for a, b in zip(key[0::2], key[1::2]))
            for sl in self._blocks(idx, n_nodes):
                nodes = self._nodes(key, self._local(xe[sl]))
                out[sl] = self._kernel(xe[sl], n[sl], *nodes).sum(axis=1)
        return out

    def _visibility_orders(self, level: int) -> tuple:
        """Orders per face parameter of a visibility rule: ``level`` along a face's longer
        parameter, proportionally fewer (at least 1) along the shorter."""
        out = []
        for f in self.shape.faces:
            su, sv = f.extents
            big = max(su, sv, 1e-300)
            out += [max(1, round(level * su / big)), max(1, round(level * sv / big))]
        return tuple(out)

    def _near_visibility(self, x: np.ndarray, xe: np.ndarray, n: np.ndarray, occluders
                         ) -> np.ndarray:
        """Integrand-weighted visible fraction of the surface from each receiver, (k,)."""
        vis = np.ones(len(x))
        probe = self._visibility_orders(2)
        full = self._visibility_orders(VISIBILITY_ORDER)

        def fraction(idx, orders, rule=True):
            world, nodal_n, wts = self._nodes(orders, self._local(xe[idx]), midpoint=rule)
            f = self._kernel(xe[idx], n[idx], world, nodal_n, wts)
            live = f > 0
            rk, jk = np.nonzero(live)
            free = np.zeros(f.shape)
            if len(rk):
                wk = world[rk if len(world) > 1 else np.zeros_like(rk), jk]
                blocked = occluders.occluded(x[idx][rk], wk, origin_normals=n[idx][rk])
                free[rk, jk] = ~blocked
            tot = f.sum(axis=1)
            seen = (f * free).sum(axis=1)
            nlive = live.sum(axis=1)
            nfree = (free * live).sum(axis=1)
            frac_nodes = np.where(nlive > 0, nfree / np.maximum(nlive, 1), 1.0)
            return np.where(tot > 0, seen / np.where(tot > 0, tot, 1.0), frac_nodes), nlive, nfree

        n_full = sum(a * b for a, b in zip(full[0::2], full[1::2]))
        for idx in self._blocks(np.arange(len(x)), n_full):
            _, nlive, nfree = fraction(idx, probe, "ends")
            vis[idx] = np.where(nfree == nlive, 1.0, 0.0)
            mixed = (nfree > 0) & (nfree < nlive)
            if mixed.any():
                sub = idx[mixed]
                vis[sub] = fraction(sub, full)[0]
        return vis

    def _facing(self, xe: np.ndarray, n: np.ndarray, ds) -> np.ndarray:
        ds = np.broadcast_to(np.asarray(ds, dtype=bool), (len(xe),))
        if not ds.any():
            return n
        flip = ds & (np.einsum("ij,ij->i", n, self.position - xe) < 0)
        return np.where(flip[:, None], -n, n)

    def illuminance(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Unshadowed direct illuminance [lux]: the area integral near the light, the point
        model beyond :attr:`switch_m`."""
        x = np.asarray(points, dtype=float).reshape(-1, 3)
        n = np.asarray(normals, dtype=float).reshape(-1, 3)
        near = np.linalg.norm(x - self.position, axis=1) < self.switch_m
        out = np.zeros(len(x))
        if (~near).any():
            out[~near] = PointLuminaire.illuminance(self, x[~near], n[~near])
        if near.any():
            out[near] = self._near_unshadowed(x[near], n[near])
        return out

    def direct(self, points: np.ndarray, normals: np.ndarray, occluders,
               double_sided=False, eval_points: np.ndarray | None = None
               ) -> tuple[np.ndarray, int]:
        """Shadowed direct illuminance [lux] at receivers and how many were integrated over
        the surface (and lit by it). ``points`` start the shadow rays, ``eval_points`` (default
        the same) are where the unshadowed term is evaluated; double-sided receivers face the
        light."""
        x = np.asarray(points, dtype=float).reshape(-1, 3)
        xe = x if eval_points is None else np.asarray(eval_points, dtype=float).reshape(x.shape)
        n = self._facing(xe, np.asarray(normals, dtype=float).reshape(-1, 3), double_sided)
        near = np.linalg.norm(xe - self.position, axis=1) < self.switch_m
        out = np.zeros(len(x))
        far = np.flatnonzero(~near)
        if len(far):
            e = PointLuminaire.illuminance(self, xe[far], n[far])
            lit = e > 0
            if occluders is not None and lit.any():
                f = far[lit]
                e[lit] *= ~occluders.occluded(x[f], self.position, origin_normals=n[f])
            out[far] = e
        idx = np.flatnonzero(near)
        if len(idx):
            e = self._near_unshadowed(xe[idx], n[idx])
            lit = e > 0
            if occluders is not None and lit.any():
                f = idx[lit]
                e[lit] *= self._near_visibility(x[f], xe[f], n[f], occluders)
            out[idx] = e
            n_lit = int(lit.sum())
        else:
            n_lit = 0
        self.area_receivers += n_lit
        return out, n_lit
