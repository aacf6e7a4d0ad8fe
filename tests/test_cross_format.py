"""The same luminaire in IES and EULUMDAT gives the same distribution (ERCO Trion, Isym 2)."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.gonio import BilinearModel
from usdgonio.photometry.ldt import read_ldt

from helpers import fibonacci_sphere  # noqa: E402

PAIR = "luxpy_erco_33499000_1xqt32_230w"


@pytest.fixture(scope="module")
def erco_pair(corpus_dir):
    ies = pytest.importorskip("usdgonio.photometry.ies")
    return (ies.read_ies(corpus_dir / "ies" / f"{PAIR}.IES"),
            read_ldt(corpus_dir / "ldt" / f"{PAIR}.ldt"))


def test_same_intensity_in_every_direction(erco_pair):
    p_ies, p_ldt = erco_pair
    dirs = np.concatenate([fibonacci_sphere(20000), p_ldt.table.node_directions().reshape(-1, 3),
                           p_ies.table.node_directions().reshape(-1, 3)])
    i_ies = BilinearModel(p_ies.table)(dirs)
    i_ldt = BilinearModel(p_ldt.table)(dirs)
    peak = max(p_ies.candela_max, p_ldt.candela_max)
    assert np.max(np.abs(i_ies - i_ldt)) / peak < 1e-3
    lit = i_ldt > 0.01 * peak
    assert lit.sum() > 1000
    assert np.max(np.abs(i_ies[lit] / i_ldt[lit] - 1.0)) < 2e-3


def test_same_planes_flux_and_peak(erco_pair):
    p_ies, p_ldt = erco_pair
    assert p_ies.symmetry == p_ldt.symmetry == "bilateral 0-180"
    np.testing.assert_allclose(p_ies.table.plane_deg, p_ldt.table.plane_deg)
    np.testing.assert_allclose(p_ies.table.polar_deg, p_ldt.table.polar_deg)
    np.testing.assert_allclose(p_ies.table.candela, p_ldt.table.candela,
                               atol=1e-3 * p_ldt.candela_max)
    assert p_ies.flux_lm == pytest.approx(p_ldt.flux_lm, rel=1e-4)
    assert p_ies.candela_max == pytest.approx(p_ldt.candela_max, rel=1e-4)
    assert p_ies.rated_lumens == pytest.approx(p_ldt.rated_lumens)
    assert p_ies.opening_m == pytest.approx(p_ldt.opening_m)
