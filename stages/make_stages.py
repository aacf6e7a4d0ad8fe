"""Author the example stages of ``usdgonio solve`` (run from anywhere; rewrites them in place).

    python stages/make_stages.py [NAME.usda ...]

* ``room_downlight.usda`` — a 4 x 3 x 2.7 m room (metres, Z-up) with a table, one measured
  recessed downlight (Halo H7t R-30, ``photometry/rp_soft_arrow.ies``) and a camera: the
  README's main command.
* ``office.usda`` — an office like Fig. 8 of Albin & Péroche (WSCG 2003): a desk under a
  directional (up/down, linear) luminaire, BEGA 50804K3 (``photometry/arnoldusd_profile_BEGA_50804K3.ies``),
  in centimetres, Y-up (the Maya / Houdini default) to exercise the unit conversion.
* ``slater_room.usda`` — a Slater-like empty room, 6 x 6 x 3 m, nine ceiling downlights (ERCO,
  ``photometry/rp_defined_diffuse.ies``), reflectances walls 0.3, floor 0.2, ceiling 0.7
  (UsdPreviewSurface diffuseColor), and a 13 x 13 ``GonioSensorGrid`` at 0.75 m.
* ``linear_near_wall.usda`` — the BEGA linear up/down luminaire 0.2 m from a wall (its near
  field: an area source there).
* ``daylit_room.usda`` — a room lit only through a window by a ``DomeLight`` with a lat-long
  overcast sky (``textures/sky_overcast.exr``, written here), the window a ``PortalLight`` of
  the dome's ``portals``.
* ``emissive_panel.usda`` — a room lit only by an emissive ceiling panel (``MeshLightAPI``).

Geometry and materials are written with ``pxr``; lights with the project's own
:func:`usdgonio.usd.add_light` (an in-place :class:`usdgonio.usd.EditSession`), so the asset paths
are relative (``./photometry/...``). Meshes are split into quads of about 0.5 m so that the
per-vertex preview colours show the light's shape. The photometry files come from
tobspr/RenderPipeline (MIT) and Autodesk/arnold-usd (Apache-2.0); see
``/work/shared/photometry/SOURCES.md``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import usdgonio  # noqa: E402,F401  (registers the schema plugin before pxr is used)
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt  # noqa: E402

from radiosity.atomic import atomic_path  # noqa: E402
from usdgonio.usd import EditSession, add_light  # noqa: E402

PHOTOMETRY = HERE / "photometry"


# ------------------------------------------------------------------------------ geometry
def quad_grid(origin, edge_u, edge_v, n_u: int, n_v: int):
    """Points (n_u+1)(n_v+1) and quads (counts, indices) of the parallelogram
    ``origin + s edge_u + t edge_v``; front normal ``edge_u x edge_v`` (right-handed)."""
    o, eu, ev = (np.asarray(a, float) for a in (origin, edge_u, edge_v))
    s, t = np.meshgrid(np.linspace(0, 1, n_u + 1), np.linspace(0, 1, n_v + 1), indexing="ij")
    pts = o + s.reshape(-1, 1) * eu + t.reshape(-1, 1) * ev
    idx = np.arange((n_u + 1) * (n_v + 1)).reshape(n_u + 1, n_v + 1)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    return pts, quads


def merge(parts):
    pts, quads, off = [], [], 0
    for p, q in parts:
        pts.append(p)
        quads.append(q + off)
        off += len(p)
    return np.concatenate(pts), np.concatenate(quads)


def box(lo, hi, step: float, inward: bool = False):
    """The six faces of an axis-aligned box as quads of about ``step``; normals outward (or
    inward)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dx, dy, dz = np.diag(hi - lo)
    faces = [(lo, dy, dx), (lo + dz, dx, dy), (lo, dx, dz), (lo + dy, dz, dx), (lo, dz, dy),
             (lo + dx, dy, dz)]
    parts = []
    for o, eu, ev in faces:
        if inward:
            eu, ev = ev, eu
        n_u = max(1, round(np.linalg.norm(eu) / step))
        n_v = max(1, round(np.linalg.norm(ev) / step))
        parts.append(quad_grid(o, eu, ev, n_u, n_v))
    return parts


def define_mesh(stage, path: str, points, quads, material=None, double_sided: bool = False):
    mesh = UsdGeom.Mesh.Define(stage, path)
    pts = np.asarray(points, float)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4] * len(quads)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads.reshape(-1).astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(bool(double_sided))
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*pts.min(0).tolist()),
                                         Gf.Vec3f(*pts.max(0).tolist())]))
    if material is not None:
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    return mesh


