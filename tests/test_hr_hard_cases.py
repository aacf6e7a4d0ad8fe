"""Hard cases of the indirect solve (issue 5 §2, last bullet), interreflection ON.

Each case is checked against analytic truth or an independent reference:

* **1 cm light-surface distance** -- an isotropic point source 1 cm under the ceiling of a closed
  box: the direct flux the solver's surfaces catch is exactly 4 pi I, everything stays finite,
  and (the solve itself) absorbed = emitted and the mean indirect is Phi rho / (A (1 - rho)).
* **Centimetre and kilometre stages** (``usdgonio solve --bounces 1``): the same closed room in
  metres, in centimetres (``metersPerUnit`` 0.01) and 1000 times larger in a kilometre stage
  (``metersPerUnit`` 1000). In a closed room of uniform rho the mean indirect illuminance is
  ``E_ind = Phi rho / (A (1 - rho))`` exactly, so the metre and centimetre rooms read the same lux
  and the kilometre room 1e-6 of it (A grows 1e6 times); each mean against that truth, each
  sensor against the metre stage's.
* **Degenerate and sliver input** inside a room (zero-area faces, needles of aspect 1e4, duplicate
  faces, a non-manifold fan of fins): the solve finishes, nothing is NaN, the room reads what it
  reads without the junk, and the solver mesh keeps exactly the junk's real area.
* **Corner and T-junction** -- a closed box standing on a floor whose triangles share none of its
  vertices: no light under the box (sensors and lightmap texels), finite and converged toward the
  box's base and the room's wall, and no blotches along a line across the floor (below).
* **Energy in a non-convex room** -- an L-shaped closed room (the light does not see all of it):
  absorbed = emitted within 0.1 %, mean indirect = Phi rho / (A (1 - rho)) within 1 %.
* Found here and fixed in ``radiosity/hr/mesh.py``: cleaning deleted reflecting surfaces (a
  partition on a floor's grid line, one side of a wall modelled as two opposite faces).

Blotches (the smoothness bound): an element border that showed through the final gather would be
a *jump* in E along a line. Across every receiver-element border that line crosses, E is read
0.1 mm either side: a continuous field changes by ``2 delta |E'|`` (~1e-5 E here), the receiver
elements' own values jump by up to ~30 % there (checked, so the bound can fail), and the bound is
1e-3 E. Along the whole line the
second difference of a smooth field at step h is ``h^2 E''``: measured on the same line at 5 h
(``|d2_5h| / 25``) it bounds the physics; on top of it 1 % of E is allowed, below the ~1-2 %
luminance step (Weber fraction) an eye can see in a smooth gradient.

Everything runs at draft quality on small rooms (module fixtures share the solves).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import usdgonio  # noqa: F401  (plugin registration first)
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from radiosity.bake import build_occluders
from radiosity.geometry import MeshData, Scene, box_mesh, grid_mesh
from radiosity.hr import SolverMesh, build_solver_mesh, solve_indirect
from radiosity.hr.texel_gather import gather_texels, texel_spacing
from radiosity.visibility import Occluders
from usdgonio.cli import cli
from usdgonio.usd import EditSession, add_light

from helpers import rect_grid  # noqa: E402

DRAFT = 0.05          # error target of --quality draft (radiosity.hr.QUALITY)
RHO = 0.5


# ------------------------------------------------------------------------------ helpers
def box_faces(lo, hi):
    """``(origin, u, v)`` of the six faces of the box ``[lo, hi]`` [m], ``u x v`` inward."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    X, Y, Z = np.eye(3) * (hi - lo)
    return [(lo, X, Y), (lo + Z, Y, X), (lo, Z, X), (lo + Y, X, Z), (lo, Y, Z), (lo + X, Z, Y)]


def box_triangles(lo, hi, n):
    """(12 n^2, 3, 3) inward-facing triangles of the box ``[lo, hi]`` [m]."""
    return np.concatenate([rect_grid(o, u, v, n, n) for o, u, v in box_faces(lo, hi)])


