"""A lid sunk into a vessel's rim (issue 9, the Teapot under its lid): the cavity stays dark.

The Teapot's lid is a separate solid whose rim is sunk into the body's rim wall; coarsened to
the solver's 10 cm patches, 44 of its underside patches reach through that 4 mm wall onto the
body's lit outside. Such a patch stands for the dark underside and the lit outside at once: one
exitance, gathered through its outer part and sent into the vessel through its inner part. Its
plane is not met by a surface facing *against* it (the thin-wall rule of
:mod:`radiosity.hr.walls`): the wall stands across it. Here: a thin-walled open cup on a lit
floor, a solid lid 2 cm wider than the cup resting 1 mm deep in its rim (a closed cavity: the
truth inside is 0). On main the cavity read 23-65 % of the lit floor beside the cup (the lid's
underside patches straddling the rim: lit through their overhang, seen from inside); patches
cut through steeply by a surface going on to both sides of their plane are now split where
they cross it: 2-3 %.
"""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.bake import build_occluders
from radiosity.geometry import MeshData, Scene, grid_mesh
from radiosity.hr import build_solver_mesh, solve_indirect
from radiosity.hr.walls import crossing_patches

from hard_scenes import capped_cylinder, direct_of, isotropic

RADIUS, WALL, HEIGHT = 0.15, 0.003, 0.2
LID_R, LID_T, SINK = 0.17, 0.01, 0.001
PATCHES = 1000
DRAFT = 0.05


def _annulus(r0, r1, z, n_seg, up):
    u = 2 * np.pi * np.arange(n_seg) / n_seg
    ring = lambda r: np.stack([r * np.cos(u), r * np.sin(u), np.full(n_seg, z)], 1)  # noqa: E731
    i = np.arange(n_seg)
    j = (i + 1) % n_seg
    t = np.concatenate([np.stack([i, j, n_seg + j], 1), np.stack([i, n_seg + j, n_seg + i], 1)])
    return np.concatenate([ring(r0), ring(r1)]), (t if up else t[:, [0, 2, 1]])


def _open_cylinder(r, z0, z1, outward, n_seg):
    p, t = capped_cylinder(r, z0, z1, n_seg, 8, outward=outward)
    top = np.all(np.abs(p[t][:, :, 2] - z1) < 1e-12, axis=1)
    return p, t[~top]


def lid_on_cup(n_seg: int = 96) -> Scene:
    """A cup (walls :data:`WALL` thick, open at the top, rim annulus at :data:`HEIGHT`) on a
    2 x 2 m floor, and a solid lid of radius :data:`LID_R` whose underside lies :data:`SINK`
    below the rim: the rim is sunk into the lid all round."""
    parts = [_open_cylinder(RADIUS, 0.0, HEIGHT, True, n_seg),
             _open_cylinder(RADIUS - WALL, WALL, HEIGHT, False, n_seg),
             _annulus(RADIUS - WALL, RADIUS, HEIGHT, n_seg, True)]
    pts, tri, base = [], [], 0
    for p, t in parts:
        pts.append(p)
        tri.append(t + base)
        base += len(p)
    cup = MeshData("cup", np.concatenate(pts), np.concatenate(tri), reflectance=0.6)
    lp, lt = capped_cylinder(LID_R, HEIGHT - SINK, HEIGHT - SINK + LID_T, n_seg, 2)
    lid = MeshData("lid", lp, lt, reflectance=0.6)
    floor = grid_mesh("floor", [-1, -1, 0], [2, 0, 0], [0, 2, 0], 2, 2, reflectance=0.5)
    return Scene([cup, lid, floor])


def _sensors(m: int = 20, seed: int = 0):
    """Cavity sensors (inner floor, lid underside, inner side: ``m`` each, 0.1 mm off), then
    ``m`` on the floor beside the cup."""
    rng = np.random.default_rng(seed)
    rin = RADIUS - WALL
    rr = np.sqrt(rng.uniform(0, 1, m)) * (rin - 0.01)
    a = rng.uniform(0, 2 * np.pi, m)
    c, s = np.cos(a), np.sin(a)
    bottom = np.stack([rr * c, rr * s, np.full(m, WALL + 1e-4)], 1)
    under = np.stack([rr * c, rr * s, np.full(m, HEIGHT - SINK - 1e-4)], 1)
    side = np.stack([(rin - 1e-4) * c, (rin - 1e-4) * s, rng.uniform(WALL + 0.01, HEIGHT - 0.01, m)], 1)
    ro = rng.uniform(RADIUS + 0.005, 0.3, m)
    out = np.stack([ro * c, ro * s, np.full(m, 1e-4)], 1)
    up, down = np.tile([0, 0, 1.0], (m, 1)), np.tile([0, 0, -1.0], (m, 1))
    return (np.concatenate([bottom, under, side, out]),
            np.concatenate([up, down, -np.stack([c, s, 0 * a], 1), up]))


@pytest.fixture(scope="module")
def remeshed():
    scene = lid_on_cup()
    occ = build_occluders(scene)
    return occ, build_solver_mesh(scene, target_patches=PATCHES)


def _lid_underside(mesh):
    c = mesh.tri.mean(axis=1)
    n = np.cross(mesh.tri[:, 1] - mesh.tri[:, 0], mesh.tri[:, 2] - mesh.tri[:, 0])
    n /= np.linalg.norm(n, axis=1)[:, None]
    # (the remesher moves some of their vertices onto the rim, 1 mm up)
    return (np.abs(c[:, 2] - (HEIGHT - SINK)) < 2 * SINK) & (n[:, 2] < -0.9)


def test_lid_patches_across_the_rim_are_crossing(remeshed):
    # the cause: underside patches reaching across the rim wall (inside the cup and on the
    # lit overhang at once); main flagged none of them (the wall does not face against them)
    occ, mesh = remeshed
    r = np.hypot(mesh.tri[:, :, 0], mesh.tri[:, :, 1])
    straddle = (_lid_underside(mesh) & (r.min(axis=1) < RADIUS - WALL - 0.005)
                & (r.max(axis=1) > RADIUS + 0.005))
    assert straddle.sum() >= 10
    assert np.all(crossing_patches(mesh, occ)[straddle])


def test_a_floor_under_a_standing_wall_is_not_crossing(remeshed):
    # contact is not crossing: the cup's walls end on the floor's patches
    occ, mesh = remeshed
    floor = np.abs(mesh.tri[:, :, 2]).max(axis=1) < 1e-9
    r = np.hypot(mesh.tri[:, :, 0], mesh.tri[:, :, 1])
    under = floor & (r.min(axis=1) < RADIUS - WALL) & (r.max(axis=1) > RADIUS)
    assert under.sum() >= 5
    assert not crossing_patches(mesh, occ)[under].any()


def test_cavity_under_a_sunk_lid_is_dark():
    scene = lid_on_cup()
    occ = build_occluders(scene)
    sol = solve_indirect(scene, direct_of([isotropic([0.3, 0.2, 1.2], 100.0)], occ), occ,
                         error_target=DRAFT, seed=0, target_patches=PATCHES, refine_gaps=False)
    x, n = _sensors()
    g = sol.gather(x, n, theta=0.3)
    inside, outside = g[:-20], g[-20:]
    assert outside.min() > 0.5                                   # lux: the floor is lit
    # analytic truth 0 inside, point by point (main: up to 65 % of the outside's mean)
    assert np.all(inside <= 0.05 * outside.mean()), inside.max() / outside.mean()
