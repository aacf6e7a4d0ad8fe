"""Generate production-like dirty USD stages for ``bench/assets`` (10^4 .. 10^6 triangles).

    python bench/assets/make_scenes.py [--out DIR] [--sizes 1e4,1e5,1e6]

Each stage ``dirty_<N>.usdc`` (and the Y-up centimetre variant ``dirty_<N>_ycm.usdc``, the same
physical scene authored as Maya/Houdini would) holds, in a 20 x 20 m area:

* a floor (one quad grid, metres);
* a "hero" mesh (~30 % of the triangles: a dense displaced sphere, quads, catmullClark, so it is
  read as its cage) intersecting a box;
* many unique props (~40 %): displaced spheres, open cylinders (open shells), tori, boxes,
  placed so that some intersect each other;
* instanced props (~30 %): prototypes in a separate layer ``dirty_<N>_props.usdc``, referenced
  several times, half of them ``instanceable = true`` (instance proxies), half plain references;
* dirt in every mesh: duplicated faces, overlapping coplanar faces, zero-area triangles (repeated
  index and collinear points), needle triangles, non-manifold fans (3-6 fins on one edge);
* one measured downlight 3 m above the floor, added with ``usdgonio light add`` (Halo H7t R-30
  downlight, ``/work/shared/photometry/ies/rp_soft_arrow.ies``).

``teapot.usda`` references the CC0 Teapot of ``/work/shared/assets/Teapot`` (``Fancy`` model
variant; Y-up, metres) on a 2 x 2 m floor with a downlight 1.2 m above it.

Deterministic (seeded); the files are written next to each other so references are relative.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt  # noqa: E402

PHOTOMETRY = Path("/work/shared/photometry/ies/rp_soft_arrow.ies")
TEAPOT = Path("/work/shared/assets/Teapot/Teapot.usd")
LIGHT_HEIGHT = 3.0  # m above the floor (dirty scenes)


# ------------------------------------------------------------------ shapes (metres, Z-up)
def grid_quads(nu: int, nv: int, wrap_u: bool = False) -> np.ndarray:
    """Quads of an (nu+1) x (nv+1) vertex lattice (``wrap_u``: the u direction is periodic)."""
    cols = nu if wrap_u else nu + 1
    idx = np.arange(cols * (nv + 1)).reshape(cols, nv + 1)
    nxt = np.roll(idx, -1, axis=0) if wrap_u else idx[1:]
    cur = idx if wrap_u else idx[:-1]
    return np.stack([cur[:, :-1], nxt[:, :-1], nxt[:, 1:], cur[:, 1:]], -1).reshape(-1, 4)


def plane(size: float, n: int):
    s = np.linspace(-size / 2, size / 2, n + 1)
    u, v = np.meshgrid(s, s, indexing="ij")
    pts = np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)])
    return pts, grid_quads(n, n)


def sphere(radius: float, n_quads: int, rng, bumps: float = 0.0):
    """UV sphere (poles collapse to rings of coincident points: zero-area quads, as many
    production exports have), radially displaced by ``bumps`` x radius of smooth noise."""
    nv = max(4, int(np.sqrt(n_quads / 2)))
    nu = max(6, n_quads // nv)
    th = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    ph = np.linspace(0, np.pi, nv + 1)
    t, p = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(p) * np.cos(t), np.sin(p) * np.sin(t), -np.cos(p)], -1).reshape(-1, 3)
    r = radius * np.ones(len(d))
    if bumps:
        k = rng.normal(size=(6, 3)) * 3
        r *= 1 + bumps * np.sin(d @ k.T + rng.uniform(0, 6, 6)).mean(axis=1)
    return d * r[:, None], grid_quads(nu, nv, wrap_u=True)


def cylinder(radius: float, height: float, n_quads: int):
    """Open tube (no caps): an open shell."""
    nv = max(1, int(np.sqrt(n_quads / 6)))
    nu = max(6, n_quads // nv)
    th = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    z = np.linspace(0, height, nv + 1)
    t, zz = np.meshgrid(th, z, indexing="ij")
    pts = np.column_stack([radius * np.cos(t).ravel(), radius * np.sin(t).ravel(), zz.ravel()])
    return pts, grid_quads(nu, nv, wrap_u=True)


def torus(r_major: float, r_minor: float, n_quads: int):
    nv = max(6, int(np.sqrt(n_quads / 3)))
    nu = max(6, n_quads // nv)
    a = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    b = np.linspace(0, 2 * np.pi, nv + 1)
    A, B = np.meshgrid(a, b, indexing="ij")
    rr = r_major + r_minor * np.cos(B)
    pts = np.column_stack([(rr * np.cos(A)).ravel(), (rr * np.sin(A)).ravel(),
                           (r_minor * np.sin(B)).ravel() + r_minor])
    return pts, grid_quads(nu, nv, wrap_u=True)


def box(size, n_quads: int):
    """Closed box of six quad grids (vertices not shared between sides: open seams, like
    exported hard-edged models)."""
    sx, sy, sz = size
    n = max(1, int(np.sqrt(n_quads / 6)))
    pts, quads = [], []
    lo = np.array([-sx / 2, -sy / 2, 0.0])
    axes = [(np.array([0, sy, 0.]), np.array([sx, 0, 0.]), lo),
            (np.array([sx, 0, 0.]), np.array([0, sy, 0.]), lo + [0, 0, sz]),
            (np.array([sx, 0, 0.]), np.array([0, 0, sz]), lo),
            (np.array([0, 0, sz]), np.array([sx, 0, 0.]), lo + [0, sy, 0]),
            (np.array([0, 0, sz]), np.array([0, sy, 0.]), lo),
            (np.array([0, sy, 0.]), np.array([0, 0, sz]), lo + [sx, 0, 0])]
    off = 0
    s = np.linspace(0, 1, n + 1)
    u, v = np.meshgrid(s, s, indexing="ij")
    for eu, ev, o in axes:
        p = o + u.reshape(-1, 1) * eu + v.reshape(-1, 1) * ev
        pts.append(p)
        quads.append(grid_quads(n, n) + off)
        off += len(p)
    return np.concatenate(pts), np.concatenate(quads)


# ------------------------------------------------------------------------------- dirt
def dirty(pts: np.ndarray, quads: np.ndarray, rng, rate: float = 0.01):
    """Add production dirt; returns ``(points, faceVertexCounts, faceVertexIndices)``.

    duplicated faces, overlapping coplanar copies (shifted in-plane), zero-area triangles
    (repeated index; collinear points), needles, non-manifold fans of 3-6 fins on one edge.
    """
    pts = [pts]
    n0 = len(pts[0])
    faces: list[np.ndarray] = [quads]
    tris: list[np.ndarray] = []
    k = max(1, int(rate * len(quads)))
    pick = rng.choice(len(quads), size=min(k, len(quads)), replace=False)
    faces.append(quads[pick])                                       # duplicated faces
    q = quads[rng.choice(len(quads), size=min(k, len(quads)), replace=False)]
    P = pts[0][q]
    shift = 0.3 * (P[:, 1] - P[:, 0])[:, None, :]                   # in-plane: overlapping
    pts.append((P + shift).reshape(-1, 3))
    faces.append(n0 + np.arange(4 * len(q)).reshape(-1, 4))
    n1 = n0 + 4 * len(q)
    a = quads[pick, 0]
    b = quads[pick, 1]
    tris.append(np.column_stack([a, a, b]))                         # repeated index
    mid = 0.5 * (pts[0][a] + pts[0][b])
    pts.append(mid)
    tris.append(np.column_stack([a, b, n1 + np.arange(len(a))]))    # collinear: zero area
    n2 = n1 + len(a)
    c = quads[pick, 2]
    far = pts[0][a] + 1e-5 * (pts[0][c] - pts[0][a])
    pts.append(far)
    tris.append(np.column_stack([b, c, n2 + np.arange(len(a))]))    # needle (1e-5 wide)
    n3 = n2 + len(a)
    fans = max(1, k // 4)
    e = quads[rng.choice(len(quads), size=fans), :2]
    nf = rng.integers(3, 7, size=fans)
    base = pts[0][e].mean(axis=1)
    ln = np.linalg.norm(pts[0][e[:, 1]] - pts[0][e[:, 0]], axis=1)
    fin_of = np.repeat(np.arange(fans), nf)
    d = rng.normal(size=(len(fin_of), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts.append(base[fin_of] + d * ln[fin_of, None])
    tris.append(np.column_stack([e[fin_of, 0], e[fin_of, 1], n3 + np.arange(len(fin_of))]))
    allq = np.concatenate(faces)
    allt = np.concatenate(tris)
    counts = np.concatenate([np.full(len(allq), 4), np.full(len(allt), 3)])
    indices = np.concatenate([allq.ravel(), allt.ravel()])
    return np.concatenate(pts), counts, indices


def rotation(rng) -> np.ndarray:
    a = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


# ------------------------------------------------------------------------------- USD
class Frame:
    """Engine frame (metres, Z-up) -> authored stage units/axes."""

    def __init__(self, y_up: bool, cm: bool):
        self.y_up, self.scale = y_up, (100.0 if cm else 1.0)

    def points(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, float) * self.scale
        return np.column_stack([p[:, 0], p[:, 2], -p[:, 1]]) if self.y_up else p

    def setup(self, stage) -> None:
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if self.y_up else UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0 / self.scale)


def author_mesh(stage, path: str, pts, counts, indices, frame: Frame, *, scheme="none",
                material=None, double_sided=False):
    mesh = UsdGeom.Mesh.Define(stage, path)
    p = frame.points(pts)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(counts, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(indices, np.int32)))
    mesh.CreateSubdivisionSchemeAttr(scheme)
    mesh.CreateDoubleSidedAttr(bool(double_sided))
    lo, hi = p.min(axis=0), p.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
    if material is not None:
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    return mesh


def make_material(stage, path: str, rho: float):
    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, path + "/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(rho, rho, rho))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def set_xform(prim, frame: Frame, rot: np.ndarray, t: np.ndarray) -> None:
    """Row-vector transform of engine rotation ``rot`` and translation ``t`` [m], authored in
    the stage's frame (conjugated by the axis change, translation scaled)."""
    C = np.eye(3) if not frame.y_up else np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    M = np.eye(4)  # p_stage = s p_engine C, so the row-vector matrix is C^T rot^T C
    M[:3, :3] = C.T @ rot.T @ C
    M[3, :3] = frame.points(t[None])[0]
    UsdGeom.Xformable(prim).AddTransformOp().Set(Gf.Matrix4d(M.tolist()))