def gauss_points(faces, m=5):
    """Gauss-Legendre m x m product rule on each face: points (k, 3) [m], unit normals (k, 3)
    (u x v), weights (k,) [m^2] (they sum to the faces' area)."""
    c, w = np.polynomial.legendre.leggauss(m)
    c, w = (c + 1) / 2, w / 2
    s, t = (a.ravel() for a in np.meshgrid(c, c, indexing="ij"))
    ws = np.outer(w, w).ravel()
    pts, nrm, wts = [], [], []
    for o, u, v in faces:
        n = np.cross(u, v)
        a = np.linalg.norm(n)
        pts.append(o + s[:, None] * u + t[:, None] * v)
        nrm.append(np.tile(n / a, (len(s), 1)))
        wts.append(ws * a)
    return np.concatenate(pts), np.concatenate(nrm), np.concatenate(wts)


def point_light(pos, intensity, occluders=None):
    """Isotropic point source of ``intensity`` [cd]: E = I cos / d^2 [lux], shadowed."""
    pos = np.asarray(pos, float)

    def direct(p, n):
        d = p - pos
        r = np.linalg.norm(d, axis=1)
        e = intensity * np.maximum(0.0, -(n * d).sum(1) / r) / r ** 2
        if occluders is not None:
            e = np.where(occluders.occluded(p, np.broadcast_to(pos, p.shape), n, None), 0.0, e)
        return e

    return direct


def solver_mesh(tri, rho=RHO):
    tri = np.asarray(tri, float)
    return SolverMesh(tri=tri, rho=np.full(len(tri), float(rho)), material=np.zeros(len(tri), int),
                      flipped=np.zeros(len(tri), bool), target_length=0.0)


def soup_occluders(tri):
    pts = np.asarray(tri, float).reshape(-1, 3)
    return Occluders(pts, np.arange(len(pts)).reshape(-1, 3))


def leaf_area_mean(sol, values):
    a = sol.elements.area[sol.leaves]
    return float((a * values).sum() / a.sum())


def closed_room_indirect(flux, area, rho=RHO):
    """Exact mean indirect illuminance [lux] of a closed enclosure of uniform ``rho``:
    ``Phi rho / (A (1 - rho))`` (``flux`` [lm], ``area`` [m^2])."""
    return flux * rho / (area * (1 - rho))


def solver_area(mesh: SolverMesh) -> float:
    t = mesh.tri
    return float(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())


def second_differences(e):
    return e[:-2] - 2 * e[1:-1] + e[2:]


# ------------------------------------------------------------------- 1 cm light-surface distance
ROOM_1CM = ([0.0, 0.0, 0.0], [3.0, 2.0, 2.5])
LIGHT_1CM = np.array([1.0, 0.7, 2.49])     # 1 cm under the ceiling
I_1CM = 100.0
#: Link budget of the 1 cm solve. The same box with the light 50 cm under the ceiling converges
#: at draft with ~7 k links, and the 1 cm one with ~155 k once the linear solve's residual is
#: weighted like its error estimate (report of task C); beyond this the refinement is runaway.
LINKS_1CM = 250_000


@pytest.fixture(scope="module")
def one_cm():
    tri = box_triangles(*ROOM_1CM, 2)
    return solve_indirect(solver_mesh(tri), point_light(LIGHT_1CM, I_1CM), None,
                          error_target=DRAFT, seed=0, max_links=LINKS_1CM)


def test_one_cm_light_is_finite_and_catches_all_flux(one_cm):
    sol = one_cm
    phi = 4 * np.pi * I_1CM
    # the element quadrature of the 1e6 lux hot spot (I / d^2) still integrates to 4 pi I
    assert sol.emitted_flux == pytest.approx(phi, rel=1e-4)
    assert sol.Ed_leaf.max() <= I_1CM / 0.01 ** 2 * (1 + 1e-9)
    assert np.all(np.isfinite(sol.H_leaf)) and sol.H_leaf.min() >= 0
    p = np.array([[1.0, 0.7, 2.5], [1.0, 0.7, 0.0], [0.0, 1.0, 1.2], [2.9, 1.9, 2.5]])
    n = np.array([[0, 0, -1.0], [0, 0, 1.0], [1.0, 0, 0], [0, 0, -1.0]])
    g = sol.gather(p, n)
    assert np.all(np.isfinite(g)) and np.all(g > 0)


