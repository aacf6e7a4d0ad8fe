"""A cavity closed by a contact line (issue 9, the Teapot's base recess): a 1 cm-walled cloche
standing on a lit floor, its cavity closed by the floor itself, stays dark inside (truth 0).

Known failure, traced: the floor's root patches span the cloche's foot ring (the floor is
remeshed on its own, the ring is not in it) -- one exitance for the lit floor outside and the
dark floor inside; links from them into the cavity are seen at visibility 0.3-0.4 after 64 rays
(from their inner part) and carry the outer part's light: at draft quality the cavity reads
15 % of the floor beside it. Splitting such patches at the contact cut that to 1.7 % but woke
the gap refinement (4 s -> 625 s); the hierarchy does not split a leaf whose visible part and
lit part differ.
"""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.bake import build_occluders
from radiosity.geometry import MeshData, Scene, grid_mesh
from radiosity.hr import solve_indirect

from hard_scenes import capped_cylinder, direct_of, isotropic

RADIUS, WALL, HEIGHT = 0.15, 0.01, 0.2


def cloche(n_seg: int = 96) -> Scene:
    """An upturned cup (outer side and top, inner side and ceiling, the foot ring's bottom
    annulus on the floor) standing on a 2 x 2 m floor: a cavity closed by the floor."""
    def open_bottom(r, z1, outward):
        p, t = capped_cylinder(r, 0.0, z1, n_seg, 8, outward=outward)
        bottom = np.all(np.abs(p[t][:, :, 2]) < 1e-12, axis=1)
        return p, t[~bottom]

    po, to = open_bottom(RADIUS, HEIGHT, True)
    pi_, ti = open_bottom(RADIUS - WALL, HEIGHT - WALL, False)
    u = 2 * np.pi * np.arange(n_seg) / n_seg
    ring = lambda r: np.stack([r * np.cos(u), r * np.sin(u), 0 * u], 1)  # noqa: E731
    i = np.arange(n_seg)
    j = (i + 1) % n_seg
    ta = np.concatenate([np.stack([i, n_seg + j, j], 1), np.stack([i, n_seg + i, n_seg + j], 1)])
    pts = np.concatenate([po, pi_, ring(RADIUS), ring(RADIUS - WALL)])
    tri = np.concatenate([to, ti + len(po), ta + len(po) + len(pi_)])
    floor = grid_mesh("floor", [-1, -1, 0], [2, 0, 0], [0, 2, 0], 2, 2, reflectance=0.5)
    return Scene([MeshData("cloche", pts, tri, reflectance=0.6), floor])


@pytest.fixture(scope="module")
def gathered():
    """Indirect light [lux] at 20 points on the floor inside, 20 under the cloche's ceiling and
    20 on the floor outside it."""
    scene = cloche()
    occ = build_occluders(scene)
    sol = solve_indirect(scene, direct_of([isotropic([0.3, 0.2, 1.2], 100.0)], occ), occ,
                         error_target=0.05, seed=0, target_patches=1000)
    rng = np.random.default_rng(0)
    m = 20
    rr = np.sqrt(rng.uniform(0, 1, m)) * (RADIUS - WALL - 0.005)
    a = rng.uniform(0, 2 * np.pi, m)
    ro = rng.uniform(RADIUS + 0.005, 0.3, m)
    ceiling = HEIGHT - WALL - 1e-4
    x = np.concatenate([np.stack([rr * np.cos(a), rr * np.sin(a), np.full(m, 1e-4)], 1),
                        np.stack([rr * np.cos(a), rr * np.sin(a), np.full(m, ceiling)], 1),
                        np.stack([ro * np.cos(a), ro * np.sin(a), np.full(m, 1e-4)], 1)])
    n = np.concatenate([np.tile([0, 0, 1.0], (m, 1)), np.tile([0, 0, -1.0], (m, 1)),
                        np.tile([0, 0, 1.0], (m, 1))])
    g = sol.gather(x, n, theta=0.3)
    return g[:2 * m], g[2 * m:]


def test_the_floor_beside_the_cloche_is_lit(gathered):
    """The case's precondition (apart, so that the xfail below fails only on the cavity)."""
    _, outside = gathered
    assert outside.min() > 0.2                       # lux: lit (some in its shadow)


@pytest.mark.xfail(strict=True, reason="floor patches spanning a contact line leak (module doc)")
def test_cavity_closed_by_a_contact_line_is_dark(gathered):
    inside, outside = gathered
    # analytic truth 0 inside, point by point (15 % of the outside's mean today)
    assert np.all(inside <= 0.005 * outside.mean()), inside.max() / outside.mean()
