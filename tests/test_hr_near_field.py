"""The final gather near a sender whose direct light varies over it (issue 10: "kernel
singularities handled, near-field element integration instead of a point rule").

A point on a wall just above a floor sees mostly the floor's strip along the wall. Lit by a lamp
in the room, that strip is darker than the mean of the floor leaves it belongs to, so a gather
that takes each leaf's mean exitance reads the point too bright: +4.6 % of its indirect light
2 cm above the floor at the 2 % target, +7 % at 5 mm. Truth: with a black wall the point's
indirect light is one bounce off the floor, ``int rho Ed(q) / pi cos cos / r^2 dA``, integrated
here by Gauss-Legendre quadrature graded toward the point."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.hr import SolverMesh, solve_indirect
from radiosity.visibility import Occluders

from helpers import rect_grid

I0 = 1000.0                              # [cd] isotropic
LAMP = np.array([2.0, 0.6, 1.2])         # [m] 0.6 m out from the wall, 1.2 m over the floor
RHO = 0.5
HEIGHTS = np.array([0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0])  # [m] over the floor


def _direct(p, n):
    d = p - LAMP
    r = np.linalg.norm(d, axis=1)
    return I0 * np.maximum(0.0, -(n * d).sum(1) / r) / r ** 2


def _graded(a: float, b: float, n_int: int = 30, n_gauss: int = 16):
    """Nodes and weights on [a, b], intervals growing geometrically away from ``a``."""
    g, w = np.polynomial.legendre.leggauss(n_gauss)
    edges = a + np.sign(b - a) * np.r_[0.0, np.geomspace(1e-6, abs(b - a), n_int)]
    lo, hi = edges[:-1, None], edges[1:, None]
    return (0.5 * (hi - lo) * g + 0.5 * (hi + lo)).ravel(), (0.5 * np.abs(hi - lo) * w).ravel()


def one_bounce(x: np.ndarray) -> float:
    """[lux] Light reflected by the 4 x 3 m floor (z = 0, 0 <= y <= 3) onto the wall point ``x``
    (y = 0, facing +y), by quadrature."""
    xl, wl = _graded(x[0], 0.0)
    xr, wr = _graded(x[0], 4.0)
    xs, wx = np.r_[xl, xr], np.r_[wl, wr]
    ys, wy = _graded(0.0, 3.0)
    q = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    w = np.outer(wx, wy).ravel()
    rl = np.sqrt(((q - LAMP[:2]) ** 2).sum(1) + LAMP[2] ** 2)
    Ed = I0 * LAMP[2] / rl ** 3
    v = np.c_[q[:, 0] - x[0], q[:, 1] - x[1], np.full(len(q), -x[2])]
    r2 = (v * v).sum(1)
    cos_wall, cos_floor = v[:, 1] / np.sqrt(r2), x[2] / np.sqrt(r2)
    return float((w * RHO * Ed / np.pi * cos_wall * cos_floor / r2).sum())


@pytest.fixture(scope="module")
def corner():
    floor = rect_grid(np.array([0.0, 0, 0]), np.array([4.0, 0, 0]), np.array([0, 3.0, 0]), 8, 6)
    wall = rect_grid(np.array([0.0, 0, 0]), np.array([0, 0, 2.8]), np.array([4.0, 0, 0]), 8, 6)
    tri = np.concatenate([floor, wall])
    rho = np.r_[np.full(len(floor), RHO), np.full(len(wall), 1e-6)]   # the wall reflects nothing
    pts = tri.reshape(-1, 3)
    occ = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))
    mesh = SolverMesh(tri=tri, rho=rho, material=np.zeros(len(tri), int),
                      flipped=np.zeros(len(tri), bool), target_length=0.0)
    sol = solve_indirect(mesh, _direct, occ, error_target=0.02)
    x = np.c_[np.full(len(HEIGHTS), 1.5), np.full(len(HEIGHTS), 1e-4), HEIGHTS]
    n = np.tile([0.0, 1.0, 0.0], (len(HEIGHTS), 1))
    return sol, x, n


def test_quadrature_converged():
    """The test's quadrature against a finer one (60 intervals of 64 points each way)."""
    assert one_bounce(np.array([1.5, 1e-4, 0.02])) == pytest.approx(105.908, rel=2e-4)


def test_gather_near_a_floor_follows_its_direct_light(corner):
    sol, x, n = corner
    truth = np.array([one_bounce(p) for p in x])
    err = sol.gather(x, n) / truth - 1
    assert np.abs(err[HEIGHTS >= 0.02]).max() < 0.005       # +4.6 % at 2 cm with leaf means
    assert np.abs(err[HEIGHTS < 0.02]).max() < 0.02         # +6.2 / +7.3 % at 1 cm / 5 mm
    # the same solution with each leaf's mean exitance only: the error this test is about
    sol.Ed_vertex, dev = None, sol.Ed_vertex
    try:
        mean_only = sol.gather(x, n) / truth - 1
    finally:
        sol.Ed_vertex = dev
    assert mean_only[HEIGHTS == 0.02][0] > 0.03