def test_one_cm_light_converges_and_conserves_energy(one_cm):
    sol = one_cm
    assert sol.stats.converged, (sol.stats.stop_reason, sol.error_estimate)
    assert sol.absorbed_flux == pytest.approx(sol.emitted_flux, rel=1e-3)
    exp = closed_room_indirect(4 * np.pi * I_1CM, sol.elements.area[sol.leaves].sum())
    assert leaf_area_mean(sol, sol.H_leaf) == pytest.approx(exp, rel=0.01)


# ------------------------------------------------------------ centimetre and kilometre stages
ROOM_M = np.array([3.0, 2.0, 2.5])           # the room [m] of the metre stage
LIGHT_M = np.array([1.1, 0.8, 1.9])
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
#: name: (metersPerUnit, stage units per metre of the metre room); the km room is 1000x larger
STAGES = {"m": (1.0, 1.0), "cm": (0.01, 100.0), "km": (1000.0, 1.0)}


def _room_stage(path: Path, mpu: float, units: float) -> Path:
    """A closed single-sided room (inward faces, 2 x 2 quads each, rho 0.5) scaled by ``units``
    stage units per metre-room metre, an isotropic ISO_CD luminaire inside."""
    layer = Sdf.Layer.CreateNew(str(path))
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    UsdGeom.SetStageUpAxis(stage, "Z")
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    pts, quads = [], []
    s = np.linspace(0.0, 1.0, 3)
    S, T = (a.ravel() for a in np.meshgrid(s, s, indexing="ij"))
    for o, u, v in box_faces(np.zeros(3), ROOM_M):
        base = len(pts)
        pts += list((o + S[:, None] * u + T[:, None] * v) * units)
        idx = base + np.arange(9).reshape(3, 3)
        quads += list(np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]],
                               -1).reshape(-1, 4))
    pts, quads = np.asarray(pts), np.asarray(quads)
    mesh = UsdGeom.Mesh.Define(stage, "/World/Room")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4] * len(quads)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads.astype(np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr("none")
    mesh.CreateDoubleSidedAttr(False)
    mesh.CreateDisplayColorPrimvar().Set([Gf.Vec3f(RHO, RHO, RHO)])
    mesh.CreateExtentAttr([Gf.Vec3f(*pts.min(0).tolist()), Gf.Vec3f(*pts.max(0).tolist())])
    layer.Save()
    ies = path.parent / "iso.ies"
    ies.write_text(ISO_IES)
    with EditSession(path, in_place=True) as session:
        add_light(session, ies, prim_path="/World/Lights/L", position=tuple(LIGHT_M * units),
                  aim=tuple((LIGHT_M - [0, 0, 1]) * units))
    return path


@pytest.fixture(scope="module")
def stage_runs(tmp_path_factory):
    """``usdgonio solve --bounces 1 --quality draft`` of the room in each stage of STAGES, with
    Gauss-Legendre sensors (5 x 5 per face); returns ``{name: (rows, weights, metres per
    metre-room metre)}``."""
    pts, nrm, w = gauss_points(box_faces(np.zeros(3), ROOM_M), 5)
    out = {}
    for name, (mpu, units) in STAGES.items():
        d = tmp_path_factory.mktemp(f"stage_{name}")
        stage = _room_stage(d / "room.usda", mpu, units)
        with open(d / "s.csv", "w") as f:
            f.write("x,y,z,nx,ny,nz\n")
            for p, n in zip(pts * units, nrm):
                f.write(",".join(f"{v:.9g}" for v in (*p, *n)) + "\n")
        scale = mpu * units
        res = CliRunner().invoke(cli, [str(a) for a in (
            "solve", stage, "-o", d / "o.usda", "--bounces", 1, "--quality", "draft",
            "--texel-size", 0.25 * scale, "--sensors", d / "s.csv", "--sensors-out", d / "E.csv",
            "-q")], catch_exceptions=False)
        assert res.exit_code == 0, res.stderr
        rows = np.loadtxt(d / "E.csv", delimiter=",", skiprows=1, ndmin=2)
        out[name] = (rows, w, scale)
    return out


@pytest.mark.parametrize("name", list(STAGES))
def test_stage_mean_indirect_is_the_closed_room_truth(stage_runs, name):
    rows, w, scale = stage_runs[name]
    area = 2 * (ROOM_M[0] * ROOM_M[1] + ROOM_M[0] * ROOM_M[2] + ROOM_M[1] * ROOM_M[2]) * scale ** 2
    exp = closed_room_indirect(4 * np.pi * ISO_CD, area)
    e_ind = rows[:, 7]
    assert np.all(np.isfinite(e_ind)) and np.all(e_ind > 0)
    # Gauss 5 x 5 per face integrates the indirect field to ~2e-4 (measured on a solution)
    assert float((w * e_ind).sum() / w.sum()) == pytest.approx(exp, rel=0.01)
    # direct light: exact point source (cos / d^2), whatever the unit
    x = rows[:, :3] * (STAGES[name][0])
    d = x - LIGHT_M * scale
    r = np.linalg.norm(d, axis=1)
    np.testing.assert_allclose(rows[:, 6], ISO_CD * np.maximum(0, -(rows[:, 3:6] * d).sum(1) / r)
                               / r ** 2, rtol=1e-5)


@pytest.mark.parametrize("name", ["cm", "km"])
def test_stage_indirect_matches_the_metre_stage(stage_runs, name):
    ref, _, _ = stage_runs["m"]
    rows, _, scale = stage_runs[name]
    # lux scale as 1 / area: 1 for the centimetre room, 1e-6 for the kilometre room
    np.testing.assert_allclose(rows[:, 7] * scale ** 2, ref[:, 7], rtol=0.01)


# ----------------------------------------------------------------- degenerate and sliver input
ROOM_J = np.array([3.0, 2.0, 2.5])
LIGHT_J = np.array([1.1, 0.8, 1.9])
FIN = 0.1                                    # fin side [m]
NEEDLE = 0.5                                 # needle length [m], aspect 1e4


def junk_meshes():
    """Zero-area faces, 8 needles (aspect 1e4) in the air, a same-winding duplicate of part of
    the floor, and a double-sided fan of 3 square fins sharing one edge (non-manifold)."""
    zero = MeshData("zero", [[0.5, 0.5, 1.0], [0.5, 0.5, 1.0], [0.9, 0.5, 1.0],
                             [0.5, 0.7, 1.2], [0.6, 0.8, 1.3], [0.7, 0.9, 1.4]],
                    [[0, 1, 2], [3, 4, 5], [0, 0, 0]])
    pts, tri = [], []
    o = np.array([2.0, 1.2, 0.8])
    for k in range(8):
        a = np.pi * k / 8
        d = np.array([np.cos(a), np.sin(a), 0.3])
        d *= NEEDLE / np.linalg.norm(d)
        side = np.cross(d, [0, 0, 1.0])
        side /= np.linalg.norm(side)
        b = len(pts)
        pts += [o, o + d, o + 0.5 * d + side * NEEDLE * 1e-4]
        tri.append([b, b + 1, b + 2])
    needles = MeshData("needles", pts, tri)
    floor = box_mesh("floor", [0, 0, 0], ROOM_J, 2, inward=True)
    dup = MeshData("dup", floor.points, floor.triangles[:8])          # the floor's own faces
    e0 = np.array([2.2, 0.5, 0.9])
    e1 = e0 + [0, 0, FIN]
    pts, tri = [e0, e1], []
    for k in range(3):
        q = np.array([np.cos(2 * np.pi * k / 3), np.sin(2 * np.pi * k / 3), 0.0]) * FIN
        b = len(pts)
        pts += [e0 + q, e1 + q]
        tri += [[0, b, b + 1], [0, b + 1, 1]]
    fins = MeshData("fins", pts, tri, double_sided=True)
    return [zero, needles, dup, fins]


@pytest.fixture(scope="module")
def junk_solves():
    out = {}
    for junk in (False, True):
        room = box_mesh("room", [0, 0, 0], ROOM_J, 2, inward=True)
        scene = Scene([room] + (junk_meshes() if junk else []))
        occ = build_occluders(scene)
        out[junk] = solve_indirect(scene, point_light(LIGHT_J, 100.0, occ), occ,
                                   error_target=DRAFT, target_patches=300, seed=0)
    return out


def test_degenerate_and_sliver_input_changes_nothing(junk_solves):
    clean, junk = junk_solves[False], junk_solves[True]
    for sol in (clean, junk):
        assert sol.stats.converged and np.all(np.isfinite(sol.H_leaf))
        assert np.all(np.isfinite(sol.B_elem))
    pts, nrm, w = gauss_points(box_faces(np.zeros(3), ROOM_J), 5)
    g_clean = clean.gather(pts, nrm, theta=0.1)
    g_junk = junk.gather(pts, nrm, theta=0.1)
    assert np.all(np.isfinite(g_junk))
    area = 2 * (ROOM_J[0] * ROOM_J[1] + ROOM_J[0] * ROOM_J[2] + ROOM_J[1] * ROOM_J[2])
    exp = closed_room_indirect(4 * np.pi * 100.0, area)
    assert float((w * g_clean).sum() / w.sum()) == pytest.approx(exp, rel=0.01)
    # the junk holds 0.06 m^2 (fins, both sides) of 37 m^2: the room reads the same
    assert float((w * g_junk).sum() / w.sum()) == pytest.approx(float((w * g_clean).sum()
                                                                      / w.sum()), rel=0.01)
    # all the flux lands on the solver's surfaces (nothing that blocks light was dropped)
    assert junk.emitted_flux == pytest.approx(4 * np.pi * 100.0, rel=1e-4)


def test_solver_mesh_keeps_exactly_the_real_area_of_junk():
    room = box_mesh("room", [0, 0, 0], ROOM_J, 2, inward=True)
    a_clean = solver_area(build_solver_mesh(Scene([room]), target_patches=300))
    a_junk = solver_area(build_solver_mesh(Scene([room] + junk_meshes()), target_patches=300))
    # zero-area faces and the duplicate add nothing; the fins add 3 FIN^2 on each side; the
    # needles (1e-4 m^2 in all) may be collapsed by the remesher
    fins = 2 * 3 * FIN ** 2
    assert fins - 1e-9 <= a_junk - a_clean <= fins + 8 * 0.5 * NEEDLE * NEEDLE * 1e-4 + 1e-9


def test_partition_on_the_floor_grid_stays_in_the_solver_mesh():
    """A double-sided partition whose bottom edge lies on the floor's grid line (and whose end
    lies on a wall's): after welding, those edges carry 3 faces (non-manifold). The partition
    must still reflect light: its area is in the solver mesh, on both sides."""
    room = box_mesh("room", [0, 0, 0], ROOM_J, 2, inward=True)
    wall = grid_mesh("wall", [1.5, 0, 0], [0, 1, 0], [0, 0, 1.25], 1, 1, double_sided=True)
    mesh = build_solver_mesh(Scene([room, wall]), target_patches=300)
    assert solver_area(mesh) == pytest.approx(room.area + 2 * wall.area, rel=1e-9)
    c = mesh.tri.mean(1)
    on_wall = (np.abs(c[:, 0] - 1.5) < 1e-9) & (c[:, 1] < 1.0) & (c[:, 2] < 1.25)
    nx = np.cross(mesh.tri[:, 1] - mesh.tri[:, 0], mesh.tri[:, 2] - mesh.tri[:, 0])[:, 0]
    front = float(0.5 * np.abs(nx[on_wall & (nx > 0)]).sum())
    back = float(0.5 * np.abs(nx[on_wall & (nx < 0)]).sum())
    assert front == pytest.approx(wall.area, rel=1e-9) and back == pytest.approx(wall.area, rel=1e-9)


def test_two_opposite_faces_are_two_surfaces():
    """A zero-thickness wall modelled as two single-sided faces of opposite winding on the same
    vertices (two rooms' walls back to back): both sides stay, each with its own reflectance."""
    room = box_mesh("room", [0, 0, 0], ROOM_J, 2, inward=True)
    side_a = grid_mesh("a", [1.5, 0, 0], [0, 2, 0], [0, 0, 2.5], 2, 2, reflectance=0.5)  # +x
    side_b = grid_mesh("b", [1.5, 0, 0], [0, 0, 2.5], [0, 2, 0], 2, 2, reflectance=0.3)  # -x
    mesh = build_solver_mesh(Scene([room, side_a, side_b]), target_patches=300)
    assert solver_area(mesh) == pytest.approx(room.area + side_a.area + side_b.area, rel=1e-9)
    c = mesh.tri.mean(1)
    nx = np.cross(mesh.tri[:, 1] - mesh.tri[:, 0], mesh.tri[:, 2] - mesh.tri[:, 0])[:, 0]
    on = np.abs(c[:, 0] - 1.5) < 1e-9
    for sign, side in ((1, side_a), (-1, side_b)):
        sel = on & (sign * nx > 0)
        assert float(0.5 * np.abs(nx[sel]).sum()) == pytest.approx(side.area, rel=1e-9)
        np.testing.assert_array_equal(mesh.rho[sel], side.reflectance[0])


# ----------------------------------------------------------------- corner and T-junction
ROOM_T = np.array([4.0, 3.0, 2.5])
LIGHT_T = np.array([1.0, 1.5, 2.0])
BLOCK_LO = np.array([2.3, 1.0, 0.0])         # no vertex shared with the floor's 2 x 2 grid
BLOCK_HI = np.array([3.2, 2.1, 0.7])
LINE_Y = 0.6                                 # the line across the floor, in front of the block
#: lines across the floor, in front of and behind the block, for the element-border test (a
#: floor cut on a regular grid crosses ~10 element borders per line)
LINE_YS = (0.35, LINE_Y, 2.5)


@pytest.fixture(scope="module")
def tjunction():
    room = box_mesh("room", [0, 0, 0], ROOM_T, 2, inward=True)
    block = box_mesh("block", BLOCK_LO, BLOCK_HI, 1)          # closed, outward, on the floor
    scene = Scene([room, block])
    occ = build_occluders(scene)
    return solve_indirect(scene, point_light(LIGHT_T, 100.0, occ), occ, error_target=DRAFT,
                          target_patches=300, seed=0)


def _floor(xy):
    xy = np.atleast_2d(np.asarray(xy, float))
    return np.column_stack([xy, np.zeros(len(xy))]), np.tile([0.0, 0.0, 1.0], (len(xy), 1))


def test_no_light_under_a_closed_box_on_the_floor(tjunction):
    sol = tjunction
    rng = np.random.default_rng(0)
    xy = BLOCK_LO[:2] + (0.001 + 0.998 * rng.random((60, 2))) * (BLOCK_HI - BLOCK_LO)[:2]
    under = sol.gather(*_floor(xy))
    outside = sol.gather(*_floor([[1.0, 1.5], [3.6, 0.5], [2.0, 2.6]]))
    assert outside.min() > 0
    assert under.max() <= 1e-3 * outside.min()


def test_indirect_is_finite_and_converges_at_the_base_of_walls(tjunction):
    sol = tjunction
    d = np.array([1e-1, 1e-2, 1e-3, 1e-4])
    for xy in (np.column_stack([BLOCK_LO[0] - d, np.full(4, 1.5)]),     # toward the block
               np.column_stack([ROOM_T[0] - d, np.full(4, 0.5)]),       # toward the room wall
               np.column_stack([np.full(4, 2.0), d])):                 # toward the other wall
        g = sol.gather(*_floor(xy))
        assert np.all(np.isfinite(g)) and np.all(g > 0)
        assert abs(g[3] / g[2] - 1) < 0.01, g
        mean = closed_room_indirect(4 * np.pi * 100.0, sol.elements.area[sol.leaves].sum())
        assert g.max() < 3 * mean


def _floor_element_borders(sol, y0, lo=0.1, hi=3.9):
    """x of every edge of the floor's leaf elements that crosses the line y = y0, lo < x < hi."""
    el = sol.elements
    lv = sol.leaves[(el.normal[sol.leaves, 2] > 0.999) & (np.abs(el.centroid[sol.leaves, 2]) < 1e-9)]
    v = el.verts[lv]
    p, q = v.reshape(-1, 3), np.roll(v, -1, axis=1).reshape(-1, 3)
    cross = (p[:, 1] - y0) * (q[:, 1] - y0) < 0
    t = (y0 - p[cross, 1]) / (q[cross, 1] - p[cross, 1])
    x = np.unique(np.round(p[cross, 0] + t * (q[cross, 0] - p[cross, 0]), 9))
    return x[(x > lo) & (x < hi)], lv


def _containing_leaf(sol, leaves, xy):
    """Index into ``leaves`` of the floor leaf containing each point ``xy`` (k, 2)."""
    v = sol.elements.verts[leaves][:, :, :2]
    a, b, c = v[:, 0], v[:, 1], v[:, 2]
    p = xy[:, None, :]

    def cr(u, w):
        return u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0]

    s0, s1, s2 = cr(b - a, p - a), cr(c - b, p - b), cr(a - c, p - c)
    inside = (s0 >= 0) & (s1 >= 0) & (s2 >= 0)
    return inside.argmax(1)


