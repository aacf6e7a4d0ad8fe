"""Diffuse reflectance of a mesh's faces from its bound materials (BRIEF §4, usd.md §4).

The reflectance the solver uses is the **luminance** of the diffuse albedo, linear Rec. 709
weights ``0.2126 R + 0.7152 G + 0.0722 B`` (dimensionless, in [0, 1)). Per face it comes from,
in order:

1. the material bound for the ``full`` (final render) purpose to the face's materialBind
   GeomSubset, else to the mesh (``UsdShade.MaterialBindingAPI.ComputeBoundMaterial``: direct and
   collection bindings, binding strength, instance proxies). Its surface shader is looked up for
   the ``mtlx`` render context first, then the universal one, and read when it is one of
   :data:`SURFACES`: ``UsdPreviewSurface`` (``diffuseColor``; unauthored: the spec's 0.18 grey),
   MaterialX ``ND_open_pbr_surface_surfaceshader`` (``base_color x base_weight``),
   ``ND_standard_surface_surfaceshader`` (``base_color x base``), ``ND_UsdPreviewSurface_*`` and
   ``ND_gltf_pbr_surfaceshader`` (``base_color``), each input with the node's own default.
   Inputs are followed through connections and NodeGraph interfaces
   (``GetValueProducingAttributes``) to a value or a texture node — ``UsdUVTexture`` or MaterialX
   ``ND_image_*`` / ``ND_tiledimage_*`` — whose image **mean** is taken, read with OpenImageIO
   once per file (cached across reads; keyed by path, size and modification time): texels decoded
   from sRGB when the colour space says so (UsdUVTexture ``sourceColorSpace`` ``sRGB``, or
   ``auto`` on an 8-bit image; MaterialX: the ``colorSpace`` of ``inputs:file`` naming sRGB, or
   unset on an 8-bit image), then UsdUVTexture ``scale`` and ``bias`` applied; a ``<UDIM>`` path
   averages its existing tiles; a texture that does not resolve uses its ``fallback`` input when
   authored;
2. else the mesh's ``primvars:displayColor`` (its interpolation honoured, averaged per face);
3. else the default reflectance (0.5, or the caller's ``default_reflectance``:
   ``usdgonio solve --default-reflectance R``).

A material that is bound but cannot be read — a shader of another kind, a look usd-core cannot
open (a ``.mtlx`` file referenced into USD: the wheel has no MaterialX file format), a node
between the surface and its texture that is not a texture — falls back to 2./3.; all such meshes
are listed in **one** warning (:meth:`ReflectanceResolver.finish`) saying how many fell back, why
and to what. :meth:`ReflectanceResolver.summary` gives each material's reflectance and where it
came from; :meth:`ReflectanceResolver.emitters` the meshes whose material emits light
(``emissiveColor``, ``emission_color x emission_luminance`` ...), which the solver does not treat
as light sources yet.

Values >= 1 are clamped to :data:`MAX_REFLECTANCE` and negative ones to 0, with a warning: a
reflectance of 1 or more would make the interreflection series diverge. Warnings are appended
to a caller's list as one line each, naming the prim or material.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["ReflectanceResolver", "luminance", "srgb_to_linear", "texture_mean_rgba",
           "MAX_REFLECTANCE", "DEFAULT_REFLECTANCE", "PREVIEW_SURFACE_FALLBACK",
           "LUMINANCE_WEIGHTS", "SURFACES"]

#: Linear Rec. 709 / sRGB luminance weights.
LUMINANCE_WEIGHTS = np.array([0.2126, 0.7152, 0.0722])
#: Reflectance used when a face has neither a readable material nor a displayColor.
DEFAULT_REFLECTANCE = 0.5
#: UsdPreviewSurface's own fallback for an unauthored ``diffuseColor`` (0.18 grey).
PREVIEW_SURFACE_FALLBACK = 0.18
#: Largest reflectance handed to the solver; values >= 1 are clamped here with a warning.
MAX_REFLECTANCE = 0.99
#: Float textures larger than this many texels are averaged on a resized copy (8-bit ones are
#: averaged exactly through a histogram).
_MAX_TEXELS_AVERAGED = 1 << 22
_MAX_LISTED = 5


@dataclass(frozen=True)
class _Surface:
    """How a surface shader's diffuse albedo and emission are read (input names, defaults)."""

    color: str
    color_default: tuple
    weight: str | None = None
    weight_default: float = 1.0
    emission: str | None = None
    emission_default: tuple = (0.0, 0.0, 0.0)
    emission_weight: str | None = None
    emission_weight_default: float = 1.0


