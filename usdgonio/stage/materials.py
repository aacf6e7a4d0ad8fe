"""Diffuse reflectance of a mesh's faces from its bound materials (BRIEF §4, usd.md §4).

The reflectance the solver uses is the **luminance** of the diffuse albedo, linear Rec. 709
weights ``0.2126 R + 0.7152 G + 0.0722 B`` (dimensionless, in [0, 1)). Per face it comes from,
in order:

1. the material bound for the ``full`` (final render) purpose to the face's materialBind
   GeomSubset, else to the mesh (``UsdShade.MaterialBindingAPI.ComputeBoundMaterial``: direct and
   collection bindings, binding strength, instance proxies); its universal surface shader, if it
   is a ``UsdPreviewSurface``, gives ``inputs:diffuseColor`` followed through connections and
   NodeGraph interfaces (``GetValueProducingAttributes``): a value, or a ``UsdUVTexture`` output
   whose image **mean** is taken (texels linearised from sRGB when ``sourceColorSpace`` is
   ``sRGB``, or ``auto`` on 8-bit images; then ``scale`` and ``bias``). A UsdPreviewSurface
   with nothing authored on diffuseColor has the spec's fallback, 0.18 grey;
2. else the mesh's ``primvars:displayColor`` (its interpolation honoured, averaged per face);
3. else 0.5.

Values >= 1 are clamped to :data:`MAX_REFLECTANCE` and negative ones to 0, with a warning: a
reflectance of 1 or more would make the interreflection series diverge. Warnings are appended
to a caller's list as one line each, naming the prim or material.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ReflectanceResolver", "luminance", "srgb_to_linear", "MAX_REFLECTANCE",
           "DEFAULT_REFLECTANCE", "PREVIEW_SURFACE_FALLBACK", "LUMINANCE_WEIGHTS"]

#: Linear Rec. 709 / sRGB luminance weights.
LUMINANCE_WEIGHTS = np.array([0.2126, 0.7152, 0.0722])
#: Reflectance used when a face has neither a UsdPreviewSurface nor a displayColor.
DEFAULT_REFLECTANCE = 0.5
#: UsdPreviewSurface's own fallback for an unauthored ``diffuseColor`` (0.18 grey).
PREVIEW_SURFACE_FALLBACK = 0.18
#: Largest reflectance handed to the solver; values >= 1 are clamped here with a warning.
MAX_REFLECTANCE = 0.99
#: Textures larger than this many texels are averaged on a resized copy (the mean changes little).
_MAX_TEXELS_AVERAGED = 1 << 22


def luminance(rgb) -> np.ndarray:
    """Luminance of linear RGB ``(..., 3)`` -> ``(...)``."""
    return np.asarray(rgb, dtype=float)[..., :3] @ LUMINANCE_WEIGHTS


def srgb_to_linear(v: np.ndarray) -> np.ndarray:
    """The sRGB transfer function inverted (IEC 61966-2-1), element-wise on values in [0, 1]."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((np.clip(v, 0.04045, None) + 0.055) / 1.055) ** 2.4)