def test_no_jump_at_receiver_element_borders(tjunction):
    sol = tjunction
    found = [_floor_element_borders(sol, y) for y in LINE_YS]
    leaves = found[0][1]
    xy = np.concatenate([np.column_stack([xb, np.full(len(xb), y)])
                         for (xb, _), y in zip(found, LINE_YS)])
    assert len(xy) >= 20
    step = np.array([1e-4, 0.0])
    minus = sol.gather(*_floor(xy - step))
    plus = sol.gather(*_floor(xy + step))
    jump = np.abs(plus - minus) / (0.5 * (plus + minus))
    assert jump.max() < 1e-3, (xy[jump.argmax()], jump.max())
    # the bound can fail: the receiver elements' own values jump by much more
    lm = _containing_leaf(sol, leaves, xy - step)
    lp = _containing_leaf(sol, leaves, xy + step)
    H = np.zeros(sol.elements.n)
    H[sol.leaves] = sol.H_leaf
    hm, hp = H[leaves[lm]], H[leaves[lp]]
    assert np.max(np.abs(hp - hm) / (0.5 * (hp + hm))) > 10 * 1e-3


def test_indirect_along_the_floor_is_smooth(tjunction):
    sol = tjunction
    h = 0.01
    x = np.arange(0.05, ROOM_T[0] - 0.05 + 1e-9, h)
    e = sol.gather(*_floor(np.column_stack([x, np.full(len(x), LINE_Y)])))
    assert np.all(np.isfinite(e)) and e.min() > 0
    # physics: h^2 |E''| from the same line at step 5 h
    curv = np.abs(second_differences(e[::5])).max() / 25.0
    d2 = np.abs(second_differences(e))
    assert np.all(d2 <= 4 * curv + 0.01 * e[1:-1]), (x[1:-1][d2.argmax()], d2.max() / e.max())


