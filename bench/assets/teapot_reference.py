"""Is the Teapot's gap estimate true? Our E_total against converged Radiance where it fires.

    nice -n 10 python3 bench/assets/teapot_reference.py [--stage STAGE] [--work /tmp/teapot_ref]
        [--steps points,ours,radiance,classify,compare]

The stage is ``bench/memory/teapot.py``'s (the CC0 Teapot, ``Fancy``, on a 2 x 2 m floor under
the BEGA 50804K3 downlight 1.2 m above), written into ``--work`` unless ``--stage`` is given.
(``bench/assets/make_scenes.py``'s ``teapot.usda`` has the same geometry under
``rp_soft_arrow.ies``, whose luminous opening -- length -0.0975 m, width and height 0 --
``ies2rad`` refuses: "illegal source dimensions"; it has no Radiance reference.) Steps (each
writes into ``--work``; the results go to ``teapot_reference.json`` next to this file):

``points``
    The solver mesh the solve builds (:func:`radiosity.hr.mesh.build_solver_mesh` of the
    stage's triangles at the solve's :data:`usdgonio.solve.TARGET_PATCHES`) and the gap
    module's facing distances on it (:func:`radiosity.hr.gaps.facing_distance`, here with the
    facing triangle kept): every root patch with a facing weight > 0 is *close-facing*; each is
    listed with the patch it faces (the pair), its radius and facing distance. Sensors: the
    close-facing patches of largest area x weight (at least 4 cm apart), each moved onto the
    input surface it stands for (the nearest input triangle along its normal) and 0.1 mm off
    it, plus points placed by rays (:data:`PROBES`): the floor under the spout and the handle and
    beside the body, and open surfaces (far floor, the body's side, the lid's top).
``ours``
    The default-quality solve of the stage with the sensors (the lightmap solve, the sensors
    gathered from its solution) run by ``bench/memory/phases.py`` under ``prlimit --as`` 8 GB:
    the solve's own gap estimate and stop reason, its wall/CPU time and peak memory per phase
    are kept.
``radiance``
    The stage exported by ``bench/solve/radiance_scene.py`` (the triangles and per-triangle
    reflectances :func:`usdgonio.stage.read_scene` gives the solve -- a texture's mean for the
    Teapot's material -- and the IES file through ``ies2rad``), traced by ``rtrace -I`` at the
    sensors: ``-ab 0`` (direct), and pure Monte Carlo ``-aa 0 -ab 12 -lw 1e-6`` at ``-ad``
    :data:`AD_LOW` once and :data:`AD_HIGH` x :data:`REPEATS` (the reference: their mean, with
    its standard error; the low level shows convergence).
``classify``
    Each sensor's hemisphere: open, a closed cavity (``cavity``: the pot's inside under its
    lid, the recess under its base), or inside a solid (left out of the summary).
``compare``
    Per sensor: E_total, E_direct and the indirect part (total - direct) of both; the error of
    our total and of our indirect (our indirect against Radiance's, so the two luminaire models'
    direct light does not enter), the reference's standard error; printed as a table.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench" / "solve"))
sys.path.insert(0, str(ROOT / "bench" / "hard_cases"))

AD_LOW = 2048
AD_HIGH = 8192
REPEATS = 3
MC = ["-aa", "0", "-as", "0", "-ab", "12", "-lw", "1e-6", "-lr", "-12", "-dj", "0", "-ds", "0",
      "-dt", "0", "-dc", "1", "-dr", "0", "-dp", "0", "-st", "1", "-u+"]
DIRECT = ["-ab", "0", "-dj", "0", "-ds", "0", "-dt", "0", "-dc", "1", "-dr", "0", "-dp", "0"]
OFFSET = 1e-4            # sensors this far off the surface [m]
SPACING = 0.04           # closest two gap sensors [m]
OUT = HERE / "teapot_reference.json"
VIEW_RAYS = 64           # hemisphere rays classifying each sensor (open / cavity / inside)
#: Sensors placed by a ray (origin, direction) onto the input surfaces [m, engine frame: Z up;
#: the Teapot's spout points to +y, its handle to -y, its foot ring touches the floor at
#: 79-113 mm from the axis]: the floor under the spout and the handle and beside the body
#: ("near"), and open surfaces (far floor, the body's side, the lid's top).
PROBES = {
    "near": [((0.0, 0.17, 1e-3), (0, 0, -1)), ((0.0, 0.22, 1e-3), (0, 0, -1)),
             ((0.0, -0.17, 1e-3), (0, 0, -1)), ((0.0, -0.22, 1e-3), (0, 0, -1)),
             ((0.16, 0.0, 1e-3), (0, 0, -1)), ((-0.12, 0.12, 1e-3), (0, 0, -1)),
             ((0.135, 0.0, 1e-3), (0, 0, -1))],
    "open": [((0.6, 0.5, 0.5), (0, 0, -1)), ((-0.7, -0.4, 0.5), (0, 0, -1)),
             ((0.4, 0.0, 0.10), (-1, 0, 0)), ((-0.4, 0.1, 0.12), (1, 0, 0)),
             ((0.02, 0.02, 0.6), (0, 0, -1)), ((0.3, 0.3, 0.15), (-1, -1, 0))],
}


def _load(work: Path) -> dict:
    p = work / "state.json"
    return json.loads(p.read_text()) if p.exists() else {}


def _save(work: Path, data: dict) -> None:
    (work / "state.json").write_text(json.dumps(data, indent=1))


def points(stage_path: Path, work: Path, n_gap: int) -> dict:
    """Close-facing patches, their pairs, and the sensors (module doc), in the engine frame."""
    from radiosity.hr.elements import Elements
    from radiosity.hr.deviation import mesh_occluders
    from radiosity.hr.gaps import _PTS, facing_weight
    from radiosity.hr.mesh import build_solver_mesh
    from radiosity.visibility import Occluders
    from usdgonio.solve import TARGET_PATCHES, read_stage_scene

    stage, geometry = read_stage_scene(stage_path)
    scene = geometry.to_scene()
    mesh = build_solver_mesh(scene, target_patches=TARGET_PATCHES)
    elem = Elements(mesh.tri, mesh.rho)
    k = elem.n_roots
    occ = mesh_occluders(mesh)
    front = np.flatnonzero(~np.asarray(mesh.flipped, bool))   # occluder triangle -> patch
    # gaps.facing_distance, keeping which triangle faces each point
    m = len(_PTS)
    p = np.einsum("qj,kjc->kqc", _PTS, elem.verts[:k]).reshape(-1, 3)
    n = np.repeat(elem.normal[:k], m, axis=0)
    hit = occ.intersect(p, n, np.repeat(2.0 * elem.radius[:k], m), origin_normals=n, full=True)
    back = np.isfinite(hit.t) & (np.einsum("ij,ij->i", hit.normal, n) < -0.5)
    t = np.where(back, hit.t, np.inf).reshape(-1, m)
    d_f = t.min(axis=1)
    which = np.where(back, hit.primitive, -1).reshape(-1, m)[np.arange(k), t.argmin(axis=1)]
    w0 = facing_weight(elem.radius[:k], d_f)
    flagged = np.flatnonzero(w0 > 0)

    # input surfaces: which mesh (by name) and the exact point under each patch centroid
    names, pts_all, tri_all, owner = [], [], [], []
    base = 0
    for j, md in enumerate(scene.meshes if hasattr(scene, "meshes") else list(scene)):
        names.append(md.name)
        pts_all.append(md.points)
        tri_all.append(md.triangles + base)
        owner.append(np.full(len(md.triangles), j))
        base += len(md.points)
    inp = Occluders(np.concatenate(pts_all), np.concatenate(tri_all))
    owner = np.concatenate(owner)

    def on_input(c, nrm, reach):
        """Nearest input surface along +-nrm from c: (point, unit normal facing nrm, mesh)."""
        best = (np.inf, None, None, None)
        for sgn in (1.0, -1.0):
            h = inp.intersect(c[None], sgn * nrm[None], reach, full=True)
            if np.isfinite(h.t[0]) and h.t[0] < best[0]:
                nn = h.normal[0] * (1.0 if h.normal[0] @ nrm >= 0 else -1.0)
                best = (h.t[0], c + sgn * h.t[0] * nrm, nn, int(owner[h.primitive[0]]))
        return best[1:]

    def describe(i):
        c = elem.centroid[i]
        j = which[i]
        pair = None
        if j >= 0:
            f = int(front[j])
            pair = {"patch": f, "centroid": elem.centroid[f].round(4).tolist(),
                    "normal": elem.normal[f].round(3).tolist(),
                    "mesh": names[on_input(elem.centroid[f], elem.normal[f],
                                           2 * elem.radius[f] + 1e-3)[2] or 0]}
        q, nn, own = on_input(c, elem.normal[i], 2 * elem.radius[i] + 1e-3)
        return {"patch": int(i), "centroid": c.round(4).tolist(),
                "normal": elem.normal[i].round(3).tolist(), "radius_m": float(elem.radius[i]),
                "area_m2": float(elem.area[i]), "facing_distance_m": float(d_f[i]),
                "weight": float(w0[i]), "rho": float(elem.rho[i]),
                "mesh": None if own is None else names[own], "faces": pair,
                "surface_point": None if q is None else q.tolist(),
                "surface_normal": None if nn is None else nn.tolist()}

    pairs = [describe(i) for i in flagged]
    # sensors: largest area x weight first, at least SPACING apart
    order = flagged[np.argsort(-(elem.area[flagged] * w0[flagged]))]
    chosen, sensors = [], []
    for i in order:
        d = next(x for x in pairs if x["patch"] == i)
        if d["surface_point"] is None:
            continue
        q = np.array(d["surface_point"])
        if any(np.linalg.norm(q - s) < SPACING for s in chosen):
            continue
        chosen.append(q)
        nn = np.array(d["surface_normal"])
        sensors.append({"kind": "gap", "patch": int(i), "mesh": d["mesh"],
                        "point": (q + OFFSET * nn).tolist(), "normal": nn.tolist(),
                        "weight": d["weight"], "facing_distance_m": d["facing_distance_m"]})
        if len(sensors) >= n_gap:
            break
    # near and open points: rays from outside onto the input surfaces (engine frame, Z-up)
    for kind, (o, dvec) in [(kind, v) for kind, vs in PROBES.items() for v in vs]:
        o, dvec = np.array(o, float), np.array(dvec, float)
        h = inp.intersect(o[None], dvec[None], np.inf, full=True)
        if not np.isfinite(h.t[0]):
            continue
        q = o + h.t[0] * dvec / np.linalg.norm(dvec)
        nn = h.normal[0] * (1.0 if h.normal[0] @ dvec < 0 else -1.0)
        i = int(np.argmin(np.linalg.norm(elem.centroid[:k] - q, axis=1)))
        sensors.append({"kind": kind, "patch": i, "mesh": names[int(owner[h.primitive[0]])],
                        "point": (q + OFFSET * nn).tolist(), "normal": nn.tolist(),
                        "weight": float(w0[i]), "facing_distance_m": float(d_f[i])})
    out = {"stage": str(stage_path), "root_patches": int(k),
           "close_facing": int(len(flagged)),
           "close_facing_area_m2": float((elem.area[:k] * w0).sum()),
           "total_area_m2": float(elem.area[:k].sum()),
           "pairs": pairs, "sensors": sensors,
           "stage_to_engine": np.asarray(geometry.stage_to_engine, float).tolist()}
    return out


def write_sensors_csv(data: dict, path: Path) -> None:
    """The sensors in the stage's frame (``x,y,z,nx,ny,nz``)."""
    M = np.asarray(data["stage_to_engine"], float)
    inv = np.linalg.inv(M)
    P = np.array([s["point"] for s in data["sensors"]])
    N = np.array([s["normal"] for s in data["sensors"]])
    Ps = (np.c_[P, np.ones(len(P))] @ inv)[:, :3]
    Ns = N @ inv[:3, :3]
    Ns /= np.linalg.norm(Ns, axis=1, keepdims=True)
    rows = ["x,y,z,nx,ny,nz"] + [",".join(f"{v:.9g}" for v in r) for r in np.c_[Ps, Ns]]
    path.write_text("\n".join(rows) + "\n")