_GREY18, _GREY8, _ONE, _ZERO = (0.18,) * 3, (0.8,) * 3, (1.0,) * 3, (0.0,) * 3
_PREVIEW = _Surface("diffuseColor", _GREY18, emission="emissiveColor")
#: Surface shaders read, by shader id (defaults: the nodes' own, MaterialX 1.39 / USD spec).
SURFACES: dict[str, _Surface] = {
    "UsdPreviewSurface": _PREVIEW,
    "ND_UsdPreviewSurface_surfaceshader": _PREVIEW,
    "ND_open_pbr_surface_surfaceshader": _Surface("base_color", _GREY8, "base_weight", 1.0,
                                                  "emission_color", _ONE, "emission_luminance",
                                                  0.0),
    "ND_standard_surface_surfaceshader": _Surface("base_color", _GREY8, "base", 1.0,
                                                  "emission_color", _ONE, "emission", 0.0),
    "ND_gltf_pbr_surfaceshader": _Surface("base_color", _ONE, None, 1.0, "emissive", _ZERO,
                                          "emissive_strength", 1.0),
}


def luminance(rgb) -> np.ndarray:
    """Luminance of linear RGB ``(..., 3)`` -> ``(...)``."""
    return np.asarray(rgb, dtype=float)[..., :3] @ LUMINANCE_WEIGHTS


