"""usdgonio.stage.scene: renderable meshes of a composed stage, in metres and Z-up."""

from __future__ import annotations

import math

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Usd  # noqa: E402

from usdgonio.errors import UsdGonioError  # noqa: E402
from usdgonio.stage import StageError, read_scene  # noqa: E402
from usdgonio.stage.triangulate import triangulate  # noqa: E402


def write_stage(tmp_path, body: str, *, up: str = "Z", mpu: float = 1.0, name: str = "s.usda",
                default_prim: str = "World"):
    header = f'#usda 1.0\n(\n    defaultPrim = "{default_prim}"\n    metersPerUnit = {mpu!r}\n' \
             f'    upAxis = "{up}"\n)\n\n'
    path = tmp_path / name
    path.write_text(header + body, encoding="utf-8")
    return path


def mesh_usda(name: str, points, counts, indices, extra: str = "", scheme: str = "none") -> str:
    pts = ", ".join(f"({x!r}, {y!r}, {z!r})" for x, y, z in points)
    return (f'def Mesh "{name}"\n{{\n'
            f'    uniform token subdivisionScheme = "{scheme}"\n'
            f'    int[] faceVertexCounts = {list(counts)}\n'
            f'    int[] faceVertexIndices = {list(indices)}\n'
            f'    point3f[] points = [{pts}]\n{extra}}}\n')


def indent(text: str, n: int = 4) -> str:
    return "".join(" " * n + line if line.strip() else line for line in text.splitlines(True))


def by_name(scene):
    return {m.name: m for m in scene.meshes}


def tri_normals(m):
    p = m.points
    t = m.triangles
    n = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


# Engine-frame (metres, Z-up) scene used for the unit/axis tests: a 2 m x 1 m floor quad and a
# wall quad, under a parent translated by (1, 2, 0.5) m and turned 90 degrees about up.
FLOOR_M = [(0, 0, 0), (2, 0, 0), (2, 1, 0), (0, 1, 0)]
WALL_M = [(0, 0, 0), (0, 1, 0), (0, 1, 1), (0, 0, 1)]
T_M = (1.0, 2.0, 0.5)


def expected_engine(points):
    """Rotate 90 degrees about +Z then translate by T_M (hand-written, independent of frame.py)."""
    return np.array([(T_M[0] - y, T_M[1] + x, T_M[2] + z) for x, y, z in points], dtype=float)


def scene_in(up: str, unit: float):
    """The same physical scene authored with ``upAxis = up`` and ``metersPerUnit = unit``."""
    def conv(p):
        x, y, z = (c / unit for c in p)
        return (x, z, -y) if up == "Y" else (x, y, z)  # Z-up (x, y, z) is Y-up (x, z, -y)

    t = conv(T_M)
    rot = "rotateY" if up == "Y" else "rotateZ"
    body = (f'def Xform "World"\n{{\n    def Xform "Room"\n    {{\n'
            f'        double3 xformOp:translate = ({t[0]!r}, {t[1]!r}, {t[2]!r})\n'
            f'        float xformOp:{rot} = 90\n'
            f'        uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:{rot}"]\n'
            + indent(mesh_usda("Floor", [conv(p) for p in FLOOR_M], [4], [0, 1, 2, 3]), 8)
            + indent(mesh_usda("Wall", [conv(p) for p in WALL_M], [4], [0, 1, 2, 3]), 8)
            + "    }\n}\n")
    return body


@pytest.mark.parametrize("up,unit", [("Z", 1.0), ("Y", 1.0), ("Z", 0.01), ("Y", 0.01),
                                     ("Z", 1000.0)])
def test_units_and_axes_give_the_same_engine_geometry(tmp_path, up, unit):
    path = write_stage(tmp_path, scene_in(up, unit), up=up, mpu=unit)
    scene = read_scene(Usd.Stage.Open(str(path)))
    meshes = by_name(scene)
    assert set(meshes) == {"/World/Room/Floor", "/World/Room/Wall"}
    np.testing.assert_allclose(meshes["/World/Room/Floor"].points, expected_engine(FLOOR_M),
                               atol=1e-9 * max(1.0, unit))
    np.testing.assert_allclose(meshes["/World/Room/Wall"].points, expected_engine(WALL_M),
                               atol=1e-9 * max(1.0, unit))
    # the floor faces up in every stage: winding is kept through the axis change
    np.testing.assert_allclose(tri_normals(meshes["/World/Room/Floor"]), [[0, 0, 1]] * 2,
                               atol=1e-9)
    assert scene.meters_per_unit == pytest.approx(unit)
    assert scene.up_axis == up


