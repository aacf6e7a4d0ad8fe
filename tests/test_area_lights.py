"""Area luminaires (radiosity/area.py): UsdLux area lights and measured luminous openings
integrated over their surfaces, against closed forms and independent quadratures."""

import math

import numpy as np
import pytest

from radiosity.analytic import clip_polygon, disk_illuminance_parallel, polygon_illuminance
from radiosity.area import (AreaLuminaire, box_shape, cylinder_shape, disk_shape, rect_shape,
                            sphere_shape)
from radiosity.direct import direct_illuminance
from radiosity.lights import (CylinderIntensity, IsotropicIntensity, LambertianIntensity,
                              PointLuminaire)
from radiosity.visibility import Occluders

H = 2.0  # emitter height [m]


def _receivers(k=150, seed=0, zmax=1.95):
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(-2, 2, k), rng.uniform(-2, 2, k), rng.uniform(0, zmax, k)])
    return x, np.tile([0.0, 0.0, 1.0], (k, 1))


def _rect(w=1.0, h=0.5, luminance=3.0, target=2e-4):
    return AreaLuminaire("rect", np.array([0, 0, H]), np.eye(3), LambertianIntensity(w * h),
                         scale=luminance, shape=rect_shape(w, h), target=target)


def test_lambertian_rectangle_matches_the_form_factor():
    w, h, lum = 1.0, 0.5, 3.0
    light = _rect(w, h, lum)
    x, n = _receivers()
    x[:10, 2] = H - np.geomspace(0.02, 0.3, 10)  # very near the emitter too
    e = light.illuminance(x, n)
    verts = np.array([[-w / 2, -h / 2, H], [w / 2, -h / 2, H], [w / 2, h / 2, H],
                      [-w / 2, h / 2, H]])
    ref = np.array([polygon_illuminance(p, q, verts, lum) for p, q in zip(x, n)])
    assert np.max(np.abs(e / ref - 1)) <= 1e-3


def test_tilted_receivers_and_a_rotated_rectangle():
    # the emitter turned 30 degrees about X; receivers tilted, all in front of it
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    light = AreaLuminaire("r", np.array([0.3, 0, H]), rot, LambertianIntensity(0.4 * 0.3),
                          scale=1.0, shape=rect_shape(0.4, 0.3), target=2e-4)
    x, _ = _receivers(60, seed=3, zmax=1.5)
    rng = np.random.default_rng(4)
    n = np.column_stack([rng.uniform(-0.4, 0.4, 60), rng.uniform(-0.4, 0.4, 60), np.ones(60)])
    n /= np.linalg.norm(n, axis=1)[:, None]
    local = np.array([[-0.2, 0.15, 0], [0.2, 0.15, 0], [0.2, -0.15, 0], [-0.2, -0.15, 0]])
    verts = light.position + local @ rot.T
    ref = np.array([polygon_illuminance(p, q, verts) for p, q in zip(x, n)])
    e = light.illuminance(x, n)
    facing = (x - light.position) @ (rot @ [0, 0, -1.0]) > 0        # in front of the emitter
    side = np.einsum("kvc,kc->kv", verts[None] - x[:, None], n)    # its plane does not cut it
    ok = facing & (side.min(axis=1) > 0) & (ref > 0)
    assert ok.sum() > 30
    assert np.max(np.abs(e[ok] / ref[ok] - 1)) <= 1e-3


def test_lambertian_disk_matches_the_closed_form():
    r, lum = 0.4, 2.0
    light = AreaLuminaire("disk", np.array([0, 0, H]), np.eye(3),
                          LambertianIntensity(math.pi * r * r),
                          scale=lum, shape=disk_shape(r), target=2e-4)
    x, n = _receivers(seed=1)
    e = light.illuminance(x, n)
    ref = np.array([disk_illuminance_parallel(H - p[2], math.hypot(p[0], p[1]), r, lum)
                    for p in x])
    assert np.max(np.abs(e / ref - 1)) <= 1e-3


