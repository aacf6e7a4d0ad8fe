"""Thin walls (issue 9, the Teapot's closed cavities): a closed vessel whose walls are much
thinner than the solver's patches, lit from outside, must stay dark inside.

The 2 mm walls of a 15 cm capped cylinder under 10 cm root patches: the chords of its outer
surface dip ~9 mm into the cavity, so solver elements stood in the cavity facing out (lit,
and seen from it); a floor patch reaching under the pot took the pot's inner floor 2 mm up for
the surface it stands for and was lifted into it; a cluster holding both faces of the wall sent
the outer face's light in through visibility samples that all fell on the inner one. Each is
fixed at its cause (:mod:`radiosity.hr.walls`, :func:`radiosity.hr.deviation.patch_deviation`,
the gather's light-weighted cluster samples; elements are also shadowed as the input shadows
them, :func:`radiosity.hr.deviation.direct_on_input`). At draft quality the cavity's sensors
read at most 3.0 % (mean 1.4 %) of the outside's light before, 0.7 % (0.6 %) after. The solver's own
cavity elements still got up to 2.9 % of the lit exitance over its links, traced between chords
that cut through the wall and drawing a cluster's samples by area: they are traced against the
input between points lifted onto it, a cluster's samples drawn by light
(:mod:`radiosity.hr.sight`). Lit inside, the vessel keeps its flux and the outside stays dark.
"""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.bake import build_occluders
from radiosity.hr import build_solver_mesh, solve_indirect
from radiosity.hr.solver import patch_deviation
from radiosity.hr.walls import crossing_patches, split_wall_crossings

from hard_scenes import direct_of, thin_walled_pot

WALL = 0.002
DRAFT = 0.05
PATCHES = 1000          # a 10.6 cm target edge: 50x the wall


def _solve(case):
    occ = build_occluders(case.scene)
    sol = solve_indirect(case.scene, direct_of(case.lights, occ), occ, error_target=DRAFT,
                         seed=0, target_patches=PATCHES)
    return occ, sol


@pytest.fixture(scope="module")
def lit_outside():
    case = thin_walled_pot(WALL)
    occ, sol = _solve(case)
    return case, occ, sol, sol.gather(case.points, case.normals, theta=0.3)


@pytest.fixture(scope="module")
def remeshed():
    case = thin_walled_pot(WALL)
    occ = build_occluders(case.scene)
    return occ, build_solver_mesh(case.scene, target_patches=PATCHES)


def test_wall_crossings_are_split(remeshed):
    # the cause: patches of one face meet the wall's other face
    occ, mesh = remeshed
    before = int(crossing_patches(mesh, occ).sum())
    assert before >= 20
    split, left = split_wall_crossings(mesh, occ)
    assert left == int(crossing_patches(split, occ).sum())
    # the side's chords no longer cross; what is left hugs the 90 degree rims, within 1.5 cm
    # of a cap (chords along a crease meet the corner however short they are)
    assert 0 < left < before and len(split) <= 2 * len(mesh)
    z = split.tri[crossing_patches(split, occ)].mean(axis=1)[:, 2]
    assert np.all((z < 0.015) | (z > 0.3 - 0.015))
    assert np.sum(split.flipped) == np.sum(mesh.flipped) == 0


def test_floor_under_the_pot_stands_for_the_floor(remeshed):
    # the pot's inner floor 2 mm above a floor patch is not the surface that patch stands for
    # (main: 22 floor patches lifted 2 mm, into the pot)
    occ, mesh = remeshed
    dev = patch_deviation(mesh, occ)
    floor = np.abs(mesh.tri[:, :, 2]).max(axis=1) < 1e-9
    assert floor.sum() > 100 and np.all(dev[floor] == 0)


