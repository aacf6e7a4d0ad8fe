"""``usdgonio solve`` end to end: analytic accuracy in Z-up / Y-up / cm / km stages, lightmap
readback through the written stage, shadows, hard cases, validation, determinism, errors.

Every stage is tiny (a floor, sometimes a plate) so that the whole file runs in seconds.
References are analytic: a point source over a plane, E = I(gamma) cos(theta) / d^2, with
I from the file's own table (constant for the isotropic file, linear interpolation in gamma for
the measured rotational downlight).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import usdgonio  # noqa: F401  (plugin registration first)
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdValidation, Vt

from radiosity.quality import preset
from usdgonio.cli import cli
from usdgonio.photometry import read_photometry
from usdgonio.stage import read_lightmap_exr, read_scene, sample_lightmap
from usdgonio.usd import EditSession, add_light

ROOT = Path(__file__).resolve().parents[1]
SOFT_ARROW = ROOT / "stages" / "photometry" / "rp_soft_arrow.ies"
ISO_CD = 1000.0
ISO_IES = f"""IESNA:LM-63-2002
[TEST] isotropic {ISO_CD:g} cd
TILT=NONE
1 -1 1 19 1 1 2 0 0 0
1 1 10
{' '.join(str(a) for a in range(0, 181, 10))}
0
{' '.join([f'{ISO_CD:g}'] * 19)}
"""


# ------------------------------------------------------------------------------ helpers
def run(*args):
    """``usdgonio ARGS``; this module checks the direct light against analytic truth, so
    ``solve`` runs with ``--bounces 0`` unless the test asks otherwise."""
    args = [str(a) for a in args]
    if args[:1] == ["solve"] and "--bounces" not in args:
        args += ["--bounces", "0"]
    return CliRunner().invoke(cli, args, catch_exceptions=False)


def assert_one_line_error(result, *needles):
    assert result.exit_code == 2, (result.exit_code, result.output, result.stderr)
    lines = [ln for ln in result.stderr.splitlines()
             if not ln.startswith(("usdgonio: warning: ", "usdgonio: progress: "))]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("usdgonio: error: ")
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def iso_file(directory: Path) -> Path:
    path = directory / "iso.ies"
    path.write_text(ISO_IES)
    return path


def _quad_grid(size: float, n: int, height: float, up: str, flip: bool = False):
    """A horizontal square (side ``size``, centred on the origin, ``n x n`` quads) at ``height``
    along the up axis, in local coordinates; front normal = up (down when ``flip``)."""
    s = np.linspace(-size / 2, size / 2, n + 1)
    a, b = np.meshgrid(s, s, indexing="ij")
    if up == "Z":
        pts = np.column_stack([a.ravel(), b.ravel(), np.full(a.size, height)])
    else:  # Y-up: horizontal plane is x-z; (x, -z) keeps the winding's normal along +Y
        pts = np.column_stack([a.ravel(), np.full(a.size, height), -b.ravel()])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    if flip:
        quads = quads[:, ::-1]
    return pts, quads


def _mesh(stage, path, pts, quads, *, double_sided=False, rho=0.5):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(pts, np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4] * len(quads)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(quads, np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr("none")
    mesh.CreateDoubleSidedAttr(double_sided)
    mesh.CreateDisplayColorPrimvar().Set([Gf.Vec3f(rho, rho, rho)])
    p = np.asarray(pts)
    mesh.CreateExtentAttr([Gf.Vec3f(*p.min(0).tolist()), Gf.Vec3f(*p.max(0).tolist())])
    return mesh


def make_stage(path: Path, *, mpu=1.0, up="Z", size=4.0, parent=None, flip=False,
               double_sided=False, plate=None, light=None, aim_down=True, extra=None) -> Path:
    """A floor (side ``size`` stage units at local height 0) under ``/World`` (transform
    ``parent``: (translate, rotate-about-up degrees, uniform scale)), an optional occluding plate
    ``(half_side, height)``, and ``light = (ies path, world position)`` (stage units)."""
    layer = Sdf.Layer.CreateNew(str(path))
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    UsdGeom.SetStageUpAxis(stage, up)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    if parent is not None:
        translate, angle, scale = parent
        world.AddTranslateOp().Set(Gf.Vec3d(*translate))
        (world.AddRotateZOp() if up == "Z" else world.AddRotateYOp()).Set(angle)
        world.AddScaleOp().Set(Gf.Vec3f(scale, scale, scale))
    _mesh(stage, "/World/Floor", *_quad_grid(size, 4, 0.0, up, flip), double_sided=double_sided)
    if plate is not None:
        half, h = plate
        pts, quads = _quad_grid(2 * half, 1, h, up)
        _mesh(stage, "/World/Plate", pts, quads, double_sided=True)
    if extra is not None:
        extra(stage)
    layer.Save()
    if light is not None:
        ies, pos = light
        down = np.array(pos, float) - (np.array([0, 0, 1.0]) if up == "Z" else np.array([0, 1.0, 0]))
        with EditSession(path, in_place=True) as session:
            add_light(session, ies, prim_path="/World/Lights/L", position=tuple(pos),
                      aim=tuple(down) if aim_down else None)
    return path


def world_points(stage_path: Path, prim: str, local: np.ndarray) -> np.ndarray:
    """Local points of ``prim`` in stage world coordinates (stage units)."""
    stage = Usd.Stage.Open(str(stage_path))
    m = np.array(UsdGeom.Xformable(stage.GetPrimAtPath(prim)).ComputeLocalToWorldTransform(
        Usd.TimeCode.Default()))
    return local @ m[:3, :3] + m[3, :3]


def write_sensors(path: Path, points: np.ndarray, normal) -> Path:
    with open(path, "w") as f:
        f.write("x,y,z,nx,ny,nz\n")
        for p in points:
            f.write(",".join(f"{v:.9g}" for v in (*p, *normal)) + "\n")
    return path


def read_results(path: Path) -> np.ndarray:
    with open(path) as f:
        head = f.readline().strip()
    assert head == "x,y,z,nx,ny,nz,E_direct,E_indirect,E_total"
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def analytic(points_m: np.ndarray, light_m: np.ndarray, up_m: np.ndarray, intensity) -> np.ndarray:
    """E = I(gamma) cos(theta) / d^2 for receivers facing ``up_m`` under a light aimed along
    ``-up_m`` (gamma = theta): ``intensity(gamma_deg)`` in cd."""
    d = points_m - light_m
    dist = np.linalg.norm(d, axis=1)
    cos = -(d @ up_m) / dist
    gamma = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    return intensity(gamma) * np.maximum(cos, 0) / dist ** 2


def ring_points(rng, n, radius):
    r = radius * np.sqrt(rng.random(n))
    a = 2 * np.pi * rng.random(n)
    return r * np.cos(a), r * np.sin(a)


def validation_issues(stage) -> list[str]:
    ctx = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    return [f"{e.GetValidator().GetMetadata().name}: {e.GetMessage()}"
            for e in ctx.Validate(stage) if not e.HasNoError()]


# --------------------------------------------------------------------- analytic accuracy
FRAMES = {
    # name: (metersPerUnit, upAxis, parent (translate, angle, scale), floor size, light height)
    "zup_m": (1.0, "Z", None, 4.0, 2.0),
    "yup_m_parent": (1.0, "Y", ((3.0, 0.5, -2.0), 30.0, 0.5), 8.0, 1.5),
    "zup_cm_parent": (0.01, "Z", ((120.0, -80.0, 10.0), -50.0, 2.0), 200.0, 150.0),
    "yup_cm": (0.01, "Y", None, 400.0, 220.0),
}


def _frame_case(tmp_path, name, ies):
    mpu, up, parent, size, height = FRAMES[name]
    floor_local_ctr = np.zeros(3)
    stage_path = tmp_path / f"{name}.usda"
    # the light's world position: above the floor's world centre, offset a little
    upv = np.array([0, 0, 1.0]) if up == "Z" else np.array([0, 1.0, 0])
    make_stage(stage_path, mpu=mpu, up=up, size=size, parent=parent)
    centre_w = world_points(stage_path, "/World/Floor", floor_local_ctr[None])[0]
    scale = parent[2] if parent else 1.0
    light_w = centre_w + height * scale * upv + np.array([0.1, 0, 0]) * size * scale
    stage_path.unlink()
    make_stage(stage_path, mpu=mpu, up=up, size=size, parent=parent, light=(ies, light_w))
    rng = np.random.default_rng(7)
    a, b = ring_points(rng, 60, 0.45 * size)
    local = (np.column_stack([a, b, 0 * a]) if up == "Z" else np.column_stack([a, 0 * a, -b]))
    pts_w = world_points(stage_path, "/World/Floor", local)
    sensors = write_sensors(tmp_path / f"{name}.csv", pts_w, upv)
    return stage_path, sensors, pts_w * mpu, light_w * mpu, upv, mpu


@pytest.mark.parametrize("name", list(FRAMES))
def test_isotropic_point_over_plane_all_frames(tmp_path, name):
    ies = iso_file(tmp_path)
    stage_path, sensors, pts_m, light_m, upv, mpu = _frame_case(tmp_path, name, ies)
    before = sha(stage_path)
    out = tmp_path / "out" / f"{name}.usda"
    res = run("solve", stage_path, "-o", out, "--quality", "draft", "--sensors", sensors,
              "--sensors-out", tmp_path / "E.csv", "-q")
    assert res.exit_code == 0, res.stderr
    rows = read_results(tmp_path / "E.csv")
    # the sensors are echoed as given, in order
    given = np.loadtxt(sensors, delimiter=",", skiprows=1)
    np.testing.assert_array_equal(rows[:, :6], given)
    ref = analytic(pts_m, light_m, upv.astype(float), lambda g: np.full_like(g, ISO_CD))
    # upv is already the engine-agnostic world up: the analytic case is rotation invariant
    err = np.abs(rows[:, 6] / ref - 1)
    assert err.max() < 0.005, (name, err.max())
    np.testing.assert_array_equal(rows[:, 7], 0.0)  # no interreflection yet
    np.testing.assert_allclose(rows[:, 8], rows[:, 6])
    assert sha(stage_path) == before  # the input never changes


def test_measured_downlight_within_model_error(tmp_path):
    """Soft-arrow downlight (rotational, measured): the solve matches E = I cos / d^2 with I
    interpolated linearly in gamma from the file, within the reconstruction's own deviation from
    that interpolation (kernel vs linear, evaluated at each sensor's gamma) plus 0.5 %; and the
    reconstruction's own E within 0.5 %."""
    from radiosity.gonio import DEFAULT_MODEL, build_model

    stage_path, sensors, pts_m, light_m, upv, mpu = _frame_case(tmp_path, "yup_m_parent",
                                                                SOFT_ARROW)
    # a point opening: this checks frames and the model against E = I cos / d^2; the file's
    # round opening makes it an area source (tests/test_area_lights.py checks those)
    from pxr import Gf, Usd

    st = Usd.Stage.Open(str(stage_path))
    st.GetPrimAtPath("/World/Lights/L").GetAttribute("gonio:opening").Set(Gf.Vec3d(0, 0, 0))
    st.GetRootLayer().Save()
    p = read_photometry(SOFT_ARROW)
    res = run("solve", stage_path, "-o", tmp_path / "o.usda", "--quality", "draft", "--sensors",
              sensors, "--sensors-out", tmp_path / "E.csv", "-q")
    assert res.exit_code == 0, res.stderr
    got = read_results(tmp_path / "E.csv")[:, 6]

    def bilinear(g):
        return np.interp(g, p.table.polar_deg, p.table.candela[0])

    ref = analytic(pts_m, light_m, upv.astype(float), bilinear)
    model = build_model(DEFAULT_MODEL, p.table)  # what add_light authors as gonio:model
    d = pts_m - light_m
    gam = np.arccos(np.clip(-(d @ upv) / np.linalg.norm(d, axis=1), -1, 1))
    local = np.column_stack([np.sin(gam), 0 * gam, -np.cos(gam)])
    model_dev = np.abs(model(local) / bilinear(np.degrees(gam)) - 1)
    err = np.abs(got / ref - 1)
    assert np.all(err <= model_dev + 0.005), np.max(err - model_dev)
    # and the solve reproduces the reconstruction the light asks for (gonio:model), through its
    # tabulated fast path, within 0.5 % at every sensor
    e_model = analytic(pts_m, light_m, upv.astype(float), lambda g: model(
        np.column_stack([np.sin(np.radians(g)), 0 * g, -np.cos(np.radians(g))])))
    assert np.abs(got / e_model - 1).max() < 0.005


# --------------------------------------------------------------------- lightmap readback
def test_lightmap_readback_through_written_stage(tmp_path):
    """Open OUT, read primvars:lightmapUV + the EXR it names, sample at random points of the
    floor: matches the analytic illuminance (median < 1 %), gutters included."""
    ies = iso_file(tmp_path)
    stage_path = make_stage(tmp_path / "s.usda", size=4.0, light=(ies, (0.3, -0.2, 1.2)))
    out = tmp_path / "o.usda"
    res = run("solve", stage_path, "-o", out, "--texel-size", "0.05", "-q")
    assert res.exit_code == 0, res.stderr
    stage = Usd.Stage.Open(str(out))
    prim = stage.GetPrimAtPath("/World/Floor")
    uv_set = prim.GetAttribute("gonio:lightmap:uvSet").Get()
    uv = np.asarray(UsdGeom.PrimvarsAPI(prim).GetPrimvar(uv_set).ComputeFlattened())
    exr = prim.GetAttribute("gonio:lightmap:file").Get().resolvedPath
    image, meta = read_lightmap_exr(exr)
    assert meta["units"] == "lux" and meta["uvSet"] == uv_set
    rec = next(r for r in read_scene(stage).meshes if r.path == "/World/Floor")
    rng = np.random.default_rng(3)
    tri = rng.integers(0, len(rec.triangles), 4000)
    w = rng.dirichlet([1, 1, 1], len(tri))
    x = np.einsum("kj,kjc->kc", w, rec.points[rec.triangles[tri]])
    st = np.einsum("kj,kjc->kc", w, uv[rec.corner_of_triangle[tri]])
    got = sample_lightmap(image, st)
    ref = analytic(x, np.array([0.3, -0.2, 1.2]), np.array([0, 0, 1.0]),
                   lambda g: np.full_like(g, ISO_CD))
    err = np.abs(got / ref - 1)
    assert np.median(err) < 0.01, np.median(err)
    # near chart borders (within 1.5 texels of the floor's edges) too
    edge = np.max(np.abs(x[:, :2]), axis=1) > 2.0 - 0.075
    assert edge.sum() > 20 and np.median(err[edge]) < 0.01, np.median(err[edge])
    # vertex illuminance matches too
    vert = np.asarray(UsdGeom.PrimvarsAPI(prim).GetPrimvar("illuminance").Get())
    vref = analytic(rec.points, np.array([0.3, -0.2, 1.2]), np.array([0, 0, 1.0]),
                    lambda g: np.full_like(g, ISO_CD))
    assert np.median(np.abs(vert / vref - 1)) < 0.01
    assert validation_issues(stage) == []


# ------------------------------------------------------------------------------ shadows
def test_shadow_edge_where_geometry_says(tmp_path):
    """Light at 3 m over a 1 m plate at 1.5 m: its shadow on the floor spans |x|, |y| < 1 m."""
    ies = iso_file(tmp_path)
    stage_path = make_stage(tmp_path / "s.usda", size=6.0, plate=(0.5, 1.5),
                            light=(ies, (0.0, 0.0, 3.0)))
    xs = np.array([0.0, 0.5, 0.97, 1.03, 1.5, -0.97, -1.03])
    pts = np.column_stack([xs, np.zeros_like(xs), np.zeros_like(xs)])
    write_sensors(tmp_path / "s.csv", pts, (0, 0, 1))
    res = run("solve", stage_path, "-o", tmp_path / "o.usda", "--quality", "draft",
              "--sensors", tmp_path / "s.csv", "--sensors-out", tmp_path / "E.csv", "-q")
    assert res.exit_code == 0, res.stderr
    e = read_results(tmp_path / "E.csv")[:, 6]
    ref = analytic(pts, np.array([0, 0, 3.0]), np.array([0, 0, 1.0]),
                   lambda g: np.full_like(g, ISO_CD))
    inside = np.abs(xs) < 1.0
    np.testing.assert_array_equal(e[inside], 0.0)
    np.testing.assert_allclose(e[~inside], ref[~inside], rtol=1e-6)


# ---------------------------------------------------------------------------- hard cases
def test_light_one_centimetre_from_surface(tmp_path):
    ies = iso_file(tmp_path)
    stage_path = make_stage(tmp_path / "s.usda", size=1.0, light=(ies, (0.0, 0.0, 0.01)))
    r = np.array([0.0, 0.003, 0.01, 0.03, 0.1, 0.4])
    pts = np.column_stack([r, 0 * r, 0 * r])
    write_sensors(tmp_path / "s.csv", pts, (0, 0, 1))
    out = tmp_path / "o.usda"
    res = run("solve", stage_path, "-o", out, "--texel-size", "0.01", "--quality", "draft",
              "--sensors", tmp_path / "s.csv", "--sensors-out", tmp_path / "E.csv", "-q")
    assert res.exit_code == 0, res.stderr
    e = read_results(tmp_path / "E.csv")[:, 6]
    ref = ISO_CD * 0.01 / (r ** 2 + 0.01 ** 2) ** 1.5
    np.testing.assert_allclose(e, ref, rtol=1e-6)
    image, _ = read_lightmap_exr(next((tmp_path / "o.lightmaps").glob("*Floor.illuminance.exr")))
    assert np.all(np.isfinite(image)) and image.max() <= ref[0] * 1.0001


def test_kilometre_stage(tmp_path):
    """metersPerUnit = 1000: a 2 km floor under a light 50 m up (0.05 stage units)."""
    ies = iso_file(tmp_path)
    stage_path = make_stage(tmp_path / "s.usda", mpu=1000.0, size=2.0,
                            light=(ies, (0.01, 0.0, 0.05)))
    rng = np.random.default_rng(1)
    a, b = ring_points(rng, 40, 0.3)
    pts = np.column_stack([a, b, 0 * a])
    write_sensors(tmp_path / "s.csv", pts, (0, 0, 1))
    res = run("solve", stage_path, "-o", tmp_path / "o.usda", "--quality", "draft",
              "--sensors", tmp_path / "s.csv", "--sensors-out", tmp_path / "E.csv", "-q")
    assert res.exit_code == 0, res.stderr
    e = read_results(tmp_path / "E.csv")[:, 6]
    ref = analytic(pts * 1000, np.array([10.0, 0, 50.0]), np.array([0, 0, 1.0]),
                   lambda g: np.full_like(g, ISO_CD))
    assert np.abs(e / ref - 1).max() < 0.005


@pytest.mark.parametrize("double_sided", [False, True])
def test_inverted_normals(tmp_path, double_sided):
    """A floor wound upside down: single-sided, its front faces away from the light and it
    receives nothing; double-sided, it is lit as if it faced the light."""
    ies = iso_file(tmp_path)
    stage_path = make_stage(tmp_path / "s.usda", size=2.0, flip=True, double_sided=double_sided,
                            light=(ies, (0.0, 0.0, 1.0)))
    out = tmp_path / "o.usda"
    res = run("solve", stage_path, "-o", out, "--texel-size", "0.05", "--quality", "draft", "-q")
    assert res.exit_code == 0, res.stderr
    stage = Usd.Stage.Open(str(out))
    prim = stage.GetPrimAtPath("/World/Floor")
    vert = np.asarray(UsdGeom.PrimvarsAPI(prim).GetPrimvar("illuminance").Get())
    pts = np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get(), float)
    ref = analytic(pts, np.array([0, 0, 1.0]), np.array([0, 0, 1.0]),
                   lambda g: np.full_like(g, ISO_CD))
    if double_sided:
        assert np.median(np.abs(vert / ref - 1)) < 0.01
    else:
        np.testing.assert_array_equal(vert, 0.0)