def test_sphere_and_cylinder():
    r = 0.4
    sphere = AreaLuminaire("s", np.array([0, 0, H]), np.eye(3), IsotropicIntensity(math.pi * r * r),
                           scale=1.0, shape=sphere_shape(r), target=2e-4)
    x = np.column_stack([np.linspace(0, 1, 20), np.zeros(20), np.linspace(0, 1.5, 20)])
    d = np.linalg.norm(x - sphere.position, axis=1)
    n = (sphere.position - x) / d[:, None]
    # a uniform sphere seen from outside: E = pi L r^2 / d^2 on a meter facing its centre
    assert np.max(np.abs(sphere.illuminance(x, n) / (math.pi * r * r / d ** 2) - 1)) <= 1e-3
    # a cylinder without caps, against an independent fine midpoint sum over its surface
    b, length = 0.1, 1.0
    cyl = AreaLuminaire("c", np.array([0, 0, H]), np.eye(3), CylinderIntensity(2 * b * length),
                        scale=1.0, shape=cylinder_shape(b, length), target=2e-4)
    xs = np.column_stack([np.linspace(-1, 1, 7), np.full(7, 0.2), np.full(7, 1.0)])
    ns = np.tile([0.0, 0.0, 1.0], (7, 1))
    phi = (np.arange(1200) + 0.5) * 2 * math.pi / 1200
    ax = (np.arange(800) + 0.5) / 800 - 0.5
    P, X = np.meshgrid(phi, ax)
    nrm = np.column_stack([0 * X.ravel(), np.cos(P.ravel()), np.sin(P.ravel())])
    pts = np.column_stack([X.ravel(), np.zeros(X.size), np.full(X.size, H)]) + b * nrm
    da = b * (2 * math.pi / 1200) * (1 / 800)
    ref = []
    for p, q in zip(xs, ns):
        dv = p - pts
        rr = np.linalg.norm(dv, axis=1)
        wv = dv / rr[:, None]
        ref.append(np.sum(np.maximum(0, (nrm * wv).sum(1)) * np.maximum(0, -(wv @ q))
                          / rr ** 2) * da)
    assert np.max(np.abs(cyl.illuminance(xs, ns) / np.array(ref) - 1)) <= 1e-3


def _measured(v):
    """A non-Lambertian measured distribution: a cos^3 downlight with a weaker uplight lobe."""
    z = -np.asarray(v)[..., 2]
    a = np.abs(z)
    return 1000.0 * np.where(z > 0, a ** 3, 0.3 * a ** 1.5) + 50.0 * (1 - z * z)


@pytest.mark.parametrize("shape", [rect_shape(0.6, 0.05), box_shape(0.6, 0.2, 0.1),
                                   cylinder_shape(0.1, 0.3, axis="z", caps=True),
                                   sphere_shape(0.15)], ids=lambda s: s.name)
