"""Malformed stages, as a new user would make them: ``usdgonio solve`` ends in a finished solve
or in ONE line ``usdgonio: error: ...`` (exit 2) naming what is wrong — never a traceback, and
never USD's own diagnostics printed raw beside ours (issue 9 §1).

Each case mutates the text of a small lit room (four quads, one measured GonioLightAPI light) or
adds files beside it, runs the CLI in-process (``CliRunner``) and checks stdout/stderr at the file
descriptor level too (``capfd``), where USD's C++ warnings would land.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
from click.testing import CliRunner

import usdgonio  # noqa: F401  (plugin registration first)
from usdgonio.cli import cli

pytest.importorskip("pxr")

# a numpy/Python warning reaching the user is a failure too: raised, so CliRunner reports it
pytestmark = pytest.mark.filterwarnings("error")

ROOT = Path(__file__).resolve().parents[1]
IES = ROOT / "stages" / "photometry" / "rp_soft_arrow.ies"


def _quad(name: str, pts) -> str:
    p = ", ".join(f"({x}, {y}, {z})" for x, y, z in pts)
    return f'''
        def Mesh "{name}" (prepend apiSchemas = ["MaterialBindingAPI"])
        {{
            int[] faceVertexCounts = [4]
            int[] faceVertexIndices = [0, 1, 2, 3]
            point3f[] points = [{p}]
            uniform token subdivisionScheme = "none"
            rel material:binding = </Room/Looks/Grey>
        }}'''


def room_text() -> str:
    """A 2 x 2 x 2.5 m room (floor, ceiling, two walls) lit by one cosine downlight (GonioLightAPI
    table, 1000 cd peak) at 2.4 m; Z-up, metres."""
    w, d, h = 2.0, 2.0, 2.5
    geom = "".join([
        _quad("Floor", [(0, 0, 0), (w, 0, 0), (w, d, 0), (0, d, 0)]),
        _quad("Ceiling", [(0, 0, h), (0, d, h), (w, d, h), (w, 0, h)]),
        _quad("WallS", [(0, 0, 0), (0, 0, h), (w, 0, h), (w, 0, 0)]),
        _quad("WallN", [(0, d, 0), (w, d, 0), (w, d, h), (0, d, h)]),
    ])
    polar = list(range(0, 91, 10)) + [180]
    cd = [max(round(1000 * math.cos(math.radians(g)), 3), 0.0) if g <= 90 else 0.0
          for g in polar]
    return f'''#usda 1.0
(
    defaultPrim = "Room"
    metersPerUnit = 1
    upAxis = "Z"
)
def Xform "Room"
{{
    def Scope "Looks"
    {{
        def Material "Grey"
        {{
            token outputs:surface.connect = </Room/Looks/Grey/Surface.outputs:surface>
            def Shader "Surface"
            {{
                uniform token info:id = "UsdPreviewSurface"
                color3f inputs:diffuseColor = (0.5, 0.5, 0.5)
                token outputs:surface
            }}
        }}
    }}
    def Scope "Geom"
    {{{geom}
    }}
    def DiskLight "Lamp" (prepend apiSchemas = ["GonioLightAPI", "ShapingAPI"])
    {{
        uniform double gonio:multiplier = 1
        uniform token gonio:model = "bilinear"
        uniform double3 gonio:opening = (0.1, 0.1, 0)
        uniform double[] gonio:table:candela = [{", ".join(map(str, cd + cd))}]
        uniform bool gonio:table:periodic = 1
        uniform double[] gonio:table:planeAngles = [0, 360]
        uniform double[] gonio:table:polarAngles = [{", ".join(map(str, polar))}]
        uniform matrix3d gonio:table:rotation = ( (1, 0, 0), (0, 1, 0), (0, 0, 1) )
        float inputs:intensity = 1
        float inputs:radius = 0.05
        double3 xformOp:translate = (1, 1, 2.4)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
}}
'''


def sub(old: str, new: str, count: int = 1):
    """A mutation replacing ``old`` by ``new`` in the room's text (``old`` must be there)."""
    def mutate(text: str, directory: Path) -> str:
        assert old in text, old
        return text.replace(old, new, count)
    return mutate


