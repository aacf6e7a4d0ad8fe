"""Final gather (radiosity.hr.gather) against independent references: the brute-force sum over
every leaf element (exact form factors, the solved exitances), the closure identity of a closed
enclosure, and a near-exact gather (theta -> 0, more rays) past an occluding block.

The scene is the Slater room in small: a closed 4 x 3 x 2.8 m box (floor 0.2, walls 0.3, ceiling
0.7) lit by four downlights 5 cm under the ceiling, so exitance varies strongly between and
within surfaces -- the case where a sender cluster's mean exitance (area-weighted over patches
facing every way) and its one-point form factor both read low.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from radiosity.hr import SolverMesh, solve_indirect
from radiosity.hr.formfactor import point_triangle, subdivide_triangles, QUAD_BARY
from radiosity.hr.gather import (_leaf_exitance, _packed, _point_triangle_clear, _three_point,
                                 gather, near_leaf_variation)

from helpers import rect_grid  # noqa: E402


def room(L, W, H, per_m, rho=(0.2, 0.7, 0.3)):
    """Inward-facing closed box [m]; ``per_m`` grid cells per metre; rho floor, ceiling, walls."""
    X, Y, Z = np.eye(3) * [L, W, H]
    o = np.zeros(3)
    nx, ny, nz = (max(1, int(round(per_m * s))) for s in (L, W, H))
    faces = [(rect_grid(o, X, Y, nx, ny), rho[0]), (rect_grid(o + Z, Y, X, ny, nx), rho[1]),
             (rect_grid(o, Z, X, nz, nx), rho[2]), (rect_grid(o + Y, X, Z, nx, nz), rho[2]),
             (rect_grid(o, Y, Z, ny, nz), rho[2]), (rect_grid(o + X, Z, Y, nz, ny), rho[2])]
    return (np.concatenate([f for f, _ in faces]),
            np.concatenate([np.full(len(f), r) for f, r in faces]))


def downlights(pos, I0, occluders=None):
    """Point sources of ``I0 cos(g)`` cd below the horizon (g from nadir), dark above [lux]."""
    pos = np.asarray(pos, float)

    def direct(p, n):
        e = np.zeros(len(p))
        for q in pos:
            d = p - q
            r = np.linalg.norm(d, axis=1)
            ei = I0 * np.maximum(0.0, -d[:, 2] / r) * np.maximum(0.0, -(n * d).sum(1) / r) / r ** 2
            if occluders is not None:
                ei = np.where(occluders.occluded(p, np.broadcast_to(q, p.shape), n, None), 0.0, ei)
            e += ei
        return e

    return direct


def mesh_of(tri, rho):
    return SolverMesh(tri=tri, rho=rho, material=np.zeros(len(tri), int),
                      flipped=np.zeros(len(tri), bool), target_length=0.0)


LIGHTS = [[x, y, 2.75] for x in (1.0, 3.0) for y in (1.0, 2.0)]


@pytest.fixture(scope="module")
def slater_small():
    tri, rho = room(4.0, 3.0, 2.8, 1.0)
    sol = solve_indirect(mesh_of(tri, rho), downlights(LIGHTS, 300.0), None, error_target=0.05,
                         seed=0)
    return tri, sol


def query_points(tri, rng):
    """A 7 x 5 sensor grid at 0.75 m facing up, 40 interior points facing anywhere (these see
    clusters straddling their tangent plane), 60 points on the surfaces."""
    gx, gy = np.meshgrid(np.linspace(0.3, 3.7, 7), np.linspace(0.3, 2.7, 5))
    sp = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.75)], 1)
    sn = np.tile([0.0, 0.0, 1.0], (len(sp), 1))
    ip = rng.uniform([0.1, 0.1, 0.1], [3.9, 2.9, 2.7], (40, 3))
    inn = rng.normal(size=(40, 3))
    inn /= np.linalg.norm(inn, axis=1)[:, None]
    ti = rng.integers(0, len(tri), 60)
    u = rng.random((60, 2))
    f = u.sum(1) > 1
    u[f] = 1 - u[f]
    t = tri[ti]
    qp = t[:, 0] + u[:, :1] * (t[:, 1] - t[:, 0]) + u[:, 1:] * (t[:, 2] - t[:, 0])
    qn = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    qn /= np.linalg.norm(qn, axis=1)[:, None]
    return np.concatenate([sp, ip, qp]), np.concatenate([sn, inn, qn])


def brute_force(sol, x, n, direct=None):
    """sum over every leaf element of its exact point form factor times its exitance [lux]; with
    ``direct`` (the solve's direct light) each leaf's direct light is exact over it: 64
    sub-triangles, each with the leaf's exitance plus ``rho`` times its direct light's
    difference to the leaf's mean there."""
    lv = sol.leaves
    el = sol.elements
    tri, B = el.verts[lv], np.asarray(sol.B_elem)[lv]
    if direct is not None:
        m = 64
        tri = subdivide_triangles(tri, 3)
        Ed = direct(tri.mean(1), np.repeat(el.normal[lv], m, axis=0)).reshape(-1, m)
        B = (B[:, None] + el.rho[lv][:, None] * (Ed - sol.Ed_leaf[:, None])).ravel()
    out = np.zeros(len(x))
    for i in range(len(x)):
        f = point_triangle(np.broadcast_to(x[i], (len(tri), 3)), np.broadcast_to(n[i], (len(tri), 3)),
                           tri)
        out[i] = (f * B).sum()
    return out


def leaf_sum(sol, x, n):
    """:func:`brute_force` of the gather's own model: each leaf near a point with its linear
    direct-light variation (:func:`~radiosity.hr.gather.near_leaf_variation`)."""
    lv = sol.leaves
    pi, code = np.repeat(np.arange(len(x)), len(lv)), np.tile(lv, len(x))
    return brute_force(sol, x, n) + np.bincount(pi, near_leaf_variation(sol, x, n, pi, code),
                                                minlength=len(x))


def test_default_theta_matches_the_leaf_sum(slater_small):
    tri, sol = slater_small
    x, n = query_points(tri, np.random.default_rng(0))
    ref = brute_force(sol, x, n, downlights(LIGHTS, 300.0))
    g = gather(sol, x, n)                       # default theta 0.3
    r = g / ref - 1
    # what remains is the far-field one-point error of sub-clusters at r/d < FF_THETA = 0.1
    # (O((r/d)^2) ~ 1e-2 of a node holding a few % of the light), the degree-2 rule's
    # < 4e-3 on single elements, and the linear exitance model inside split elements and
    # near leaves: a few 1e-4 per point. Accepting clusters whole (mean exitance, one point)
    # read -0.5 % mean, -1.5 % worst here; near leaves at their mean exitance, 3.1 % worst.
    assert abs(r.mean()) < 1.5e-3
    assert np.abs(r).max() < 3e-3
    # and the opening ratio no longer matters for an unoccluded scene: a fine walk converges to
    # its model's sum over the leaves
    g05 = gather(sol, x, n, theta=0.05)
    assert abs(g.mean() / g05.mean() - 1) < 1.5e-3
    assert np.abs(g05 / leaf_sum(sol, x, n) - 1).max() < 1e-3


def test_closed_box_gathers_all_the_light_that_leaves(slater_small):
    """Closure: in a closed enclosure every lumen leaving a surface lands on one, so the
    irradiance integrated over all surfaces equals the total exitance, sum A B -- whatever B the
    solver found (reciprocity A_j F_ji = A_i F_ij and sum_i F_ji = 1). A test of the gather
    alone."""
    tri, sol = slater_small
    sub = subdivide_triangles(tri, 1)                                    # 4 per root patch
    pts = np.einsum("qj,kjc->kqc", QUAD_BARY, sub).reshape(-1, 3)        # degree-2 rule
    nrm = np.cross(sub[:, 1] - sub[:, 0], sub[:, 2] - sub[:, 0])
    area = 0.5 * np.linalg.norm(nrm, axis=1)
    nrm = np.repeat(nrm / (2 * area)[:, None], 3, axis=0)
    g = gather(sol, pts, nrm)
    received = float((g.reshape(-1, 3).mean(1) * area).sum())
    lv = sol.leaves
    sent = float((sol.elements.area[lv] * sol.B_elem[lv]).sum())
    # quadrature error of the irradiance field (smooth but for the log-type bend at the
    # creases) is ~1e-3 at this resolution (2e-4 with 16 pieces per patch)
    assert received == pytest.approx(sent, rel=2e-3)


@pytest.fixture(scope="module")
def block_room():
    """A 1 x 1 x 0.8 m block on the floor of a 4 x 3 x 2.7 m room under two downlights, solved;
    150 ceiling points facing down and the floor points off the block facing up."""
    from radiosity.visibility import Occluders

    tri_r, rho_r = room(4.0, 3.0, 2.7, 2.0)
    lo, hi = np.array([1.5, 1.0, 0.0]), np.array([2.5, 2.0, 0.8])
    X, Y, Z = np.eye(3) * (hi - lo)
    blk = np.concatenate([rect_grid(lo + Z, X, Y, 2, 2), rect_grid(lo, Z, X, 2, 2)[:, [0, 2, 1]],
                          rect_grid(lo + Y, X, Z, 2, 2)[:, [0, 2, 1]],
                          rect_grid(lo, Y, Z, 2, 2)[:, [0, 2, 1]],
                          rect_grid(lo + X, Z, Y, 2, 2)[:, [0, 2, 1]]])
    tri = np.concatenate([tri_r, blk])
    rho = np.concatenate([rho_r, np.full(len(blk), 0.5)])
    pts = tri.reshape(-1, 3)
    occ = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))
    light = downlights([[2.0, 1.5, 2.65], [0.8, 0.8, 2.65]], 300.0, occ)
    sol = solve_indirect(mesh_of(tri, rho), light, occ, error_target=0.1, seed=0)
    rng = np.random.default_rng(1)
    k = 150
    ceil = np.stack([rng.uniform(0.1, 3.9, k), rng.uniform(0.1, 2.9, k), np.full(k, 2.7)], 1)
    floor = np.stack([rng.uniform(0.1, 3.9, k), rng.uniform(0.1, 2.9, k), np.zeros(k)], 1)
    floor = floor[~((np.abs(floor[:, 0] - 2.0) < 0.5) & (np.abs(floor[:, 1] - 1.5) < 0.5))]
    x = np.concatenate([ceil, floor])
    n = np.concatenate([np.tile([0.0, 0.0, -1.0], (k, 1)), np.tile([0.0, 0.0, 1.0], (len(floor), 1))])
    return sol, x, n, k