def test_measured_opening_keeps_the_table_per_direction_and_near_field(shape):
    light = AreaLuminaire("m", np.array([0, 0, H]), np.eye(3), _measured, shape=shape,
                          target=2e-4)
    # far away (beyond the measured switch) the area integral is the point model
    size = shape.size_m
    assert 1.5 * size <= light.switch_m < 200 * size
    rng = np.random.default_rng(5)
    d = rng.normal(size=(100, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    far = light.position + 1.05 * light.switch_m * d
    e_area = light._near_unshadowed(far, -d)
    e_point = PointLuminaire.illuminance(light, far, -d)
    assert np.max(np.abs(e_area - e_point)) <= light.target * e_point.max()
    # near: against an independent brute-force sum dI = I(w) dA max(0, n.w) / A_proj(w)
    x = np.column_stack([np.linspace(-0.5, 0.5, 5), np.full(5, 0.1), np.full(5, H - 0.4)])
    n = np.tile([0.0, 0.0, 1.0], (5, 1))
    ref = np.zeros(5)
    for f in shape.faces:
        pts, nrm, wts = f.nodes(160, 160, (x - light.position)[:1], midpoint=True) \
            if f.kind in ("quad", "disk") else (None, None, None)
        for i in range(5):
            if f.kind in ("sphere", "tube"):
                pts, nrm, wts = f.nodes(160, 160, (x - light.position)[i:i + 1], midpoint=True)
            dv = x[i] - (light.position + pts[0])
            rr = np.linalg.norm(dv, axis=1)
            wv = dv / rr[:, None]
            g = (wts[0] / shape.area if shape.flat else
                 np.maximum(0, (nrm[0] * wv).sum(1)) * wts[0] / shape.projected_area(wv))
            ref[i] += np.sum(_measured(wv) * g * np.maximum(0, -(wv @ n[i])) / rr ** 2)
    assert np.max(np.abs(light.illuminance(x, n) / ref - 1)) <= 3e-3


def test_the_point_model_far_away_and_the_switch():
    # a Lambertian square: beyond the measured switch the two models agree within the target
    light = _rect(1.0, 1.0, 1.0, target=1e-3)
    q = light.switch_m / light.shape.size_m
    assert 4 <= q <= 32
    for factor in (1.0, 2.0, 5.0):
        x = np.array([[0.0, 0.0, H - factor * light.switch_m]])
        n = np.array([[0.0, 0.0, 1.0]])
        e_area = light._near_unshadowed(x, n)[0]
        e_point = PointLuminaire.illuminance(light, x, n)[0]
        assert abs(e_area / e_point - 1) <= 1e-3
    # the physics: at 10x the side the point model is ~1/(3 q^2) high (measured, not assumed)
    d = 10.0
    x = np.array([[0.0, 0.0, H - d]])
    verts = np.array([[-.5, -.5, H], [.5, -.5, H], [.5, .5, H], [-.5, .5, H]])
    exact = polygon_illuminance(x[0], [0, 0, 1], verts)
    point = PointLuminaire.illuminance(light, x, np.array([[0, 0, 1.0]]))[0]
    assert point / exact - 1 == pytest.approx(1 / (3 * d * d), rel=0.05)


def test_penumbra_of_a_straight_edge_matches_geometry():
    w = 0.5
    light = _rect(w, w, 1.0, target=1e-3)
    # a half-plane occluder at z = 1 over x < 0: penumbra on the floor from -w/2 to w/2
    occ = Occluders(np.array([[-5, -5, 1], [0, -5, 1], [0, 5, 1], [-5, 5, 1.0]]),
                    np.array([[0, 1, 2], [0, 2, 3]]))
    xf = np.linspace(-0.6, 0.6, 121)
    x = np.column_stack([xf, np.zeros_like(xf), np.zeros_like(xf)])
    n = np.tile([0.0, 0.0, 1.0], (len(xf), 1))
    e = direct_illuminance(x, n, [light], occ)
    verts = np.array([[-w / 2, -w / 2, H], [w / 2, -w / 2, H], [w / 2, w / 2, H],
                      [-w / 2, w / 2, H]])
    ref = []
    for xi in xf:  # the part of the emitter seen past the edge: x_light >= -x_floor
        vis = clip_polygon(verts, np.array([-xi, 0, H]), np.array([1.0, 0, 0]))
        ref.append(polygon_illuminance([xi, 0, 0], [0, 0, 1], vis) if len(vis) >= 3 else 0.0)
    ref = np.array(ref)
    full = polygon_illuminance([0, 0, 0], [0, 0, 1], verts)
    assert np.all(e[xf < -0.26] == 0)                               # umbra
    assert np.max(np.abs(e[xf > 0.26] / ref[xf > 0.26] - 1)) <= 1e-3  # fully lit
    assert np.max(np.abs(e - ref)) <= 0.04 * full                   # inside the penumbra

    def width(v):
        f = v / v.max()
        return xf[np.argmax(f >= 0.9)] - xf[np.argmax(f >= 0.1)]
    assert abs(width(e) - width(ref)) <= 0.03


def test_double_sided_receivers_and_counts():
    light = _rect(0.5, 0.5, 1.0)
    x = np.array([[0.0, 0.0, 1.0], [3.0, 0.0, 1.0]])
    n = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])  # facing away from the light
    e, count = light.direct(x, n, None, double_sided=True)
    assert e[0] > 0 and count >= 1
    e1, _ = light.direct(x, n, None, double_sided=False)
    assert np.all(e1 == 0)


def test_usd_rect_light_is_an_area_source(tmp_path):
    from pxr import Gf, Usd, UsdGeom, UsdLux

    from usdgonio.usd import read_lights

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    rect = UsdLux.RectLight.Define(stage, "/L")
    rect.CreateWidthAttr(1.0)
    rect.CreateHeightAttr(0.5)
    rect.CreateIntensityAttr(2.0)
    rect.CreateExposureAttr(1.0)
    UsdGeom.Xformable(rect).AddTranslateOp().Set(Gf.Vec3d(0, 0, H))
    sphere = UsdLux.SphereLight.Define(stage, "/P")
    sphere.CreateTreatAsPointAttr(True)
    lights = read_lights(stage, scene_size_m=10.0)
    assert isinstance(lights[0], AreaLuminaire) and lights[0].shape.name == "rect"
    assert not isinstance(lights[1], AreaLuminaire)  # treatAsPoint
    x, n = _receivers(40, seed=9)
    verts = np.array([[-.5, -.25, H], [.5, -.25, H], [.5, .25, H], [-.5, .25, H]])
    ref = np.array([polygon_illuminance(p, q, verts, 4.0) for p, q in zip(x, n)])
    e = direct_illuminance(x, n, lights[:1], None)
    assert np.max(np.abs(e / ref - 1)) <= 2e-3


