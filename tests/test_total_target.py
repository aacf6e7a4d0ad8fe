"""The error target of the *total* light (issue 11 section 1): a lightmap user reads each
texel's direct + indirect illuminance, and direct light is exact, so the target bounds what the
indirect light adds, relative to each surface's own total -- where indirect is 1 % of the light
the solve may be that much coarser, and a face lit only indirectly still gets its indirect light
to the target. The solve and the texel gather share the target (Quality.split); texels whose
indirect light is a small, smooth share of their total read the solution directly."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.hr import solve_indirect
from radiosity.hr.error_estimate import SURFACE_FLOOR, surface_floor
from radiosity.hr.texel_read import REACH, read_solution
from radiosity.quality import PRESETS, preset

from test_hr_open import scene  # noqa: F401  (the open scene fixture)


def surface_points(tri: np.ndarray, n: int, seed: int = 11):
    """``n`` points uniform by area on ``tri`` (independent of any element or texel), lifted
    1e-4 m off the surface, and their unit normals."""
    rng = np.random.default_rng(seed)
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    nrm = cr / (2 * area)[:, None]
    t = rng.choice(len(tri), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    bary = np.column_stack([1 - r1, r1 * (1 - r2), r1 * r2])
    p = np.einsum("ij,ijk->ik", bary, tri[t]) + 1e-4 * nrm[t]
    return p, nrm[t]


@pytest.fixture(scope="module")
def solves(scene):  # noqa: F811
    mesh, occ, direct, _, _ = scene
    total = solve_indirect(mesh, direct, occ, error_target=0.02, error_of="total")
    indirect = solve_indirect(mesh, direct, occ, error_target=0.02)
    # the reference: the indirect light itself to 0.8 % (20 k elements; a total-light solve
    # at 0.2 % guards the dark faces to 0.2 % too: millions of elements)
    ref = solve_indirect(mesh, direct, occ, error_target=0.008)
    pts, nrm = surface_points(mesh.tri, 2000)
    return total, indirect, ref, pts, nrm


def test_total_target_meets_itself_on_lit_and_dark_faces(scene, solves):  # noqa: F811
    mesh, occ, direct, _, _ = scene
    total, indirect, ref, pts, nrm = solves
    assert total.stats.converged and total.stats.error_estimate <= 0.02
    # never costlier than the same number on the indirect light alone (measured 6.4 k against
    # 7.0 k: here the faces lit only indirectly set the work, below)
    assert total.stats.elements <= indirect.stats.elements
    Ed = direct(pts, nrm)
    E_ref = Ed + ref.gather(pts, nrm, n_rays=16)
    E = Ed + total.gather(pts, nrm)
    seen = E_ref > 1e-3 * np.median(E_ref)
    # each point's error relative to its own total, or to the target's floor where darker
    den = np.maximum(E_ref, SURFACE_FLOOR * E_ref.mean())[seen]
    err = np.abs(E - E_ref)[seen] / den
    # the target is the area-weighted mean (measured 0.15 %)
    assert err.mean() < 0.01
    # faces lit only indirectly (the boxes' sides away from the light, shadowed ground) read
    # their own indirect light to the target: mean / median 2.9 / 0.65 % (the indirect
    # target's solve: 3.1 / 0.79 %); the area-weighted mean alone, which the lit ground
    # swamps, left them at 8.1 / 2.5 %
    dark = (Ed <= 0)[seen]
    assert dark.sum() > 30
    assert np.median(err[dark]) < 0.015
    assert err[dark].mean() < 0.05


def test_error_of_is_checked(scene):  # noqa: F811
    mesh, occ, direct, _, _ = scene
    with pytest.raises(ValueError, match="error_of"):
        solve_indirect(mesh, direct, occ, error_target=0.02, error_of="flux")


def test_read_solution_where_indirect_is_a_small_smooth_share(scene, solves):  # noqa: F811
    mesh, occ, direct, _, _ = scene
    total, _, _, pts, nrm = solves
    ground = nrm[:, 2] > 0.9
    p, n = pts[ground], nrm[ground]
    Ed = direct(p, n)
    tol = 0.01
    H, read = read_solution(total, p, n, Ed, tol, surface_floor(total))
    assert not read[Ed <= 0].any()          # in a shadow the indirect light is the answer
    assert read.mean() > 0.5                # the lit ground: indirect ~2 % of its light
    # against the same solution's exact gather: the read's own error (the solve's is its share)
    H_g = total.gather(p[read], n[read])
    rel = np.abs(H[read] - H_g) / (Ed[read] + H_g)
    assert np.percentile(rel, 99) < tol
    # and not where the indirect light is a larger share: the boxes' faces
    box = nrm[:, 2] < 0.1
    Eb = direct(pts[box], nrm[box])
    _, read_b = read_solution(total, pts[box], nrm[box], Eb, tol, surface_floor(total))
    H_b = total.gather(pts[box], nrm[box])
    big = H_b > 0.05 * (Eb + H_b)
    assert big.any() and not read_b[big].any()


def test_read_solution_never_beside_another_orientation(scene, solves):  # noqa: F811
    """The module's rule checked over every leaf: no texel that reads the solution has a leaf of
    another orientation in front of it within REACH of that leaf's radius (the nearest leaves
    alone missed the large leaves of a box's wall beyond many small ground leaves: reads up to
    4 % of the total off on this scene, found by review)."""
    mesh, occ, direct, _, _ = scene
    total, _, _, pts, nrm = solves
    ground = nrm[:, 2] > 0.9
    p, n = pts[ground], nrm[ground]
    _, read = read_solution(total, p, n, direct(p, n), 0.01, surface_floor(total))
    assert read.sum() > 100
    elem, lv = total.elements, np.asarray(total.leaves)
    c, nl, r = elem.centroid[lv], elem.normal[lv], elem.radius[lv]
    x, nx = p[read], n[read]
    d2 = (x * x).sum(1)[:, None] + (c * c).sum(1)[None] - 2 * x @ c.T
    other = nx @ nl.T < np.cos(np.radians(30))
    ahead = nx @ c.T - (nx * x).sum(1)[:, None] > 0.1 * r[None]
    assert not (other & ahead & (d2 <= (REACH * r[None]) ** 2)).any()


def test_quality_split_adds_up():
    for q in PRESETS.values():
        s, g = q.split()
        assert s > 0 and g > 0 and s + g == pytest.approx(q.error_target)
    s, g = preset("default").split(0.004)
    assert s + g == pytest.approx(0.004)


def test_summary_and_report_show_the_split():
    from usdgonio.report_html import _settings_rows
    from usdgonio.solve import SolveOptions, solve_summary

    stats = {"error_estimate": 0.004, "solver_target": 0.01, "gather_tolerance": 0.01,
             "stop_reason": "error target reached", "elements": 10, "links": 20}
    s = solve_summary(SolveOptions(), stats, 1.0)
    assert s["errorTarget"] == pytest.approx(preset("default").error_target)
    assert s["solverTarget"] == pytest.approx(0.01)
    assert s["gatherTolerance"] == pytest.approx(0.01)
    rows = dict(_settings_rows(s))
    assert rows["error target (total light)"] == "2 %"
    assert rows["split: solve / texel gather"] == "1 % / 1 %"
    assert rows["error estimate (solve)"] == "0.4 %"


def test_console_summary_shows_the_split():
    from usdgonio.report import format_report

    report = {"source": "in.usda", "output": "out.usda", "meshes": 1, "baked_meshes": 1,
              "triangles": 2, "lights": 1, "texels": 10, "atlas_texels": 12,
              "texel_size_m": 0.05, "sensors": 0, "rays": 5, "seconds": {"total": 1.0},
              "peak_memory_mb": 10.0, "illuminance_lux": {},
              "indirect": {"elements": 10, "links": 20, "error_estimate": 0.004,
                           "stop_reason": "error target reached", "solver_target": 0.01,
                           "gather_tolerance": 0.01, "texels_read": 1234,
                           "texels_gathered": 5678}}
    text = format_report(report)
    assert ("2 % of the total light: solve 1 %, texel gather 1 % (1 234 texel faces read from "
            "the solution, 5 678 gathered)") in text