def define_material(stage, path: str, reflectance: float, tint=(1.0, 1.0, 1.0)):
    """A UsdPreviewSurface whose diffuseColor has luminance ``reflectance`` (grey x tint)."""
    tint = np.asarray(tint, float)
    rgb = reflectance * tint / float(np.dot([0.2126, 0.7152, 0.0722], tint))
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*rgb.tolist()))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


def define_camera(stage, path: str, eye, target, up, focal_mm: float = 18.0):
    """A perspective camera at ``eye`` looking at ``target`` (stage units)."""
    cam = UsdGeom.Camera.Define(stage, path)
    m = Gf.Matrix4d().SetLookAt(Gf.Vec3d(*eye), Gf.Vec3d(*target), Gf.Vec3d(*up)).GetInverse()
    cam.AddTransformOp().Set(m)
    cam.CreateFocalLengthAttr(focal_mm)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.01, 1e6))
    return cam


def new_stage(doc: str, default_prim: str, meters_per_unit: float, up_axis: str):
    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    layer.documentation = doc
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    UsdGeom.SetStageUpAxis(stage, up_axis)
    root = UsdGeom.Xform.Define(stage, f"/{default_prim}")
    Usd.ModelAPI(root.GetPrim()).SetKind("assembly")
    stage.SetDefaultPrim(root.GetPrim())
    return stage


def save(stage, path: Path) -> None:
    with atomic_path(path) as tmp:
        if not stage.GetRootLayer().Export(str(tmp)):
            raise SystemExit(f"cannot write {path}")


def lights(path: Path, specs) -> None:
    """Add measured lights with the project's API (in place, relative asset paths)."""
    with EditSession(path, in_place=True) as session:
        for spec in specs:
            _, warns = add_light(session, spec.pop("photometry"), **spec)
            for w in warns:
                print(f"warning: {w}")


# ------------------------------------------------------------------------------- stages
def room_downlight(path: Path) -> None:
    stage = new_stage("A 4 x 3 x 2.7 m room with a table and one measured recessed downlight "
                      "(Halo H7t R-30, 797 lm): the main example of usdgonio solve.",
                      "Room", 1.0, "Z")
    looks = "/Room/Looks"
    white = define_material(stage, f"{looks}/Ceiling", 0.8)
    wall = define_material(stage, f"{looks}/Wall", 0.6, (1.0, 0.95, 0.85))
    floor = define_material(stage, f"{looks}/Floor", 0.3, (0.9, 0.7, 0.5))
    wood = define_material(stage, f"{looks}/Table", 0.4, (0.8, 0.55, 0.35))
    parts = box([0, 0, 0], [4, 3, 2.7], 0.5, inward=True)
    define_mesh(stage, "/Room/Geom/Floor", *parts[0], floor)
    define_mesh(stage, "/Room/Geom/Ceiling", *parts[1], white)
    define_mesh(stage, "/Room/Geom/Walls", *merge(parts[2:]), wall)
    define_mesh(stage, "/Room/Geom/Table", *merge(box([1.3, 1.0, 0.0], [2.3, 1.8, 0.75], 0.25)),
                wood)
    define_camera(stage, "/Room/Camera", (3.85, 0.15, 2.2), (1.6, 1.8, 0.5), (0, 0, 1), 16.0)
    save(stage, path)
    lights(path, [dict(photometry=PHOTOMETRY / "rp_soft_arrow.ies", prim_path="/Room/Lights/Downlight",
                       position=(2.0, 1.5, 2.69))])


