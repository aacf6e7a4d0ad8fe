"""The initial links are planned before they are evaluated (issue 9 section 1): from the root
patches and the links per root (:func:`radiosity.hr.links.link_bytes`), under the memory plan in
force. Too many for the plan: the opening ratio is raised (fewer, coarser cluster links) and the
summary says so; none fits: one line naming the phase, the need and the limit, before any form
factor is computed (``bench/assets`` dirty_1e6 ended in ``indirect: out of memory`` after
~630 s: its initial links were one unplanned 104 M-entry sparse matrix)."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity import memory
from radiosity.geometry import Scene, box_mesh
from radiosity.hr import build_solver_mesh, solve_indirect
from radiosity.hr import solver as hr_solver
from radiosity.hr.cluster import ClusterTree, initial_links
from radiosity.hr.elements import Elements
from radiosity.hr.links import link_bytes


@pytest.fixture(scope="module")
def room():
    """A 6 x 5 x 3 m room kept as its own 1728 triangles (root patches), and the planned bytes
    of its initial links at the default opening ratio and at the largest one."""
    mesh = build_solver_mesh(Scene([box_mesh("room", [0, 0, 0], [6, 5, 3], n=12, inward=True)]),
                             remesh=False)
    elem = Elements(mesh.tri, mesh.rho)
    tree = ClusterTree(mesh.tri, elem.normal, elem.area)
    need = {}
    for th in (0.5, hr_solver.THETA_MAX):
        r, sd = initial_links(tree, elem.centroid, elem.normal, elem.radius, elem.verts, theta=th)
        need[th] = (len(r), link_bytes(tree, sd))
    return mesh, need


def lamp(points, normals):
    return np.where(normals[:, 2] > 0.5, 100.0, 0.0)


def plan_with_room(extra: float) -> memory.MemoryPlan:
    """A plan whose headroom is ``extra`` bytes (the heap trimmed first, as the solver does
    before it plans the links: a test run before this one may have left free pages resident)."""
    memory.trim()
    return memory.MemoryPlan(memory.resident_bytes() + extra, "a test limit")


def test_link_bytes_count_links_and_transport_weights(room):
    _, need = room
    (n05, b05), (n10, b10) = need[0.5], need[hr_solver.THETA_MAX]
    assert n10 < n05
    assert b05 >= n05 * memory.BYTES_PER_LINK_BASE and b10 < b05


def test_initial_links_degrade_to_the_plan_and_say_so(room):
    mesh, need = room
    (n05, b05), (n10, b10) = need[0.5], need[hr_solver.THETA_MAX]
    # room for the links at the largest ratio (and what the round allocates besides), not at 0.5
    plan = plan_with_room((b10 + 0.5 * (b05 - b10)) / memory.LINK_SHARE)
    with memory.using(plan):
        sol = solve_indirect(mesh, lamp, None, remesh=False, max_rounds=1)
    lines = [d for d in plan.degraded if "initial links at opening ratio" in d]
    assert len(lines) == 1, plan.degraded
    assert lines[0].startswith("indirect: ") and f"instead of {n05}" in lines[0]
    assert sol.stats.links < n05
    assert sol.H_leaf.min() >= 0 and sol.H_leaf.max() > 0


def test_initial_links_that_cannot_fit_fail_before_any_form_factor(room, monkeypatch):
    mesh, need = room
    _, b10 = need[hr_solver.THETA_MAX]

    def no_form_factors(*a, **k):
        raise AssertionError("form factors evaluated although the links do not fit")

    monkeypatch.setattr(hr_solver, "evaluate_links", no_form_factors)
    plan = plan_with_room(0.5 * b10 / memory.LINK_SHARE)
    with memory.using(plan), pytest.raises(memory.MemoryBudgetError) as err:
        solve_indirect(mesh, lamp, None, remesh=False, max_rounds=1)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith("indirect: needs about ")
    assert "initial links over 1728 root patches" in msg
    assert "over the memory limit of" in msg and "a test limit" in msg


def test_links_that_cannot_fit_at_any_ratio_rebuild_a_coarser_mesh():
    scene = Scene([box_mesh("room", [0, 0, 0], [6, 5, 3], inward=True)])
    fine = build_solver_mesh(scene, target_patches=3000)
    elem = Elements(fine.tri, fine.rho)
    tree = ClusterTree(fine.tri, elem.normal, elem.area)
    _, sd = initial_links(tree, elem.centroid, elem.normal, elem.radius, elem.verts,
                          theta=hr_solver.THETA_MAX)
    need = link_bytes(tree, sd)
    # room for about a third of the fine mesh's links at the coarsest ratio
    plan = plan_with_room(need / 3 / memory.LINK_SHARE)
    with memory.using(plan):
        sol = solve_indirect(scene, lamp, None, target_patches=3000, max_rounds=1)
    lines = [d for d in plan.degraded if "solver mesh rebuilt" in d]
    assert len(lines) == 1, plan.degraded
    assert f"instead of {len(fine)}" in lines[0]
    assert sol.stats.root_patches < 0.5 * len(fine)
    assert sol.H_leaf.max() > 0