def srgb_to_linear(v: np.ndarray) -> np.ndarray:
    """The sRGB transfer function inverted (IEC 61966-2-1), element-wise on values in [0, 1]."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((np.clip(v, 0.04045, None) + 0.055) / 1.055) ** 2.4)


class _Unreadable(Exception):
    """A material input that leads to something this module does not read (message: why)."""


class ReflectanceResolver:
    """Resolves and caches material reflectance over one stage read.

    ``warnings`` is the list one-line warnings are appended to; ``default_reflectance`` the
    value of faces with neither a readable material nor a displayColor (default 0.5).
    """

    def __init__(self, warnings: list[str] | None = None,
                 default_reflectance: float | None = None):
        self.warnings: list[str] = warnings if warnings is not None else []
        self.default = DEFAULT_REFLECTANCE if default_reflectance is None else \
            float(default_reflectance)
        self._material_cache: dict[str, float | None] = {}
        self._info: dict[str, dict] = {}            # material -> reflectance, source
        self._fallbacks: dict[str, list[str]] = {}  # why -> meshes that fell back
        self._fell_to: dict[str, str] = {}          # mesh -> what it fell back to
        self._emissive: dict[str, str] = {}         # material -> emission description
        self._emitting: list[tuple[str, str]] = []  # (mesh, material)
        self._emitting_whole: set[str] = set()      # meshes whose whole surface emits
        self._emission_y: dict[str, float] = {}     # material -> luminance of its emission
        self._time = None

    # ------------------------------------------------------------------ per face
    def face_reflectance(self, prim, counts: np.ndarray, indices: np.ndarray,
                         time=None) -> tuple[np.ndarray, list[str | None]]:
        """Reflectance per face ``(f,)`` of a Mesh prim (clamped, reported per prim), and the
        path of the material each face resolved to (``None``: display colour or the default)."""
        from pxr import Usd, UsdShade

        if time is None:
            time = Usd.TimeCode.Default()
        self._time = time
        n_faces = len(counts)
        rho = np.full(n_faces, np.nan)
        mat_of_face: list[str | None] = [None] * n_faces
        unreadable: list[str] = []
        binding = UsdShade.MaterialBindingAPI(prim)
        base_mat, _ = binding.ComputeBoundMaterial(UsdShade.Tokens.full)
        groups = [(base_mat, None)]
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
            groups.append((mat, faces))
        for (mat, faces), holder in zip(groups, [prim] + [s.GetPrim() for s in
                                                          binding.GetMaterialBindSubsets()]):
            sel = slice(None) if faces is None else faces
            value = self.material_reflectance(mat) if mat else None
            rho[sel] = np.nan if value is None else value
            path = str(mat.GetPath()) if mat and value is not None else None
            for f in (range(n_faces) if faces is None else faces.tolist()):
                mat_of_face[f] = path
            if faces is not None and not len(faces):
                continue
            if mat and value is None:
                unreadable.append(str(mat.GetPath()))
            elif not mat:
                missing = self._missing_material(holder)
                if missing is not None:
                    unreadable.append(missing)
            if mat and str(mat.GetPath()) in self._emissive and (faces is None or len(faces)):
                self._emitting.append((str(prim.GetPath()), str(mat.GetPath())))
                if faces is None:
                    self._emitting_whole.add(str(prim.GetPath()))

        missing = np.isnan(rho)
        if missing.any():
            display, source = self.display_reflectance(prim, counts, indices, time)
            rho[missing] = display[missing]
            for mat in dict.fromkeys(unreadable):
                self._fallbacks.setdefault(self._info[mat]["source"], []).append(
                    str(prim.GetPath()))
                self._fell_to[str(prim.GetPath())] = source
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
                                 f"face(s); {self.default} used")
            rho[bad] = self.default
        return rho

    # ----------------------------------------------------------------- display colour
    def display_reflectance(self, prim, counts: np.ndarray, indices: np.ndarray,
                            time) -> tuple[np.ndarray, str]:
        """Per-face luminance of ``primvars:displayColor`` (interpolation honoured), else the
        default reflectance; and which of the two (``"displayColor"`` or ``"reflectance R"``)."""
        from pxr import UsdGeom

        n_faces = len(counts)
        out = np.full(n_faces, self.default)
        fallback = f"reflectance {self.default:g}"
        pv = UsdGeom.Gprim(prim).GetDisplayColorPrimvar()
        if not pv or not pv.HasValue():
            return out, fallback
        values = pv.ComputeFlattened(time)
        if values is None or len(values) == 0:
            return out, fallback
        lum = luminance(np.asarray(values, dtype=float).reshape(-1, 3))
        interp = pv.GetInterpolation()
        if interp == UsdGeom.Tokens.constant or len(lum) == 1:
            out[:] = lum[0]
        elif interp == UsdGeom.Tokens.uniform and len(lum) == n_faces:
            out[:] = lum
        elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(lum) > indices.max(
                initial=-1):
            out[:] = _face_mean(lum[indices], counts, self.default)
        elif interp == UsdGeom.Tokens.faceVarying and len(lum) == len(indices):
            out[:] = _face_mean(lum, counts, self.default)
        else:
            self.warnings.append(f"{prim.GetPath()}: primvars:displayColor has {len(lum)} values, "
                                 f"not matching its '{interp}' interpolation; their mean used")
            out[:] = float(lum.mean())
        return out, "displayColor"

    # ----------------------------------------------------------------- materials
    def material_reflectance(self, material) -> float | None:
        """Luminance of a material's diffuse albedo, or ``None`` when it cannot be read (the
        caller falls back to displayColor or the default; :meth:`finish` reports it)."""
        key = str(material.GetPath())
        if key not in self._material_cache:
            try:
                value, source = self._resolve_material(material)
            except _Unreadable as why:
                value, source = None, str(why)
            self._material_cache[key] = value
            self._info[key] = {"reflectance": value, "source": source}
        return self._material_cache[key]

    def _missing_material(self, prim) -> str | None:
        """Path of a material bound (directly, ``full`` or all-purpose) to ``prim`` or an
        ancestor that does not exist on the stage, registered with the reason; else ``None``."""
        from pxr import UsdShade

        stage, holder = prim.GetStage(), prim
        while holder and not holder.IsPseudoRoot():
            api = UsdShade.MaterialBindingAPI(holder)
            for purpose in (UsdShade.Tokens.full, UsdShade.Tokens.allPurpose):
                target = api.GetDirectBinding(purpose).GetMaterialPath()
                if target.isEmpty:
                    continue
                key = str(target)
                if key not in self._info:
                    found = None
                    ancestor = target
                    while found is None and ancestor != ancestor.absoluteRootPath:
                        there = stage.GetPrimAtPath(ancestor)
                        found = _mtlx_reference(there) if there else None
                        ancestor = ancestor.GetParentPath()
                    why = (f"MaterialX look {found} (usd-core has no .mtlx file format)" if found
                           else "bound material does not exist")
                    self._info[key] = {"reflectance": None, "source": why}
                return key
            holder = holder.GetParent()
        return None

    def _surface(self, material):
        """The first surface shader read (``mtlx`` context, then universal), and the ids of the
        ones found but not read."""
        unknown: list[str] = []
        for context in ("mtlx", ""):
            shader, _, _ = material.ComputeSurfaceSource(context)
            if shader:
                shader_id = shader.GetShaderId() or "(no info:id)"
                if shader_id in SURFACES:
                    return shader, unknown
                if shader_id not in unknown:
                    unknown.append(shader_id)
        return None, unknown

    def _resolve_material(self, material) -> tuple[float, str]:
        shader, unknown = self._surface(material)
        if not shader and unknown:
            raise _Unreadable(f"surface shader {' / '.join(map(repr, unknown))} not read")
        if not shader:
            mtlx = _mtlx_reference(material.GetPrim())
            if mtlx:
                raise _Unreadable(f"MaterialX look {mtlx} (usd-core has no .mtlx file format)")
            raise _Unreadable("no surface shader usd-core can read (MDL or renderer-specific?)")
        shader_id = shader.GetShaderId()
        kind = SURFACES[shader_id]
        color, c_src = self._input(material, shader, kind.color, kind.color_default)
        value = float(luminance(_rgb(color)))
        sources = [c_src]
        if kind.weight:
            weight, w_src = self._input(material, shader, kind.weight, kind.weight_default)
            value *= float(np.asarray(weight, float).reshape(-1)[0])
            sources.append(w_src)
        self._check_emission(material, shader, kind)
        if not np.isfinite(value):
            raise _Unreadable(f"{shader_id} diffuse albedo not finite ({' x '.join(sources)})")
        return value, f"{shader_id} " + " x ".join(sources)

    def _check_emission(self, material, shader, kind: _Surface) -> None:
        if not kind.emission:
            return
        try:
            color, _ = self._input(material, shader, kind.emission, kind.emission_default)
            weight = 1.0
            if kind.emission_weight:
                w, _ = self._input(material, shader, kind.emission_weight,
                                   kind.emission_weight_default)
                weight = float(np.asarray(w, float).reshape(-1)[0])
        except _Unreadable:
            color, weight = np.ones(3), 1.0  # an emission graph we cannot read: say so
        self._emission_y[str(material.GetPath())] = float(luminance(_rgb(color))) * weight
        if float(luminance(_rgb(color))) * weight > 0:
            names = kind.emission + (f" x {kind.emission_weight}" if kind.emission_weight else "")
            self._emissive[str(material.GetPath())] = f"{shader.GetShaderId()} {names}"

    def _input(self, material, shader, name: str, default) -> tuple[np.ndarray, str]:
        """``(value, source)`` of a shader input: authored value, connected texture mean, or the
        node's default. :class:`_Unreadable` for a connection to a node that is not read."""
        from pxr import UsdShade

        inp = shader.GetInput(name)
        attrs = inp.GetValueProducingAttributes() if inp else []
        if not attrs:
            return np.asarray(default, float), f"{name} (default)"
        attr = attrs[0]
        base, kind = UsdShade.Utils.GetBaseNameAndType(attr.GetName())
        if kind != UsdShade.AttributeType.Output:
            value = attr.Get(self._time) if self._time is not None else attr.Get()
            if value is None:
                return np.asarray(default, float), f"{name} (default)"
            return np.asarray(value, float).reshape(-1), name
        node = UsdShade.Shader(attr.GetPrim())
        node_id = (node.GetShaderId() if node else None) or ""
        if node_id == "UsdUVTexture":
            return self._uv_texture(material, node, base), f"{name} (texture mean)"
        if node_id.startswith(("ND_image_", "ND_tiledimage_")):
            return self._mtlx_image(material, node), f"{name} (texture mean)"
        raise _Unreadable(f"{name} comes from a {node_id or attr.GetPrim().GetTypeName()!r} "
                          f"node, not read")

    # ----------------------------------------------------------------- textures
    def _uv_texture(self, material, tex, output: str) -> np.ndarray:
        scale = np.asarray(_input_value(tex, "scale", (1.0, 1.0, 1.0, 1.0)), float)
        bias = np.asarray(_input_value(tex, "bias", (0.0, 0.0, 0.0, 0.0)), float)
        space = str(_input_value(tex, "sourceColorSpace", "auto"))
        mean = self._texture(material, tex, space)
        if mean is None:
            return _channel(np.asarray(tex_fallback(tex), float), output)
        return _channel(mean * scale + bias, output)

    def _mtlx_image(self, material, node) -> np.ndarray:
        attr = node.GetInput("file").GetAttr() if node.GetInput("file") else None
        space = attr.GetColorSpace() if attr is not None and attr.HasColorSpace() else ""
        space = "sRGB" if "srgb" in space.lower() else ("raw" if space else "auto")
        mean = self._texture(material, node, space)
        if mean is None:
            default = _input_value(node, "default", None)
            if default is None:
                raise _Unreadable(f"texture of {node.GetPath()} unreadable, no default")
            return np.asarray(default, float).reshape(-1)
        return mean[:3]

    def _texture(self, material, node, space: str) -> np.ndarray | None:
        """Mean linear RGBA of a texture node's file, or ``None`` (warned) when unreadable and
        the node has a fallback/default to use instead; :class:`_Unreadable` otherwise."""
        file_input = node.GetInput("file")
        asset = file_input.Get() if file_input else None
        resolved = asset.resolvedPath if asset is not None else ""
        files = [resolved] if resolved else []
        if not files and asset is not None and "<UDIM>" in asset.path:
            files = _udim_tiles(file_input.GetAttr(), asset.path)
        has_fallback = (_input_value(node, "fallback", None) is not None
                        or _input_value(node, "default", None) is not None)
        if not files:
            shown = asset.path if asset is not None else "(none)"
            why = f"texture file {shown!r} does not resolve"
        else:
            try:  # UDIM tiles cover equal areas of UV space: the plain mean of their means
                return np.mean([texture_mean_rgba(f, space) for f in files], axis=0)
            except (OSError, ValueError, RuntimeError) as exc:
                why = f"cannot read texture {files[0]}: {' '.join(str(exc).split())}"
        if has_fallback:
            self.warnings.append(f"{material.GetPath()}: {why}; {node.GetPath()} fallback used")
            return None
        raise _Unreadable(why)

    # ----------------------------------------------------------------- results
    def finish(self) -> None:
        """Append the one warning listing the meshes whose material could not be read, and the
        one naming the meshes whose material emits light (not solved yet)."""
        glowing = list(dict.fromkeys(mesh for mesh, _ in self._emitting))
        if glowing:
            listed = ", ".join(glowing[:_MAX_LISTED])
            more = f" and {len(glowing) - _MAX_LISTED} more" if len(glowing) > _MAX_LISTED else ""
            self.warnings.append(f"{len(glowing)} mesh(es) with an emissive material emit as "
                                 f"Lambertian surfaces of luminance Y(emission) x "
                                 f"--emissive-scale [cd/m2] (bound to the whole mesh; a "
                                 f"GeomSubset's emission is not solved): {listed}{more}")
        meshes = list(dict.fromkeys(m for ms in self._fallbacks.values() for m in ms))
        if not meshes:
            return
        why = "; ".join(f"{len(set(ms))} {reason}" for reason, ms in self._fallbacks.items())
        to = sorted(set(self._fell_to[m] for m in meshes))
        listed = ", ".join(meshes[:_MAX_LISTED])
        more = f" and {len(meshes) - _MAX_LISTED} more" if len(meshes) > _MAX_LISTED else ""
        self.warnings.append(f"{len(meshes)} mesh(es) with a material that cannot be read fell "
                             f"back to {' or '.join(to)} (without displayColor: the default "
                             f"reflectance, --default-reflectance R): {why}; {listed}{more}")

    def summary(self) -> dict[str, dict]:
        """Per material path: ``reflectance`` (None when it fell back) and its ``source``."""
        return {k: dict(v) for k, v in self._info.items()}

    def emitters(self) -> list[dict]:
        """Meshes bound to an emissive material: ``{prim, kind, detail}`` (not solved yet)."""
        return [{"prim": mesh, "kind": "emissive material",
                 "detail": f"{mat}: {self._emissive[mat]}",
                 "luminance": self._emission_y.get(mat, 0.0),
                 "whole_mesh": mesh in self._emitting_whole}
                for mesh, mat in dict.fromkeys(self._emitting)]


