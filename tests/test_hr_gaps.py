"""Thin gaps between plates (issue 10): two 0.6 m slabs with a 1 cm air gap in a lit room,
sensors in the gap from its rim (2 mm) to its centre (30 cm), against converged Radiance
(``bench/hard_cases/gap_reference.json``, made by ``bench/hard_cases/gap_reference.py`` with the
settings it records; its standard error on the counted sensors is at most 5.4 %).

The open surfaces agree (which checks the reference's export: light, units, reflectance). The
gap refinement (``refine_gaps``, on by default; ``radiosity.hr.gaps``: the relative error on
surfaces seen from nearer than their size) meets issue 10's goal (mean <= 8 %, max <= 25 %)
here; without it the solver's coarse patches on the gap's faces average the light falling
from the rim inward (deep sensors read several times the reference). All widths at the default
target: ``bench/hard_cases/run.py --cases gap_2mm_refine,...`` (2 mm - 5 cm, too slow for this
suite). Below: unit tests of the facing distance, the receiver spread, the re-test of links
into a gap from beyond and the gap refinement's stop rule.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from radiosity.bake import build_occluders
from radiosity.hr import solve_indirect

from hard_scenes import direct_of, plate_gap

REF = Path(__file__).resolve().parents[1] / "bench" / "hard_cases" / "gap_reference.json"


@pytest.fixture(scope="module")
def gap_1cm():
    ref = json.loads(REF.read_text())["0.01"]
    case = plate_gap(0.01)
    assert np.allclose(case.points, ref["points"]), "gap_reference.json is stale"
    occ = build_occluders(case.scene)
    direct = direct_of(case.lights, occ)
    sol = solve_indirect(case.scene, direct, occ, error_target=0.05)
    E = direct(case.points, case.normals, occ) + sol.gather(case.points, case.normals, theta=0.3)
    return np.asarray(ref["E_total"]), E, sol


def test_open_surfaces_agree_with_radiance(gap_1cm):
    R, E, _ = gap_1cm
    # the slab's top and the floor (the last two sensors): direct + open-room indirect
    assert np.allclose(E[-2:], R[-2:], rtol=0.01)


def test_gap_point_by_point_goal(gap_1cm):
    """Issue 10's goal for the gap at the default settings (``refine_gaps`` on)."""
    R, E, _ = gap_1cm
    ok = R >= 1e-3 * R.max()
    e = np.abs(E[ok] / R[ok] - 1)
    assert e.mean() <= 0.08 and e.max() <= 0.25


def test_gap_refinement_meets_the_goal_5cm():
    """The opt-in gap refinement (``refine_gaps``) at the draft target on the 5 cm gap (the
    quickest width: ~15 s; 5 mm - 5 cm at the default target are in bench/hard_cases): point by
    point within issue 10's goal, where without it the deep sensors read 2-3x the reference --
    and the solve still does not claim its target met while the gap estimate is above it."""
    ref = json.loads(REF.read_text())["0.05"]
    case = plate_gap(0.05)
    assert np.allclose(case.points, ref["points"]), "gap_reference.json is stale"
    occ = build_occluders(case.scene)
    direct = direct_of(case.lights, occ)
    sol = solve_indirect(case.scene, direct, occ, error_target=0.05, refine_gaps=True)
    E = direct(case.points, case.normals, occ) + sol.gather(case.points, case.normals, theta=0.3)
    R = np.asarray(ref["E_total"])
    ok = R >= 1e-3 * R.max()
    e = np.abs(E[ok] / R[ok] - 1)
    assert e.mean() <= 0.08 and e.max() <= 0.25, (e.mean(), e.max())
    if sol.stats.error_parts["gaps"] > 0.05:
        assert not sol.stats.converged


def test_estimate_sees_the_gap(gap_1cm):
    """Where the gap is wrong the solver must not report that it met its target: the gap
    estimate (module radiosity.hr.gaps) is part of the reported one."""
    R, E, sol = gap_1cm
    ok = R >= 1e-3 * R.max()
    e = np.abs(E[ok] / R[ok] - 1)
    assert "gaps" in sol.stats.error_parts
    if e.mean() > 0.08:
        assert not sol.stats.converged and sol.error_estimate > 0.05
        assert "gaps" in sol.stats.stop_reason


# ------------------------------------------------------------------ close-facing surfaces
def _elements_of(*meshes):
    from radiosity.hr.elements import Elements
    from radiosity.visibility import Occluders

    tri = np.concatenate([m.points[m.triangles] for m in meshes])
    occ = Occluders(tri.reshape(-1, 3), np.arange(3 * len(tri)).reshape(-1, 3))
    return Elements(tri, np.full(len(tri), 0.5)), occ


