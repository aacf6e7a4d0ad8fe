"""Writing baked results back to USD without touching the input (usd.md §5.2 and §8.7).

:func:`write_baked_stage` writes three layers next to ``OUT``::

    OUT                        new root: metersPerUnit, upAxis, defaultPrim (and time metadata)
      subLayers = [ ./<base>.gonio_preview<ext>,   preview look (strongest)
                    ./<base>.gonio<ext>,           baked data
                    <relative path to the input> ] untouched input (weakest)

where ``<base>`` is OUT's name without its extension (and without a trailing ``.baked``).

The **data layer** holds, per baked mesh: ``primvars:<uvSet>`` (texCoord2f[], faceVarying,
indexed per face-vertex corner of the mesh's own topology), ``primvars:illuminance`` (float[],
vertex, lux), the ``GonioLightmapAPI`` applied (``prepend apiSchemas``) with every attribute
authored explicitly (``gonio:lightmap:uvSet``, ``file`` = illuminance EXR in lux,
``luminanceFile`` = ρE/π EXR in cd/m², ``quantity``, ``units``, ``scale``, ``resolution``
(int2 width, height), ``texelSize`` (m), ``rel material``, ``rel bakeSettings``); the unbound
lightmap material ``<defaultPrim>/GonioLightmaps/Looks/<mesh>`` (UsdPrimvarReader_float2 ->
UsdUVTexture (luminance EXR, raw, clamp) -> UsdPreviewSurface.emissiveColor, diffuse and
specular black: UsdLux maps 1 nit to pixel value 1, so no scale is needed); the
``GonioBakeSettings`` prim ``<defaultPrim>/GonioLightmaps/BakeSettings``; ``instanceable =
false`` overs on the instance roots of baked instance-proxy meshes; per-instance
``primvars:illuminance`` (float[], vertex = one value per instance, lux) on PointInstancers; and
sensor grids (:func:`write_sensor_grid`).

The **preview layer** holds only ``material:binding:preview`` (MaterialBindingAPI applied) on each
baked mesh and on each of its materialBind GeomSubsets (else a subset's own binding would win),
and ``primvars:displayColor`` (color3f[], vertex) = a **grey ramp** of illuminance: linear grey
``E / E_ref`` clipped to 1, ``E_ref`` being the 99th percentile of all baked vertex (and instance)
illuminances, written as ``gonio:preview:referenceIlluminance`` on the BakeSettings prim.
Final-quality renders (``full`` purpose) keep the user's materials; muting the preview layer
removes the look and keeps the data.

The preview layer also gives each baked mesh the **variant set** ``gonioLook`` for DCCs that
follow only the all-purpose binding (Blender's importer, most final renderers): ``authored``
(the default selection, empty: the user's materials) and ``lightmap``, which binds the lightmap
material for every purpose. A variant's opinion is weaker than any local opinion of the layer
stack, so a direct ``material:binding`` there would lose to the input's own binding; the variant
therefore holds a **collection-based** binding ``material:binding:collection:gonioLightmap`` on
the mesh (collection ``gonioLightmap`` = the mesh and its subsets, ``strongerThanDescendants``):
UsdShade resolves collection bindings before the direct binding of the same prim, and the
strength beats the subsets' own bindings. ``look="lightmap"`` authors the selection in OUT.

Every layer is exported to a temporary file in OUT's directory and moved into place with
:func:`os.replace` (the root last). The input is only ever opened for reading.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from radiosity.atomic import atomic_path

from ..fileio import check_output_path, ensure_not_input
from ..frame import stage_to_engine
from ..usd.schema import BAKE_SETTINGS, LIGHTMAP_API, SENSOR_GRID
from .errors import WritebackError

__all__ = ["MeshLightmap", "InstancerBake", "SensorGridBake", "BakeSettings", "write_baked_stage",
           "write_sensor_grid", "baked_layer_paths", "LIGHTMAPS_SCOPE", "LOOK_VARIANT_SET",
           "LOOKS"]

#: Scope (under the defaultPrim) holding the lightmap materials and the bake settings.
LIGHTMAPS_SCOPE = "GonioLightmaps"
#: Percentile of baked illuminance mapped to white in the preview displayColor.
PREVIEW_PERCENTILE = 99.0
#: Variant set on baked meshes selecting the look, its variants (first = default) and the name of
#: the collection (and binding) the ``lightmap`` variant authors.
LOOK_VARIANT_SET = "gonioLook"
LOOKS = ("authored", "lightmap")
LOOK_COLLECTION = "gonioLightmap"


@dataclass(eq=False)
class MeshLightmap:
    """One mesh's written lightmap, as the stage writer needs it (the numeric bake itself is
    :class:`radiosity.bake.MeshBake`).

    uv : (k, 2) float lightmap UVs in [0, 1] (UsdUVTexture convention: v = 0 at the image
        bottom).
    uv_indices : (c,) int, one index into ``uv`` per face-vertex corner of the mesh's ORIGINAL
        topology (``len(faceVertexIndices)``, hole faces included).
    vertex_illuminance : (n,) float illuminance per mesh point [lux].
    illuminance_file : path of the EXR of illuminance [lux].
    luminance_file : path of the EXR of luminance ρE/π [cd/m²] (``None``: the material displays
        the illuminance map scaled by 1/π, i.e. as a white surface would look).
    resolution : (width, height) of the lightmap in texels.
    texel_size : lightmap texel size [m].
    """

    uv: np.ndarray
    uv_indices: np.ndarray
    vertex_illuminance: np.ndarray
    illuminance_file: str | os.PathLike
    luminance_file: str | os.PathLike | None
    resolution: tuple[int, int]
    texel_size: float


@dataclass(eq=False)
class InstancerBake:
    """Per-instance illuminance of a PointInstancer: ``(n_instances,)`` lux (area-weighted mean
    over each copy, in the instancer's ``protoIndices`` order)."""

    instance_illuminance: np.ndarray


@dataclass(eq=False)
class SensorGridBake:
    """Sensors with their results, authored as a ``GonioSensorGrid`` prim at ``path`` (a path
    not starting with ``/``, e.g. ``Sensors/desk``, is placed under the ``GonioLightmaps``
    scope: how ``solve --sensors`` records a CSV's sensors in the baked stage).

    points, normals : (n, 3) engine frame (metres, Z-up, world); normals face the meter.
    e_direct, e_indirect : (n,) lux (``e_indirect`` None = 0, until interreflection exists).
    """

    path: str
    points: np.ndarray
    normals: np.ndarray
    e_direct: np.ndarray
    e_indirect: np.ndarray | None = None


@dataclass
class BakeSettings:
    """What the bake was run with, recorded on the ``GonioBakeSettings`` prim."""

    uv_set: str = "lightmapUV"
    texel_size: float = 0.0
    quality: str = "default"
    seed: int = 0
    bounces: int = 0
    quantity: str = "illuminance"
    lights: Sequence[str] = ()
    solver: str = "direct"
    output_directory: str | os.PathLike | None = None
    extra: dict = field(default_factory=dict)


def baked_layer_paths(out_path) -> tuple[Path, Path, Path]:
    """``(root, preview layer, data layer)`` paths for an output root ``OUT``."""
    out = Path(out_path)
    ext = out.suffix
    if ext not in (".usda", ".usdc", ".usd"):
        raise WritebackError(f"{out}: output must end in .usda, .usdc or .usd")
    base = out.name[: -len(ext)]
    if base.endswith(".baked"):
        base = base[: -len(".baked")]
    return out, out.with_name(f"{base}.gonio_preview{ext}"), out.with_name(f"{base}.gonio{ext}")


# ------------------------------------------------------------------------------ main entry
def write_baked_stage(source_path, out_path, bakes: Mapping[str, MeshLightmap | InstancerBake],
                      settings: BakeSettings | None = None, *,
                      sensor_grids: Sequence[SensorGridBake] = (), preview: bool = True,
                      look: str = "authored",
                      warnings: list[str] | None = None) -> list[Path]:
    """Write the baked root ``out_path`` and its layers; returns the files written (root
    first). ``bakes`` maps prim paths to :class:`MeshLightmap` (meshes, instance proxies included)
    or :class:`InstancerBake` (PointInstancers). ``look`` (one of :data:`LOOKS`) is the
    ``gonioLook`` selection authored in the root (``lightmap`` needs the preview layer).
    Raises :class:`WritebackError` (one line) when a bake does not match its prim or an output
    would overwrite the input."""
    from pxr import Sdf, Tf, Usd, Vt

    settings = settings or BakeSettings()
    warnings = warnings if warnings is not None else []
    if look not in LOOKS:
        raise WritebackError(f"unknown look {look!r}; choose one of {', '.join(LOOKS)}")
    if look != LOOKS[0] and not preview:
        raise WritebackError(f"the {look!r} look lives in the preview layer: do not combine it "
                             f"with --no-preview-layer")
    src = Path(source_path)
    root_path, preview_path, data_path = baked_layer_paths(out_path)
    check_output_path(root_path)
    for p in (root_path, preview_path, data_path):
        try:
            ensure_not_input(p, src)
        except Exception as exc:  # UsdGonioError -> WritebackError, same message
            raise WritebackError(str(exc)) from None
    out_dir = root_path.parent.resolve()
    try:
        src_layer = Sdf.Layer.FindOrOpen(str(src))
    except Tf.ErrorException as exc:
        raise WritebackError(f"{src}: cannot open: {' '.join(str(exc).split())[-200:]}") from None
    if src_layer is None:
        raise WritebackError(f"{src}: cannot open")

    ext = root_path.suffix
    data = Sdf.Layer.CreateAnonymous(f"gonio_data{ext}")
    look_layer = Sdf.Layer.CreateAnonymous(f"gonio_preview{ext}")
    root = Sdf.Layer.CreateAnonymous(f"gonio_root{ext}")
    _copy_root_metadata(src_layer, root, warnings, src)
    root.subLayerPaths = ([look_layer.identifier] if preview else []) + [data.identifier,
                                                                  src_layer.identifier]
    stage = Usd.Stage.Open(root)
    default_prim = _default_prim(stage, root, src, warnings)
    scope = default_prim.GetPath().AppendChild(LIGHTMAPS_SCOPE)

    writer = _Writer(stage, data, look_layer, scope, settings, out_dir, warnings, src)
    writer.deinstance(bakes)
    writer.write_data(bakes, sensor_grids)
    if preview:
        writer.write_preview(bakes)
    writer.finish_settings(src)

    # the final root: the same metadata, sublayers relative to OUT (the authoring stage keeps
    # composing the anonymous layers and is left alone)
    final = Sdf.Layer.CreateAnonymous(f"gonio_final{ext}")
    final.TransferContent(root)
    rel_src = _relative(src.resolve(), out_dir)
    final.subLayerPaths = ([f"./{preview_path.name}"] if preview else []) + \
        [f"./{data_path.name}", rel_src]
    if look != LOOKS[0]:
        for path, bake in bakes.items():
            if isinstance(bake, MeshLightmap):
                spec = Sdf.CreatePrimInLayer(final, Sdf.Path(path))
                spec.variantSelections[LOOK_VARIANT_SET] = look
    if sensor_grids:
        fallbacks = dict(final.pseudoRoot.GetInfo("fallbackPrimTypes") or {}) if \
            final.pseudoRoot.HasInfo("fallbackPrimTypes") else {}
        fallbacks.setdefault(SENSOR_GRID, Vt.TokenArray(["Points"]))
        final.pseudoRoot.SetInfo("fallbackPrimTypes", fallbacks)

    written = [(data, data_path)] + ([(look_layer, preview_path)] if preview else []) + \
        [(final, root_path)]
    # the root is entered first so it is moved into place last: it never points at layers not
    # yet in place; a failed export leaves none of the three behind
    with contextlib.ExitStack() as stack:
        for layer, path in reversed(written):
            tmp = stack.enter_context(atomic_path(path, error=WritebackError))
            if not layer.Export(str(tmp)):
                raise WritebackError(f"{path}: cannot write layer")
    return [root_path] + ([preview_path] if preview else []) + [data_path]


# ------------------------------------------------------------------------------ helpers
def _relative(target: Path, start: Path) -> str:
    rel = os.path.relpath(target, start)
    return rel if rel.startswith("../") or rel.startswith("./") else f"./{rel}"


def _copy_root_metadata(src_layer, root, warnings: list[str], src: Path) -> None:
    """metersPerUnit and upAxis (effective values, authored even when the input relies on USD's
    fallbacks), defaultPrim and the time metadata: all root-layer-only."""
    from pxr import UsdGeom

    info = src_layer.pseudoRoot
    if info.HasInfo("metersPerUnit"):
        root.pseudoRoot.SetInfo("metersPerUnit", info.GetInfo("metersPerUnit"))
    else:
        root.pseudoRoot.SetInfo("metersPerUnit", float(UsdGeom.LinearUnits.centimeters))
        warnings.append(f"{src}: metersPerUnit not authored; the baked root states USD's "
                        f"fallback 0.01 explicitly")
    if info.HasInfo("upAxis"):
        root.pseudoRoot.SetInfo("upAxis", info.GetInfo("upAxis"))
    else:
        root.pseudoRoot.SetInfo("upAxis", str(UsdGeom.GetFallbackUpAxis()))
        warnings.append(f"{src}: upAxis not authored; the baked root states USD's fallback "
                        f"{UsdGeom.GetFallbackUpAxis()!r} explicitly")
    for key in ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode",
                "fallbackPrimTypes"):
        if info.HasInfo(key):
            root.pseudoRoot.SetInfo(key, info.GetInfo(key))
    if src_layer.defaultPrim:
        root.defaultPrim = src_layer.defaultPrim