def test_visibility_past_a_block_agrees_with_a_near_exact_gather(block_room):
    """Ceiling and floor points see the block's bright top and the dark floor behind it within
    one cluster. A cluster all of whose rays hit the block is re-tested with more rays instead
    of being believed dark: believed dark, the ceiling read 10 % low on average (15 % at the
    95th percentile)."""
    sol, x, n, k = block_room
    ref = gather(sol, x, n, theta=0.03, n_rays=16)
    g = gather(sol, x, n, theta=0.3, n_rays=4)
    r = g / ref - 1
    # 4 stratified rays per accepted sender leave a spread of ~1.5 % (95th percentile) and a
    # small positive mean (+0.6 % on the ceiling): an all-visible verdict is not re-tested, so a
    # sender whose hidden part no ray found counts as wholly visible
    assert abs(g[:k].mean() / ref[:k].mean() - 1) < 0.01
    assert abs(g[k:].mean() / ref[k:].mean() - 1) < 0.01
    assert np.percentile(np.abs(r), 95) < 0.025


def test_numpy_and_compiled_inner_loops_agree(block_room, monkeypatch):
    """Small gathers (a sensor grid) run the numpy loops, large ones the compiled kernels
    (:data:`~radiosity.hr.gather.COMPILED_POINTS`): the same gather, its error estimate and the
    sensors' importance weights either way, to rounding."""
    from radiosity.hr import gather as G
    from radiosity.hr.importance import sensor_weights

    sol, x, n, _ = block_room
    out = {}
    for name, at in (("numpy", 10 ** 9), ("compiled", 0)):
        monkeypatch.setattr(G, "COMPILED_POINTS", at)
        monkeypatch.setattr(G, "COMPILED_ONCE_LOADED", not at)
        assert G.kernels_for(len(x)).__name__.endswith("gather_" + ("numpy" if at else "kernels"))
        h, e = gather(sol, x, n, return_error=True)
        s, c, w = sensor_weights(sol.elements, sol.clusters, sol.occluders, x, n)
        order = np.lexsort((c, s))
        out[name] = (h, e, s[order], c[order], w[order])
    (h0, e0, s0, c0, w0), (h1, e1, s1, c1, w1) = out["numpy"], out["compiled"]
    assert (e0 > 0).any() and len(w0) > 10 * len(x)
    np.testing.assert_allclose(h0, h1, rtol=1e-12)
    np.testing.assert_allclose(e0, e1, rtol=1e-9, atol=1e-12 * h0.max())
    np.testing.assert_array_equal(s0, s1)
    np.testing.assert_array_equal(c0, c1)
    np.testing.assert_allclose(w0, w1, rtol=1e-12)


