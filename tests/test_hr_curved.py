"""Curved surfaces through the solver mesh (issue 9 §2, issue 10): the solver's elements lie on
its remeshed chords, the texels and sensors on the exact input.

* A **ball lit from outside** in a closed room: the chords lie inside the input ball, so with
  the input as the solver's occluders they were shadowed (4.6 % of the lamp's flux lost). The
  solver now traces its elements against its own mesh: all the flux lands, absorbed = emitted,
  and the gathered mean over all input surfaces is the closed-room truth
  ``Phi rho / (A (1 - rho))`` -- which also needs the gather to ignore the input ball just
  behind each sender chord (:func:`radiosity.hr.solver.patch_deviation`: without it -5.6 %).
* A **torus lit inside its tube** (convex one way, saddle the other): 9 % lost before; and its
  gather, with every element at exitance 1, receives 1 everywhere (senders lifted clear of the
  input by their largest distance behind it, :func:`patch_deviation`).
* :func:`patch_deviation` itself: the sagitta on a ball (input in front of the chords), at most
  a crossing's depth inside a sphere (input behind them), zero on planes and for a plate 1 cm
  above another (a parallel surface is not the patch's own).
"""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.bake import build_occluders
from radiosity.geometry import MeshData, Scene, grid_mesh
from radiosity.hr import build_solver_mesh, solve_indirect
from radiosity.hr.solver import patch_deviation

from hard_scenes import ball_in_room, direct_of, icosphere, torus

DRAFT = 0.05


def _solve(case, **kw):
    occ = build_occluders(case.scene)
    sol = solve_indirect(case.scene, direct_of(case.lights, occ), occ, error_target=DRAFT,
                         seed=0, **kw)
    return occ, sol


@pytest.fixture(scope="module")
def ball():
    case = ball_in_room()
    occ, sol = _solve(case, target_patches=600)
    return case, sol, sol.gather(case.points, case.normals, theta=0.3)


def test_ball_lit_from_outside_catches_all_flux(ball):
    case, sol, _ = ball
    assert sol.emitted_flux == pytest.approx(case.flux, rel=0.005)
    assert sol.absorbed_flux == pytest.approx(sol.emitted_flux, rel=0.005)


def test_ball_gathered_mean_is_the_closed_room_truth(ball):
    case, sol, g = ball
    truth = case.flux * case.rho / (case.area * (1 - case.rho))
    # 600 area-uniform sensors: the sample mean's own spread is ~0.5 % here
    assert g.mean() == pytest.approx(truth, rel=0.015)
    assert np.all(np.isfinite(g)) and g.min() >= 0


@pytest.fixture(scope="module")
def lit_torus():
    case = torus(0.5, n_major=96, n_minor=32, n_sensors=300)
    return case, _solve(case, target_patches=400)[1]


def test_torus_lit_inside_conserves_energy(lit_torus):
    case, sol = lit_torus
    assert sol.emitted_flux == pytest.approx(case.flux, rel=0.005)
    assert sol.absorbed_flux == pytest.approx(sol.emitted_flux, rel=0.005)


def test_torus_gather_sees_the_whole_enclosure(lit_torus):
    # every element at exitance 1: a point anywhere inside a closed enclosure receives 1 lux
    # (less only the chords' area deficit). Senders left behind the input surface are shadowed
    # by it: probed at 7 points per patch the lift missed most of a saddle patch's largest
    # distance (mean 0.957, min 0.914); lifted per point onto the input 0.986 / 0.958
    import copy

    from radiosity.hr.gather import SenderTables

    case, sol = lit_torus
    unit = copy.copy(sol)
    unit.B_elem = np.ones_like(np.asarray(sol.B_elem))
    unit.B_node = np.ones_like(np.asarray(sol.B_node))
    unit.Ed_vertex = None                     # uniform over each element too
    unit.senders = SenderTables(sol.elements, sol.clusters)   # patterns weighted by these
    g = unit.gather(case.points, case.normals, theta=0.3)
    assert g.mean() > 0.98 and g.min() > 0.95
    # a few points on the inner equator gather up to 3 % more (as many at 16 rays and theta
    # 0.1: not sampling; the chords' near field), on main too (1.5 %)
    assert g.max() < 1.04