def tex_fallback(tex) -> tuple:
    """A UsdUVTexture's ``fallback`` (the spec's default (0, 0, 0, 1))."""
    return _input_value(tex, "fallback", (0.0, 0.0, 0.0, 1.0))


def _mtlx_reference(prim) -> str | None:
    """The ``.mtlx`` asset referenced on ``prim`` or an ancestor, if any (usd-core cannot read
    it, so the reference composes to nothing)."""
    while prim and not prim.IsPseudoRoot():
        for spec in prim.GetPrimStack():
            for kind in ("referenceList", "payloadList"):
                for item in getattr(spec, kind).GetAddedOrExplicitItems():
                    if item.assetPath.lower().endswith(".mtlx"):
                        return item.assetPath
        prim = prim.GetParent()
    return None


def _udim_tiles(attr, pattern: str) -> list[str]:
    """The existing tiles (1001-1999) of a ``<UDIM>`` texture path, anchored to the layer that
    authored it, in tile order."""
    import glob
    import re

    stack = attr.GetPropertyStack()
    if not stack:
        return []
    anchored = stack[0].layer.ComputeAbsolutePath(pattern)
    head, _, tail = anchored.partition("<UDIM>")
    tile = re.compile(re.escape(head) + r"(1\d{3})" + re.escape(tail) + "$")
    found = [f for f in glob.glob(glob.escape(head) + "[1-9][0-9][0-9][0-9]" + glob.escape(tail))
             if tile.match(f)]
    return sorted(found)