def test_closed_vessel_lit_from_outside_is_dark_inside(lit_outside):
    case, occ, sol, g = lit_outside
    k = 3 * (len(case.points) // 4)
    inside, outside = g[:k], g[k:]
    assert outside.min() > 1.0                       # lux: the outside is lit
    # analytic truth 0 inside, point by point (before the walls were split: up to 96 % of the
    # outside's mean; links traced against the solver mesh: 0.98 %; against the input 0.19 %)
    assert np.all(inside <= 0.005 * outside.mean()), inside.max() / outside.mean()


def _facing_cavity(sol):
    """Leaves on the cavity's faces (inner side, floor and ceiling) and the leaves' exitances."""
    el, lv = sol.elements, sol.leaves
    c, nz = el.centroid[lv], el.normal[lv][:, 2]
    r = np.hypot(c[:, 0], c[:, 1])
    radial = np.einsum("ij,ij->i", el.normal[lv][:, :2], c[:, :2]) / np.maximum(r, 1e-9)
    inner = (r < 0.15) & ((radial < -0.5) | ((nz > 0.5) & (c[:, 2] > 0.001) & (c[:, 2] < 0.1))
                          | ((nz < -0.5) & (c[:, 2] > 0.2)))
    return inner, np.asarray(sol.B_elem)[lv]


def test_patches_left_crossing_are_reported(lit_outside):
    # what the splitting could not resolve is said, not passed over by the estimate
    case, occ, sol, _ = lit_outside
    assert sol.stats.wall_crossings == int(crossing_patches(sol.mesh, occ).sum()) > 0
    assert f"{sol.stats.wall_crossings} solver patches still cross a thin wall" \
        in sol.stats.stop_reason


def test_closed_vessel_lit_from_outside_no_direct_light_inside(lit_outside):
    case, occ, sol, _ = lit_outside
    inner, _ = _facing_cavity(sol)
    assert inner.sum() > 50
    assert sol.Ed_leaf[inner].max() == 0.0


def test_closed_vessel_lit_from_outside_solver_elements_dark_inside(lit_outside):
    # links traced against the solver mesh: max 2.9 % (mean 0.36 %) of the lit exitance
    case, occ, sol, _ = lit_outside
    inner, B = _facing_cavity(sol)
    assert B[inner].max() <= 0.01 * B[sol.Ed_leaf > 0].mean()


def test_closed_vessel_lit_inside_keeps_its_flux_and_dark_outside():
    case = thin_walled_pot(WALL, lamp_inside=True)
    occ, sol = _solve(case)
    assert sol.emitted_flux == pytest.approx(case.flux, rel=0.005)
    # a closed cavity of rho 0.6 at draft quality (links traced against the solver mesh:
    # -1.4 %; against the input, its cluster samples drawn by light: -0.02 %)
    assert sol.absorbed_flux == pytest.approx(sol.emitted_flux, rel=0.005)
    g = sol.gather(case.points, case.normals, theta=0.3)
    k = 3 * (len(case.points) // 4)
    assert np.all(g[k:] <= 0.01 * g[:k].mean())


def test_links_across_the_wall_are_blocked(remeshed):
    # the cause: chords of the wall's two faces that face each other, joined by shadow rays
    # that cut through no triangle of the solver mesh (16 of 37 such pairs seen > 50 %)
    from radiosity.hr.cluster import ClusterTree
    from radiosity.hr.deviation import mesh_occluders
    from radiosity.hr.elements import Elements
    from radiosity.hr.links import geometric_form_factors, link_visibility
    from radiosity.hr.sight import InputSight

    occ, mesh = remeshed
    mesh, _ = split_wall_crossings(mesh, occ, max_patches=2 * len(mesh))
    elem = Elements(mesh.tri, mesh.rho)
    tree = ClusterTree(mesh.tri, elem.normal, elem.area)
    c, n = elem.centroid, elem.normal
    r = np.hypot(c[:, 0], c[:, 1])
    radial = np.einsum("ij,ij->i", n[:, :2], c[:, :2]) / np.maximum(r, 1e-9)
    inner = (radial < -0.9) | ((n[:, 2] > 0.9) & (c[:, 2] > 1e-3) & (r < 0.15))
    outer = (radial > 0.9) | ((n[:, 2] < -0.9) & (c[:, 2] < 1e-3) & (r < 0.15))
    i, j = np.nonzero(inner[:, None] & outer[None]
                      & (np.linalg.norm(c[:, None] - c[None], axis=2) < 0.03))
    F0, _ = geometric_form_factors(elem, tree, i, j)
    i, j = i[F0 > 0], j[F0 > 0]
    assert len(i) >= 30
    through_mesh = link_visibility(elem, tree, i, j, mesh_occluders(mesh), 16,
                                   np.random.default_rng(0))
    assert np.sum(through_mesh > 0.5) >= 10
    sight = InputSight(mesh, occ)
    assert np.all(link_visibility(elem, tree, i, j, sight, 16, np.random.default_rng(0)) == 0)
