"""The texel gather of a solve, mesh by mesh: capture its inputs once, then time and profile it.

    prlimit --as=$((8<<30)) python bench/assets/profile_gather.py capture STAGE OUT.pkl
                                                                 [--memory-limit GB]
    python bench/assets/profile_gather.py run OUT.pkl [--meshes 0:20] [--profile prof.pstats]
                                                     [--top 40] [--json out.json]

``capture`` runs ``usdgonio solve`` at default quality with interreflection, but every
:func:`radiosity.hr.texel_gather.gather_texels` call only records its arguments (the gather is
skipped), then pickles the converged solution and those calls: the texel gather can then be
re-run in seconds instead of re-solving the hierarchy (minutes on ``dirty_1e6``).

``run`` loads the pickle and runs the recorded calls (all, or the ``--meshes`` slice), each one
timed (wall and CPU), with the time in the exact gather (:func:`radiosity.hr.gather.gather`),
the number of exact-gather calls and points, and everything else (the lattice, its refinement,
the interpolation and its rays) per call; ``--profile`` writes a cProfile of the whole. Results
are deterministic: ``--json`` writes each call's texel values' checksum too, so two versions of
the code can be compared on the same inputs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pickle
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def _cpu() -> float:
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def capture(stage: Path, out: Path, memory_limit: float | None) -> int:
    import radiosity.hr as hr
    import radiosity.hr.texel_gather as tg
    import radiosity.hr.texel_read as tr
    import usdgonio.solve as us
    from usdgonio.solve import SolveOptions, solve

    calls, sols, reads, bakes = [], [], [], []
    real_solve, real_read, real_indirect = hr.solve_indirect, tr.read_solution, us.compute_indirect

    def compute_indirect(bake, *a, **kw):
        bakes.append(bake)
        return real_indirect(bake, *a, **kw)

    def read_solution(sol, points, normals, direct, *a, **kw):
        # the whole face as read: the texels read and their values, for runs that give them
        # to the gather as samples
        h, ok = real_read(sol, points, normals, direct, *a, **kw)
        mb = next(m for m in bakes[-1].meshes if m.texels.position is points)
        reads.append(dict(points=np.array(points), normals=np.array(normals),
                          direct=np.array(direct), h=np.array(h), read=np.array(ok),
                          rows=np.array(mb.texels.rows), cols=np.array(mb.texels.cols),
                          group=np.asarray(mb.atlas.chart_of_triangle)[mb.texels.triangle]))
        return h, ok

    def solve_indirect(*a, **kw):
        sols.append(real_solve(*a, **kw))
        return sols[-1]

    def gather_texels(sol, points, normals, rows, cols, group, **kw):
        kw.pop("exact", None)                   # the local gather when re-run
        calls.append(dict(face=reads[-1] if reads else None, points=np.array(points), normals=np.array(normals),
                          rows=np.array(rows), cols=np.array(cols), group=np.array(group),
                          kw={k: (np.array(v) if isinstance(v, np.ndarray) else v)
                              for k, v in kw.items()}))
        return np.zeros(len(points))

    hr.solve_indirect, tg.gather_texels, tr.read_solution = (solve_indirect, gather_texels,
                                                              read_solution)
    us.compute_indirect = compute_indirect
    opts = dict(bounces=1)
    if memory_limit is not None:
        opts["memory_limit"] = memory_limit
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        solve(stage, Path(tmp) / "baked.usda", SolveOptions(**opts))
    print(f"solved in {time.perf_counter() - t0:.1f} s; {len(calls)} texel-gather calls, "
          f"{sum(len(c['points']) for c in calls)} texels", flush=True)
    with open(out, "wb") as f:
        pickle.dump({"stage": str(stage), "solution": sols[-1], "calls": calls}, f,
                    protocol=pickle.HIGHEST_PROTOCOL)
    return 0


def run(pkl: Path, meshes: str, profile: Path | None, top: int, out_json: Path | None,
        pattern_mb: float | None = None) -> int:
    import radiosity.hr.gather as point
    from radiosity.compiled import enable
    from radiosity.hr.texel_gather import gather_texels
    from radiosity.memory import peak_resident_bytes

    enable()                                    # as a lightmap solve does before its bake
    with open(pkl, "rb") as f:
        data = pickle.load(f)
    sol, calls = data["solution"], data["calls"]
    if pattern_mb is not None:                  # 0: no sender patterns kept (as before)
        point.PATTERN_CACHE_BYTES = int(pattern_mb * (1 << 20))
    rays0 = sol.occluders.rays_cast
    lo, _, hi = meshes.partition(":")
    sel = range(len(calls))[slice(int(lo) if lo else None, int(hi) if hi else None)]
    acc = {"exact_s": 0.0, "exact_calls": 0, "exact_points": 0}
    real = point.gather

    def exact(s, x, n, **kw):
        t = time.perf_counter()
        try:
            return real(s, x, n, **kw)
        finally:
            acc["exact_s"] += time.perf_counter() - t
            acc["exact_calls"] += 1
            acc["exact_points"] += len(x)

    prof = None
    if profile is not None:
        import cProfile

        prof = cProfile.Profile()
        prof.enable()
    rows, digest = [], hashlib.sha256()
    T0, C0 = time.perf_counter(), _cpu()
    for i in sel:
        c = calls[i]
        a0 = dict(acc)
        t, cpu = time.perf_counter(), _cpu()
        info = {}
        v = gather_texels(sol, c["points"], c["normals"], c["rows"], c["cols"], c["group"],
                          exact=exact, info=info, **c["kw"])
        wall, cpu = time.perf_counter() - t, _cpu() - cpu
        h = hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()[:16]
        digest.update(h.encode())
        ex = acc["exact_s"] - a0["exact_s"]
        rows.append(dict(call=i, texels=len(c["points"]), wall_s=round(wall, 4),
                         cpu_s=round(cpu, 4), exact_s=round(ex, 4), other_s=round(wall - ex, 4),
                         exact_calls=acc["exact_calls"] - a0["exact_calls"],
                         exact_points=acc["exact_points"] - a0["exact_points"],
                         samples=info.get("samples"), rays=info.get("rays"), sha=h))
    wall, cpu = time.perf_counter() - T0, _cpu() - C0
    if prof is not None:
        prof.disable()
        prof.dump_stats(profile)
    print(f"{'call':>5} {'texels':>8} {'wall s':>8} {'exact s':>8} {'other s':>8} "
          f"{'calls':>6} {'points':>7}")
    for r in rows:
        print(f"{r['call']:5d} {r['texels']:8d} {r['wall_s']:8.3f} {r['exact_s']:8.3f} "
              f"{r['other_s']:8.3f} {r['exact_calls']:6d} {r['exact_points']:7d}")
    tot = {k: round(sum(r[k] for r in rows), 3) for k in
           ("texels", "wall_s", "exact_s", "other_s", "exact_calls", "exact_points")}
    st = sol.senders
    tot.update(rays=sol.occluders.rays_cast - rays0, pattern_hits=st.pattern_hits,
               pattern_misses=st.pattern_misses)
    print(f"total: {tot}; {wall:.1f} s wall, {cpu:.1f} s CPU, peak "
          f"{peak_resident_bytes() / 2**20:.0f} MB; digest {digest.hexdigest()[:16]}")
    if out_json is not None:
        out_json.write_text(json.dumps({"calls": rows, "total": tot, "wall_s": wall,
                                        "cpu_s": cpu, "digest": digest.hexdigest()}, indent=1))
    if prof is not None:
        import pstats

        st = pstats.Stats(str(profile))
        st.sort_stats("cumulative").print_stats(top)
        st.sort_stats("tottime").print_stats(top)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("capture")
    c.add_argument("stage", type=Path)
    c.add_argument("out", type=Path)
    c.add_argument("--memory-limit", type=float, default=None)
    r = sub.add_parser("run")
    r.add_argument("pkl", type=Path)
    r.add_argument("--meshes", default=":")
    r.add_argument("--profile", type=Path, default=None)
    r.add_argument("--top", type=int, default=40)
    r.add_argument("--json", type=Path, default=None)
    r.add_argument("--pattern-cache-mb", type=float, default=None,
                   help="the sender pattern cache's size (0: none kept)")
    args = ap.parse_args(argv)
    if args.cmd == "capture":
        return capture(args.stage, args.out, args.memory_limit)
    return run(args.pkl, args.meshes, args.profile, args.top, args.json,
               args.pattern_cache_mb)


if __name__ == "__main__":
    sys.exit(main())
