"""Sensor workload, measured in one run: ``usdgonio solve --no-lightmaps`` against Radiance.

    python bench/solve/sensor_sweep.py [--repeats 3]

The 169 sensors of ``stages/slater_room.usda``'s grid. Ours: the whole ``usdgonio solve``
process (start-up, read, direct, the importance-driven radiosity solve, final gather, write),
sensors only (``--no-lightmaps``), at a sweep of ``--error-target`` (there: the mean relative
error of the sensors' total illuminance), on the stage as authored
(``kernel`` model) and on its ``bilinear`` variant (the same luminaire interpolation as Radiance's
``ies2rad`` / ``source.cal``). Radiance: ``rtrace -I`` pure Monte Carlo with ``-lw 0.5/ad`` at
a sweep of ``-ad`` (the fastest family in ``results.md``), the same points, ``-n 1``. Both are
timed here, alternately, so they share the machine's load; medians over ``--repeats`` of the wall
time and of the CPU time (user + system of the child process: less sensitive to the load), after
one untimed warm-up solve of each variant; ours run from cached bytecode, as an installed package
(:func:`common.installed_env`), as the console script pip installs beside the interpreter (not a
version manager's shim: :func:`common.usdgonio_command`), and with the luminaire tabulation cache
warm. Errors:
mean and max relative |E_total - ref| / ref per sensor against the converged reference of
``run.py`` (``-ab 8 -ad 4096 -aa 0 -lw 1e-5 -dt 0``, cached in ``out/radiance_runs.json``; run
here when that cache lacks it).

Writes ``results_sensors.{md,json}`` and ``pareto_sensors.png`` next to this file.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

from radiance_scene import export_stage, rtrace_irradiance, to_lux  # noqa: E402
from common import (OUT, REFERENCE, RunCache, bilinear_variant, installed_env,  # noqa: E402
                    sensors_of, usdgonio_command)
from radiosity.atomic import atomic_path  # noqa: E402

STAGE = ROOT / "stages" / "slater_room.usda"
TARGETS = (0.02, 0.01, 0.005, 0.002, 0.001, 0.0005)
RADIANCE = [["-ab", "8", "-ad", str(n), "-aa", "0", "-lw", f"{0.5 / n:.3g}"]
            for n in (8, 16, 32, 64, 256)]


def child_cpu() -> float:
    """User + system CPU time [s] of the finished child processes so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def ours(stage: Path, target: float, tag: str) -> tuple[np.ndarray, float, dict]:
    """(E_total at the grid (169,), wall time [s] of the whole process, report)."""
    from pxr import Usd

    out = OUT / f"sweep_{tag}.usda"
    rep = OUT / f"sweep_{tag}.json"
    cmd = [*usdgonio_command(), "solve", str(stage), "-o", str(out), "--no-lightmaps",
           "--error-target", f"{target:g}", "--report", str(rep), "-q"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=installed_env())
    wall = time.perf_counter() - t0
    stage_out = Usd.Stage.Open(str(out))
    prim = stage_out.GetPrimAtPath("/Room/Grid")
    e = np.asarray(prim.GetAttribute("gonio:sensor:illuminance").Get(), float)
    return e, wall, json.loads(rep.read_text())


