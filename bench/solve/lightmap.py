"""Speed against error, **lightmap workload** (issue 5 §3, corrected by issue 11: Radiance
computes the same lightmap; errors where a user reads it).

    python bench/solve/run.py --workload lightmap [--stage S] [--run-ours] [--fresh]
                              [--budget S] [--reference-points M] [--repeats K]

1. **Ours.** ``usdgonio.solve.solve`` (what ``usdgonio solve`` runs) with ``--bounces 1
   --quality draft|default --texel-size 0.05`` on the stage as authored (``gonio:model
   kernel``) and on its bilinear variant (the luminaire exactly as Radiance's ``ies2rad`` +
   ``source.cal`` interpolate it). Each solve runs in a fresh process (``python lightmap.py ours
   ...``); its time is the **whole process's** wall time (start-up included) minus the bench's own
   read-back after the solve. The texel sets of all runs are checked identical.
2. **The same lightmap in Radiance** (``rtrace -I -n 1``): every valued texel of ours (centres
   on the surface and the one-texel ring that bilinear lookups inside a chart read), at the
   texel's centre clipped onto its triangle (where our bake starts its shadow rays), with its
   triangle's front normal. Radiance's values become a lightmap exactly as ours do (same images,
   same gutter fill, :func:`read_through_uvs`; on our own texel values it reproduces our EXR
   read-back exactly). The **ambient cache** runs on the whole texel set (its cache shares work
   between points); **pure Monte Carlo** (``-lw 0.5/ad``) costs the same per point, so it runs on
   the texels the error points' lookups read and its time is scaled by (all texels / texels run),
   which the tables mark *scaled*; in the goal table its cost at a target error between its
   measured rows follows error^-2 from the cheapest row (:func:`mc_between_rows`).
   A family stops after a run longer than ``--budget`` s;
   ``--timeout`` kills a run (recorded as not finished). Every run uses ``-ds 0.02`` (the
   office's 0.6 m luminous opening needs it; point sources are unaffected).
3. **Errors** at ``M`` **independent** points (:func:`surface_points`: uniform by area on every
   charted triangle, seed 7, not texel centres), each lightmap read there through the mesh's
   UVs bilinearly, the way a DCC reads it, against a converged reference computed at the point
   itself (:data:`REFERENCE`, convergence shown by half its divisions on a subset). Relative error of E_total per point: mean |e|, max |e|, bias. Excluded for every
   method, and listed: points whose reference is below 1e-3 x the median (inside a contact, e.g.
   the floor under a desk leg, which no one sees) and points within 0.1 mm of a surface of
   another orientation.
4. **Light model**: the same on both sides - point sources where the photometry has no opening
   (Radiance: ``ies2rad``'s 0.5 mm sphere), the luminous opening as an area source where it has
   one (ours: ``radiosity/area.py``; Radiance: ``ies2rad``'s ``light`` polygons); the report's
   ``area_lights`` is copied into the results.

Timing (``--repeats K``): a timing pass re-runs our solves and every Radiance setting that took
<= ``--retime-below`` s in K interleaved rounds and reports medians, so that the ratios that
decide the goal are measured under the same load. Radiance draws fresh random numbers in every
run (``-u+``): a re-run setting's errors are the median over its runs.

Writes ``results_lightmap[_<stage>].json`` / ``.md`` (with ``verdict_lightmap[_<stage>].md`` if
present) and ``pareto_lightmap[_<stage>].png`` next to this file (no suffix for the Slater
room); runs are cached in ``out/lightmap/<stage>/`` (Radiance: ``radiance_runs.json`` keyed by
the points' hash and the options).
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from common import OUT as SOLVE_OUT, bilinear_variant, installed_env  # noqa: E402
from common import surface_points  # noqa: E402
from radiosity.atomic import atomic_path  # noqa: E402
from radiance_scene import export_stage, rtrace_irradiance, to_lux  # noqa: E402

OUT = HERE / "out" / "lightmap"
#: texel edge [m] of every run (draft's automatic size on the Slater room)
TEXEL_SIZE = 0.05
#: independent surface points drawn per solve (the first ``--reference-points`` are used)
N_SURFACE_POINTS = 2000
N_REFERENCE = 120
#: the convergence check runs on a random subset of this many reference points
N_CHECK = 60
#: rtrace processes of the (untimed) reference runs
REFERENCE_NPROC = 2
SEED = 0
#: the solves run: (variant, quality); the first gives the texel set every other must match
SOLVES = (("ours_bilinear", "draft"), ("ours_bilinear", "default"), ("ours", "default"))
VARIANTS = {"ours_bilinear": "gonio:model overridden to bilinear (as Radiance)",
            "ours": "stage as authored (gonio:model kernel)"}
#: source subdivision of every run: at Radiance's default -ds 0.2 the office's 0.6 m luminous
#: opening is cut into 2-3 pieces (penumbra beside the desk wrong by up to 16 %, office.py);
#: no effect on point sources (the Slater room's)
DS = ["-ds", "0.02"]
AB0 = ["-ab", "0", "-dt", "0", *DS]
#: the reference: Radiance's pure Monte Carlo without its biases (office.py: the default
#: adaptive super-sampling reads the indirect light low by ~1.3/sqrt(ad); no roulette, 12
#: reflections), and its convergence check at half the divisions
UNBIASED = ["-ab", "12", "-lr", "12", "-as", "0", "-aa", "0", "-lw", "1e-8", "-dt", "0", *DS]
REFERENCE = ["-ad", "8192", *UNBIASED]
REFERENCE_CHECK = ["-ad", "4096", *UNBIASED]
#: issue 11's settings (the last its most accurate)
CACHE_SWEEP = [
    ["-ab", "2", "-ad", "512", "-aa", "0.2", "-ar", "64", *DS],
    ["-ab", "4", "-ad", "512", "-aa", "0.2", "-ar", "64", *DS],
    ["-ab", "6", "-ad", "1024", "-aa", "0.15", "-ar", "128", *DS],
]
MC_LW_SWEEP = [["-ab", "8", "-ad", str(n), "-aa", "0", "-lw", f"{0.5 / n:.3g}", *DS]
               for n in (16, 32, 64, 256)]
#: pure MC first: cheap (a few hundred texels, scaled), so a long cache run cut short loses least
FAMILIES = {"radiance pure MC -lw 0.5/ad": MC_LW_SWEEP, "radiance ambient cache": CACHE_SWEEP}
#: Families run on every texel centre (the rest: on the N points, time scaled per point).
WHOLE_SET = ("radiance ambient cache",)
#: reference values below this fraction of the median are excluded from relative errors
TINY_REFERENCE = 1e-3
#: points closer than this [m] to a surface of another orientation lie on an edge of the room
#: (xatlas puts chart borders on texel centres): excluded from the errors (module doc)
EDGE_DISTANCE = 1e-4
#: issue 11 §4: the mean-error range over which we must be 30x faster than Radiance
GOAL_ERRORS = (0.02, 0.01, 0.005, 0.002)
GOAL_SPEEDUP = 30.0  # issue 11 section 4


# ------------------------------------------------------------------------------ our side
def surface_of(mesh_path: str, normal: np.ndarray) -> str:
    """``floor | ceiling | walls`` of a texel, from its mesh name (the benchmark stage names its
    meshes Floor, Ceiling, Walls) or else from its normal (Z-up)."""
    low = mesh_path.lower()
    for name in ("floor", "ceiling", "wall"):
        if name in low:
            return "walls" if name == "wall" else name
    return "floor" if normal[2] > 0.7 else "ceiling" if normal[2] < -0.7 else "walls"


def ours_worker(stage: Path, prefix: Path, quality: str, texel_size: float) -> None:
    """One solve (fresh process): writes ``<prefix>.usda`` (+ layers, EXRs), ``<prefix>.json``
    (the solve's report) and ``<prefix>.texels.npz``: per texel (mesh index, row, col,
    ``position`` - the centre clipped onto its triangle, where the bake starts its shadow rays
    and where Radiance computes the same texel -, normal, ``distance`` [texels], E_direct from
    the bake, E_total read back from the EXR [lux]), each mesh's image size, and the
    :func:`surface_points` with E_total **read through their UVs** from the written EXRs
    (bilinear, :func:`radiosity.lightmap.sample_lightmap`). The report gets
    ``bench_seconds_after_solve``: the read-back's share of the process's wall time."""
    import usdgonio  # noqa: F401
    from radiosity.lightmap import sample_lightmap
    from usdgonio.report import write_report_json
    from usdgonio.solve import SolveOptions, solve
    from usdgonio.stage.lightmap_io import read_lightmap_exr

    options = SolveOptions(texel_size=texel_size, quality=quality, bounces=1, seed=SEED)
    load = os.getloadavg()[0]
    result = solve(stage, prefix.with_suffix(".usda"), options)
    t_done = time.perf_counter()
    # which solver was measured (other files change while the benchmark is developed)
    result.report["bench_load_before"] = load
    result.report["bench_source_sha1"] = {
        str(f.relative_to(ROOT)): hashlib.sha1(f.read_bytes()).hexdigest()[:12]
        for f in sorted([*(ROOT / "radiosity").rglob("*.py"), ROOT / "usdgonio" / "solve.py"])}
    records = [r for r in result.geometry.meshes if r.writable]
    cols: dict[str, list] = {k: [] for k in ("mesh", "row", "col", "position", "normal",
                                             "distance", "direct", "total")}
    names, sizes, images = [], [], []
    for i, (mb, rec) in enumerate(zip(result.bake.meshes, records)):
        tx = mb.texels
        names.append(rec.path)
        sizes.append((mb.atlas.height, mb.atlas.width))
        if not len(tx):
            images.append(np.zeros((1, 1)))
            continue
        image, meta = read_lightmap_exr(result.lightmaps[rec.path])
        if meta["prim"] and meta["prim"] != rec.path:
            raise SystemExit(f"{result.lightmaps[rec.path]}: lightmap of {meta['prim']}, "
                             f"expected {rec.path}")
        images.append(image)
        cols["mesh"].append(np.full(len(tx), i))
        cols["row"].append(tx.rows)
        cols["col"].append(tx.cols)
        cols["position"].append(tx.position)
        cols["normal"].append(tx.normal)
        cols["distance"].append(tx.distance)
        cols["direct"].append(mb.direct)
        cols["total"].append(image[tx.rows, tx.cols])
    arrays = {k: np.concatenate(v) for k, v in cols.items()}
    surf = surface_points([r.to_mesh_data() for r in records],
                          [mb.atlas for mb in result.bake.meshes], N_SURFACE_POINTS, SEED + 7)
    surf_total = np.zeros(N_SURFACE_POINTS)
    for i, image in enumerate(images):
        at = surf["mesh"] == i
        if at.any():
            surf_total[at] = sample_lightmap(image, surf["uv"][at])
    with atomic_path(prefix.with_name(prefix.name + ".texels.npz")) as tmp:
        np.savez(tmp, mesh_paths=np.array(names), image_size=np.array(sizes), **arrays,
                 **{f"surface_{k}": v for k, v in surf.items()}, surface_total=surf_total)
    result.report["bench_seconds_after_solve"] = time.perf_counter() - t_done
    write_report_json(prefix.with_suffix(".json"), result.report)


def run_ours(stage: Path, prefix: str, quality: str) -> float:
    """Run one solve in a fresh process; returns and records (``bench_process_seconds`` in its
    report) the **whole process's** wall time minus the bench's own read-back after the solve."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "ours", str(stage),
           str(OUT / f"{prefix}_{quality}"), quality, repr(TEXEL_SIZE)]
    print("  " + " ".join(cmd), flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=installed_env())
    wall = time.perf_counter() - t0
    rep = OUT / f"{prefix}_{quality}.json"
    report = json.loads(rep.read_text())
    report["bench_process_seconds"] = wall - report["bench_seconds_after_solve"]
    with atomic_path(rep) as tmp:
        tmp.write_text(json.dumps(report, indent=1))
    print(f"    {report['bench_process_seconds']:.1f} s (solve {report['seconds']['total']:.1f} s)",
          flush=True)
    return report["bench_process_seconds"]