def add_prims(block: str):
    """A mutation adding prims inside /Room."""
    return sub('    def Scope "Geom"\n', block + '\n    def Scope "Geom"\n')


def with_file(name: str, content: str | bytes, then):
    """Write ``name`` beside the stage, then apply mutation ``then``."""
    def mutate(text: str, directory: Path) -> str:
        path = directory / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)
        return then(text, directory)
    return mutate


def chain(*mutations):
    def mutate(text: str, directory: Path) -> str:
        for m in mutations:
            text = m(text, directory)
        return text
    return mutate


_LAMP = "    def DiskLight \"Lamp\""
_IES_LIGHT = '''    def SphereLight "Spot" (prepend apiSchemas = ["ShapingAPI"])
    {{
        asset inputs:shaping:ies:file = @{path}@
        float inputs:radius = 0
        double3 xformOp:translate = (1, 1, 2.3)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
'''
_TIME_SAMPLED = '''        def Mesh "Animated"
        {
            int[] faceVertexCounts = [4]
            int[] faceVertexIndices = [0, 1, 2, 3]
            point3f[] points.timeSamples = {
                1: [(0.5, 0.5, 0.5), (1, 0.5, 0.5), (1, 1, 0.5), (0.5, 1, 0.5)],
                2: [(0.5, 0.5, 0.6), (1, 0.5, 0.6), (1, 1, 0.6), (0.5, 1, 0.6)],
            }
            uniform token subdivisionScheme = "none"
        }
'''
_EMISSIVE = '''    def Material "Glow"
    {
        token outputs:surface.connect = </Room/Glow/S.outputs:surface>
        def Shader "S"
        {
            uniform token info:id = "UsdPreviewSurface"
            color3f inputs:emissiveColor = (5, 5, 5)
            token outputs:surface
        }
    }
    def DomeLight "Sky" {}
'''

_INSTANCER = '''    def PointInstancer "Many"
    {{
        point3f[] positions = [(0.5, 0.5, 0.5), {pos}]
        int[] protoIndices = [{ids}]
        rel prototypes = </Room/Many/Protos/Tri>
        def Scope "Protos"
        {{
            def Mesh "Tri"
            {{
                int[] faceVertexCounts = [3]
                int[] faceVertexIndices = [0, 1, 2]
                point3f[] points = [(0, 0, 0), (0.1, 0, 0), (0, 0.1, 0)]
                uniform token subdivisionScheme = "none"
            }}
        }}
    }}'''