def _input_value(shader, name: str, default):
    inp = shader.GetInput(name)
    if not inp:
        return default
    attrs = inp.GetValueProducingAttributes()
    value = attrs[0].Get() if attrs else inp.Get()
    return default if value is None else value


def _rgb(value: np.ndarray) -> np.ndarray:
    """A colour of 1 (grey), 3 or 4 values as RGB."""
    v = np.asarray(value, dtype=float).reshape(-1)
    return np.repeat(v[:1], 3) if len(v) < 3 else v[:3]


def _channel(rgba: np.ndarray, output: str) -> np.ndarray:
    """A UsdUVTexture output (``r g b a rgb rgba``) of an RGBA value."""
    rgba = np.asarray(rgba, dtype=float).reshape(-1)
    channel = {"r": 0, "g": 1, "b": 2, "a": 3}.get(output)
    if channel is not None:
        return rgba[min(channel, len(rgba) - 1):][:1]
    return rgba[:3]


def _face_mean(values: np.ndarray, counts: np.ndarray, empty: float) -> np.ndarray:
    """Mean of per-corner ``values`` over each face (faces with no corners get ``empty``)."""
    counts = np.asarray(counts, dtype=np.int64)
    out = np.full(len(counts), empty)
    ok = counts > 0
    if ok.any():
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        sums = np.add.reduceat(values, starts[ok]) if len(values) else np.zeros(ok.sum())
        out[ok] = sums / counts[ok]
    return out