#: Lightmap texel size [m] of the floor lattice below.
TEXEL = 0.02


@pytest.fixture(scope="module")
def floor_texels(tjunction):
    """The floor as one lightmap chart at TEXEL: (points, normals, rows, cols, texel indirect)."""
    sol = tjunction
    xs = np.arange(TEXEL / 2, ROOM_T[0], TEXEL)
    ys = np.arange(TEXEL / 2, ROOM_T[1], TEXEL)
    cols, rows = (a.ravel() for a in np.meshgrid(np.arange(len(xs)), np.arange(len(ys))))
    p, n = _floor(np.column_stack([xs[cols], ys[rows]]))
    k = texel_spacing(sol, TEXEL, "draft")
    tex = gather_texels(sol, p, n, rows, cols, np.zeros(len(p), int), spacing=k)
    return p, n, rows, cols, tex


def test_lightmap_texels_under_the_box_are_dark(floor_texels):
    p, _, _, _, tex = floor_texels
    under = np.all((p[:, :2] > BLOCK_LO[:2]) & (p[:, :2] < BLOCK_HI[:2]), axis=1)
    assert under.sum() > 2000
    assert tex[under].max() <= 1e-3 * tex[~under].mean()


def test_lightmap_texels_along_the_floor_match_the_exact_gather(tjunction, floor_texels):
    p, n, rows, _, tex = floor_texels
    row = rows == int(np.argmin(np.abs(np.unique(p[:, 1]) - LINE_Y)))
    exact = tjunction.gather(p[row], n[row])
    # within the draft quality's own error target
    assert np.abs(tex[row] / exact - 1).max() < DRAFT


