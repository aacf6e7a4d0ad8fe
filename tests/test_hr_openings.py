"""Light leaving through a small opening (issue 10): an integrating sphere (R 0.5 m, rho 0.8,
isotropic source at the centre) with one port, 81 sensors in empty space 30 cm above it. The
wall's exitance is uniform (integrating-sphere theory), so each sensor's indirect light is that
exitance times its form factor to the port (``hard_scenes.sphere_with_port``), point by point.

The port is a hole of the input mesh: the gather closes it and integrates the light through it
over its area (:mod:`radiosity.hr.apertures`). Without that, a 1 cm port read 66 % mean error
(most sensors 0: no shadow ray to a sender behind the wall finds the opening), and the solver's
estimate said 1.7 % -- so the gather's own estimate is tested too: with the opening left to the
shadow rays it must report the error, with the opening integrated it must be right and say so.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from radiosity.bake import build_occluders
from radiosity.geometry import MeshData, Scene, grid_mesh
from radiosity.hr import solve_indirect
from radiosity.hr import apertures

from hard_scenes import direct_of, icosphere, sphere_with_port

DRAFT = 0.05


def _errors(value, ref):
    ok = ref >= 1e-3 * ref.max()
    e = np.abs(value[ok] / ref[ok] - 1)
    return e.mean(), e.max()


@pytest.fixture(scope="module")
def port_1cm():
    case, ref = sphere_with_port(0.01)
    occ = build_occluders(case.scene)
    sol = solve_indirect(case.scene, direct_of(case.lights, occ), occ, error_target=DRAFT)
    return case, ref, sol


def test_light_through_a_1cm_port_point_by_point(port_1cm):
    case, ref, sol = port_1cm
    assert sol.apertures is not None and len(sol.apertures) == 1
    assert sol.apertures.area[0] == pytest.approx(np.pi * 0.005 ** 2, rel=0.01)
    ei, err = sol.gather(case.points, case.normals, theta=0.3, return_error=True)
    mean, worst = _errors(ei, ref)
    # issue 10's goals: mean <= 10 %, max <= 30 % (measured 0.85 % / 1.4 %)
    assert mean < 0.03 and worst < 0.05
    assert np.all(ei >= 0)
    # the gather's estimate is small where it is right
    assert np.mean(err / ei) < DRAFT


def test_the_estimate_sees_an_opening_the_gather_does_not_integrate(port_1cm):
    """The same solution gathered with the port left to the shadow rays (as before): most
    sensors read 0, and the gather's estimate (every wholly blocked sender's light over its
    rays + 1, since the input has an opening nobody integrates) says so."""
    case, ref, sol = port_1cm
    blind = copy.copy(sol)
    blind.occluders = sol.apertures.open
    blind.apertures = None
    blind.unseen_openings = 1
    ei, err = blind.gather(case.points, case.normals, theta=0.3, return_error=True)
    mean, _ = _errors(ei, ref)
    assert mean > 0.3
    floor = 0.05 * max(ei.mean(), 1e-30)
    assert np.mean(err / np.maximum(ei, floor)) > 1.0


def test_sensor_report_folds_the_gather_estimate():
    from usdgonio.solve import _fold_gather_error

    stats = {"error_estimate": 0.01, "converged": True, "stop_reason": "error target reached"}
    _fold_gather_error(stats, [(np.array([1.0, 1.0]), np.array([0.5, 0.5]))], 0.02)
    assert stats["gather_error_estimate"] == pytest.approx(0.5)
    assert stats["error_estimate"] == pytest.approx(0.5) and not stats["converged"]
    assert "gather" in stats["stop_reason"]
    ok = {"error_estimate": 0.01, "converged": True, "stop_reason": "error target reached"}
    _fold_gather_error(ok, [(np.array([1.0, 2.0]), np.array([0.001, 0.002]))], 0.02)
    assert ok["converged"] and ok["error_estimate"] == pytest.approx(0.01)


def test_apertures_are_uncovered_holes_only():
    """A closed sphere has none; a floor plane's outer border is covered by the floor itself;
    a 4 cm hole in a 1 m wall is one (a 4 x 4 cm square); one larger than the size limit is not."""
    pts, tri = icosphere(2, 1.0)
    closed = Scene([MeshData("s", pts, tri)])
    assert apertures.find(pts, tri, build_occluders(closed), 1.0) is None
    floor = grid_mesh("f", [0, 0, 0], [1, 0, 0], [0, 1, 0], 4, 4)
    assert apertures.find(floor.points, floor.triangles, build_occluders(Scene([floor])),
                          10.0) is None
    # a 1 m wall of 25 x 25 cells of 4 cm with the centre cell removed
    wall = grid_mesh("w", [0, 0, 0], [1, 0, 0], [0, 1, 0], 25, 25)
    c = wall.points[wall.triangles].mean(axis=1)
    keep = ~((np.abs(c[:, 0] - 0.5) < 0.02) & (np.abs(c[:, 1] - 0.5) < 0.02))
    holed = MeshData("w", wall.points, wall.triangles[keep])
    occ = build_occluders(Scene([holed]))
    found = apertures.find(holed.points, holed.triangles, occ, 0.2)
    assert found is not None and len(found) == 1
    assert found.area[0] == pytest.approx(0.04 ** 2, rel=1e-6)
    assert np.allclose(found.centroid[0], [0.5, 0.5, 0.0], atol=1e-9)
    assert apertures.find(holed.points, holed.triangles, occ, 0.03) is None
