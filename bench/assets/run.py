"""Time every phase of ``usdgonio solve`` and its peak memory on the ``bench/assets`` stages.

    python bench/assets/run.py [--scenes DIR] [--only dirty_1e6,teapot] [--bounces 0,1]
                               [--memory-cap-gb 8] [--memory-limit GB] [--tag NAME]
                               [--timeout S] [--logs DIR]

Each solve is its own child process, ``prlimit --as=<cap>`` (8 GB by default), one at a time,
default quality (``--memory-limit`` passed to the solve: its own memory plan). Phase times come from the solve's ``--report`` JSON (``seconds``, and the
bake's sub-phases ``bake_seconds``); the peak memory is the child's ``ru_maxrss`` (``os.wait4``),
so it counts everything the solve allocated, native libraries included. A solve that fails is
recorded with its exit status and last stderr line. The machine's load (``/proc/loadavg``) is
recorded before and after each solve: the box is shared, and its 2 cores are the whole machine.

Writes ``results.json`` (all runs, appended per tag) and ``results.md`` (a table per tag) here.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
BAKE_PHASES = ("occluders", "atlas", "texels", "direct", "shadow edges", "gutters")
PHASES = ("read", "lights", "sensors", "bake", "direct", "indirect", "compose", "write")


def loadavg() -> float:
    with open("/proc/loadavg", encoding="ascii") as f:
        return float(f.read().split()[0])


def run_one(stage: Path, bounces: int, cap_gb: float, work: Path,
            memory_limit: float | None = None, timeout: float | None = None,
            log: Path | None = None) -> dict:
    """One solve under the memory cap (and ``--memory-limit``, if given); returns its record.
    ``timeout`` [s]: the solve is stopped (SIGTERM) after that long, its last progress line
    recorded; ``log``: its stderr (the progress lines) is kept there."""
    out = work / f"{stage.stem}_b{bounces}.usda"
    report = work / f"{stage.stem}_b{bounces}.json"
    cmd = ["prlimit", f"--as={int(cap_gb * (1 << 30))}", sys.executable, "-m", "usdgonio",
           "solve", str(stage), "-o", str(out), "--report", str(report), "--bounces",
           str(bounces)] + ([] if memory_limit is None else
                                  ["--memory-limit", f"{memory_limit:g}"])
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    load0 = loadavg()
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=env)
        timer = None
        if timeout:
            import threading

            timer = threading.Timer(timeout, proc.terminate)
            timer.start()
        _, status, usage = os.wait4(proc.pid, 0)
        if timer is not None:
            timer.cancel()
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        err.seek(0)
        text = err.read().decode(errors="replace")
        if log is not None:
            log.write_text(text)
        tail = [ln for ln in text.splitlines() if ln.strip()]
    rec = {"stage": stage.name, "bounces": bounces, "exit": proc.returncode,
           "wall_s": round(wall, 2), "peak_mb": round(usage.ru_maxrss / 1024.0, 1),
           "cpu_s": round(usage.ru_utime + usage.ru_stime, 2), "load_before": load0,
           "load_after": loadavg(), "cap_gb": cap_gb, "memory_limit_gb": memory_limit}
    if proc.returncode == 0 and report.exists():
        r = json.loads(report.read_text())
        rec.update(triangles=r["triangles"], meshes=r["meshes"], texels=r["texels"],
                   seconds=r["seconds"], bake_seconds=r["bake_seconds"],
                   messages=r.get("messages", []), indirect=r.get("indirect", {}),
                   illuminance_lux=r.get("illuminance_lux", {}), memory=r.get("memory", {}))
    else:
        rec["error"] = tail[-1] if tail else ""
    return rec


def table(runs: list[dict]) -> str:
    head = ["stage", "bounces", "triangles", "texels", *PHASES, "total s", "CPU s", "peak MB",
            "load", "bake: " + " / ".join(BAKE_PHASES)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in runs:
        if r["exit"] != 0:
            lines.append(f"| {r['stage']} | {r['bounces']} | | | failed (exit {r['exit']}, "
                         f"{r['wall_s']} s wall, {r['cpu_s']} s CPU, peak {r['peak_mb']:.0f} MB, "
                         f"load {r['load_before']:.1f}-{r['load_after']:.1f}): "
                         f"{r.get('error', '')} |")
            continue
        s, b = r["seconds"], r["bake_seconds"]
        cells = [r["stage"], str(r["bounces"]), f"{r['triangles']:,}", f"{r['texels']:,}",
                 *(f"{s.get(p, 0):.1f}" for p in PHASES), f"{s['total']:.1f}", f"{r['cpu_s']:.1f}",
                 f"{r['peak_mb']:.0f}", f"{r['load_before']:.1f}-{r['load_after']:.1f}",
                 " / ".join(f"{b.get(p, 0):.1f}" for p in BAKE_PHASES)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=Path, default=HERE / "scenes")
    ap.add_argument("--only", default="", help="comma-separated stage stems (default: all)")
    ap.add_argument("--bounces", default="0,1")
    ap.add_argument("--memory-cap-gb", type=float, default=8.0)
    ap.add_argument("--memory-limit", type=float, default=None,
                    help="passed to the solve as --memory-limit GB (default: its own plan)")
    ap.add_argument("--tag", default=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    ap.add_argument("--timeout", type=float, default=None,
                    help="stop a solve after this many seconds (its last progress line kept)")
    ap.add_argument("--logs", type=Path, default=None,
                    help="keep each solve's progress lines (stderr) in this directory")
    args = ap.parse_args(argv)
    if args.logs is not None:
        args.logs.mkdir(parents=True, exist_ok=True)
    stages = sorted(p for p in args.scenes.glob("*.usd*") if "_props" not in p.stem)
    if args.only:
        want = args.only.split(",")
        stages = [p for p in stages if p.stem in want]
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_assets_") as tmp:
        for stage in stages:
            for b in (int(x) for x in args.bounces.split(",")):
                log = None if args.logs is None else args.logs / f"{stage.stem}_b{b}.log"
                rec = run_one(stage, b, args.memory_cap_gb, Path(tmp), args.memory_limit,
                              args.timeout, log)
                rec["tag"] = args.tag
                print(json.dumps(rec), flush=True)
                runs.append(rec)
    res = HERE / "results.json"
    old = json.loads(res.read_text()) if res.exists() else []
    from radiosity.atomic import atomic_open

    with atomic_open(res) as f:
        f.write(json.dumps(old + runs, indent=1) + "\n")
    md = HERE / "results.md"
    text = md.read_text() if md.exists() else "# bench/assets results\n"
    info = (f"\n## {args.tag}\n\n{os.cpu_count()} cores, memory cap {args.memory_cap_gb:g} GB "
            f"(prlimit --as), default quality, one solve at a time; times in s from the "
            f"report, peak = child ru_maxrss; load = 1-min load average before-after.\n\n")
    with atomic_open(md) as f:
        f.write(text + info + table(runs) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