def test_lightmap_texels_next_to_the_box_match_the_exact_gather(tjunction, floor_texels):
    p, n, _, _, tex = floor_texels
    lo, hi = BLOCK_LO[:2] - 2 * TEXEL, BLOCK_HI[:2] + 2 * TEXEL
    ring = (np.all((p[:, :2] > lo) & (p[:, :2] < hi), axis=1)
            & ~np.all((p[:, :2] > BLOCK_LO[:2]) & (p[:, :2] < BLOCK_HI[:2]), axis=1))
    exact = tjunction.gather(p[ring], n[ring])
    assert np.abs(tex[ring] / exact - 1).max() < DRAFT


# ----------------------------------------------------------------- energy, non-convex room
def l_room_triangles(h=2.5):
    """Closed L-shaped room: floor (0..4 x 0..2) + (0..2 x 2..4), height h [m], inward faces
    (area 24 + 16 h m^2); 2 m squares as 2 triangles each."""
    Z = np.array([0.0, 0.0, h])
    parts = []
    for x, y in ((0, 0), (2, 0), (0, 2)):
        o = np.array([x, y, 0.0])
        parts.append(rect_grid(o, [2, 0, 0], [0, 2, 0], 1, 1))
        parts.append(rect_grid(o + Z, [0, 2, 0], [2, 0, 0], 1, 1))
    poly = [(0, 0), (4, 0), (4, 2), (2, 2), (2, 4), (0, 4)]
    for i in range(len(poly)):
        p = np.array([*poly[i], 0.0])
        q = np.array([*poly[(i + 1) % len(poly)], 0.0])
        parts.append(rect_grid(p, Z, q - p, 1, max(1, int(round(np.linalg.norm(q - p) / 2)))))
    return np.concatenate(parts)