def test_degenerate_faces_do_not_stop_a_solve(tmp_path):
    ies = iso_file(tmp_path)

    def sliver(stage):
        _mesh(stage, "/World/Sliver", np.array([[0, 0, 0.5], [1, 0, 0.5], [2, 0, 0.5],
                                                [2, 0, 0.5]], float), np.array([[0, 1, 2, 3]]))
    stage_path = make_stage(tmp_path / "s.usda", size=2.0, light=(ies, (0, 0, 1.0)), extra=sliver)
    res = run("solve", stage_path, "-o", tmp_path / "o.usda", "--quality", "draft",
              "--texel-size", "0.05")
    assert res.exit_code == 0, res.stderr
    assert "degenerate" in res.stderr


def test_distant_light(tmp_path):
    """A UsdLux DistantLight (normalised, 5000 lux) tilted 30 degrees: E = E_perp cos 30."""
    def sun(stage):
        light = UsdLux.DistantLight.Define(stage, "/World/Sun")
        light.CreateIntensityAttr(5000.0)
        light.CreateNormalizeAttr(True)
        light.CreateAngleAttr(0.0)
        light.AddRotateXOp().Set(30.0)
    stage_path = make_stage(tmp_path / "s.usda", size=2.0, extra=sun)
    write_sensors(tmp_path / "s.csv", np.array([[0.2, 0.1, 0.0], [-0.5, 0.4, 0.0]]), (0, 0, 1))
    res = run("solve", stage_path, "-o", tmp_path / "o.usda", "--quality", "draft",
              "--sensors", tmp_path / "s.csv", "--sensors-out", tmp_path / "E.csv", "-q")
    assert res.exit_code == 0, res.stderr
    e = read_results(tmp_path / "E.csv")[:, 6]
    np.testing.assert_allclose(e, 5000.0 * math.cos(math.radians(30.0)), rtol=1e-4)


