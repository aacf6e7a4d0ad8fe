"""An open scene (issue 11): a ground under a downlight, a few boxes standing on it. Most of the
ground's light leaves for the sky, so its direct-light error reaches almost nothing that reflects
it; the refinement must not split the ground for it (it did: 3x the elements at the same target,
600 k on the 14 m bench scene) and must still meet its target where the indirect light is."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.hr import SolverMesh, solve_indirect
from radiosity.visibility import Occluders

from helpers import rect_grid  # noqa: E402


def open_scene():
    """(triangles, rho): a 12 x 12 m ground (rho 0.3) and four bottomless boxes (rho 0.5)."""
    rng = np.random.default_rng(3)
    parts = [rect_grid(np.array([-6.0, -6, 0]), np.array([12.0, 0, 0]),
                       np.array([0, 12.0, 0]), 6, 6)]
    rho = [np.full(len(parts[0]), 0.3)]
    for _ in range(4):
        c = rng.uniform(-3, 3, 2)
        w, d, h = rng.uniform(0.4, 1.0, 3)
        lo = np.array([c[0] - w / 2, c[1] - d / 2, 0.0])
        X, Y, Z = np.diag([w, d, h])
        b = np.concatenate([rect_grid(lo + Z, X, Y, 1, 1), rect_grid(lo, X, Z, 1, 1),
                            rect_grid(lo + Y, Z, X, 1, 1), rect_grid(lo, Z, Y, 1, 1),
                            rect_grid(lo + X, Y, Z, 1, 1)])
        parts.append(b)
        rho.append(np.full(len(b), 0.5))
    return np.concatenate(parts), np.concatenate(rho)


def downlight(pos, i0, k, occ):
    """Point source of intensity ``i0 cos^k`` [cd] about straight down, shadowed."""
    pos = np.asarray(pos, float)

    def direct(p, n):
        d = p - pos
        r = np.linalg.norm(d, axis=1)
        e = i0 * (np.maximum(0.0, -d[:, 2] / r) ** k) * np.maximum(0.0, -(n * d).sum(1) / r) \
            / r ** 2
        return np.where(occ.occluded(p, np.broadcast_to(pos, p.shape), n, None), 0.0, e)

    return direct


@pytest.fixture(scope="module")
def scene():
    tri, rho = open_scene()
    pts = tri.reshape(-1, 3)
    occ = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))
    mesh = SolverMesh(tri=tri, rho=rho, material=np.zeros(len(tri), int),
                      flipped=np.zeros(len(tri), bool), target_length=0.0)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    side = np.flatnonzero(np.abs(nrm[:, 2]) < 0.1)
    # the boxes' sides: lit by the ground, their light is mostly indirect
    pts = tri[side].mean(1) + 1e-4 * nrm[side]
    return mesh, occ, downlight([0, 0, 4.0], 1000.0, 4, occ), pts, nrm[side]


def test_open_ground_is_not_split_for_light_that_leaves(scene):
    mesh, occ, direct, pts, nrm = scene
    sol = solve_indirect(mesh, direct, occ, error_target=0.02)
    st = sol.stats
    assert st.converged
    # weighted as if all of a leaf's light were reflected again, 21 k elements (7 k: 17 rounds)
    assert st.elements < 12_000
    ref = solve_indirect(mesh, direct, occ, error_target=0.01)
    a, b = sol.gather(pts, nrm), ref.gather(pts, nrm)
    lit = b > 0.05 * b.max()
    err = np.abs(a - b)[lit] / b[lit]
    assert err.mean() < 0.02