class ReflectanceResolver:
    """Resolves and caches material reflectance over one stage read.

    ``warnings`` is the list one-line warnings are appended to.
    """

    def __init__(self, warnings: list[str] | None = None):
        self.warnings: list[str] = warnings if warnings is not None else []
        self._material_cache: dict[str, float | None] = {}
        self._texture_cache: dict[tuple, float | None] = {}

    # ------------------------------------------------------------------ per face
    def face_reflectance(self, prim, counts: np.ndarray, indices: np.ndarray,
                         time=None) -> tuple[np.ndarray, list[str | None]]:
        """Reflectance per face ``(f,)`` of a Mesh prim (before clamping is reported per prim),
        and the path of the material each face resolved to (``None``: display colour or 0.5)
        as a per-face list of unique strings (``materials[f]``)."""
        from pxr import Usd, UsdShade

        if time is None:
            time = Usd.TimeCode.Default()
        n_faces = len(counts)
        rho = np.full(n_faces, np.nan)
        mat_of_face: list[str | None] = [None] * n_faces
        binding = UsdShade.MaterialBindingAPI(prim)
        base_mat, _ = binding.ComputeBoundMaterial(UsdShade.Tokens.full)
        base = self.material_reflectance(base_mat) if base_mat else None
        need_display = base is None
        if base is not None:
            rho[:] = base
            mat_of_face = [str(base_mat.GetPath())] * n_faces

        for subset in binding.GetMaterialBindSubsets():
            if subset.GetElementTypeAttr().Get() not in (None, "face"):
                continue
            faces = np.asarray(subset.GetIndicesAttr().Get(time) or [], dtype=np.int64)
            bad = (faces < 0) | (faces >= n_faces)
            if bad.any():
                self.warnings.append(f"{subset.GetPath()}: {int(bad.sum())} subset face "
                                     f"index(es) outside 0..{n_faces - 1} ignored")
                faces = faces[~bad]
            mat, _ = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial(
                UsdShade.Tokens.full)
            value = self.material_reflectance(mat) if mat else None
            if value is None:
                rho[faces] = np.nan
                need_display = True
                for f in faces.tolist():
                    mat_of_face[f] = None
            else:
                rho[faces] = value
                path = str(mat.GetPath())
                for f in faces.tolist():
                    mat_of_face[f] = path

        missing = np.isnan(rho)
        if need_display and missing.any():
            display = self.display_reflectance(prim, counts, indices, time)
            rho[missing] = display[missing]
        return self._clamp(prim, rho), mat_of_face

    def _clamp(self, prim, rho: np.ndarray) -> np.ndarray:
        high = rho >= 1.0
        if high.any():
            self.warnings.append(f"{prim.GetPath()}: reflectance {float(rho[high].max()):.4g} on "
                                 f"{int(high.sum())} face(s) is >= 1; clamped to "
                                 f"{MAX_REFLECTANCE}")
            rho[high] = MAX_REFLECTANCE
        low = rho < 0.0
        if low.any():
            self.warnings.append(f"{prim.GetPath()}: negative reflectance on {int(low.sum())} "
                                 f"face(s); clamped to 0")
            rho[low] = 0.0
        bad = ~np.isfinite(rho)
        if bad.any():
            self.warnings.append(f"{prim.GetPath()}: reflectance not finite on {int(bad.sum())} "
                                 f"face(s); {DEFAULT_REFLECTANCE} used")
            rho[bad] = DEFAULT_REFLECTANCE
        return rho

    # ----------------------------------------------------------------- display colour
    def display_reflectance(self, prim, counts: np.ndarray, indices: np.ndarray,
                            time) -> np.ndarray:
        """Per-face luminance of ``primvars:displayColor`` (interpolation honoured), else 0.5."""
        from pxr import UsdGeom

        n_faces = len(counts)
        out = np.full(n_faces, DEFAULT_REFLECTANCE)
        pv = UsdGeom.Gprim(prim).GetDisplayColorPrimvar()
        if not pv or not pv.HasValue():
            return out
        values = pv.ComputeFlattened(time)
        if values is None or len(values) == 0:
            return out
        lum = luminance(np.asarray(values, dtype=float).reshape(-1, 3))
        interp = pv.GetInterpolation()
        if interp == UsdGeom.Tokens.constant or len(lum) == 1:
            out[:] = lum[0]
        elif interp == UsdGeom.Tokens.uniform and len(lum) == n_faces:
            out[:] = lum
        elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(lum) > indices.max(
                initial=-1):
            out[:] = _face_mean(lum[indices], counts)
        elif interp == UsdGeom.Tokens.faceVarying and len(lum) == len(indices):
            out[:] = _face_mean(lum, counts)
        else:
            self.warnings.append(f"{prim.GetPath()}: primvars:displayColor has {len(lum)} values, "
                                 f"not matching its '{interp}' interpolation; their mean used")
            out[:] = float(lum.mean())
        return out

    # ----------------------------------------------------------------- materials
    def material_reflectance(self, material) -> float | None:
        """Luminance of a material's UsdPreviewSurface diffuse albedo, or ``None`` when the
        material has no UsdPreviewSurface surface (the caller falls back to displayColor)."""
        key = str(material.GetPath())
        if key not in self._material_cache:
            self._material_cache[key] = self._resolve_material(material)
        return self._material_cache[key]

    def _resolve_material(self, material) -> float | None:
        from pxr import UsdShade

        shader, _, _ = material.ComputeSurfaceSource()
        if not shader:
            self.warnings.append(f"{material.GetPath()}: no universal surface shader (MaterialX or "
                                 f"MDL only?); displayColor or {DEFAULT_REFLECTANCE} used")
            return None
        if shader.GetShaderId() != "UsdPreviewSurface":
            self.warnings.append(f"{material.GetPath()}: surface shader {shader.GetPath()} is "
                                 f"{shader.GetShaderId()!r}, not UsdPreviewSurface; displayColor or "
                                 f"{DEFAULT_REFLECTANCE} used")
            return None
        diffuse = shader.GetInput("diffuseColor")
        if not diffuse:
            return PREVIEW_SURFACE_FALLBACK
        sources = diffuse.GetValueProducingAttributes()
        if not sources:
            return PREVIEW_SURFACE_FALLBACK
        attr = sources[0]
        name, kind = UsdShade.Utils.GetBaseNameAndType(attr.GetName())
        if kind == UsdShade.AttributeType.Output:
            return self._from_output(material, UsdShade.Shader(attr.GetPrim()), name)
        value = attr.Get()
        if value is None:
            return PREVIEW_SURFACE_FALLBACK
        return float(luminance(np.asarray(value, dtype=float).reshape(-1)[:3]))

    def _from_output(self, material, node, output: str) -> float | None:
        node_id = node.GetShaderId() if node else None
        if node_id != "UsdUVTexture":
            self.warnings.append(f"{material.GetPath()}: diffuseColor comes from "
                                 f"{node.GetPath() if node else '?'} ({node_id!r}), which is not "
                                 f"read; displayColor or {DEFAULT_REFLECTANCE} used")
            return None
        return self._texture_reflectance(material, node, output)

    def _texture_reflectance(self, material, tex, output: str) -> float | None:
        file_input = tex.GetInput("file")
        asset = file_input.Get() if file_input else None
        resolved = asset.resolvedPath if asset is not None else ""
        scale = _input_value(tex, "scale", (1.0, 1.0, 1.0, 1.0))
        bias = _input_value(tex, "bias", (0.0, 0.0, 0.0, 0.0))
        space = str(_input_value(tex, "sourceColorSpace", "auto"))
        fallback = _input_value(tex, "fallback", None)
        if not resolved:
            shown = asset.path if asset is not None else "(none)"
            return self._texture_fallback(material, tex, fallback, scale, bias, output,
                                          f"texture file {shown!r} does not resolve")
        key = (resolved, space)
        if key not in self._texture_cache:
            try:
                self._texture_cache[key] = _texture_mean_rgba(resolved, space)
            except (OSError, ValueError, RuntimeError) as exc:
                self._texture_cache[key] = None
                self.warnings.append(f"{material.GetPath()}: cannot read texture {resolved}: {exc}")
        mean = self._texture_cache[key]
        if mean is None:
            return self._texture_fallback(material, tex, fallback, scale, bias, output,
                                          "texture unreadable")
        return _channel_value(mean * np.asarray(scale, float) + np.asarray(bias, float), output)

    def _texture_fallback(self, material, tex, fallback, scale, bias, output, why) -> float | None:
        if fallback is not None:
            self.warnings.append(f"{material.GetPath()}: {why}; {tex.GetPath()}.inputs:fallback used")
            return _channel_value(np.asarray(fallback, float), output)
        self.warnings.append(f"{material.GetPath()}: {why}; displayColor or "
                             f"{DEFAULT_REFLECTANCE} used")
        return None


