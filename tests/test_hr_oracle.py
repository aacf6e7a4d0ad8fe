"""Refinement oracle (visibility term bounded) and the pymeshlab solver-mesh path."""

from __future__ import annotations

import numpy as np

from radiosity.hr.mesh import build_solver_mesh
from radiosity.hr.oracle import CONFIRM_RAYS, link_error_parts, visibility_uncertainty


def test_visibility_uncertainty_is_bounded_and_vanishes_when_settled():
    v = np.array([0.0, 1.0, 0.5, 0.25, 0.0, 0.0])
    m = np.array([4, 4, 4, 4, 16, CONFIRM_RAYS])
    u = visibility_uncertainty(v, m)
    assert u[1] == 0.0                                   # all rays clear: nothing uncertain
    assert u[2] == np.sqrt(0.25 / 4) and u[3] == np.sqrt(0.25 * 0.75 / 4)   # standard error
    assert u[0] == 1 / 5 and u[4] == 1 / 17              # blocked: posterior mean 1/(m+1)
    assert u[5] == 0.0                                   # confirmed blocked after the re-tests
    # the re-tests shrink the blocked term: 4 -> 16 -> 64 -> 256 rays, then 0
    seq = visibility_uncertainty(np.zeros(4), np.array([4, 16, 64, 256]))
    assert np.all(np.diff(seq) < 0) and seq[-1] == 0.0


def test_error_parts_add_up_and_scale_with_light():
    rng = np.random.default_rng(3)
    k = 50
    args = [rng.random(k) for _ in range(8)]
    p = link_error_parts(*args, n_rays=4)
    assert set(p) == {"form_factor", "visibility", "sender"}
    assert all(np.all(x >= 0) for x in p.values())
    # every term is linear in the receiver's rho A
    p2 = link_error_parts(2 * args[0], *args[1:], n_rays=4)
    for name in p:
        np.testing.assert_allclose(p2[name], 2 * p[name])


class _Scene:
    """Unit cube (inward) of 12 triangles, one double-sided 1 x 1 partition inside."""

    def __init__(self):
        v = np.array([[i, j, l] for i in (0, 1) for j in (0, 1) for l in (0, 1)], float)
        f = np.array([[0, 2, 3], [0, 3, 1], [4, 5, 7], [4, 7, 6], [0, 1, 5], [0, 5, 4],
                      [2, 6, 7], [2, 7, 3], [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5]])
        part = np.array([[0.5, 0.0, 0.0], [0.5, 1.0, 0.0], [0.5, 1.0, 1.0], [0.5, 0.0, 1.0]])
        self.points = np.concatenate([v, part])
        self.triangles = np.concatenate([f, [[8, 9, 10], [8, 10, 11]]])
        self.reflectance = np.array([0.5] * 12 + [0.8] * 2)
        self.double_sided = np.array([False] * 12 + [True] * 2)


def test_remeshed_solver_mesh_keeps_area_materials_and_sides():
    sc = _Scene()
    m = build_solver_mesh(sc, target_patches=400)
    a = 0.5 * np.linalg.norm(np.cross(m.tri[:, 1] - m.tri[:, 0], m.tri[:, 2] - m.tri[:, 0]),
                             axis=1)
    assert 200 < len(m) < 1200                     # the budget decides the size, not the input
    assert a.min() > 0
    # area per material survives remeshing: 6 m^2 of walls, 1 m^2 partition on each side
    np.testing.assert_allclose(a[m.rho == 0.5].sum(), 6.0, rtol=1e-6)
    np.testing.assert_allclose(a[(m.rho == 0.8) & ~m.flipped].sum(), 1.0, rtol=1e-6)
    np.testing.assert_allclose(a[(m.rho == 0.8) & m.flipped].sum(), 1.0, rtol=1e-6)
    # every partition triangle lies in x = 0.5; walls keep their cube faces
    c = m.tri.mean(1)
    assert np.allclose(c[m.rho == 0.8, 0], 0.5, atol=1e-9)
    n = np.cross(m.tri[:, 1] - m.tri[:, 0], m.tri[:, 2] - m.tri[:, 0])
    back = (m.rho == 0.8) & m.flipped
    assert np.all(n[back, 0] * n[(m.rho == 0.8) & ~m.flipped][:1, 0] < 0)
    ref = build_solver_mesh(sc, target_patches=400)
    np.testing.assert_array_equal(ref.tri, m.tri)   # deterministic
