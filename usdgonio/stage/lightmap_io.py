"""Lightmap EXR files: writing (gutters filled, atomically), reading and sampling them.

Image convention: ``values[row, col]`` with row 0 at the **top** of the image. UsdUVTexture puts
UV (0, 0) at the **lower-left** corner, so the texel holding UV ``(u, v)`` of a ``W x H`` map is
``col = floor(u W)``, ``row = H - 1 - floor(v H)``; texel centres sit at half-integers.
Files are float32 RGB (R = G = B = the value: the quantity in its unit, lux for illuminance, nits
for luminance), zip-compressed, with metadata ``gonio:quantity``, ``gonio:units``,
``gonio:scale`` (stored value x scale = quantity), ``gonio:uvSet`` and ``gonio:prim``.
Texels not covered by any chart are filled by OpenImageIO's push-pull
(``ImageBufAlgo.fillholes_pushpull``) so bilinear sampling at chart borders does not bleed black.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import WritebackError

__all__ = ["write_lightmap_exr", "read_lightmap_exr", "sample_lightmap", "uv_to_texel",
           "fill_gutters"]


def fill_gutters(values: np.ndarray, coverage: np.ndarray) -> np.ndarray:
    """Push-pull fill of ``values`` (H, W) where ``coverage`` (H, W) is False; covered texels
    keep their values exactly. All-covered or all-empty maps are returned unchanged."""
    import OpenImageIO as oiio

    values = np.asarray(values, dtype=np.float32)
    covered = np.asarray(coverage, dtype=bool)
    if covered.all() or not covered.any():
        return values.copy()
    h, w = values.shape
    rgba = np.zeros((h, w, 2), dtype=np.float32)
    rgba[..., 0] = np.where(covered, values, 0.0)
    rgba[..., 1] = covered
    spec = oiio.ImageSpec(w, h, 2, oiio.FLOAT)
    spec.channelnames = ("Y", "A")
    spec.alpha_channel = 1
    buf = oiio.ImageBuf(spec)
    buf.set_pixels(oiio.ROI(0, w, 0, h, 0, 1, 0, 2), rgba)
    filled = oiio.ImageBufAlgo.fillholes_pushpull(buf)
    if filled.has_error:
        raise RuntimeError(f"push-pull gutter fill failed: {filled.geterror()}")
    out = np.asarray(filled.get_pixels(oiio.FLOAT), dtype=np.float32).reshape(h, w, 2)[..., 0]
    return np.where(covered, values, out)


def write_lightmap_exr(path, values: np.ndarray, coverage: np.ndarray | None = None, *,
                       quantity: str = "illuminance", units: str = "lux", uv_set: str = "lightmapUV",
                       prim: str = "", scale: float = 1.0, extra: dict | None = None) -> Path:
    """Write a float32 lightmap EXR atomically; returns the path.

    ``values`` (H, W) in ``units`` (row 0 = top, see the module doc); ``coverage`` (H, W) bool
    marks texels inside a chart, the others are gutter-filled first (``None``: all covered).
    """
    import OpenImageIO as oiio

    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.size == 0:
        raise ValueError(f"lightmap values must be a non-empty (H, W) array, got {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{path}: lightmap values are not all finite")
    if coverage is not None:
        values = fill_gutters(values, coverage)
    h, w = values.shape
    pixels = np.repeat(values.astype(np.float32)[..., None], 3, axis=2)
    target = Path(path)
    spec = oiio.ImageSpec(w, h, 3, oiio.FLOAT)
    spec.channelnames = ("R", "G", "B")
    spec.attribute("compression", "zip")
    spec.attribute("oiio:ColorSpace", "lin_rec709_scene")
    spec.attribute("gonio:quantity", str(quantity))
    spec.attribute("gonio:units", str(units))
    spec.attribute("gonio:scale", float(scale))
    spec.attribute("gonio:uvSet", str(uv_set))
    spec.attribute("gonio:prim", str(prim))
    spec.attribute("DateTime", "1970:01:01 00:00:00")  # OIIO stamps the time: keep bytes reproducible
    for key, value in (extra or {}).items():
        spec.attribute(f"gonio:{key}", value if isinstance(value, (int, float)) else str(value))
    directory = target.parent if str(target.parent) else Path(".")
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".exr", dir=directory)
    except OSError as exc:
        raise WritebackError(f"{target}: cannot write: {exc.strerror or exc}") from None
    os.close(fd)
    try:
        out = oiio.ImageOutput.create(tmp_name)
        if out is None or not out.open(tmp_name, spec):
            raise WritebackError(f"{target}: cannot write EXR: {oiio.geterror()}")
        ok = out.write_image(pixels)
        out.close()
        if not ok:
            raise WritebackError(f"{target}: cannot write EXR: {out.geterror()}")
        os.chmod(tmp_name, 0o644)
        os.replace(tmp_name, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        raise
    return target


def read_lightmap_exr(path) -> tuple[np.ndarray, dict]:
    """Read a lightmap: ``(values (H, W) float64 from channel 0 x gonio:scale, metadata)``."""
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(path))
    if buf.has_error:
        raise OSError(f"{path}: {buf.geterror()}")
    spec = buf.spec()
    pixels = np.asarray(buf.get_pixels(oiio.FLOAT), dtype=np.float64)
    pixels = pixels.reshape(spec.height, spec.width, spec.nchannels)
    meta = {}
    for key in ("quantity", "units", "uvSet", "prim"):
        meta[key] = spec.get_string_attribute(f"gonio:{key}", "")
    meta["scale"] = spec.get_float_attribute("gonio:scale", 1.0)
    return pixels[..., 0] * meta["scale"], meta


def uv_to_texel(uv: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, cols)`` int arrays of the texels holding UVs ``(n, 2)`` (clamped to the map)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    cols = np.clip(np.floor(uv[:, 0] * width).astype(np.int64), 0, width - 1)
    rows = np.clip(height - 1 - np.floor(uv[:, 1] * height).astype(np.int64), 0, height - 1)
    return rows, cols


def sample_lightmap(values: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples ``(n,)`` of ``values`` (H, W) at UVs ``(n, 2)``, clamp-to-edge (as
    UsdUVTexture with ``wrap = clamp``)."""
    values = np.asarray(values, dtype=float)
    h, w = values.shape
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx, fy = x - x0, y - y0
    c0, c1 = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)
    r0, r1 = np.clip(y0, 0, h - 1), np.clip(y0 + 1, 0, h - 1)
    top = values[r0, c0] * (1 - fx) + values[r0, c1] * fx
    bottom = values[r1, c0] * (1 - fx) + values[r1, c1] * fx
    return top * (1 - fy) + bottom * fy
