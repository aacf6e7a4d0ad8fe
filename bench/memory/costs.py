"""Measure the per-item memory costs behind ``radiosity.memory`` and ``usdgonio.solve``'s plan.

    prlimit --as=$((8<<30)) python3 bench/memory/costs.py STAGE [--quality draft]

Each measurement runs in its own process, so peaks do not mix:

* ``ray``: the tracemalloc peak (numpy's allocations are traced) of one ``link_visibility``
  batch on the stage's solver mesh, per ray;
* ``link``: the tracemalloc peak of ``solve_indirect`` on the stage, per final link;
* ``mesh``: the growth of the peak resident memory (``ru_maxrss``, which also sees pymeshlab's
  C++ heap) over ``build_solver_mesh``, per input triangle;
* ``code``: the resident growth of importing pymeshlab and of loading the gather kernels from
  numba's on-disk cache (every signature it holds), ``code_cold`` of compiling them with an
  empty cache (``usdgonio.solve.PYMESHLAB_BYTES``, ``GATHER_KERNELS_BYTES``,
  ``GATHER_COMPILE_BYTES``; ``code_cold`` needs a warm cache to read the signatures from).

Prints one JSON line per measurement.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path


def _scene(stage: str):
    from radiosity.bake import build_occluders
    from radiosity.direct import direct_illuminance
    from usdgonio.solve import _engine_lights, read_solve_lights, read_stage_scene

    st, geometry = read_stage_scene(Path(stage))
    lights, _ = read_solve_lights(st, geometry)
    occ = build_occluders(geometry.to_scene())
    engine = _engine_lights(lights, geometry)
    return geometry, occ, (lambda p, n: direct_illuminance(p, n, engine, occ, False))


def _kernel_signatures() -> dict:
    """``{kernel name: [numba signature, ...]}`` in the gather kernels' on-disk cache."""
    from radiosity.hr import gather_kernels as k

    return {n: [key[0] for key in getattr(k, n)._cache._cache_file._load_index()]
            for n in k.__all__}


def measure_code(cold: bool) -> dict:
    """Resident growth [MiB] of pymeshlab's import and the gather kernels' load (or compile)."""
    import pickle
    import tempfile

    from radiosity import memory
    from radiosity.hr import solve_indirect  # noqa: F401  (what is loaded when the plan runs)

    mib = lambda: memory.resident_bytes() / 2**20  # noqa: E731
    out = {"kind": "code_cold" if cold else "code"}
    if cold:
        with tempfile.TemporaryDirectory() as tmp:
            sigs = Path(tmp) / "sigs.pkl"
            sigs.write_bytes(pickle.dumps(_kernel_signatures()))
            code = ("import pickle, sys; sys.path.insert(0, %r); from costs import _load; "
                    "print(_load(pickle.load(open(%r, 'rb'))))" % (str(Path(__file__).parent),
                                                                   str(sigs)))
            r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                               env={**__import__("os").environ, "NUMBA_CACHE_DIR": tmp})
            out["kernels_mb"] = json.loads(r.stdout.strip().splitlines()[-1])
        return out
    a = mib()
    import pymeshlab  # noqa: F401
    out["pymeshlab_mb"] = round(mib() - a, 1)
    out["kernels_mb"] = _load(_kernel_signatures())
    return out


def _load(sigs: dict) -> float:
    """Resident growth [MiB] of compiling (or loading from cache) ``sigs``' kernels."""
    from radiosity import memory
    from radiosity.hr import gather_kernels as k

    a = memory.resident_bytes()
    for name, ss in sigs.items():
        for sig in ss:
            getattr(k, name).compile(sig)
    return round((memory.resident_bytes() - a) / 2**20, 1)


def measure(kind: str, stage: str, quality: str) -> dict:
    if kind in ("code", "code_cold"):
        return measure_code(kind == "code_cold")
    import numpy as np

    from radiosity.hr import solve_indirect
    from radiosity.hr.mesh import build_solver_mesh
    from radiosity.quality import preset

    geometry, occ, direct = _scene(stage)
    n_tri = int(geometry.n_triangles)
    out = {"kind": kind, "stage": Path(stage).name, "triangles": n_tri}
    t0 = time.perf_counter()
    if kind == "mesh":
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        mesh = build_solver_mesh(geometry.to_scene(), target_patches=1000)
        after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        out.update(root_patches=len(mesh), peak_growth_mb=round((after - before) / 2**20, 1),
                   bytes_per_triangle=round((after - before) / max(n_tri, 1)))
    elif kind == "ray":
        from radiosity.hr.cluster import ClusterTree
        from radiosity.hr.elements import Elements
        from radiosity.hr.links import link_visibility

        mesh = build_solver_mesh(geometry.to_scene(), target_patches=1000)
        elem = Elements(mesh.tri, mesh.rho)
        k = elem.n_roots
        tree = ClusterTree(mesh.tri, elem.normal[:k], elem.area[:k])
        rng = np.random.default_rng(0)
        L, n = 1 << 14, 16
        recv, send = rng.integers(0, k, L), rng.integers(0, k, L)
        tracemalloc.start()
        link_visibility(elem, tree, recv, send, occ, n, rng)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        out.update(rays=L * n, peak_mb=round(peak / 2**20, 1), bytes_per_ray=round(peak / (L * n)))
    elif kind == "link":
        tracemalloc.start()
        sol = solve_indirect(geometry.to_scene(), direct, occ,
                             error_target=preset(quality).error_target, target_patches=1000)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        st = sol.stats
        out.update(root_patches=st.root_patches, elements=st.elements, links=st.links,
                   peak_mb=round(peak / 2**20, 1), bytes_per_link=round(peak / max(st.links, 1)),
                   links_per_patch=round(st.links / max(st.root_patches, 1)))
    out["seconds"] = round(time.perf_counter() - t0, 1)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stage")
    ap.add_argument("--quality", default="draft")
    ap.add_argument("--kinds", nargs="+", default=["ray", "mesh", "link"])
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(measure(args.one, args.stage, args.quality)))
        return 0
    for kind in args.kinds:
        r = subprocess.run([sys.executable, __file__, args.stage, "--one", kind, "--quality",
                            args.quality], capture_output=True, text=True)
        lines = (r.stdout.strip() or r.stderr.strip() or "(no output)").splitlines()
        print(lines[-1], flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
