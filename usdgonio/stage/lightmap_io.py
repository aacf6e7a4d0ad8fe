"""Lightmap EXR files: writing (gutters filled, atomically), reading and sampling them.

Image convention: ``values[row, col]`` with row 0 at the **top** of the image. UsdUVTexture puts
UV (0, 0) at the **lower-left** corner, so the texel holding UV ``(u, v)`` of a ``W x H`` map is
``col = floor(u W)``, ``row = H - 1 - floor(v H)``; texel centres sit at half-integers.
Files are float32 RGBA (R = G = B = the value: the quantity in its unit, lux for illuminance, nits
for luminance; A = texel computed), zip-compressed, with metadata ``gonio:quantity``, ``gonio:units``,
``gonio:scale`` (stored value x scale = quantity), ``gonio:uvSet`` and ``gonio:prim``.
Texels not covered by any chart are filled by OpenImageIO's push-pull
(``ImageBufAlgo.fillholes_pushpull``) so bilinear sampling at chart borders does not bleed black.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from radiosity.lightmap import fill_gutters, read_lightmap, sample_lightmap, uv_to_texel, \
    write_lightmap

from .errors import WritebackError

__all__ = ["write_lightmap_exr", "read_lightmap_exr", "sample_lightmap", "uv_to_texel",
           "fill_gutters"]


def write_lightmap_exr(path, values: np.ndarray, coverage: np.ndarray | None = None, *,
                       quantity: str = "illuminance", units: str = "lux", uv_set: str = "lightmapUV",
                       prim: str = "", scale: float = 1.0, extra: dict | None = None) -> Path:
    """Write a float32 lightmap EXR atomically (:func:`radiosity.lightmap.write_lightmap`).

    ``values`` (H, W) in ``units`` (row 0 = top, see the module doc); ``coverage`` (H, W) bool
    marks texels inside a chart, the others are gutter-filled first (``None``: all covered).
    An unwritable destination is a one-line :class:`WritebackError`.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.size == 0:
        raise ValueError(f"lightmap values must be a non-empty (H, W) array, got {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{path}: lightmap values are not all finite")
    metadata = {"scale": float(scale), **(extra or {})}
    try:
        return write_lightmap(path, values, coverage, quantity=quantity, units=units,
                              uv_set=uv_set, prim=prim, metadata=metadata)
    except OSError as exc:
        raise WritebackError(f"{path}: cannot write: {exc.strerror or exc}") from None


def read_lightmap_exr(path) -> tuple[np.ndarray, dict]:
    """Read a lightmap: ``(values (H, W) float64 from channel 0 x gonio:scale, metadata)``."""
    lightmap = read_lightmap(path)
    meta = {key: str(lightmap.metadata.get(f"gonio:{key}", ""))
            for key in ("quantity", "units", "uvSet", "prim")}
    meta["scale"] = float(lightmap.metadata.get("gonio:scale", 1.0))
    return lightmap.image.astype(np.float64) * meta["scale"], meta