def test_facing_distance_is_the_gap_width_and_inf_in_a_room():
    from radiosity.geometry import box_mesh
    from radiosity.hr.gaps import GapErrors, facing_distance, facing_weight

    # two 0.6 m slabs 1 cm apart: every patch of the gap's two faces faces the other at 1 cm
    case = plate_gap(0.01)
    lower, upper = list(case.scene)[1:3]
    elem, occ = _elements_of(lower, upper)
    d = facing_distance(elem, np.arange(elem.n), occ)
    z = elem.centroid[:, 2]
    gap_faces = (np.abs(z - 0.8) < 1e-9) | (np.abs(z - 0.81) < 1e-9)
    assert gap_faces.sum() == 4
    np.testing.assert_allclose(d[gap_faces], 0.01, rtol=1e-3)   # from the ray-offset origin
    assert np.isinf(d[~gap_faces]).all()
    w = facing_weight(elem.radius, d)
    assert (w[gap_faces] == 1).all() and (w[~gap_faces] == 0).all()
    # an element no larger than its facing distance is no longer coarse
    assert facing_weight(np.array([0.01, 0.015, 0.03]), np.full(3, 0.01)).tolist() == [0, 0.5, 1]
    assert GapErrors(elem, occ).area == pytest.approx(2 * 0.36)
    # a closed room: nothing faces anything nearer than a patch's size
    room = box_mesh("room", [0, 0, 0], [3, 3, 2.5], n=4, inward=True)
    elem, occ = _elements_of(room)
    assert GapErrors(elem, occ).area == 0 and not GapErrors(elem, occ).active


def test_receiver_spread_sees_light_falling_off_over_a_receiver():
    from radiosity.hr.gaps import receiver_spread

    # a small sender straight above one corner of a large receiver: the light on the receiver
    # falls off from that corner, while over a receiver small for the distance it is flat
    from radiosity.hr.elements import Elements

    big = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], float)
    small = 0.01 * big + [0.3, 0.3, 0]
    sender = np.array([[[0, 0, 0.05], [0, 0.02, 0.05], [0.02, 0, 0.05]]], float)
    far = sender + [0.3, 0.3, 10.0]
    elem = Elements(np.concatenate([big, small, sender, far]), np.full(4, 0.5))
    from radiosity.hr.formfactor import point_triangle

    recv, send = np.array([0, 1]), np.array([2, 3])
    X = elem.quad_points(recv)
    F0 = np.mean([point_triangle(X[:, q], elem.normal[recv], elem.verts[send])
                  for q in range(3)], axis=0)
    s = receiver_spread(elem, None, recv, send, F0, np.ones(2))
    assert s[0] > 0.5 * F0[0] and s[1] < 1e-3 * F0[1]
    # partly visible: the rays from the lit part pass, from the rest not
    s = receiver_spread(elem, None, np.array([1]), np.array([3]), np.ones(1), np.array([0.5]))
    assert s[0] == pytest.approx(0.5, rel=1e-3)


def test_gap_splits_stop_once_they_stop_paying():
    """The gap's splits are judged per doubling of the elements from the estimate's last high
    (radiosity.hr.refine.GAP_GAIN): rising estimates never stop them, a doubling that bought
    less than a 25 % fall does; re-tests are not affected (the flag only gates splits)."""
    from types import SimpleNamespace

    from radiosity.hr.refine import GAP_GAIN, Refiner

    elem = SimpleNamespace(n=1000, n_roots=10, area=np.ones(10))
    r = Refiner(elem, 0.02, 8, 1e-4, 10**6, refine_gaps=True)

    def round_(n, est):
        elem.n = n
        r._gap_progress(SimpleNamespace(refinable=est))
        return r.gap_splits

    assert round_(1000, 0.5) and round_(1500, 0.7) and round_(2500, 0.9)   # rising: new highs
    assert round_(4000, 0.6)                     # not yet doubled since the high (2500)
    assert round_(5000, 0.6)                     # doubled, fell 33 % >= GAP_GAIN: go on
    assert GAP_GAIN == 0.25
    assert round_(9000, 0.5) and not round_(10000, 0.5)   # doubled from 5000, fell 17 %: stop
    assert not round_(20000, 0.1)                # and it stays stopped