OK, ERR = "ok", "error"
#: (id, mutation, expected outcome, text the error line or a warning must contain)
CASES = [
    ("baseline", sub("", ""), OK, None),
    ("light translate NaN", sub("(1, 1, 2.4)", "(nan, 1, 2.4)"), ERR,
     "/Room/Lamp: light transform is not finite (/Room/Lamp.xformOp:translate"),
    ("light translate inf", sub("(1, 1, 2.4)", "(1, -inf, 2.4)"), ERR, "xformOp:translate"),
    ("light scale zero", chain(
        sub("double3 xformOp:translate = (1, 1, 2.4)",
            "double3 xformOp:translate = (1, 1, 2.4)\n        float3 xformOp:scale = (0, 0, 0)"),
        sub('["xformOp:translate"]\n    }\n}', '["xformOp:translate", "xformOp:scale"]\n    }\n}')),
     ERR, "/Room/Lamp: light transform is singular"),
    ("intensity NaN", sub("inputs:intensity = 1", "inputs:intensity = nan"), ERR,
     "/Room/Lamp: inputs:intensity = nan is not finite"),
    ("intensity inf", sub("inputs:intensity = 1", "inputs:intensity = inf"), ERR,
     "inputs:intensity = inf"),
    ("intensity negative", sub("inputs:intensity = 1", "inputs:intensity = -2"), ERR,
     "inputs:intensity = -2.0 is negative"),
    ("intensity huge", sub("inputs:intensity = 1", "inputs:intensity = 3e38"), ERR,
     "beyond any luminaire"),
    ("exposure huge", sub("inputs:intensity = 1", "inputs:intensity = 1\n"
                          "        float inputs:exposure = 1e6"), ERR, "inputs:exposure"),
    ("multiplier NaN", sub("gonio:multiplier = 1", "gonio:multiplier = nan"), ERR,
     "/Room/Lamp: gonio:multiplier = nan is not finite"),
    ("multiplier negative", sub("gonio:multiplier = 1", "gonio:multiplier = -1"), ERR,
     "gonio:multiplier"),
    ("candela NaN", sub("candela = [1000.0", "candela = [nan"), ERR, "gonio:table:candela"),
    ("candela short", sub("candela = [1000.0, ", "candela = ["), ERR, "gonio:table:candela"),
    ("opening NaN", sub("opening = (0.1, 0.1, 0)", "opening = (nan, 0.1, 0)"), ERR,
     "gonio:opening"),
    ("metersPerUnit 0", sub("metersPerUnit = 1", "metersPerUnit = 0"), ERR,
     "metersPerUnit = 0 is not a positive finite number"),
    ("metersPerUnit negative", sub("metersPerUnit = 1", "metersPerUnit = -0.01"), ERR,
     "metersPerUnit = -0.01"),
    ("metersPerUnit NaN", sub("metersPerUnit = 1", "metersPerUnit = nan"), ERR,
     "metersPerUnit = nan"),
    ("upAxis X", sub('upAxis = "Z"', 'upAxis = "X"'), ERR, "upAxis = 'X' is not 'Y' or 'Z'"),
    ("upAxis lower-case", sub('upAxis = "Z"', 'upAxis = "y"'), ERR, "upAxis = 'y'"),
    ("points NaN", sub("(0, 0, 0), (2.0, 0, 0)", "(nan, 0, 0), (2.0, 0, 0)"), ERR,
     "/Room/Geom/Floor: points are not all finite"),
    ("points huge", sub("(0, 0, 0), (2.0, 0, 0)", "(0, 0, 0), (1e38, 0, 0)"), ERR,
     "/Room/Geom/Floor: points reach 1e+38 m from the origin"),
    ("centimetre stage in metres", sub("metersPerUnit = 1", "metersPerUnit = 1e16"), ERR,
     "points reach"),
    ("parent scale inf", sub('def Scope "Geom"\n    {',
                             'def Xform "Geom"\n    {\n        float3 xformOp:scale = (1, inf, 1)'
                             '\n        uniform token[] xformOpOrder = ["xformOp:scale"]'),
     ERR, "transform is not finite (/Room/Geom.xformOp:scale"),
    ("index out of range", sub("faceVertexIndices = [0, 1, 2, 3]",
                               "faceVertexIndices = [0, 1, 2, 7]"), ERR, "faceVertexIndices"),
    ("counts do not sum", sub("faceVertexCounts = [4]", "faceVertexCounts = [5]"), ERR,
     "faceVertexCounts sum to 5"),
    ("no face", chain(sub("faceVertexCounts = [4]", "faceVertexCounts = []"),
                      sub("faceVertexIndices = [0, 1, 2, 3]", "faceVertexIndices = []")), OK,
     "/Room/Geom/Floor: mesh has no faces; skipped"),
    ("time-sampled points only", chain(sub("    def Scope \"Geom\"\n    {",
                                           "    def Scope \"Geom\"\n    {\n" + _TIME_SAMPLED),
                                       sub('upAxis = "Z"', 'upAxis = "Z"\n    startTimeCode = 1'
                                                           '\n    endTimeCode = 2')), OK, None),
    ("missing sublayer", sub('upAxis = "Z"', 'upAxis = "Z"\n    subLayers = [@missing.usda@]'), OK,
     "Could not load sublayer @missing.usda@"),
    ("geometry only in a missing sublayer", chain(
        sub('def Scope "Geom"', 'over "Geom"'),
        sub('upAxis = "Z"', 'upAxis = "Z"\n    subLayers = [@geometry.usda@]')), ERR,
     "no renderable mesh in the stage (visible UsdGeomMesh prims of purpose default or render); "
     "composition error: Could not load sublayer @geometry.usda@"),
    ("garbage sublayer", with_file("junk.usda", "#usda 1.0\n def {{{ nonsense",
                                   sub('upAxis = "Z"', 'upAxis = "Z"\n    subLayers = [@junk.usda@]')),
     OK, "junk.usda"),
    ("missing reference", add_prims('    def Xform "Prop" (prepend references = @prop.usda@) {}'),
     OK, "prop.usda"),
    ("missing payload", add_prims('    def Xform "Prop" (prepend payload = @prop_payload.usda@) {}'),
     OK, "prop_payload.usda"),
    ("reference to a missing prim", add_prims(
        '    def Xform "Prop" (prepend references = </Nowhere>) {}'), OK, "Nowhere"),
    ("reference cycle", add_prims('    def Xform "A" (prepend references = </Room/B>) {}\n'
                                  '    def Xform "B" (prepend references = </Room/A>) {}'), OK,
     "Cycle"),
    ("not a USD file", sub("#usda 1.0", "this is not usda"), ERR, "cannot open stage"),
    ("sublayer cycle", sub('upAxis = "Z"', 'upAxis = "Z"\n    subLayers = [@./room.usda@]'), OK,
     None),
    ("missing variant selection", add_prims(
        '    def Xform "Prop" (variants = { string look = "Nope" }\n'
        '                       prepend variantSets = "look") {}'), OK, None),
    ("inherits a missing class", add_prims('    def Xform "Prop" (inherits = </Missing>) {}'), OK,
     None),
    ("missing defaultPrim", sub('defaultPrim = "Room"', 'defaultPrim = "Nowhere"'), OK, None),
    ("instanceable with a missing reference", add_prims(
        '    def Xform "Prop" (instanceable = true\n'
        '                      prepend references = @gone.usda@) {}'), OK, "gone.usda"),
    ("point instancer NaN position", add_prims(_INSTANCER.format(pos="(nan, 0.5, 0.5)", ids="0, 0")),
     ERR, "/Room/Many: instance transforms are not finite"),
    ("point instancer bad protoIndices", add_prims(_INSTANCER.format(pos="(1, 0.5, 0.5)",
                                                                     ids="0, 3")),
     OK, "protoIndices outside"),
    ("sensor grid NaN", add_prims('    def GonioSensorGrid "Grid"\n    {\n'
                                  '        point3f[] points = [(1, 1, 0.75), (nan, 1, 0.75)]\n'
                                  '    }'),
     ERR, "/Room/Grid: GonioSensorGrid points or normals are not finite"),
    ("no light", sub(_LAMP, '    def Xform "Lamp"'), ERR, "no light in the stage"),
    ("only a dome light", chain(sub(_LAMP, '    def Xform "Lamp"'),
                                add_prims('    def DomeLight "Sky" {}')), OK,
     "area light /Room/Sky"),
    ("dome light and emissive material", chain(add_prims(_EMISSIVE), sub(
        "rel material:binding = </Room/Looks/Grey>", "rel material:binding = </Room/Glow>")), OK,
     "emit as Lambertian surfaces"),
    ("IES file missing", chain(sub(_LAMP, '    def Xform "Lamp"'),
                               add_prims(_IES_LIGHT.format(path="./nowhere.ies"))), ERR,
     "/Room/Spot: inputs:shaping:ies:file @./nowhere.ies@: file not found"),
    ("IES file garbage", with_file("bad.ies", "not an IES file\n", chain(
        sub(_LAMP, '    def Xform "Lamp"'), add_prims(_IES_LIGHT.format(path="./bad.ies")))),
     ERR, "/Room/Spot: inputs:shaping:ies:file"),
    ("IES path is a directory", with_file("lamp.ies/x", "", chain(
        sub(_LAMP, '    def Xform "Lamp"'), add_prims(_IES_LIGHT.format(path="./lamp.ies")))),
     ERR, "/Room/Spot"),
    ("IES file NaN candela", with_file("nan.ies", IES.read_text(errors="replace").replace(
        "1512", "nan", 1), chain(sub(_LAMP, '    def Xform "Lamp"'),
                                 add_prims(_IES_LIGHT.format(path="./nan.ies")))),
     ERR, "/Room/Spot"),
    ("diffuse NaN", sub("diffuseColor = (0.5, 0.5, 0.5)", "diffuseColor = (nan, 0.5, 0.5)"), OK,
     "diffuse albedo not finite"),
    ("texture missing", sub("color3f inputs:diffuseColor = (0.5, 0.5, 0.5)",
                            "color3f inputs:diffuseColor.connect = </Room/Looks/Grey/T.outputs:rgb>"
                            "\n            }\n            def Shader \"T\"\n            {\n"
                            "                uniform token info:id = \"UsdUVTexture\"\n"
                            "                asset inputs:file = @./none.png@\n"
                            "                float3 outputs:rgb"), OK,
     "fell back to reflectance 0.5"),
]


