"""The sensors-only solve (``--no-lightmaps``): its error target is one of the sensors' *total*
illuminance, and it pays only for what a few hundred points need.

* Against analytic truth: inside a closed sphere of uniform reflectance the indirect
  illuminance is uniform, ``Phi rho / (A (1 - rho))`` (``hard_scenes.sphere``); the direct light
  of an off-centre source is exact. The E_total target is met, and the solve is coarser than one
  asked for the same target on the indirect light alone.
* Start-up: ``usdgonio --help`` loads no numerical library; a sensor grid's solve never loads
  what it does not use (numba, OpenImageIO).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from radiosity.bake import build_occluders
from radiosity.hr import solve_indirect

from hard_scenes import direct_of, sphere

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def lit_sphere():
    # a source 0.8 m off the centre of a 1.5 m sphere: direct light varies 20x over the wall,
    # indirect is 28 % of the mean total
    case = sphere(0.3, level=3, radius=1.5, offset=0.8, n_sensors=100)
    occ = build_occluders(case.scene)
    direct = direct_of(case.lights, occ)
    ed = direct(case.points, case.normals)
    truth = case.flux * case.rho / (case.area * (1 - case.rho))
    return case, occ, direct, ed, truth


def _solve(lit_sphere, target, with_direct):
    case, occ, direct, ed, _ = lit_sphere
    imp = (case.points, case.normals) + ((ed,) if with_direct else ())
    return solve_indirect(case.scene, direct, occ, error_target=target, importance_points=imp,
                          target_patches=250, seed=0)


def test_total_light_target_is_met_against_the_analytic_sphere(lit_sphere):
    case, _, _, ed, truth = lit_sphere
    sol = _solve(lit_sphere, 0.01, True)
    assert sol.stats.converged and sol.error_estimate <= 0.01
    g = sol.gather(case.points, case.normals, theta=0.3)
    err = np.abs((ed + g) / (ed + truth) - 1)
    assert err.mean() <= 0.01
    # the estimate bounds what was reached (it is an estimate of the same quantity)
    assert err.mean() <= sol.error_estimate


def test_total_light_target_refines_less_than_the_same_target_on_indirect(lit_sphere):
    on_total = _solve(lit_sphere, 0.002, True)
    on_indirect = _solve(lit_sphere, 0.002, False)
    assert on_total.stats.converged and on_indirect.stats.converged
    # indirect is ~28 % of the total here: the same number on E_total allows ~3x the error
    assert on_total.stats.links < 0.8 * on_indirect.stats.links


def _imported(args: list[str], modules: list[str]) -> dict:
    """Run ``usdgonio ARGS`` in a fresh interpreter; which of ``modules`` it imported."""
    code = ("import sys, json, runpy\n"
            f"sys.argv = ['usdgonio'] + {args!r}\n"
            "try:\n    runpy.run_module('usdgonio', run_name='__main__')\n"
            "except SystemExit as e:\n    assert not e.code, e.code\n"
            f"print(json.dumps({{m: m in sys.modules for m in {modules!r}}}))\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT),
                                                                   os.environ.get("PYTHONPATH")])))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd=ROOT, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_help_imports_no_numerical_library():
    heavy = ["numba", "pymeshlab", "scipy", "pxr", "embreex", "radiosity.hr"]
    assert not any(_imported(["--help"], heavy).values())
    assert not any(_imported(["solve", "--help"], heavy).values())


def test_sensor_grid_solve_loads_no_compiler(tmp_path):
    stage = ROOT / "stages" / "slater_room.usda"
    got = _imported(["solve", str(stage), "-o", str(tmp_path / "out.usda"), "--no-lightmaps",
                     "--error-target", "0.01", "-q", "--report", str(tmp_path / "r.json")],
                    ["numba", "radiosity.hr.gather_kernels", "radiosity.hr.gather_numpy",
                     "scipy.spatial", "OpenImageIO"])
    assert got == {"numba": False, "radiosity.hr.gather_kernels": False,
                   "radiosity.hr.gather_numpy": True, "scipy.spatial": False,
                   "OpenImageIO": False}
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["indirect"]["converged"] and report["indirect"]["error_estimate"] <= 0.01


def test_second_solve_reads_the_solver_mesh_from_the_cache(tmp_path, monkeypatch):
    """The Slater room's 1152 input triangles are remeshed to ~250 root patches (pymeshlab):
    a second solve of the stage reads them from the on-disk cache, with the same results."""
    monkeypatch.setenv("USDGONIO_CACHE_DIR", str(tmp_path / "cache"))
    stage = ROOT / "stages" / "slater_room.usda"
    from pxr import Usd

    loaded, lux = [], []
    for i in range(3):
        out = tmp_path / f"out{i}.usda"
        args = ["solve", str(stage), "-o", str(out), "--no-lightmaps", "--error-target", "0.02",
                "-q"]
        loaded.append(_imported(args + (["--no-cache"] if i == 2 else []), ["pymeshlab"]))
        opened = Usd.Stage.Open(str(out))
        lux.append(list(opened.GetPrimAtPath("/Room/Grid")
                        .GetAttribute("gonio:sensor:illuminance").Get()))
    assert [d["pymeshlab"] for d in loaded] == [True, False, True]
    assert lux[0] == lux[1] == lux[2] and len(lux[0]) == 169
    assert len(list((tmp_path / "cache").glob("mesh-*.npz"))) == 1


def test_input_within_the_patch_budget_is_kept_without_remeshing():
    """A well-shaped input no larger than the patch budget becomes the root patches as it is
    (no pymeshlab); over the budget, or with a sliver, it is remeshed."""
    from radiosity.geometry import MeshData, Scene
    from radiosity.hr import build_solver_mesh

    from helpers import rect_grid

    X, Y = np.array([3.0, 0, 0]), np.array([0, 2.0, 0])
    tri = rect_grid(np.zeros(3), X, Y, 6, 4)                      # 48 triangles, 0.5 m cells
    scene = Scene([MeshData("floor", tri.reshape(-1, 3), np.arange(3 * len(tri)).reshape(-1, 3),
                            reflectance=0.4)])
    kept = build_solver_mesh(scene, target_patches=48)  # target edge 0.54 m: none to split
    np.testing.assert_array_equal(kept.tri, tri)
    assert len(build_solver_mesh(scene, target_patches=20)) < len(tri)   # over the budget
    sliver = tri.copy()
    sliver[0, 2] = sliver[0, 0] + 1e-3 * (sliver[0, 1] - sliver[0, 0]) + [0, 1e-3, 0]
    other = Scene([MeshData("floor", sliver.reshape(-1, 3),
                            np.arange(3 * len(tri)).reshape(-1, 3), reflectance=0.4)])
    assert not np.array_equal(build_solver_mesh(other, target_patches=48).tri, sliver)


def test_coarse_input_is_cut_exactly_without_remeshing():
    """A room of a few big quads (12 triangles) is cut into similar triangles on each one's own
    grid, within the patch budget: the same surface exactly (every piece in its parent's plane
    and winding, the areas per reflectance summing to the input's), no edge over the allowed
    slack, a sliver still goes to the remesher."""
    from radiosity.geometry import MeshData, Scene
    from radiosity.hr import build_solver_mesh
    from radiosity.hr.mesh import SPLIT_SLACK

    from helpers import rect_grid

    faces = [((0, 0, 0), (0, 4, 0), (6, 0, 0), 0.2), ((0, 0, 3), (6, 0, 0), (0, 4, 0), 0.7),
             ((0, 0, 0), (6, 0, 0), (0, 0, 3), 0.5), ((0, 4, 0), (0, 0, 3), (6, 0, 0), 0.5),
             ((0, 0, 0), (0, 0, 3), (0, 4, 0), 0.5), ((6, 0, 0), (0, 4, 0), (0, 0, 3), 0.5)]
    meshes = [MeshData(f"f{i}", t.reshape(-1, 3), np.arange(6).reshape(-1, 3), reflectance=r)
              for i, (o, u, v, r) in enumerate(faces) for t in [rect_grid(o, u, v, 1, 1)]]
    parents = np.concatenate([rect_grid(o, u, v, 1, 1) for o, u, v, _ in faces])
    rho_in = np.repeat([f[3] for f in faces], 2)
    for budget in (250, 1000):
        mesh = build_solver_mesh(Scene(meshes), target_patches=budget)
        assert 0.5 * budget < len(mesh) <= budget
        v = mesh.tri
        area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
        edge = np.linalg.norm(v - np.roll(v, 1, axis=1), axis=-1).max()
        assert edge <= SPLIT_SLACK * 4 / 3 * mesh.target_length * (1 + 1e-9)
        # each piece lies in one parent's plane, with the parent's winding
        pn = np.cross(parents[:, 1] - parents[:, 0], parents[:, 2] - parents[:, 0])
        pn /= np.linalg.norm(pn, axis=1, keepdims=True)
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        d = np.abs(np.einsum("tpjk,pk->tpj", v[:, None] - parents[None, :, :1], pn)).max(-1)
        home = np.argmin(d, axis=1)
        assert d[np.arange(len(v)), home].max() < 1e-12
        assert (np.einsum("tk,tk->t", n, pn[home]) > 1 - 1e-12).all()
        np.testing.assert_allclose(mesh.rho, rho_in[home])
        for r in (0.2, 0.7, 0.5):
            np.testing.assert_allclose(area[mesh.rho == r].sum(),
                                       {0.2: 24.0, 0.7: 24.0, 0.5: 60.0}[r], rtol=1e-12)
    from radiosity.hr.mesh import _subdivision

    pts = parents.reshape(-1, 3)
    tri = np.arange(len(pts)).reshape(-1, 3)
    assert _subdivision(pts, tri, 250, 1.0) is not None
    pts[2] = [0.01, 2.0, 0.0]                                     # a sliver: remeshed
    assert _subdivision(pts, tri, 250, 1.0) is None