# ----------------------------------------------------------------- determinism, errors
def test_deterministic_for_a_seed(tmp_path):
    ies = iso_file(tmp_path)
    stage_path = make_stage(tmp_path / "s.usda", size=3.0, plate=(0.4, 0.8),
                            light=(ies, (0.2, 0.1, 2.0)))
    write_sensors(tmp_path / "s.csv", np.array([[0.1, 0.2, 0.0], [1.0, 1.0, 0.0]]), (0, 0, 1))
    digests = []
    for k in range(2):
        if k:
            time.sleep(1.1)  # a different wall-clock second: no timestamp may leak into files
        out = tmp_path / f"run{k}" / "o.usda"
        out.parent.mkdir()
        res = run("solve", stage_path, "-o", out, "--texel-size", "0.05", "--seed", "5",
                  "--sensors", tmp_path / "s.csv", "--sensors-out", out.parent / "E.csv", "-q")
        assert res.exit_code == 0, res.stderr
        files = sorted((out.parent / "o.lightmaps").glob("*.exr")) + [out.parent / "E.csv"]
        digests.append([sha(f) for f in files])
    assert digests[0] == digests[1]


def test_report_json_and_summary(tmp_path):
    import json

    ies = iso_file(tmp_path)
    stage_path = make_stage(tmp_path / "s.usda", size=2.0, light=(ies, (0, 0, 1.0)))
    res = run("solve", stage_path, "-o", tmp_path / "o.usda", "--quality", "draft",
              "--texel-size", "0.05", "--report", tmp_path / "r.json")
    assert res.exit_code == 0, res.stderr
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["meshes"] == 1 and rep["lights"] == 1 and rep["triangles"] == 32
    assert rep["texels"] > 0.9 * (2.0 / 0.05) ** 2 and rep["rays"] >= rep["texels"]
    assert set(rep["seconds"]) >= {"read", "lights", "bake", "write", "total"}
    assert rep["peak_memory_mb"] > 0
    for word in ("meshes", "triangles", "texels", "lights", "rays", "peak memory"):
        assert word in res.stdout