def _run(tmp_path: Path, capfd, text: str, *extra) -> tuple:
    stage = tmp_path / "room.usda"
    stage.write_text(text)
    report = tmp_path / "report.json"
    args = ["solve", str(stage), "-o", str(tmp_path / "out" / "room.usda"), "--bounces", "0",
            "--quality", "draft", "--max-texels", "4096", "--no-preview-layer",
            "--report", str(report), *extra]
    result = CliRunner().invoke(cli, args)
    raw = capfd.readouterr()
    return result, raw, report


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_stage_ends_in_a_solve_or_one_line(tmp_path, capfd, case):
    name, mutate, expected, needle = case
    text = mutate(room_text(), tmp_path)
    result, raw, report = _run(tmp_path, capfd, text)
    # never a traceback, never USD's own diagnostics at the file-descriptor level
    assert not isinstance(result.exception, Exception) or isinstance(result.exception,
                                                                     SystemExit), \
        (name, repr(result.exception), result.stderr)
    for stream in (raw.out, raw.err):
        assert "Traceback" not in stream and "Warning: in " not in stream \
            and "Error in " not in stream, (name, stream)
    lines = result.stderr.splitlines()
    assert all(re.match(r"usdgonio: (warning|error|progress): ", ln) for ln in lines), lines
    errors = [ln for ln in lines if ln.startswith("usdgonio: error: ")]
    if expected == ERR:
        assert result.exit_code == 2, (name, result.exit_code, result.stderr)
        assert len(errors) == 1, (name, result.stderr)
        assert needle in errors[0], (name, needle, errors[0])
    else:
        assert result.exit_code == 0, (name, result.stderr)
        assert not errors
        summary = json.loads(report.read_text())
        if needle is not None:
            said = "\n".join(lines) + "\n" + result.output
            assert needle in said, (name, needle, said)
        assert summary["meshes"] >= 3
        assert summary["illuminance_lux"]["texels"]["max"] > 0