def read_ours(prefix: str, quality: str):
    rep, npz = OUT / f"{prefix}_{quality}.json", OUT / f"{prefix}_{quality}.texels.npz"
    if not (rep.exists() and npz.exists()):
        return None
    with np.load(npz) as f:
        data = {k: f[k] for k in f.files}
    report = json.loads(rep.read_text())
    return (data, report) if "bench_process_seconds" in report else None


# ------------------------------------------------------------------------------ points
def texel_keys(mesh: np.ndarray, row: np.ndarray, col: np.ndarray) -> np.ndarray:
    """One int64 key per (mesh, row, col)."""
    return (np.asarray(mesh, np.int64) << 40) | (np.asarray(row, np.int64) << 20) | col


def bilinear_texels(texels: dict, mesh: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Indices into ``texels`` of the (up to) four texels a bilinear lookup at each point reads
    (:func:`radiosity.lightmap.sample_lightmap`'s footprint), deduplicated; texels outside the
    valued set (never, inside a chart: the ring) are left out."""
    sizes = texels["image_size"]
    h, w = sizes[mesh, 0], sizes[mesh, 1]
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    keys = []
    for dx in (0, 1):
        for dy in (0, 1):
            c = np.clip(np.floor(x).astype(np.int64) + dx, 0, w - 1)
            r = np.clip(np.floor(y).astype(np.int64) + dy, 0, h - 1)
            keys.append(texel_keys(mesh, r, c))
    want = np.unique(np.concatenate(keys))
    have = texel_keys(texels["mesh"], texels["row"], texels["col"])
    order = np.argsort(have)
    pos = np.searchsorted(have[order], want)
    pos = np.clip(pos, 0, len(have) - 1)
    found = have[order][pos] == want
    return np.sort(order[pos[found]])


def read_through_uvs(texels: dict, which: np.ndarray, values: np.ndarray, mesh: np.ndarray,
                     uv: np.ndarray) -> np.ndarray:
    """A lightmap holding ``values`` at the texels ``which`` (indices into ``texels``), gutters
    filled as our bake fills them (:func:`radiosity.lightmap.fill_gutters`), read at ``uv`` of
    ``mesh`` bilinearly - exactly how our EXRs are made and read."""
    from radiosity.lightmap import fill_gutters, sample_lightmap

    out = np.zeros(len(uv))
    for i in np.unique(mesh):
        h, w = texels["image_size"][i]
        raw = np.zeros((h, w), np.float32)
        valid = np.zeros((h, w), bool)
        sel = which[texels["mesh"][which] == i]
        at = np.isin(which, sel)
        raw[texels["row"][sel], texels["col"][sel]] = values[at]
        valid[texels["row"][sel], texels["col"][sel]] = True
        here = mesh == i
        out[here] = sample_lightmap(fill_gutters(raw, valid), uv[here])
    return out


def distance_to_other_surfaces(points: np.ndarray, normals: np.ndarray, scene,
                               chunk: int = 256) -> np.ndarray:
    """(n,) distance [m] from each point to the nearest triangle of ``scene`` (a
    :class:`radiosity.geometry.Scene`) whose plane is not parallel to the point's own surface
    (``|n_t . n| < 0.99``): ~0 for a point on an edge between a wall and the ceiling."""
    from radiosity.texels import closest_point_barycentric

    tri = np.concatenate([m.points[m.triangles] for m in scene])           # (t, 3, 3)
    tn = np.concatenate([m.normals for m in scene])
    good = np.linalg.norm(tn, axis=1) > 0
    tri, tn = tri[good], tn[good]
    out = np.full(len(points), np.inf)
    for s in range(0, len(points), chunk):
        p, n = points[s:s + chunk], normals[s:s + chunk]
        k, t = len(p), len(tri)
        with np.errstate(invalid="ignore", divide="ignore"):
            _, dist, _ = closest_point_barycentric(
                np.repeat(p, t, axis=0), np.tile(tri[:, 0], (k, 1)),
                np.tile(tri[:, 1], (k, 1)), np.tile(tri[:, 2], (k, 1)))
        dist = dist.reshape(k, t)
        dist[np.abs(n @ tn.T) >= 0.99] = np.inf
        out[s:s + chunk] = dist.min(axis=1)
    return out


def points_hash(pts: np.ndarray, nrm: np.ndarray) -> str:
    h = hashlib.sha1(np.ascontiguousarray(np.hstack([pts, nrm]), dtype=np.float64).tobytes())
    return h.hexdigest()[:12]


class Runs:
    """Cache of rtrace runs keyed by ``<points hash>:<options>`` (written atomically). A run
    killed after ``timeout`` s is cached as such (``E = None``) unless a larger timeout is
    given later."""

    def __init__(self, path: Path, fresh: bool, timeout: float | None = None):
        self.path = path
        self.timeout = timeout
        self.data = {} if fresh or not path.exists() else json.loads(path.read_text())

    def rtrace(self, scene, pts, nrm, opts, nproc: int = 1
               ) -> tuple[np.ndarray | None, float, float]:
        """``(lux (n,) or None if killed, wall [s], load average before)``; ``nproc`` rtrace
        processes (the untimed reference only)."""
        key = f"{points_hash(pts, nrm)}:{' '.join(opts)}"
        rec = self.data.get(key)
        if rec is None or (rec["E"] is None and (self.timeout is None
                                                 or self.timeout > rec["seconds"])):
            load = os.getloadavg()[0]
            print(f"  rtrace {' '.join(opts)} on {len(pts)} points ...", flush=True)
            try:
                rgb, wall = rtrace_irradiance(scene, pts, nrm, opts, nproc, self.timeout)
                E = to_lux(rgb).tolist()
            except subprocess.TimeoutExpired:
                E, wall = None, float(self.timeout)
            self.data[key] = rec = {"E": E, "seconds": wall, "load_before": load,
                                    "points": len(pts)}
            with atomic_path(self.path) as tmp:
                tmp.write_text(json.dumps(self.data))
            print(f"    {wall:.1f} s (load {load:.1f})" + ("" if E is not None else
                                                          ": killed, not finished"), flush=True)
        E = None if rec["E"] is None else np.array(rec["E"])
        return E, rec["seconds"], rec["load_before"]


def errors(E: np.ndarray, ref: np.ndarray, keep: np.ndarray | None = None) -> dict:
    """Relative errors of ``E`` against ``ref`` over ``keep`` (bool mask, default all)."""
    E, ref = np.asarray(E, float), np.asarray(ref, float)
    if keep is not None:
        E, ref = E[keep], ref[keep]
    rel = E / ref - 1.0
    return {"mean_rel": float(np.abs(rel).mean()), "max_rel": float(np.abs(rel).max()),
            "bias_rel": float(E.mean() / ref.mean() - 1.0),
            "mean_signed_rel": float(rel.mean()), "n": int(len(E))}


# ------------------------------------------------------------------------------ main
def main(args) -> None:
    """The lightmap workload (module doc); ``args`` from run.py (stage, run_ours, fresh,
    budget, reference_points, repeats)."""
    global OUT
    t_start = time.perf_counter()
    stage = Path(args.stage).resolve()
    OUT = HERE / "out" / "lightmap" / stage.stem
    OUT.mkdir(parents=True, exist_ok=True)
    SOLVE_OUT.mkdir(exist_ok=True)
    variant_stage = {"ours": stage, "ours_bilinear": bilinear_variant(stage)}

    # 1. ours (each solve in its own process)
    ours: dict = {}
    for prefix, q in SOLVES:
        if args.run_ours or read_ours(prefix, q) is None:
            run_ours(variant_stage[prefix], prefix, q)
        got = read_ours(prefix, q)
        if got is not None:
            ours[(prefix, q)] = got
    base = ours[("ours_bilinear", "draft")][0]
    for (prefix, q), (data, _) in ours.items():
        if not same_texels(data, base):
            raise SystemExit(f"{prefix} {q}: its texels differ from ours_bilinear draft's")

    # 2. the lightmap's texels (Radiance computes all of them) and the independent points
    n_ref = getattr(args, "reference_points", None) or N_REFERENCE
    all_pts, all_nrm = base["position"], base["normal"]
    s_mesh = base["surface_mesh"][:n_ref]
    s_uv = base["surface_uv"][:n_ref]
    r_pts, r_nrm = base["surface_position"][:n_ref], base["surface_normal"][:n_ref]
    mesh_paths = [str(p) for p in base["mesh_paths"]]
    r_surface = np.array([surface_of(mesh_paths[k], n) for k, n in zip(s_mesh, r_nrm)])
    inside = base["distance"] == 0
    mc_set = bilinear_texels(base, s_mesh, s_uv)   # what the reference points' lookups read
    scale_mc = len(all_pts) / len(mc_set)
    import usdgonio  # noqa: F401
    from usdgonio.stage import read_scene
    from usdgonio.usd import open_stage

    r_edge = distance_to_other_surfaces(r_pts, r_nrm,
                                        read_scene(open_stage(stage)).to_scene()) < EDGE_DISTANCE

    scene = export_stage(stage, OUT / "radiance")
    runs = Runs(OUT / "radiance_runs.json", args.fresh, getattr(args, "timeout", None))
    results: dict = {
        "stage": str(stage.relative_to(ROOT)), "texel_size_m": TEXEL_SIZE,
        "texels_total": int(len(all_pts)), "texels_centre_on_surface": int(inside.sum()),
        "reference_points": n_ref, "seed": SEED, "mc_texels": int(len(mc_set)),
        "reference_points_on_edges": int(r_edge.sum()),
        "reference_points_per_surface": {s: int((r_surface == s).sum())
                                         for s in np.unique(r_surface)},
        "radiance_polygons": scene.n_polygons,
        "load_average_at_start": os.getloadavg(),
        "area_lights": ours[("ours_bilinear", "draft")][1].get("area_lights"),
    }

    # 3a. direct light at every texel (check of the export and of the light model)
    e0, t0, _ = runs.rtrace(scene, all_pts, all_nrm, AB0)
    results["direct_validation"] = {"radiance_ab0_seconds": t0,
                                    "radiance_ab0_mean": float(e0[inside].mean())}
    lit = inside & (e0 > 1e-3 * np.median(e0[e0 > 0]))
    for prefix, q in SOLVES:
        if f"{prefix} " in " ".join(results["direct_validation"]):
            continue  # the direct term does not depend on the quality beyond its target
        d = ours[(prefix, q)][0]["direct"]
        results["direct_validation"][f"{prefix} {q}"] = {
            "mean": float(d[inside].mean()), "lit_texels": int(lit.sum()),
            "max_abs_unlit_lux": float(np.abs(d[inside & ~lit]).max()) if (inside & ~lit).any()
            else 0.0, **errors(d, e0, lit)}
    print("direct:", json.dumps(results["direct_validation"]), flush=True)

    # 3b. reference at the independent points and its convergence
    runs.timeout, timeout = None, runs.timeout  # the reference always runs to the end
    ad = getattr(args, "reference_ad", None)   # --reference-ad: more divisions, both runs
    reference = REFERENCE if not ad else ["-ad", str(int(ad)), *UNBIASED]
    reference_check = REFERENCE_CHECK if not ad else ["-ad", str(int(ad) // 2), *UNBIASED]
    ref, t_ref, l_ref = runs.rtrace(scene, r_pts, r_nrm, reference, REFERENCE_NPROC)
    e0_ref, _, _ = runs.rtrace(scene, r_pts, r_nrm, AB0)
    c_idx = np.sort(np.random.default_rng(SEED + 1).choice(n_ref, size=min(N_CHECK, n_ref),
                                                           replace=False))
    chk, t_chk, _ = runs.rtrace(scene, r_pts[c_idx], r_nrm[c_idx], reference_check,
                                REFERENCE_NPROC)
    runs.timeout = timeout
    tiny = ref <= TINY_REFERENCE * np.median(ref)
    keep = ~tiny & ~r_edge
    c_keep, c_surface = keep[c_idx], r_surface[c_idx]
    results["reference"] = {
        "options": " ".join(reference), "seconds": t_ref, "load_before": l_ref,
        "mean_lux": float(ref.mean()), "mean_indirect_lux": float((ref - e0_ref).mean()),
        "min_lux": float(ref.min()), "excluded_tiny": int(tiny.sum()),
        "excluded_on_edges": int(r_edge.sum()),
        "excluded_points": [{"point": r_pts[i].tolist(), "normal": r_nrm[i].tolist(),
                             "surface": str(r_surface[i]), "reference_lux": float(ref[i]),
                             "why": "tiny" if tiny[i] else "edge"}
                            for i in np.flatnonzero(~keep)],
        "check_options": " ".join(reference_check), "check_seconds": t_chk,
        "check_points": int(len(c_idx)),
        "check_vs_reference": errors(chk, ref[c_idx], c_keep),
        "check_vs_reference_by_surface": {
            s: errors(chk, ref[c_idx], c_keep & (c_surface == s)) for s in np.unique(c_surface)},
        "indirect_fraction_by_surface": {
            s: float(((ref - e0_ref)[r_surface == s]).mean() / ref[r_surface == s].mean())
            for s in np.unique(r_surface)},
    }
    print("reference:", json.dumps({k: v for k, v in results["reference"].items()
                                    if k != "excluded_points"}), flush=True)

    def score(values: np.ndarray, which: np.ndarray) -> dict:
        at = read_through_uvs(base, which, values, s_mesh, s_uv)
        return {**errors(at, ref, keep),
                "by_surface": {s: errors(at, ref, keep & (r_surface == s))
                               for s in np.unique(r_surface)},
                "excluded_lux": at[~keep].tolist()}

    # 3c. sweeps: the cache on the whole lightmap, MC on the texels the points read (time
    # scaled per texel); both read through the UVs like ours
    everything = np.arange(len(all_pts))
    sets = {f: everything if f in WHOLE_SET else mc_set for f in FAMILIES}
    for family, sweep in FAMILIES.items():
        if getattr(args, "no_sweeps", False):
            break
        which = sets[family]
        factor = 1.0 if family in WHOLE_SET else scale_mc
        rows = []
        for opts in sweep:
            e, t, load = runs.rtrace(scene, all_pts[which], all_nrm[which], opts)
            if e is None:
                rows.append({"options": " ".join(opts), "seconds": t * factor,
                             "seconds_measured": t, "points_run": len(which),
                             "load_before": load, "killed": True})
                break
            rows.append({"options": " ".join(opts), "seconds": t * factor, "seconds_measured": t,
                         "points_run": len(which), "scaled": family not in WHOLE_SET,
                         "load_before": load, "seconds_per_point": t / len(which),
                         **score(e, which)})
            if t > args.budget:
                break
        results[family] = rows

    # 3d. timing pass (--repeats K): ours and the cheap Radiance runs interleaved
    timing = timing_pass(args, ours, variant_stage, scene,
                         {f: (all_pts[w], all_nrm[w], w) for f, w in sets.items()}, results,
                         lambda E, w: score(E, w))
    results["timing_pass"] = timing
    for family in FAMILIES:
        factor = 1.0 if family in WHOLE_SET else scale_mc
        for r in results.get(family, []):
            reps = timing.get("radiance", {}).get(r["options"])
            if reps and not r.get("killed"):
                r["seconds_first_pass"] = r["seconds"]
                r["seconds_measured"] = float(np.median([x["seconds"] for x in reps]))
                r["seconds"] = r["seconds_measured"] * factor
                r["seconds_per_point"] = r["seconds_measured"] / r["points_run"]
                r["load_before"] = float(np.median([x["load"] for x in reps]))
                r["repeats"] = len(reps)
                for k in ("mean_rel", "max_rel", "bias_rel"):
                    every = [r[k]] + [x[k] for x in reps]
                    r[f"{k}_first_pass"] = r[k]
                    r[k] = float(np.median(every))
                    r[f"{k}_range"] = [float(min(every)), float(max(every))]

    # 4. ours at the independent points (read through the UVs from the EXRs)
    rows = []
    worst = np.argsort(-np.abs(ours[("ours", "default")][0]["surface_total"][:n_ref] / ref - 1)
                       * keep)[:8]
    for (prefix, q), (data, report) in ours.items():
        tot = data["surface_total"][:n_ref]
        rows.append({
            "variant": prefix, "quality": q, "seconds": _ours_seconds(timing, prefix, q, report),
            "seconds_last_run": report["bench_process_seconds"],
            "solve_seconds_last_run": report["seconds"]["total"],
            "load_before": _ours_load(timing, prefix, q, report),
            "repeats": len(timing.get("ours", {}).get(f"{prefix} {q}", [])) or 1,
            "seconds_indirect": report["seconds"].get("indirect"),
            "peak_memory_mb": report.get("peak_memory_mb"), "rays": report.get("rays"),
            "texels": report.get("texels"), "indirect_stats": report.get("indirect"),
            "source_sha1": report.get("bench_source_sha1"),
            "mean_total_lux": float(tot[keep].mean()),
            "direct_vs_radiance_ab0": errors(data["direct"], e0, lit),
            "excluded_lux": tot[~keep].tolist(),
            "worst_points": [{"point": r_pts[i].tolist(), "normal": r_nrm[i].tolist(),
                              "surface": str(r_surface[i]), "ours_lux": float(tot[i]),
                              "reference_lux": float(ref[i])} for i in worst],
            **errors(tot, ref, keep),
            "by_surface": {s: errors(tot, ref, keep & (r_surface == s))
                           for s in np.unique(r_surface)}})
    results["ours"] = rows
    results["goal"] = goal_table(results)
    results["load_average_at_end"] = os.getloadavg()
    results["bench_seconds"] = time.perf_counter() - t_start

    stem = "results_lightmap" + ("" if stage.stem == "slater_room" else f"_{stage.stem}")
    with atomic_path(HERE / f"{stem}.json") as tmp:
        tmp.write_text(json.dumps(results, indent=1))
    plot(results, HERE / f"pareto_{stem[8:]}.png")
    write_markdown(results, HERE / f"{stem}.md")
    print(f"wrote {HERE / (stem + '.md')} ({results['bench_seconds']:.0f} s)")


def same_texels(a: dict, b: dict) -> bool:
    """Whether two texel dumps hold the same texels (mesh, row, col, position to 1 nm)."""
    return (len(a["position"]) == len(b["position"]) and np.array_equal(a["mesh"], b["mesh"])
            and np.array_equal(a["row"], b["row"]) and np.array_equal(a["col"], b["col"])
            and np.allclose(a["position"], b["position"], rtol=0, atol=1e-9))


def _ours_load(timing: dict, prefix: str, q: str, report: dict):
    reps = timing.get("ours", {}).get(f"{prefix} {q}")
    return float(np.median([x["load"] for x in reps])) if reps else report.get("bench_load_before")


def _ours_seconds(timing: dict, prefix: str, q: str, report: dict) -> float:
    reps = timing.get("ours", {}).get(f"{prefix} {q}")
    return (float(np.median([x["seconds"] for x in reps])) if reps
            else report["bench_process_seconds"])


def timing_pass(args, ours: dict, variant_stage: dict, scene, sets: dict, results,
                score) -> dict:
    """``--repeats K``: K rounds of (every solve of ours, every finished Radiance sweep run that
    took <= ``--retime-below`` s), each timed with the load average before it. Radiance samples
    with fresh random numbers in every run (``-u+``, its default), so each repeat is also scored
    (``score(E, at) -> errors``, ``at`` the reference points' indices in the run's point set;
    ``sets[family] = (points, normals, at)``); ours are checked against the previous round
    (``identical_to_previous``). The pass is saved in ``out/lightmap/<stage>/timing.json`` and reused
    (for the same points) when not asked again."""
    path = OUT / "timing.json"
    key = points_hash(*next(iter(sets.values()))[:2])
    k_rounds = int(getattr(args, "repeats", 0) or 0)
    if not k_rounds:
        if path.exists():
            saved = json.loads(path.read_text())
            if saved.get("points_hash") == key:
                return saved
        return {}
    limit = float(getattr(args, "retime_below", 150.0))
    cheap = [(f, r["options"]) for f in FAMILIES for r in results[f]
             if not r.get("killed") and r["seconds_measured"] <= limit]
    out: dict = {"points_hash": key, "rounds": k_rounds, "retime_below_s": limit,
                 "ours": {}, "radiance": {}}
    for k in range(k_rounds):
        for prefix, q in list(ours):
            load = os.getloadavg()[0]
            run_ours(variant_stage[prefix], prefix, q)
            data, report = read_ours(prefix, q)
            if not same_texels(data, ours[(prefix, q)][0]):
                raise SystemExit(f"{prefix} {q}: the re-run's texels differ from the first run's")
            same = bool(np.array_equal(data["total"], ours[(prefix, q)][0]["total"]))
            ours[(prefix, q)] = (data, report)
            out["ours"].setdefault(f"{prefix} {q}", []).append(
                {"seconds": report["bench_process_seconds"], "load": load,
                 "identical_to_previous": same})
        for family, opts in cheap:
            pts, nrm, at = sets[family]
            load = os.getloadavg()[0]
            print(f"  rtrace {opts} on {len(pts)} points (timing round {k + 1}/{k_rounds}) ...",
                  flush=True)
            rgb, wall = rtrace_irradiance(scene, pts, nrm, opts.split())
            err = score(to_lux(rgb), at)
            out["radiance"].setdefault(opts, []).append(
                {"seconds": wall, "load": load, "mean_rel": err["mean_rel"],
                 "max_rel": err["max_rel"], "bias_rel": err["bias_rel"]})
            print(f"    {wall:.1f} s (load {load:.1f})", flush=True)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(out, indent=1))
    return out


#: the family whose cost between measured rows follows error^-2 (issue 11 section 4)
MC_FAMILY = "radiance pure MC -lw 0.5/ad"


def mc_between_rows(rows: list[dict], target: float) -> dict | None:
    """Pure Monte Carlo at mean error ``target`` between its measured ``rows``: its error falls
    as 1/sqrt(samples), so its cost is ``seconds_r (e_r / target)^2`` from a measured row
    ``r``; the cheapest such estimate over the rows, for a target within the measured errors
    (None outside them: no extrapolation)."""
    ok = [r for r in rows if "mean_rel" in r and not r.get("killed")]
    if not ok or not (min(r["mean_rel"] for r in ok) <= target <= max(r["mean_rel"] for r in ok)):
        return None
    best = min(ok, key=lambda r: r["seconds"] * (r["mean_rel"] / target) ** 2)
    return {"family": MC_FAMILY, "options": f"{best['options']} scaled to {target:.3%} "
            f"(error^-2)", "seconds": best["seconds"] * (best["mean_rel"] / target) ** 2,
            "mean_rel": target, "between_rows": True}


def goal_table(results: dict) -> list[dict]:
    """Per target mean error: the fastest Radiance run reaching it (a measured run, or pure
    Monte Carlo between its measured rows, :func:`mc_between_rows`), our fastest (like-for-like
    bilinear variant), and the speed-up."""
    rad = [r | {"family": f} for f in FAMILIES for r in results.get(f, []) if "mean_rel" in r]
    ours = [r for r in results.get("ours", []) if r["variant"] == "ours_bilinear"]
    out = []
    best_rad = min(rad, key=lambda r: r["mean_rel"]) if rad else None
    targets = list(GOAL_ERRORS) + sorted({r["mean_rel"] for r in ours}, reverse=True)
    for target in targets:
        mc = mc_between_rows(results.get(MC_FAMILY, []), target)
        r_ok = [r for r in rad if r["mean_rel"] <= target] + ([mc] if mc else [])
        o_ok = [r for r in ours if r["mean_rel"] <= target]
        best_r = min(r_ok, key=lambda r: r["seconds"]) if r_ok else None
        best_o = min(o_ok, key=lambda r: r["seconds"]) if o_ok else None
        row = {"target_mean_rel": target, "goal_range": target in GOAL_ERRORS,
               "radiance_most_accurate": None if best_rad is None else
               {"family": best_rad["family"], "options": best_rad["options"],
                "seconds": best_rad["seconds"], "mean_rel": best_rad["mean_rel"]},
               "radiance": None if best_r is None else
               {"family": best_r["family"], "options": best_r["options"],
                "seconds": best_r["seconds"], "mean_rel": best_r["mean_rel"]},
               "ours": None if best_o is None else
               {"quality": best_o["quality"], "seconds": best_o["seconds"],
                "mean_rel": best_o["mean_rel"]}}
        if best_r and best_o:
            row["speedup"] = best_r["seconds"] / best_o["seconds"]
            row["met"] = row["speedup"] >= GOAL_SPEEDUP
        else:
            row["speedup"], row["met"] = None, False
        out.append(row)
    return out


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 5))
    styles = {"radiance ambient cache": ("s-", "tab:blue"),
              "radiance pure MC -lw 0.5/ad": ("^-", "tab:olive")}
    for family, (marker, colour) in styles.items():
        rows = [r for r in results.get(family, []) if "mean_rel" in r]
        for r in results.get(family, []):
            if r.get("killed"):
                ax.axvline(r["seconds"], color=colour, lw=0.8, ls="--")
                ax.annotate(f"{r['options']}: killed at {r['seconds']:.0f} s",
                            (r["seconds"], 0.98), xycoords=("data", "axes fraction"),
                            rotation=90, fontsize=6, color=colour, ha="right", va="top")
        if rows:
            t = [r["seconds"] for r in rows]
            ax.plot(t, [100 * r["mean_rel"] for r in rows], marker, color=colour,
                    label=f"{family}, the lightmap (mean)")
            ax.plot(t, [100 * r["max_rel"] for r in rows], marker, color=colour, alpha=0.35,
                    label=f"{family} (max)")
    for prefix, colour in (("ours_bilinear", "tab:purple"), ("ours", "tab:red")):
        ours = [r for r in results.get("ours", []) if r["variant"] == prefix]
        if not ours:
            continue
        label = "usdgonio solve, all texels" + (" (bilinear)" if prefix == "ours_bilinear"
                                                else " (kernel)")
        t = [r["seconds"] for r in ours]
        ax.plot(t, [100 * r["mean_rel"] for r in ours], "D-", color=colour, label=f"{label} mean")
        ax.plot(t, [100 * r["max_rel"] for r in ours], "D-", color=colour, alpha=0.35,
                label=f"{label} max")
        for r in ours:
            ax.annotate(r["quality"], (r["seconds"], 100 * r["mean_rel"]), fontsize=8,
                        xytext=(4, 4), textcoords="offset points")
    for g in GOAL_ERRORS:
        ax.axhline(100 * g, color="grey", lw=0.5, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time [s] (shared 2-core machine; Radiance -n 1)")
    ax.set_ylabel("relative error of E_total vs reference [%]")
    ax.set_title(f"{results['stage']}, lightmap workload: the same {results['texels_total']}-texel "
                 f"lightmap on both sides (MC scaled per texel)\nerrors read through the UVs at "
                 f"{results['reference_points']} independent surface points against rtrace "
                 f"{results['reference']['options']}", fontsize=8)
    lo, hi = ax.get_xlim()
    ax.set_xlim(lo, hi * 1.5)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def _range(r: dict) -> str:
    lo_hi = r.get("mean_rel_range")
    return "" if not lo_hi else f" ({100 * lo_hi[0]:.2f}-{100 * lo_hi[1]:.2f})"


def _load(r: dict) -> str:
    if r.get("load_before") is None:
        return "?"
    return f"{r['load_before']:.1f}" + (f" x{r['repeats']}" if r.get("repeats", 1) > 1 else "")


def _timing_note(results: dict) -> str:
    t = results.get("timing_pass") or {}
    if not t.get("rounds"):
        return ("All times from one pass (Radiance first, ours later: the load column says "
                "what each saw).")
    return (f"Our solves and every Radiance run that took <= {t['retime_below_s']:g} s were "
            f"re-run in {t['rounds']} interleaved rounds (same machine load for both sides); "
            "their medians are shown (`xN` in the load column); the slower Radiance runs are "
            "from the single first pass. Radiance draws fresh random numbers in every run "
            "(`-u+`, its default), so a re-run Radiance setting's errors are the median over "
            "its runs, with their range in brackets (by-surface figures: first pass).")


def _pct(x: float) -> str:
    return f"{100 * x:.2f} %"


def write_markdown(results: dict, path: Path) -> None:
    ref = results["reference"]
    d = results["direct_validation"]
    m = results["reference_points"]
    ex = ref["excluded_points"]
    lines = [
        f"# bench/solve: {results['stage']}, lightmap workload", "",
        "Generated by `python bench/solve/run.py --workload lightmap --stage "
        f"{results['stage']}`; see the `.json` beside this file and `lightmap.py`. Wall times "
        "on a shared 2-core machine "
        f"(load average at start {results['load_average_at_start'][0]:.1f}, at the end "
        f"{results['load_average_at_end'][0]:.1f}); rtrace runs one process (`-n 1`), scene "
        "load included.", "",
        f"**The same lightmap on both sides.** {results['texel_size_m'] * 100:g} cm texels on "
        f"every surface: {results['texels_total']} valued texels "
        f"({results['texels_centre_on_surface']} with their centre on the surface, the rest the "
        "one-texel ring that bilinear lookups inside a chart read). Ours = the whole `usdgonio "
        "solve --bounces 1` process (start-up, read, bake, radiosity, final gather, EXR write). "
        "Radiance computes the same texels at the same points (each texel's centre clipped onto "
        "its triangle, where our bake starts its shadow rays) and its values become a lightmap "
        "exactly as ours do (same gutter fill): the ambient cache on every texel (its cache "
        f"shares work between points); pure Monte Carlo on the {results['mc_texels']} texels "
        "the error points' lookups read, its time scaled by "
        f"{results['texels_total'] / results['mc_texels']:.1f} (same cost per texel), marked "
        "*scaled*. Light model, the same on both sides: "
        + (", ".join(f"`{k}` an area source ({a['shape']}) for {a['texels']} texels in ours, "
                     f"`ies2rad`'s `light` polygons in Radiance"
                     for k, a in results["area_lights"].items())
           if results.get("area_lights") else "point sources (Radiance: `ies2rad`'s 0.5 mm "
           "sphere)") + ". " + _timing_note(results),
        "",
        f"**Errors** at {m} **independent** points drawn uniformly by area on every surface "
        f"(seed {results['seed'] + 7}; "
        + ", ".join(f"{v} {k}" for k, v in results["reference_points_per_surface"].items())
        + "), every lightmap read there through the mesh's UVs, bilinearly, the way a DCC reads "
        "it, against Radiance's converged reference computed at the point itself. Excluded (for "
        f"every method): {ref['excluded_tiny']} points whose reference is ~0 (< "
        f"{TINY_REFERENCE:g} x median: inside a contact, e.g. under a desk leg) and "
        f"{ref['excluded_on_edges']} within {EDGE_DISTANCE * 1e3:g} mm of a surface of another "
        "orientation"
        + ("" if not ex else " (" + "; ".join(
            f"{e['surface']} ({', '.join(f'{v:.3f}' for v in e['point'])}) ref "
            f"{e['reference_lux']:.2f} lux, "
            + ", ".join(f"{r['variant']} {r['quality']} {r['excluded_lux'][i]:.2f}"
                        for r in results.get("ours", []) if r["quality"] == "default")
            for i, e in enumerate(ex)) + ")") + ".", "",
        "## Direct light at every texel (`rtrace -I -ab 0 -dt 0 -ds 0.02`)", "",
        "| variant | mean E_direct [lux] | lit texels | mean rel | max rel | bias |",
        "|---|---|---|---|---|---|",
        f"| Radiance ies2rad + source.cal | {d['radiance_ab0_mean']:.2f} | | | | |"]
    for name, r in d.items():
        if not isinstance(r, dict):
            continue
        lines.append(f"| {name} | {r['mean']:.2f} | {r['lit_texels']} | "
                     f"{_pct(r['mean_rel'])} | {_pct(r['max_rel'])} | {100 * r['bias_rel']:+.3f} % |")
    c = ref["check_vs_reference"]
    lines += ["", "## Reference", "",
              f"`rtrace -I {ref['options']}` at the {m} points: mean E_total {ref['mean_lux']:.2f} "
              f"lux (indirect {ref['mean_indirect_lux']:.2f} lux = reference minus `-ab 0`), "
              f"{ref['seconds']:.0f} s. Convergence: `{ref['check_options']}` on a random "
              f"{ref['check_points']} of them ({ref['check_seconds']:.0f} s) differs from it by "
              f"{_pct(c['mean_rel'])} mean, "
              f"{_pct(c['max_rel'])} max, {100 * c['bias_rel']:+.3f} % in the mean; by surface "
              + ", ".join(f"{s} {_pct(v['mean_rel'])} / {_pct(v['max_rel'])}"
                          for s, v in ref["check_vs_reference_by_surface"].items())
              + ". Indirect share of E_total: "
              + ", ".join(f"{s} {100 * v:.0f} %" for s, v in ref["indirect_fraction_by_surface"].items())
              + ".", "",
              "## Speed against error", "",
              "| method | settings | lightmap wall [s] | load avg | mean rel | max rel | bias | "
              "points run | measured [s] |", "|---|---|---|---|---|---|---|---|---|"]
    for family in FAMILIES:
        for r in results.get(family, []):
            if r.get("killed"):
                lines.append(f"| {family} | `{r['options']}` | > {r['seconds']:.0f} (killed, "
                             f"not finished) | {r['load_before']:.1f} | | | | "
                             f"{r['points_run']} | |")
                continue
            lines.append(f"| {family} | `{r['options']}` | {r['seconds']:.1f}"
                         + (" *scaled*" if r.get("scaled") else "") + f" | "
                         f"{_load(r)} | {_pct(r['mean_rel'])}{_range(r)} | {_pct(r['max_rel'])} | "
                         f"{100 * r['bias_rel']:+.2f} % | {r['points_run']} | "
                         f"{r['seconds_measured']:.1f} |")
    for r in results.get("ours", []):
        lines.append(f"| usdgonio solve, {VARIANTS[r['variant']]} | `--quality {r['quality']} "
                     f"--bounces 1 --texel-size {results['texel_size_m']:g}` | {r['seconds']:.1f} | "
                     f"{_load(r)} | {_pct(r['mean_rel'])} | {_pct(r['max_rel'])} | {100 * r['bias_rel']:+.2f} % "
                     f"| (all {results['texels_total']} texels) | |")
    lines += ["", "### By surface (mean rel / max rel / mean signed rel of E_total)", "",
              "| method | " + " | ".join(sorted(results["reference_points_per_surface"])) + " |",
              "|---|" + "---|" * len(results["reference_points_per_surface"])]
    surfaces = sorted(results["reference_points_per_surface"])

    def cell(b):
        return f"{_pct(b['mean_rel'])} / {_pct(b['max_rel'])} / {100 * b['mean_signed_rel']:+.2f} %"
    for family in FAMILIES:
        for r in results.get(family, []):
            if r.get("killed"):
                continue
            lines.append(f"| `{r['options']}` | " + " | ".join(cell(r["by_surface"][s])
                                                              for s in surfaces) + " |")
    for r in results.get("ours", []):
        lines.append(f"| {r['variant']} {r['quality']} | " + " | ".join(
            cell(r["by_surface"][s]) for s in surfaces) + " |")
    lines += ["", "### usdgonio solve in detail", "",
              "| variant | quality | process [s], last run | solve [s] | indirect [s] | peak MB "
              "| rays | E_direct at the texels vs `-ab 0` (mean / max) | worst points (ours / "
              "reference lux) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in results.get("ours", []):
        dd = r["direct_vs_radiance_ab0"]
        wp = "; ".join(f"{w['surface']} ({', '.join(f'{v:.2f}' for v in w['point'])}) "
                       f"{w['ours_lux']:.1f} / {w['reference_lux']:.1f}"
                       for w in r["worst_points"][:4])
        lines.append(f"| {r['variant']} | {r['quality']} | {r['seconds_last_run']:.1f} | "
                     f"{r['solve_seconds_last_run']:.1f} | {r['seconds_indirect']:.1f} | "
                     f"{r['peak_memory_mb']:.0f} | {r['rays']} | "
                     f"{_pct(dd['mean_rel'])} / {_pct(dd['max_rel'])} | {wp} |")
    lines += ["", f"## Goal: at equal mean error, >= {GOAL_SPEEDUP:g}x faster than Radiance's "
              "fastest setting on the same lightmap",
              "", "| mean error target | fastest Radiance reaching it | ours (bilinear) | speed-up |",
              "|---|---|---|---|"]
    for g in results["goal"]:
        rr, oo, ma = g["radiance"], g["ours"], g["radiance_most_accurate"]
        label = _pct(g["target_mean_rel"]) + ("" if g["goal_range"] else " (ours' own error)")
        lines.append(
            f"| {label} | "
            + (f"`{rr['options']}` {rr['seconds']:.1f} s ({_pct(rr['mean_rel'])})" if rr
               else "none in the sweep" + (f" (most accurate: `{ma['options']}` "
                                           f"{ma['seconds']:.1f} s, {_pct(ma['mean_rel'])})"
                                           if ma else "")) + " | "
            + (f"{oo['quality']} {oo['seconds']:.1f} s ({_pct(oo['mean_rel'])})" if oo
               else "not reached") + " | "
            + (f"{g['speedup']:.2f}x {'(met)' if g['met'] else '(not met)'}"
               if g["speedup"] is not None else "-") + " |")
    verdict = path.with_name(path.name.replace("results_", "verdict_"))
    lines += ["", f"![error against time](pareto_{path.stem[8:]}.png)", "", "## Verdict", "",
              verdict.read_text().strip() if verdict.exists()
              else "(no verdict written yet: `bench/solve/verdict_lightmap.md`)", ""]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines))


def rewrite(stage_stem: str) -> None:
    """Recompute the goal table of a finished run's ``results_lightmap[_<stage>].json`` and
    rewrite it, its ``.md`` and its plot (``python lightmap.py report [stage]``)."""
    stem = "results_lightmap" + ("" if stage_stem == "slater_room" else f"_{stage_stem}")
    results = json.loads((HERE / f"{stem}.json").read_text())
    results["goal"] = goal_table(results)
    with atomic_path(HERE / f"{stem}.json") as tmp:
        tmp.write_text(json.dumps(results, indent=1))
    plot(results, HERE / f"pareto_{stem[8:]}.png")
    write_markdown(results, HERE / f"{stem}.md")


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] == "ours":
        ours_worker(Path(sys.argv[2]), Path(sys.argv[3]), sys.argv[4], float(sys.argv[5]))
    elif len(sys.argv) in (2, 3) and sys.argv[1] == "report":
        rewrite(sys.argv[2] if len(sys.argv) == 3 else "slater_room")
    else:
        raise SystemExit("run the lightmap workload with: python bench/solve/run.py "
                         "--workload lightmap (lightmap.py ours ... is its worker)")
