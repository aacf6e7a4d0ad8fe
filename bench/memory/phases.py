"""Where a solve's peak resident memory is reached: RSS sampled per phase, with the Python stack
of the solving thread each time the high-water mark rises.

    prlimit --as=$((8<<30)) python bench/memory/phases.py STAGE [--every 0.05] [--bounces 1]
                                                            [--json out.json] [-- solve args]

Runs :func:`usdgonio.solve.solve` in this process at default quality. A sampler thread reads
the resident memory (``/proc/self/statm``) every ``--every`` seconds; whenever it exceeds the
previous maximum by more than ``--step`` MB it records the phase and note of the last progress
message and the main thread's innermost frames. Printed: per phase (and note) its peak and the
resident memory on entry; the stacks at the last rises, so the allocation that set the peak is
named. ``VmHWM`` is printed too (the kernel's exact mark; sampling can miss a short spike).
Stopped by SIGTERM (``timeout 600 python3 ...``) or by the solve's error, it prints what it
sampled until then.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stage", type=Path)
    ap.add_argument("--every", type=float, default=0.05, help="sampling period [s]")
    ap.add_argument("--step", type=float, default=20.0, help="MB rise that records a stack")
    ap.add_argument("--bounces", type=int, default=1)
    ap.add_argument("--quality", default="default")
    ap.add_argument("--sensors", type=Path, default=None, help="a sensors CSV (BRIEF section 5)")
    ap.add_argument("--sensors-out", type=Path, default=None, help="keep the results CSV here")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    from radiosity.memory import peak_resident_bytes, resident_bytes
    from usdgonio.solve import SolveOptions, solve

    mb = 1.0 / 2**20
    t0 = time.perf_counter()
    state = {"phase": "start", "entry": {}, "peak": {}, "rises": [], "stop": False}
    main_id = threading.get_ident()

    def where():
        return (f"{state['phase']}" + (f": {state['note']}" if state.get("note") else ""))

    def progress(phase, done, total, note=None):
        key = f"{phase}" + (f": {note}" if note else "")
        state["phase"], state["note"] = phase, note
        state["entry"].setdefault(key, resident_bytes() * mb)

    progress.note = lambda note: progress(state["phase"], 0, 0, note)

    def sample():
        mark = 0.0  # the last recorded rise: a slow climb in steps below --step is recorded too
        while not state["stop"]:
            rss = resident_bytes() * mb
            key = where()
            state["peak"][key] = max(state["peak"].get(key, 0.0), rss)
            if rss > mark + args.step:
                mark = rss
                frame = sys._current_frames().get(main_id)
                stack = traceback.extract_stack(frame)[-8:] if frame else []
                state["rises"].append({"t": round(time.perf_counter() - t0, 2),
                                       "rss_mb": round(rss, 1), "where": key,
                                       "stack": [f"{Path(f.filename).name}:{f.lineno} {f.name}"
                                                 for f in stack]})
            time.sleep(args.every)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    with tempfile.TemporaryDirectory() as tmp:
        opts = SolveOptions(quality=args.quality, bounces=args.bounces)
        if args.sensors:
            opts.sensors = args.sensors
            opts.sensors_out = args.sensors_out or Path(tmp) / "sensors_out.csv"
        # a SIGTERM (``timeout``) stops the solve where it is; what was sampled is still printed
        signal.signal(signal.SIGTERM, _interrupt)
        try:
            res = solve(args.stage, Path(tmp) / "baked.usda", opts, progress)
        except (KeyboardInterrupt, Exception) as exc:  # noqa: BLE001 - the bench reports it
            res = None
            print(f"stopped after {time.perf_counter() - t0:.1f} s in {where()}: "
                  f"{type(exc).__name__} {exc}")
    state["stop"] = True
    sampler.join()
    report = res.report if res is not None else {"seconds": {}}
    out = {"seconds": {k: round(v, 1) for k, v in report["seconds"].items()},
           "vmhwm_mb": round(peak_resident_bytes() * mb, 1),
           "phases": [{"where": k, "entry_mb": round(state["entry"].get(k, 0.0), 1),
                       "peak_mb": round(v, 1)} for k, v in state["peak"].items()],
           "rises": state["rises"],
           "memory": report.get("memory_plan") or report.get("memory"),
           "indirect": {k: report.get("indirect", {}).get(k)
                        for k in ("elements", "links", "error_estimate", "stop_reason")}}
    for p in out["phases"]:
        print(f"{p['entry_mb']:8.0f} -> {p['peak_mb']:8.0f} MB  {p['where']}")
    for r in out["rises"][-6:]:
        print(f"{r['t']:8.1f} s {r['rss_mb']:8.0f} MB  {r['where']}")
        for s in r["stack"]:
            print(f"            {s}")
    print(f"VmHWM {out['vmhwm_mb']:.0f} MB; {out['seconds']}; {out['indirect']}")
    if args.json:
        from radiosity.atomic import atomic_open

        with atomic_open(args.json) as f:
            f.write(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
