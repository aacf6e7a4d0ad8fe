"""``usdgonio preview``: a false-colour picture of a solved stage, with a legend in lux.

No Hydra ships with the usd-core wheel (usd.md §7), so the picture is ray cast with Embree
(:meth:`radiosity.visibility.Occluders.intersect`, ``full=True``) through every renderable mesh of
the composed baked stage (metres, Z-up, :func:`usdgonio.stage.read_scene`):

* **what is shown**: the illuminance E [lux] at each visible surface point, read exactly as a DCC
  would: the mesh's ``gonio:lightmap:file`` EXR sampled bilinearly (clamp) at the hit's UV,
  interpolated from the ``primvars:<gonio:lightmap:uvSet>`` corner values with the hit's
  barycentrics. Meshes without a lightmap use ``primvars:illuminance`` (vertex, barycentric), and
  PointInstancer copies their instance's value. Surfaces with no data are drawn grey.
* **camera**: ``camera`` (a ``UsdGeomCamera`` prim path), else the stage's first camera, else an
  automatic view from above a corner of the scene's bounds toward its centre. Single-sided faces
  seen from behind are culled (the ray continues), so an automatic outside view looks into a
  room through its walls, as a DCC with back-face culling shows it.
* **colour**: matplotlib's ``inferno`` map, linear (or log) from 0 (or the smallest positive
  value) to ``max_lux`` (default: the 99th percentile of the visible values), with a colour bar in
  lux; mesh outlines are darkened so the geometry stays readable.

The PNG is written atomically (temporary file in the same directory, then ``os.replace``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from radiosity.atomic import atomic_path

from .errors import UsdGonioError

__all__ = ["PreviewError", "render_preview", "SurfaceValues", "surface_values", "camera_rays",
           "auto_camera"]

#: Back-face culled hits skipped per ray before giving up.
MAX_CULLED = 4


class PreviewError(UsdGonioError):
    """A stage that cannot be previewed (no mesh, an unknown camera...)."""


class SurfaceValues:
    """Illuminance [lux] on the meshes of a (baked) stage, as a DCC would read it back.

    ``records`` are the stage's :class:`~usdgonio.stage.MeshRecord` (engine frame). For each one,
    :meth:`at` returns E at points given by a triangle index and barycentrics ``(u, v)`` (point
    ``(1-u-v) p0 + u p1 + v p2`` of the triangle's vertices in ``record.triangles`` order).
    """

    def __init__(self, stage, records):
        self.records = records
        self._maps: list = [self._read(stage, rec) for rec in records]

    @staticmethod
    def _read(stage, rec):
        from pxr import UsdGeom

        from .stage import read_lightmap_exr

        if not rec.writable:
            prim = stage.GetPrimAtPath(rec.instancer_path)
            pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("illuminance") if prim else None
            vals = pv.Get() if pv and pv.HasValue() else None
            if vals is not None and rec.instance_index < len(vals):
                return ("constant", float(vals[rec.instance_index]))
            return None
        prim = stage.GetPrimAtPath(rec.path)
        attr = prim.GetAttribute("gonio:lightmap:file")
        asset = attr.Get() if attr and attr.HasValue() else None
        uv_attr = prim.GetAttribute("gonio:lightmap:uvSet")
        uv_set = uv_attr.Get() if uv_attr and uv_attr.HasValue() else "lightmapUV"
        pvapi = UsdGeom.PrimvarsAPI(prim)
        if asset is not None and asset.resolvedPath:
            uv_pv = pvapi.GetPrimvar(str(uv_set))
            if uv_pv and uv_pv.HasValue():
                uv = np.asarray(uv_pv.ComputeFlattened(), float).reshape(-1, 2)
                if len(uv) == rec.n_corners:
                    image, _ = read_lightmap_exr(asset.resolvedPath)
                    return ("lightmap", image, uv)
        ill = pvapi.GetPrimvar("illuminance")
        vals = ill.Get() if ill and ill.HasValue() else None
        if vals is not None and len(vals) == len(rec.points):
            return ("vertex", np.asarray(vals, float))
        return None

    def has_data(self, mesh: int) -> bool:
        return self._maps[mesh] is not None

    def at(self, mesh: int, triangle: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """E [lux] on mesh ``mesh`` at triangles ``triangle`` (k,) and barycentrics ``u, v``;
        NaN where the mesh carries no data."""
        from .stage import sample_lightmap

        data = self._maps[mesh]
        k = len(triangle)
        if data is None:
            return np.full(k, np.nan)
        if data[0] == "constant":
            return np.full(k, data[1])
        rec = self.records[mesh]
        w = np.stack([1.0 - u - v, u, v], axis=1)
        if data[0] == "vertex":
            return np.einsum("kj,kj->k", data[1][rec.triangles[triangle]], w)
        _, image, uv = data
        corner_uv = uv[rec.corner_of_triangle[triangle]]  # (k, 3, 2)
        return sample_lightmap(image, np.einsum("kj,kjc->kc", w, corner_uv))


def surface_values(stage):
    """``(SceneGeometry, SurfaceValues)`` of a stage (a path or a ``Usd.Stage``)."""
    from pxr import Usd

    from .stage import open_stage, read_scene

    if not isinstance(stage, Usd.Stage):
        stage = open_stage(stage)
    geometry = read_scene(stage)
    return geometry, SurfaceValues(stage, geometry.meshes)


# -------------------------------------------------------------------------------- camera
def auto_camera(lo: np.ndarray, hi: np.ndarray, width: int, height: int):
    """``(eye, forward, up, tan_half_h, tan_half_v)`` of a view from above a corner of the bounds
    (engine frame) toward their centre, 70 degrees wide."""
    centre = 0.5 * (lo + hi)
    size = np.maximum(hi - lo, 1e-6)
    radius = 0.5 * float(np.linalg.norm(size))
    direction = np.array([0.85, -1.0, 0.9])
    direction /= np.linalg.norm(direction)
    eye = centre + 1.9 * radius * direction
    forward = centre - eye
    forward /= np.linalg.norm(forward)
    t = math.tan(math.radians(35.0))
    return eye, forward, np.array([0.0, 0.0, 1.0]), t, t * height / width


def _stage_camera(stage, path: str | None, s2e: np.ndarray):
    from pxr import Usd, UsdGeom

    prim = None
    if path is not None:
        prim = stage.GetPrimAtPath(path)
        if not prim or not prim.IsA(UsdGeom.Camera):
            raise PreviewError(f"{path}: no camera prim of that path in the stage")
    else:
        for p in Usd.PrimRange.Stage(stage):
            if p.IsA(UsdGeom.Camera):
                prim = p
                break
    if prim is None:
        return None
    cam = UsdGeom.Camera(prim)
    l2e = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()),
                   float) @ s2e
    eye = l2e[3, :3]
    lin = l2e[:3, :3]
    forward = np.array([0.0, 0.0, -1.0]) @ lin
    up = np.array([0.0, 1.0, 0.0]) @ lin
    forward /= np.linalg.norm(forward)
    up -= forward * float(up @ forward)
    up /= np.linalg.norm(up)
    focal = float(cam.GetFocalLengthAttr().Get())
    hap = float(cam.GetHorizontalApertureAttr().Get())
    vap = float(cam.GetVerticalApertureAttr().Get())
    if focal <= 0 or hap <= 0 or vap <= 0:
        raise PreviewError(f"{prim.GetPath()}: camera focal length and apertures must be > 0")
    return str(prim.GetPath()), eye, forward, up, 0.5 * hap / focal, 0.5 * vap / focal


def camera_rays(eye, forward, up, tan_h: float, tan_v: float, width: int, height: int):
    """``(origins (H*W, 3), unit directions (H*W, 3))`` of a pinhole camera, row 0 at the top."""
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    x = ((np.arange(width) + 0.5) / width * 2.0 - 1.0) * tan_h
    y = (1.0 - (np.arange(height) + 0.5) / height * 2.0) * tan_v
    X, Y = np.meshgrid(x, y)
    d = forward + X.reshape(-1, 1) * right + Y.reshape(-1, 1) * true_up
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(np.asarray(eye, float), d.shape).copy(), d


# -------------------------------------------------------------------------------- render
def _trace(occluders, normals, double_sided, origins, dirs):
    """Closest front-facing (or double-sided) hit per ray: ``(primitive, u, v, t)``."""
    k = len(origins)
    prim = np.full(k, -1, np.int64)
    bu, bv = np.zeros(k), np.zeros(k)
    todo = np.arange(k)
    org = origins.copy()
    for _ in range(MAX_CULLED + 1):
        if not len(todo):
            break
        hit = occluders.intersect(org[todo], dirs[todo], full=True)
        ok = hit.primitive >= 0
        p = np.where(ok, hit.primitive, 0)
        facing = np.einsum("ij,ij->i", normals[p], dirs[todo]) < 0
        keep = ok & (facing | double_sided[p])
        idx = todo[keep]
        prim[idx], bu[idx], bv[idx] = hit.primitive[keep], hit.u[keep], hit.v[keep]
        again = ok & ~keep
        # continue culled rays from just past the hit
        step = hit.t[again] + 4.0 * occluders.epsilon
        org[todo[again]] = org[todo[again]] + step[:, None] * dirs[todo[again]]
        todo = todo[again]
    return prim, bu, bv


def render_preview(stage_path, out_png, *, camera: str | None = None, width: int = 640,
                   height: int | None = None, scale: str = "linear",
                   max_lux: float | None = None) -> dict:
    """Ray-cast ``stage_path`` (a solved stage) into a false-colour PNG with a lux colour bar.

    Returns ``{"width", "height", "camera", "lux_min", "lux_max", "values"}`` (``values`` =
    the (H, W) lux image, NaN where nothing or no data was hit).
    """
    from radiosity.visibility import Occluders

    from .fileio import check_output_path
    from .stage import open_stage, read_scene

    out_png = Path(out_png)
    check_output_path(out_png)
    if out_png.suffix.lower() != ".png":
        raise PreviewError(f"{out_png}: the preview is a PNG (name it .png)")
    if scale not in ("linear", "log"):
        raise PreviewError(f"unknown scale {scale!r}; choose linear or log")
    stage = open_stage(stage_path)
    geometry = read_scene(stage)
    values = SurfaceValues(stage, geometry.meshes)
    scene = geometry.to_scene()
    cat = scene.concatenated()
    occluders = Occluders(cat.points, cat.triangles)
    normals = np.concatenate([m.normals for m in scene]) if len(scene) else np.zeros((0, 3))

    cam = _stage_camera(stage, camera, geometry.stage_to_engine)
    if cam is not None:
        name, eye, forward, up, tan_h, tan_v = cam
        if height is None:
            height = max(16, int(round(width * tan_v / tan_h)))
        else:
            tan_v = tan_h * height / width
    else:
        height = height or max(16, int(round(width * 0.75)))
        lo, hi = geometry.bounds()
        name = "automatic"
        eye, forward, up, tan_h, tan_v = auto_camera(lo, hi, width, height)
    origins, dirs = camera_rays(eye, forward, up, tan_h, tan_v, width, height)
    prim, bu, bv = _trace(occluders, normals, cat.double_sided, origins, dirs)

    lux = np.full(len(prim), np.nan)
    mesh_of = np.full(len(prim), -1, np.int64)
    hit = prim >= 0
    mesh_of[hit] = cat.mesh_of_triangle[prim[hit]]
    for i in np.unique(mesh_of[hit]):
        sel = np.flatnonzero(mesh_of == i)
        local = prim[sel] - cat.triangle_offsets[i]
        lux[sel] = values.at(int(i), local, bu[sel], bv[sel])
    lux = lux.reshape(height, width)
    mesh_img = mesh_of.reshape(height, width)
    seen = lux[np.isfinite(lux)]
    lo_v = float(seen.min()) if seen.size else 0.0
    hi_v = float(seen.max()) if seen.size else 0.0
    top = float(max_lux) if max_lux is not None else (float(np.percentile(seen, 99))
                                                     if seen.size else 1.0)
    top = top if top > 0 else 1.0
    _draw(out_png, lux, mesh_img, top, scale, stage_path, name)
    return {"width": width, "height": height, "camera": name, "lux_min": lo_v, "lux_max": hi_v,
            "values": lux}


def _draw(out_png: Path, lux: np.ndarray, mesh_img: np.ndarray, top: float, scale: str,
          title_path, camera_name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colors

    h, w = lux.shape
    cmap = plt.get_cmap("inferno")
    if scale == "log":
        pos = lux[np.isfinite(lux) & (lux > 0)]
        bottom = max(float(pos.min()) if pos.size else top * 1e-3, top * 1e-4)
        norm = colors.LogNorm(vmin=min(bottom, top * 0.999), vmax=top)
        shown = np.where(np.isfinite(lux), np.maximum(lux, bottom), np.nan)
    else:
        norm = colors.Normalize(vmin=0.0, vmax=top)
        shown = lux
    rgb = cmap(norm(np.nan_to_num(shown, nan=0.0)))[..., :3]
    nodata = (mesh_img >= 0) & ~np.isfinite(lux)
    rgb[nodata] = 0.55
    rgb[mesh_img < 0] = 0.12
    edge = np.zeros((h, w), bool)  # outlines where the visible mesh changes
    edge[:, 1:] |= mesh_img[:, 1:] != mesh_img[:, :-1]
    edge[1:, :] |= mesh_img[1:, :] != mesh_img[:-1, :]
    rgb[edge] *= 0.35

    dpi = 100
    fig = plt.figure(figsize=(w / dpi + 1.3, h / dpi + 0.4), dpi=dpi)
    ax = fig.add_axes([0.0, 0.0, w / (w + 130), 1.0 - 40 / (h + 40)])
    ax.imshow(rgb, interpolation="nearest")
    ax.set_axis_off()
    cax = fig.add_axes([w / (w + 130) + 0.02, 0.08, 0.025, 0.8])
    bar = fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), cax=cax)
    bar.set_label("illuminance E [lux]")
    fig.text(0.01, 1.0 - 30 / (h + 40), f"{Path(str(title_path)).name}  (camera: {camera_name})",
             fontsize=9)
    try:
        with atomic_path(out_png) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png", metadata={"Software": "usdgonio preview"})
    finally:
        plt.close(fig)