def test_patch_deviation_is_the_sagitta_in_front_and_zero_on_planes():
    pts, tri = icosphere(4, 1.0)
    # outward ball: its chords lie inside, the input in front of them by the sagitta
    ball = Scene([MeshData("s", pts, tri[:, [0, 2, 1]])])
    mesh = build_solver_mesh(ball, target_patches=200)
    dev = patch_deviation(mesh, build_occluders(ball))
    c = mesh.tri.mean(axis=1)
    gap = np.abs(1.0 - np.linalg.norm(c, axis=1))       # centroid's distance to the sphere
    assert np.mean(dev > 0) > 0.99
    # the largest of the patch's sample points: at least the centroid's depth, within the
    # remesher's tolerance of it (the input itself is a polyhedron up to ~1.5 mm under it)
    assert np.all(dev >= gap - 2e-3) and np.all(dev <= 1.5 * gap + 2e-3)
    # seen from inside the input lies *behind* the chords: it cannot block what they send, so
    # only where a patch crosses its input (pokes out of it) is a little of it in front
    sphere = Scene([MeshData("s", pts, tri)])
    mesh = build_solver_mesh(sphere, target_patches=200)
    dev = patch_deviation(mesh, build_occluders(sphere))
    gap = np.abs(1.0 - np.linalg.norm(mesh.tri.mean(axis=1), axis=1))
    assert np.median(dev) < 0.2 * np.median(gap) and np.all(dev <= 0.3 * gap.max())

    plates = Scene([grid_mesh("a", [0, 0, 0], [1, 0, 0], [0, 1, 0], 4, 4),
                    grid_mesh("b", [0, 0, 0.01], [1, 0, 0], [0, 1, 0], 4, 4)])
    mesh = build_solver_mesh(plates, target_patches=100)
    assert np.all(patch_deviation(mesh, build_occluders(plates)) == 0)


def test_double_sided_ball_lit_on_its_back_face_gets_the_same_light():
    # the solver's back copy of a double-sided surface faces against the input's authored
    # normal: its points must still count that triangle as their own input surface, or the input
    # shadows them (a ball authored inward, double-sided, lit from outside got 0.05 lm of the
    # 54.9 lm an outward single-sided ball gets)
    from radiosity.geometry import box_mesh

    from hard_scenes import isotropic

    pts, tri = icosphere(3, 0.5)
    centre = np.array([1.5, 1.0, 0.8])
    room = box_mesh("room", [0, 0, 0], [3, 2, 2.5], n=2, inward=True, reflectance=0.5)
    flux = []
    for winding, two in ((tri[:, [0, 2, 1]], False), (tri, True)):
        ball = MeshData("ball", pts + centre, winding, reflectance=0.5, double_sided=two)
        scene = Scene([room, ball])
        occ = build_occluders(scene)
        sol = solve_indirect(scene, direct_of([isotropic([1.5, 1.0, 2.0], 100.0)], occ), occ,
                             error_target=0.05, seed=0, target_patches=600, max_rounds=1)
        el, lv = sol.elements, sol.leaves
        c = el.centroid[lv]
        outer = (np.einsum("ij,ij->i", el.normal[lv], c - centre) > 0) \
            & (np.linalg.norm(c - centre, axis=1) < 0.6)
        flux.append(float((sol.Ed_leaf[outer] * el.area[lv][outer]).sum()))
    assert flux[0] > 40.0 and flux[1] == pytest.approx(flux[0], rel=0.02)


def test_sensor_solve_on_a_curved_surface(lit_torus):
    # the sensors' importance walk views the solution without its mesh: the gather's lift of
    # senders behind a curved input must not need one (AttributeError on 9ee2ba7..)
    case, sol = lit_torus
    occ = build_occluders(case.scene)
    pts, nrm = case.points[:40], case.normals[:40]
    s = solve_indirect(case.scene, direct_of(case.lights, occ), occ, error_target=DRAFT, seed=0,
                       target_patches=400, importance_points=(pts, nrm))
    got = s.gather(pts, nrm, theta=0.3)
    ref = sol.gather(pts, nrm, theta=0.3)
    assert np.all(np.isfinite(got)) and np.mean(np.abs(got / ref - 1)) < 0.05


def test_kept_sender_patterns_give_the_same_gather(lit_torus, monkeypatch):
    """The gather keeps each sender's shadow-ray pattern (points, weights, the lift off its
    curved input) per solution (``SenderTables.patterns``): a warm gather, one under a cache too
    small to hold a batch's patterns, and one keeping none give the cold one's values and error
    estimates bit for bit -- and the warm one builds no pattern again."""
    import copy

    from radiosity.hr import gather as G

    case, sol = lit_torus
    assert (np.asarray(sol.deviation) > 0).any()        # senders are lifted: rays per pattern

    def fresh():
        s = copy.copy(sol)
        s.senders = G.SenderTables(sol.elements, sol.clusters)
        return s

    s = fresh()
    cold = s.gather(case.points, case.normals, theta=0.3, return_error=True)
    built = s.senders.pattern_misses
    assert built > 0
    warm = s.gather(case.points, case.normals, theta=0.3, return_error=True)
    assert s.senders.pattern_misses == built and s.senders.pattern_hits >= built
    out = [warm]
    for cap in (20_000, 0):
        monkeypatch.setattr(G, "PATTERN_CACHE_BYTES", cap)
        t = fresh()
        out.append(t.gather(case.points, case.normals, theta=0.3, return_error=True))
        assert t.senders._held() <= cap
    for other in out:
        for a, b in zip(cold, other):
            np.testing.assert_array_equal(a, b)
