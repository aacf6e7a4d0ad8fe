"""What an error target on the *total* light buys (issue 11 section 1): time and error of
``usdgonio solve`` on lightmap stages, two source trees interleaved.

    python3 bench/solve/total_target.py [--baseline main] [--current HEAD|TREE]
        [--scenes open,room12] [--repeats 1] [--points 2000] [--reference-target 0.002]

Per scene (``open``, ``room12`` of :mod:`small_scenes`; any other name is a stage path, solved
at default quality):

1. **Ours**, each tree in a fresh process (``PYTHONPATH`` = the tree), interleaved over
   ``--repeats``: ``usdgonio.solve.solve`` at the scene's quality, wall time of the whole
   process up to the end of the solve, the report's phase times, elements, links, the solve's
   estimate, the error target's split; then the written EXRs read at ``--points``
   **independent** surface points (uniform by area on the charted triangles, seed 7: not texel
   centres) through the mesh's UVs bilinearly, as a DCC reads them -- the total as read, and
   the indirect alone (the EXR's texels minus the bake's direct light, the same gutter fill,
   read the same way).
2. **Reference** at the same points: a sensors-only solve of the baseline tree
   (``--no-lightmaps --error-target R``, R = ``--reference-target`` of each point's total light,
   its exact point gather, its own direct light at the point).
3. **Errors** relative to the reference's total E at each point: the indirect as read
   (what the target bounds: the direct light is exact at texel centres) and the total as read
   (adds the bake's bilinear reading of the direct light, common to both trees), mean / p99 /
   max, on the scene's ground (a mesh named Ground or Floor) and on the rest, each point's
   error relative to its own reference total or, darker than 5 % of the mean (the target's
   floor, ``radiosity.hr.error_estimate.SURFACE_FLOOR``), to that; points whose reference is
   below 1e-3 of the median are left out (inside a contact: the ground under a box).

Writes ``bench/solve/total_target_<scenes>.{json,md}``; runs in ``--out``
(default ``/tmp/total_target``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
SEED = 7
#: radiosity.hr.error_estimate.SURFACE_FLOOR (not imported: this file runs under either tree)
SURFACE_FLOOR = 0.05


def worker(stage: Path, prefix: Path, quality: str, n_points: int) -> None:
    """One solve in this process (the tree on ``PYTHONPATH``): ``<prefix>.json`` with the
    report, the solve's seconds and the points' values read through the UVs."""
    t0 = time.perf_counter()
    import usdgonio  # noqa: F401
    from radiosity.lightmap import fill_gutters, sample_lightmap
    from usdgonio.solve import SolveOptions, solve
    from usdgonio.stage.lightmap_io import read_lightmap_exr

    from common import surface_points

    result = solve(stage, prefix.with_suffix(".usda"), SolveOptions(quality=quality, seed=0))
    t_solve = time.perf_counter() - t0
    records = [r for r in result.geometry.meshes if r.writable]
    surf = surface_points([r.to_mesh_data() for r in records],
                          [mb.atlas for mb in result.bake.meshes], n_points, SEED)
    total = np.zeros(n_points)
    indirect = np.zeros(n_points)
    for i, (mb, rec) in enumerate(zip(result.bake.meshes, records)):
        at = surf["mesh"] == i
        if not at.any() or not len(mb.texels):
            continue
        image, _ = read_lightmap_exr(result.lightmaps[rec.path])
        total[at] = sample_lightmap(image, surf["uv"][at])
        tx = mb.texels
        raw = np.zeros(image.shape[:2], np.float32)
        valid = np.zeros(image.shape[:2], bool)
        raw[tx.rows, tx.cols] = image[tx.rows, tx.cols] - mb.direct
        valid[tx.rows, tx.cols] = True
        indirect[at] = sample_lightmap(fill_gutters(raw, valid), surf["uv"][at])
    rep = result.report
    out = {"solve_seconds": t_solve, "report": rep,
           "mesh_paths": [r.path for r in records], "points": {k: v.tolist() for k, v in surf.items()},
           "total": total.tolist(), "indirect": indirect.tolist()}
    prefix.with_suffix(".json").write_text(json.dumps(out, default=float))


def run_tree(tree: Path, args: list[str]) -> tuple[float, float]:
    """``args`` in a fresh process with ``tree`` first on the path: (wall [s], CPU [s])."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    w0 = time.perf_counter()
    proc = subprocess.Popen(args, env=env, cwd=str(tree), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - w0
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(args)} failed in {tree}:\n{err[-3000:]}")
    return wall, ru.ru_utime + ru.ru_stime


