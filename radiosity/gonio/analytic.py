"""Analytic intensity distributions with known flux, and tables sampled from them.

They are the ground truth of the reconstruction tests and of ``bench/photometry``. Every
distribution is a function of light-frame unit directions (n, 3) -> candela, with its exact flux.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .table import AngularTable, canonical_directions

__all__ = ["AnalyticDistribution", "DISTRIBUTIONS", "lobe", "sample_table"]


@dataclass(frozen=True)
class AnalyticDistribution:
    """A named intensity distribution I(d) [cd] with its exact flux [lm]."""

    name: str
    intensity: Callable[[np.ndarray], np.ndarray]
    flux: float
    description: str

    def __call__(self, directions: np.ndarray) -> np.ndarray:
        return self.intensity(np.asarray(directions, dtype=float))


def _cos_power(p: float, peak: float) -> AnalyticDistribution:
    # I = peak cos^p(gamma) below the horizon; flux = 2 pi peak / (p + 1)
    def f(d):
        return peak * np.clip(-d[..., 2], 0.0, None) ** p
    return AnalyticDistribution(f"cos^{p:g}", f, 2 * np.pi * peak / (p + 1),
                                f"rotational downlight, I = {peak:g} cos^{p:g}(gamma)")


def lobe(axis_gamma_deg: float, axis_c_deg: float, width_deg: float, peak: float,
         base: float, name: str | None = None) -> AnalyticDistribution:
    """Asymmetric road-light-like lobe over a cosine base (von Mises-Fisher lobe)."""
    g, c = np.radians(axis_gamma_deg), np.radians(axis_c_deg)
    axis = np.array([np.sin(g) * np.cos(c), np.sin(g) * np.sin(c), -np.cos(g)])
    kappa = 1.0 / np.radians(width_deg) ** 2

    def f(d):
        return peak * np.exp(kappa * (d @ axis - 1.0)) + base * np.clip(-d[..., 2], 0.0, None)

    # exact flux of exp(kappa (t - 1)) over the sphere: 2 pi (1 - exp(-2 kappa)) / kappa
    flux = peak * 2 * np.pi * (1 - np.exp(-2 * kappa)) / kappa + base * np.pi
    return AnalyticDistribution(
        name or f"lobe{width_deg:g}", f, flux,
        f"lobe of {width_deg:g} deg at gamma={axis_gamma_deg:g}, C={axis_c_deg:g} over a cosine")


def _batwing(peak: float) -> AnalyticDistribution:
    # I = peak (0.3 + sin^2 gamma) cos gamma below the horizon
    def f(d):
        cg = np.clip(-d[..., 2], 0.0, None)
        return peak * (0.3 + (1 - cg ** 2)) * cg * (d[..., 2] < 0)
    # int_0^{pi/2} (0.3 + sin^2) cos sin dgamma = 0.3/2 + 1/4
    return AnalyticDistribution("batwing", f, 2 * np.pi * peak * (0.15 + 0.25),
                                "batwing office optic, I = (0.3 + sin^2) cos below the horizon")


#: The benchmark's ground truths: smooth, peaky, asymmetric and wide.
DISTRIBUTIONS: dict[str, AnalyticDistribution] = {d.name: d for d in (
    _cos_power(1.0, 1000.0),
    _cos_power(20.0, 20000.0),
    lobe(60.0, 20.0, 12.0, 8000.0, 500.0),
    _batwing(1500.0),
)}


def sample_table(dist: AnalyticDistribution, polar_deg: np.ndarray, plane_deg: np.ndarray,
                 noise: float = 0.0, seed: int = 0) -> AngularTable:
    """A periodic Type C table of ``dist`` on the given grid (plane_deg from 0, without 360).

    ``noise`` is the relative standard deviation of multiplicative Gaussian noise (clipped at 0),
    drawn with ``numpy.random.default_rng(seed)``.
    """
    polar_deg = np.asarray(polar_deg, dtype=float)
    plane_deg = np.asarray(plane_deg, dtype=float)
    d = canonical_directions(polar_deg[None, :], plane_deg[:, None])
    cd = dist(d)
    if noise:
        rng = np.random.default_rng(seed)
        cd = np.clip(cd * (1.0 + noise * rng.standard_normal(cd.shape)), 0.0, None)
    if plane_deg.size == 1:
        cd = np.repeat(cd, 2, axis=0)
        planes = np.array([0.0, 360.0])
    else:
        planes = np.append(plane_deg, 360.0)
        cd = np.vstack([cd, cd[:1]])
    # a measurement at gamma = 0 or 180 is one direction: give all planes the same reading
    for pole in (0.0, 180.0):
        at = np.isclose(polar_deg, pole)
        if at.any():
            cd[:, at] = cd[0, at]
    return AngularTable(polar_deg, planes, cd, periodic=True)
