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
    import copy

    from radiosity.hr.gather import SenderTables

    mean = copy.copy(sol)
    mean.Ed_vertex = None
    mean.senders = SenderTables(sol.elements, sol.clusters)   # its own light-weighted patterns
    mean_only = mean.gather(x, n) / truth - 1
    assert mean_only[HEIGHTS == 0.02][0] > 0.03


# ---------------------------------------------------------------------------------- the shelf
SHELF_LAMP = np.array([2.8, 2.0, 1.0])   # [m] isotropic I0, beside a shelf
SHELF_H = 0.1                            # [m] the shelf's height over the floor


def _shelf_one_bounce(x: np.ndarray) -> float:
    """[lux] Light the 4 x 4 m floor (rho RHO) reflects onto the shelf's underside point ``x``
    (facing down; the floor lit by the lamp except in the shelf's shadow, an axis-aligned square
    by central projection), by Gauss-Legendre quadrature on intervals graded toward ``x`` with
    breaks at the shadow's edges."""
    s = SHELF_LAMP[2] / (SHELF_LAMP[2] - SHELF_H)
    lo = SHELF_LAMP[:2] + (np.array([1.5, 1.5]) - SHELF_LAMP[:2]) * s
    hi = SHELF_LAMP[:2] + (np.array([2.5, 2.5]) - SHELF_LAMP[:2]) * s
    g, w = np.polynomial.legendre.leggauss(12)

    def axis(c, a, b):
        br = {0.0, 4.0, a, b} | {c + t for t in np.geomspace(1e-3, 4, 30)} \
            | {c - t for t in np.geomspace(1e-3, 4, 30)}
        br = np.array(sorted(v for v in br if 0 <= v <= 4))
        lo_, hi_ = br[:-1, None], br[1:, None]
        return (0.5 * (hi_ - lo_) * g + 0.5 * (hi_ + lo_)).ravel(), (0.5 * (hi_ - lo_) * w).ravel()

    xs, wx = axis(x[0], lo[0], hi[0])
    ys, wy = axis(x[1], lo[1], hi[1])
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    lit = ~((X > lo[0]) & (X < hi[0]) & (Y > lo[1]) & (Y < hi[1]))
    Ed = I0 * SHELF_LAMP[2] / ((X - SHELF_LAMP[0]) ** 2 + (Y - SHELF_LAMP[1]) ** 2
                               + SHELF_LAMP[2] ** 2) ** 1.5 * lit
    r2 = (X - x[0]) ** 2 + (Y - x[1]) ** 2 + x[2] ** 2
    return float((np.outer(wx, wy) * RHO * Ed / np.pi * x[2] ** 2 / r2 ** 2).sum())


@pytest.mark.xfail(strict=True, reason="a shadow edge that all four points of the element rule "
                   "miss: floor leaves beside the shelf's shadow lit along 3 of 16 cm are "
                   "believed dark and never split (README, Senders next to the point)")
def test_shelf_underside_is_right_or_its_estimate_says_not():
    """A 1 m square shelf 10 cm over a floor lit from beside it (black shelf, so its underside
    receives one bounce off the floor): at the 2 % target of the total light the underside
    points read 25-33 % low while the estimate says 1.6 %, met. Either the light is right or
    the estimate must not report the target met."""
    floor = rect_grid(np.array([0.0, 0, 0]), np.array([4.0, 0, 0]), np.array([0, 4.0, 0]), 8, 8)
    o = np.array([1.5, 1.5, SHELF_H])
    under = rect_grid(o, np.array([0, 1.0, 0]), np.array([1.0, 0, 0]), 2, 2)      # faces down
    top = rect_grid(o + [0, 0, 1e-3], np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 2, 2)
    tri = np.concatenate([floor, under, top])
    rho = np.r_[np.full(len(floor), RHO), np.full(len(under) + len(top), 1e-6)]
    pts = tri.reshape(-1, 3)
    occ = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))

    def direct(p, n):
        d = p - SHELF_LAMP
        r = np.linalg.norm(d, axis=1)
        e = I0 * np.maximum(0.0, -(n * d).sum(1) / r) / r ** 2
        return np.where(occ.occluded(p, np.broadcast_to(SHELF_LAMP, p.shape), n, None), 0.0, e)

    mesh = SolverMesh(tri=tri, rho=rho, material=np.zeros(len(tri), int),
                      flipped=np.zeros(len(tri), bool), target_length=0.0)
    target = 0.02
    sol = solve_indirect(mesh, direct, occ, error_target=target, error_of="total")
    x = np.c_[[2.0, 2.3, 2.4, 2.45, 2.49], np.full(5, 2.0), np.full(5, SHELF_H - 1e-4)]
    n = np.tile([0.0, 0.0, -1.0], (5, 1))
    truth = np.array([_shelf_one_bounce(p) for p in x])
    err = np.abs(sol.gather(x, n) / truth - 1)
    assert err.max() < 0.05 or not sol.stats.converged


def test_the_variation_keeps_each_leaf_s_light():
    """Kept >= 0, the linear fit of a leaf lit at one rule point only ([1, 0, 0]: vertex values
    [5/3, -1/3, -1/3] of mean 1/3) must still carry the leaf's mean exitance: seen from above
    its centroid, where the kernel is symmetric, its variation adds (almost) nothing. Clipped
    alone it added 12 % of the leaf's light."""
    from types import SimpleNamespace

    from radiosity.hr.direct_light import _VERTEX_FROM_RULE
    from radiosity.hr.formfactor import point_triangle
    from radiosity.hr.gather import near_leaf_variation

    v = np.array([[1.0, 0, 0], [-0.5, np.sqrt(3) / 2, 0], [-0.5, -np.sqrt(3) / 2, 0]])
    e3 = np.array([1.0, 0.0, 0.0])
    elem = SimpleNamespace(child=np.array([-1]), radius=np.array([1.0]),
                           centroid=v.mean(0)[None], normal=np.array([[0.0, 0, 1]]),
                           rho=np.array([1.0]), verts=v[None])
    sol = SimpleNamespace(elements=elem, B_elem=np.array([e3.mean()]),
                          Ed_vertex=(_VERTEX_FROM_RULE @ e3 - e3.mean())[None])
    x, n = np.array([[0.0, 0, 2.0]]), np.array([[0.0, 0, -1]])     # radius / distance 0.5
    mean_light = float(point_triangle(x, n, v[None])[0]) * e3.mean()
    var = near_leaf_variation(sol, x, n, np.array([0]), np.array([0]))[0]
    assert abs(var) < 0.02 * mean_light