def export(rev: str, dest: Path) -> Path:
    dest.mkdir(parents=True)
    arc = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True,
                         capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=arc, check=True)
    return dest


def reference(tree: Path, stage: Path, pts: np.ndarray, nrm: np.ndarray, target: float,
              out: Path) -> dict:
    """The sensors-only reference at the points (module doc, 2), cached by target."""
    csv = out / f"{stage.stem}_points.csv"
    res = out / f"{stage.stem}_reference_{target:g}.csv"
    meta = res.with_suffix(".json")
    np.savetxt(csv, np.hstack([pts, nrm]), delimiter=",", header="x,y,z,nx,ny,nz", comments="",
               fmt="%.9g")
    key = {"points": float(np.abs(pts).sum() + np.abs(nrm).sum()), "target": target}
    if meta.exists() and json.loads(meta.read_text()).get("key") == key and res.exists():
        m = json.loads(meta.read_text())
    else:
        wall, cpu = run_tree(tree, [sys.executable, "-m", "usdgonio.cli", "solve", str(stage),
                                    "-o", str(out / f"ref_{stage.stem}.usda"), "--sensors",
                                    str(csv), "--no-lightmaps", "--error-target", str(target),
                                    "--sensors-out", str(res), "--report",
                                    str(out / f"ref_{stage.stem}_report.json"), "-q"])
        rep = json.loads((out / f"ref_{stage.stem}_report.json").read_text())
        m = {"key": key, "wall_s": wall, "cpu_s": cpu, "indirect": rep.get("indirect", {})}
        meta.write_text(json.dumps(m, default=float))
    a = np.genfromtxt(res, delimiter=",", names=True)
    return {"direct": a["E_direct"], "indirect": a["E_indirect"], "total": a["E_total"],
            "wall_s": m["wall_s"], "cpu_s": m["cpu_s"],
            "estimate": m["indirect"].get("error_estimate")}