def test_transformed_parents_and_scale(tmp_path):
    body = ('def Xform "World"\n{\n'
            '    double3 xformOp:scale = (2, 2, 2)\n'
            '    uniform token[] xformOpOrder = ["xformOp:scale"]\n'
            '    def Xform "A"\n    {\n'
            '        double3 xformOp:translate = (0, 0, 3)\n'
            '        uniform token[] xformOpOrder = ["xformOp:translate"]\n'
            + indent(mesh_usda("M", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2]), 8)
            + "    }\n}\n")
    scene = read_scene(write_stage(tmp_path, body))
    m = scene.meshes[0]
    # local p -> translate (0, 0, 3) -> scale 2  => 2 p + (0, 0, 6)
    np.testing.assert_allclose(m.points, [(0, 0, 6), (2, 0, 6), (0, 2, 6)])
    assert m.local_to_engine.shape == (4, 4)
    np.testing.assert_allclose(np.c_[[(0, 1, 0)], 1] @ m.local_to_engine, [(0, 2, 6, 1)])


def test_instance_proxies_are_read_with_their_instance_roots(tmp_path):
    proto = mesh_usda("Body", [(0, 0, 0), (0.2, 0, 0), (0.2, 0.2, 0), (0, 0.2, 0)], [4],
                      [0, 1, 2, 3])
    body = ('def Xform "World"\n{\n'
            + "".join(f'    def Xform "Prop{i}" (\n        instanceable = true\n'
                      f'        prepend references = </Proto>\n    )\n    {{\n'
                      f'        double3 xformOp:translate = ({i}, 0, 0)\n'
                      f'        uniform token[] xformOpOrder = ["xformOp:translate"]\n    }}\n'
                      for i in range(2))
            + '}\n\nclass Xform "Proto"\n{\n' + indent(proto) + "}\n")
    scene = read_scene(write_stage(tmp_path, body))
    meshes = by_name(scene)
    assert set(meshes) == {"/World/Prop0/Body", "/World/Prop1/Body"}  # the class is not read
    for i in range(2):
        m = meshes[f"/World/Prop{i}/Body"]
        assert m.instance_roots == (f"/World/Prop{i}",)
        assert m.writable
        np.testing.assert_allclose(m.points.mean(axis=0), (i + 0.1, 0.1, 0))


def test_point_instancer_expanded_with_proto_xform_and_invisible_ids(tmp_path):
    pebble = mesh_usda("Pebble", [(0, 0, 0), (0.1, 0, 0), (0, 0.1, 0)], [3], [0, 1, 2])
    body = ('def Xform "World"\n{\n'
            '    def PointInstancer "Scatter"\n    {\n'
            '        rel prototypes = [</World/Scatter/Prototypes/P>]\n'
            '        int[] protoIndices = [0, 0, 0]\n'
            '        point3f[] positions = [(0, 0, 1), (1, 0, 1), (2, 0, 1)]\n'
            '        quath[] orientations = [(1, 0, 0, 0), (0, 0, 0, 1), '
            '(1, 0, 0, 0)]\n'
            '        int64[] invisibleIds = [2]\n'
            '        def Scope "Prototypes"\n        {\n'
            '            def Xform "P"\n            {\n'
            '                double3 xformOp:translate = (0, 0, 0.5)\n'
            '                uniform token[] xformOpOrder = ["xformOp:translate"]\n'
            + indent(pebble, 16) + "            }\n        }\n    }\n}\n")
    scene = read_scene(write_stage(tmp_path, body))
    assert [m.instance_index for m in scene.meshes] == [0, 1]
    assert all(m.instancer_path == "/World/Scatter" and not m.writable for m in scene.meshes)
    assert all(m.path == "/World/Scatter/Prototypes/P/Pebble" for m in scene.meshes)
    # instance 0: prototype root translate then position: z = 0.5 + 1
    np.testing.assert_allclose(scene.meshes[0].points, [(0, 0, 1.5), (0.1, 0, 1.5), (0, 0.1, 1.5)],
                               atol=1e-6)
    # instance 1: turned 180 degrees about Z (a quaternion exact in half precision), at x = 1
    np.testing.assert_allclose(scene.meshes[1].points, [(1, 0, 1.5), (0.9, 0, 1.5),
                                                        (1, -0.1, 1.5)], atol=1e-6)
    assert len({m.name for m in scene.meshes}) == 2


