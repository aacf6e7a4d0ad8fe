"""Goniometric plots: a polar candela diagram of the principal C-planes and a full-sphere map.

Angles follow BRIEF §1: in the light frame a direction of gamma ``γ`` (from the photometric nadir
-Z) and C-plane angle ``C`` (from +X toward +Y) is ``(sin γ cos C, sin γ sin C, -cos γ)``.
Angles are in degrees, intensities in candela. Figures are made without pyplot (Agg canvas),
so plotting never needs a display and never touches global matplotlib state.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from radiosity.gonio import DEFAULT_MODEL, build_model
from radiosity.gonio.table import AngularTable

from .model import Photometry

__all__ = ["photometric_directions", "PlaneCurve", "principal_plane_curves", "plane_samples",
           "intensity_map", "plot_photometry", "save_figure_png", "PRINCIPAL_PLANES"]

#: The principal C half-planes of the polar diagram: (right-hand half, left-hand half) pairs.
PRINCIPAL_PLANES: tuple[tuple[float, float], ...] = ((0.0, 180.0), (90.0, 270.0))

_PLANE_TOL_DEG = 1e-4
_POLE_TOL_DEG = 1e-6


def photometric_directions(gamma_deg, c_deg) -> np.ndarray:
    """Light-frame unit vectors (..., 3) for broadcastable gamma and C angles [deg]."""
    gamma = np.radians(np.asarray(gamma_deg, dtype=float))
    c = np.radians(np.asarray(c_deg, dtype=float))
    gamma, c = np.broadcast_arrays(gamma, c)
    s = np.sin(gamma)
    return np.stack([s * np.cos(c), s * np.sin(c), -np.cos(gamma)], axis=-1)


@dataclass(frozen=True)
class PlaneCurve:
    """Intensity along one C-plane pair of the polar diagram.

    ``theta_rad`` is the polar-axes angle (0 at the bottom = nadir, positive toward the right-hand
    half-plane ``c_right``, negative toward ``c_left``); ``candela`` the intensity [cd] there.
    """

    c_right: float
    c_left: float
    theta_rad: np.ndarray
    candela: np.ndarray

    @property
    def label(self) -> str:
        return f"C{self.c_right:g}–C{self.c_left:g}"


def principal_plane_curves(model, gamma_deg: np.ndarray | None = None) -> list[PlaneCurve]:
    """Evaluate ``model`` (light-frame directions -> cd) along C0–C180 and C90–C270.

    Each curve runs from gamma 180 on the left half-plane through the nadir to gamma 180 on the
    right half-plane (right: C0 or C90; left: C180 or C270), ``gamma_deg`` being the gamma
    samples [deg] of each half (default 0..180 by 0.25).
    """
    gamma = np.linspace(0.0, 180.0, 721) if gamma_deg is None else np.asarray(gamma_deg, float)
    curves = []
    for c_right, c_left in PRINCIPAL_PLANES:
        right = model(photometric_directions(gamma, c_right))
        left = model(photometric_directions(gamma, c_left))
        theta = np.radians(np.concatenate([-gamma[::-1], gamma[1:]]))
        candela = np.concatenate([left[::-1], right[1:]])
        curves.append(PlaneCurve(c_right, c_left, theta, candela))
    return curves


def _light_angles(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gamma [0, 180] and C [0, 360) in degrees of light-frame unit directions (..., 3)."""
    d = np.asarray(directions, dtype=float)
    gamma = np.degrees(np.arccos(np.clip(-d[..., 2], -1.0, 1.0)))
    c = np.mod(np.degrees(np.arctan2(d[..., 1], d[..., 0])), 360.0)
    return gamma, c


