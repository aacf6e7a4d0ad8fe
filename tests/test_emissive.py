"""Emissive surfaces (radiosity/emissive.py) against closed forms."""

import math

import numpy as np

from radiosity.analytic import disk_illuminance_parallel, polygon_illuminance
from radiosity.direct import direct_illuminance
from radiosity.emissive import EmissiveMesh
from radiosity.visibility import Occluders


def test_emitting_rectangle_and_disk():
    lum = 250.0
    rng = np.random.default_rng(2)
    x = np.column_stack([rng.uniform(-2, 2, 80), rng.uniform(-2, 2, 80), rng.uniform(0, 1.9, 80)])
    n = np.tile([0.0, 0.0, 1.0], (80, 1))
    # a 1 x 0.5 rectangle at z = 2 facing down (two triangles wound for a -Z normal)
    rect = np.array([[-.5, -.25, 2], [.5, -.25, 2], [.5, .25, 2], [-.5, .25, 2.0]])
    mesh = EmissiveMesh("r", rect, [[0, 2, 1], [0, 3, 2]], lum)
    ref = np.array([polygon_illuminance(p, q, rect, lum) for p, q in zip(x, n)])
    np.testing.assert_allclose(mesh.illuminance(x, n), ref, rtol=1e-9)
    # a disk of radius 0.4 as a 512-gon fan facing down
    k = 512
    ang = 2 * math.pi * np.arange(k) / k
    r = 0.4 / math.sqrt(math.sin(2 * math.pi / k) * k / (2 * math.pi))  # same area as the disk
    pts = np.vstack([[0, 0, 2.0], np.column_stack([r * np.cos(ang), r * np.sin(ang),
                                                   np.full(k, 2.0)])])
    tris = [[0, 1 + (i + 1) % k, 1 + i] for i in range(k)]
    disk = EmissiveMesh("d", pts, tris, lum)
    ref = np.array([disk_illuminance_parallel(2 - p[2], math.hypot(p[0], p[1]), 0.4, lum)
                    for p in x])
    np.testing.assert_allclose(disk.illuminance(x, n), ref, rtol=1e-3)
    assert disk.flux_lm == np.float64(math.pi * lum * math.pi * 0.4 ** 2).item() or \
        abs(disk.flux_lm / (math.pi * lum * math.pi * 0.16) - 1) < 1e-9
    # behind a one-sided emitter: nothing; a double-sided one lights both sides
    above = np.array([[0.0, 0.0, 3.0]])
    assert mesh.illuminance(above, [[0, 0, -1.0]])[0] == 0.0
    both = EmissiveMesh("b", rect, [[0, 2, 1], [0, 3, 2]], lum, double_sided=True)
    assert both.illuminance(above, [[0, 0, -1.0]])[0] > 0


def test_receiver_plane_cutting_the_emitter_is_clipped():
    lum = 1.0
    rect = np.array([[-.5, -.5, 2], [.5, -.5, 2], [.5, .5, 2], [-.5, .5, 2.0]])
    mesh = EmissiveMesh("r", rect, [[0, 2, 1], [0, 3, 2]], lum)
    x = np.array([[0.0, 0.0, 1.0]])
    n = np.array([[1.0, 0.0, 1.0]]) / math.sqrt(2)  # tilted: its plane cuts the emitter
    ref = polygon_illuminance(x[0], n[0], rect, lum)  # clips the polygon itself
    assert abs(mesh.illuminance(x, n)[0] / ref - 1) < 1e-9


def test_soft_shadow_of_an_emitting_panel():
    rect = np.array([[-.25, -.25, 2], [.25, -.25, 2], [.25, .25, 2], [-.25, .25, 2.0]])
    mesh = EmissiveMesh("r", rect, [[0, 2, 1], [0, 3, 2]], 100.0)
    occ = Occluders(np.array([[-5, -5, 1], [0, -5, 1], [0, 5, 1], [-5, 5, 1.0]]),
                    np.array([[0, 1, 2], [0, 2, 3]]))
    xf = np.linspace(-0.5, 0.5, 41)
    x = np.column_stack([xf, 0 * xf, 0 * xf])
    n = np.tile([0.0, 0.0, 1.0], (len(xf), 1))
    e = direct_illuminance(x, n, [mesh], occ)
    full = mesh.illuminance(x[-1:], n[-1:])[0]
    assert np.all(e[xf < -0.26] == 0) and np.allclose(e[xf > 0.26], mesh.illuminance(
        x[xf > 0.26], n[xf > 0.26]))
    mid = (xf > -0.2) & (xf < 0.2)
    assert np.all((e[mid] > 0) & (e[mid] < full)) and np.all(np.diff(e[mid]) > 0)


