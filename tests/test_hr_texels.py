"""Texel final gather (sparse exact gather + refinement + in-chart interpolation) against the
exact gather, on a closed two-room box split by a thin full-height wall that the floor runs
under; and the interpolant against analytic fields (a stubbed exact gather)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import radiosity.hr.gather as gather_module

from radiosity.hr import SolverMesh, solve_indirect
from radiosity.hr.gather import gather
from radiosity.hr.texel_gather import gather_texels
from radiosity.hr.texel_lattice import pick_samples
from radiosity.visibility import Occluders

from helpers import rect_grid  # noqa: E402

H = 1.0 / 48  # texel size [m]


def box(lo, hi, n):
    """Inward-facing closed box."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    X, Y, Z = np.eye(3) * (hi - lo)
    return np.concatenate([rect_grid(lo, X, Y, 2 * n, n), rect_grid(lo + Z, Y, X, n, 2 * n),
                           rect_grid(lo, Z, X, n, 2 * n), rect_grid(lo + Y, X, Z, 2 * n, n),
                           rect_grid(lo, Y, Z, n, n), rect_grid(lo + X, Z, Y, n, n)])


def two_rooms_triangles():
    """(k, 3, 3): a 2 x 1 x 1 m box, a 2 mm wall at x = 1 splitting it."""
    room = box([0, 0, 0], [2, 1, 1], 2)
    left = rect_grid([0.999, 1, 0], [0, -1, 0], [0, 0, 1], 2, 2)   # faces -x
    right = rect_grid([1.001, 0, 0], [0, 1, 0], [0, 0, 1], 2, 2)   # faces +x
    return np.concatenate([room, left, right])


@pytest.fixture(scope="module")
def two_rooms():
    """2 x 1 x 1 m box, rho 0.6; a 2 mm wall at x = 1 splits it; light in the left room."""
    tri = two_rooms_triangles()
    pts = tri.reshape(-1, 3)
    occ = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))
    pos = np.array([0.4, 0.5, 0.8])

    def direct(p, n):
        d = p - pos
        r = np.linalg.norm(d, axis=1)
        e = 30.0 * np.maximum(0.0, -(n * d).sum(1) / r) / r ** 2
        return np.where(occ.occluded(p, np.broadcast_to(pos, p.shape), n, None), 0.0, e)

    mesh = SolverMesh(tri=tri, rho=np.full(len(tri), 0.6), material=np.zeros(len(tri), int),
                      flipped=np.zeros(len(tri), bool), target_length=0.0)
    sol = solve_indirect(mesh, direct, occ, error_target=0.05, seed=0)
    # floor texels: one chart under both rooms (the wall stands on it)
    rows, cols = np.mgrid[0:int(round(1 / H)), 0:int(round(2 / H))]
    rows, cols = rows.ravel(), cols.ravel()
    p = np.stack([(cols + 0.5) * H, 1 - (rows + 0.5) * H, np.zeros(len(rows))], 1)
    n = np.broadcast_to([0.0, 0.0, 1.0], p.shape).copy()
    return sol, direct, p, n, rows, cols


def test_interpolated_texels_match_exact_gather_and_do_not_leak(two_rooms):
    sol, direct, p, n, rows, cols = two_rooms
    info = {}
    fast = gather_texels(sol, p, n, rows, cols, np.zeros(len(p), int), spacing=6, info=info)
    assert info["samples"] < len(p) / 20  # sparse: the point of the method
    rng = np.random.default_rng(3)
    lit = np.flatnonzero(p[:, 0] < 0.999)
    dark = np.flatnonzero(p[:, 0] > 1.001)
    pick = rng.choice(lit, 300, replace=False)
    exact = gather(sol, p[pick], n[pick], n_rays=4)
    local = exact + direct(p[pick], n[pick])
    err = np.abs(fast[pick] - exact) / local
    # measured 0.13 %, 0.50 %, 1.3 %; the modified-Shepard blend of the lattice alone (the
    # interpolant before the linear one and the refinement): 0.57 %, 4.5 %, 8.3 %
    assert np.median(err) < 0.005
    assert np.percentile(err, 95) < 0.015
    assert err.max() < 0.03
    # the dark room gets no light at all: its floor must stay black right up to the wall
    ref = fast[lit].mean()
    assert ref > 1.0
    assert np.abs(fast[dark]).max() < 1e-6 * ref
    # and the same texels without the occlusion test would leak (so the test can fail)
    occ = sol.occluders
    try:
        sol.occluders = None
        leaky = gather_texels(sol, p, n, rows, cols, np.zeros(len(p), int), spacing=6)
    finally:
        sol.occluders = occ
    assert leaky[dark].max() > 0.05 * ref


