"""Speed against error on the Slater-like room, sensor workload (issue 5 §3, first part).

    python bench/solve/run.py [--stage stages/slater_room.usda] [--run-ours] [--fresh]
    python bench/solve/run.py --workload lightmap [--run-ours] [--fresh]   # see lightmap.py

At the 169 sensors of the stage's ``GonioSensorGrid`` (0.75 m, facing +Z):

1. Exports the stage to Radiance (:mod:`radiance_scene`) and validates the export on direct
   light: ``rtrace -I -ab 0`` against the project's unshadowed direct illuminance (the room is
   empty, so unshadowed = shadowed) with the stage's own model (``kernel``) and with
   ``bilinear`` (what ``ies2rad`` / ``source.cal`` interpolate).
2. A converged Radiance reference: pure Monte Carlo ``-ab 8 -aa 0 -lw 1e-5 -dt 0`` at
   ``-ad 2048`` and ``-ad 4096``; the 4096 run is the reference, the change between the two
   states its convergence.
3. Radiance sweeps: ambient cache (``-ab 2 -ad 512 -aa 0.2`` and up), pure Monte Carlo
   (``-ab 8 -ad 64 -aa 0`` and up, default ``-lw 1e-4``) and pure Monte Carlo with
   ``-lw 0.5/ad`` (about one ray per path below the first bounce), each timed (wall time of the rtrace process,
   one process ``-n 1``, scene load included). A family stops once a run exceeds ``--budget``
   seconds.
4. Ours: ``usdgonio solve --bounces 1 --quality draft|default|high`` on the stage as authored
   (``gonio:model = kernel``) and on ``out/<stage>.bilinear.usda``, a layer sublayering it that
   sets ``gonio:model = bilinear`` so that both programs see the same luminaire (wall time =
   ``seconds.total`` of ``--report``; with ``--run-ours`` they are (re)run, else the files in
   ``out/`` from an earlier run are read).

Errors are relative errors of E_total per sensor against the reference: mean of |e| and max |e|.
Writes ``results.json``, ``results.md`` and ``pareto.png`` next to this file. Radiance runs are
cached in ``out/radiance_runs.json`` by option string (``--fresh`` ignores the cache).
The machine is shared: wall times carry the load of other processes (the load average is
recorded).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

from common import (OUT, REFERENCE, REFERENCE_CHECK, bilinear_variant, errors,  # noqa: E402
                    RunCache, installed_env, sensors_of, usdgonio_command, write_sensors_csv)
from radiance_scene import RadianceScene, export_stage  # noqa: E402

CACHE_SWEEP = [
    ["-ab", "2", "-ad", "512", "-as", "256", "-aa", "0.2", "-ar", "256"],
    ["-ab", "3", "-ad", "1024", "-as", "512", "-aa", "0.15", "-ar", "512"],
    ["-ab", "4", "-ad", "2048", "-as", "1024", "-aa", "0.1", "-ar", "512"],
    ["-ab", "5", "-ad", "4096", "-as", "2048", "-aa", "0.07", "-ar", "1024"],
    ["-ab", "6", "-ad", "4096", "-as", "2048", "-aa", "0.05", "-ar", "1024"],
]
MC_SWEEP = [["-ab", "8", "-ad", str(n), "-aa", "0"] for n in (64, 128, 256, 512, 1024, 2048)]
#: pure MC with the weight limit tied to the divisions (-lw 0.5/ad): below the first bounce
#: Radiance then follows about one ray per path (path tracing) instead of branching
MC_LW_SWEEP = [["-ab", "8", "-ad", str(n), "-aa", "0", "-lw", f"{0.5 / n:.3g}"]
               for n in (64, 256, 1024, 4096)]
QUALITIES = ("draft", "default", "high")
FAMILIES = ("radiance ambient cache", "radiance pure MC", "radiance pure MC -lw 0.5/ad")


#: name prefix of the output files -> (label, stage chooser)
VARIANTS = {"ours": "stage as authored (gonio:model kernel)",
            "ours_bilinear": "gonio:model overridden to bilinear (as Radiance)"}


def run_ours(stage: Path, prefix: str, quality: str, sensors_csv: Path) -> None:
    cmd = [*usdgonio_command(), "solve", str(stage), "-o", str(OUT / f"{prefix}_{quality}.usda"),
           "--bounces", "1", "--quality", quality, "--sensors", str(sensors_csv),
           "--sensors-out", str(OUT / f"{prefix}_{quality}.csv"),
           "--report", str(OUT / f"{prefix}_{quality}.json"), "-q"]
    print("  " + " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, env=installed_env())


def read_ours(prefix: str, quality: str):
    csv, rep = OUT / f"{prefix}_{quality}.csv", OUT / f"{prefix}_{quality}.json"
    if not (csv.exists() and rep.exists()):
        return None
    data = np.genfromtxt(csv, delimiter=",", names=True)
    report = json.loads(rep.read_text())
    return data, report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stage", default=str(ROOT / "stages" / "slater_room.usda"))
    ap.add_argument("--run-ours", action="store_true")
    ap.add_argument("--fresh", action="store_true")
    ap.add_argument("--budget", type=float, default=None,
                    help="stop a Radiance sweep family after a run longer than this [s] "
                         "(default 100 for sensors, 600 for lightmap)")
    ap.add_argument("--workload", choices=("sensor", "lightmap"), default="sensor",
                    help="sensor: the stage's 169-sensor grid (default); lightmap: texel points "
                         "covering every surface (lightmap.py)")
    ap.add_argument("--timeout", type=float, default=900.0,
                    help="lightmap workload: kill a Radiance sweep run after this many seconds "
                         "(recorded as not finished)")
    ap.add_argument("--points", type=int, default=None,
                    help="lightmap workload: number of texel points (default lightmap.N_POINTS)")
    ap.add_argument("--reference-points", type=int, default=None,
                    help="lightmap workload: points of the converged reference "
                         "(default lightmap.N_REFERENCE)")
    ap.add_argument("--reference-ad", type=int, default=None,
                    help="lightmap workload: -ad of the reference (default lightmap.REFERENCE's "
                         "8192; its check runs at half)")
    ap.add_argument("--repeats", type=int, default=0,
                    help="lightmap workload: timing pass of K rounds interleaving our solves "
                         "and the cheap Radiance runs (same load; medians reported)")
    ap.add_argument("--no-sweeps", action="store_true",
                    help="lightmap workload: accuracy only (ours against the reference), no "
                         "Radiance sweep")
    ap.add_argument("--retime-below", type=float, default=150.0,
                    help="lightmap workload: Radiance runs re-timed by --repeats are those that "
                         "took at most this many seconds [s]")
    args = ap.parse_args()
    if args.workload == "lightmap":
        import lightmap

        if args.budget is None:
            args.budget = 600.0
        lightmap.main(args)
        return
    if args.budget is None:
        args.budget = 100.0
    stage = Path(args.stage).resolve()
    OUT.mkdir(exist_ok=True)

    pts, nrm = sensors_of(stage)
    sensors_csv = OUT / "sensors.csv"
    write_sensors_csv(sensors_csv, stage, pts, nrm)
    scene: RadianceScene = export_stage(stage, OUT / "radiance")
    cache = RunCache(OUT / "radiance_runs.json", args.fresh)
    results: dict = {"stage": str(stage.relative_to(ROOT)), "sensors": len(pts),
                     "radiance_polygons": scene.n_polygons, "lights": len(scene.lights)}

    # 1. direct-light validation of the export
    import usdgonio  # noqa: F401
    from usdgonio.usd import open_stage, read_lights

    e_rad0, t0 = cache.rtrace(scene, pts, nrm, ["-ab", "0", "-dt", "0"])
    direct = {"radiance_ab0_mean": float(e_rad0.mean()), "radiance_ab0_seconds": t0}
    for model in (None, "bilinear"):
        lights = read_lights(open_stage(stage), model=model)
        e = sum(light.illuminance(pts, nrm) for light in lights)
        direct[model or "stage model (kernel)"] = {"mean": float(e.mean()),
                                                   **errors(e, e_rad0)}
    results["direct_validation"] = direct
    print("direct:", json.dumps(direct), flush=True)

    # 2. reference and its convergence
    ref, t_ref = cache.rtrace(scene, pts, nrm, REFERENCE)
    chk, t_chk = cache.rtrace(scene, pts, nrm, REFERENCE_CHECK)
    results["reference"] = {"options": " ".join(REFERENCE), "seconds": t_ref,
                            "mean_lux": float(ref.mean()),
                            "mean_indirect_lux": float((ref - e_rad0).mean()),
                            "check_options": " ".join(REFERENCE_CHECK), "check_seconds": t_chk,
                            "check_vs_reference": errors(chk, ref)}
    print("reference:", json.dumps(results["reference"]), flush=True)

    # 3. sweeps
    for family, sweep in zip(FAMILIES, (CACHE_SWEEP, MC_SWEEP, MC_LW_SWEEP)):
        rows = []
        for opts in sweep:
            e, t = cache.rtrace(scene, pts, nrm, opts)
            rows.append({"options": " ".join(opts), "seconds": t, **errors(e, ref)})
            if t > args.budget:
                break
        results[family] = rows

    # 4. ours
    rows = []
    variant_stage = {"ours": stage, "ours_bilinear": bilinear_variant(stage)}
    for prefix, q in ((p, q) for p in VARIANTS for q in QUALITIES):
        if args.run_ours:
            run_ours(variant_stage[prefix], prefix, q, sensors_csv)
        got = read_ours(prefix, q)
        if got is None:
            continue
        data, report = got
        e = np.asarray(data["E_total"], float)
        rows.append({"variant": prefix, "quality": q, "seconds": report["seconds"]["total"],
                     "seconds_indirect": report["seconds"].get("indirect"),
                     "peak_memory_mb": report.get("peak_memory_mb"),
                     "rays": report.get("rays"), "texels": report.get("texels"),
                     "mean_direct_lux": float(np.mean(data["E_direct"])),
                     "mean_indirect_lux": float(np.mean(data["E_indirect"])),
                     "direct_vs_radiance_ab0": errors(np.asarray(data["E_direct"]), e_rad0),
                     "indirect_vs_reference_indirect":
                         errors(np.asarray(data["E_indirect"]), ref - e_rad0),
                     **errors(e, ref)})
    results["ours"] = rows
    results["load_average_at_end"] = os.getloadavg()

    (HERE / "results.json").write_text(json.dumps(results, indent=1))
    plot(results, HERE / "pareto.png")
    write_markdown(results, HERE / "results.md")
    print(f"wrote {HERE / 'results.md'}, {HERE / 'pareto.png'}")


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 5))
    styles = {"radiance ambient cache": ("s-", "tab:blue"), "radiance pure MC": ("o-", "tab:green"),
              "radiance pure MC -lw 0.5/ad": ("^-", "tab:olive")}
    for family, (marker, colour) in styles.items():
        rows = results.get(family, [])
        if rows:
            ax.plot([r["seconds"] for r in rows], [100 * r["mean_rel"] for r in rows], marker,
                    color=colour, label=f"{family} (mean)")
            ax.plot([r["seconds"] for r in rows], [100 * r["max_rel"] for r in rows], marker,
                    color=colour, alpha=0.35, label=f"{family} (max)")
    for prefix, colour in (("ours", "tab:red"), ("ours_bilinear", "tab:purple")):
        ours = [r for r in results.get("ours", []) if r["variant"] == prefix]
        if not ours:
            continue
        label = "usdgonio solve" + (" (bilinear)" if prefix == "ours_bilinear" else " (kernel)")
        ax.plot([r["seconds"] for r in ours], [100 * r["mean_rel"] for r in ours], "D-",
                color=colour, label=f"{label} mean")
        ax.plot([r["seconds"] for r in ours], [100 * r["max_rel"] for r in ours], "D-",
                color=colour, alpha=0.35, label=f"{label} max")
        for r in ours:
            ax.annotate(r["quality"], (r["seconds"], 100 * r["mean_rel"]), fontsize=8,
                        xytext=(4, 4), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time [s] (shared 2-core machine)")
    ax.set_ylabel("relative error of E_total vs reference [%]")
    ax.set_title(f"{results['stage']}: {results['sensors']} sensors, "
                 f"reference rtrace {results['reference']['options']}", fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _pct(x: float) -> str:
    return f"{100 * x:.2f} %"


def write_markdown(results: dict, path: Path) -> None:
    ref = results["reference"]
    d = results["direct_validation"]
    lines = [f"# bench/solve: {results['stage']}, sensor workload ({results['sensors']} sensors)",
             "", "Generated by `python bench/solve/run.py`; see `results.json`. Errors are "
             "relative errors of E_total per sensor against the reference (mean |e|, max |e|).",
             "Wall times on a shared 2-core machine (load average at the end: "
             f"{results['load_average_at_end'][0]:.1f}); rtrace runs one process (`-n 1`), "
             "scene load included.", "",
             "## Direct light: the Radiance export against the project (`rtrace -I -ab 0 -dt 0`)",
             "", "| model | mean E_direct [lux] | mean rel | max rel | bias |",
             "|---|---|---|---|---|",
             f"| Radiance ies2rad + source.cal | {d['radiance_ab0_mean']:.2f} | - | - | - |"]
    for name in ("stage model (kernel)", "bilinear"):
        r = d[name]
        lines.append(f"| usdgonio {name} | {r['mean']:.2f} | {_pct(r['mean_rel'])} | "
                     f"{_pct(r['max_rel'])} | {100 * r['bias_rel']:+.2f} % |")
    lines += ["", "## Reference", "",
              f"`rtrace -I {ref['options']}`: mean E_total {ref['mean_lux']:.2f} lux "
              f"(indirect {ref['mean_indirect_lux']:.2f} lux = reference minus `-ab 0`), "
              f"{ref['seconds']:.0f} s. Convergence: `{ref['check_options']}` differs from it by "
              f"{_pct(ref['check_vs_reference']['mean_rel'])} mean, "
              f"{_pct(ref['check_vs_reference']['max_rel'])} max, "
              f"{100 * ref['check_vs_reference']['bias_rel']:+.3f} % in the mean.", "",
              "## Speed against error", "", "| method | settings | wall [s] | mean rel | max rel |",
              "|---|---|---|---|---|"]
    for family in FAMILIES:
        for r in results.get(family, []):
            lines.append(f"| {family} | `{r['options']}` | {r['seconds']:.1f} | "
                         f"{_pct(r['mean_rel'])} | {_pct(r['max_rel'])} |")
    for r in results.get("ours", []):
        lines.append(f"| usdgonio solve, {VARIANTS[r['variant']]} | "
                     f"`--quality {r['quality']} --bounces 1` | "
                     f"{r['seconds']:.1f} | {_pct(r['mean_rel'])} | {_pct(r['max_rel'])} |")
    if results.get("ours"):
        lines += ["", "### usdgonio solve in detail", "",
                  "| variant | quality | total [s] | indirect [s] | peak MB | rays | mean E_dir | "
                  "mean E_ind | E_dir vs ab0 (mean/max) | E_ind vs ref indirect (mean/max, bias) |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in results["ours"]:
            dd, ii = r["direct_vs_radiance_ab0"], r["indirect_vs_reference_indirect"]
            lines.append(f"| {r['variant']} | {r['quality']} | {r['seconds']:.1f} | {r['seconds_indirect']:.1f} | "
                         f"{r['peak_memory_mb']:.0f} | {r['rays']} | {r['mean_direct_lux']:.2f} | "
                         f"{r['mean_indirect_lux']:.2f} | {_pct(dd['mean_rel'])} / "
                         f"{_pct(dd['max_rel'])} | {_pct(ii['mean_rel'])} / {_pct(ii['max_rel'])},"
                         f" {100 * ii['bias_rel']:+.1f} % |")
    verdict = HERE / "verdict.md"
    lines += ["", "![error against time](pareto.png)", "", "## Verdict", "",
              verdict.read_text().strip() if verdict.exists()
              else "(no verdict written yet: `bench/solve/verdict.md`)", ""]
    path.write_text("\n".join(lines))


if __name__ == "__main__":
    main()