def test_shadow_segments_in_batches_give_the_same_gather(block_room, monkeypatch):
    """The gather's shadow segments are cast in batches of at most ``ray_batch`` (memory): the
    same values and error estimates, bit for bit, whatever the batch."""
    from radiosity.hr import gather as G

    sol, x, n, _ = block_room
    whole = gather(sol, x, n, return_error=True)
    calls = []
    monkeypatch.setattr(G, "ray_batch", lambda: calls.append(1) or 64)
    cut = gather(sol, x, n, return_error=True)
    assert calls
    for a, b in zip(whole, cut):
        np.testing.assert_array_equal(a, b)


def test_empty_room_gathers_without_shadow_rays(slater_small, block_room, monkeypatch):
    """In a convex enclosure (an empty room) every segment between points inside is clear: the
    gather casts no shadow ray there and gives what tracing them gives. A furnished room is not
    convex; a point outside the room is not inside it."""
    from radiosity.visibility import Occluders

    tri, _ = slater_small
    pts = tri.reshape(-1, 3)
    occ = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))
    sol = solve_indirect(mesh_of(tri, slater_small[1].elements.rho[: len(tri)]),
                         downlights(LIGHTS, 300.0, occ), occ, error_target=0.05, seed=0)
    x, n = query_points(tri, np.random.default_rng(3))
    assert occ.convex_inside(x).all()
    assert not occ.convex_inside([[5.0, 1.0, 1.0], [1.0, 1.0, 2.81]]).any()
    r0 = occ.rays_cast
    g = gather(sol, x, n)
    assert occ.rays_cast == r0
    monkeypatch.setattr(Occluders, "convex_inside", lambda self, p: None)
    traced = gather(sol, x, n)
    assert occ.rays_cast > r0 + 100 * len(x)
    np.testing.assert_allclose(g, traced, rtol=1e-12)
    monkeypatch.undo()
    assert block_room[0].occluders.convex_inside(x) is None