@pytest.fixture(scope="module")
def l_room():
    tri = l_room_triangles()
    pts = tri.reshape(-1, 3)
    scene = Scene([MeshData("L", pts, np.arange(len(pts)).reshape(-1, 3), reflectance=RHO)])
    occ = soup_occluders(tri)
    # the light in one wing: the far end of the other wing is hidden from it
    sol = solve_indirect(scene, point_light([3.0, 1.0, 2.0], 100.0, occ), occ,
                         error_target=DRAFT, seed=0)
    return sol, 24.0 + 16 * 2.5


def test_l_shaped_room_mean_indirect(l_room):
    sol, area = l_room
    phi = 4 * np.pi * 100.0
    assert sol.stats.converged
    assert solver_area(sol.mesh) == pytest.approx(area, rel=1e-9)
    assert sol.emitted_flux == pytest.approx(phi, rel=1e-3)
    exp = closed_room_indirect(phi, area)
    assert leaf_area_mean(sol, sol.H_leaf) == pytest.approx(exp, rel=0.01)


def test_l_shaped_room_energy_balance(l_room):
    sol, _ = l_room
    # (+0.124 % at 20af431, before the form-factor normalisation on enclosed patches)
    assert sol.absorbed_flux == pytest.approx(sol.emitted_flux, rel=1e-3)