def prop_shape(kind: str, n_quads: int, rng):
    if kind == "sphere":
        return sphere(rng.uniform(0.2, 0.6), n_quads, rng, bumps=0.15)
    if kind == "tube":
        return cylinder(rng.uniform(0.1, 0.4), rng.uniform(0.5, 2.0), n_quads)
    if kind == "torus":
        return torus(rng.uniform(0.3, 0.6), rng.uniform(0.05, 0.15), n_quads)
    return box((rng.uniform(0.3, 1.5), rng.uniform(0.3, 1.5), rng.uniform(0.3, 1.2)), n_quads)


def make_dirty(out: Path, n_tris: int, y_up: bool, cm: bool, seed: int = 1) -> Path:
    """One dirty stage of about ``n_tris`` triangles (module doc); returns its path."""
    rng = np.random.default_rng([seed, n_tris])
    frame = Frame(y_up, cm)
    tag = f"dirty_{n_tris:.0e}".replace("+0", "").replace("+", "") + ("_ycm" if y_up else "")
    path = out / f"{tag}.usdc"
    props_path = out / f"{tag}_props.usdc"
    quads = n_tris // 2  # two triangles per quad (dirt adds a few percent)
    kinds = ["sphere", "tube", "torus", "box"]

    # prototypes (their own layer, referenced)
    props = Usd.Stage.CreateNew(str(props_path))
    frame.setup(props)
    n_proto = 4
    inst_quads = int(0.3 * quads)
    copies = max(2, min(24, n_tris // 20000))
    per_proto = max(50, inst_quads // (n_proto * copies))
    root = UsdGeom.Xform.Define(props, "/Props")
    props.SetDefaultPrim(root.GetPrim())
    for k in range(n_proto):
        UsdGeom.Xform.Define(props, f"/Props/P{k}")
        pmat = make_material(props, f"/Props/P{k}/Looks/Grey", 0.5)  # inside the referenced prim
        p, q = prop_shape(kinds[k], per_proto, rng)
        author_mesh(props, f"/Props/P{k}/Geom", *dirty(p, q, rng), frame, material=pmat)
    props.GetRootLayer().Save()

    stage = Usd.Stage.CreateNew(str(path))
    frame.setup(stage)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    floor_mat = make_material(stage, "/World/Looks/Floor", 0.3)
    prop_mat = make_material(stage, "/World/Looks/Prop", 0.6)
    n_floor = max(4, int(np.sqrt(min(0.05 * quads, 40000))))
    fp, fq = plane(20.0, n_floor)
    author_mesh(stage, "/World/Floor", fp, np.full(len(fq), 4), fq.ravel(), frame,
                material=floor_mat)
    # hero: dense displaced sphere on the floor, intersecting a box
    hp, hq = sphere(1.5, int(0.3 * quads), rng, bumps=0.2)
    hp = hp + [0.0, 0.0, 1.4]
    author_mesh(stage, "/World/Hero/Body", *dirty(hp, hq, rng), frame, scheme="catmullClark",
                material=prop_mat)
    bp, bq = box((2.0, 1.0, 1.0), 600)
    author_mesh(stage, "/World/Hero/Plinth", *dirty(bp + [1.0, 0, 0], bq, rng), frame,
                material=prop_mat)
    # unique props
    n_unique = max(5, min(400, n_tris // 4000))
    uq = int(0.4 * quads) // n_unique
    for i in range(n_unique):
        kind = kinds[i % 4]
        p, q = prop_shape(kind, int(uq * rng.uniform(0.3, 1.7)), rng)
        t = np.array([rng.uniform(-9, 9), rng.uniform(-9, 9), 0.0])
        pr = UsdGeom.Xform.Define(stage, f"/World/Props/U{i:03d}")
        set_xform(pr.GetPrim(), frame, rotation(rng), t)
        author_mesh(stage, f"/World/Props/U{i:03d}/Geom", *dirty(p, q, rng), frame,
                    double_sided=kind == "tube", material=prop_mat)
    # instanced props: references to the prototypes layer, half instanceable
    for k in range(n_proto):
        for j in range(copies):
            pr = stage.DefinePrim(f"/World/Instances/P{k}_{j:02d}", "Xform")
            pr.GetReferences().AddReference(f"./{props_path.name}", f"/Props/P{k}")
            pr.SetInstanceable(j % 2 == 0)
            t = np.array([rng.uniform(-9, 9), rng.uniform(-9, 9), 0.0])
            set_xform(pr, frame, rotation(rng), t)
    stage.GetRootLayer().Save()
    add_light(path, frame.points(np.array([[0.0, 0.0, LIGHT_HEIGHT]]))[0],
              frame.points(np.array([[0.0, 0.0, 0.0]]))[0])
    return path


def add_light(stage: Path, position, aim) -> None:
    """One measured downlight, the way a user would: ``usdgonio light add --in-place``."""
    cmd = [sys.executable, "-m", "usdgonio", "light", "add", str(stage), "--in-place",
           "--photometry", str(PHOTOMETRY), "--prim", "/World/Lights/Downlight",
           "--position", *map(str, position), "--aim", *map(str, aim)]
    subprocess.run(cmd, check=True)


def make_teapot(out: Path) -> Path:
    """The CC0 Teapot (Fancy) on a 2 x 2 m floor, downlight 1.2 m above (Y-up, metres)."""
    path = out / "teapot.usda"
    stage = Usd.Stage.CreateNew(str(path))
    frame = Frame(True, False)
    frame.setup(stage)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    tp = stage.DefinePrim("/World/Teapot", "Xform")
    tp.GetReferences().AddReference(str(TEAPOT))
    tp.GetVariantSets().GetVariantSet("modelVariant").SetVariantSelection("Fancy")
    fp, fq = plane(2.0, 8)
    author_mesh(stage, "/World/Floor", fp, np.full(len(fq), 4), fq.ravel(), frame,
                material=make_material(stage, "/World/Looks/Floor", 0.3))
    stage.GetRootLayer().Save()
    add_light(path, [0.0, 1.2, 0.0], [0.0, 0.0, 0.0])
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE / "scenes")
    ap.add_argument("--sizes", default="1e4,1e5,1e6")
    ap.add_argument("--no-ycm", action="store_true", help="skip the Y-up centimetre variants")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for s in args.sizes.split(","):
        n = int(float(s))
        for y_up in ((False,) if args.no_ycm else (False, True)):
            p = make_dirty(args.out, n, y_up, cm=y_up)
            print(p)
    print(make_teapot(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