def test_buried_texels_come_back_as_nan_whatever_the_spacing(two_rooms):
    """``buried_nan=True``: the texels inside a closed leg standing on the floor get NaN (no value,
    filled like gutters by the caller), on the lattice path and on the exact path (spacing 1)
    alike; every other texel gets a finite value; ``buried_nan=False`` gives every texel a value."""
    sol, _, p, n, rows, cols = two_rooms
    lo, hi = np.array([0.30, 0.40]), np.array([0.36, 0.46])       # a 6 cm leg, 0.5 m tall
    leg = box_outward([lo[0], lo[1], 0.0], [hi[0], hi[1], 0.5])
    occ = sol.occluders
    both = np.concatenate([two_rooms_triangles(), leg])
    near = np.flatnonzero(np.all(np.abs(p[:, :2] - 0.5 * (lo + hi)) < 0.2, axis=1))
    inside = np.all((p[near, :2] > lo) & (p[near, :2] < hi), axis=1)
    assert inside.sum() >= 4
    try:
        sol.occluders = Occluders(both.reshape(-1, 3), np.arange(3 * len(both)).reshape(-1, 3))
        group = np.zeros(len(near), int)
        for spacing in (1, 4):
            info = {}
            got = gather_texels(sol, p[near], n[near], rows[near], cols[near], group,
                                spacing=spacing, buried_nan=True, info=info)
            np.testing.assert_array_equal(np.isnan(got), inside)
            assert info["buried"] == inside.sum() and np.all(got[~inside] >= 0)
        assert np.isfinite(gather_texels(sol, p[near], n[near], rows[near], cols[near], group,
                                         spacing=1)).all()
    finally:
        sol.occluders = occ


def test_groups_are_never_mixed_and_narrow_groups_get_samples():
    # a 40 x 40 chart (group 0) beside a 2-texel-wide strip (group 1) one texel away
    r0, c0 = np.mgrid[0:40, 0:40]
    r1, c1 = np.mgrid[0:40, 41:43]
    rows = np.concatenate([r0.ravel(), r1.ravel()])
    cols = np.concatenate([c0.ravel(), c1.ravel()])
    group = np.concatenate([np.zeros(r0.size, int), np.ones(r1.size, int)])
    s = pick_samples(rows, cols, group, 8, 1e4)
    assert s[group == 1].sum() >= 40 // 8
    # every texel has a sample of its own group within the spacing
    from scipy.spatial import cKDTree
    for g in (0, 1):
        m = group == g
        d, _ = cKDTree(np.c_[rows[s & m], cols[s & m]]).query(np.c_[rows[m], cols[m]])
        assert d.max() <= 8


def test_gather_texels_bad_input(two_rooms):
    sol, _, p, n, rows, cols = two_rooms
    with pytest.raises(ValueError, match="lengths differ"):
        gather_texels(sol, p, n, rows[:-1], cols, np.zeros(len(p), int))
    with pytest.raises(ValueError, match="spacing"):
        gather_texels(sol, p, n, rows, cols, np.zeros(len(p), int), spacing=0)


def _line(p, rows, row, lo=0.1, hi=0.9):
    """Texels of image row ``row`` with lo < x < hi [m] (the lit room, clear of its walls)."""
    return np.flatnonzero((rows == row) & (p[:, 0] > lo) & (p[:, 0] < hi))


def test_no_staircase_along_a_smoothly_lit_floor(two_rooms):
    """Modified Shepard is flat at every sample: along a line the texels step with the sample
    spacing (measured 1.6 % at 6 texels, 5.9 % at 12). The linear interpolant of the same
    samples follows the slope between them."""
    sol, _, p, n, rows, cols = two_rooms
    g = np.zeros(len(p), int)
    line = _line(p, rows, 24)                                   # y = 0.49 m, x = 0.1 .. 0.9 m
    exact = gather(sol, p[line], n[line], n_rays=4)
    shepard = gather_texels(sol, p, n, rows, cols, g, spacing=6, interpolant="shepard",
                            refine=False)
    linear = gather_texels(sol, p, n, rows, cols, g, spacing=6, refine=False)
    e_lin = np.abs(linear[line] / exact - 1).max()
    e_shep = np.abs(shepard[line] / exact - 1).max()
    assert e_lin < 0.007                                        # measured 0.34 %
    assert e_shep > 2 * 0.007                                   # the bound the old one fails
    # with its refinement the default holds the bound even on a sparse lattice (25 cm)
    full = gather_texels(sol, p, n, rows, cols, g, spacing=12)
    coarse = gather_texels(sol, p, n, rows, cols, g, spacing=12, interpolant="shepard",
                           refine=False)
    assert np.abs(full[line] / exact - 1).max() < 0.01          # measured 0.49 %
    assert np.abs(coarse[line] / exact - 1).max() > 0.03        # measured 5.9 %