def office(path: Path) -> None:
    cm = 100.0
    stage = new_stage("An office like Fig. 8 of Albin & Peroche (WSCG 2003): a desk under a "
                      "directional up/down linear pendant (BEGA 50804K3); centimetres, Y-up.",
                      "Office", 0.01, "Y")

    def yup(parts):  # author in Z-up metres, store in Y-up centimetres: (x, y, z) -> (x, z, -y)
        return [(np.column_stack([p[:, 0], p[:, 2], -p[:, 1]]) * cm, q) for p, q in parts]

    looks = "/Office/Looks"
    white = define_material(stage, f"{looks}/Ceiling", 0.75)
    wall = define_material(stage, f"{looks}/Wall", 0.5)
    floor = define_material(stage, f"{looks}/Floor", 0.25, (0.8, 0.8, 0.9))
    desk = define_material(stage, f"{looks}/Desk", 0.45, (0.9, 0.75, 0.55))
    parts = yup(box([0, 0, 0], [4, 3, 2.8], 0.5, inward=True))
    define_mesh(stage, "/Office/Geom/Floor", *parts[0], floor)
    define_mesh(stage, "/Office/Geom/Ceiling", *parts[1], white)
    define_mesh(stage, "/Office/Geom/Walls", *merge(parts[2:]), wall)
    top = yup(box([1.2, 1.1, 0.72], [2.8, 1.9, 0.75], 0.2))
    legs = [yup(box([x, y, 0.0], [x + 0.05, y + 0.05, 0.72], 0.2))
            for x in (1.25, 2.70) for y in (1.15, 1.80)]
    define_mesh(stage, "/Office/Geom/Desk/Top", *merge(top), desk)
    define_mesh(stage, "/Office/Geom/Desk/Legs", *merge([p for leg in legs for p in leg]), desk)
    # a Y-up camera, stage units
    define_camera(stage, "/Office/Camera", (385, 210, -15), (170, 50, -170), (0, 1, 0), 16.0)
    save(stage, path)
    # the luminaire hangs 1.25 m above the desk (2.0 m above the floor), its C0 along the desk
    lights(path, [dict(photometry=PHOTOMETRY / "arnoldusd_profile_BEGA_50804K3.ies",
                       prim_path="/Office/Lights/Pendant", position=(200.0, 200.0, -150.0))])


def slater_room(path: Path) -> None:
    stage = new_stage("A Slater-like empty room, 6 x 6 x 3 m, nine ceiling downlights (ERCO), "
                      "reflectances walls 0.3 / floor 0.2 / ceiling 0.7, a 13 x 13 calculation "
                      "grid at 0.75 m.", "Room", 1.0, "Z")
    looks = "/Room/Looks"
    parts = box([0, 0, 0], [6, 6, 3], 0.5, inward=True)
    define_mesh(stage, "/Room/Geom/Floor", *parts[0], define_material(stage, f"{looks}/Floor", 0.2))
    define_mesh(stage, "/Room/Geom/Ceiling", *parts[1],
                define_material(stage, f"{looks}/Ceiling", 0.7))
    define_mesh(stage, "/Room/Geom/Walls", *merge(parts[2:]),
                define_material(stage, f"{looks}/Wall", 0.3))
    xs = np.linspace(0.3, 5.7, 13)
    gx, gy = np.meshgrid(xs, xs, indexing="xy")
    pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.75)])
    grid = stage.DefinePrim("/Room/Grid", "GonioSensorGrid")
    grid.CreateAttribute("points", Sdf.ValueTypeNames.Point3fArray).Set(
        Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    normals = grid.CreateAttribute("normals", Sdf.ValueTypeNames.Normal3fArray)
    normals.Set(Vt.Vec3fArray.FromNumpy(np.tile([0, 0, 1], (len(pts), 1)).astype(np.float32)))
    normals.SetMetadata("interpolation", UsdGeom.Tokens.vertex)
    grid.CreateAttribute("extent", Sdf.ValueTypeNames.Float3Array).Set(
        Vt.Vec3fArray([Gf.Vec3f(*pts.min(0).tolist()), Gf.Vec3f(*pts.max(0).tolist())]))
    define_camera(stage, "/Room/Camera", (5.8, 0.2, 2.6), (2.5, 3.5, 0.6), (0, 0, 1), 14.0)
    save(stage, path)
    lights(path, [dict(photometry=PHOTOMETRY / "rp_defined_diffuse.ies",
                       prim_path=f"/Room/Lights/L{i}{j}", position=(1.0 + 2 * i, 1.0 + 2 * j, 2.99))
                  for i in range(3) for j in range(3)])


def linear_near_wall(path: Path) -> None:
    stage = new_stage("A 4 x 3 x 2.7 m room whose linear up/down luminaire (BEGA 50804K3, "
                      "0.6 m opening) hangs 0.2 m from a wall: the wall is in its near field.",
                      "Room", 1.0, "Z")
    looks = "/Room/Looks"
    parts = box([0, 0, 0], [4, 3, 2.7], 0.25, inward=True)
    define_mesh(stage, "/Room/Geom/Floor", *parts[0], define_material(stage, f"{looks}/Floor", 0.3))
    define_mesh(stage, "/Room/Geom/Ceiling", *parts[1],
                define_material(stage, f"{looks}/Ceiling", 0.8))
    define_mesh(stage, "/Room/Geom/Walls", *merge(parts[2:]),
                define_material(stage, f"{looks}/Wall", 0.6))
    define_camera(stage, "/Room/Camera", (3.6, 2.6, 1.6), (0.6, 0.4, 1.6), (0, 0, 1), 14.0)
    save(stage, path)
    # its length (local Y: the file's width, 0.6 m) runs along the wall x = 0, 0.2 m from it
    lights(path, [dict(photometry=PHOTOMETRY / "arnoldusd_profile_BEGA_50804K3.ies",
                       prim_path="/Room/Lights/Linear", position=(0.2, 1.5, 2.2))])


def _write_sky(path: Path, w: int = 128, h: int = 64) -> None:
    """A lat-long overcast sky: the CIE overcast gradient (1 + 2 sin(altitude)) / 3 above the
    horizon, a ground of 0.2 below (relative luminance, linear float EXR)."""
    import OpenImageIO as oiio

    alt = np.pi / 2 - (np.arange(h) + 0.5) * np.pi / h
    rel = np.where(alt > 0, (1 + 2 * np.sin(alt)) / 3, 0.2)
    img = np.repeat(np.repeat(rel[:, None, None], w, axis=1), 3, axis=2).astype(np.float32)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(w, h, 3, oiio.FLOAT))
    out.write_image(img)
    out.close()


