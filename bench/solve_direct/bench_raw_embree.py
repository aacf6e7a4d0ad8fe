"""Direct-bake throughput vs embreex's raw throughput on the same scene, same run.

    python3 bench/solve_direct/bench_raw_embree.py [--texel-size 0.02] [--repeat 3]

Scenes are built in numpy (no USD): a 4 x 3 x 2.5 m room with a block and one downlight, and a
Slater-like 6 x 6 x 3 m room with nine ceiling luminaires. For each: time per bake phase
(median of --repeat), shadow rays cast, our rays/s (rays / time of the direct + shadow-edge
phases, all numpy work included), and embreex's raw OCCLUDED throughput on exactly those rays
(float32 arrays prepared beforehand, one ``run()`` per 1M rays, same 2 threads), and the ratio.
The machine is shared: read ratios rather than absolute numbers.
"""

from __future__ import annotations

import os
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see the report: BLAS threads on (n,3)@(3,3)

import argparse
import statistics
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from radiosity.bake import bake_direct
from radiosity.geometry import box_mesh
from radiosity.lights import PointLuminaire


def downlight(cd0: float):
    """A cosine-power downlight: I = cd0 cos^4(gamma) below the light."""
    return lambda d: cd0 * np.maximum(0.0, -np.asarray(d)[..., 2]) ** 4


def scenes():
    room = box_mesh("room", [0, 0, 0], [4, 3, 2.5], 4, inward=True)
    block = box_mesh("block", [1.5, 1.0, 0.0], [2.3, 1.8, 0.75], 2)
    yield "room+block, 1 light", [room, block], [
        PointLuminaire("L", [2.0, 1.5, 2.45], np.eye(3), downlight(2000.0))]
    slater = box_mesh("slater", [0, 0, 0], [6, 6, 3], 6, inward=True)
    lights = [PointLuminaire(f"L{i}{j}", [1 + 2 * i, 1 + 2 * j, 2.95], np.eye(3), downlight(1500.0))
              for i in range(3) for j in range(3)]
    yield "slater-like, 9 lights", [slater], lights


def primary_shadow_rays(occ, meshes, lights):
    """The bake's primary shadow rays (texel -> light), in Embree's recentred float32 frame:
    ``(origins, directions, tfar)``."""
    o, d, tf = [], [], []
    for mb in meshes:
        ts = mb.texels
        for light in lights:
            lo = ts.position - occ.centre + 1e-4 * ts.normal
            o.append(lo)
            d.append(light.position - occ.centre - lo)
            tf.append(np.full(len(lo), 1 - 1e-4))
    return (np.ascontiguousarray(np.concatenate(o), np.float32),
            np.ascontiguousarray(np.concatenate(d), np.float32),
            np.concatenate(tf).astype(np.float32))


def raw_rate(occ, origins, dirs, tfar, threads=2):
    """Embree-only OCCLUDED rays/s on prepared float32 rays (median of 3)."""
    k = len(origins)
    chunks = [slice(s, min(s + (1 << 20), k)) for s in range(0, k, 1 << 20)]
    if len(chunks) < threads:
        step = -(-k // threads)
        chunks = [slice(s, min(s + step, k)) for s in range(0, k, step)]

    def run(sl):
        return occ._scene.run(origins[sl], dirs[sl], dists=tfar[sl].copy(), query="OCCLUDED")

    times = []
    with ThreadPoolExecutor(threads) as pool:
        for _ in range(3):
            t = time.perf_counter()
            list(pool.map(run, chunks))
            times.append(time.perf_counter() - t)
    return k / statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--texel-size", type=float, default=0.02)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    for name, meshes, lights in scenes():
        runs = [bake_direct(meshes, lights, texel_size=args.texel_size, quality="default", seed=0)
                for _ in range(args.repeat)]
        phases = sorted({p for r in runs for p in r.stats["seconds"]})
        med = {p: statistics.median(r.stats["seconds"].get(p, 0.0) for r in runs) for p in phases}
        res = runs[0]
        shadow_t = med.get("direct", 0) + med.get("shadow edges", 0)
        rays = res.stats["rays"]
        # the same primary shadow rays, prepared once, cast by Embree alone
        occ = res.occluders
        primary = primary_shadow_rays(occ, res.meshes, lights)
        raw = raw_rate(occ, *primary)
        ours = rays / shadow_t if shadow_t else float("nan")
        print(f"## {name}: {res.stats['triangles']} triangles, {res.stats['texels']} texels"
              f" ({res.stats['atlas_texels']} in atlases), {len(lights)} lights, {rays} rays")
        print("   phase seconds (median of %d): " % args.repeat
              + ", ".join(f"{p} {med[p]:.3f}" for p in phases))
        print(f"   our shadow rays/s {ours / 1e6:.2f} M (direct + edge phases, numpy included);"
              f" raw embreex {raw / 1e6:.2f} M/s on {len(primary[0])} rays; ratio {ours / raw:.2f}")


if __name__ == "__main__":
    main()
