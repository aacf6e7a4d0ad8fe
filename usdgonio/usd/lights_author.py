"""Authoring measured luminaires on a stage: a UsdLux light carrying ``GonioLightAPI``.

:func:`apply_gonio_light` writes a :class:`~usdgonio.photometry.Photometry` onto a light prim (every
value explicit, so the stage keeps them when opened without the plugin). :func:`add_light` creates
or updates the light itself:

* its type follows the luminous opening (metres, LM-63 signs): all zero -> ``SphereLight`` with
  ``treatAsPoint`` (radius 1 cm, a hint for renderers); a flat round opening (negative width,
  zero height) -> ``DiskLight``; a flat rectangle -> ``RectLight`` (``width`` along local X =
  the opening's length along C0-C180, ``height`` along local Y = its width across C90-C270);
  an opening with a height (luminous sides) -> ``SphereLight`` of the largest dimension;
* the renderer-facing UsdLux inputs: ``intensity`` 1, ``exposure`` 0, ``normalize`` on, and for
  IES files ``UsdLuxShapingAPI`` ``shaping:ies:file`` (same asset, ``ies:normalize`` off), so a
  renderer that knows only UsdLux shows the measured distribution; its absolute level is the
  renderer's business (UsdLux leaves IES-to-luminance open). A EULUMDAT file gets an IES
  LM-63-2002 translation ``<stem>.ldt.ies`` written next to the edited layer
  (:func:`write_ies_translation`), and ``shaping:ies:file`` points at it. The solver reads
  ``gonio:*``;
* its transform: ``position`` and ``aim`` are world points in stage units (``metersPerUnit``
  and ``upAxis`` of the stage apply). Without ``aim``/``rotate`` the light hangs straight down
  (Y-up stages get ``xformOp:rotateX:orientToStageUpAxis = -90``); ``aim`` turns it by the
  shortest arc from straight down toward the aim point; ``rotate`` is a ``rotateXYZ`` in
  degrees from USD's default (emission along stage -Z).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from . import schema
from .stage import LightError

__all__ = ["LIGHT_TYPES", "POINT_RADIUS_M", "photometry_values", "apply_gonio_light",
           "choose_light_type", "add_light", "default_light_path", "write_ies_translation",
           "author_shaping"]

#: ``light_type`` choices of :func:`add_light`.
LIGHT_TYPES = ("auto", "point", "sphere", "disk", "rect")
#: Radius [m] authored on point-like sphere lights (renderer hint; the solver uses the opening).
POINT_RADIUS_M = 0.01
_FORMAT_TOKENS = {"IES": "ies", "EULUMDAT": "eulumdat"}


# --------------------------------------------------------------------------- schema values
def photometry_values(photometry, asset_path: str | None, *, model: str | None = None,
                      tilt_deg: float = 0.0, multiplier: float = 1.0, kernel_degree: int = 0,
                      kernel_support: float = 0.0) -> dict:
    """Every ``GonioLightAPI`` attribute value (USD types) for ``photometry``."""
    from pxr import Gf, Sdf, Vt

    from radiosity.gonio import DEFAULT_MODEL

    p = photometry
    t = p.table
    tilt = p.tilt
    values = {
        "gonio:format": _FORMAT_TOKENS.get(p.format, "inline") if asset_path else "inline",
        "gonio:formatVersion": str(p.version),
        "gonio:photometricType": str(p.photometric_type),
        "gonio:symmetry": str(p.symmetry),
        "gonio:table:polarAngles": Vt.DoubleArray.FromNumpy(np.ascontiguousarray(t.polar_deg)),
        "gonio:table:planeAngles": Vt.DoubleArray.FromNumpy(np.ascontiguousarray(t.plane_deg)),
        "gonio:table:candela": Vt.DoubleArray.FromNumpy(np.ascontiguousarray(t.candela).ravel()),
        "gonio:table:periodic": bool(t.periodic),
        "gonio:table:rotation": Gf.Matrix3d(*[float(x) for x in np.asarray(t.rotation).ravel()]),
        "gonio:multiplier": float(multiplier),
        "gonio:file:candelaMultiplier": float(p.multiplier),
        "gonio:file:ballastFactor": float(p.ballast_factor),
        "gonio:ratedFlux": -1.0 if p.rated_lumens is None else float(p.rated_lumens),
        "gonio:flux": float(p.flux_lm),
        "gonio:candelaMax": float(p.candela_max),
        "gonio:opening": Gf.Vec3d(*[float(x) for x in p.opening_m]),
        "gonio:tilt:geometry": 0 if tilt is None else int(tilt.geometry),
        "gonio:tilt:angles": Vt.DoubleArray([] if tilt is None else
                                            [float(a) for a in tilt.angles_deg]),
        "gonio:tilt:factors": Vt.DoubleArray([] if tilt is None else
                                             [float(f) for f in tilt.factors]),
        "gonio:tilt:angle": float(tilt_deg),
        "gonio:model": model or DEFAULT_MODEL,
        "gonio:kernel:degree": int(kernel_degree),
        "gonio:kernel:support": float(kernel_support),
        "gonio:kernel:weights": Vt.DoubleArray([]),
        "gonio:igloo:resolution": 0,
    }
    if asset_path:
        values["gonio:file"] = Sdf.AssetPath(asset_path)
    return values


def apply_gonio_light(prim, photometry, asset_path: str | None, **options) -> None:
    """Apply ``GonioLightAPI`` to light ``prim`` and author every attribute from ``photometry``.

    ``asset_path`` is the photometric file as the edit layer should reference it (relative to
    the layer), or ``None`` for an inline table. ``options`` go to :func:`photometry_values`.
    """
    from pxr import UsdLux

    if not prim.HasAPI(UsdLux.LightAPI):
        raise LightError(f"{prim.GetPath()}: is a {prim.GetTypeName() or 'typeless prim'}, "
                         f"not a UsdLux light")
    schema.add_api(prim, schema.LIGHT_API)
    for name, value in photometry_values(photometry, asset_path, **options).items():
        schema.create_attr(prim, name, value)


# ------------------------------------------------------------------------------ light type
def choose_light_type(opening_m) -> tuple[str, dict]:
    """UsdLux type and its size inputs [m] for a luminous opening (width, length, height) [m]."""
    width, length, height = (float(x) for x in opening_m)
    a_w, a_l, a_h = abs(width), abs(length), abs(height)
    if max(a_w, a_l, a_h) == 0.0:
        return "point", {"radius": POINT_RADIUS_M}
    if a_h == 0.0:
        if width < 0 or length < 0:  # LM-63 round shapes carry negative signs
            return "disk", {"radius": max(a_w, a_l) / 2.0}
        if a_w > 0 and a_l > 0:
            return "rect", {"width": a_l, "height": a_w}
    return "sphere", {"radius": max(a_w, a_l, a_h) / 2.0}


_TYPE_NAMES = {"point": "SphereLight", "sphere": "SphereLight", "disk": "DiskLight",
               "rect": "RectLight"}


def _author_light_inputs(prim, kind: str, size_m: dict, meters_per_unit: float) -> None:
    from pxr import Gf, UsdLux

    light = UsdLux.LightAPI(prim)
    light.CreateIntensityAttr(1.0)
    light.CreateExposureAttr(0.0)
    light.CreateNormalizeAttr(True)
    light.CreateColorAttr(Gf.Vec3f(1.0, 1.0, 1.0))
    to_units = 1.0 / meters_per_unit
    if kind in ("point", "sphere"):
        sphere = UsdLux.SphereLight(prim)
        sphere.CreateRadiusAttr(size_m["radius"] * to_units)
        sphere.CreateTreatAsPointAttr(kind == "point")
    elif kind == "disk":
        UsdLux.DiskLight(prim).CreateRadiusAttr(size_m["radius"] * to_units)
    elif kind == "rect":
        rect = UsdLux.RectLight(prim)
        rect.CreateWidthAttr(size_m["width"] * to_units)
        rect.CreateHeightAttr(size_m["height"] * to_units)


def write_ies_translation(session, photometry, photometry_path) -> Path:
    """Write the IES LM-63-2002 translation of EULUMDAT ``photometry`` next to the session's
    edited layer as ``<stem>.ldt.ies`` (atomically; the same input gives the same bytes)."""
    from ..fileio import ensure_not_input
    from ..photometry.ies_write import photometry_to_ies, write_ies

    target = session.anchor_dir / f"{Path(photometry_path).stem}.ldt.ies"
    ensure_not_input(target, photometry_path)
    return write_ies(target, photometry_to_ies(photometry))


def author_shaping(prim, session, photometry, photometry_path) -> None:
    """``UsdLuxShapingAPI`` ``shaping:ies:file`` for renderers that know only UsdLux: the IES
    file itself, or the translation of a EULUMDAT file (:func:`write_ies_translation`)."""
    if photometry.format == "EULUMDAT":
        photometry_path = write_ies_translation(session, photometry, photometry_path)
    _author_shaping(prim, session.asset_path(photometry_path))


def _author_shaping(prim, asset_path: str) -> None:
    from pxr import Sdf, UsdLux

    shaping = UsdLux.ShapingAPI.Apply(prim)
    shaping.CreateShapingIesFileAttr(Sdf.AssetPath(asset_path))
    shaping.CreateShapingIesNormalizeAttr(False)
    shaping.CreateShapingIesAngleScaleAttr(0.0)


# ------------------------------------------------------------------------------- transform
def _vec3(values, what: str) -> np.ndarray:
    v = np.asarray(values, dtype=float).reshape(3)
    if not np.all(np.isfinite(v)):
        raise LightError(f"{what} must be three finite numbers, got {tuple(values)}")
    return v


def _default_rotation(up_axis: str) -> np.ndarray:
    """Column-vector rotation of a light hanging straight down in stage space."""
    if up_axis == "Y":  # rotateX(-90): local -Z -> stage -Y
        return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    return np.eye(3)


def _shortest_arc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from pxr import Gf

    rot = Gf.Rotation(Gf.Vec3d(*a.tolist()), Gf.Vec3d(*b.tolist()))
    m = Gf.Matrix4d().SetRotate(rot)
    return np.array([[m[r][c] for c in range(3)] for r in range(3)]).T  # row-vector -> column


def _author_transform(prim, stage, *, position, aim, rotate, time_parent) -> None:
    from pxr import Gf, UsdGeom

    up = str(UsdGeom.GetStageUpAxis(stage))
    xf = UsdGeom.Xformable(prim)
    parent = UsdGeom.Xformable(prim.GetParent()) if prim.GetParent() else None
    parent_world = Gf.Matrix4d(1.0)
    if parent is not None and prim.GetParent().IsA(UsdGeom.Xformable):
        parent_world = parent.ComputeLocalToWorldTransform(time_parent)
    identity_parent = Gf.IsClose(parent_world, Gf.Matrix4d(1.0), 1e-12)
    pos = np.zeros(3) if position is None else _vec3(position, "--position")

    xf.ClearXformOpOrder()
    if rotate is not None:
        angles = _vec3(rotate, "--rotate")
        if identity_parent:
            xf.AddTranslateOp().Set(Gf.Vec3d(*pos.tolist()))
            xf.AddRotateXYZOp().Set(Gf.Vec3f(*angles.tolist()))
            return
        world = Gf.Matrix4d(1.0)
        for axis, angle in zip(((1, 0, 0), (0, 1, 0), (0, 0, 1)), angles):
            world = world * Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(*axis), float(angle)))
        world.SetTranslateOnly(Gf.Vec3d(*pos.tolist()))
    else:
        base = _default_rotation(up)
        if aim is None:
            if identity_parent:
                xf.AddTranslateOp().Set(Gf.Vec3d(*pos.tolist()))
                if up == "Y":
                    xf.AddRotateXOp(opSuffix="orientToStageUpAxis").Set(-90.0)
                return
            rot = base
        else:
            target = _vec3(aim, "--aim")
            d = target - pos
            if np.linalg.norm(d) == 0:
                raise LightError("--aim point coincides with the light position")
            down = base @ np.array([0.0, 0.0, -1.0])
            rot = _shortest_arc(down, d / np.linalg.norm(d)) @ base
        world = Gf.Matrix4d(1.0)
        for r in range(3):
            for c in range(3):
                world[r, c] = float(rot[c, r])  # row-vector form: rows are local axes
        world.SetTranslateOnly(Gf.Vec3d(*pos.tolist()))
        if identity_parent:
            xf.AddTranslateOp().Set(Gf.Vec3d(*pos.tolist()))
            xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(
                world.ExtractRotationQuat().GetNormalized())
            return
    xf.AddTransformOp().Set(world * parent_world.GetInverse())


# ------------------------------------------------------------------------------ add a light
def default_light_path(stage, photometry_path: str | os.PathLike) -> str:
    """``/<defaultPrim>/Lights/<file stem>`` (``/Lights/...`` without a defaultPrim), made
    unique with ``_1``, ``_2``... when taken."""
    from pxr import Tf

    default = stage.GetDefaultPrim()
    root = str(default.GetPath()) if default else ""
    name = Tf.MakeValidIdentifier(Path(photometry_path).stem) or "Luminaire"
    base = f"{root}/Lights/{name}"
    path, n = base, 0
    while stage.GetPrimAtPath(path):
        n += 1
        path = f"{base}_{n}"
    return path


def add_light(session, photometry_path: str | os.PathLike, *, prim_path: str | None = None,
              position=None, aim=None, rotate=None, model: str | None = None,
              light_type: str = "auto", tilt_deg: float = 0.0, multiplier: float = 1.0):
    """Create (or update) a measured light in ``session`` (an :class:`~usdgonio.usd.stage.EditSession`).

    Returns ``(prim, warnings)``. A prim that exists must be a UsdLux light (its type is kept;
    its transform changes only if ``position``, ``aim`` or ``rotate`` is given). Raises
    :class:`LightError` / :class:`~usdgonio.errors.PhotometryError` with one-line messages.
    """
    from pxr import Sdf, Usd, UsdGeom, UsdLux

    from ..photometry import read_photometry

    if light_type not in LIGHT_TYPES:
        raise LightError(f"unknown light type {light_type!r}; choose one of {', '.join(LIGHT_TYPES)}")
    if aim is not None and rotate is not None:
        raise LightError("give --aim or --rotate, not both")
    stage = session.stage
    photometry_path = Path(photometry_path)
    if not photometry_path.is_file():
        raise LightError(f"{photometry_path}: no such photometric file")
    photometry = read_photometry(photometry_path)
    warnings = [f"{photometry_path}: {text}" for text in photometry.warnings]
    if model is not None:
        from radiosity.gonio import MODEL_NAMES

        if model not in MODEL_NAMES:
            raise LightError(f"unknown model {model!r}; choose one of {', '.join(MODEL_NAMES)}")

    path = prim_path or default_light_path(stage, photometry_path)
    if not Sdf.Path.IsValidPathString(path) or not Sdf.Path(path).IsAbsolutePath() \
            or not Sdf.Path(path).IsPrimPath():
        raise LightError(f"{path}: not an absolute prim path")
    sdf_path = Sdf.Path(path)
    prim = stage.GetPrimAtPath(sdf_path)
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    kind, size_m = choose_light_type(photometry.opening_m)
    if light_type != "auto":
        if light_type in ("point", "sphere") and kind in ("point", "sphere"):
            kind = light_type
        elif light_type != kind:
            biggest = max(abs(x) for x in photometry.opening_m)
            size_m = {"point": {"radius": POINT_RADIUS_M},
                      "sphere": {"radius": max(biggest / 2, POINT_RADIUS_M)},
                      "disk": {"radius": max(biggest / 2, POINT_RADIUS_M)},
                      "rect": {"width": max(abs(photometry.opening_m[1]), 2 * POINT_RADIUS_M),
                               "height": max(abs(photometry.opening_m[0]), 2 * POINT_RADIUS_M)},
                      }[light_type]
            kind = light_type
    created = not prim
    if prim:
        if not prim.HasAPI(UsdLux.LightAPI):
            raise LightError(f"{path}: exists and is a {prim.GetTypeName() or 'typeless prim'}, "
                             f"not a UsdLux light")
    else:
        for ancestor in reversed(sdf_path.GetParentPath().GetPrefixes()):
            if not stage.GetPrimAtPath(ancestor):
                UsdGeom.Xform.Define(stage, ancestor)
            elif not stage.GetPrimAtPath(ancestor).IsA(UsdGeom.Xformable):
                raise LightError(f"{path}: parent {ancestor} is not transformable")
        prim = stage.DefinePrim(sdf_path, _TYPE_NAMES[kind])
        _author_light_inputs(prim, kind, size_m, mpu)
    asset = session.asset_path(photometry_path)
    apply_gonio_light(prim, photometry, asset, model=model, tilt_deg=tilt_deg,
                      multiplier=multiplier)
    author_shaping(prim, session, photometry, photometry_path)
    if created or position is not None or aim is not None or rotate is not None:
        _author_transform(prim, stage, position=position, aim=aim, rotate=rotate,
                          time_parent=Usd.TimeCode.Default())
    return prim, warnings