def _room_usda(path, emissive_rgb=(1.0, 1.0, 1.0), mesh_light=False):
    """A closed 4 x 3 x 2.5 m room (Z-up, m), reflectance 0.5, lit only by its ceiling."""
    X, Y, Z = 4.0, 3.0, 2.5
    faces = {  # inward-facing quads
        "Floor": [(0, 0, 0), (X, 0, 0), (X, Y, 0), (0, Y, 0)],
        "Ceiling": [(0, 0, Z), (0, Y, Z), (X, Y, Z), (X, 0, Z)],
        "South": [(0, 0, 0), (0, 0, Z), (X, 0, Z), (X, 0, 0)],
        "North": [(0, Y, 0), (X, Y, 0), (X, Y, Z), (0, Y, Z)],
        "West": [(0, 0, 0), (0, Y, 0), (0, Y, Z), (0, 0, Z)],
        "East": [(X, 0, 0), (X, 0, Z), (X, Y, Z), (X, Y, 0)],
    }
    mats = f"""
    def Material "Grey" {{
        token outputs:surface.connect = </Room/Grey/S.outputs:surface>
        def Shader "S" {{
            uniform token info:id = "UsdPreviewSurface"
            color3f inputs:diffuseColor = (0.5, 0.5, 0.5)
            token outputs:surface
        }}
    }}
    def Material "Glow" {{
        token outputs:surface.connect = </Room/Glow/S.outputs:surface>
        def Shader "S" {{
            uniform token info:id = "UsdPreviewSurface"
            color3f inputs:diffuseColor = (0.5, 0.5, 0.5)
            color3f inputs:emissiveColor = {tuple(emissive_rgb)}
            token outputs:surface
        }}
    }}"""
    meshes = ""
    for name, quad in faces.items():
        glow = name == "Ceiling"
        api = ('"MaterialBindingAPI", "MeshLightAPI"' if glow and mesh_light
               else '"MaterialBindingAPI"')
        extra = "float inputs:intensity = 80\n" if glow and mesh_light else ""
        mat = "Glow" if glow and not mesh_light else "Grey"
        meshes += f"""
    def Mesh "{name}" (prepend apiSchemas = [{api}]) {{
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = {quad}
        uniform token subdivisionScheme = "none"
        rel material:binding = </Room/{mat}>
        {extra}
    }}"""
    path.write_text(f'#usda 1.0\n(\n defaultPrim = "Room"\n metersPerUnit = 1\n upAxis = "Z"\n)\n'
                    f'def Xform "Room" {{{mats}{meshes}\n}}\n')
    return X, Y, Z, faces


def _surface_sensors(faces, k=8):
    rows, weights = [], []
    for quad in faces.values():
        q = np.array(quad, float)
        e1, e2 = q[1] - q[0], q[3] - q[0]
        nrm = np.cross(e1, e2)
        area = np.linalg.norm(nrm)
        nrm /= area
        for i in range(k):
            for j in range(k):
                p = q[0] + (i + 0.5) / k * e1 + (j + 0.5) / k * e2 + 1e-3 * nrm
                rows.append([*p, *nrm])
                weights.append(area / k ** 2)
    return np.array(rows), np.array(weights)


def test_closed_room_lit_by_an_emissive_ceiling_balances_energy(tmp_path):
    from usdgonio.cli import main as cli_main  # noqa: F401  (the CLI entry point exists)
    from usdgonio.solve import SolveOptions, solve

    stage = tmp_path / "room.usda"
    X, Y, Z, faces = _room_usda(stage)
    sensors, weights = _surface_sensors(faces)
    csv = tmp_path / "s.csv"
    np.savetxt(csv, sensors, delimiter=",", header="x,y,z,nx,ny,nz", comments="")
    res = solve(stage, tmp_path / "out.usda",
                SolveOptions(quality="draft", sensors=csv, sensors_out=tmp_path / "E.csv",
                             lightmaps=False, emissive_scale=100.0))
    assert any(getattr(L, "name", "") == "/Room/Ceiling" for L in res.lights)
    assert not any(item["kind"] == "emissive material" for item in res.report["not_solved"])
    e = res.sensors.e_total
    area = weights.sum()
    flux = math.pi * 100.0 * X * Y               # the ceiling's Lambertian emission, pi L A
    mean = float((e * weights).sum() / area)     # closed, rho = 0.5 everywhere
    assert abs(mean / (flux / (area * 0.5)) - 1) <= 0.02
    # the floor's direct light: the ceiling is a uniform emitting rectangle over it
    floor = sensors[:, 2] < 0.01
    ceiling = np.array(faces["Ceiling"], float)
    ref = np.array([polygon_illuminance(p[:3], p[3:], ceiling, 100.0) for p in sensors[floor]])
    np.testing.assert_allclose(res.sensors.e_direct[floor], ref, rtol=1e-6)
