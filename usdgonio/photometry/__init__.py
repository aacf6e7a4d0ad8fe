"""Reading measured photometry: IES LM-63 (1986-2019) and EULUMDAT, one data model.

>>> from usdgonio.photometry import read_photometry
>>> p = read_photometry("stages/photometry/ASA_15M_R2.ies")   # doctest: +SKIP
>>> p.flux_lm, p.candela_max                                    # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

from ..errors import PhotometryError
from .model import LampSet, Photometry, Tilt

__all__ = ["read_photometry", "Photometry", "Tilt", "LampSet", "PhotometryError"]


def read_photometry(path: str | Path) -> Photometry:
    """Read an IES LM-63 (``.ies``) or EULUMDAT (``.ldt``) file.

    The format is chosen by extension, else by content (EULUMDAT has no ``TILT=`` line).
    Raises :class:`PhotometryError` (one line: file, line, problem) on bad input.
    """
    from .ies import read_ies
    from .ldt import read_ldt

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".ies":
        return read_ies(p)
    if suffix == ".ldt":
        return read_ldt(p)
    try:
        head = p.read_bytes()[:65536]
    except OSError as exc:
        raise PhotometryError(str(p), f"cannot read file: {exc.strerror or exc}") from None
    return read_ies(p) if b"TILT" in head.upper() else read_ldt(p)
