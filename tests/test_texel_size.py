"""The automatic texel size on flat light: no numpy warning, the coarsest size allowed."""

from __future__ import annotations

import warnings

import numpy as np

import radiosity.direct
from radiosity import texel_size
from radiosity.geometry import grid_mesh


def test_flat_light_gives_the_largest_size_without_warning(monkeypatch):
    """Uniform light over a floor: every probe's need is infinite; the quantile of infinities
    used to warn (``invalid value encountered in scalar subtract``, seen on the 10^6 stage)."""
    floor = grid_mesh("floor", [0, 0, 0], [10, 0, 0], [0, 10, 0], 4, 4)
    monkeypatch.setattr(radiosity.direct, "direct_illuminance",
                        lambda x, n, lights, occ, ds: np.full(len(x), 100.0))
    # exactly flat: the fit's round-off would leave some finite needs
    monkeypatch.setattr(texel_size, "needed_sizes", lambda x, *a: np.full(len(x), np.inf))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        h = texel_size.lighting_texel_size([floor], [object()], None, 0.05, 0.02)
    assert h == 0.2                                   # MAX_FACTOR x the budget's, a round size


def _cosine_down(cd0: float):
    """I = cd0 cos(gamma) below the light, 0 above (a downlight)."""
    return lambda d: cd0 * np.maximum(0.0, -np.asarray(d)[..., 2])


def test_chosen_size_on_small_rooms_is_pinned():
    """The size the rule picks on small stages, pinned: a change of the rule (probes, seed,
    neighbours, enclosure rays, tolerance, quantile) or a speed-up that is not exact shows here.
    The closed 6 x 4 x 3 m room under a downlight (as ``bench/solve/small_scenes.py``'s room12,
    which picks 0.08 m at draft) lies strictly between the budget's size and ``MAX_FACTOR`` times
    it, so the pin tests the rule, not a clamp; a desk's shadow edges bring it to near the
    budget's."""
    from radiosity.bake import build_occluders
    from radiosity.geometry import box_mesh
    from radiosity.lights import PointLuminaire

    room = box_mesh("room", [-3, -2, 0], [3, 2, 3], 2, inward=True, reflectance=0.5)
    desk = box_mesh("desk", [0.5, -0.5, 0], [1.5, 0.5, 0.75])
    light = PointLuminaire("L", [0.0, 0.0, 2.9], np.eye(3), _cosine_down(1000.0))
    picks = {}
    for name, scene in (("room", [room]), ("room+desk", [room, desk])):
        occ = build_occluders(scene)
        for budget, target in ((0.025, 0.05), (0.02, 0.02)):   # draft's and a finer preset's
            picks[name, budget] = texel_size.lighting_texel_size(scene, [light], occ, budget,
                                                                 target)
    assert picks == {("room", 0.025): 0.08, ("room", 0.02): 0.06,
                     ("room+desk", 0.025): 0.03, ("room+desk", 0.02): 0.02}
    assert 0.025 < picks["room", 0.025] < texel_size.MAX_FACTOR * 0.025