def ours(data: dict, stage: Path, work: Path, limit_gb: float) -> dict:
    """The default-quality solve with the sensors, run by ``bench/memory/phases.py`` (the same
    :func:`usdgonio.solve.solve`, in one process, its peak memory per phase sampled) under
    ``prlimit --as``; wall and CPU of that process and the machine's load around it."""
    import resource

    csv = work / "sensors.csv"
    write_sensors_csv(data, csv)
    res = work / "sensors_out.csv"
    phases = work / "phases.json"
    cmd = ["prlimit", f"--as={int(limit_gb * (1 << 30))}", sys.executable,
           str(ROOT / "bench" / "memory" / "phases.py"), str(stage), "--sensors", str(csv),
           "--sensors-out", str(res), "--json", str(phases)]
    load0 = Path("/proc/loadavg").read_text().split()[0]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        raise SystemExit(f"solve failed ({proc.returncode}): {proc.stderr[-2000:]}")
    (work / "phases.txt").write_text(proc.stdout)
    vals = np.loadtxt(res, delimiter=",", skiprows=1)
    rep = json.loads(phases.read_text())
    ind = rep.get("indirect", {})
    return {"E_direct": vals[:, 6].tolist(), "E_indirect": vals[:, 7].tolist(),
            "E_total": vals[:, 8].tolist(), "wall_s": round(wall, 1),
            "cpu_s": round(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime, 1),
            "load": f"{load0}-{Path('/proc/loadavg').read_text().split()[0]}",
            "peak_memory_mb": rep.get("vmhwm_mb"), "seconds": rep.get("seconds"),
            "phases": rep.get("phases"), "last_rises": rep.get("rises", [])[-3:],
            "error_estimate": ind.get("error_estimate"), "stop_reason": ind.get("stop_reason"),
            "elements": ind.get("elements"), "links": ind.get("links")}