def test_enough_cases():
    assert len(CASES) >= 24


def test_time_sampled_mesh_read_at_start_or_given_time(tmp_path, capfd):
    """Points only in time samples: read at startTimeCode (1) by default, at --time 2 when
    asked; the floor-level quad at z = 0.5 or 0.6 m."""
    from usdgonio.stage import read_scene

    text = chain(sub("    def Scope \"Geom\"\n    {", "    def Scope \"Geom\"\n    {\n"
                     + _TIME_SAMPLED), sub('upAxis = "Z"', 'upAxis = "Z"\n    startTimeCode = 1'))(
        room_text(), tmp_path)
    stage = tmp_path / "room.usda"
    stage.write_text(text)
    meshes = {m.path: m for m in read_scene(stage).meshes}
    assert meshes["/Room/Geom/Animated"].points[:, 2] == pytest.approx(0.5)
    meshes = {m.path: m for m in read_scene(stage, 2).meshes}
    assert meshes["/Room/Geom/Animated"].points[:, 2] == pytest.approx(0.6)
    meshes = {m.path: m for m in read_scene(stage, 1.5).meshes}
    assert meshes["/Room/Geom/Animated"].points[:, 2] == pytest.approx(0.55)
    result, raw, report = _run(tmp_path, capfd, text, "--time", "2")
    assert result.exit_code == 0, result.stderr
    assert "no points" not in result.stderr
    assert json.loads(report.read_text())["meshes"] == 5


