"""Visibility throughput: ``Occluders.occluded`` against raw embreex on the same rays, one run.

    prlimit --as=$((4<<30)) python3 bench/solve_direct/bench_visibility.py [--points 400000]

The Slater-like room (6 x 6 x 3 m, 6 x 6 quads per face) with a block; receivers uniformly on
the floor (normal +Z), nine ceiling luminaires: one ``occluded(points, light, normals)`` call per
light, as the bake makes them. "Raw" is embreex's OCCLUDED query alone on those rays prepared
beforehand as float32 arrays (origins offset along the normal, directions to the light), split
over the same 2 threads. Rounds alternate ours / raw; the medians of ``--repeats`` rounds and the
median of the per-round ratios are printed, in wall and in CPU seconds (the machine is shared:
the CPU ratio is the steadier one), with the load average.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from radiosity.bake import build_occluders  # noqa: E402
from radiosity.geometry import box_mesh  # noqa: E402
from radiosity.visibility import THREADS  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=400_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    room = box_mesh("room", [0, 0, 0], [6, 6, 3], 6, inward=True)
    block = box_mesh("block", [1.5, 1.0, 0.0], [2.3, 1.8, 0.75], 2)
    occ = build_occluders([room, block])
    rng = np.random.default_rng(0)
    n = args.points
    x = np.column_stack([rng.uniform(0.01, 5.99, n), rng.uniform(0.01, 5.99, n), np.zeros(n)])
    normals = np.tile([0.0, 0.0, 1.0], (n, 1))
    lights = [np.array([1.0 + 2 * i, 1.0 + 2 * j, 2.95]) for i in range(3) for j in range(3)]
    rays = []
    for light in lights:
        lo = x - occ.centre + occ.epsilon * normals
        rays.append((np.ascontiguousarray(lo, np.float32),
                     np.ascontiguousarray(light - occ.centre - lo, np.float32),
                     np.full(n, 1.0 - 1e-6, np.float32)))
    pool = ThreadPoolExecutor(THREADS)
    halves = [slice(s, min(s + -(-n // THREADS), n)) for s in range(0, n, -(-n // THREADS))]

    def ours():
        for light in lights:
            occ.occluded(x, light, origin_normals=normals)

    def raw():
        for o, d, t in rays:
            list(pool.map(lambda s: occ._scene.run(o[s], d[s], dists=t[s].copy(),
                                                   query="OCCLUDED"), halves))

    ours(), raw()  # warm-up
    wall = {"ours": [], "raw": []}
    cpu = {"ours": [], "raw": []}
    for _ in range(args.repeats):
        for name, fn in (("ours", ours), ("raw", raw)):
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
    k = n * len(lights)
    for label, t in (("wall", wall), ("cpu", cpu)):
        ratio = statistics.median(r / o for r, o in zip(t["raw"], t["ours"]))
        print(f"{label}: ours {k / statistics.median(t['ours']) / 1e6:.2f} Mrays/s, raw "
              f"{k / statistics.median(t['raw']) / 1e6:.2f} Mrays/s, ours/raw throughput "
              f"{ratio:.2f}")
    print(f"{k} rays, {args.repeats} rounds, {THREADS} threads, load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