def radiance(data: dict, stage: Path, work: Path, ad_low: int, ad: int, repeats: int) -> dict:
    from gap_reference import rtrace_lux
    from radiance_scene import export_stage

    scene = export_stage(stage, work / "rad")
    P = np.array([s["point"] for s in data["sensors"]])
    N = np.array([s["normal"] for s in data["sensors"]])
    direct, w0 = rtrace_lux(scene.directory, P, N, 0, 1, DIRECT)
    low, w1 = rtrace_lux(scene.directory, P, N, ad_low, 1, MC)
    runs, w2 = rtrace_lux(scene.directory, P, N, ad, repeats, MC)
    return {"E_direct": direct[0].tolist(), "E_total_low": low[0].tolist(),
            "E_total": runs.mean(0).tolist(),
            "stderr": (runs.std(0, ddof=1) / np.sqrt(repeats)).tolist(),
            "settings": {"direct": DIRECT, "mc": MC,
                         "ad": f"{ad_low} (low) / {ad} x {repeats} (reference)"},
            "polygons": scene.n_polygons if hasattr(scene, "n_polygons") else None,
            "lights": getattr(scene, "lights", None),
            "wall_s": round(w0 + w1 + w2, 1)}


def classify(data: dict, stage: Path) -> None:
    """Each sensor's view of the scene: the share of :data:`VIEW_RAYS` hemisphere rays that
    escape (``open``: 0 in a closed cavity -- the pot's inside under its lid, the recess under
    its base) and that first meet a surface from behind (``inside``: > 0.5, the sensor sits
    within a solid where input surfaces interpenetrate, nothing there is seen: left out)."""
    from radiosity.visibility import Occluders
    from usdgonio.solve import read_stage_scene

    _, geometry = read_stage_scene(stage)
    pts, tri, base = [], [], 0
    for m in geometry.to_scene():
        pts.append(m.points)
        tri.append(m.triangles + base)
        base += len(m.points)
    occ = Occluders(np.concatenate(pts), np.concatenate(tri))
    rng = np.random.default_rng(0)
    D = rng.normal(size=(VIEW_RAYS, 3))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    for s in data["sensors"]:
        p, n = np.array(s["point"]), np.array(s["normal"])
        d = D * np.where(D @ n < 0, -1.0, 1.0)[:, None]
        h = occ.intersect(np.repeat(p[None], VIEW_RAYS, 0), d, np.full(VIEW_RAYS, np.inf),
                          full=True)
        hit = np.isfinite(h.t)
        s["open"] = float(1.0 - hit.mean())
        s["inside"] = float((hit & (np.einsum("ij,ij->i", h.normal, d) > 0)).mean())


