"""Direct illuminance with shadow rays against analytic truth (E = I cos(theta) / d^2)."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.direct import direct_illuminance, direct_per_light, near_field_mask
from radiosity.geometry import box_mesh, grid_mesh
from radiosity.lights import PointLuminaire
from radiosity.visibility import Occluders


def iso(cd: float):
    return lambda d: np.full(np.shape(d)[:-1], float(cd))


def cosine_down(cd0: float):
    """I = cd0 cos(gamma) below the light (gamma from the local -Z nadir), 0 above."""
    return lambda d: cd0 * np.maximum(0.0, -np.asarray(d)[..., 2])


def occ_of(*meshes):
    pts, tris, off = [], [], 0
    for m in meshes:
        pts.append(m.points)
        tris.append(m.triangles + off)
        off += len(m.points)
    return Occluders(np.concatenate(pts), np.concatenate(tris))


def rot_x(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


@pytest.mark.parametrize("scale", [0.01, 1.0, 1000.0])
def test_point_over_plane_isotropic(scale):
    """Many sensors on a floor under an isotropic source, at cm, m and km scales."""
    rng = np.random.default_rng(5)
    floor = grid_mesh("floor", [-5 * scale, -5 * scale, 0], [10 * scale, 0, 0], [0, 10 * scale, 0], 8, 8)
    occ = occ_of(floor)
    h = 2.0 * scale
    light = PointLuminaire("L", [0.3 * scale, -0.2 * scale, h], np.eye(3), iso(1500.0))
    p = np.column_stack([rng.uniform(-4.9, 4.9, 4000) * scale, rng.uniform(-4.9, 4.9, 4000) * scale,
                         np.zeros(4000)])
    n = np.tile([0, 0, 1.0], (4000, 1))
    e = direct_illuminance(p, n, [light], occ)
    d = np.linalg.norm(p - light.position, axis=1)
    truth = 1500.0 * (h / d) / d ** 2
    np.testing.assert_allclose(e, truth, rtol=5e-3)
    assert np.max(np.abs(e / truth - 1)) < 1e-9  # exact for a point source


def test_tilted_cosine_luminaire_and_two_lights():
    """A cosine (Lambertian-like) luminaire tilted 30 degrees about X, plus an isotropic one."""
    rng = np.random.default_rng(6)
    floor = grid_mesh("floor", [-3, -3, 0], [6, 0, 0], [0, 6, 0], 4, 4)
    occ = occ_of(floor)
    R = rot_x(30.0)
    a = PointLuminaire("A", [0, 0, 2.5], R, cosine_down(800.0), scale=1.5)
    b = PointLuminaire("B", [1, 1, 1.0], np.eye(3), iso(100.0))
    p = np.column_stack([rng.uniform(-2.9, 2.9, 500), rng.uniform(-2.9, 2.9, 500), np.zeros(500)])
    n = np.tile([0, 0, 1.0], (500, 1))
    per = direct_per_light(p, n, [a, b], occ)
    # independent evaluation: the light's nadir (-Z local) in world is R @ (0,0,-1)
    nadir = R @ np.array([0, 0, -1.0])
    d = p - a.position
    dist = np.linalg.norm(d, axis=1)
    u = d / dist[:, None]
    truth_a = 1.5 * 800.0 * np.maximum(0, u @ nadir) * (-u[:, 2]) / dist ** 2
    db = np.linalg.norm(p - b.position, axis=1)
    truth_b = 100.0 * (1.0 / db) / db ** 2
    np.testing.assert_allclose(per[0], truth_a, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(per[1], truth_b, rtol=1e-9)
    np.testing.assert_allclose(direct_illuminance(p, n, [a, b], occ), truth_a + truth_b, rtol=1e-9)


@pytest.mark.parametrize("scale", [0.01, 1.0, 1000.0])
def test_shadow_edge_just_inside_and_just_outside(scale):
    """A square card between a light and the floor: sensors 0.1% of the shadow size inside the
    geometric shadow are dark, sensors as far outside it are lit."""
    floor = grid_mesh("floor", [-4 * scale, -4 * scale, 0], [8 * scale, 0, 0], [0, 8 * scale, 0], 4, 4)
    # card at z = 1, x, y in [-0.5, 0.5], facing down (single-sided does not matter: it occludes)
    card = grid_mesh("card", [-0.5 * scale, 0.5 * scale, scale], [scale, 0, 0], [0, -scale, 0])
    occ = occ_of(floor, card)
    light = PointLuminaire("L", [0, 0, 3 * scale], np.eye(3), iso(1000.0))
    # shadow of the card edge x = 0.5 on the floor: x = 0.5 * 3 / 2 = 0.75
    edge = 0.75 * scale
    delta = 1e-3 * 1.5 * scale
    ys = np.linspace(-0.6, 0.6, 25) * scale
    inside = np.column_stack([np.full(25, edge - delta), ys, np.zeros(25)])
    outside = np.column_stack([np.full(25, edge + delta), ys, np.zeros(25)])
    n = np.tile([0, 0, 1.0], (25, 1))
    e_in = direct_illuminance(inside, n, [light], occ)
    e_out = direct_illuminance(outside, n, [light], occ)
    assert np.all(e_in == 0)
    d = np.linalg.norm(outside - light.position, axis=1)
    np.testing.assert_allclose(e_out, 1000.0 * (3 * scale / d) / d ** 2, rtol=1e-9)
    # unshadowed: both lit
    assert np.all(direct_illuminance(inside, n, [light], None) > 0)


def test_light_one_centimetre_from_surface():
    floor = grid_mesh("floor", [-1, -1, 0], [2, 0, 0], [0, 2, 0], 2, 2)
    occ = occ_of(floor)
    light = PointLuminaire("L", [0.1, 0.1, 0.01], np.eye(3), iso(500.0))
    p = np.array([[0.1, 0.1, 0.0], [0.11, 0.1, 0.0], [0.2, 0.1, 0.0], [0.9, 0.9, 0.0]])
    n = np.tile([0, 0, 1.0], (4, 1))
    e = direct_illuminance(p, n, [light], occ)
    d = np.linalg.norm(p - light.position, axis=1)
    np.testing.assert_allclose(e, 500.0 * (0.01 / d) / d ** 2, rtol=1e-9)
    assert e[0] == pytest.approx(500.0 / 1e-4)


def test_grazing_receivers():
    """Receivers up to 89.9 degrees off the light: E = I h / d^3 holds, nothing self-shadows."""
    floor = grid_mesh("floor", [-2000, -2000, 0], [4000, 0, 0], [0, 4000, 0], 20, 20)
    occ = occ_of(floor)
    h = 1.0
    light = PointLuminaire("L", [0, 0, h], np.eye(3), iso(1e4))
    theta = np.deg2rad(np.linspace(80, 89.9, 40))
    r = h * np.tan(theta)
    az = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    p = np.column_stack([r * np.cos(az), r * np.sin(az), np.zeros(40)])
    n = np.tile([0, 0, 1.0], (40, 1))
    e = direct_illuminance(p, n, [light], occ)
    d = np.sqrt(r ** 2 + h ** 2)
    np.testing.assert_allclose(e, 1e4 * h / d ** 3, rtol=1e-9)
    # a receiver whose plane contains the light gets exactly 0 (cos = 0), not NaN
    wall_pt = np.array([[0.0, 5.0, h]])
    assert direct_illuminance(wall_pt, [[0, 1.0, 0]], [light], occ)[0] == 0


def test_inverted_normals_single_vs_double_sided():
    """A floor whose normals point down: single-sided gets 0 from a light above, double-sided
    gets the full value; sided-ness can be given per point."""
    floor = grid_mesh("floor", [-1, -1, 0], [0, 2, 0], [2, 0, 0], 2, 2)  # normal -Z
    assert np.allclose(floor.normals, [0, 0, -1])
    occ = occ_of(floor)
    light = PointLuminaire("L", [0, 0, 1.0], np.eye(3), iso(100.0))
    p = np.array([[0.2, 0.3, 0.0], [-0.5, 0.1, 0.0]])
    n = floor.normals[:2]
    assert np.all(direct_illuminance(p, n, [light], occ, False) == 0)
    e2 = direct_illuminance(p, n, [light], occ, True)
    d = np.linalg.norm(p - light.position, axis=1)
    np.testing.assert_allclose(e2, 100.0 / d ** 3, rtol=1e-9)
    mixed = direct_illuminance(p, n, [light], occ, np.array([True, False]))
    assert mixed[0] == pytest.approx(e2[0]) and mixed[1] == 0
    # lit from below through its front: a light under the floor
    below = PointLuminaire("B", [0, 0, -1.0], np.eye(3), iso(100.0))
    np.testing.assert_allclose(direct_illuminance(p, n, [below], occ, False), e2, rtol=1e-9)


def test_closed_box_is_dark_outside_and_lit_inside():
    """A light inside a closed box lights the inside faces and no point outside."""
    box = box_mesh("box", [-1, -1, -1], [1, 1, 1], 3, inward=True)
    occ = occ_of(box)
    light = PointLuminaire("L", [0.2, -0.1, 0.3], np.eye(3), iso(100.0))
    c = box.points[box.triangles].mean(axis=1)
    e_in = direct_illuminance(c, box.normals, [light], occ)
    d = np.linalg.norm(c - light.position, axis=1)
    cos = np.einsum("ij,ij->i", box.normals, (light.position - c) / d[:, None])
    np.testing.assert_allclose(e_in, 100.0 * cos / d ** 2, rtol=1e-9)
    rng = np.random.default_rng(7)
    out = rng.normal(size=(300, 3))
    out = 1.8 * out / np.linalg.norm(out, axis=1)[:, None] * rng.uniform(1.0, 3.0, (300, 1))  # > sqrt(3)
    facing = (light.position - out) / np.linalg.norm(light.position - out, axis=1)[:, None]
    assert np.all(direct_illuminance(out, facing, [light], occ) == 0)


def test_rays_skipped_where_unlit_and_near_field():
    floor = grid_mesh("floor", [-1, -1, 0], [2, 0, 0], [0, 2, 0])
    occ = occ_of(floor)
    light = PointLuminaire("L", [0, 0, 1.0], np.eye(3), cosine_down(100.0), size_m=0.21)
    p = np.array([[0, 0, 0.0], [0.5, 0, 0.0], [0, 0, 2.0]])
    n = np.array([[0, 0, 1.0], [0, 0, -1.0], [0, 0, 1.0]])  # 2nd faces away, 3rd is above the light
    before = occ.rays_cast
    e = direct_illuminance(p, n, [light], occ)
    assert occ.rays_cast - before == 1
    assert e[0] == pytest.approx(100.0) and e[1] == 0 and e[2] == 0
    np.testing.assert_array_equal(near_field_mask(p, [light]), [True, False, True])
    assert direct_illuminance(p, n, [], occ).tolist() == [0, 0, 0]
    with pytest.raises(ValueError, match="shape"):
        direct_illuminance(p, n[:2], [light], occ)