def _input_value(shader, name: str, default):
    inp = shader.GetInput(name)
    if not inp:
        return default
    attrs = inp.GetValueProducingAttributes()
    value = attrs[0].Get() if attrs else inp.Get()
    return default if value is None else value


def _channel_value(rgba: np.ndarray, output: str) -> float:
    rgba = np.asarray(rgba, dtype=float).reshape(-1)
    channel = {"r": 0, "g": 1, "b": 2, "a": 3}.get(output)
    if channel is not None:
        return float(rgba[min(channel, len(rgba) - 1)])
    return float(luminance(rgba[:3]))


def _face_mean(values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Mean of per-corner ``values`` over each face (faces with no corners get 0.5)."""
    counts = np.asarray(counts, dtype=np.int64)
    out = np.full(len(counts), DEFAULT_REFLECTANCE)
    ok = counts > 0
    if ok.any():
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        sums = np.add.reduceat(values, starts[ok]) if len(values) else np.zeros(ok.sum())
        out[ok] = sums / counts[ok]
    return out


def _texture_mean_rgba(path: str, space: str) -> np.ndarray:
    """Mean linear RGBA of an image file (greyscale replicated, missing alpha = 1)."""
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(path)
    if buf.has_error:
        raise OSError(buf.geterror())
    spec = buf.spec()
    eight_bit = spec.format.basetype == oiio.UINT8
    if spec.width * spec.height > _MAX_TEXELS_AVERAGED:
        factor = (spec.width * spec.height / _MAX_TEXELS_AVERAGED) ** 0.5
        roi = oiio.ROI(0, max(1, int(spec.width / factor)), 0, max(1, int(spec.height / factor)),
                       0, 1, 0, spec.nchannels)
        buf = oiio.ImageBufAlgo.resize(buf, roi=roi)
    pixels = np.asarray(buf.get_pixels(oiio.FLOAT), dtype=np.float64)
    if pixels.size == 0:
        raise ValueError("empty image")
    pixels = pixels.reshape(-1, spec.nchannels)
    n = spec.nchannels
    if n == 1:
        rgb, alpha = np.repeat(pixels, 3, axis=1), np.ones(len(pixels))
    elif n == 2:
        rgb, alpha = np.repeat(pixels[:, :1], 3, axis=1), pixels[:, 1]
    else:
        rgb = pixels[:, :3]
        alpha = pixels[:, 3] if n >= 4 else np.ones(len(pixels))
    if space.lower() == "srgb" or (space == "auto" and eight_bit):
        rgb = srgb_to_linear(np.clip(rgb, 0.0, 1.0))
    return np.concatenate([rgb.mean(axis=0), [alpha.mean()]])