def plane_samples(table: AngularTable, c_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The table's measured nodes lying in the half-plane ``C = c_deg``: (gamma [deg], cd).

    Works for every photometric type (nodes are located by their light-frame direction); the
    poles (gamma 0 and 180) belong to every half-plane. Nodes sharing one direction (the poles,
    the repeated plane 360 of a periodic table) are listed once, with their mean intensity;
    the result is sorted by gamma.
    """
    gamma, c = _light_angles(table.node_directions().reshape(-1, 3))
    cd = table.candela.reshape(-1)
    off = np.abs((c - c_deg + 180.0) % 360.0 - 180.0)
    pole = (gamma < _POLE_TOL_DEG) | (gamma > 180.0 - _POLE_TOL_DEG)
    keep = (off < _PLANE_TOL_DEG) | pole
    unique_gamma, index = np.unique(np.round(gamma[keep], 7), return_inverse=True)
    mean_cd = np.bincount(index, weights=cd[keep]) / np.bincount(index)
    return unique_gamma, mean_cd


def intensity_map(model, gamma_step_deg: float = 0.5, c_step_deg: float = 1.0,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``model`` on a regular grid: gamma (n_g,) 0..180, C (n_c,) 0..360 [deg], cd (n_g, n_c)."""
    gamma = np.linspace(0.0, 180.0, int(round(180.0 / gamma_step_deg)) + 1)
    c = np.linspace(0.0, 360.0, int(round(360.0 / c_step_deg)) + 1)
    candela = model(photometric_directions(gamma[:, None], c[None, :]))
    return gamma, c, candela


def _polar_diagram(ax, photometry: Photometry, curves: list[PlaneCurve]) -> None:
    styles = [dict(color="#c0392b", linestyle="-"), dict(color="#1f5fa8", linestyle="--")]
    for curve, style in zip(curves, styles):
        ax.plot(curve.theta_rad, curve.candela, linewidth=1.8, label=curve.label,
                gid=f"curve:{curve.label}", **style)
        for c_deg, sign in ((curve.c_right, 1.0), (curve.c_left, -1.0)):
            gamma, cd = plane_samples(photometry.table, c_deg)
            ax.plot(sign * np.radians(gamma), cd, linestyle="none", marker="o", markersize=3.2,
                    color=style["color"], alpha=0.85, gid=f"samples:C{c_deg:g}",
                    label=f"measured {curve.label}" if sign > 0 else None)
    ax.set_theta_zero_location("S")  # nadir (gamma 0) at the bottom
    ax.set_theta_direction(1)  # counter-clockwise from the bottom: right-hand half first
    ticks = np.arange(0, 360, 30)
    ax.set_thetagrids(ticks, [f"{min(t, 360 - t)}°" for t in ticks])
    peak = max(float(np.max(c.candela)) for c in curves)
    peak = max(peak, photometry.candela_max, 1e-12)
    ax.set_rlim(0.0, peak * 1.08)
    ax.set_rlabel_position(112.5)
    ax.tick_params(axis="y", labelsize=7.5, colors="#444444")
    ax.tick_params(axis="x", labelsize=8.5)
    ax.grid(True, color="#bbbbbb", linewidth=0.6)
    for theta_deg, text in ((-42.0, "C180 / C270"), (42.0, "C0 / C90")):
        ax.text(np.radians(theta_deg), peak * 1.45, text, ha="center", va="center",
                fontsize=9, color="#333333")
    legend = ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=2, fontsize=8,
                       frameon=False,
                       title="Principal C-planes: γ from nadir [°], intensity [cd]")
    legend.get_title().set_fontsize(10)


def _map(fig, ax, gamma, c, candela, model_name: str) -> None:
    half_c, half_g = 0.5 * (c[1] - c[0]), 0.5 * (gamma[1] - gamma[0])  # samples = pixel centres
    image = ax.imshow(candela, origin="lower", aspect="auto", cmap="inferno",
                      extent=(c[0] - half_c, c[-1] + half_c, gamma[0] - half_g, gamma[-1] + half_g),
                      interpolation="nearest", vmin=0.0, vmax=max(float(candela.max()), 1e-12))
    ax.set_xlim(c[0], c[-1])
    ax.set_ylim(gamma[0], gamma[-1])
    peak = float(candela.max())
    if peak > 0:
        ax.contour(c, gamma, candela, levels=[0.1 * peak, 0.5 * peak, 0.9 * peak],
                   colors="white", linewidths=0.8, alpha=0.85,
                   linestyles=[":", "--", "-"])
    for c_plane in (90, 180, 270):
        ax.axvline(c_plane, color="white", linewidth=0.5, alpha=0.35)
    ax.set_xticks(np.arange(0, 361, 45))
    ax.set_yticks(np.arange(0, 181, 30))
    ax.set_xlabel("C-plane angle C [°] (C0 = +X, C90 = +Y)")
    ax.set_ylabel("γ from nadir [°] (0 = −Z, 180 = +Z)")
    ax.set_title(f"I(γ, C) over the sphere, model “{model_name}”; contours at 10 / 50 / 90 % "
                 "of peak (dotted / dashed / solid)", fontsize=10)
    bar = fig.colorbar(image, ax=ax, pad=0.02, fraction=0.05)
    bar.set_label("Luminous intensity [cd]")


def plot_photometry(photometry: Photometry, model=None, model_name: str = DEFAULT_MODEL,
                    ) -> Figure:
    """Figure with the polar diagram of C0–C180 / C90–C270 and the gamma × C intensity map.

    ``model`` (light-frame directions -> cd) defaults to ``build_model(model_name, table)``.
    Curves and map come from the model; dots are the table's measured nodes. The title gives
    the file name, the luminaire flux [lm] and the peak intensity [cd].
    """
    if model is None:
        model = build_model(model_name, photometry.table)
    fig = Figure(figsize=(13.5, 6.2), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(1, 2, width_ratios=[1.0, 1.35])
    polar_ax = fig.add_subplot(grid[0, 0], projection="polar")
    map_ax = fig.add_subplot(grid[0, 1])
    _polar_diagram(polar_ax, photometry, principal_plane_curves(model))
    _map(fig, map_ax, *intensity_map(model), model_name=model_name)
    name = Path(photometry.path).name
    flux = photometry.flux_lm
    lumens = ("absolute photometry" if photometry.absolute
              else f"rated lamp flux {photometry.rated_lumens:g} lm")
    fig.suptitle(f"{name}   —   Φ = {flux:,.0f} lm,  I_max = {photometry.candela_max:,.0f} cd",
                 fontsize=13, fontweight="bold")
    fig.supxlabel(f"{photometry.format} {photometry.version}, type "
                  f"{photometry.photometric_type}, symmetry {photometry.symmetry}, {lumens}; "
                  "flux Φ in the installed condition", fontsize=8, color="#555555")
    return fig


def save_figure_png(fig: Figure, path: str | os.PathLike) -> None:
    """Write ``fig`` as PNG atomically (temporary file, then rename)."""
    from ..fileio import atomic_write

    with atomic_write(path, "wb") as out:
        fig.savefig(out, format="png")
