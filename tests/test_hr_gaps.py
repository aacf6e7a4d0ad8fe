"""Thin gaps between plates (issue 10): two 0.6 m slabs with a 1 cm air gap in a lit room,
sensors in the gap from its rim (2 mm) to its centre (30 cm), against converged Radiance
(``bench/hard_cases/gap_reference.json``, made by ``bench/hard_cases/gap_reference.py`` with the
settings it records; its standard error on the counted sensors is at most 5.4 %).

The open surfaces agree (which checks the reference's export: light, units, reflectance); the
gap does **not** meet issue 10's goal (mean <= 8 %, max <= 25 %): the solver's coarse patches
on the gap's faces average the light falling from the rim inward (deep sensors read 3-35x the
reference), and nothing in the error estimate sees a receiver's irradiance varying over it.
The goal test is marked as an expected failure (strict), so it says when that is fixed.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from radiosity.bake import build_occluders
from radiosity.hr import solve_indirect

from hard_scenes import direct_of, plate_gap

REF = Path(__file__).resolve().parents[1] / "bench" / "hard_cases" / "gap_reference.json"


@pytest.fixture(scope="module")
def gap_1cm():
    ref = json.loads(REF.read_text())["0.01"]
    case = plate_gap(0.01)
    assert np.allclose(case.points, ref["points"]), "gap_reference.json is stale"
    occ = build_occluders(case.scene)
    direct = direct_of(case.lights, occ)
    sol = solve_indirect(case.scene, direct, occ, error_target=0.05)
    E = direct(case.points, case.normals, occ) + sol.gather(case.points, case.normals, theta=0.3)
    return np.asarray(ref["E_total"]), E


def test_open_surfaces_agree_with_radiance(gap_1cm):
    R, E = gap_1cm
    # the slab's top and the floor (the last two sensors): direct + open-room indirect
    assert np.allclose(E[-2:], R[-2:], rtol=0.01)


@pytest.mark.xfail(strict=True, reason="issue 10: gap sensors read 3-35x the reference deep in "
                                       "the gap (coarse receivers average the fall-off)")
def test_gap_point_by_point_goal(gap_1cm):
    R, E = gap_1cm
    ok = R >= 1e-3 * R.max()
    e = np.abs(E[ok] / R[ok] - 1)
    assert e.mean() <= 0.08 and e.max() <= 0.25
