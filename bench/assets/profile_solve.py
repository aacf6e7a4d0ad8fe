"""Profile a whole ``usdgonio solve`` (cProfile), phase by phase, also when stopped early.

    prlimit --as=$((8<<30)) python bench/assets/profile_solve.py STAGE [--top 40] [--bounces 1]
                                                                [--out prof.pstats]
                                                                [--memory-limit GB] [--no-profile]

Runs :func:`usdgonio.solve.solve` at default quality under cProfile. Every progress message is
logged with the wall and CPU seconds since the start (``resource.getrusage``: CPU is what a
shared machine's load does not inflate), so each phase's share shows. ``SIGTERM`` or ``SIGINT``
(also in a background job) stops the solve and still prints and writes the profile of what ran.
``--no-profile``: the progress log alone (resident and peak memory on every line), without
cProfile's overhead -- the wall and peak of a solve as the user runs it.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import resource
import signal
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def _cpu() -> float:
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stage", type=Path)
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--bounces", type=int, default=1)
    ap.add_argument("--quality", default="default")
    ap.add_argument("--out", type=Path, default=None, help="also write the pstats here")
    ap.add_argument("--memory-limit", type=float, default=None, help="the solve's, GB")
    ap.add_argument("--no-profile", action="store_true")
    args = ap.parse_args(argv)
    from radiosity.memory import peak_resident_bytes, resident_bytes
    from usdgonio.solve import SolveOptions, solve

    def stop(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    t0, c0, last = time.perf_counter(), _cpu(), [None, None]

    def progress(phase, done, total, note=None):
        key = (phase, note)
        if key != last[0] or (done, total) != last[1]:
            last[1] = (done, total)
            last[0] = key
            print(f"{time.perf_counter() - t0:8.1f} s wall {_cpu() - c0:8.1f} s cpu "
                  f"{resident_bytes() / 2**20:6.0f} MB res {peak_resident_bytes() / 2**20:6.0f} MB"
                  f" peak  {phase} {done}/{total}"
                  f"{': ' + note if note else ''}", flush=True)

    progress.note = lambda note: progress(last[0][0] if last[0] else "?", 0, 0, note)
    prof = cProfile.Profile()
    opts = SolveOptions(quality=args.quality, bounces=args.bounces,
                        **({} if args.memory_limit is None else
                           {"memory_limit": args.memory_limit}))
    with tempfile.TemporaryDirectory() as tmp:
        if not args.no_profile:
            prof.enable()
        try:
            res = solve(args.stage, Path(tmp) / "baked.usda", opts, progress)
            print({k: round(v, 1) for k, v in res.report["seconds"].items()})
            print("bake", res.report.get("bake_seconds"))
        except KeyboardInterrupt as exc:
            print(f"stopped ({exc})")
        finally:
            prof.disable()
    print(f"{time.perf_counter() - t0:.1f} s wall, {_cpu() - c0:.1f} s cpu, peak "
          f"{peak_resident_bytes() / 2**20:.0f} MB", flush=True)
    if args.no_profile:
        return 0
    if args.out:
        prof.dump_stats(args.out)
    st = pstats.Stats(prof)
    st.sort_stats("cumulative").print_stats(args.top)
    st.sort_stats("tottime").print_stats(args.top)
    return 0


if __name__ == "__main__":
    sys.exit(main())