def test_error_empty_stage(tmp_path):
    path = tmp_path / "empty.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, "Z")
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    stage.Save()
    assert_one_line_error(run("solve", path, "-o", tmp_path / "o.usda"), "no renderable mesh")


def test_error_no_lights(tmp_path):
    path = make_stage(tmp_path / "s.usda")
    assert_one_line_error(run("solve", path, "-o", tmp_path / "o.usda"), "no light")
    assert not (tmp_path / "o.usda").exists()


def test_error_unresolved_photometry(tmp_path):
    def ies_light(stage):
        light = UsdLux.SphereLight.Define(stage, "/World/Bad")
        shaping = UsdLux.ShapingAPI.Apply(light.GetPrim())
        shaping.CreateShapingIesFileAttr(Sdf.AssetPath("./missing.ies"))
    path = make_stage(tmp_path / "s.usda", extra=ies_light)
    assert_one_line_error(run("solve", path, "-o", tmp_path / "o.usda"), "/World/Bad",
                          "missing.ies")


def test_error_texel_budget(tmp_path):
    ies = iso_file(tmp_path)
    path = make_stage(tmp_path / "s.usda", size=100.0, light=(ies, (0, 0, 3.0)))
    res = run("solve", path, "-o", tmp_path / "o.usda", "--texel-size", "0.0001")
    assert_one_line_error(res, "GB", "--texel-size")


