"""Importance-driven refinement (Smits, Arvo & Salesin 1992) and directional cluster transport.

Two closed rooms side by side, each with its own light; sensors only in room A. With the sensors
as ``importance_points`` the solver must refine room A only, and still give the sensors what a
full solve to a tighter target gives them.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from radiosity.hr import solve_indirect
from radiosity.hr.cluster import ClusterTree, N_BINS, normal_bins
from radiosity.hr.transport import bin_minmax, bin_pull_matrix, cluster_pull_matrix
from radiosity.visibility import Occluders

from test_hr_solver import box, expected_mean, mesh_of, point_light  # noqa: E402


@pytest.fixture(scope="module")
def two_rooms():
    a = box([0, 0, 0], [2, 2, 2], 3)
    b = box([3, 0, 0], [5, 2, 2], 3)
    tri = np.concatenate([a, b])
    pts = tri.reshape(-1, 3)
    occ = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))
    la = point_light([0.6, 1.1, 1.7], 80.0, occ)
    lb = point_light([4.2, 0.7, 1.5], 80.0, occ)

    def direct(p, n):
        return la(p, n) + lb(p, n)

    g = np.linspace(0.3, 1.7, 4)
    X, Y = np.meshgrid(g, g)
    sensors = np.stack([X.ravel(), Y.ravel(), np.full(X.size, 0.8)], 1)
    up = np.tile([0.0, 0.0, 1.0], (len(sensors), 1))
    return tri, occ, direct, sensors, up


def _in_b(sol):
    return sol.elements.centroid[sol.leaves][:, 0] > 2.5


def test_sensors_refine_only_what_they_see(two_rooms):
    tri, occ, direct, sensors, up = two_rooms
    full = solve_indirect(mesh_of(tri, 0.6), direct, occ, error_target=0.02, remesh=False)
    imp = solve_indirect(mesh_of(tri, 0.6), direct, occ, error_target=0.02, remesh=False,
                         importance_points=(sensors, up))
    roots_b = int((mesh_of(tri, 0.6).tri.mean(1)[:, 0] > 2.5).sum())
    # the full solve refines room B, the importance-driven one leaves it (nearly) at its root
    # patches: what B's few splits answer is the light leaking through cluster visibility
    # samples at the rooms' edges (< 0.3 % of room A's indirect)
    added_full = _in_b(full).sum() - roots_b
    added_imp = _in_b(imp).sum() - roots_b
    assert added_full > roots_b
    assert added_imp < 0.1 * added_full
    assert imp.stats.links < 0.75 * full.stats.links
    assert imp.stats.converged and imp.error_estimate <= 0.02


def test_importance_solve_gives_the_sensors_a_tight_solve_s_values(two_rooms):
    tri, occ, direct, sensors, up = two_rooms
    ref = solve_indirect(mesh_of(tri, 0.6), direct, occ, error_target=0.01, remesh=False)
    imp = solve_indirect(mesh_of(tri, 0.6), direct, occ, error_target=0.05, remesh=False,
                         importance_points=(sensors, up))
    h_ref = ref.gather(sensors, up, theta=0.1)
    h_imp = imp.gather(sensors, up, theta=0.1)
    assert np.all(h_ref > 0)
    # the estimate is a mean relative error over the sensors: the measured one is below it
    rel = np.abs(h_imp / h_ref - 1)
    assert rel.mean() < imp.error_estimate
    assert rel.max() < 0.05


def test_closed_room_mean_holds_with_importance(two_rooms):
    """Importance weighting changes what is refined, not the physics: room A's mean indirect is
    still the closed-room truth rho Phi / (A (1 - rho))."""
    tri, occ, direct, sensors, up = two_rooms
    a = box([0, 0, 0], [2, 2, 2], 3)
    pts = a.reshape(-1, 3)
    occ_a = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))
    sol = solve_indirect(mesh_of(a, 0.6), point_light([0.6, 1.1, 1.7], 80.0, occ_a), occ_a,
                         error_target=0.05, remesh=False, importance_points=(sensors, up))
    area = sol.elements.area[sol.leaves]
    mean = float((area * sol.H_leaf).sum() / area.sum())
    assert mean == pytest.approx(expected_mean(sol, 0.6), rel=0.005)


# ----------------------------------------------------------------------------- transport
def test_bin_pull_matrices_match_their_definitions():
    rng = np.random.default_rng(3)
    tri = box([0, 0, 0], [1, 2, 1.5], 3)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    nrm = np.cross(e1, e2)
    area = 0.5 * np.linalg.norm(nrm, axis=1)
    nrm /= (2 * area)[:, None]
    tree = ClusterTree(tri, nrm, area)
    v = rng.random(len(tri))
    C = cluster_pull_matrix(tree)
    np.testing.assert_allclose(C @ v, tree.pull(v, area)[0], rtol=1e-12)
    Cb = bin_pull_matrix(tree, nrm)
    bins = normal_bins(nrm)
    lo, hi = bin_minmax(Cb, v)
    for node in rng.choice(tree.n_nodes, 25, replace=False):
        pats = tree.perm[tree.start[node]:tree.end[node]]
        for b in range(N_BINS):
            m = pats[bins[pats] == b]
            got = (Cb @ v)[node * N_BINS + b]
            if len(m):
                assert got == pytest.approx((area[m] * v[m]).sum() / area[m].sum(), rel=1e-12)
                assert lo[node * N_BINS + b] == v[m].min()
                assert hi[node * N_BINS + b] == v[m].max()
            else:
                assert got == 0.0
    assert sp.issparse(Cb)


def test_directional_clusters_send_the_floor_s_light_not_the_room_mean():
    """A ceiling patch under a cluster holding a bright floor and dark walls: the light it gets
    over one cluster link equals the exact sum over the cluster's patches within the far-field
    error -- the plain area-weighted mean would read the walls' darkness into it."""
    from radiosity.hr.elements import Elements
    from radiosity.hr.formfactor import point_triangle
    from radiosity.hr.links import geometric_form_factors

    # the receiver: a small patch at z = 6 facing down; the sender: a 1 m box's floor + walls
    recv = np.array([[[0.45, 0.5, 6.0], [0.55, 0.55, 6.0], [0.55, 0.45, 6.0]]])
    room = box([0, 0, 0], [1, 1, 1], 2)
    keep = room.mean(1)[:, 2] < 1 - 1e-9          # floor and walls, no ceiling
    room = room[keep]
    tri = np.concatenate([recv, room])
    elem = Elements(tri, np.full(len(tri), 0.5))
    n_root = len(tri)
    tree = ClusterTree(room, elem.normal[1:n_root], elem.area[1:n_root])
    floor = np.abs(elem.normal[1:n_root, 2] - 1) < 1e-9
    B = np.where(floor, 100.0, 1.0)               # bright floor, dark walls
    # the exact light the receiver gets: sum over patches of F(recv -> patch) B
    X = elem.quad_points(np.array([0]))[0]
    f = np.mean([point_triangle(np.repeat(X[q][None], len(room), 0),
                                np.repeat(elem.normal[:1], len(room), 0), room)
                 for q in range(3)], axis=0)
    exact = float((f * B).sum())
    # one cluster link from the receiver (element 0) to the tree's root node
    F, dF, tw = geometric_form_factors(elem, tree, np.array([0]), np.array([-1]),
                                       directional=True)
    Cb = bin_pull_matrix(tree, elem.normal[1:n_root])
    directional = float((tw @ (Cb @ B))[0])
    plain = float(F[0] * tree.pull(B, elem.area[1:n_root])[0][0])
    assert directional == pytest.approx(exact, rel=0.01)
    assert abs(plain / exact - 1) > 0.3  # what the plain mean would have read
