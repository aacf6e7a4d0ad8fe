"""Lightmap images: gutter fill, EXR write/read (OpenImageIO, imported on first use: a sensors-only
solve does not load it) and bilinear lookup.

Convention (usd.md §5.2, §6): an image ``(H, W)`` is indexed ``[row, col]`` with row 0 at the
top; UV ``(0, 0)`` is the image's lower-left corner, so texel column ``floor(u W)`` and row
``H - 1 - floor(v H)``; texel centres are at ``u = (col + 0.5)/W``, ``v = 1 - (row + 0.5)/H``.

Files are float32 EXR, zip-compressed, channels ``R, G, B, A``: R = G = B = the quantity (lux for
illuminance), A = 1 on texels that carry a computed value and 0 on gutter texels filled by
push-pull. Metadata: ``gonio:quantity``, ``gonio:units``, ``gonio:uvSet``, ``gonio:prim`` and any
other ``gonio:*`` string/float/int attributes given. Writes are atomic (temporary file in the same
directory, then ``os.replace``: :mod:`radiosity.atomic`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .atomic import atomic_path

__all__ = ["fill_gutters", "write_lightmap", "read_lightmap", "sample_lightmap", "Lightmap",
           "uv_to_texel", "texel_centre_uv"]

_FIXED_DATETIME = "1970:01:01 00:00:00"  # OIIO stamps DateTime; fix it so files are reproducible


def fill_gutters(image: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill texels where ``valid`` is False by OpenImageIO push-pull; valid texels are unchanged.

    ``image`` (H, W) float, ``valid`` (H, W) bool. Returns float32 (H, W). An image with no
    valid texel is returned as zeros.
    """
    import OpenImageIO as oiio
    from OpenImageIO import ImageBuf
    from OpenImageIO import ImageBufAlgo as IBA

    img = np.asarray(image, dtype=np.float32)
    mask = np.asarray(valid, dtype=bool)
    if img.ndim != 2 or mask.shape != img.shape:
        raise ValueError(f"image {img.shape} and mask {mask.shape} must be the same 2-D shape")
    if img.size == 0 or not mask.any():
        return np.zeros_like(img)
    if mask.all():
        return img.copy()
    a = mask.astype(np.float32)
    buf = ImageBuf(np.ascontiguousarray(np.dstack([img * a, a])))  # premultiplied by alpha
    buf.specmod().channelnames = ["Y", "A"]
    buf.specmod().alpha_channel = 1
    filled = IBA.fillholes_pushpull(buf)
    if filled.has_error:  # pragma: no cover - OIIO failure
        raise RuntimeError(f"OpenImageIO push-pull failed: {filled.geterror()}")
    out = filled.get_pixels(oiio.FLOAT)[..., 0].astype(np.float32)
    out[mask] = img[mask]  # exact (push-pull leaves alpha = 1 texels unchanged; be certain)
    return out


def write_lightmap(path: str | os.PathLike, image: np.ndarray, valid: np.ndarray | None = None, *,
                   quantity: str = "illuminance", units: str = "lux", uv_set: str = "lightmapUV",
                   prim: str = "", metadata: dict | None = None, fill: bool = True) -> Path:
    """Write a lightmap as float32 zip EXR, atomically; returns the path.

    ``valid`` (H, W) bool marks computed texels (default: all). With ``fill`` the others are
    filled by :func:`fill_gutters` first. ``metadata`` adds attributes (keys without a ``:``
    get the ``gonio:`` prefix).
    """
    import OpenImageIO as oiio
    path = Path(path)
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2 or img.shape[0] < 1 or img.shape[1] < 1:
        raise ValueError(f"{path}: a lightmap must be a non-empty 2-D image, got shape {img.shape}")
    mask = np.ones(img.shape, bool) if valid is None else np.asarray(valid, dtype=bool)
    if not np.all(np.isfinite(img[mask])):
        raise ValueError(f"{path}: lightmap values are not finite")
    data = fill_gutters(img, mask) if fill else np.where(mask, img, 0).astype(np.float32)
    h, w = img.shape
    spec = oiio.ImageSpec(w, h, 4, oiio.FLOAT)
    spec.channelnames = ("R", "G", "B", "A")
    spec.alpha_channel = 3
    spec.attribute("compression", "zip")
    spec.attribute("oiio:ColorSpace", "lin_rec709_scene")
    spec.attribute("DateTime", _FIXED_DATETIME)
    attrs = {"gonio:quantity": quantity, "gonio:units": units, "gonio:uvSet": uv_set,
             "gonio:prim": prim}
    for k, v in (metadata or {}).items():
        attrs[k if ":" in k else f"gonio:{k}"] = v
    for k, v in attrs.items():
        if isinstance(v, (bool, np.bool_)):
            v = int(v)
        if isinstance(v, (int, np.integer)):
            spec.attribute(k, int(v))
        elif isinstance(v, (float, np.floating)):
            spec.attribute(k, float(v))
        else:
            spec.attribute(k, str(v))
    px = np.ascontiguousarray(np.dstack([data, data, data, mask.astype(np.float32)]))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise OSError(f"{path}: cannot write EXR: {oiio.geterror()}")
        ok = out.write_image(px)
        out.close()
        if not ok:
            raise OSError(f"{path}: cannot write EXR: {out.geterror()}")
    return path


@dataclass
class Lightmap:
    """A lightmap read back: ``image (H, W)`` float32 (the R channel), ``valid (H, W)`` bool."""

    image: np.ndarray
    valid: np.ndarray
    metadata: dict = field(default_factory=dict)


def read_lightmap(path: str | os.PathLike) -> Lightmap:
    """Read an EXR written by :func:`write_lightmap` (or any image: channel 0 is the value)."""
    import OpenImageIO as oiio
    path = Path(path)
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise OSError(f"{path}: cannot read image: {oiio.geterror()}")
    try:
        spec = inp.spec()
        px = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
    finally:
        inp.close()
    px = np.asarray(px, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    meta = {p.name: p.value for p in spec.extra_attribs if p.name.startswith("gonio:")}
    valid = px[..., 3] > 0.5 if spec.nchannels >= 4 else np.ones(px.shape[:2], bool)
    return Lightmap(px[..., 0].copy(), valid, meta)


def uv_to_texel(uv: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the texels containing UVs ``(k, 2)`` (clamped to the image)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    col = np.clip(np.floor(uv[:, 0] * width), 0, width - 1).astype(np.int64)
    row = np.clip(height - 1 - np.floor(uv[:, 1] * height), 0, height - 1).astype(np.int64)
    return row, col


def texel_centre_uv(rows: np.ndarray, cols: np.ndarray, width: int, height: int) -> np.ndarray:
    """UVs ``(k, 2)`` of texel centres."""
    return np.column_stack([(np.asarray(cols) + 0.5) / width, 1.0 - (np.asarray(rows) + 0.5) / height])


def sample_lightmap(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``image (H, W)`` at UVs ``(k, 2)`` (lower-left origin, clamp to edge)."""
    img = np.asarray(image, dtype=np.float64)
    h, w = img.shape
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    xa, xb = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)
    ya, yb = np.clip(y0, 0, h - 1), np.clip(y0 + 1, 0, h - 1)
    return ((1 - fx) * (1 - fy) * img[ya, xa] + fx * (1 - fy) * img[ya, xb]
            + (1 - fx) * fy * img[yb, xa] + fx * fy * img[yb, xb])
