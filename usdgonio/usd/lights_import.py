"""Give plain UsdLux lights that carry an IES file (ShapingAPI ``shaping:ies:file``) the
``GonioLightAPI``, filled from that file.

The light's UsdLux inputs are left as they are, so :func:`~usdgonio.usd.read_lights` gives the
same luminaire before and after the import (BRIEF §5: the file's absolute candela times
``intensity * 2^exposure``); after it, the stage carries its own measured table. A light whose
``shaping:ies:file`` is a EULUMDAT file is pointed at an IES LM-63-2002 translation written next to
the edited layer (renderers that know only UsdLux read IES, not LDT).
"""

from __future__ import annotations

from dataclasses import dataclass

from . import schema
from .stage import LightError

__all__ = ["ImportedLight", "find_ies_lights", "import_ies_lights"]


@dataclass(frozen=True)
class ImportedLight:
    """One light given GonioLightAPI: prim path, the file read, its flux [lm] and peak [cd]."""

    prim: str
    file: str
    flux_lm: float
    candela_max: float


def find_ies_lights(stage, time=None) -> list:
    """Lights (prims with LightAPI) that have a non-empty ``inputs:shaping:ies:file`` and no
    ``GonioLightAPI``, in traversal order (instance proxies excluded: they cannot be edited)."""
    from pxr import Usd, UsdLux

    t = Usd.TimeCode.Default() if time is None else time
    found = []
    for prim in stage.Traverse():
        if not prim.HasAPI(UsdLux.LightAPI) or schema.has_api(prim, schema.LIGHT_API):
            continue
        attr = prim.GetAttribute("inputs:shaping:ies:file")
        value = attr.Get(t) if attr and attr.HasValue() else None
        if value is not None and value.path:
            found.append(prim)
    return found


def import_ies_lights(session, *, model: str | None = None) -> tuple[list[ImportedLight], list[str]]:
    """Apply GonioLightAPI to every light :func:`find_ies_lights` finds in ``session.stage``.

    Returns the lights imported and the photometry warnings. A file that is missing or
    unreadable raises :class:`LightError` naming the prim (nothing is written then).
    """
    from ..errors import PhotometryError
    from ..photometry import read_photometry
    from .lights_author import apply_gonio_light, author_shaping

    imported, warnings = [], []
    for prim in find_ies_lights(session.stage):
        asset = prim.GetAttribute("inputs:shaping:ies:file").Get()
        if not asset.resolvedPath:
            raise LightError(f"{prim.GetPath()}: inputs:shaping:ies:file @{asset.path}@: "
                             f"file not found")
        try:
            photometry = read_photometry(asset.resolvedPath)
        except PhotometryError as exc:
            raise LightError(f"{prim.GetPath()}: inputs:shaping:ies:file: {exc}") from None
        warnings += [f"{asset.resolvedPath}: {text}" for text in photometry.warnings]
        apply_gonio_light(prim, photometry, session.asset_path(asset.resolvedPath), model=model)
        if photometry.format == "EULUMDAT":
            author_shaping(prim, session, photometry, asset.resolvedPath)
        imported.append(ImportedLight(str(prim.GetPath()), asset.path, photometry.flux_lm,
                                      photometry.candela_max))
    return imported, warnings
