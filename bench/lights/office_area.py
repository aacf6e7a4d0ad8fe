"""The office stage against Radiance's area-source reference: area luminaire against point source.

    python3 bench/lights/office_area.py [--repeats K] [--quality Q] [--direct-only]

Reuses ``bench/solve/office.py``: its 165 sensors, its Radiance export of the stage (``ies2rad``
makes the 0.6 x 0.045 m opening two ``light`` rectangles) and its cached runs
(``bench/solve/out/office/radiance_runs.json``): direct light ``rtrace -ab 0 -dt 0 -ds 0.02``
and the **reference**: the mean of two independent runs of ``-ad 8192 -ab 12 -lr 12 -as 0 -aa 0
-lw 1e-8 -dt 0 -ds 0.02`` (``office.REFERENCE_CHECK``; with ``-as 0`` Radiance's estimate is pure
Monte Carlo, so the mean of two runs is a run of twice the divisions, ``office.REFERENCE``, and
their difference measures its noise: for independent Gaussian errors ``|A - B| / 2`` has the
same expectation as ``|(A + B) / 2 - truth|``, reported as the reference's mean noise).

Ours: ``usdgonio solve --no-lightmaps --quality Q`` (sensors only, default ``high``), each from
a fresh process, on four stages: the luminaire as authored (``kernel`` model) and its bilinear
variant (``source.cal``'s interpolation: like for like), each with its luminous opening (an area
source, ``radiosity/area.py``) and with ``gonio:opening`` overridden to 0 (the point source every
solve used before the area luminaires: **the baseline of the time goal**, same code, same run).
``--repeats`` interleaved rounds after one untimed warm-up solve (the first process fills
on-disk caches); wall times are medians, every repeat's sensor CSV is checked
byte-identical. Writes ``results_office_area.md`` / ``.json`` next to this file
(``_direct`` with ``--direct-only``: ``--bounces 0`` against ``rtrace -ab 0``).
"""

from __future__ import annotations

import argparse
import hashlib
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
from common import bilinear_variant, override_layer  # noqa: E402
from radiance_scene import export_stage  # noqa: E402
from radiosity.atomic import atomic_path  # noqa: E402

#: issue 12 §1: mean |error| of E_total at the sensors, and our area / point solve-time ratio
GOAL_MEAN = 0.005
GOAL_TIME_RATIO = 1.3


def point_variant(stage: Path) -> Path:
    """A layer beside ``stage``'s variants that sublayers it and sets every light's
    ``gonio:opening`` to 0: the same luminaire as a far-field point source."""
    from pxr import Sdf, Gf

    path = office.OUT / f"{stage.stem}.point_opening.usda"
    source, layer, over = override_layer(stage)
    for prim in source.Traverse():
        if prim.HasAttribute("gonio:opening"):
            over.OverridePrim(prim.GetPath()).CreateAttribute(
                "gonio:opening", Sdf.ValueTypeNames.Double3,
                variability=Sdf.VariabilityUniform).Set(Gf.Vec3d(0.0, 0.0, 0.0))
    with atomic_path(path) as tmp:
        layer.Export(str(tmp))
    return path


def _solve(stage: Path, sensors: Path, extra: list[str]) -> tuple[np.ndarray, float, str]:
    """One solve in a fresh process: ``(E_direct, E_indirect, E_total) (n, 3), wall [s], csv
    sha1``."""
    out = Path(tempfile.mkdtemp(prefix="usdgonio_office_"))
    cmd = [sys.executable, "-m", "usdgonio", "solve", str(stage), "-o", str(out / "o.usda"),
           "--sensors", str(sensors), "--sensors-out", str(out / "E.csv"), "-q", *extra]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, env=dict(os.environ, PYTHONPATH=str(ROOT)), cwd=str(ROOT),
                   capture_output=True)
    wall = time.perf_counter() - t
    raw = (out / "E.csv").read_bytes()
    data = np.genfromtxt(out / "E.csv", delimiter=",", names=True)
    return (np.column_stack([data["E_direct"], data["E_indirect"], data["E_total"]]), wall,
            hashlib.sha1(raw).hexdigest())


