"""Quality presets: one frozen object per ``--quality`` name, passed down to every phase.

Each phase reads only its own fields (the bake its texel budget and shadow-edge sampling, the
radiosity solver its error target, the texel gather its lattice spacing); the command line's
``--quality`` choices and help are generated from :data:`PRESETS`. Importing this module is cheap
(no numpy): the CLI builds its help from it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Quality", "PRESETS", "NAMES", "DEFAULT", "preset"]


@dataclass(frozen=True)
class Quality:
    """One quality preset.

    Attributes
    ----------
    name : the ``--quality`` name.
    target_texels : covered texels the automatic texel size aims at (over the scene's area).
    max_texels : cap on the total atlas texels.
    edge_samples_per_side : stratified shadow-edge samples per texel side (0: none; 3: 3 x 3).
    error_target : relative error target of the illuminance the user reads: the area-weighted
        mean, over the lightmapped surfaces (or the sensors), of the error of each point's
        *total* illuminance relative to itself. Direct light is exact per texel, so the target
        bounds what the indirect light may add: where it is 1 % of the light a 50 % indirect
        error is 0.5 % of the answer. Split between the radiosity solve and the texel gather
        (:meth:`split`).
    solver_share : the radiosity solve's share of ``error_target`` (its estimate's target);
        the rest is the texel gather's tolerance (the relative miss of its interpolation at
        which it adds samples). 0.75 (``bench/solve/total_target.py``, the Slater-like room
        at default and the 12-triangle room at draft: the time and the mean error of the
        target on the indirect light, 0.5 cost 1.3 and 2.2x the elements for no error
        gained; the gather's tolerance is then 0.5 % at default, 1 % before).
    texel_spacing_fraction : texel gather lattice step as a fraction of the solver mesh's
        root-patch edge (indirect light is resolved by the hierarchy at about that scale).
    area_target : relative target of the area luminaires' near-field integration and of their
        switch to the point model (:mod:`radiosity.area`).
    dome_samples, dome_depth : base cells of a dome light's hemisphere quadrature per receiver
        and the levels a cell on a shadow edge or an opening's rim is split to
        (:mod:`radiosity.dome`); dome_lattice_m : spacing [m] of the lightmap texels at which
        a dome's light is computed (interpolated between them, refined where they disagree);
        dome_resolution : the quadrature's relative resolution between nearby receivers,
        measured (``bench/dome/resolution.py``: 95th percentile of the three-point-vs-centroid
        difference on 1 cm triangles, worst of a window box and ``daylit_room``), below which
        the radiosity solver does not read differences as variation of the direct light.
    root_patches : root patches the solver mesh of a lightmap solve aims at; the preset never
        lowers the budget below the input's own triangle count (a coarser mesh would drop
        geometry, not just cost), though the memory plan and the solver's default budget
        (``usdgonio.solve.TARGET_PATCHES``) still cap it: the hierarchy refines where the error
        target asks, so a bare room needs few.
    """

    name: str
    target_texels: int
    max_texels: int
    edge_samples_per_side: int
    error_target: float
    texel_spacing_fraction: float
    area_target: float
    dome_samples: int = 128
    dome_depth: int = 4
    dome_lattice_m: float = 0.1
    dome_resolution: float = 0.03
    root_patches: int = 1000
    solver_share: float = 0.75

    def split(self, error_target: float | None = None) -> tuple[float, float]:
        """``(solver target, gather tolerance)`` of ``error_target`` (default: the preset's):
        ``solver_share`` of it and the rest (the two errors add at a texel)."""
        t = self.error_target if error_target is None else float(error_target)
        return self.solver_share * t, (1.0 - self.solver_share) * t

    def describe(self) -> str:
        """One phrase for the command line's help."""
        edge = (f"{self.edge_samples_per_side}x{self.edge_samples_per_side} shadow-edge samples"
                if self.edge_samples_per_side else "no shadow-edge samples")
        return (f"{self.name}: ~{self.target_texels / 1e6:g} M texels, {edge}, error target "
                f"{self.error_target:g} of the total light")


#: The presets, by name, in increasing cost.
PRESETS: dict[str, Quality] = {q.name: q for q in (
    Quality("draft", target_texels=250_000, max_texels=1 << 22, edge_samples_per_side=0,
            error_target=0.05, texel_spacing_fraction=1 / 3, area_target=5e-3, dome_samples=128,
            dome_depth=3, dome_lattice_m=0.2,
            dome_resolution=0.04, root_patches=250),
    Quality("default", target_texels=1_000_000, max_texels=1 << 24, edge_samples_per_side=3,
            error_target=0.02, texel_spacing_fraction=1 / 4, area_target=1e-3, dome_samples=128,
            dome_depth=4, dome_lattice_m=0.1,
            dome_resolution=0.03),
    Quality("high", target_texels=4_000_000, max_texels=1 << 26, edge_samples_per_side=5,
            error_target=0.005, texel_spacing_fraction=1 / 6, area_target=2e-4, dome_samples=288,
            dome_depth=4, dome_lattice_m=0.05,
            dome_resolution=0.03),
)}
#: The preset names, in increasing cost.
NAMES: tuple[str, ...] = tuple(PRESETS)
#: The name of the default preset.
DEFAULT = "default"


def preset(quality: str | Quality) -> Quality:
    """The :class:`Quality` of a name (or the preset itself); :class:`ValueError` if unknown."""
    if isinstance(quality, Quality):
        return quality
    try:
        return PRESETS[quality]
    except (KeyError, TypeError):
        raise ValueError(f"unknown quality {quality!r}; choose one of {', '.join(NAMES)}") from None
