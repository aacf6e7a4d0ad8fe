"""Light leaving through a small opening (issue 10): an integrating sphere (R 0.5 m, rho 0.8,
isotropic source at the centre) with one 5 cm port, 81 sensors in empty space 30 cm above it.
The wall's exitance is uniform (integrating-sphere theory), so each sensor's indirect light is
that exitance times its form factor to the port (``hard_scenes.sphere_with_port``), point by
point. Before the gather opened partly visible senders by their visibility's sampling error,
the draft solve read 19 % mean error (+8 % in the mean); now 7.5 %."""

from __future__ import annotations

import numpy as np

from radiosity.bake import build_occluders
from radiosity.hr import solve_indirect

from hard_scenes import direct_of, sphere_with_port

DRAFT = 0.05


def test_light_through_a_5cm_port_point_by_point():
    case, ref = sphere_with_port(0.05)
    occ = build_occluders(case.scene)
    sol = solve_indirect(case.scene, direct_of(case.lights, occ), occ, error_target=DRAFT)
    ei = sol.gather(case.points, case.normals, theta=0.3)
    ok = ref >= 1e-3 * ref.max()
    err = np.abs(ei[ok] / ref[ok] - 1)
    assert err.mean() < 0.10
    assert abs(ei.mean() / ref.mean() - 1) < 0.03
    assert np.all(ei >= 0)
