"""``stages/daylit_room.usda`` with and without its window portal: time, memory, work plane.

Two variants of the same stage, solved by the same code: **portal** (the stage as written: the
DomeLight's ``portals`` names the ``PortalLight`` that matches the window) and **no portal** (a
root layer sublayering it that empties the ``portals`` relationship: the hemisphere
quadrature, what every solve did before portals were read).

* ``--lightmaps``: the full solve (``usdgonio solve`` at ``--quality``, lightmaps, one bounce),
  interleaved ``--repeats`` times, each under ``prlimit --as=4G``; wall, CPU (user + system) and
  peak RSS from ``/usr/bin/time``, the summary's phase times and rays; the load (``uptime``)
  before and after.
* always: the direct light on the 0.85 m work plane (20 sensors, ``--bounces 0
  --no-lightmaps``) at every preset, against an independent estimate -- the sky map's luminance
  integrated over the window's aperture with a 400 x 280 midpoint rule (E = sum L(w) cos(theta_s)
  cos(theta_w) dA / r^2): max and mean relative error, and the solve's wall time.

    PYTHONPATH=. python3 bench/dome/daylit_room.py [--lightmaps] [--quality default]
        [--repeats 1] [--out bench/dome/results_daylit_room.json]
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
STAGE = ROOT / "stages" / "daylit_room.usda"


def no_portal_stage(tmp: Path) -> Path:
    """A root layer over the stage whose DomeLight's ``portals`` is explicitly empty."""
    sys.path.insert(0, str(ROOT / "stages"))
    from make_stages import without_portals

    return without_portals(STAGE, tmp / "daylit_room_no_portal.usda")


def work_plane() -> np.ndarray:
    gx, gy = np.meshgrid(np.linspace(0.5, 4.5, 5), np.linspace(0.5, 3.5, 4), indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.85)])


def aperture_reference(x: np.ndarray) -> np.ndarray:
    """E [lux] at upward receivers ``x``: the sky's luminance over the 2 x 1.4 m window."""
    from pxr import Usd

    from usdgonio.usd import read_lights

    sys.path.insert(0, str(ROOT / "stages"))
    from make_stages import window_illuminance

    (sky,) = read_lights(Usd.Stage.Open(str(STAGE)))
    return window_illuminance(sky, x, 400, 280)


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def run(stage: Path, args: list[str], tmp: Path, tag: str) -> dict:
    """One capped, timed ``usdgonio solve``; its summary's numbers."""
    cmd = ["/usr/bin/time", "-v", "prlimit", f"--as={4 << 30}", sys.executable, "-m",
           "usdgonio.cli", "solve", str(stage), "-o", str(tmp / f"{tag}.usda"), *args]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if res.returncode:
        raise SystemExit(f"{tag}: exit {res.returncode}\n{res.stderr[-2000:]}")
    err = res.stderr

    def grab(pattern, text=err, cast=float):
        m = re.search(pattern, text)
        return cast(m.group(1).replace(" ", "")) if m else None

    out = {"wall_s": round(wall, 1),
           "cpu_s": round(grab(r"User time \(seconds\): ([\d.]+)")
                          + grab(r"System time \(seconds\): ([\d.]+)"), 1),
           "peak_mb": round(grab(r"Maximum resident set size \(kbytes\): (\d+)") / 1024)}
    summary = res.stdout + err
    for phase in ("bake", "indirect", "total"):
        out[f"{phase}_s"] = grab(rf"time {phase}\s+([\d.]+) s", summary)
    out["rays"] = grab(r"\nrays\s+([\d ]+) \(", summary, int)
    m = re.search(r"area light \S+\s+(.*)", summary)
    out["dome"] = m.group(1).strip() if m else None
    m = re.search(r"\nindirect\s+(.*)", summary)
    out["indirect"] = m.group(1).strip() if m else None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lightmaps", action="store_true", help="also time the full solve")
    ap.add_argument("--quality", default="default")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", type=Path,
                    default=ROOT / "bench" / "dome" / "results_daylit_room.json")
    opts = ap.parse_args()
    result: dict = {"load_before": uptime()}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        variants = {"portal": STAGE, "no portal": no_portal_stage(tmp)}
        x = work_plane()
        sensors = tmp / "s.csv"
        sensors.write_text("x,y,z,nx,ny,nz\n" + "".join(f"{a},{b},{c},0,0,1\n" for a, b, c in x))
        ref = aperture_reference(x)
        plane: dict = {}
        for quality in ("draft", "default", "high"):
            for name, stage in variants.items():
                out = tmp / "e.csv"
                r = run(stage, ["--bounces", "0", "--no-lightmaps", "--sensors", str(sensors),
                                "--sensors-out", str(out), "--quality", quality, "-q"], tmp, "wp")
                with open(out) as f:
                    e = np.array([float(row["E_direct"]) for row in csv.DictReader(f)])
                rel = e / ref - 1
                plane[f"{name} {quality}"] = {"max_pct": round(100 * float(np.abs(rel).max()), 3),
                                              "mean_pct": round(100 * float(rel.mean()), 3),
                                              "wall_s": r["wall_s"], "cpu_s": r["cpu_s"]}
                print(name, quality, plane[f"{name} {quality}"], flush=True)
        result["work_plane"] = plane
        if opts.lightmaps:
            runs: dict = {name: [] for name in variants}
            for i in range(opts.repeats):
                for name, stage in variants.items():  # interleaved
                    r = run(stage, ["--quality", opts.quality], tmp, f"lm{i}")
                    r["load_after"] = uptime()
                    runs[name].append(r)
                    print(name, r, flush=True)
            result["lightmaps"] = {"quality": opts.quality, "runs": runs}
    result["load_after"] = uptime()
    opts.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {opts.out}")


if __name__ == "__main__":
    main()
