"""Profile the ``bake`` phase of a solve (cProfile), e.g. on the generated 10^6-triangle stage.

    python bench/assets/profile_bake.py bench/assets/scenes/dirty_1e6.usdc [--top 30]

Reads the stage and its lights as ``usdgonio solve`` does, then runs only
:func:`usdgonio.solve.bake_lightmaps` under cProfile; prints the bake's own sub-phase times and
the functions with the largest cumulative and internal time.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from usdgonio.solve import SolveOptions, bake_lightmaps, read_solve_lights, read_stage_scene  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stage", type=Path)
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--quality", default="default")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    stage, geometry = read_stage_scene(args.stage)
    lights, _ = read_solve_lights(stage, geometry)
    print(f"read + lights {time.perf_counter() - t0:.1f} s; {geometry.n_triangles} triangles, "
          f"{len(geometry.meshes)} meshes")
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    result, _, _ = bake_lightmaps(geometry, lights, SolveOptions(quality=args.quality))
    prof.disable()
    print(f"bake {time.perf_counter() - t0:.1f} s: {result.stats['seconds']}; "
          f"{result.stats['texels']} texels")
    st = pstats.Stats(prof)
    st.sort_stats("cumulative").print_stats(args.top)
    st.sort_stats("tottime").print_stats(args.top)
    return 0


if __name__ == "__main__":
    sys.exit(main())