def test_corner_floor_only_where_elements_touch():
    """The corner floor (``Refiner.floored``) stops near-field links of tiny elements that touch
    (a crease's 1/r singularity never converges); across a gap the kernel is bounded and the
    links must refine down to the gap's width (a 2 mm gap's stopped at 14 mm edges:
    15 % / 45 % point by point)."""
    from radiosity.hr.elements import Elements
    from radiosity.hr.refine import Refiner, separation

    a = 0.004                                   # 4 mm triangles, far below the corner floor
    floor = np.array([[0, 0, 0], [a, 0, 0], [0, a, 0]], float)            # facing up
    wall = np.array([[0, 0, 0], [0, a, a], [0, a, 0]], float)             # shares an edge
    lid = np.array([[0, 0, 0.002], [0, a, 0.002], [a, 0, 0.002]], float)  # 2 mm above, down
    elem = Elements(np.stack([floor, wall, lid]), np.full(3, 0.5))
    assert elem.normal[0, 2] > 0.99 and elem.normal[2, 2] < -0.99
    r = Refiner(elem, 0.02, 8, 1e-5, 10**6)
    r.corner_area = 9e-5                        # the plate-gap room's (edges below 14 mm)
    np.testing.assert_allclose(separation(elem, np.array([0, 0]), np.array([1, 2])),
                               [0.0, 0.002], atol=1e-12)
    assert r.floored(np.array([0, 0]), np.array([1, 2])).tolist() == [True, False]


def test_dropped_blocked_links_count_in_the_gap_estimate():
    """A link into a gap's coarse face from beyond the facing surface, dropped as wholly
    blocked after 256 rays, may have missed the strip along the opening that sees its sender
    (a 2 mm gap's rim got a third of its light that way, and the estimate read 3.8 % for 8.3 %
    point by point): its possible light ``F0 B / (m + 1)`` is kept per receiver and counted in
    the estimate (``GapEstimate.hidden``, not refinable). A dropped link from the facing
    surface itself, or into a surface no gap faces, is not."""
    from types import SimpleNamespace

    from radiosity.hr.gaps import GapErrors

    case = plate_gap(0.01)
    lower, upper = list(case.scene)[1:3]
    elem, occ = _elements_of(lower, upper)
    g = GapErrors(elem, occ)
    c = elem.centroid
    up = elem.normal[:, 2] > 0.99
    recv = np.flatnonzero(up & np.isclose(c[:, 2], 0.8))[0]         # lower slab's top: the gap
    facing = np.flatnonzero(~up & np.isclose(c[:, 2], 0.81))[0]      # upper slab's bottom
    beyond = np.flatnonzero(up & np.isclose(c[:, 2], 0.83))[0]       # upper slab's top
    outside = np.flatnonzero(~up & np.isclose(c[:, 2], 0.78))[0]     # lower slab's bottom
    links = SimpleNamespace(recv=np.array([recv, recv, outside]),
                            send=np.array([beyond, facing, beyond]),
                            F0=np.array([0.5, 0.5, 0.5]), nray=np.array([256, 256, 256]))
    g.dropped(elem, None, links, np.arange(3), np.full(3, 10.0))
    expect = np.zeros(elem.n)
    expect[recv] = 0.5 * 10.0 / 257
    np.testing.assert_allclose(g.hidden, expect)


def _one_cm_gap():
    """The 1 cm plate gap's elements, occluders, :class:`GapErrors` and four root patches: the lower
    plate's top (``recv``, in the gap), the upper plate's underside facing it, the upper
    plate's tops (beyond the gap, all of them) and the lower plate's underside (outside)."""
    from radiosity.hr.gaps import GapErrors

    case = plate_gap(0.01)
    lower, upper = list(case.scene)[1:3]
    elem, occ = _elements_of(lower, upper)
    c = elem.centroid
    up = elem.normal[:, 2] > 0.99
    recv = np.flatnonzero(up & np.isclose(c[:, 2], 0.8))[0]
    facing = np.flatnonzero(~up & np.isclose(c[:, 2], 0.81))[0]
    beyond = np.flatnonzero(up & np.isclose(c[:, 2], 0.83))
    outside = np.flatnonzero(~up & np.isclose(c[:, 2], 0.78))[0]
    return elem, occ, GapErrors(elem, occ), recv, facing, beyond, outside


