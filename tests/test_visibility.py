"""Occluders: segment visibility and closest hits, robust at centimetre and kilometre scales."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.visibility import Occluders


def grid(n: int, size: float, z: float = 0.0, origin=(0.0, 0.0)):
    """An n x n quad grid (2 n^2 triangles, CCW from +Z) of side ``size`` at height z."""
    xs = np.linspace(0.0, size, n + 1)
    X, Y = np.meshgrid(xs + origin[0], xs + origin[1], indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return pts, tris


def merge(*parts):
    pts, tris, off = [], [], 0
    for p, t in parts:
        pts.append(p)
        tris.append(t + off)
        off += len(p)
    return np.concatenate(pts), np.concatenate(tris)


def random_on_grid(rng, k, size, origin=(0.0, 0.0), z=0.0):
    xy = rng.uniform(0, size, (k, 2)) + np.asarray(origin)
    return np.column_stack([xy, np.full(k, z)])


@pytest.mark.parametrize("size,offset", [(0.05, (0.0, 0.0)), (5000.0, (0.0, 0.0)),
                                         (5000.0, (3.0e5, 5.0e6))])  # km, and georeferenced
def test_no_self_intersection_and_thin_occluder_shadows(size, offset):
    rng = np.random.default_rng(1)
    floor = grid(40, size, 0.0, offset)
    # a small occluder card hovering 1e-3 x size above the middle of the floor, facing down
    card_p, card_t = grid(2, 0.1 * size, 1e-3 * size, (offset[0] + 0.45 * size, offset[1] + 0.45 * size))
    occ = Occluders(*merge(floor, (card_p, card_t[:, ::-1])))
    assert occ.scale == pytest.approx(np.sqrt(2) * size, rel=1e-6)
    assert 0 < occ.epsilon < 1e-4 * size

    k = 20000
    pts = random_on_grid(rng, k, size, offset)
    up = np.tile([0.0, 0.0, 1.0], (k, 1))
    inside_card = (np.abs(pts[:, 0] - offset[0] - 0.5 * size) < 0.05 * size) & \
                  (np.abs(pts[:, 1] - offset[1] - 0.5 * size) < 0.05 * size)
    # light straight above each point (well above the card): blocked exactly under the card
    above = pts + np.array([0.0, 0.0, 0.5 * size])
    blocked = occ.occluded(pts, above, origin_normals=up)
    margin = (np.abs(np.abs(pts[:, 0] - offset[0] - 0.5 * size) - 0.05 * size) > 1e-6 * size) & \
             (np.abs(np.abs(pts[:, 1] - offset[1] - 0.5 * size) - 0.05 * size) > 1e-6 * size)
    assert inside_card.sum() > 50
    np.testing.assert_array_equal(blocked[margin], inside_card[margin])

    # grazing rays, 0.5 degrees above the floor, to a light 10 x size away: the only possible
    # blocker is the card, which the ray crosses (at its height h) at a computable point
    elev = np.deg2rad(0.5)
    az = rng.uniform(0, 2 * np.pi, k)
    dirs = np.column_stack([np.cos(az) * np.cos(elev), np.sin(az) * np.cos(elev),
                            np.full(k, np.sin(elev))])
    tgt = pts + 10 * size * dirs
    blocked_g = occ.occluded(pts, tgt, origin_normals=up)
    h = 1e-3 * size
    # the origin is lifted by epsilon along the floor normal: it crosses h earlier
    cross_xy = pts[:, :2] + ((h - occ.epsilon) / np.sin(elev)) * dirs[:, :2]
    rel = np.abs(cross_xy - np.asarray(offset) - 0.5 * size)
    through = (rel < 0.05 * size).all(axis=1)
    clear = (np.abs(rel - 0.05 * size) > 1e-5 * size).all(axis=1)
    assert through.sum() > 20
    np.testing.assert_array_equal(blocked_g[clear], through[clear])
    assert occ.rays_cast == 2 * k


def test_receiver_offset_goes_toward_the_other_side():
    """A double-sided floor lit from below: the origin is offset downward, not through the floor."""
    floor = grid(4, 1.0)
    occ = Occluders(*floor)
    p = np.array([[0.3, 0.3, 0.0], [0.7, 0.2, 0.0]])
    n = np.array([[0, 0, 1.0], [0, 0, 1.0]])
    assert not occ.occluded(p, np.array([0.5, 0.5, -2.0]), origin_normals=n).any()
    assert not occ.occluded(p, np.array([0.5, 0.5, 2.0]), origin_normals=n).any()
    # without normals the segment still starts epsilon along itself (emulated tnear): a ray
    # leaving the surface it starts on is not blocked by it (raw Embree reports the t = 0 hit)
    assert not occ.occluded(p, np.array([0.5, 0.5, 2.0])).any()
    assert not occ.occluded(p, np.array([0.5, 0.5, -2.0])).any()
    # a point below the floor looking at a light above is blocked
    assert occ.occluded(np.array([[0.5, 0.5, -1.0]]), np.array([0.5, 0.5, 1.0])).all()


def test_target_on_surface_is_not_its_own_occluder():
    """Wall-to-floor segments with both endpoints on surfaces (the radiosity use)."""
    floor = grid(4, 1.0)
    wall_p = floor[0][:, [2, 1, 0]]  # x = 0 plane, normal -X for this winding
    occ = Occluders(*merge(floor, (wall_p, floor[1][:, ::-1])))  # re-wound: normal +X
    rng = np.random.default_rng(2)
    a = np.column_stack([rng.uniform(0.01, 1, 500), rng.uniform(0, 1, 500), np.zeros(500)])
    b = np.column_stack([np.zeros(500), rng.uniform(0, 1, 500), rng.uniform(0.01, 1, 500)])
    na = np.tile([0, 0, 1.0], (500, 1))
    nb = np.tile([1.0, 0, 0], (500, 1))
    assert not occ.occluded(a, b, na, nb).any()
    assert not occ.occluded(b, a, nb, na).any()


def test_intersect_distances_and_primitives():
    floor = grid(3, 3.0)
    occ = Occluders(*floor)
    rng = np.random.default_rng(3)
    o = np.column_stack([rng.uniform(0.01, 2.99, 1000), rng.uniform(0.01, 2.99, 1000),
                         rng.uniform(0.5, 3, 1000)])
    d = np.column_stack([rng.normal(0, 0.2, 1000), rng.normal(0, 0.2, 1000), -np.ones(1000)])
    t, prim = occ.intersect(o, d)
    u = d / np.linalg.norm(d, axis=1)[:, None]
    hit_pt = o + t[:, None] * u
    inside = (hit_pt[:, 0] > 0) & (hit_pt[:, 0] < 3) & (hit_pt[:, 1] > 0) & (hit_pt[:, 1] < 3)
    expected_t = o[:, 2] / -u[:, 2]
    assert np.all(prim[inside] >= 0)
    np.testing.assert_allclose(t[inside], expected_t[inside], rtol=1e-5)
    assert np.all(np.isinf(t[~inside])) and np.all(prim[~inside] == -1)
    # upward rays miss; tmax shorter than the distance misses
    t2, p2 = occ.intersect(o, -d)
    assert np.all(p2 == -1) and np.all(np.isinf(t2))
    t3, p3 = occ.intersect(o, d, tmax=0.25 * expected_t)
    assert np.all(p3 == -1)
    hit = occ.intersect(o[:5], d[:5], full=True)
    hit_n = hit.normal[hit.primitive >= 0]
    np.testing.assert_allclose(hit_n, np.tile([0, 0, 1.0], (len(hit_n), 1)))


def test_empty_scene_and_validation():
    occ = Occluders(np.zeros((0, 3)), np.zeros((0, 3), int))
    assert occ.scale == 0
    assert not occ.occluded(np.zeros((3, 3)), np.ones(3)).any()
    t, p = occ.intersect(np.zeros((2, 3)), np.array([[0, 0, 1.0], [1, 0, 0]]))
    assert np.all(p == -1)
    with pytest.raises(ValueError, match="outside"):
        Occluders(np.zeros((3, 3)), np.array([[0, 1, 3]]))
    occ = Occluders(*grid(1, 1.0))
    with pytest.raises(ValueError, match="rows"):
        occ.occluded(np.zeros((3, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        occ.occluded(np.full((1, 3), np.nan), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="non-zero"):
        occ.intersect(np.zeros((1, 3)), np.zeros((1, 3)))


def test_degenerate_triangles_are_accepted_and_never_hit():
    p = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 0]], float)
    occ = Occluders(p, np.array([[0, 1, 2], [0, 0, 1], [0, 3, 1]]))
    assert not occ.occluded(np.array([[0.5, -1, 0.0]]), np.array([0.5, 1, 0.0])).any()


def test_large_batch_threads_agree_with_single_chunks(monkeypatch):
    import radiosity.visibility as vis
    floor = grid(10, 1.0)
    card = grid(1, 0.5, 0.5, (0.25, 0.25))
    occ = Occluders(*merge(floor, card))
    rng = np.random.default_rng(4)
    k = 70000
    o = random_on_grid(rng, k, 1.0)
    tgt = o + rng.uniform(-0.5, 0.5, (k, 3)) * [1, 1, 0] + [0, 0, 1.0]
    n = np.tile([0, 0, 1.0], (k, 1))
    a = occ.occluded(o, tgt, n)
    monkeypatch.setattr(vis, "CHUNK", 4096)
    monkeypatch.setattr(vis, "THREADS", 1)
    b = occ.occluded(o, tgt, n)
    np.testing.assert_array_equal(a, b)
    assert 0.05 < a.mean() < 0.6


def test_intersect_threads_agree_and_nested_queries_do_not_wait_on_the_pool(monkeypatch):
    import radiosity.visibility as vis
    occ = Occluders(*merge(grid(10, 1.0), grid(1, 0.5, 0.5, (0.25, 0.25))))
    rng = np.random.default_rng(5)
    k = 3 * 4096 + 17
    o = random_on_grid(rng, k, 1.0) + [0, 0, 1.0]
    d = rng.normal(size=(k, 3)) * [0.3, 0.3, 0] - [0, 0, 1.0]
    monkeypatch.setattr(vis, "CHUNK", 4096)
    a = occ.intersect(o, d, full=True)
    assert 0.5 < np.isfinite(a.t).mean() < 1 and ((a.primitive >= 0) == np.isfinite(a.t)).all()
    # a query issued from inside a pool worker (e.g. a caller parallelising over lights) runs on
    # that worker instead of queueing behind itself
    nested = vis._map_chunks(lambda sl: occ.intersect(o, d, full=True), 2 * 4096)
    for hit in nested:
        for x, y in zip(hit, a):
            np.testing.assert_array_equal(x, y)
    monkeypatch.setattr(vis, "THREADS", 1)
    b = occ.intersect(o, d, full=True)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("offset", [(0.0, 0.0), (3.0e5, 5.0e6)])
def test_compiled_preparation_is_the_numpy_form_bit_for_bit(offset):
    """Every float32 ray the compiled preparation hands Embree equals the numpy form's, and the
    flags are Embree's on them: one light or a target per segment, with and without endpoint normals, far-out
    origins (their own epsilon) and segments too short to trace."""
    import radiosity.visibility as vis
    from radiosity.visibility_kernels import prepare_segments
    floor = grid(8, 4.0, 0.0, offset)
    card = grid(2, 1.0, 1.0, (offset[0] + 1.5, offset[1] + 1.5))
    occ = Occluders(*merge(floor, card))
    rng = np.random.default_rng(7)
    k = 6000
    o = random_on_grid(rng, k, 4.0, offset)
    o[:50] += [0, 0, 2e4]                                     # far outside the scene
    q = o + rng.normal(size=(k, 3)) * [1, 1, 0] + [0, 0, 2.0]
    q[50:100] = o[50:100] + rng.normal(size=(50, 3)) * 1e-6   # shorter than the epsilons
    n_o = rng.normal(size=(k, 3))
    n_o /= np.linalg.norm(n_o, axis=1)[:, None]
    n_q = np.tile([0, 0, -1.0], (k, 1))
    light = np.array([offset[0] + 2.0, offset[1] + 2.0, 2.5])
    none = np.zeros((1, 3))
    for tgt, no, nq in ((light, n_o, None), (light, None, None), (q, n_o, n_q), (q, None, n_q)):
        single = np.shape(tgt) == (3,)
        qq = tgt.reshape(1, 3) if single else tgt
        eps_q = max(occ.epsilon, 2.0 ** -17 * float(np.abs(qq[0] - occ.centre).max())) \
            if single else -1.0
        out = []
        for prepare in (prepare_segments, vis._prepare_numpy):
            bufs = (np.empty((k, 3), np.float32), np.empty((k, 3), np.float32),
                    np.empty(k, np.float32), np.empty(k, np.int64))
            m, bad = prepare(o, qq, none if no is None else no, none if nq is None else nq,
                             no is not None, nq is not None, occ.centre, occ.epsilon,
                             2.0 ** -17, eps_q, 0, k, *bufs)
            assert bad == 0 and 0 < m <= k - (0 if single else 50)
            out.append([b[:m].tobytes() for b in bufs])
        assert out[0] == out[1]
        org, d, tfar, index = (b[:m] for b in bufs)
        expect = np.zeros(k, bool)
        expect[index] = occ._scene.run(org, d, dists=tfar.copy(), query="OCCLUDED") == 0
        got = occ.occluded(o, tgt, no, nq)
        np.testing.assert_array_equal(got, expect)
        assert 0 < got.sum() < k


def test_one_batch_and_any_chunking_give_the_same_flags(monkeypatch):
    """A query smaller than THREADS x CHUNK is shared by the threads: the flags are those of one
    batch on one thread, and of tiny chunks."""
    import radiosity.visibility as vis
    occ = Occluders(*merge(grid(10, 1.0), grid(1, 0.5, 0.5, (0.25, 0.25))))
    rng = np.random.default_rng(8)
    k = 3 * vis.MIN_CHUNK + 5
    o = random_on_grid(rng, k, 1.0)
    tgt = o + rng.uniform(-0.5, 0.5, (k, 3)) * [1, 1, 0] + [0, 0, 1.0]
    n = np.tile([0, 0, 1.0], (k, 1))
    runs = [occ.occluded(o, tgt, n)]
    monkeypatch.setattr(vis, "THREADS", 1)
    runs.append(occ.occluded(o, tgt, n))
    monkeypatch.setattr(vis, "THREADS", 2)
    monkeypatch.setattr(vis, "CHUNK", 1000)
    monkeypatch.setattr(vis, "MIN_CHUNK", 1000)
    runs.append(occ.occluded(o, tgt, n))
    for r in runs[1:]:
        np.testing.assert_array_equal(r, runs[0])
    assert 0.05 < runs[0].mean() < 0.6


def test_segment_endpoints_are_exclusive():
    """A segment ending on a surface, or starting on one, is not blocked by it; one ending past
    it is."""
    occ = Occluders(*grid(4, 1.0))
    rng = np.random.default_rng(9)
    on = random_on_grid(rng, 500, 1.0)
    above = on + rng.uniform(-0.2, 0.2, (500, 3)) * [1, 1, 0] + [0, 0, 1.0]
    assert not occ.occluded(above, on).any()
    assert not occ.occluded(on, above).any()
    below = on - [0, 0, 100 * occ.epsilon]
    assert occ.occluded(above, below).all()
    assert occ.occluded(above, below[0]).all()  # one common target


@pytest.mark.parametrize("arg", ["targets", "origin_normals", "target_normals"])
def test_non_finite_input_names_the_argument(arg):
    occ = Occluders(*grid(1, 1.0))
    k = 5000
    args = {"origins": np.zeros((k, 3)), "targets": np.ones((k, 3)),
            "origin_normals": np.tile([0, 0, 1.0], (k, 1)),
            "target_normals": np.tile([0, 0, 1.0], (k, 1))}
    args[arg][4321, 1] = np.inf
    with pytest.raises(ValueError, match=f"^{arg} contains non-finite values"):
        occ.occluded(*args.values())
    assert occ.rays_cast == 0


def test_load_compiled_switches_the_preparation():
    """Before numba is loaded a query takes the numpy form; :func:`load_compiled` (what a solve
    that will load numba calls before its bake) makes every later one take the compiled form."""
    import subprocess
    import sys

    code = ("import sys; import radiosity.visibility as v; assert 'numba' not in sys.modules; "
            "assert v._preparation(1000) is v._prepare_numpy; v.load_compiled(); "
            "from radiosity.visibility_kernels import prepare_segments; "
            "assert v._preparation(1000) is prepare_segments; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


@pytest.mark.parametrize("first", ["radiosity.visibility_kernels", "radiosity.hr.gather_kernels"])
def test_numba_threading_layer_is_chosen_before_numba_loads(first):
    """Whichever compiled module loads numba first (the ray preparation before a bake, or the
    gather kernels), numba tries OpenMP before TBB: probing Embree's bundled TBB, older than
    numba accepts, printed a NumbaWarning into every lightmap solve's output."""
    import subprocess
    import sys

    code = (f"import {first}, numba; "
            "print(' '.join(numba.config.THREADING_LAYER_PRIORITY))")
    env = {k: v for k, v in __import__("os").environ.items()
           if k != "NUMBA_THREADING_LAYER_PRIORITY"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "omp"


def test_gather_compiled_follows_the_gather_kernels():
    """The solve loads numba before its bake exactly when its indirect phase would load the
    compiled gather kernels (radiosity.hr.gather.kernels_for): lightmaps with interreflection, or
    a sensor grid of at least COMPILED_POINTS points; not for direct light only or a small grid."""
    from radiosity.hr.gather import COMPILED_POINTS
    from usdgonio.solve import SensorSet, SolveOptions, gather_compiled

    def grid(n):
        return SensorSet("s.csv", np.zeros((n, 3)), np.tile([0, 0, 1.0], (n, 1)))

    assert gather_compiled(SolveOptions(), [])
    assert gather_compiled(SolveOptions(), [grid(10)])
    assert not gather_compiled(SolveOptions(bounces=0), [])
    assert not gather_compiled(SolveOptions(lightmaps=False), [grid(169)])
    assert gather_compiled(SolveOptions(lightmaps=False), [grid(COMPILED_POINTS)])
    assert not gather_compiled(SolveOptions(lightmaps=False, bounces=0), [grid(COMPILED_POINTS)])


def _random_boxes(rng, k, lo=0.5, hi=9.5):
    """``k`` small axis-aligned boxes (12 triangles each) at random inside [lo, hi]^3."""
    unit = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                     [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    faces = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                      [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    parts = [(rng.uniform(lo, hi, 3) + rng.uniform(0.2, 1.0, 3) * unit, faces) for _ in range(k)]
    return merge(*parts)


def test_union_answers_as_one_scene_of_all_triangles_bit_for_bit():
    """``Occluders.union`` (base scene shared, extra triangles in a small scene of their own)
    gives the flags, distances, primitives and normals one scene of all the triangles gives,
    when the extra triangles lie within the base's bounding box; and survives pickling."""
    import pickle

    rng = np.random.default_rng(3)
    base_p, base_t = merge(grid(4, 10.0), grid(4, 10.0, z=10.0), _random_boxes(rng, 30))
    two = rng.random(len(base_t)) < 0.3
    extra_p, extra_t = _random_boxes(rng, 8)
    all_p, all_t = merge((base_p, base_t), (extra_p, extra_t))
    one = Occluders(all_p, all_t, np.concatenate([two, np.zeros(len(extra_t), bool)]))
    base = Occluders(base_p, base_t, two)
    uni = base.union(extra_p, extra_t)
    assert uni.epsilon == one.epsilon and np.array_equal(uni.centre, one.centre)
    assert uni.n_triangles == one.n_triangles
    assert np.array_equal(uni.double_sided, one.double_sided)
    o = rng.uniform(0.1, 9.9, (20000, 3))
    q = rng.uniform(0.1, 9.9, (20000, 3))
    blocked = one.occluded(o, q)
    assert 0.1 < blocked.mean() < 0.9
    # the extra boxes matter: some segments are blocked by them alone
    assert (blocked & ~base.occluded(o, q)).sum() > 100
    assert np.array_equal(uni.occluded(o, q), blocked)
    d = q - o
    for a, b in zip(one.intersect(o, d, full=True), uni.intersect(o, d, full=True)):
        assert np.array_equal(a, b)
    assert (uni.intersect(o, d)[1] >= base.n_triangles).sum() > 100
    assert np.array_equal(uni._p0, one._p0) and np.array_equal(uni._tri, one._tri)
    back = pickle.loads(pickle.dumps(uni))
    assert np.array_equal(back.occluded(o, q), blocked)
    # an empty extra set
    again = base.union(extra_p[:0], extra_t[:0])
    assert np.array_equal(again.occluded(o, q), base.occluded(o, q))