def test_default_reflectance_and_not_solved_emitters_in_the_report(tmp_path, capfd):
    """A look in a .mtlx file (usd-core cannot open it) on the floor, a DomeLight and an emissive
    wall: the floor gets --default-reflectance, the summary names what is not solved."""
    (tmp_path / "look.mtlx").write_text('<?xml version="1.0"?>\n<materialx version="1.38"/>\n')
    text = chain(
        add_prims('    def Scope "Mtlx" (prepend references = @./look.mtlx@</MaterialX>) {}\n'
                  + _EMISSIVE),
        sub("rel material:binding = </Room/Looks/Grey>", "rel material:binding = </Room/Mtlx/M>"),
        sub("rel material:binding = </Room/Looks/Grey>", "rel material:binding = </Room/Glow>"))(
        room_text(), tmp_path)
    result, raw, report = _run(tmp_path, capfd, text, "--default-reflectance", "0.25")
    assert result.exit_code == 0, result.stderr
    summary = json.loads(report.read_text())
    assert summary["materials"]["/Room/Mtlx/M"] == {
        "reflectance": None, "source": "MaterialX look ./look.mtlx (usd-core has no .mtlx file "
                                       "format)"}
    assert summary["materials"]["/Room/Glow"]["reflectance"] == pytest.approx(0.18)
    # the dome and the emissive ceiling are solved (radiosity/dome.py, radiosity/emissive.py)
    assert summary["not_solved"] == []
    assert {"/Room/Sky", "/Room/Geom/Ceiling"} <= set(summary["area_lights"])
    assert not re.search(r"\nnot solved ", result.output), result.output
    fell = [m for m in summary["messages"] if "fell back" in m]
    assert len(fell) == 1 and "reflectance 0.25" in fell[0] and "/Room/Geom/Floor" in fell[0]
    from usdgonio.stage import read_scene

    floor = {m.path: m for m in read_scene(tmp_path / "room.usda",
                                           default_reflectance=0.25).meshes}["/Room/Geom/Floor"]
    assert floor.face_reflectance.tolist() == [0.25]


@pytest.mark.parametrize("option,value,needle", [
    ("--time", "nan", "--time must be a finite time code"),
    ("--time", "inf", "--time must be a finite time code"),
    ("--default-reflectance", "1.5", "--default-reflectance"),
    ("--default-reflectance", "-0.1", "--default-reflectance"),
])
def test_bad_options_are_one_line(tmp_path, capfd, option, value, needle):
    result, raw, _ = _run(tmp_path, capfd, room_text(), option, value)
    errors = [ln for ln in result.stderr.splitlines() if ln.startswith("usdgonio: error: ")]
    assert result.exit_code == 2 and len(errors) == 1 and needle in errors[0], result.stderr


#: Lamp attributes a mutation may set (type, name, arity), and values a new user might type or a
#: broken exporter might write.
_LAMP_ATTRS = (("float", "inputs:intensity", 1), ("float", "inputs:exposure", 1),
               ("float", "inputs:diffuse", 1), ("uniform double", "gonio:multiplier", 1),
               ("uniform double", "gonio:tilt:angle", 1), ("float", "inputs:radius", 1),
               ("color3f", "inputs:color", 3), ("uniform double3", "gonio:opening", 3),
               ("double3", "xformOp:translate", 3), ("float3", "xformOp:scale", 3))
_VALUES = ("nan", "inf", "-inf", "-1", "0", "1e-30", "1e30", "3e38", "1e6", "0.5")
_AUTHORED = ("        uniform double gonio:multiplier = 1\n",
             "        uniform double3 gonio:opening = (0.1, 0.1, 0)\n",
             "        float inputs:intensity = 1\n", "        float inputs:radius = 0.05\n",
             "        double3 xformOp:translate = (1, 1, 2.4)\n")