#: daylit_room's window in its y = 0 wall [m]: x from, x to, z from, z to.
DAYLIT_WINDOW = (1.5, 3.5, 0.9, 2.3)


def window_illuminance(sky, x, nu: int, nv: int):
    """Illuminance [lux] at upward-facing points ``x`` (k, 3) [m] inside daylit_room from
    ``sky`` (a dome light read by ``usdgonio.usd.read_lights``) seen through its window alone,
    nothing else in the way: the midpoint sum E = sum L(w) cos(theta_s) cos(theta_w) dA / r^2
    over ``nu`` x ``nv`` cells of the opening (the independent reference of the portal tests)."""
    import numpy as np

    x0, x1, z0, z1 = DAYLIT_WINDOW
    wu, wv = np.meshgrid(x0 + (x1 - x0) * (np.arange(nu) + 0.5) / nu,
                         z0 + (z1 - z0) * (np.arange(nv) + 0.5) / nv, indexing="ij")
    pw = np.column_stack([wu.ravel(), np.zeros(wu.size), wv.ravel()])
    da = (x1 - x0) * (z1 - z0) / wu.size
    out = []
    for p in np.asarray(x, float).reshape(-1, 3):
        d = pw - p
        r = np.linalg.norm(d, axis=1)
        w = d / r[:, None]
        out.append(float(np.sum(sky.luminance(w) * w[:, 2] * np.abs(w[:, 1]) / r ** 2) * da))
    return np.array(out)


def daylit_room(path: Path) -> None:
    from pxr import UsdLux

    stage = new_stage("A 5 x 4 x 2.8 m room lit only by daylight through a 2 x 1.4 m window: "
                      "a DomeLight with a lat-long overcast sky (zenith 3000 cd/m2).",
                      "Room", 1.0, "Z")
    looks = "/Room/Looks"
    parts = box([0, 0, 0], [5, 4, 2.8], 0.25, inward=True)
    define_mesh(stage, "/Room/Geom/Floor", *parts[0], define_material(stage, f"{looks}/Floor", 0.3))
    define_mesh(stage, "/Room/Geom/Ceiling", *parts[1],
                define_material(stage, f"{looks}/Ceiling", 0.8))
    wall = define_material(stage, f"{looks}/Wall", 0.6)
    # the y = 0 wall around the 2 x 1.4 m window (DAYLIT_WINDOW), facing +y (inward)
    wx0, wx1, wz0, wz1 = DAYLIT_WINDOW
    south = [quad_grid((x0, 0.0, z0), (0.0, 0.0, z1 - z0), (x1 - x0, 0.0, 0.0),
                       max(1, round((z1 - z0) / 0.25)), max(1, round((x1 - x0) / 0.25)))
             for x0, x1, z0, z1 in ((0.0, 5.0, 0.0, wz0), (0.0, 5.0, wz1, 2.8),
                                    (0.0, wx0, wz0, wz1), (wx1, 5.0, wz0, wz1))]
    define_mesh(stage, "/Room/Geom/Walls", *merge(south + parts[3:]), wall)
    define_camera(stage, "/Room/Camera", (4.8, 3.8, 2.2), (2.5, 0.5, 0.8), (0, 0, 1), 14.0)
    (HERE / "textures").mkdir(exist_ok=True)
    _write_sky(HERE / "textures" / "sky_overcast.exr")
    dome = UsdLux.DomeLight.Define(stage, "/Room/Lights/Sky")
    dome.CreateIntensityAttr(3000.0)
    dome.CreateTextureFileAttr(Sdf.AssetPath("./textures/sky_overcast.exr"))
    dome.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
    UsdGeom.Xformable(dome).AddRotateXOp().Set(90.0)  # the dome's +Y pole to the stage's +Z
    # a portal matching the window: its local XY plane is the opening (width along x, height
    # along z), its -Z (the direction it transmits) points into the room (+y)
    portal = UsdLux.PortalLight.Define(stage, "/Room/Lights/Window")
    portal.CreateWidthAttr(2.0)
    portal.CreateHeightAttr(1.4)
    UsdGeom.Xformable(portal).AddTranslateOp().Set(Gf.Vec3d(2.5, 0.0, 1.6))
    UsdGeom.Xformable(portal).AddRotateXOp().Set(90.0)
    dome.CreatePortalsRel().AddTarget(portal.GetPath())
    save(stage, path)