def compare(data: dict) -> dict:
    o, r = data["ours"], data["radiance"]
    Et, Rt = np.array(o["E_total"]), np.array(r["E_total"])
    Od, Rd = np.array(o["E_direct"]), np.array(r["E_direct"])
    Oi, Ri = Et - Od, Rt - Rd
    se = np.array(r["stderr"])
    kinds = np.array([("cavity" if s["kind"] == "gap" and s.get("open", 1.0) == 0.0
                       else s["kind"]) for s in data["sensors"]])
    inside = np.array([s.get("inside", 0.0) > 0.5 for s in data["sensors"]])
    keep = (Rt >= 1e-3 * Rt.max()) & ~inside
    rel_t = (Et - Rt) / np.maximum(Rt, 1e-30)
    rel_i = (Oi - Ri) / np.maximum(Ri, 1e-30)
    rows = []
    for j, s in enumerate(data["sensors"]):
        rows.append({"kind": str(kinds[j]), "open": s.get("open"), "inside": bool(inside[j]),
                     "mesh": s["mesh"], "point": np.round(s["point"], 4).tolist(),
                     "d_f_m": s["facing_distance_m"], "weight": s["weight"],
                     "ours_total": Et[j], "rad_total": Rt[j], "rad_stderr": se[j],
                     "ours_direct": Od[j], "rad_direct": Rd[j], "ours_indirect": Oi[j],
                     "rad_indirect": Ri[j], "err_total": rel_t[j], "err_indirect": rel_i[j]})
    summary = {}
    for kind in ("gap", "cavity", "near", "open"):
        sel = (kinds == kind) & ~inside
        if kind != "cavity":
            sel &= keep
        if sel.any():
            summary[kind] = {"n": int(sel.sum()),
                             "mean_abs_diff_indirect_lux": float(np.abs(Oi - Ri)[sel].mean()),
                             "max_abs_diff_indirect_lux": float(np.abs(Oi - Ri)[sel].max()),
                             "mean_abs_err_total": float(np.abs(rel_t[sel]).mean()),
                             "max_abs_err_total": float(np.abs(rel_t[sel]).max()),
                             "mean_abs_err_indirect": float(np.abs(rel_i[sel]).mean()),
                             "max_abs_err_indirect": float(np.abs(rel_i[sel]).max()),
                             "max_rel_stderr_total": float((se[sel] / Rt[sel]).max())}
    return {"rows": rows, "summary": summary}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage", type=Path, default=None)
    ap.add_argument("--work", type=Path, default=Path("/tmp/teapot_ref"))
    ap.add_argument("--steps", default="points,ours,radiance,classify,compare")
    ap.add_argument("--gap-sensors", type=int, default=24)
    ap.add_argument("--limit-gb", type=float, default=8.0)
    ap.add_argument("--ad", type=int, default=AD_HIGH)
    ap.add_argument("--ad-low", type=int, default=AD_LOW)
    ap.add_argument("--repeats", type=int, default=REPEATS)
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    data = _load(args.work)
    if args.stage is None:
        sys.path.insert(0, str(ROOT / "bench" / "memory"))
        from teapot import write_stage

        lit = args.work / "stage" / "teapot_lit.usda"
        args.stage = lit if lit.exists() else write_stage(args.work / "stage")
    stage = args.stage.resolve()
    for step in args.steps.split(","):
        t0 = time.perf_counter()
        if step == "points":
            data.update(points(stage, args.work, args.gap_sensors))
            print(f"{data['close_facing']} of {data['root_patches']} root patches close-facing "
                  f"({data['close_facing_area_m2']:.4f} of {data['total_area_m2']:.3f} m2); "
                  f"{len(data['sensors'])} sensors")
        elif step == "ours":
            data["ours"] = ours(data, stage, args.work, args.limit_gb)
            print({k: v for k, v in data["ours"].items() if not k.startswith("E_")})
        elif step == "radiance":
            data["radiance"] = radiance(data, stage, args.work, args.ad_low, args.ad,
                                        args.repeats)
            print(f"radiance {data['radiance']['wall_s']} s")
        elif step == "classify":
            classify(data, stage)
        elif step == "compare":
            data["compare"] = compare(data)
            for r in data["compare"]["rows"]:
                print(f"{r['kind']:6s}{'*' if r['inside'] else ' '} {str(r['mesh'])[-12:]:>12s} d_f {r['d_f_m']:.4f} "
                      f"w {r['weight']:.2f}  total ours {r['ours_total']:9.3f} rad "
                      f"{r['rad_total']:9.3f} +- {r['rad_stderr']:.3f} ({100 * r['err_total']:+6.2f} %)"
                      f"  indirect ours {r['ours_indirect']:8.3f} rad {r['rad_indirect']:8.3f} "
                      f"({100 * r['err_indirect']:+6.1f} %)")
            print(json.dumps(data["compare"]["summary"], indent=1))
        print(f"[{step}: {time.perf_counter() - t0:.1f} s]", flush=True)
        _save(args.work, data)
    from radiosity.atomic import atomic_open

    with atomic_open(OUT) as f:
        f.write(json.dumps(data, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
