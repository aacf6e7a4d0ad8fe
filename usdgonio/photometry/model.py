"""One data model for every photometric file format.

A :class:`Photometry` keeps what the file says (its samples as stored, header fields, keywords)
and the derived full-sphere :class:`~radiosity.gonio.table.AngularTable` in absolute candela in the
light frame of BRIEF §1 (nadir -Z, C = 0 along +X, C = 90 along +Y), installed condition
(multipliers and ballast factor applied, tilt factor not: it depends on how the luminaire is
mounted, see :meth:`Photometry.tilt_factor`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from radiosity.gonio.table import AngularTable

__all__ = ["Photometry", "Tilt", "LampSet", "TYPE_ROTATIONS"]

#: Canonical-to-light-frame rotations per photometric type (see radiosity.gonio.table).
#: Type B: polar axis +Y; theta = 90 - H (H = lateral latitude toward +Y), phi = V (plane angle
#: turning from the photometric axis -Z toward +X): d = (cos H sin V, sin H, -cos H cos V).
#: Type A: polar axis +X; theta = 90 - V (V = elevation toward +X), phi = -H:
#: d = (sin V, cos V sin H, -cos V cos H).
TYPE_ROTATIONS: dict[str, np.ndarray] = {
    "C": np.eye(3),
    "B": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]),
    "A": np.array([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]]),
}


@dataclass(frozen=True)
class Tilt:
    """LM-63 TILT data: lamp-to-luminaire geometry (1, 2 or 3), tilt angles [deg], factors."""

    geometry: int
    angles_deg: np.ndarray
    factors: np.ndarray
    source: str = "INCLUDE"  # "INCLUDE" or the path of the tilt file

    def factor(self, tilt_deg: float) -> float:
        """Multiplying factor at an installed tilt angle (linear interpolation, clamped)."""
        return float(np.interp(tilt_deg, self.angles_deg, self.factors))


@dataclass(frozen=True)
class LampSet:
    """One EULUMDAT lamp set (lines 26a-f)."""

    n_lamps: float
    lamp_type: str
    flux_lm: float
    color: str
    cri: str
    watts: float


@dataclass(eq=False)
class Photometry:
    """A luminaire's measured photometry.

    Attributes
    ----------
    path : the file read.
    format : ``"IES"`` or ``"EULUMDAT"``.
    version : e.g. ``"LM-63-1986"`` ... ``"LM-63-2019"``, or ``"EULUMDAT"``.
    photometric_type : ``"A"``, ``"B"`` or ``"C"``.
    symmetry : ``"rotational"``, ``"quadrant"``, ``"bilateral 0-180"``, ``"bilateral 90-270"``,
        ``"none"`` (Type C) or ``"lateral"``/``"none"`` (Types A, B).
    vertical_deg, horizontal_deg : the stored angle lists as in the file (IES V and H; EULUMDAT
        gamma and the stored C planes).
    values : (n_horizontal, n_vertical) the stored values as in the file (IES: before the
        multiplier; EULUMDAT: cd/klm).
    scale : factor from stored values to absolute candela in the installed condition.
    table : the full-sphere table, absolute candela.
    rated_lumens : total rated lamp flux [lm], ``None`` for absolute photometry.
    multiplier, ballast_factor : header factors (EULUMDAT: conversion factor, 1).
    opening_m : luminous opening (width, length, height) in metres, as signed in the file
        (LM-63 encodes the shape in the signs).
    keywords : ordered (keyword, value) pairs (EULUMDAT: the descriptive header lines).
    warnings : what was odd but not fatal, one line each.
    """

    path: str
    format: str
    version: str
    photometric_type: str
    symmetry: str
    vertical_deg: np.ndarray
    horizontal_deg: np.ndarray
    values: np.ndarray
    scale: float
    table: AngularTable
    rated_lumens: float | None = None
    multiplier: float = 1.0
    ballast_factor: float = 1.0
    input_watts: float | None = None
    opening_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    keywords: list[tuple[str, str]] = field(default_factory=list)
    tilt: Tilt | None = None
    lamp_sets: list[LampSet] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def flux_lm(self) -> float:
        """Luminaire flux [lm] in the installed condition (integral of the table)."""
        return self.table.flux()

    @property
    def candela_max(self) -> float:
        """Peak absolute intensity [cd]."""
        return self.table.candela_max

    @property
    def absolute(self) -> bool:
        """True for absolute photometry (IES lumens = -1): no rated lamp flux."""
        return self.rated_lumens is None

    def tilt_factor(self, tilt_deg: float = 0.0) -> float:
        """Multiplying factor for the installed tilt [deg]; 1 without TILT data."""
        return 1.0 if self.tilt is None else self.tilt.factor(tilt_deg)

    def summary(self) -> dict:
        """Plain-JSON description (what ``usdgonio photometry inspect --json`` prints)."""
        return {
            "file": self.path,
            "format": self.format,
            "version": self.version,
            "photometric_type": self.photometric_type,
            "symmetry": self.symmetry,
            "n_vertical": int(len(self.vertical_deg)),
            "n_horizontal": int(len(self.horizontal_deg)),
            "vertical_range_deg": [float(self.vertical_deg[0]), float(self.vertical_deg[-1])],
            "horizontal_range_deg": [float(self.horizontal_deg[0]),
                                     float(self.horizontal_deg[-1])],
            "multiplier": self.multiplier,
            "ballast_factor": self.ballast_factor,
            "rated_lumens": self.rated_lumens,
            "absolute": self.absolute,
            "flux_lm": round(self.flux_lm, 4),
            "candela_max": round(self.candela_max, 4),
            "lor": None if self.absolute or not self.rated_lumens
            else round(self.flux_lm / self.rated_lumens, 5),
            "opening_m": [float(x) for x in self.opening_m],
            "tilt": None if self.tilt is None else {
                "source": self.tilt.source, "geometry": self.tilt.geometry,
                "angles_deg": [float(a) for a in self.tilt.angles_deg],
                "factors": [float(f) for f in self.tilt.factors]},
            "input_watts": self.input_watts,
            "warnings": list(self.warnings),
        }
