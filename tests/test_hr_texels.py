"""Texel final gather (sparse exact gather + in-chart interpolation) against the exact gather,
on a closed two-room box split by a thin full-height wall that the floor runs under."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.hr import SolverMesh, solve_indirect
from radiosity.hr.gather import _pick_samples, gather, gather_texels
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


@pytest.fixture(scope="module")
def two_rooms():
    """2 x 1 x 1 m box, rho 0.6; a 2 mm wall at x = 1 splits it; light in the left room."""
    room = box([0, 0, 0], [2, 1, 1], 2)
    left = rect_grid([0.999, 1, 0], [0, -1, 0], [0, 0, 1], 2, 2)   # faces -x
    right = rect_grid([1.001, 0, 0], [0, 1, 0], [0, 0, 1], 2, 2)   # faces +x
    tri = np.concatenate([room, left, right])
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
    # Shepard interpolation is first order: it flattens the steep fall-off at the wall bases,
    # so the worst texels (next to walls) are looser than the bulk
    assert np.median(err) < 0.01
    assert np.percentile(err, 95) < 0.05
    assert err.max() < 0.15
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


def test_groups_are_never_mixed_and_narrow_groups_get_samples():
    # a 40 x 40 chart (group 0) beside a 2-texel-wide strip (group 1) one texel away
    r0, c0 = np.mgrid[0:40, 0:40]
    r1, c1 = np.mgrid[0:40, 41:43]
    rows = np.concatenate([r0.ravel(), r1.ravel()])
    cols = np.concatenate([c0.ravel(), c1.ravel()])
    group = np.concatenate([np.zeros(r0.size, int), np.ones(r1.size, int)])
    s = _pick_samples(rows, cols, group, 8, 1e4)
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