def errs(v: np.ndarray, ref_part: np.ndarray, ref_total: np.ndarray, keep: np.ndarray) -> dict:
    """Mean / p99 / max of ``|v - ref_part| / max(ref_total, floor)`` over ``keep``, ``floor``
    the target's own (:data:`SURFACE_FLOOR` of the mean reference total: a surface darker than
    that counts its error against it)."""
    if not keep.any():
        return {}
    floor = SURFACE_FLOOR * float(ref_total.mean())
    r = np.abs(v[keep] - ref_part[keep]) / np.maximum(ref_total[keep], floor)
    return {"mean": float(r.mean()), "p99": float(np.percentile(r, 99)), "max": float(r.max()),
            "n": int(keep.sum())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="main")
    ap.add_argument("--current", default="HEAD", help="git revision, or a source tree as it is")
    ap.add_argument("--scenes", default="open,room12")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--reference-target", type=float, default=0.002)
    ap.add_argument("--out", default="/tmp/total_target")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(HERE))
    import small_scenes

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rev = lambda r: subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", r],
                                   capture_output=True, text=True).stdout.strip()
    trees = {"baseline": out / "trees" / rev(a.baseline)}
    if Path(a.current).is_dir():
        trees["current"] = Path(a.current).resolve()
    else:
        trees["current"] = out / "trees" / rev(a.current)
    for t in trees.values():
        if not t.exists():
            export(t.name, t)
    res = {"baseline": rev(a.baseline), "current": str(a.current), "scenes": {},
           "load": [os.getloadavg()]}
    for name in a.scenes.split(","):
        if name in small_scenes.SCENES:
            quality, text = small_scenes.SCENES[name]
            stage = out / f"{name}.usda"
            stage.write_text(text())
        else:
            stage, quality = Path(name).resolve(), "default"
        runs = {t: [] for t in trees}
        for _ in range(a.repeats):
            for t, tree in trees.items():
                prefix = out / f"{t}_{stage.stem}"
                wall, cpu = run_tree(tree, [sys.executable, str(Path(__file__).resolve()),
                                            "worker", str(stage), str(prefix), quality,
                                            str(a.points)])
                d = json.loads(prefix.with_suffix(".json").read_text())
                d.update(wall_s=wall, cpu_s=cpu)
                runs[t].append(d)
                res["load"].append(os.getloadavg())
                print(f"{name} {t}: {wall:.1f} s wall, {cpu:.1f} s CPU", flush=True)
        first = runs["baseline"][0]
        pts = np.array(first["points"]["position"])
        nrm = np.array(first["points"]["normal"])
        for t in trees:
            if not np.allclose(np.array(runs[t][0]["points"]["position"]), pts):
                raise SystemExit(f"{name}: the trees drew different surface points")
        ref = reference(trees["baseline"], stage, pts, nrm, a.reference_target, out)
        ok = ref["total"] > 1e-3 * np.median(ref["total"])
        paths = np.array(first["mesh_paths"])[np.array(first["points"]["mesh"])]
        ground = np.array([("ground" in p.lower() or "floor" in p.lower()) for p in paths])
        scene = {"quality": quality, "stage": str(stage), "reference": {
            k: ref[k] for k in ("wall_s", "cpu_s", "estimate")},
            "indirect_share": {"ground": float(np.mean(ref["indirect"][ok & ground]
                                                      / ref["total"][ok & ground]))
                               if (ok & ground).any() else None,
                               "rest": float(np.mean(ref["indirect"][ok & ~ground]
                                                     / ref["total"][ok & ~ground]))
                               if (ok & ~ground).any() else None},
            "trees": {}}
        for t in trees:
            r = runs[t]
            rep = r[0]["report"]
            ind = rep.get("indirect", {})
            row = {"wall_s": float(np.median([x["wall_s"] for x in r])),
                   "cpu_s": float(np.median([x["cpu_s"] for x in r])),
                   "all_wall_s": [x["wall_s"] for x in r],
                   "seconds": rep.get("seconds", {}), "texels": rep.get("texels"),
                   "elements": ind.get("elements"), "links": ind.get("links"),
                   "estimate": ind.get("error_estimate"), "parts": ind.get("error_parts"),
                   "stop": ind.get("stop_reason"), "solver_target": ind.get("solver_target"),
                   "gather_tolerance": ind.get("gather_tolerance"), "errors": {}}
            tot, indv = np.array(r[0]["total"]), np.array(r[0]["indirect"])
            for what, v, part in (("indirect", indv, ref["indirect"]),
                                  ("total", tot, ref["total"])):
                row["errors"][what] = {"ground": errs(v, part, ref["total"], ok & ground),
                                       "rest": errs(v, part, ref["total"], ok & ~ground),
                                       "all": errs(v, part, ref["total"], ok)}
            scene["trees"][t] = row
        res["scenes"][name] = scene
    stem = "total_target_" + "_".join(Path(n).stem for n in a.scenes.split(","))
    (HERE / f"{stem}.json").write_text(json.dumps(res, indent=1, default=float) + "\n")
    pct = lambda e: (f"{100 * e['mean']:.3g} / {100 * e['p99']:.3g} / {100 * e['max']:.3g}"
                     if e else "-")
    lines = [f"# Error target of the total light: {res['baseline']} vs {res['current']}", "",
             f"load {' / '.join(f'{l[0]:.1f}' for l in res['load'])}; errors in % of each "
             f"point's reference E_total (mean / p99 / max), {a.points} independent points", "",
             "| scene | tree | wall s | CPU s | solver s | texel gather s | elements | "
             "estimate (target) | indirect err ground | indirect err rest | E_total err all |",
             "|---|---|---:|---:|---:|---:|---:|---|---|---|---|"]
    for name, sc in res["scenes"].items():
        for t, row in sc["trees"].items():
            s = row["seconds"]
            est = row["estimate"]
            tgt = row["solver_target"]
            lines.append(
                f"| {name} | {t} | {row['wall_s']:.1f} | {row['cpu_s']:.1f} | "
                f"{s.get('indirect_solve', float('nan')):.1f} | "
                f"{s.get('indirect_gather', float('nan')):.1f} | {row['elements']} | "
                f"{est:.3g} ({tgt if tgt is not None else 'indirect'}) | "
                f"{pct(row['errors']['indirect']['ground'])} | "
                f"{pct(row['errors']['indirect']['rest'])} | {pct(row['errors']['total']['all'])} |")
        sh = sc["indirect_share"]
        lines.append(f"| {name} | reference | {sc['reference']['wall_s']:.1f} | "
                     f"{sc['reference']['cpu_s']:.1f} | | | | {sc['reference']['estimate']} | "
                     f"indirect share {sh['ground']} | {sh['rest']} | |")
    (HERE / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "worker":
        worker(Path(sys.argv[2]), Path(sys.argv[3]), sys.argv[4], int(sys.argv[5]))
    else:
        sys.exit(main())
