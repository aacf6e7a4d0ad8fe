"""Small scenes (issue 11 section 4): what ``usdgonio solve`` costs where there is little to do.

Two stages, written into the output directory:

* ``room12``: the closed 12-triangle room of the light examples (``stages/lights/room.usda``,
  6 x 4 x 3 m) with one measured downlight (``ASA_15M_R2.ies``) under its ceiling, at
  ``--quality draft``;
* ``open``: an open scene of a few hundred triangles -- a 14 x 14 m ground, sixteen boxes, a
  48-sided column -- under one pole-mounted downlight 4 m up, at the default quality.

Each is solved by whole ``usdgonio solve`` processes of two source trees, interleaved, medians
over repeats: ``--baseline`` and ``--current`` (git revisions, default ``main`` and ``HEAD``,
exported to throw-away trees). The
process's CPU time (user + system, from ``wait4``) and wall time, the phase times and texel
count of its ``--report``, and ``uptime``'s load before and after. ``cpu_after_startup``
subtracts the CPU of a process that only imports what a solve imports (numpy, usd-core, numba's
kernels, embreex), measured the same way. One warm-up solve per tree and stage first (numba's
kernel cache, the luminaire model cache, the modules' bytecode -- cached under
``--out``/trees/pycache even where ``PYTHONDONTWRITEBYTECODE`` is set, as an installed package
has it) is not counted; the exported trees are kept in ``--out``/trees and reused.

    python3 bench/solve/small_scenes.py [--baseline main] [--repeats 3] [--scenes room12,open]

Results: ``bench/solve/small_scenes_<scenes>.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
IES = ROOT / "stages" / "photometry" / "ASA_15M_R2.ies"

ROOM = """#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    subLayers = [@{room}@]
    upAxis = "Z"
)
over "World"
{{
    def Scope "Lights"
    {{
        def SphereLight "Downlight" (prepend apiSchemas = ["ShapingAPI"])
        {{
            float inputs:intensity = 1
            float inputs:radius = 0.05
            asset inputs:shaping:ies:file = @{ies}@
            bool treatAsPoint = true
            double3 xformOp:translate = (0, 0, 2.9)
            uniform token[] xformOpOrder = ["xformOp:translate"]
        }}
    }}
}}
"""


def _mesh(name, pts, quads, colour):
    pts = ", ".join(f"({x:.6g}, {y:.6g}, {z:.6g})" for x, y, z in pts)
    idx = ", ".join(str(i) for q in quads for i in q)
    counts = ", ".join(str(len(q)) for q in quads)
    return (f'    def Mesh "{name}"\n    {{\n        int[] faceVertexCounts = [{counts}]\n'
            f'        int[] faceVertexIndices = [{idx}]\n        point3f[] points = [{pts}]\n'
            f'        color3f[] primvars:displayColor = [({colour}, {colour}, {colour})] '
            f'(interpolation = "constant")\n        uniform token subdivisionScheme = "none"\n'
            f'    }}\n')


def _box(name, lo, hi, colour):
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    p = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0),
         (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    # counter-clockwise seen from outside (USD's default orientation): faces point outward
    q = [(0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7), (4, 5, 6, 7)]  # no bottom
    return _mesh(name, p, q, colour)


def _column(name, centre, radius, height, sides, colour):
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    cx, cy = centre
    p = [(cx + radius * np.cos(t), cy + radius * np.sin(t), z) for z in (0.0, height) for t in a]
    q = [(i, (i + 1) % sides, sides + (i + 1) % sides, sides + i) for i in range(sides)]
    q.append(tuple(range(2 * sides - 1, sides - 1, -1))[::-1])          # the top, facing up
    return _mesh(name, p, q, colour)


def open_stage() -> str:
    """The open scene's USDA text (module doc)."""
    rng = np.random.default_rng(7)
    parts = [_mesh("Ground", [(-7, -7, 0), (7, -7, 0), (7, 7, 0), (-7, 7, 0)],
                   [(0, 1, 2, 3)], 0.3)]
    for i in range(16):
        cx, cy = rng.uniform(-5, 5, 2)
        w, d, h = rng.uniform(0.3, 1.2, 3)
        parts.append(_box(f"Box{i}", (cx - w / 2, cy - d / 2, 0), (cx + w / 2, cy + d / 2, h), 0.5))
    parts.append(_column("Column", (1.5, -1.0), 0.3, 3.0, 48, 0.6))
    body = "".join(parts)
    return (f'#usda 1.0\n(\n    defaultPrim = "World"\n    metersPerUnit = 1\n    upAxis = "Z"\n)\n'
            f'def Xform "World"\n{{\n{body}'
            f'    def SphereLight "Pole" (prepend apiSchemas = ["ShapingAPI"])\n    {{\n'
            f'        float inputs:intensity = 1\n        float inputs:radius = 0.05\n'
            f'        asset inputs:shaping:ies:file = @{IES}@\n        bool treatAsPoint = true\n'
            f'        double3 xformOp:translate = (0, 0, 4)\n'
            f'        uniform token[] xformOpOrder = ["xformOp:translate"]\n    }}\n}}\n')


SCENES = {"room12": ("draft", lambda: ROOM.format(room=ROOT / "stages/lights/room.usda", ies=IES)),
          "open": ("default", open_stage)}