def test_error_bad_stage_and_outputs(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\ndef Xform \"A\" {\n")
    assert_one_line_error(run("solve", bad, "-o", tmp_path / "o.usda"), "bad.usda")
    ies = iso_file(tmp_path)
    path = make_stage(tmp_path / "s.usda", light=(ies, (0, 0, 2.0)))
    assert_one_line_error(run("solve", path, "-o", path), "input")
    assert_one_line_error(run("solve", path, "-o", tmp_path / "o.usda", "--sensors",
                              tmp_path / "s.csv"), "--sensors-out")
    (tmp_path / "bad.csv").write_text("x,y,z,nx,ny,nz\n0,0,0,0,0,1\n1,2,x,0,0,1\n")
    assert_one_line_error(run("solve", path, "-o", tmp_path / "o.usda", "--sensors",
                              tmp_path / "bad.csv", "--sensors-out", tmp_path / "E.csv"),
                          "bad.csv:3")
    (tmp_path / "zero.csv").write_text("x,y,z,nx,ny,nz\n0,0,0,0,0,0\n")
    assert_one_line_error(run("solve", path, "-o", tmp_path / "o.usda", "--sensors",
                              tmp_path / "zero.csv", "--sensors-out", tmp_path / "E.csv"),
                          "zero.csv:2", "normal")