def emissive_panel(path: Path) -> None:
    from pxr import UsdLux

    stage = new_stage("A 4 x 4 x 2.7 m room lit only by a 1.2 x 0.6 m emissive ceiling panel "
                      "(a MeshLightAPI mesh of 1500 cd/m2).", "Room", 1.0, "Z")
    looks = "/Room/Looks"
    parts = box([0, 0, 0], [4, 4, 2.7], 0.25, inward=True)
    define_mesh(stage, "/Room/Geom/Floor", *parts[0], define_material(stage, f"{looks}/Floor", 0.3))
    define_mesh(stage, "/Room/Geom/Ceiling", *parts[1],
                define_material(stage, f"{looks}/Ceiling", 0.8))
    define_mesh(stage, "/Room/Geom/Walls", *merge(parts[2:]),
                define_material(stage, f"{looks}/Wall", 0.6))
    define_mesh(stage, "/Room/Geom/Table", *merge(box([1.5, 1.6, 0.0], [2.5, 2.4, 0.75], 0.25)),
                define_material(stage, f"{looks}/Table", 0.4, (0.8, 0.55, 0.35)))
    # the panel, 1 cm under the ceiling, facing down
    pts, quads = quad_grid(np.array([1.4, 1.7, 2.69]), np.array([0.0, 0.6, 0.0]),
                           np.array([1.2, 0.0, 0.0]), 2, 4)
    panel = define_mesh(stage, "/Room/Geom/Panel", pts, quads,
                        define_material(stage, f"{looks}/Panel", 0.8))
    UsdLux.MeshLightAPI.Apply(panel.GetPrim())
    UsdLux.LightAPI(panel.GetPrim()).CreateIntensityAttr(1500.0)
    define_camera(stage, "/Room/Camera", (3.85, 0.15, 2.2), (1.8, 2.0, 0.5), (0, 0, 1), 14.0)
    save(stage, path)


def without_portals(stage_path: Path, out_path: Path) -> Path:
    """A root layer at ``out_path`` over ``stage_path`` in which every DomeLight's ``portals``
    is explicitly empty (the hemisphere quadrature; ``bench/dome/daylit_room.py``). The root
    layer's metrics are copied (``research/usd.md`` §3: composition does not carry them)."""
    src = Sdf.Layer.FindOrOpen(str(stage_path))
    layer = Sdf.Layer.CreateNew(str(out_path))
    for key in ("metersPerUnit", "upAxis", "defaultPrim"):
        if src.pseudoRoot.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, src.pseudoRoot.GetInfo(key))
    layer.subLayerPaths.append(str(stage_path))
    layer.Save()
    stage = Usd.Stage.Open(layer)
    for prim in stage.Traverse():
        if prim.GetTypeName() in ("DomeLight", "DomeLight_1"):
            prim.GetRelationship("portals").SetTargets([])
    layer.Save()
    return Path(out_path)


STAGES = {"room_downlight.usda": room_downlight, "office.usda": office,
          "slater_room.usda": slater_room, "linear_near_wall.usda": linear_near_wall,
          "daylit_room.usda": daylit_room, "emissive_panel.usda": emissive_panel}


def main() -> None:
    names = sys.argv[1:] or list(STAGES)  # e.g. `python3 stages/make_stages.py office.usda`
    for name in names:
        STAGES[name](HERE / name)
        print(f"wrote {HERE / name}")


if __name__ == "__main__":
    main()