def _err(E: np.ndarray, ref: np.ndarray, keep: np.ndarray) -> dict:
    rel = E[keep] / ref[keep] - 1.0
    return {"mean": float(np.mean(np.abs(rel))), "max": float(np.max(np.abs(rel))),
            "bias": float(np.mean(rel))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quality", default="high")
    ap.add_argument("--direct-only", action="store_true",
                    help="direct light only (--bounces 0) against rtrace -ab 0: no reference run")
    args = ap.parse_args()
    office.OUT.mkdir(parents=True, exist_ok=True)
    sensors_csv = office.OUT / "sensors.csv"
    pts, nrm, groups = office.write_sensors(sensors_csv)
    groups = np.array(groups)
    scene = export_stage(office.STAGE, office.OUT / "radiance")
    runs = office.RadianceRuns(office.OUT / "radiance_runs.json", False)
    ab0, _ = runs.rtrace("area", scene, pts, nrm, office.AB0)
    lit = ab0 > 0
    every = np.ones(len(ab0), bool)
    if args.direct_only:
        ref, noise = ab0, np.zeros_like(ab0)
    else:
        if runs.count("area", pts, nrm, office.REFERENCE_CHECK) < 2:
            runs.rtrace("area", scene, pts, nrm, office.REFERENCE_CHECK, office.REFERENCE_NPROC)
            runs.rtrace("area", scene, pts, nrm, office.REFERENCE_CHECK, office.REFERENCE_NPROC,
                        retime=True)
        a, b = runs.all_values("area", pts, nrm, office.REFERENCE_CHECK)[:2]
        ref, noise = 0.5 * (a + b), 0.5 * np.abs(a - b)
    extra = ["--no-lightmaps", "--quality", args.quality] + (
        ["--bounces", "0"] if args.direct_only else [])
    bilinear = bilinear_variant(office.STAGE)
    stages = {("kernel", "area"): office.STAGE, ("kernel", "point"): point_variant(office.STAGE),
              ("bilinear", "area"): bilinear, ("bilinear", "point"): point_variant(bilinear)}
    walls: dict = {k: [] for k in stages}
    values: dict = {}
    digests: dict = {k: set() for k in stages}
    # untimed warm-up: the first process fills on-disk caches (tabulated models, compiled code)
    _solve(stages[("bilinear", "point")], sensors_csv, extra)
    load0 = os.getloadavg()
    for _ in range(args.repeats):
        for key, stage in stages.items():  # interleaved: both light models see the same load
            v, wall, digest = _solve(stage, sensors_csv, extra)
            walls[key].append(wall)
            values[key] = v
            digests[key].add(digest)
            print(key, f"{wall:.1f} s", flush=True)
    load1 = os.getloadavg()
    rows = []
    for (model, light), v in values.items():
        d, i, t = v.T
        rows.append({
            "model": model, "light": light, "wall_s": float(np.median(walls[(model, light)])),
            "walls_s": walls[(model, light)],
            "identical_every_repeat": len(digests[(model, light)]) == 1,
            "time_ratio_area_over_point": float(np.median(walls[(model, "area")])
                                                / np.median(walls[(model, "point")])),
            "direct": _err(d, ab0, lit), "total": _err(t, ref, every),
            "indirect": _err(i, ref - ab0, (ref - ab0) > 0),
            "total_by_group": {g: _err(t, ref, groups == g) for g in np.unique(groups)}})
        print(json.dumps(rows[-1]), flush=True)
    noise_rel = float(np.mean(noise / ref)) if not args.direct_only else 0.0
    result = {"quality": args.quality, "repeats": args.repeats, "load_start": load0[0],
              "load_end": load1[0], "reference": " ".join(office.REFERENCE_CHECK) + " (mean of 2)",
              "reference_noise_mean_rel": noise_rel, "sensors": int(len(ref)),
              "shadowed_sensors": int((~lit).sum()), "rows": rows}
    only = "; direct light only (`--bounces 0`, E_total = E_direct)" if args.direct_only else ""
    lines = [f"# Office stage: area luminaire against point source, {args.quality} quality", "",
             f"Generated by `python3 bench/lights/office_area.py --quality {args.quality} "
             f"--repeats {args.repeats}` (module doc). {len(ref)} sensors; `usdgonio solve "
             f"--no-lightmaps --quality {args.quality}`, each in a fresh process, the four "
             f"stages interleaved, wall-time medians of {args.repeats} rounds{only}; load "
             f"average {load0[0]:.1f} at the start, {load1[0]:.1f} at the end. E_direct against "
             f"`rtrace -ab 0 -dt 0 -ds 0.02` ({int((~lit).sum())} shadowed sensors excluded); "
             + ("" if args.direct_only else
                f"E_total and E_indirect against the reference `{result['reference']}` (its "
                f"noise, |A - B| / 2 of the two runs: {100 * noise_rel:.2f} % of E_total on "
                f"average)") + ".", "",
             "| model | light | wall [s] | area / point time | E_direct mean / max | "
             "E_indirect mean / max | E_total mean / max | E_total bias | goal (0.5 %, 1.3x) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        met = (r["light"] == "area" and r["total"]["mean"] <= GOAL_MEAN
               and r["time_ratio_area_over_point"] <= GOAL_TIME_RATIO)
        lines.append(
            f"| {r['model']} | {r['light']} | {r['wall_s']:.1f} | "
            + (f"{r['time_ratio_area_over_point']:.2f}" if r["light"] == "area" else "") + " | "
            + " | ".join(f"{100 * r[k]['mean']:.2f} % / {100 * r[k]['max']:.2f} %"
                         for k in ("direct", "indirect", "total"))
            + f" | {100 * r['total']['bias']:+.2f} % | "
            + (("met" if met else "not met") if r["light"] == "area" else "") + " |")
    lines += ["", "E_total mean / max by surface:", "",
              "| model | light | " + " | ".join(sorted(rows[0]["total_by_group"])) + " |",
              "|---|---|" + "---|" * len(rows[0]["total_by_group"])]
    for r in rows:
        lines.append(f"| {r['model']} | {r['light']} | " + " | ".join(
            f"{100 * e['mean']:.2f} % / {100 * e['max']:.2f} %"
            for _, e in sorted(r["total_by_group"].items())) + " |")
    stem = "results_office_area" + ("_direct" if args.direct_only else "")
    with atomic_path(HERE / f"{stem}.md") as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    with atomic_path(HERE / f"{stem}.json") as tmp:
        tmp.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