def test_sensor_grid_in_stage_is_solved_and_written(tmp_path):
    ies = iso_file(tmp_path)
    pts = np.array([[0.0, 0.0, 0.75], [0.5, 0.5, 0.75], [1.0, -0.5, 0.75]])

    def grid(stage):
        prim = stage.DefinePrim("/World/Grid", "GonioSensorGrid")
        prim.CreateAttribute("points", Sdf.ValueTypeNames.Point3fArray).Set(
            Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
        n = prim.CreateAttribute("normals", Sdf.ValueTypeNames.Normal3fArray)
        n.Set(Vt.Vec3fArray.FromNumpy(np.tile([0, 0, 1], (3, 1)).astype(np.float32)))
    path = make_stage(tmp_path / "s.usda", size=3.0, light=(ies, (0, 0, 2.75)), extra=grid)
    out = tmp_path / "o.usda"
    res = run("solve", path, "-o", out, "--quality", "draft", "--texel-size", "0.1", "-q")
    assert res.exit_code == 0, res.stderr
    stage = Usd.Stage.Open(str(out))
    prim = stage.GetPrimAtPath("/World/Grid")
    got = np.asarray(prim.GetAttribute("gonio:sensor:illuminanceDirect").Get())
    ref = analytic(pts, np.array([0, 0, 2.75]), np.array([0, 0, 1.0]),
                   lambda g: np.full_like(g, ISO_CD))
    np.testing.assert_allclose(got, ref, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(prim.GetAttribute("gonio:sensor:illuminance").Get()),
                               ref, rtol=1e-5)
    assert validation_issues(stage) == []


def test_example_stage_solves_and_validates(tmp_path):
    """stages/room_downlight.usda at draft quality: validation clean, input unchanged."""
    src = ROOT / "stages" / "room_downlight.usda"
    before = sha(src)
    out = tmp_path / "room.usda"
    res = run("solve", src, "-o", out, "--quality", "draft", "-q")
    assert res.exit_code == 0, res.stderr
    assert sha(src) == before
    stage = Usd.Stage.Open(str(out))
    assert validation_issues(stage) == []
    floor = stage.GetPrimAtPath("/Room/Geom/Floor")
    assert "GonioLightmapAPI" in floor.GetAppliedSchemas() or floor.HasAPI("GonioLightmapAPI")


def test_progress_bar_one_line_per_phase():
    import io

    from usdgonio.cli_solve import PhaseProgress

    buf = io.StringIO()
    bar = PhaseProgress(buf, enabled=True, tty=True)
    for phase in ("read", "atlas", "atlas", "direct"):
        bar(phase, 1, 2)
    bar("direct", 2, 2)
    bar.close()
    lines = buf.getvalue().split("\n")
    assert [ln.split()[0] for ln in lines if ln.strip()] == ["read", "atlas", "direct"]
    assert "2/2" in lines[2]
    quiet = io.StringIO()
    PhaseProgress(quiet, enabled=False)("read", 0, 1)
    assert quiet.getvalue() == ""


def test_default_solve_adds_indirect_light_and_sensors_only_agrees(tmp_path):
    """By default ``solve`` adds the interreflected light (every bounce); ``--no-lightmaps``
    (sensors only, importance-driven) gives the sensors the same values."""
    src = ROOT / "stages" / "slater_room.usda"
    full, only = tmp_path / "full.usda", tmp_path / "only.usda"
    res = CliRunner().invoke(cli, ["solve", str(src), "-o", str(full), "--quality", "draft",
                                   "-q", "--report", str(tmp_path / "r.json")],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["bounces"] == 1 and report["indirect"]["converged"]
    assert report["indirect"]["error_estimate"] <= 0.05
    # the draft target of the total light, split between the solve and the texel gather, as the
    # report states it; the solve met its share, and every texel face was read or gathered
    ind = report["indirect"]
    solve_share, gather_share = preset("draft").split()
    assert ind["solver_target"] == pytest.approx(solve_share)
    assert ind["gather_tolerance"] == pytest.approx(gather_share)
    assert ind["error_estimate"] <= ind["solver_target"]
    assert ind["texels_read"] + ind["texels_gathered"] == report["texels"]  # one-sided faces
    res = CliRunner().invoke(cli, ["solve", str(src), "-o", str(only), "--quality", "draft",
                                   "-q", "--no-lightmaps"], catch_exceptions=False)
    assert res.exit_code == 0, res.stderr
    assert not (tmp_path / "only.lightmaps").exists()

    def grid(path):
        stage = Usd.Stage.Open(str(path))
        prim = stage.GetPrimAtPath("/Room/Grid")
        return [np.asarray(prim.GetAttribute(f"gonio:sensor:illuminance{k}").Get(), float)
                for k in ("", "Direct", "Indirect")]

    tot, dire, ind = grid(full)
    tot2, dire2, ind2 = grid(only)
    assert np.all(ind > 0.02 * tot)
    np.testing.assert_allclose(tot, dire + ind, rtol=1e-6)
    np.testing.assert_allclose(dire2, dire, rtol=1e-6)
    # the importance-driven solve reaches the same target for the sensors it was asked for
    assert np.abs(ind2 / ind - 1).mean() < 0.02


def test_double_sided_faces_share_the_gather_tolerance(tmp_path, monkeypatch):
    """A double-sided texel's value sums its two faces' indirect light, each read from the
    solution or gathered against the texel's total: each face gets half the texel gather's
    tolerance, so that the two together stay within it (each spent all of it, up to twice the
    tolerance in all - review)."""
    import radiosity.hr.texel_gather as tg
    import radiosity.hr.texel_read as tr

    tols = []
    real_read, real_gather = tr.read_solution, tg.gather_texels

    def read(sol, points, normals, direct, tolerance, *a, **kw):
        tols.append(("read", len(points), tolerance))
        return real_read(sol, points, normals, direct, tolerance, *a, **kw)

    def gather(*a, tolerance=0.0, **kw):
        tols.append(("gather", len(a[1]), tolerance))
        return real_gather(*a, tolerance=tolerance, **kw)

    monkeypatch.setattr(tr, "read_solution", read)
    monkeypatch.setattr(tg, "gather_texels", gather)
    ies = iso_file(tmp_path)
    for double_sided in (False, True):
        tols.clear()
        stage_path = make_stage(tmp_path / f"s{double_sided}.usda", size=2.0,
                                double_sided=double_sided, plate=(0.3, 0.4),
                                light=(ies, (0.0, 0.0, 1.0)))
        rep = tmp_path / f"r{double_sided}.json"
        res = run("solve", stage_path, "-o", tmp_path / f"o{double_sided}.usda", "--texel-size",
                  "0.05", "--quality", "draft", "-q", "--report", rep, "--bounces", "1")
        assert res.exit_code == 0, res.stderr
        report = json.loads(rep.read_text())
        share = report["indirect"]["gather_tolerance"]
        # the floor (single- or double-sided) and the plate (double-sided): one read per face
        reads = [t[2] for t in tols if t[0] == "read"]
        assert len(reads) == (4 if double_sided else 3), tols
        want = {share / 2} if double_sided else {share, share / 2}
        assert {round(t[2] / share, 9) for t in tols} == {round(w / share, 9) for w in want}
