"""From stored angle lists and absolute candela to a full-sphere :class:`AngularTable`."""

from __future__ import annotations

import numpy as np

from radiosity.gonio.table import AngularTable

from .model import TYPE_ROTATIONS
from .symmetry import expand_planes

__all__ = ["type_c_symmetry", "type_c_table", "type_ab_table"]


def type_c_symmetry(horizontal_deg: np.ndarray) -> str:
    """LM-63 Type C symmetry from the first and last horizontal angle."""
    first, last = float(horizontal_deg[0]), float(horizontal_deg[-1])
    if len(horizontal_deg) == 1:
        return "rotational"
    if np.isclose(first, 0) and np.isclose(last, 90):
        return "quadrant"
    if np.isclose(first, 0) and np.isclose(last, 180):
        return "bilateral 0-180"
    if np.isclose(first, 90) and np.isclose(last, 270):
        return "bilateral 90-270"
    return "none"


def type_c_table(planes_deg: np.ndarray, gammas_deg: np.ndarray, candela: np.ndarray,
                 symmetry: str) -> tuple[AngularTable, list[str]]:
    """Type C table: planes C [deg] (stored subset), gammas [deg] from nadir, candela (n_C, n_g).

    Returns the periodic full-circle table and notes on merged planes.
    """
    planes, values, notes = expand_planes(planes_deg, candela, symmetry)
    return AngularTable(gammas_deg, planes, values, TYPE_ROTATIONS["C"], periodic=True), notes


def type_ab_table(photometric_type: str, horizontal_deg: np.ndarray, vertical_deg: np.ndarray,
                  candela: np.ndarray) -> tuple[AngularTable, list[str]]:
    """Type A or B table from the stored IES angles and candela (n_H, n_V).

    Horizontal angles 0..90 mean lateral symmetry (mirrored to -90..0). Vertical angles 0..90
    cover one half only: the other half is left at zero (LM-63 does not say it is mirrored).
    """
    h = np.asarray(horizontal_deg, dtype=float)
    v = np.asarray(vertical_deg, dtype=float)
    cd = np.asarray(candela, dtype=float)
    notes: list[str] = []
    if h[0] >= 0 and h.size > 1 and np.isclose(h[-1], 90):
        keep = h > 0 if np.isclose(h[0], 0) else np.ones(h.size, bool)
        h = np.concatenate([-h[keep][::-1], h])
        cd = np.vstack([cd[keep][::-1], cd])
    if v[0] >= 0 and np.isclose(v[-1], 90):
        notes.append("vertical angles cover 0..90 only: the other half is taken as dark")
    if photometric_type == "B":
        # polar = 90 - H (latitude H), plane = V
        polar, plane, values = 90.0 - h[::-1], v, cd[::-1].T
    elif photometric_type == "A":
        # polar = 90 - V (latitude V), plane = -H
        polar, plane, values = 90.0 - v[::-1], -h[::-1], cd[::-1, ::-1]
    else:
        raise ValueError(f"not a Type A/B table: {photometric_type!r}")
    return AngularTable(polar, plane, values, TYPE_ROTATIONS[photometric_type],
                        periodic=False), notes