def _default_prim(stage, root, src: Path, warnings: list[str]):
    prim = stage.GetDefaultPrim()
    if prim:
        return prim
    candidates = [p for p in stage.GetPseudoRoot().GetChildren() if p.IsDefined()]
    if not candidates:
        raise WritebackError(f"{src}: the stage has no root prim to hold the lightmap materials")
    prim = candidates[0]
    root.defaultPrim = prim.GetName()
    warnings.append(f"{src}: no defaultPrim; the baked root uses {prim.GetPath()}")
    return prim


def _identifier(path: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_]", "_", path.strip("/")) or "root"
    return f"_{name}" if name[0].isdigit() else name


class _Writer:
    def __init__(self, stage, data, look, scope, settings: BakeSettings, out_dir: Path,
                 warnings: list[str], source: Path):
        self.stage = stage
        self.source = source
        self.data = data
        self.look = look
        self.scope = scope
        self.settings = settings
        self.out_dir = out_dir
        self.warnings = warnings
        self.looks = scope.AppendChild("Looks")
        self.settings_path = scope.AppendChild("BakeSettings")
        self.materials: dict[str, object] = {}
        self.deinstanced: list[str] = []
        self.reference_lux = 1.0
        self.targets: list[str] = []

    def _edit(self, layer) -> None:
        from pxr import Usd

        self.stage.SetEditTarget(Usd.EditTarget(layer))

    def _prim(self, path: str, kind: str):
        from pxr import Sdf

        try:
            sdf_path = Sdf.Path(path)
        except Exception:  # noqa: BLE001
            sdf_path = None
        prim = self.stage.GetPrimAtPath(sdf_path) if sdf_path is not None and \
            sdf_path.IsPrimPath() else None
        if not prim:
            raise WritebackError(f"{self.source}: {path}: no such prim to write the {kind} "
                                 f"bake on")
        return prim

    # -- de-instancing
    def deinstance(self, bakes) -> None:
        self._edit(self.data)
        for path, bake in bakes.items():
            if not isinstance(bake, MeshLightmap):
                continue
            prim = self._prim(path, "lightmap")
            guard = 0
            while prim.IsInstanceProxy() and guard < 64:
                guard += 1
                outer = prim.GetParent()
                chain = []
                while outer and not outer.IsPseudoRoot():
                    if outer.IsInstance():
                        chain.append(outer)
                    outer = outer.GetParent()
                if not chain:
                    break
                target = chain[-1]  # the outermost instance root
                target.SetInstanceable(False)
                self.deinstanced.append(str(target.GetPath()))
                prim = self._prim(path, "lightmap")

    # -- data layer
    def write_data(self, bakes, sensor_grids) -> None:
        from pxr import UsdGeom

        self._edit(self.data)
        UsdGeom.Scope.Define(self.stage, self.scope)
        UsdGeom.Scope.Define(self.stage, self.looks)
        self.stage.DefinePrim(self.settings_path, BAKE_SETTINGS)
        lux = []
        for path, bake in bakes.items():
            if isinstance(bake, MeshLightmap):
                lux.append(self._write_mesh(path, bake))
            elif isinstance(bake, InstancerBake):
                lux.append(self._write_instancer(path, bake))
            else:
                raise WritebackError(f"{path}: bake must be a MeshLightmap or an InstancerBake, "
                                     f"not {type(bake).__name__}")
        for grid in sensor_grids:
            if not grid.path.startswith("/"):
                path = self.scope.AppendPath(grid.path)
                for parent in reversed(path.GetParentPath().GetPrefixes()):
                    if not self.stage.GetPrimAtPath(parent):
                        UsdGeom.Scope.Define(self.stage, parent)
                grid = SensorGridBake(str(path), grid.points, grid.normals, grid.e_direct,
                                      grid.e_indirect)
            write_sensor_grid(self.stage, grid)
            self.targets.append(grid.path)
        values = np.concatenate(lux) if lux else np.zeros(0)
        values = values[np.isfinite(values)]
        ref = float(np.percentile(values, PREVIEW_PERCENTILE)) if len(values) else 0.0
        self.reference_lux = ref if ref > 0 else 1.0

    def _write_mesh(self, path: str, bake: MeshLightmap) -> np.ndarray:
        from pxr import Gf, Sdf, Usd, UsdGeom, Vt

        prim = self._prim(path, "lightmap")
        if not prim.IsA(UsdGeom.Mesh):
            raise WritebackError(f"{path}: is a {prim.GetTypeName() or 'typeless prim'}, not a "
                                 f"Mesh; lightmaps go on meshes")
        mesh = UsdGeom.Mesh(prim)
        first = Usd.TimeCode.EarliestTime()  # time-sampled-only topology has no default value
        n_corners = len(mesh.GetFaceVertexIndicesAttr().Get(first) or [])
        n_points = len(mesh.GetPointsAttr().Get(first) or [])
        uv = np.asarray(bake.uv, dtype=np.float64).reshape(-1, 2)
        idx = np.asarray(bake.uv_indices, dtype=np.int64).reshape(-1)
        vert = np.asarray(bake.vertex_illuminance, dtype=np.float64).reshape(-1)
        if len(idx) != n_corners:
            raise WritebackError(f"{path}: lightmap uv_indices has {len(idx)} entries but the mesh "
                                 f"has {n_corners} face-vertex corners")
        if len(idx) and (idx.min() < 0 or idx.max() >= len(uv)):
            raise WritebackError(f"{path}: lightmap uv_indices outside 0..{len(uv) - 1}")
        if not np.all(np.isfinite(uv)):
            raise WritebackError(f"{path}: lightmap UVs are not all finite")
        if len(vert) != n_points:
            raise WritebackError(f"{path}: vertex_illuminance has {len(vert)} values but the mesh "
                                 f"has {n_points} points")
        if not np.all(np.isfinite(vert)):
            raise WritebackError(f"{path}: vertex_illuminance is not all finite")
        width, height = (int(v) for v in bake.resolution)
        uv_set = self.settings.uv_set

        pvapi = UsdGeom.PrimvarsAPI(prim)
        pv = pvapi.CreatePrimvar(uv_set, Sdf.ValueTypeNames.TexCoord2fArray,
                                 UsdGeom.Tokens.faceVarying)
        pv.SetInterpolation(UsdGeom.Tokens.faceVarying)
        pv.Set(Vt.Vec2fArray.FromNumpy(uv.astype(np.float32)))
        pv.SetIndices(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
        ill = pvapi.CreatePrimvar("illuminance", Sdf.ValueTypeNames.FloatArray,
                                  UsdGeom.Tokens.vertex)
        ill.SetInterpolation(UsdGeom.Tokens.vertex)
        ill.Set(Vt.FloatArray.FromNumpy(vert.astype(np.float32)))

        prim.AddAppliedSchema(LIGHTMAP_API)
        illum_asset = _relative(Path(bake.illuminance_file).resolve(), self.out_dir)
        lum_asset = (_relative(Path(bake.luminance_file).resolve(), self.out_dir)
                     if bake.luminance_file is not None else "")
        attrs = [
            ("gonio:lightmap:uvSet", Sdf.ValueTypeNames.Token, uv_set, True),
            ("gonio:lightmap:file", Sdf.ValueTypeNames.Asset, Sdf.AssetPath(illum_asset), False),
            ("gonio:lightmap:luminanceFile", Sdf.ValueTypeNames.Asset, Sdf.AssetPath(lum_asset),
             False),
            ("gonio:lightmap:quantity", Sdf.ValueTypeNames.Token, "illuminance", True),
            ("gonio:lightmap:units", Sdf.ValueTypeNames.Token, "lux", True),
            ("gonio:lightmap:scale", Sdf.ValueTypeNames.Float, 1.0, False),
            ("gonio:lightmap:resolution", Sdf.ValueTypeNames.Int2, Gf.Vec2i(width, height), True),
            ("gonio:lightmap:texelSize", Sdf.ValueTypeNames.Float, float(bake.texel_size), True),
        ]
        for name, type_name, value, uniform in attrs:
            attr = prim.CreateAttribute(name, type_name, custom=False,
                                        variability=Sdf.VariabilityUniform if uniform else
                                        Sdf.VariabilityVarying)
            attr.Set(value)
        material = self._material(path, lum_asset or illum_asset, bake.luminance_file is None)
        prim.CreateRelationship("gonio:lightmap:material", custom=False).SetTargets(
            [material.GetPath()])
        prim.CreateRelationship("gonio:lightmap:bakeSettings", custom=False).SetTargets(
            [self.settings_path])
        self.targets.append(path)
        return vert

    def _material(self, mesh_path: str, texture: str, from_illuminance: bool):
        from pxr import Gf, Sdf, UsdShade

        name = _identifier(mesh_path)
        candidate, k = name, 1
        while candidate in self.materials:
            k += 1
            candidate = f"{name}_{k}"
        mat_path = self.looks.AppendChild(candidate)
        material = UsdShade.Material.Define(self.stage, mat_path)
        reader = UsdShade.Shader.Define(self.stage, mat_path.AppendChild("LightmapUV"))
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set(self.settings.uv_set)
        reader_out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        tex = UsdShade.Shader.Define(self.stage, mat_path.AppendChild("Lightmap"))
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(texture))
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader_out)
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
        if from_illuminance:  # E/pi: the luminance of a white Lambertian surface
            s = 1.0 / math.pi
            tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(s, s, s, 1.0))
        tex_out = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        surf = UsdShade.Shader.Define(self.stage, mat_path.AppendChild("Surface"))
        surf.CreateIdAttr("UsdPreviewSurface")
        surf.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex_out)
        surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
        surf.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
        surf.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
        surf_out = surf.CreateOutput("surface", Sdf.ValueTypeNames.Token)
        material.CreateSurfaceOutput().ConnectToSource(surf_out)
        self.materials[candidate] = material
        self.materials[mesh_path] = material
        return material

    def _write_instancer(self, path: str, bake: InstancerBake) -> np.ndarray:
        from pxr import Sdf, UsdGeom, Vt

        prim = self._prim(path, "per-instance illuminance")
        if not prim.IsA(UsdGeom.PointInstancer):
            raise WritebackError(f"{path}: is a {prim.GetTypeName() or 'typeless prim'}, not a "
                                 f"PointInstancer")
        n = len(UsdGeom.PointInstancer(prim).GetProtoIndicesAttr().Get() or [])
        values = np.asarray(bake.instance_illuminance, dtype=np.float64).reshape(-1)
        if len(values) != n:
            raise WritebackError(f"{path}: instance_illuminance has {len(values)} values for {n} "
                                 f"instances")
        if not np.all(np.isfinite(values)):
            raise WritebackError(f"{path}: instance_illuminance is not all finite")
        pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("illuminance", Sdf.ValueTypeNames.FloatArray,
                                                     UsdGeom.Tokens.vertex)
        pv.SetInterpolation(UsdGeom.Tokens.vertex)
        pv.Set(Vt.FloatArray.FromNumpy(values.astype(np.float32)))
        self.targets.append(path)
        return values

    # -- preview layer
    def write_preview(self, bakes) -> None:
        from pxr import Sdf, UsdGeom, UsdShade, Vt

        self._edit(self.look)
        for path, bake in bakes.items():
            prim = self._prim(path, "preview")
            values = (bake.vertex_illuminance if isinstance(bake, MeshLightmap)
                      else bake.instance_illuminance)
            grey = np.clip(np.asarray(values, dtype=np.float64) / self.reference_lux, 0.0, 1.0)
            colors = np.repeat(grey.astype(np.float32)[:, None], 3, axis=1)
            pvapi = UsdGeom.PrimvarsAPI(prim)
            existing = pvapi.GetPrimvar("displayColor")
            pv = pvapi.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray,
                                     UsdGeom.Tokens.vertex)
            if existing and existing.IsIndexed():
                pv.BlockIndices()
            pv.SetInterpolation(UsdGeom.Tokens.vertex)
            pv.Set(Vt.Vec3fArray.FromNumpy(colors))
            if not isinstance(bake, MeshLightmap):
                continue
            material = self.materials[path]
            UsdShade.MaterialBindingAPI.Apply(prim).Bind(
                material, UsdShade.Tokens.weakerThanDescendants, UsdShade.Tokens.preview)
            for subset in UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets():
                UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(
                    material, UsdShade.Tokens.fallbackStrength, UsdShade.Tokens.preview)
            self._look_variants(prim, material)

    def _look_variants(self, prim, material) -> None:
        """The ``gonioLook`` variant set (module doc): ``authored`` selected, ``lightmap`` binding
        ``material`` for all purposes through a collection binding on the mesh."""
        from pxr import Usd, UsdShade

        vset = prim.GetVariantSets().AddVariantSet(LOOK_VARIANT_SET)
        for name in LOOKS:
            vset.AddVariant(name)
        vset.SetVariantSelection("lightmap")
        with vset.GetVariantEditContext():
            collection = Usd.CollectionAPI.Apply(prim, LOOK_COLLECTION)
            collection.CreateIncludesRel().SetTargets([prim.GetPath()])
            collection.CreateExpansionRuleAttr(Usd.Tokens.expandPrims)
            UsdShade.MaterialBindingAPI.Apply(prim).Bind(
                collection, material, LOOK_COLLECTION, UsdShade.Tokens.strongerThanDescendants,
                UsdShade.Tokens.allPurpose)
        vset.SetVariantSelection(LOOKS[0])

    # -- settings
    def finish_settings(self, src: Path) -> None:
        from pxr import Sdf

        from .. import __version__

        self._edit(self.data)
        prim = self.stage.GetPrimAtPath(self.settings_path)
        s = self.settings
        out_dir = (_relative(Path(s.output_directory).resolve(), self.out_dir)
                   if s.output_directory is not None else "./")
        uniform = Sdf.VariabilityUniform
        values = [
            ("gonio:bake:uvSet", Sdf.ValueTypeNames.Token, s.uv_set),
            ("gonio:bake:quantity", Sdf.ValueTypeNames.Token, s.quantity),
            ("gonio:bake:quality", Sdf.ValueTypeNames.Token, s.quality),
            ("gonio:bake:solver", Sdf.ValueTypeNames.Token, s.solver),
            ("gonio:bake:texelSize", Sdf.ValueTypeNames.Float, float(s.texel_size)),
            ("gonio:bake:seed", Sdf.ValueTypeNames.Int, int(s.seed)),
            ("gonio:bake:bounces", Sdf.ValueTypeNames.Int, int(s.bounces)),
            ("gonio:bake:outputDirectory", Sdf.ValueTypeNames.Asset, Sdf.AssetPath(out_dir)),
            ("gonio:bake:source", Sdf.ValueTypeNames.Asset,
             Sdf.AssetPath(_relative(src.resolve(), self.out_dir))),
            ("gonio:bake:version", Sdf.ValueTypeNames.String, __version__),
            ("gonio:preview:referenceIlluminance", Sdf.ValueTypeNames.Float,
             float(self.reference_lux)),
        ]
        for key, value in s.extra.items():
            type_name = (Sdf.ValueTypeNames.Int if isinstance(value, (bool, int)) else
                         Sdf.ValueTypeNames.Float if isinstance(value, float) else
                         Sdf.ValueTypeNames.String)
            values.append((f"gonio:bake:{key}", type_name,
                           value if type_name != Sdf.ValueTypeNames.String else str(value)))
        for name, type_name, value in values:
            prim.CreateAttribute(name, type_name, custom=False, variability=uniform).Set(value)
        targets = [Sdf.Path(p) for p in self.targets]
        prim.CreateRelationship("gonio:bake:targets", custom=False).SetTargets(targets)
        lights = [Sdf.Path(p) for p in s.lights]
        prim.CreateRelationship("gonio:bake:lights", custom=False).SetTargets(lights)