def test_texels_at_the_foot_of_the_thin_wall(two_rooms):
    """Within 4 texels of the wall standing on the floor (the contact shadow of the indirect
    light) against the exact gather: the lattice alone is extrapolated there."""
    sol, _, p, n, rows, cols = two_rooms
    g = np.zeros(len(p), int)
    foot = np.flatnonzero((p[:, 0] < 0.999) & (p[:, 0] > 0.999 - 4 * H))
    exact = gather(sol, p[foot], n[foot], n_rays=4)
    info = {}
    tex = gather_texels(sol, p, n, rows, cols, g, spacing=6, info=info)
    old = gather_texels(sol, p, n, rows, cols, g, spacing=6, interpolant="shepard", refine=False)
    assert np.abs(tex[foot] / exact - 1).max() < 0.03          # measured 1.1 %
    assert np.abs(old[foot] / exact - 1).max() > 0.1           # measured 14 %
    # the refinement stays local: still well under one texel in twenty gathered
    assert 0 < info["refined"] and info["samples"] < len(p) / 20


def _stub(monkeypatch, field):
    """A solution without occluders whose exact gather is ``field(points)`` [lux]."""
    calls = []

    def fake(sol, points, normals, **kw):
        calls.append(len(points))
        return field(np.asarray(points, float))

    monkeypatch.setattr(gather_module, "gather", fake)
    return SimpleNamespace(occluders=None), calls


def _chart(nr=40, nc=60, h=0.05):
    rows, cols = (a.ravel() for a in np.mgrid[0:nr, 0:nc])
    p = np.stack([cols * h, rows * h, np.zeros(len(rows))], 1)
    return p, np.tile([0.0, 0.0, 1.0], (len(p), 1)), rows, cols


def test_linear_fields_are_reproduced(monkeypatch):
    """E = 10 + 4 x - 3 y lux (x, y in m) on a 60 x 40 chart: the linear interpolant reproduces
    it (up to the gradient fit's ridge, 1e-3 relative on the slope), Shepard does not, and a
    linear field asks for no bisection (only the chart's rim gets extra samples)."""
    p, n, rows, cols = _chart()
    sol, _ = _stub(monkeypatch, lambda q: 10.0 + 4.0 * q[:, 0] - 3.0 * q[:, 1])
    truth = 10.0 + 4.0 * p[:, 0] - 3.0 * p[:, 1]
    g = np.zeros(len(p), int)
    info = {}
    lin = gather_texels(sol, p, n, rows, cols, g, spacing=8, info=info)
    assert np.abs(lin / truth - 1).max() < 1e-3
    rim_only = info["samples"]
    shep = gather_texels(sol, p, n, rows, cols, g, spacing=8, interpolant="shepard")
    assert np.abs(shep / truth - 1).max() > 1e-2
    # a curved field (10 .. 100 lux across the chart) is bisected where the blend would miss
    # it: measured 0.85 % with tolerance 0.002 (2011 samples of 2400), 21 % without bisection
    info2 = {}
    curved = lambda q: 10.0 + 40.0 * (q[:, 0] - 1.5) ** 2              # noqa: E731
    sol, calls = _stub(monkeypatch, curved)
    out = gather_texels(sol, p, n, rows, cols, g, spacing=8, info=info2, tolerance=0.002,
                        budget=100.0)
    assert info2["samples"] > rim_only
    assert sum(calls) == info2["samples"]                       # every sample gathered once
    assert np.abs(out / curved(p) - 1).max() < 0.01
    flat = gather_texels(sol, p, n, rows, cols, g, spacing=8, tolerance=0.0)
    assert np.abs(flat / curved(p) - 1).max() > 0.05
    # the budget caps the bisection at that many times the lattice's samples
    i0 = {}
    gather_texels(sol, p, n, rows, cols, g, spacing=8, refine=False, info=i0)
    capped = {}
    gather_texels(sol, p, n, rows, cols, g, spacing=8, tolerance=0.002, budget=1.0, info=capped)
    assert 0 < capped["bisected"] <= i0["samples"] < info2["bisected"]


