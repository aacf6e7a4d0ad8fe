"""The office stage against Radiance's area-source reference, before and after area luminaires.

    python3 bench/lights/office_area.py [--before REV] [--repeats K]

Reuses ``bench/solve/office.py``: its 165 sensors, its Radiance export of the stage (``ies2rad``
makes the 0.6 x 0.045 m opening two ``light`` rectangles), its cached runs
(``bench/solve/out/office/radiance_runs.json``): direct light ``rtrace -ab 0 -dt 0 -ds 0.02``
and the reference ``-ad 16384 -ab 12 -lr 12 -as 0 -aa 0 -lw 1e-8 -dt 0 -ds 0.02``. Ours:
``usdgonio solve --no-lightmaps --quality Q`` (sensors only) for the working tree and for the
commit ``--before`` (default: the last commit before the area luminaires), both from a fresh
process, interleaved, wall-time medians over ``--repeats``; the stage as authored (kernel
model) and its bilinear variant (``source.cal``'s interpolation, like for like). Writes
``results_office_area.md`` next to this file.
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

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT / "bench" / "solve"))

import office  # noqa: E402
from radiance_scene import export_stage  # noqa: E402

BEFORE = "34a9de3"  # main just before the area luminaires were merged


def _solve(tree: Path, stage: Path, sensors: Path, out: Path, extra: list[str]
           ) -> tuple[np.ndarray, float]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-m", "usdgonio", "solve", str(stage), "-o", str(out / "o.usda"),
           "--sensors", str(sensors), "--sensors-out", str(out / "E.csv"), "-q", *extra]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, cwd=str(tree), capture_output=True)
    wall = time.perf_counter() - t
    data = np.genfromtxt(out / "E.csv", delimiter=",", names=True)
    return np.column_stack([data["E_direct"], data["E_indirect"], data["E_total"]]), wall


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--before", default=BEFORE)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--quality", default="high")
    ap.add_argument("--direct-only", action="store_true",
                    help="direct light only (--bounces 0) against rtrace -ab 0: no reference run")
    args = ap.parse_args()
    office.OUT.mkdir(parents=True, exist_ok=True)
    sensors_csv = office.OUT / "sensors.csv"
    pts, nrm, groups = office.write_sensors(sensors_csv)
    scene = export_stage(office.STAGE, office.OUT / "radiance")
    runs = office.RadianceRuns(office.OUT / "radiance_runs.json", False)
    ab0, _ = runs.rtrace("area", scene, pts, nrm, office.AB0)
    ref = (ab0 if args.direct_only else
           runs.rtrace("area", scene, pts, nrm, office.REFERENCE, office.REFERENCE_NPROC)[0])
    extra = ["--bounces", "0"] if args.direct_only else []
    lit = ab0 > 0
    before_tree = Path(tempfile.mkdtemp(prefix="usdgonio_before_"))
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(before_tree),
                    args.before], check=True, capture_output=True)
    from run import bilinear_variant  # bench/solve/run.py

    bilinear = bilinear_variant(office.STAGE)
    rows = []
    load0 = os.getloadavg()
    try:
        for variant, stage in (("kernel", office.STAGE), ("bilinear", bilinear)):
            walls = {"before": [], "after": []}
            values = {}
            for _ in range(args.repeats):
                for tag, tree in (("before", before_tree), ("after", ROOT)):
                    out = Path(tempfile.mkdtemp(prefix=f"usdgonio_{tag}_"))
                    v, wall = _solve(tree, stage, sensors_csv, out,
                                     ["--no-lightmaps", "--quality", args.quality, *extra])
                    walls[tag].append(wall)
                    values[tag] = v
            for tag in ("before", "after"):
                d, i, t = values[tag].T
                rows.append({"variant": variant, "code": tag,
                             "wall_s": float(np.median(walls[tag])),
                             "direct_mean": float(np.mean(np.abs(d[lit] / ab0[lit] - 1))),
                             "direct_max": float(np.max(np.abs(d[lit] / ab0[lit] - 1))),
                             "total_mean": float(np.mean(np.abs(t[lit] / ref[lit] - 1))),
                             "total_max": float(np.max(np.abs(t[lit] / ref[lit] - 1))),
                             "total_bias": float(np.mean(t[lit] / ref[lit] - 1))})
                print(rows[-1], flush=True)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                        str(before_tree)], capture_output=True)
    load1 = os.getloadavg()
    only = "; direct light only (--bounces 0)" if args.direct_only else ""
    title = ("direct light against `rtrace -ab 0`" if args.direct_only
             else "against Radiance's area-source reference")
    lines = [f"# Office stage: point source (before) and area source (after), {title}", "",
             f"Generated by `python3 bench/lights/office_area.py --quality {args.quality}` "
             f"(module doc). 165 sensors; `usdgonio solve --no-lightmaps --quality "
             f"{args.quality}`; before = `{args.before}`; wall-time medians of "
             f"{args.repeats} interleaved runs{only}; load average {load0[0]:.1f} at the start, "
             f"{load1[0]:.1f} at the end. Direct errors against `rtrace -ab 0` (shadowed "
             f"sensors excluded), totals against the reference.", "",
             "| model | code | wall [s] | E_direct mean / max | E_total mean / max | bias |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['variant']} | {r['code']} | {r['wall_s']:.1f} | "
                     f"{100 * r['direct_mean']:.2f} % / {100 * r['direct_max']:.2f} % | "
                     f"{100 * r['total_mean']:.2f} % / {100 * r['total_max']:.2f} % | "
                     f"{100 * r['total_bias']:+.2f} % |")
    stem = "results_office_area" + ("_direct" if args.direct_only else "")
    (HERE / f"{stem}.md").write_text("\n".join(lines) + "\n")
    (HERE / f"{stem}.json").write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