# ------------------------------------------------------------------------------ sensors
def write_sensor_grid(stage, grid: SensorGridBake):
    """Author ``grid`` as a ``GonioSensorGrid`` prim on the stage's current edit target.

    Points and normals are converted from the engine frame to the prim's parent space (stage
    units and up axis, parent transforms undone). Authored: ``points`` (point3f[]), ``normals``
    (normal3f[], vertex), ``extent``, ``gonio:sensor:illuminanceDirect/Indirect/Total`` (float[],
    lux) and ``primvars:illuminance`` (float[], vertex, lux = total). Returns the prim.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    points = np.asarray(grid.points, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(grid.normals, dtype=np.float64).reshape(-1, 3)
    direct = np.asarray(grid.e_direct, dtype=np.float64).reshape(-1)
    indirect = (np.zeros_like(direct) if grid.e_indirect is None
                else np.asarray(grid.e_indirect, dtype=np.float64).reshape(-1))
    n = len(points)
    if not (len(normals) == len(direct) == len(indirect) == n):
        raise WritebackError(f"{grid.path}: sensor grid arrays differ in length (points {n}, "
                             f"normals {len(normals)}, direct {len(direct)}, "
                             f"indirect {len(indirect)})")
    prim = stage.DefinePrim(grid.path, SENSOR_GRID)
    parent = prim.GetParent()
    parent_l2w = np.array(UsdGeom.Imageable(parent).ComputeLocalToWorldTransform(
        Usd.TimeCode.Default()), dtype=float) if parent.IsA(UsdGeom.Imageable) \
        else np.eye(4)
    engine_to_parent = np.linalg.inv(parent_l2w @ stage_to_engine(stage))
    local = points @ engine_to_parent[:3, :3] + engine_to_parent[3, :3]
    # normals transform by the inverse transpose of the linear part
    lin_inv_t = np.linalg.inv(engine_to_parent[:3, :3]).T
    nloc = normals @ lin_inv_t
    nlen = np.linalg.norm(nloc, axis=1, keepdims=True)
    nloc = nloc / np.where(nlen > 0, nlen, 1.0)
    total = direct + indirect

    prim.CreateAttribute("points", Sdf.ValueTypeNames.Point3fArray, custom=False).Set(
        Vt.Vec3fArray.FromNumpy(local.astype(np.float32)))
    nattr = prim.CreateAttribute("normals", Sdf.ValueTypeNames.Normal3fArray, custom=False)
    nattr.Set(Vt.Vec3fArray.FromNumpy(nloc.astype(np.float32)))
    nattr.SetMetadata("interpolation", UsdGeom.Tokens.vertex)
    if n:
        lo, hi = local.min(axis=0), local.max(axis=0)
        prim.CreateAttribute("extent", Sdf.ValueTypeNames.Float3Array, custom=False).Set(
            Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
    for name, values in (("", total), ("Direct", direct), ("Indirect", indirect)):
        prim.CreateAttribute(f"gonio:sensor:illuminance{name}", Sdf.ValueTypeNames.FloatArray,
                             custom=False).Set(Vt.FloatArray.FromNumpy(values.astype(np.float32)))
    pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("illuminance", Sdf.ValueTypeNames.FloatArray,
                                                 UsdGeom.Tokens.vertex)
    pv.SetInterpolation(UsdGeom.Tokens.vertex)
    pv.Set(Vt.FloatArray.FromNumpy(total.astype(np.float32)))
    return prim