def test_three_point_rule_and_clear_contour_against_point_triangle():
    rng = np.random.default_rng(4)
    k = 4000
    c = rng.normal(size=(k, 3))
    c[:, 2] = np.abs(c[:, 2]) + 0.2
    c /= np.linalg.norm(c, axis=1)[:, None]
    scale = rng.uniform(0.01, 0.15, k)[:, None, None]
    tri = c[:, None, :] + scale * rng.normal(size=(k, 3, 3))
    ns = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    back = np.einsum("kc,kc->k", ns, -tri[:, 0]) < 0
    tri[back] = tri[back][:, [0, 2, 1]]
    keep = tri[:, :, 2].min(1) > 0                            # wholly above the plane z = 0
    tri = tri[keep]
    x = np.zeros((len(tri), 3))
    n = np.tile([0.0, 0.0, 1.0], (len(tri), 1))
    from radiosity.hr.elements import Elements

    elem = Elements(tri, np.full(len(tri), 0.5))
    z = np.zeros((1, 3))
    view = SimpleNamespace(elements=elem, clusters=SimpleNamespace(center=z, hi=z, lo=z, centroid=z,
                                                                    radius=np.zeros(1)))
    _, EP = _packed(view)
    exact = point_triangle(x, n, tri)
    np.testing.assert_allclose(_point_triangle_clear(EP, x, n), exact, rtol=1e-9, atol=1e-15)
    rd = elem.radius / np.linalg.norm(elem.centroid, axis=1)
    small = rd < 0.1
    assert small.sum() > 500
    err = _three_point(EP[small], x[small], n[small]) / exact[small] - 1
    assert np.abs(err).max() < 1e-3 and abs(err.mean()) < 1e-5