def texture_mean_rgba(path: str, space: str) -> np.ndarray:
    """Mean linear RGBA of an image file (greyscale replicated, missing alpha = 1).

    ``space``: ``"sRGB"`` decodes the texels from sRGB, ``"raw"`` (or anything else) keeps them,
    ``"auto"`` decodes 8-bit images only. Read once per (file, size, modification time, space).
    """
    st = os.stat(path)
    return _cached_mean(os.path.realpath(path), st.st_size, st.st_mtime_ns, space).copy()


@lru_cache(maxsize=256)
def _cached_mean(path: str, size: int, mtime_ns: int, space: str) -> np.ndarray:
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(path)
    if buf.has_error:
        raise OSError(buf.geterror())
    spec = buf.spec()
    n = spec.nchannels
    eight_bit = spec.format.basetype == oiio.UINT8
    decode = space.lower() == "srgb" or (space == "auto" and eight_bit)
    colour = 1 if n <= 2 else 3  # channels holding colour (the rest: alpha)
    if eight_bit:  # exact: a histogram per channel through a 256-entry decoding table
        pixels = np.asarray(buf.get_pixels(oiio.UINT8), dtype=np.uint8).reshape(-1, n)
        codes = np.arange(256) / 255.0
        table = srgb_to_linear(codes) if decode else codes
        hist = [np.bincount(pixels[:, c], minlength=256) for c in range(n)]
        means = np.array([h @ (table if c < colour else codes) for c, h in enumerate(hist)])
        means = means / max(len(pixels), 1)
    else:
        if spec.width * spec.height > _MAX_TEXELS_AVERAGED:
            factor = (spec.width * spec.height / _MAX_TEXELS_AVERAGED) ** 0.5
            roi = oiio.ROI(0, max(1, int(spec.width / factor)), 0,
                           max(1, int(spec.height / factor)), 0, 1, 0, n)
            buf = oiio.ImageBufAlgo.resize(buf, roi=roi)
        pixels = np.asarray(buf.get_pixels(oiio.FLOAT), dtype=np.float64).reshape(-1, n)
        if decode:
            pixels[:, :colour] = srgb_to_linear(np.clip(pixels[:, :colour], 0.0, 1.0))
        means = pixels.mean(axis=0) if len(pixels) else np.zeros(n)
    if buf.has_error:
        raise OSError(buf.geterror())
    if spec.width * spec.height == 0:
        raise ValueError("empty image")
    if n == 1:
        rgba = [means[0]] * 3 + [1.0]
    elif n == 2:
        rgba = [means[0]] * 3 + [means[1]]
    else:
        rgba = list(means[:3]) + [means[3] if n >= 4 else 1.0]
    rgba = np.asarray(rgba, dtype=np.float64)
    if not np.all(np.isfinite(rgba)):
        raise ValueError("texels are not all finite")
    return rgba
