"""Hierarchical radiosity solver against analytic truths (closed sphere, closed box), the hard
cases (corner, rho = 0.95, thin gap, light in a box with a small opening) and its contracts."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.hr import SolverMesh, solve_indirect
from radiosity.hr.formfactor import subdivide_triangles

from helpers import rect_grid  # noqa: E402


# ----------------------------------------------------------------------------- scenes
def icosphere(level: int, radius: float = 1.0) -> np.ndarray:
    """Inward-facing icosphere triangles (20 * 4**level, 3, 3)."""
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]])
    tri = subdivide_triangles(v[f], level)
    tri = tri / np.linalg.norm(tri, axis=2, keepdims=True) * radius
    return tri[:, [0, 2, 1]]


def box(lo, hi, n, inward=True):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    X, Y, Z = np.eye(3) * (hi - lo)
    tri = np.concatenate([rect_grid(lo, X, Y, n, n), rect_grid(lo + Z, Y, X, n, n),
                          rect_grid(lo, Z, X, n, n), rect_grid(lo + Y, X, Z, n, n),
                          rect_grid(lo, Y, Z, n, n), rect_grid(lo + X, Z, Y, n, n)])
    return tri if inward else tri[:, [0, 2, 1]]


def mesh_of(tri, rho):
    tri = np.asarray(tri, float)
    return SolverMesh(tri=tri, rho=np.broadcast_to(np.asarray(rho, float), (len(tri),)).copy(),
                      material=np.zeros(len(tri), int), flipped=np.zeros(len(tri), bool),
                      target_length=0.0)


def point_light(pos, intensity, occluders=None):
    """Isotropic point source of ``intensity`` cd: E = I cos / d^2 (shadowed if occluders)."""
    pos = np.asarray(pos, float)

    def direct(p, n):
        d = p - pos
        r = np.linalg.norm(d, axis=1)
        e = intensity * np.maximum(0.0, -(n * d).sum(1) / r) / r ** 2
        if occluders is not None:
            e = np.where(occluders.occluded(p, np.broadcast_to(pos, p.shape), n, None), 0.0, e)
        return e

    return direct


def points_on(tri, k, rng):
    ti = rng.integers(0, len(tri), k)
    u = rng.random((k, 2))
    f = u.sum(1) > 1
    u[f] = 1 - u[f]
    t = tri[ti]
    p = t[:, 0] + u[:, :1] * (t[:, 1] - t[:, 0]) + u[:, 1:] * (t[:, 2] - t[:, 0])
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return p, n / np.linalg.norm(n, axis=1)[:, None]


def area_mean(sol, values):
    a = sol.elements.area[sol.leaves]
    return float((a * values).sum() / a.sum())


def expected_mean(sol, rho):
    """Exact mean indirect illuminance of a closed enclosure of uniform rho: rho Phi / (A (1-rho))."""
    a = sol.elements.area[sol.leaves].sum()
    return rho * sol.emitted_flux / (a * (1 - rho))


# ----------------------------------------------------------------------------- closed sphere
@pytest.fixture(scope="module")
def sphere_solution():
    tri = icosphere(3)
    # off-centre light: the direct light varies by 2.5x, the indirect must still be uniform
    return tri, solve_indirect(mesh_of(tri, 0.5), point_light([0.2, 0.0, 0.1], 100.0), None,
                               error_target=0.01, seed=1)


def test_closed_sphere_indirect_is_uniform(sphere_solution):
    tri, sol = sphere_solution
    rho = 0.5
    # the polyhedron catches all the flux of the point source
    assert sol.emitted_flux == pytest.approx(4 * np.pi * 100.0, rel=1e-6)
    exp = expected_mean(sol, rho)
    assert area_mean(sol, sol.H_leaf) == pytest.approx(exp, rel=0.005)
    assert np.all(np.abs(sol.H_leaf / exp - 1) < 0.01)
    p, n = points_on(tri, 400, np.random.default_rng(0))
    g = sol.gather(p, n)
    assert np.all(np.abs(g / exp - 1) < 0.015)           # faceted sphere: 1280 flat facets
    assert abs(g.mean() / exp - 1) < 0.005
    assert sol.stats.converged and sol.error_estimate <= 0.01


def test_reflectance_095_converges_in_sphere():
    tri = icosphere(2)
    sol = solve_indirect(mesh_of(tri, 0.95), point_light([0.3, 0.1, 0.0], 50.0), None,
                         error_target=0.05)
    assert sol.stats.converged
    # GMRES: tens of products, where Jacobi would need log(1e-3)/log(0.95) ~ 135 per solve
    assert sol.stats.iterations < 40 * sol.stats.rounds
    exp = expected_mean(sol, 0.95)
    assert area_mean(sol, sol.H_leaf) == pytest.approx(exp, rel=0.01)
    assert sol.stats.error_parts["residual"] < 0.01


def test_reflectance_095_closed_box_conserves_energy():
    """A box (corners, edges, a 20x light-bounce amplification): the solver must converge to the
    target, not stop at a cap, and conserve energy to 0.1 % -- form-factor normalisation of
    the enclosed patches (rows and columns) is what makes that possible at rho 0.95."""
    tri = box([0, 0, 0], [3, 2, 2.5], 4)
    sol = solve_indirect(mesh_of(tri, 0.95), point_light([1.0, 0.7, 2.0], 50.0), None,
                         error_target=0.05)
    assert sol.stats.converged and sol.stats.stop_reason == "error target reached"
    assert sol.stats.enclosed_fraction == 1.0
    assert sol.absorbed_flux == pytest.approx(sol.emitted_flux, rel=1e-3)
    assert area_mean(sol, sol.H_leaf) == pytest.approx(expected_mean(sol, 0.95), rel=2e-3)


# ----------------------------------------------------------------------------- closed box
@pytest.fixture(scope="module")
def box_solution():
    tri = box([0, 0, 0], [3, 2, 2.5], 2)
    return tri, solve_indirect(mesh_of(tri, 0.5), point_light([1.0, 0.7, 2.0], 100.0), None,
                               error_target=0.03, seed=0)


def test_closed_box_mean_and_energy_balance(box_solution):
    tri, sol = box_solution
    assert sol.emitted_flux == pytest.approx(4 * np.pi * 100.0, rel=1e-4)
    assert area_mean(sol, sol.H_leaf) == pytest.approx(expected_mean(sol, 0.5), rel=0.01)
    # total absorbed = total emitted
    assert sol.absorbed_flux == pytest.approx(sol.emitted_flux, rel=1e-3)
    st = sol.stats
    assert st.elements >= st.root_patches and st.links > 0 and st.error_estimate <= 0.03
    assert set(st.times) >= {"mesh", "direct", "link", "formfactor", "solve", "total"}


def test_corner_singularity_is_finite_and_smooth(box_solution):
    _, sol = box_solution
    # floor points approaching the floor / wall (x = 0) edge
    d = np.array([1e-1, 1e-2, 1e-3, 1e-4])
    p = np.stack([d, np.full(4, 1.0), np.zeros(4)], 1)
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    g = sol.gather(p, n)
    assert np.all(np.isfinite(g)) and np.all(g > 0)
    assert abs(g[3] / g[2] - 1) < 0.01          # converged as the edge is approached
    assert g.max() < 3 * expected_mean(sol, 0.5)


def test_deterministic_for_a_seed():
    tri = box([0, 0, 0], [1, 1, 1], 1)
    a = solve_indirect(mesh_of(tri, 0.4), point_light([0.3, 0.5, 0.8], 10.0), None,
                       error_target=0.3, seed=7)
    b = solve_indirect(mesh_of(tri, 0.4), point_light([0.3, 0.5, 0.8], 10.0), None,
                       error_target=0.3, seed=7)
    np.testing.assert_array_equal(a.H_leaf, b.H_leaf)


def test_bad_input_is_a_clear_error():
    tri = box([0, 0, 0], [1, 1, 1], 1)
    with pytest.raises(ValueError, match="error_target"):
        solve_indirect(mesh_of(tri, 0.5), point_light([0.5, 0.5, 0.5], 1.0), None, error_target=0)
    with pytest.raises(ValueError, match="direct illuminance"):
        solve_indirect(mesh_of(tri, 0.5), lambda p, n: np.full(len(p), np.nan), None)
    sol = solve_indirect(mesh_of(tri, 0.5), point_light([0.5, 0.5, 0.5], 1.0), None,
                         error_target=0.2)
    with pytest.raises(ValueError, match="normals"):
        sol.gather(np.zeros((2, 3)), np.zeros((3, 3)))


# ----------------------------------------------------------------------------- with occlusion
def test_thin_gap_between_plates_does_not_leak():
    from radiosity.visibility import Occluders

    room = box([0, 0, 0], [2, 2, 2], 2)
    # two 1 x 1 m plates 5 mm apart at z = 1 (outward-facing closed slabs, 1 mm thick)
    upper = box([0.5, 0.5, 1.004], [1.5, 1.5, 1.005], 1, inward=False)
    lower = box([0.5, 0.5, 0.998], [1.5, 1.5, 0.999], 1, inward=False)
    tri = np.concatenate([room, upper, lower])
    pts = tri.reshape(-1, 3)
    occ = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))
    sol = solve_indirect(mesh_of(tri, 0.5), point_light([1.0, 1.0, 1.8], 100.0, occ), occ,
                         error_target=0.1)
    # in the middle of the gap, on the lower plate's top face: almost no light gets in
    mid = sol.gather(np.array([[1.0, 1.0, 0.999]]), np.array([[0.0, 0.0, 1.0]]))[0]
    open_ = sol.gather(np.array([[1.0, 1.0, 0.0]]), np.array([[0.0, 0.0, 1.0]]))[0]
    assert open_ > 0
    assert mid < 0.02 * open_


def test_light_in_box_with_small_opening():
    from radiosity.visibility import Occluders

    room = box([0, 0, 0], [4, 4, 3], 2)
    # an inner 1 m box (walls both ways) with a 0.2 x 0.2 m opening in its top
    inner = box([1.5, 1.5, 1.0], [2.5, 2.5, 2.0], 5)
    c = inner.mean(1)
    hole = (np.abs(c[:, 2] - 2.0) < 1e-9) & (np.abs(c[:, 0] - 2.0) < 0.1) & (np.abs(c[:, 1] - 2.0) < 0.1)
    inner = inner[~hole]
    tri = np.concatenate([room, inner, inner[:, [0, 2, 1]]])
    pts = tri.reshape(-1, 3)
    occ = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))
    light = point_light([2.0, 2.0, 1.5], 100.0, occ)
    sol = solve_indirect(mesh_of(tri, 0.5), light, occ, error_target=0.1)
    # everything the source emits lands somewhere: total absorbed = total emitted
    assert sol.emitted_flux == pytest.approx(4 * np.pi * 100.0, rel=0.01)
    assert sol.absorbed_flux == pytest.approx(sol.emitted_flux, rel=0.01)
    # light escapes only through the opening: the room floor away from the box gets indirect
    # light, and the outside of the inner box's floor-facing wall region is much darker than
    # the inside of the box
    outside = sol.gather(np.array([[0.5, 0.5, 0.0]]), np.array([[0.0, 0.0, 1.0]]))[0]
    inside = sol.gather(np.array([[2.0, 2.0, 1.0]]), np.array([[0.0, 0.0, 1.0]]))[0]
    assert 0 < outside < 0.05 * inside


# ------------------------------------------------------------------ the stall stop rule
def test_a_stalled_refinement_stops_and_says_so():
    """A 2 mm gap between plates whose elements may not split below their root patches
    (``max_level=1``): once they cannot, the gap estimate sits near 15 % while each round only
    re-tests and opens links (without the stall rule it ran all 40 rounds, links 13.6 k -> 30 k;
    with it: round 10, 14.5 %, 8.8 k links). The solve stops as stalled, names the estimate it
    stalled at and the gaps
    that set it, and does not claim the target met."""
    from radiosity.bake import build_occluders
    from radiosity.hr.solver import STALL_ROUNDS

    from hard_scenes import direct_of, plate_gap

    case = plate_gap(0.002)
    occ = build_occluders(case.scene)
    sol = solve_indirect(case.scene, direct_of(case.lights, occ), occ, error_target=0.05,
                         target_patches=60, max_level=1)
    st = sol.stats
    assert st.stop_reason.startswith(f"estimate stalled at {100 * st.error_estimate:.3g} %"), \
        st.stop_reason
    assert "gaps" in st.stop_reason
    assert not st.converged and st.error_estimate > 0.05
    assert STALL_ROUNDS < st.rounds < 40
    assert len(st.round_log) == st.rounds and st.round_log[-1][2] == st.error_estimate
    assert all(len(r) == 4 and r[3] > 0 for r in st.round_log)
    assert st.times["estimate"] > 0 and sum(r[3] for r in st.round_log) <= st.times["total"]


def test_stall_rule_spares_rounds_that_pay():
    """Not stalled: a transient rise while the elements grow (a receiver's spread shows once
    it splits), nor a slow fall of more than the gain with few elements added; stalled: a
    flat estimate with few elements added, or one that rose back above its best."""
    from radiosity.hr.solver import STALL_ROUNDS, stalled

    rise = [[1000, 0, 0.76]] + [[1000 * 1.2 ** k, 0, 0.9 + 0.05 * k] for k in range(1, 7)]
    assert stalled(rise) is None
    slow = [[1000 + k, 0, 0.1 * 0.98 ** k] for k in range(12)]     # -10 % over 5 rounds
    assert stalled(slow) is None
    flat = [[1000 + k, 0, 0.1 * 0.995 ** k] for k in range(12)]    # -2.5 % over 5 rounds
    assert stalled(flat).startswith("estimate stalled at 9.46 %")
    back = [[1000, 0, 0.1]] + [[1000, 0, 0.12]] * STALL_ROUNDS
    assert "did not lower it" in stalled(back)
    assert stalled(back[:-1]) is None                               # too few rounds to judge
    # a rise while the links are found, then a 40 % fall back within the window with few
    # elements added (a 2 mm gap's first rounds, then a fall): measured against the window's
    # start, it is still paying (against the best ever, 24 %, it read "stalled at 24.5 %")
    fall = [[228, 0, 0.24], [400, 0, 0.41]] + [[400 + k // 3, 0, 0.41 - 0.033 * k]
                                                for k in range(1, 6)]
    assert fall[-1][2] > 0.95 * 0.24 and fall[-1][0] < 1.02 * 400
    assert stalled(fall) is None


def test_a_non_physical_solution_is_never_target_reached(monkeypatch):
    """If the linear solve returns negative exitance (dirty_1e5 at round 9: down to
    -20 214 lm/m^2), the estimate's norm comes out <= 0 although light is reflected; that read
    as "error target reached" (estimate 5e-5). It must stop unconverged and say why -- while a
    scene without light, or whose light nothing reflects back, still converges at once."""
    from radiosity.hr import solver as S

    real = S.HierarchicalSolver.solve

    def broken(self, op):
        r = real(self, op)
        return S.RoundSolution(x=-r.x, H_leaf=-r.H_leaf, resid=r.resid, B_elem=-r.B_elem,
                               B_node=-r.B_node, Bmin_elem=r.Bmin_elem, Bmax_elem=r.Bmax_elem)

    mesh = mesh_of(box([0, 0, 0], [2, 2, 2], 2), 0.5)
    monkeypatch.setattr(S.HierarchicalSolver, "solve", broken)
    sol = solve_indirect(mesh, point_light([1, 1, 1.5], 100.0), None, error_target=0.05)
    assert not sol.stats.converged
    assert sol.stats.stop_reason.startswith("estimate undefined: the linear solve returned "
                                            "negative exitance"), sol.stats.stop_reason
    monkeypatch.setattr(S.HierarchicalSolver, "solve", real)
    dark = solve_indirect(mesh, lambda p, n: np.zeros(len(p)), None, error_target=0.05)
    assert dark.stats.converged and dark.stats.stop_reason == "error target reached"
    # one lit plane: light, but nothing it reflects comes back (norm 0): converged at once
    plane = mesh_of(rect_grid(np.zeros(3), np.array([2.0, 0, 0]), np.array([0, 2.0, 0]), 2, 2),
                    0.5)
    alone = solve_indirect(plane, point_light([1, 1, 1.0], 100.0), None, error_target=0.05)
    assert alone.stats.converged and alone.stats.stop_reason == "error target reached"