def test_leaf_exitance_finds_the_leaf_under_a_point(slater_small):
    _, sol = slater_small
    elem = sol.elements
    rng = np.random.default_rng(2)
    e = rng.integers(0, elem.n_roots, 300)
    uv = rng.random((300, 2))
    p = elem.sample_points(e, uv[:, None])[:, 0]
    b = _leaf_exitance(sol, e, uv)
    lv = sol.leaves
    for i in range(len(e)):
        cand = lv[elem.root[lv] == e[i]]
        t = elem.verts[cand]
        # barycentrics of p in every candidate leaf: exactly one contains it (up to rounding)
        v0, v1, v2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0], p[i] - t[:, 0]
        d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
        d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
        den = d00 * d11 - d01 * d01
        bv, bw = (d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den
        inside = (bv >= -1e-9) & (bw >= -1e-9) & (bv + bw <= 1 + 1e-9)
        assert inside.any()
        # its exitance there: the leaf's mean plus rho times its direct light's linear variation
        lam = np.stack([1 - bv - bw, bv, bw], 1)[inside]
        leaf = cand[inside]
        want = sol.B_elem[leaf] + elem.rho[leaf] * (sol.Ed_vertex[leaf] * lam).sum(1)
        assert np.any(np.isclose(np.maximum(want, 0.0), b[i], rtol=1e-9, atol=1e-12))
    assert np.abs(sol.Ed_vertex[lv]).max() > 0          # the downlights' light varies


def test_faint_blocked_senders_are_not_re_tested(block_room, monkeypatch):
    """A sender all of whose rays are blocked is re-tested with more rays unless it is among
    the point's faintest such senders whose light / (m + 1) sums to at most
    :data:`~radiosity.hr.gather.RETEST_SHARE` of the point's visible light: fewer rays, and
    the points about that share from the gather that re-tests them all."""
    from radiosity.hr import gather as G

    sol, x, n, _ = block_room
    out, rays = {}, {}
    for share in (None, G.RETEST_SHARE):
        monkeypatch.setattr(G, "RETEST_SHARE", share)
        r0 = sol.occluders.rays_cast
        out[share] = gather(sol, x, n, n_rays=4)
        rays[share] = sol.occluders.rays_cast - r0
    share = G.RETEST_SHARE
    assert 0 < share <= 0.01
    # measured: 10 % fewer rays; 0.07 % mean, 0.38 % (95th percentile), 0.85 % at most (the
    # share bounds the skipped light / (m + 1), not its visible part)
    assert rays[share] < 0.95 * rays[None]
    d = np.abs(out[share] - out[None]) / out[None]
    assert d.mean() < 0.5 * share and d.max() < 2 * share
    # the light the skipped senders may hide (each E / (m + 1), an expectation, not a bound) is
    # in the gather's own error estimate: 43 of the 285 points moved by more than they reported
    # before it was counted (reviewer), 3 now, by at most 1.22x
    _, err = gather(sol, x, n, n_rays=4, return_error=True)
    assert np.mean(np.abs(out[share] - out[None]) > err) < 0.05
