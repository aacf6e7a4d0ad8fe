"""``usdgonio solve`` on the example stages: time per phase, rays/s, and our overhead around
Embree (rays/s as a ratio to embreex's raw OCCLUDED throughput on the same rays, same run).

    python3 bench/solve_direct/bench_solve.py [--quality default] [--repeat 1] [--write]

For each stage of ``stages/`` (room_downlight, office, slater_room): the whole pipeline
(:func:`usdgonio.solve.solve`, into a temporary directory), its phase times (report
``seconds``) and the bake's sub-phases, shadow rays cast, and *our* shadow rays/s = rays / (bake
direct + shadow-edge seconds: light evaluation, numpy set-up and Embree together). Then the
same primary shadow rays (every texel to every light) are prepared once as float32 arrays and
cast by embreex alone (``bench_raw_embree.raw_rate``: 2 threads, 1M rays per call, median of 3):
the ratio ours / raw is the cost of everything we do around Embree. ``--write`` stores the
table in ``bench/solve_direct/results.md``. The machine is shared: read ratios, not absolutes.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

from bench_raw_embree import primary_shadow_rays, raw_rate  # noqa: E402

from usdgonio.solve import SolveOptions, _engine_lights, solve  # noqa: E402

STAGES = ("room_downlight.usda", "office.usda", "slater_room.usda")


def raw_embree(result) -> tuple[float, int]:
    """embreex's own rays/s on the solve's primary shadow rays (texel -> light)."""
    occ = result.bake.occluders
    rays = primary_shadow_rays(occ, result.bake.meshes, _engine_lights(result.lights,
                                                                        result.geometry))
    return raw_rate(occ, *rays), len(rays[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quality", default="default", choices=("draft", "default", "high"))
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--write", action="store_true", help="write results.md")
    args = ap.parse_args()
    lines = [f"# bench/solve_direct — `usdgonio solve` on the example stages",
             "",
             f"quality `{args.quality}`, median of {args.repeat} run(s), "
             f"{time.strftime('%Y-%m-%d')}, {os.cpu_count()} cores (shared machine). "
             "Our rays/s = shadow rays / (bake `direct` + `shadow edges` seconds); raw = embreex "
             "OCCLUDED alone on the same primary rays, prepared float32, 2 threads.",
             "",
             "| stage | meshes | tris | lights | texels | rays | read | lights | bake | "
             "(atlas / texels / direct / edges / gutters) | write | total | peak MB | "
             "our Mrays/s | raw Mrays/s | ratio |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|"]
    for name in STAGES:
        reps = []
        with tempfile.TemporaryDirectory() as tmp:
            for _ in range(args.repeat):
                reps.append(solve(ROOT / "stages" / name, Path(tmp) / "out.usda",
                                  SolveOptions(quality=args.quality, bounces=0)))
            res = reps[0]
            rep = res.report
            med = {k: statistics.median(r.report["seconds"][k] for r in reps)
                   for k in rep["seconds"]}
            bsec = {k: statistics.median(r.report["bake_seconds"].get(k, 0.0) for r in reps)
                    for k in rep["bake_seconds"]}
            shadow = bsec.get("direct", 0.0) + bsec.get("shadow edges", 0.0)
            ours = res.bake.stats["rays"] / shadow if shadow else float("nan")
            raw, n_raw = raw_embree(res)
        sub = " / ".join(f"{bsec.get(k, 0.0):.2f}" for k in
                         ("atlas", "texels", "direct", "shadow edges", "gutters"))
        row = (f"| {name} | {rep['meshes']} | {rep['triangles']} | {rep['lights']} | "
               f"{rep['texels']} | {rep['rays']} | {med['read']:.2f} | {med['lights']:.2f} | "
               f"{med['bake']:.2f} | {sub} | {med['write']:.2f} | {med['total']:.2f} | "
               f"{rep['peak_memory_mb']:.0f} | {ours / 1e6:.2f} | {raw / 1e6:.2f} | "
               f"{ours / raw:.2f} |")
        print(row, flush=True)
        lines.append(row)
    lines += ["", "Times in seconds (wall clock). `lights` includes tabulating each distinct "
              "measured model once (the fast path of the solver's inner loop)."]
    text = "\n".join(lines) + "\n"
    if args.write:
        (HERE / "results.md").write_text(text)
        print(f"wrote {HERE / 'results.md'}")


if __name__ == "__main__":
    main()
