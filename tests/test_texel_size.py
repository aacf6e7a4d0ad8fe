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