@pytest.mark.parametrize("opening, version, fmt, name", [
    ((0.3, 0.6, 0.0), "LM-63-2002", "IES", "rect"),
    ((0.3, 0.6, 0.1), "LM-63-1995", "IES", "box"),
    ((-0.2, 0.0, 0.0), "LM-63-1995", "IES", "disk"),
    ((-0.2, -0.2, 0.0), "LM-63-2019", "IES", "disk"),
    ((-0.2, 0.0, 0.3), "LM-63-1986", "IES", "cylinder"),
    ((-0.2, -0.2, -0.2), "LM-63-2002", "IES", "sphere"),
    ((-0.2, 0.0, -0.2), "LM-63-1995", "IES", "sphere"),
    ((-0.1, 0.5, -0.1), "LM-63-2002", "IES", "cylinder"),
    ((0.2, 0.0, 0.0), "EULUMDAT", "EULUMDAT", "disk"),
    ((0.2, 0.6, 0.0), "EULUMDAT", "EULUMDAT", "rect"),
    ((0.0, 0.0, 0.0), "LM-63-2002", "IES", None),
])
def test_luminous_opening_shapes(opening, version, fmt, name):
    from usdgonio.photometry.opening import opening_shape

    shape, _ = opening_shape(opening, version, fmt)
    assert (shape.name if shape is not None else None) == name
    if name == "rect" and fmt == "IES":  # length along X, width along Y
        f = shape.faces[0]
        assert (f.a, f.b) == (0.6, 0.3)


@pytest.mark.parametrize("shape", [rect_shape(0.6, 0.045), disk_shape(0.1), sphere_shape(0.08),
                                   cylinder_shape(0.05, 0.5, axis="z", caps=True),
                                   box_shape(0.2, 0.3, 0.1)], ids=lambda s: s.name)
def test_measured_opening_is_an_occluder_of_its_own_size_and_place(shape):
    from radiosity.area import luminaire_bodies

    c, s = math.cos(0.7), math.sin(0.7)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ np.array([[1, 0, 0], [0, c, -s],
                                                                     [0, s, c]])
    pos = np.array([1.0, -0.5, 2.0])
    light = AreaLuminaire("m", pos, rot, IsotropicIntensity(1.0), shape=shape,
                          metadata={"kind": "ies"})
    tris = luminaire_bodies([light])
    area = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]),
                                axis=1).sum()
    # round faces as 24-gons (a disk's area x sin(2 pi / 24) / (2 pi / 24) = 0.989), a sphere
    # as 12 x 24 latitude bands (0.986)
    assert area == pytest.approx(shape.area, rel=0.015)
    local = (tris.reshape(-1, 3) - pos) @ rot
    assert np.all(np.abs(local) <= 0.5 * shape.size_m + 1e-9)
    # a ray through the opening's centre along its axis is blocked, one beside it is not
    occ = Occluders(tris.reshape(-1, 3), np.arange(3 * len(tris)).reshape(-1, 3))
    axis = rot[:, 2]
    side = rot[:, 0] * (shape.size_m + 0.1)
    hits = occ.occluded(np.array([pos - axis, pos - axis + side]),
                        np.array([pos + axis, pos + axis + side]))
    assert hits.tolist() == [True, False]


def test_only_measured_luminaires_have_bodies():
    from radiosity.area import luminaire_bodies

    usdlux = AreaLuminaire("r", np.zeros(3), np.eye(3), IsotropicIntensity(1.0),
                           shape=rect_shape(1.0, 1.0), metadata={"kind": "rect"})
    point = PointLuminaire("p", np.zeros(3), np.eye(3), IsotropicIntensity(1.0),
                           metadata={"kind": "ies"})
    assert luminaire_bodies([usdlux, point]).shape == (0, 3, 3)


def test_interreflection_occluders_add_the_bodies_without_rebuilding_the_scene():
    """``usdgonio.solve._with_luminaire_bodies``: the input's ray-casting scene plus the
    measured openings, as a union sharing the input's Embree scene (of 10^6 triangles it was
    built twice): the opening blocks, the input still does, and no body: the input itself."""
    from radiosity.visibility import UnionOccluders
    from usdgonio.solve import _with_luminaire_bodies

    floor = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], float)
    occ = Occluders(floor, np.array([[0, 1, 2], [0, 2, 3]]))
    light = AreaLuminaire("m", np.array([0.0, 0.0, 2.0]), np.eye(3), IsotropicIntensity(1.0),
                          shape=rect_shape(0.6, 0.3), metadata={"kind": "ies"})
    plain = AreaLuminaire("u", np.array([0.0, 0.0, 2.0]), np.eye(3), IsotropicIntensity(1.0),
                          shape=rect_shape(0.6, 0.3))
    assert _with_luminaire_bodies(occ, None, [plain]) is occ
    both = _with_luminaire_bodies(occ, None, [light])
    assert isinstance(both, UnionOccluders) and both._scene is occ._scene
    assert both.n_triangles == occ.n_triangles + 2
    o = np.array([[0.0, 0.0, 3.0], [1.0, 1.0, 3.0], [0.0, 0.0, 1.0]])
    q = np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 1.0], [0.0, 0.0, -1.0]])
    assert both.occluded(o, q).tolist() == [True, False, True]
    assert occ.occluded(o, q).tolist() == [False, False, True]