def lamp_with(edits) -> str:
    """The room with the lamp's attributes ``(attr, value)`` set (vectors: (v, 1, v) around the
    lamp's own position for the translate)."""
    text = room_text()
    for line in _AUTHORED:
        text = text.replace(line, "")
    lines = {"xformOp:translate": "        double3 xformOp:translate = (1, 1, 2.4)\n"}
    for (type_name, name, arity), value in edits:
        shown = value if arity == 1 else (f"(1, {value}, 2.4)" if name == "xformOp:translate"
                                          else f"({value}, 1, {value})")
        lines[name] = f"        {type_name} {name} = {shown}\n"
    for line in _AUTHORED:
        name = line.split()[-3]
        lines.setdefault(name, line)
    order = '["xformOp:translate", "xformOp:scale"]' if "xformOp:scale" in lines else \
        '["xformOp:translate"]'
    text = text.replace('["xformOp:translate"]', order)
    head = '    def DiskLight "Lamp" (prepend apiSchemas = ["GonioLightAPI", "ShapingAPI"])\n    {\n'
    assert head in text
    return text.replace(head, head + "".join(lines.values()))


def test_fuzz_lamp_values(tmp_path_factory, capfd):
    """Random lamp attributes set to random odd values (hypothesis, derandomised): a finished
    solve with finite, non-negative lux, or one line naming the lamp."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    @settings(max_examples=25, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(st.lists(st.tuples(st.sampled_from(_LAMP_ATTRS), st.sampled_from(_VALUES)),
                    min_size=1, max_size=3, unique_by=lambda t: t[0][1]))
    def check(edits):
        result, raw, report = _run(tmp_path_factory.mktemp("fuzz"), capfd, lamp_with(edits))
        assert result.exception is None or isinstance(result.exception, SystemExit), \
            (edits, repr(result.exception))
        assert "Traceback" not in raw.err and "Warning: in " not in raw.err, (edits, raw.err)
        errors = [ln for ln in result.stderr.splitlines() if ln.startswith("usdgonio: error: ")]
        if result.exit_code == 0:
            assert not errors
            tex = json.loads(report.read_text())["illuminance_lux"]["texels"]
            assert math.isfinite(tex["max"]) and tex["min"] >= 0, (edits, tex)
        else:
            assert result.exit_code == 2 and len(errors) == 1, (edits, result.stderr)
            assert "/Room/Lamp" in errors[0], (edits, errors[0])

    check()


def test_light_commands_route_usd_warnings(tmp_path, capfd):
    """``light list`` / ``light add`` on a stage with a missing sublayer: USD's warning is ours."""
    stage = tmp_path / "room.usda"
    stage.write_text(sub('upAxis = "Z"', 'upAxis = "Z"\n    subLayers = [@missing.usda@]')(
        room_text(), tmp_path))
    for args in (["light", "list", str(stage)],
                 ["light", "add", str(stage), "--photometry", str(IES), "--position", "1", "1",
                  "2", "-o", str(tmp_path / "lit.usda")]):
        result = CliRunner().invoke(cli, args)
        raw = capfd.readouterr()
        assert result.exit_code == 0, result.stderr
        assert "usdgonio: warning: USD: Could not load sublayer @missing.usda@" in result.stderr
        assert "Warning: in " not in raw.err and "Warning: in " not in result.stderr


def test_sensor_grids_are_not_listed_as_unread_gprims():
    # a GonioSensorGrid is a PointBased gprim the solve reads as sensors, not geometry it skips
    from pxr import Usd, UsdGeom

    from usdgonio.stage import read_scene

    stage = Usd.Stage.Open(str(Path(__file__).resolve().parents[1] / "stages/slater_room.usda"))
    UsdGeom.Sphere.Define(stage, "/Room/Ball")
    notes = " ".join(read_scene(stage).warnings)
    assert "/Room/Ball (Sphere)" in notes and "/Room/Grid" not in notes