def test_gather_texels_bad_options(two_rooms):
    sol, _, p, n, rows, cols = two_rooms
    g = np.zeros(len(p), int)
    with pytest.raises(ValueError, match="interpolant"):
        gather_texels(sol, p, n, rows, cols, g, interpolant="cubic")
    with pytest.raises(ValueError, match="tolerance"):
        gather_texels(sol, p, n, rows, cols, g, tolerance=-1.0)
    with pytest.raises(ValueError, match="budget"):
        gather_texels(sol, p, n, rows, cols, g, budget=float("nan"))


def test_tolerance_relative_to_the_total_illuminance(two_rooms):
    """With the texels' direct light the bisection's tolerance counts against the total a texel
    receives: fewer samples, the same error of the total; deterministic."""
    sol, direct, p, n, rows, cols = two_rooms
    g = np.zeros(len(p), int)
    ed = direct(p, n)
    alone, total = {}, {}
    ind = gather_texels(sol, p, n, rows, cols, g, spacing=6, info=alone)
    tot = gather_texels(sol, p, n, rows, cols, g, spacing=6, info=total, direct=ed)
    assert total["bisected"] < alone["bisected"]               # measured 8 -> 0
    rng = np.random.default_rng(5)
    pick = rng.choice(np.flatnonzero(p[:, 0] < 0.999), 300, replace=False)
    exact = gather(sol, p[pick], n[pick], n_rays=4)
    for v in (ind, tot):      # measured 0.15 / 0.42 / 1.16 % and 0.15 / 0.44 / 1.16 %
        err = np.abs(v[pick] - exact) / (exact + ed[pick])
        assert np.median(err) < 0.005
        assert np.percentile(err, 95) < 0.015
        assert err.max() < 0.03
    again = gather_texels(sol, p, n, rows, cols, g, spacing=6, direct=ed)
    np.testing.assert_array_equal(tot, again)
    with pytest.raises(ValueError, match="direct"):
        gather_texels(sol, p, n, rows, cols, g, spacing=6, direct=ed[:-1])


def test_automatic_texel_size_follows_the_light():
    """A bare room gets coarser texels than the texel budget's, a block casting a shadow on its
    floor finer ones; the coarse map still reads the light within what the size was chosen for
    (radiosity.texel_size: a quarter of the error target, relative to the total illuminance)."""
    from radiosity.bake import auto_texel_size, bake_direct
    from radiosity.direct import direct_illuminance
    from radiosity.geometry import box_mesh
    from radiosity.lightmap import sample_lightmap
    from radiosity.lights import PointLuminaire
    from radiosity.quality import preset

    rho, cd = 0.5, 300.0
    room = box_mesh("room", [0, 0, 0], [6, 4, 3], 1, inward=True, reflectance=rho)
    block = box_mesh("block", [2.0, 1.0, 0.0], [3.5, 2.5, 0.8], 1, reflectance=rho)
    light = PointLuminaire("L", [3.0, 2.0, 2.9], np.eye(3),
                           lambda d: np.full(np.shape(d)[:-1], cd))
    budget = auto_texel_size([room], preset("draft").target_texels)
    bare = bake_direct([room], [light], quality="draft")
    shaded = bake_direct([room, block], [light], quality="draft")
    assert bare.texel_size > budget                  # measured 0.06 m against 0.025 m
    assert shaded.texel_size < bare.texel_size       # measured 0.04 m
    again = bake_direct([room], [light], quality="draft")
    assert again.texel_size == bare.texel_size
    # bilinear lookups of the bare room's map against the exact direct light, relative to the
    # total: direct + the closed room's mean indirect rho / (1 - rho) * flux / area (the
    # integrating sphere), halved as the size's criterion halves it
    mb = bare.meshes[0]
    rng = np.random.default_rng(2)
    a = room.areas * ~room.degenerate
    tri = rng.choice(len(a), 4000, p=a / a.sum())
    r1, r2 = np.sqrt(rng.random(4000)), rng.random(4000)
    bary = np.column_stack([1 - r1, r1 * (1 - r2), r1 * r2])
    pts = np.einsum("ij,ijk->ik", bary, room.points[room.triangles[tri]])
    got = sample_lightmap(mb.image, np.einsum("ij,ijk->ik", bary, mb.atlas.triangle_uv[tri]))
    ref = direct_illuminance(pts, room.normals[tri], [light], bare.occluders)
    indirect = 0.5 * rho / (1 - rho) * 4 * np.pi * cd / a.sum()
    rel = np.abs(got - ref) / (ref + indirect)
    # measured median 0.004 %, p95 0.054 %, p99.5 1.13 %, max 4.9 % (0.1 m from the light)
    assert np.percentile(rel, 99.5) < 0.25 * preset("draft").error_target
    assert np.median(rel) < 1e-3


