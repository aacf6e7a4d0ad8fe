"""The solver mesh of dirty input at scale (issue 9 §2): simplified first, no global repair.

Generated dirty meshes (``hard_scenes.dirty_mesh``: duplicated faces, some of opposite
winding, zero-area faces, needles, non-manifold fans of fins, an open shell) of 1e5 triangles,
three instances of one of them, in a room:

* the solver mesh is built under a 2 GB address-space cap (a subprocess with
  ``resource.setrlimit``) -- the old global repair raised std::bad_alloc at 800 k triangles --
  within the memory its plan (``build_bytes``) promised;
* its patch count follows the budget, not the input (< 5000 for a 1000 budget);
* it keeps the input's area (within 1 %: the collapse moves the surface by a fraction of a
  patch, specks are below 1e-4 of a patch) and every triangle is well formed;
* instances share the prototype's work: their simplified patches are the prototype's mapped by
  the instance's transform (same count, same area);
* many small meshes (60 dirty tori, each ~1 m^2, far below a patch, in a 20 x 20 m room) do
  not each keep a floor of patches: the budget is global (2603 patches for a budget of 1000,
  main had 25 k), and the props keep their area.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

SCRIPT = textwrap.dedent("""
    import resource, sys, json
    resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
    sys.path.insert(0, %r)
    import numpy as np
    from hard_scenes import dirty_mesh, area_of
    from radiosity.geometry import MeshData, Scene, box_mesh
    from radiosity.hr import build_solver_mesh
    d = dirty_mesh(100_000)
    meshes = [box_mesh("room", [-2, -2, -1], [4, 4, 2.5], n=2, inward=True)]
    for i in range(3):
        a = 0.7 * i
        R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        meshes.append(MeshData(f"inst{i}", d.points @ R.T + [1.5 * i, 0, 0], d.triangles))
    scene = Scene(meshes)
    from radiosity.hr.mesh import build_bytes
    from radiosity.memory import peak_resident_bytes, resident_bytes
    import pymeshlab
    planned = build_bytes(scene, 1000)
    before = resident_bytes()
    m = build_solver_mesh(scene, target_patches=1000)
    used = peak_resident_bytes() - before
    t = m.tri
    cr = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    longest = np.sqrt(np.max([((t[:, i] - t[:, j]) ** 2).sum(1) for i, j in ((0, 1), (1, 2), (2, 0))], 0))
    print(json.dumps({"input": scene.n_triangles, "patches": len(t), "area": float(cr.sum() / 2),
                      "input_area": sum(area_of(x.points, x.triangles) for x in meshes),
                      "min_shape": float((cr / longest ** 2).min()),
                      "finite": bool(np.isfinite(t).all()), "planned": planned, "used": used}))
""") % str(HERE)


def test_dirty_instances_at_scale_under_a_memory_cap():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    import json

    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["input"] > 300_000
    assert r["patches"] < 5000
    assert r["finite"] and r["min_shape"] > 0
    assert abs(r["area"] / r["input_area"] - 1) < 0.01
    # the memory plan of the build (radiosity.hr.mesh.build_bytes) covers what it used, and is
    # not the 2000 B per input triangle it once was (0.6 GB here)
    assert r["used"] <= r["planned"] < 1000 * r["input"], (r["used"], r["planned"])


def test_instances_share_the_prototype_simplification():
    from hard_scenes import dirty_mesh
    from radiosity.geometry import MeshData, Scene
    from radiosity.hr.mesh import simplify_scene

    d = dirty_mesh(20_000)
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    moved = MeshData("b", d.points @ R.T * 2.0 + [5, 0, 0], d.triangles)
    pts, tri, rows = simplify_scene(Scene([d, moved]), target_length=0.5)
    half = len(tri) // 2
    assert len(tri) == 2 * half and len(tri) < 0.2 * 2 * len(d.triangles)
    a, b = pts[tri[:half]], pts[tri[half:]]
    # the second is the first mapped by the instance's transform (rotation, scale 2, shift)
    assert np.allclose(b, a @ R.T * 2.0 + [5, 0, 0], atol=1e-9)


def test_many_small_meshes_keep_the_budget_and_their_area():
    from hard_scenes import area_of, dirty_mesh
    from radiosity.geometry import MeshData, Scene, box_mesh
    from radiosity.hr import build_solver_mesh

    rng = np.random.default_rng(3)
    meshes = [box_mesh("room", [-10, -10, 0], [20, 20, 3], n=2, inward=True)]
    for i in range(60):   # distinct props (seeds), no instances to share work
        d = dirty_mesh(1500, seed=i)
        meshes.append(MeshData(f"p{i}", d.points * 0.5 + [rng.uniform(-9, 9),
                                                          rng.uniform(-9, 9), 0.1],
                               d.triangles, reflectance=0.5))
    m = build_solver_mesh(Scene(meshes), target_patches=1000)
    t = m.tri
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    # the room alone takes ~900 of the budget; the 60 props ~20 patches each, not ~400
    assert len(t) < 3000
    assert (area > 0).all() and np.isfinite(t).all()
    props = sum(area_of(x.points, x.triangles) for x in meshes[1:])
    room = area_of(meshes[0].points, meshes[0].triangles)
    # the props keep their area but for their duplicated faces (2 % of them, merged): 1.6 %
    # less (without the area condition on the coarse shapes: 8 % less)
    assert -0.03 < (area.sum() - room) / props - 1 < 0.005


def test_flat_props_stay_where_they_are_authored():
    # many small flat props (posters, rugs) collapsed to coarse shapes: inflating a flat shape
    # changes no area, and the old bisection then moved it to one end of its reach (a plate at
    # z 0.5 came back at 0.51: into the wall or the floor)
    from radiosity.geometry import Scene, box_mesh, grid_mesh
    from radiosity.hr import build_solver_mesh

    meshes = [box_mesh("room", [-10, -10, 0], [20, 20, 3], n=2, inward=True)]
    for i in range(60):
        x, y = divmod(i, 8)
        meshes.append(grid_mesh(f"rug{i}", [-9 + 2 * x, -9 + 2 * y, 0.5], [0.3, 0, 0],
                                [0, 0.2, 0], 14, 14))
    m = build_solver_mesh(Scene(meshes), target_patches=1000)
    c = m.tri.mean(axis=1)
    rugs = (np.abs(c[:, 2] - 0.5) < 0.2) & (np.abs(c[:, 0]) < 9.9) & (np.abs(c[:, 1]) < 9.9)
    assert rugs.sum() >= 60
    assert np.abs(m.tri[rugs][..., 2] - 0.5).max() < 1e-9


def test_shape_distance_is_reproducible_in_one_process():
    # pymeshlab's face sampling draws from an unseeded generator: the same coarse shape was
    # judged 0.0419 / 0.0423 / 0.0423 by three calls, so a second build could collapse differently
    import pymeshlab

    from hard_scenes import icosphere
    from radiosity.hr.mesh import shape_distance

    fine, coarse = icosphere(3, 0.5), icosphere(1, 0.5)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=fine[0], face_matrix=fine[1].astype(np.int32)))
    got = {shape_distance(ms, 0, *coarse) for _ in range(3)}
    assert len(got) == 1 and ms.mesh_number() == 1
    rms, top = got.pop()
    # the chords of an 80-face icosphere of radius 0.5: the deepest face centre ~0.05 m inside
    assert 0.005 < rms < top < 0.08