def errors(e: np.ndarray, ref: np.ndarray) -> dict:
    rel = np.abs(e / ref - 1)
    return {"mean_rel": float(rel.mean()), "max_rel": float(rel.max()),
            "bias_rel": float(e.mean() / ref.mean() - 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    pts, nrm = sensors_of(STAGE)
    scene = export_stage(STAGE, OUT / "radiance")
    # the converged reference of run.py, run here when its cache lacks it (~150 s)
    ref = RunCache(OUT / "radiance_runs.json", fresh=False).rtrace(scene, pts, nrm, REFERENCE)[0]
    variants = {"kernel": STAGE, "bilinear": bilinear_variant(STAGE)}
    rows = []
    for name, stage in variants.items():   # warm-up, not timed: bytecode, luminaire cache
        ours(stage, TARGETS[0], f"{name}_warmup")
    load0 = os.getloadavg()[0]
    for rep in range(args.repeats):
        for opts in RADIANCE:
            c0 = child_cpu()
            rgb, wall = rtrace_irradiance(scene, pts, nrm, opts)
            rows.append({"method": "radiance", "settings": " ".join(opts), "wall": wall,
                         "cpu": child_cpu() - c0, **errors(to_lux(rgb), ref)})
            print(f"  rtrace {' '.join(opts)}: {wall:.2f} s, {rows[-1]['mean_rel']:.4%}", flush=True)
        for name, stage in variants.items():
            for t in TARGETS:
                c0 = child_cpu()
                e, wall, report = ours(stage, t, f"{name}_{t:g}")
                ind = report["indirect"]
                rows.append({"method": f"usdgonio ({name})", "settings": f"--error-target {t:g}",
                             "wall": wall, "cpu": child_cpu() - c0, "elements": ind["elements"],
                             "links": ind["links"],
                             "rays": ind["rays"], "estimate": ind["error_estimate"],
                             "peak_mb": report["peak_memory_mb"], **errors(e, ref)})
                print(f"  ours {name} {t:g}: {wall:.2f} s, {rows[-1]['mean_rel']:.4%}", flush=True)
    table = []
    for key in dict.fromkeys((r["method"], r["settings"]) for r in rows):
        same = [r for r in rows if (r["method"], r["settings"]) == key]
        med = dict(same[0])
        med["wall"] = statistics.median(r["wall"] for r in same)
        med["cpu"] = statistics.median(r["cpu"] for r in same)
        med["repeats"] = len(same)
        table.append(med)
    result = {"stage": str(STAGE.relative_to(ROOT)), "sensors": len(ref),
              "reference": " ".join(REFERENCE), "load_average": [load0, os.getloadavg()[0]],
              "rows": table}
    (HERE / "results_sensors.json").write_text(json.dumps(result, indent=1))
    write_markdown(result, HERE / "results_sensors.md")
    plot(result, HERE / "pareto_sensors.png")


def fastest_at(table, method_prefix: str, err: float):
    """The row of ``method_prefix`` with the least CPU time among those within ``err`` (CPU:
    wall time on this shared 2-core machine follows its load more than the work)."""
    ok = [r for r in table if r["method"].startswith(method_prefix) and r["mean_rel"] <= err]
    return min(ok, key=lambda r: r["cpu"]) if ok else None


def write_markdown(result: dict, path: Path) -> None:
    t = result["rows"]
    lines = [f"# bench/solve: {result['stage']}, sensor workload ({result['sensors']} sensors), "
             "one run", "",
             "Generated by `python bench/solve/sensor_sweep.py`. Wall time of the whole process "
             "(ours: `usdgonio solve --no-lightmaps`, start-up included; Radiance: `rtrace -n 1`,"
             f" scene load included), median of {t[0]['repeats']} alternating repeats; load "
             f"average {result['load_average'][0]:.1f} at the start, "
             f"{result['load_average'][1]:.1f} at the end. Error of E_total per sensor against "
             f"`rtrace -I {result['reference']}`.", "",
             "| method | settings | wall [s] | CPU [s] | mean rel | max rel | bias | links | "
             "estimate |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in t:
        extra = (f"{r['links']:,} | {r['estimate']:.3g}" if "links" in r else "- | -")
        lines.append(f"| {r['method']} | `{r['settings']}` | {r['wall']:.2f} | {r['cpu']:.2f} | "
                     f"{r['mean_rel']:.3%} | {r['max_rel']:.3%} | {r['bias_rel']:+.3%} | {extra} |")
    lines += ["", "## At equal error", "",
              "| mean error ≤ | Radiance least CPU | ours (bilinear) least CPU | ratio ours / "
              "Radiance (wall, CPU) |",
              "|---:|---|---|---:|"]
    for err in (0.01, 0.005, 0.002, 0.001, 0.0005):
        rad = fastest_at(t, "radiance", err)
        us = fastest_at(t, "usdgonio (bilinear)", err)
        fmt = (lambda r: f"`{r['settings']}` {r['cpu']:.2f} s CPU" if r else "not reached")
        ratio = (f"{us['wall'] / rad['wall']:.2f}, {us['cpu'] / rad['cpu']:.2f}" if rad and us
                 else "-")
        lines.append(f"| {err:.2%} | {fmt(rad)} | {fmt(us)} | {ratio} |")
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for method, style in (("radiance", "o-"), ("usdgonio (bilinear)", "s-"),
                          ("usdgonio (kernel)", "^--")):
        r = [x for x in result["rows"] if x["method"] == method]
        if r:
            ax.loglog([x["wall"] for x in r], [100 * x["mean_rel"] for x in r], style,
                      label=method if method != "radiance" else "Radiance rtrace -ab 8 -aa 0 -lw 0.5/ad")
    ax.set_xlabel("wall time [s] (whole process, median)")
    ax.set_ylabel("mean |error| of E_total [%]")
    ax.set_title(f"{result['stage']}: {result['sensors']} sensors")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)


if __name__ == "__main__":
    main()