@pytest.mark.parametrize("sheet_lo, sheet_size, faces_up",
                         [([0.5, 0.5, 0.3], 0.3, False),     # small, aside, facing the floor
                          ([-0.9, -0.7, 0.3], 1.6, True)])   # a table top over the leg
def test_buried_texels_are_those_inside_a_closed_object_on_the_surface(sheet_lo, sheet_size,
                                                                        faces_up):
    """A floor with a closed 5 cm leg 0.29 m tall (outward faces, bottom cap on the floor) and an
    open single-sided sheet 0.3 m above the floor -- small, aside and facing down, or a 1.6 m
    table top over the leg facing up, as one is authored (seen from below: its back). Floor
    points inside the leg's footprint are buried; points beside it, under the sheet or in the
    open are not (under a wide top most directions of a hemisphere hit its back: those texels
    are in the open all the same, and the contact shadow at the leg's foot is theirs)."""
    from radiosity.hr.texel_lattice import buried_texels

    floor = rect_grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 2, 2)
    leg = box_outward([0.0, 0.0, 0.0], [0.05, 0.05, 0.29])             # just under the sheet
    sheet = rect_grid(sheet_lo, [sheet_size, 0, 0], [0, sheet_size, 0], 1, 1)
    sheet = sheet if faces_up else sheet[:, ::-1]
    tri = np.concatenate([floor, leg, sheet])
    pts = tri.reshape(-1, 3)
    occ = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))
    x = np.array([[0.025, 0.025, 0], [0.01, 0.04, 0], [0.049, 0.001, 0],     # inside the leg
                  [0.06, 0.025, 0], [-0.002, 0.02, 0], [0.35, 0.1, 0],      # beside it
                  [0.65, 0.65, 0], [-0.5, 0.3, 0]])
    n = np.broadcast_to([0.0, 0.0, 1.0], x.shape).copy()
    got = buried_texels(occ, x, n, np.arange(len(x)))
    assert got.tolist() == [0, 1, 2]
    assert buried_texels(None, x, n, np.arange(len(x))).tolist() == []


def box_outward(lo, hi):
    """Closed box with outward-facing triangles (a solid object)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    X, Y, Z = np.eye(3) * (hi - lo)
    faces = [rect_grid(lo, Y, X, 1, 1), rect_grid(lo + Z, X, Y, 1, 1),
             rect_grid(lo, X, Z, 1, 1), rect_grid(lo + Y, Z, X, 1, 1),
             rect_grid(lo, Z, Y, 1, 1), rect_grid(lo + X, Y, Z, 1, 1)]
    return np.concatenate(faces)


def test_texels_without_a_value_are_filled_like_gutters():
    """``MeshBake.image_from`` fills NaN texels (buried: no value) from their neighbours and
    keeps every other texel's value: a lookup between a buried texel and its lit neighbour reads
    the neighbours' light, not a blend with the dark inside of an object."""
    from radiosity.bake import bake_direct
    from radiosity.geometry import grid_mesh
    from radiosity.lights import PointLuminaire

    floor = grid_mesh("floor", [0, 0, 0], [1, 0, 0], [0, 1, 0])
    light = PointLuminaire("L", [0.5, 0.5, 1.0], np.eye(3),
                           lambda d: np.full(np.shape(d)[:-1], 100.0))
    mb = bake_direct([floor], [light], texel_size=0.05, quality="draft").meshes[0]
    values = mb.direct.copy()
    hole = np.argmin(np.linalg.norm(mb.texels.position[:, :2] - [0.5, 0.5], axis=1))
    values[hole] = np.nan
    image, corner, vertex = mb.image_from(values, floor)
    assert np.all(np.isfinite(image)) and np.all(np.isfinite(corner))
    keep = np.ones(len(values), bool)
    keep[hole] = False
    got = image[mb.texels.rows, mb.texels.cols]
    np.testing.assert_array_equal(got[keep], values[keep].astype(np.float32))
    r, c = mb.texels.rows[hole], mb.texels.cols[hole]
    ring = image[r - 1:r + 2, c - 1:c + 2].ravel()
    ring = np.delete(ring, 4)
    assert ring.min() * 0.99 <= got[hole] <= ring.max() * 1.01   # from its neighbours