def test_links_into_a_gap_from_beyond_are_confirmed_with_more_rays():
    """A link into a gap's face from beyond the surface facing it, all of whose 256 rays were
    blocked, is re-tested up to GAP_CONFIRM_RAYS before it is dropped (the light through the
    gap's opening reaches a strip of the face few rays start in: a 1 cm gap's dropped links
    carried a fifth of their F0 B / 257 bound); found visible it keeps its light, else it is
    dropped with the tighter bound. Links from the facing surface or into open surfaces are
    not re-tested."""
    from types import SimpleNamespace

    from radiosity.hr.gaps import GAP_CONFIRM_RAYS

    elem, occ, g, recv, facing, beyond, outside = _one_cm_gap()
    links = SimpleNamespace(recv=np.array([recv, recv, outside, recv]),
                            send=np.array([beyond[0], facing, beyond[0], beyond[1]]),
                            F0=np.full(4, 0.5), F=np.zeros(4), vis=np.zeros(4),
                            nray=np.full(4, 256))
    ids = g.unconfirmed(elem, None, links, np.arange(4))
    assert ids.tolist() == [0, 3]
    calls = []

    def vis(elem_, tree, r, s_, occ_, m, rng):       # the first link is seen from a strip
        calls.append(m)
        return np.where(s_ == beyond[0], 2.0 / m, 0.0)

    rays = g.confirm(elem, None, links, ids, vis, occ, None)
    passes = GAP_CONFIRM_RAYS // 256 - 1
    assert calls == [256] * passes and rays == 2 * passes * 256
    assert links.nray.tolist() == [GAP_CONFIRM_RAYS, 256, 256, GAP_CONFIRM_RAYS]
    np.testing.assert_allclose(links.vis, [2 * passes / GAP_CONFIRM_RAYS, 0, 0, 0])
    np.testing.assert_allclose(links.F, 0.5 * links.vis)
    # confirmed, not re-tested again
    assert len(g.unconfirmed(elem, None, links, np.arange(4))) == 0


def test_contact_and_remesh_artefacts_are_no_gap():
    """A box standing on a floor: its bottom and the floor under it touch (sealed, dark) and
    are no gap (CONTACT); a solver-mesh surface facing another closely where the input's do not
    (a remeshed chord across a pot's base, 2 mm off the floor it stands on) is not counted
    either (``input_occluders``). The same box raised 1 cm is a gap."""
    from radiosity.geometry import box_mesh, grid_mesh
    from radiosity.hr.gaps import GapErrors, facing_distance

    floor = grid_mesh("floor", [-1, -1, 0], [2, 0, 0], [0, 2, 0], 2, 2)
    for z, gap in ((0.0, False), (0.01, True)):
        box = box_mesh("box", [-0.3, -0.3, z], [0.3, 0.3, z + 0.2])
        elem, occ = _elements_of(floor, box)
        g = GapErrors(elem, occ)
        bottom = np.flatnonzero((elem.normal[:, 2] < -0.99) & np.isclose(elem.centroid[:, 2], z))
        assert len(bottom) == 2
        assert g.close_roots[bottom].all() == gap and np.isfinite(g.d_f[bottom]).all() == gap
        if gap:
            np.testing.assert_allclose(facing_distance(elem, bottom, occ), 0.01, rtol=1e-3)
            # an input without the floor does not confirm the box's bottom: not counted
            _, occ_box = _elements_of(box)
            assert not GapErrors(elem, occ, occ_box).close_roots[bottom].any()


def test_links_from_beyond_into_small_gap_elements_are_traced_with_many_rays():
    """An element smaller than half its gap finds no facing surface with its own probes (they
    reach twice its radius); it measures "beyond" by its parent's facing distance, so its
    links from the room are traced with GAP_LINK_RAYS from the start (with the solver's 4 rays
    and kept when all clear, a 5 cm gap's leaf 25 cm deep got 0.79 lux from beyond where the
    final gather finds 0.53), and links from the facing plate are not."""
    from radiosity.hr.gaps import GAP_LINK_RAYS
    from radiosity.hr.oracle import CONFIRM_RAYS

    elem, _, g, recv, facing, beyond, _ = _one_cm_gap()
    beyond = beyond[0]
    leaf = recv
    while elem.radius[leaf] > 0.004:                    # < half the 1 cm gap
        leaf = int(elem.subdivide(np.array([leaf])).reshape(-1)[0])
    g.weight(elem)
    assert np.isinf(g.d_f[leaf])                        # its own probes reach 8 mm
    assert g.d_beyond[leaf] == pytest.approx(0.01, rel=1e-3)
    got = g.from_beyond(elem, None, np.array([leaf, leaf, recv]), np.array([beyond, facing, beyond]))
    assert got.tolist() == [True, False, True]
    assert GAP_LINK_RAYS >= CONFIRM_RAYS