IMPORTS = ("import numpy, pxr.Usd, embreex, scipy.spatial; import usdgonio.solve, "
           "radiosity.hr.texel_gather, radiosity.hr.gather_kernels as k; "
           "k.sender_sums if hasattr(k, 'sender_sums') else None")


def run(tree: Path, args: list[str], cache: Path) -> dict:
    """One process with ``tree`` first on the path: CPU [s] (user + system), wall [s]."""
    env = dict(os.environ, PYTHONPATH=str(tree), USDGONIO_CACHE_DIR=str(cache),
               PYTHONPYCACHEPREFIX=str(cache.parent / "pycache"))
    env.pop("PYTHONDONTWRITEBYTECODE", None)    # bytecode cached, as an installed package has
    w0 = time.perf_counter()
    proc = subprocess.Popen(args, env=env, cwd=str(tree), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - w0
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(args)} failed in {tree}:\n{err[-2000:]}")
    return {"cpu_s": ru.ru_utime + ru.ru_stime, "wall_s": wall}


def solve(tree: Path, stage: Path, quality: str, out: Path, cache: Path) -> dict:
    rep = out / f"report_{tree.name}_{stage.stem}.json"
    r = run(tree, [sys.executable, "-m", "usdgonio.cli", "solve", str(stage), "-o",
                   str(out / f"out_{tree.name}_{stage.stem}.usda"), "--quality", quality,
                   "--report", str(rep), "-q"], cache)
    report = json.loads(rep.read_text())
    r["texels"] = report["texels"]
    r["texel_size_m"] = report["texel_size_m"]
    r["times"] = report["seconds"]
    r["mean_lux"] = report["illuminance_lux"]["texels"]["mean"]
    return r


def export(rev: str, dest: Path) -> Path:
    """The tree at git revision ``rev`` in ``dest``."""
    dest.mkdir(parents=True)
    arc = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True,
                         capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=arc, check=True)
    return dest


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="main", help="git revision to compare with")
    ap.add_argument("--current", default="HEAD",
                    help="git revision measured against it, or a source tree used as it is")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--out", default="/tmp/small_scenes",
                    help="stages, exported trees, results (results.json/.md are also copied "
                         "next to this script)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    scenes = a.scenes.split(",")
    stages = {}
    for name in scenes:
        p = out / f"{name}.usda"
        p.write_text(SCENES[name][1]())
        stages[name] = p
    rev = lambda r: subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", r],
                                   capture_output=True, text=True).stdout.strip()
    here = Path(a.current).is_dir()             # a source tree as it is (its caches warm)
    res = {"baseline": rev(a.baseline), "head": rev("HEAD") + " (tree " + a.current + ")"
           if here else rev(a.current), "repeats": a.repeats, "runs": {}}
    # both trees exported (kept, with their numba caches, for the next run), so that editing
    # this one while the bench runs changes nothing
    trees = {}
    for t, r in (("baseline", res["baseline"]), ("current", res["head"])):
        trees[t] = Path(a.current) if t == "current" and here else out / "trees" / r
        if not trees[t].exists():
            export(r, trees[t])
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache = out / "trees" / "model_cache"
        # warm-up (kernels, luminaire models -- both stages use one): not counted
        warm = out / "room12.usda"
        warm.write_text(SCENES["room12"][1]())
        for t, tree in trees.items():
            solve(tree, warm, SCENES["room12"][0], tmp, cache)
        load = [os.getloadavg()]
        runs = {(t, name): [] for t in trees for name in scenes + ["startup"]}
        for _ in range(a.repeats):
            for t, tree in trees.items():
                runs[(t, "startup")].append(run(tree, [sys.executable, "-c", IMPORTS], cache))
                for name in scenes:
                    runs[(t, name)].append(solve(tree, stages[name], SCENES[name][0], tmp,
                                                 cache))
            load.append(os.getloadavg())
        res["load"] = load
        for (t, name), v in runs.items():
            med = {"cpu_s": float(np.median([r["cpu_s"] for r in v])),
                   "wall_s": float(np.median([r["wall_s"] for r in v])), "all": v}
            res["runs"].setdefault(name, {})[t] = med
        for name in scenes:
            for t in trees:
                m = res["runs"][name][t]
                m["cpu_after_startup_s"] = m["cpu_s"] - res["runs"]["startup"][t]["cpu_s"]
    stem = "small_scenes_" + "_".join(scenes)
    for d in (out, Path(__file__).parent):
        (d / f"{stem}.json").write_text(json.dumps(res, indent=1) + "\n")
    lines = [f"# Small scenes: {res['baseline']} vs {res['head']} (medians of {a.repeats}, "
             f"load {' / '.join(f'{l[0]:.1f}' for l in res['load'])})", "",
             "| scene | tree | texels | texel size | CPU s | CPU after start-up s | wall s | "
             "indirect s (wall) |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for name in scenes:
        for t in trees:
            m = res["runs"][name][t]
            r0 = m["all"][0]
            lines.append(f"| {name} | {t} | {r0['texels']} | {r0['texel_size_m']} | "
                         f"{m['cpu_s']:.2f} | {m['cpu_after_startup_s']:.2f} | {m['wall_s']:.1f} | "
                         f"{np.median([r['times'].get('indirect', np.nan) for r in m['all']]):.1f} |")
    for d in (out, Path(__file__).parent):
        (d / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