def test_invisible_guide_and_proxy_prims_are_skipped(tmp_path):
    tri = ([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    body = ('def Xform "World"\n{\n'
            + indent(mesh_usda("Kept", *tri))
            + indent(mesh_usda("Render", *tri, extra='    uniform token purpose = "render"\n'))
            + indent(mesh_usda("Guide", *tri, extra='    uniform token purpose = "guide"\n'))
            + indent(mesh_usda("Proxy", *tri, extra='    uniform token purpose = "proxy"\n'))
            + indent(mesh_usda("Ghost", *tri, extra='    token visibility = "invisible"\n'))
            + '    def Xform "Hidden"\n    {\n        token visibility = "invisible"\n'
            + indent(mesh_usda("Child", *tri), 8) + "    }\n"
            + '    def Xform "GuideGroup"\n    {\n        uniform token purpose = "guide"\n'
            + indent(mesh_usda("Inherited", *tri), 8) + "    }\n"
            + '    def Xform "Off" (\n        active = false\n    )\n    {\n'
            + indent(mesh_usda("Inactive", *tri), 8) + "    }\n"
            + "}\n")
    scene = read_scene(write_stage(tmp_path, body))
    assert sorted(by_name(scene)) == ["/World/Kept", "/World/Render"]


def test_holes_remove_faces_but_keep_the_topology(tmp_path):
    pts = [(0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 1, 0), (1, 1, 0), (2, 1, 0)]
    body = 'def Xform "World"\n{\n' + indent(mesh_usda(
        "M", pts, [4, 4], [0, 1, 4, 3, 1, 2, 5, 4], extra="    int[] holeIndices = [1]\n")) + "}\n"
    m = read_scene(write_stage(tmp_path, body)).meshes[0]
    assert len(m.triangles) == 2 and set(m.face_of_triangle.tolist()) == {0}
    assert m.face_vertex_counts.tolist() == [4, 4] and m.n_corners == 8
    np.testing.assert_array_equal(m.face_vertex_indices[m.corner_of_triangle], m.triangles)


@pytest.mark.parametrize("orientation,scale_x,flipped", [("rightHanded", 1, False),
                                                         ("leftHanded", 1, True),
                                                         ("rightHanded", -1, True),
                                                         ("leftHanded", -1, False)])
def test_orientation_and_mirroring_set_the_front(tmp_path, orientation, scale_x, flipped):
    body = ('def Xform "World"\n{\n'
            f'    double3 xformOp:scale = ({scale_x}, 1, 1)\n'
            '    uniform token[] xformOpOrder = ["xformOp:scale"]\n'
            + indent(mesh_usda("M", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [4], [0, 1, 2, 3],
                               extra=f'    uniform token orientation = "{orientation}"\n'))
            + "}\n")
    m = read_scene(write_stage(tmp_path, body)).meshes[0]
    assert m.flipped is flipped
    # rightHanded CCW quad faces +Z; mirroring alone would flip the cross product, so it is
    # re-wound: the front stays where the transformed local normal points
    expected = -1.0 if (orientation == "leftHanded") else 1.0
    np.testing.assert_allclose(tri_normals(m)[:, 2], expected)
    np.testing.assert_array_equal(m.face_vertex_indices[m.corner_of_triangle], m.triangles)


def test_double_sided_flag(tmp_path):
    tri = ([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    body = ('def Xform "World"\n{\n' + indent(mesh_usda("One", *tri))
            + indent(mesh_usda("Two", *tri, extra="    uniform bool doubleSided = 1\n")) + "}\n")
    meshes = by_name(read_scene(write_stage(tmp_path, body)))
    assert not meshes["/World/One"].double_sided and meshes["/World/Two"].double_sided


def shoelace(xy):
    x, y = np.asarray(xy, float).T
    return 0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_concave_polygon_is_ear_clipped_with_its_area_and_winding():
    # an L-shaped hexagon and a concave "arrow" pentagon, counter-clockwise
    polys = [[(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)],
             [(0, 0), (1, 0), (1, 1), (0.5, 0.2), (0, 1)]]
    for poly in polys:
        pts = np.array([(x, y, 0.0) for x, y in poly])
        tri = triangulate(np.array([len(poly)]), np.arange(len(poly)), pts)
        assert tri.n_reflex_faces == 1 and len(tri.corners) == len(poly) - 2
        p = pts[tri.corners]
        cross_z = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2]
        assert np.all(cross_z > 0)  # every triangle keeps the polygon's winding
        assert 0.5 * cross_z.sum() == pytest.approx(shoelace(poly))


def test_fan_triangulation_keeps_corners():
    counts = np.array([3, 4, 5])
    idx = np.arange(12)
    pts = np.array([(math.cos(a), math.sin(a), 0.0) for a in np.linspace(0, 2 * math.pi, 12,
                                                                          endpoint=False)])
    tri = triangulate(counts, idx, pts)
    assert tri.face_of_triangle.tolist() == [0, 1, 1, 2, 2, 2]
    assert tri.corners[1].tolist() == [3, 4, 5] and tri.corners[2].tolist() == [3, 5, 6]


def test_warnings_for_degenerate_nonmanifold_and_subdivision(tmp_path):
    pts = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (2, 0, 0)]
    body = 'def Xform "World"\n{\n' + indent(mesh_usda(
        "M", pts, [3, 3, 3, 3, 2], [0, 1, 2, 0, 1, 3, 0, 1, 4, 0, 1, 5, 0, 1],
        scheme="catmullClark")) + "}\n"
    scene = read_scene(write_stage(tmp_path, body))
    text = "\n".join(scene.warnings)
    assert "fewer than 3 vertices" in text
    assert "degenerate" in text           # (0, 1, 5) is collinear
    assert "non-manifold" in text         # edge 0-1 shared by four triangles
    assert "subdivision" in text and "/World/M" in text
    assert len(scene.meshes[0].triangles) == 4  # degenerate kept for index alignment


def test_unauthored_metrics_warn_and_use_usd_fallbacks(tmp_path):
    path = tmp_path / "bare.usda"
    path.write_text('#usda 1.0\n\ndef Xform "World"\n{\n' + indent(mesh_usda(
        "M", [(0, 0, 0), (100, 0, 0), (0, 100, 0)], [3], [0, 1, 2])) + "}\n")
    scene = read_scene(path)
    assert scene.meters_per_unit == pytest.approx(0.01) and scene.up_axis == "Y"
    assert any("metersPerUnit not authored" in w for w in scene.warnings)
    # Y-up centimetres: (100, 0, 0) cm -> (1, 0, 0) m ; (0, 100, 0) -> (0, 0, 1) m
    np.testing.assert_allclose(scene.meshes[0].points, [(0, 0, 0), (1, 0, 0), (0, 0, 1)])


# ------------------------------------------------------------------------------- errors
def test_stage_that_does_not_open_is_one_line(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text('#usda 1.0\ndef Xform "A" { float x = [1, }\n')
    with pytest.raises(StageError) as info:
        read_scene(bad)
    msg = str(info.value)
    assert isinstance(info.value, UsdGonioError)
    assert "\n" not in msg and str(bad) in msg and "parse error" in msg
    with pytest.raises(StageError, match="no such file"):
        read_scene(tmp_path / "missing.usda")


def test_empty_stage_and_no_mesh_are_errors(tmp_path):
    empty = write_stage(tmp_path, 'def Xform "World"\n{\n}\n', name="empty.usda")
    with pytest.raises(StageError, match="no renderable mesh") as info:
        read_scene(empty)
    assert str(empty) in str(info.value)
    assert read_scene(empty, require_meshes=False).meshes == []
    hidden = write_stage(tmp_path, 'def Xform "World"\n{\n' + indent(mesh_usda(
        "M", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2],
        extra='    token visibility = "invisible"\n')) + "}\n", name="hidden.usda")
    with pytest.raises(StageError, match="no renderable mesh"):
        read_scene(hidden)


@pytest.mark.parametrize("counts,indices,match", [
    ([3], [0, 1, 7], r"faceVertexIndices\[2\] = 7 is outside the 3 points"),
    ([4], [0, 1, 2], "sum to 4 but faceVertexIndices has 3"),
    ([3], [0, -1, 2], r"faceVertexIndices\[1\] = -1"),
])
def test_bad_topology_names_file_and_prim(tmp_path, counts, indices, match):
    path = write_stage(tmp_path, 'def Xform "World"\n{\n' + indent(mesh_usda(
        "Bad", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], counts, indices)) + "}\n")
    with pytest.raises(StageError, match=match) as info:
        read_scene(path)
    assert "/World/Bad" in str(info.value) and str(path) in str(info.value)


def test_to_mesh_data_and_scene(tmp_path):
    geometry = pytest.importorskip("radiosity.geometry")
    path = write_stage(tmp_path, scene_in("Z", 1.0))
    scene = read_scene(path)
    rs = scene.to_scene()
    assert isinstance(rs, geometry.Scene) and len(rs) == 2
    md = rs[0]
    rec = scene.meshes[0]
    assert md.name == rec.name and md.n_corners == rec.n_corners
    np.testing.assert_array_equal(md.triangles, rec.triangles)
    np.testing.assert_array_equal(md.corners, rec.corner_of_triangle)
    assert md.area == pytest.approx(2.0)
