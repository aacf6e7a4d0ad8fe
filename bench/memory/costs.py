"""Per-item memory costs of the indirect solve, for the constants of ``radiosity.memory``.

    python3 bench/memory/costs.py STAGE [--patches 250 1000 4000] [--quality default]

Each configuration runs in its own process (peak RSS is a high-water mark): it reads the stage,
builds the occluders, notes the resident memory, then runs ``solve_indirect`` and the texel
gather the way ``usdgonio solve`` does, and prints links, elements, texels and the growth of the
peak resident memory per link. Run under ``prlimit --as`` like every bench here.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def one(stage: str, patches: int, quality: str) -> dict:
    import time

    import numpy as np

    from radiosity.bake import build_occluders
    from radiosity.direct import direct_illuminance
    from radiosity.hr import QUALITY, solve_indirect
    from usdgonio.solve import _engine_lights, read_solve_lights, read_stage_scene

    _, geometry = read_stage_scene(Path(stage))
    stage_obj = read_stage_scene(Path(stage))[0]
    lights, _ = read_solve_lights(stage_obj, geometry)
    occ = build_occluders(geometry.to_scene())
    engine = _engine_lights(lights, geometry)
    peak0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t0 = time.perf_counter()
    sol = solve_indirect(geometry.to_scene(),
                         lambda p, n: direct_illuminance(p, n, engine, occ, False), occ,
                         error_target=QUALITY[quality], target_patches=patches)
    peak1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    st = sol.stats
    return {"stage": Path(stage).name, "target_patches": patches, "root_patches": st.root_patches,
            "triangles": int(geometry.n_triangles), "elements": st.elements, "links": st.links,
            "rounds": st.rounds, "seconds": round(time.perf_counter() - t0, 1),
            "peak_before_mb": round(peak0 / 2**20), "peak_after_mb": round(peak1 / 2**20),
            "bytes_per_link": round((peak1 - peak0) / max(st.links, 1)),
            "estimate": st.error_estimate, "stop": st.stop_reason,
            "np": np.__version__}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("stage")
    ap.add_argument("--patches", type=int, nargs="+", default=[250, 1000, 4000])
    ap.add_argument("--quality", default="default")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(args.stage, args.patches[0], args.quality)))
        return 0
    for n in args.patches:
        r = subprocess.run([sys.executable, __file__, args.stage, "--one", "--patches", str(n),
                            "--quality", args.quality], capture_output=True, text=True)
        print(r.stdout.strip() or r.stderr.strip().splitlines()[-1])
    return 0


if __name__ == "__main__":
    sys.exit(main())
