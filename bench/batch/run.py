"""bench/batch: ``usdgonio batch`` against one-by-one ``usdgonio solve``, and the final gather
split across Dask workers against the local one.

    python3 bench/batch/run.py [--texel-size 0.1] [--gather-texel-size 0.04] [--repeats 1]

1. **Jobs per hour.** The three example stages x seeds 0 and 1 (6 jobs, ``--quality draft``):
   (a) six ``usdgonio solve`` processes one after the other (each pays the start-up), (b) one
   ``usdgonio batch`` process on a LocalCluster of 2 workers (start-up paid once per worker),
   both timed end to end (wall clock, cluster start included), interleaved per repeat. The
   outputs of (a) and (b) are compared byte for byte (EXRs and sensors-free stages: the EXRs).
2. **Split gather.** ``stages/room_downlight.usda`` at draft quality and a finer texel size, solved
   in this process with the local gather and with ``SolveOptions.scheduler`` on a warmed
   2-worker LocalCluster, interleaved: time of the indirect phase, bytes of the solution shipped
   (pickled size x workers), time to ship it, and whether the EXRs are identical.

Writes ``bench/batch/results.json`` and prints a summary; the load (``uptime``) is recorded,
since the machine is shared.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
STAGES = ["room_downlight", "office", "slater_room"]
SEEDS = [0, 1]


def _load() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def _exr_digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*.exr"))}


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT))


def one_by_one(work: Path, texel: float) -> tuple[float, dict]:
    out = work / "plain"
    t0 = time.perf_counter()
    digests = {}
    for stage in STAGES:
        for seed in SEEDS:
            name = f"{stage}-s{seed}"
            subprocess.run([sys.executable, "-m", "usdgonio", "solve",
                            str(ROOT / "stages" / f"{stage}.usda"), "-o",
                            str(out / name / f"{name}.usda"), "--quality", "draft",
                            "--texel-size", str(texel), "--seed", str(seed), "-q"],
                           check=True, capture_output=True, env=_env())
            digests[name] = _exr_digests(out / name)
    return time.perf_counter() - t0, digests


def batch(work: Path, texel: float) -> tuple[float, dict, dict]:
    jobs = work / "jobs.toml"
    text = f'[options]\nquality = "draft"\ntexel_size = {texel}\n\n'
    for stage in STAGES:
        for seed in SEEDS:
            text += (f'[[job]]\nstage = "{ROOT / "stages" / f"{stage}.usda"}"\n'
                     f'name = "{stage}-s{seed}"\nseed = {seed}\n\n')
    jobs.write_text(text)
    out = work / "batch"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "usdgonio", "batch", str(jobs), "-o", str(out),
                    "--workers", "2", "-q"], check=True, capture_output=True, env=_env())
    wall = time.perf_counter() - t0
    record = json.loads((out / "batch.json").read_text())
    digests = {j["job"]: _exr_digests(out / j["job"]) for j in record["jobs"]}
    return wall, digests, record


def split_gather(work: Path, texel: float, repeats: int) -> dict:
    import usdgonio  # noqa: F401
    from usdgonio.batch import dask_client
    from usdgonio import dgather
    from usdgonio.solve import SolveOptions, solve

    sizes = {}
    original = dgather.SplitGather.__init__

    def measuring_init(self, client, sol, *a, **k):
        original(self, client, sol, *a, **k)
        sizes["solution_bytes"] = len(pickle.dumps(sol, protocol=pickle.HIGHEST_PROTOCOL))

    dgather.SplitGather.__init__ = measuring_init
    rows = []
    with dask_client(workers=2) as client:
        # warm the workers: import the solver once per worker (what a long-lived cluster has)
        client.run(lambda: __import__("radiosity.hr.gather") and None)
        address = client.scheduler.address
        for r in range(repeats):
            for mode, scheduler in (("local", None), ("split", address)):
                o = work / f"gather-{mode}-{r}"
                o.mkdir(parents=True)
                t0 = time.perf_counter()
                res = solve(ROOT / "stages" / "room_downlight.usda", o / "room.usda",
                            SolveOptions(quality="draft", texel_size=texel, scheduler=scheduler))
                row = {"mode": mode, "repeat": r, "total_s": time.perf_counter() - t0,
                       "indirect_s": res.report["seconds"]["indirect"],
                       "texels": res.report["texels"],
                       "exr": _exr_digests(o)}
                sg = res.report["indirect"].get("split_gather")
                if sg:
                    row.update(sg)
                    row["shipped_bytes"] = sizes["solution_bytes"] * sg["workers"]
                rows.append(row)
                print(f"  gather {mode} r{r}: indirect {row['indirect_s']:.1f} s, "
                      f"total {row['total_s']:.1f} s", flush=True)
    dgather.SplitGather.__init__ = original
    return {"rows": rows, "identical": len({json.dumps(r["exr"], sort_keys=True)
                                            for r in rows}) == 1}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--texel-size", type=float, default=0.1)
    ap.add_argument("--gather-texel-size", type=float, default=0.04)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--skip-jobs", action="store_true")
    ap.add_argument("--skip-gather", action="store_true")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    results = {"load_before": _load(), "texel_size": args.texel_size,
               "gather_texel_size": args.gather_texel_size, "jobs": len(STAGES) * len(SEEDS)}
    try:
        if not args.skip_jobs:
            runs = []
            for r in range(args.repeats):
                for mode in (("plain", "batch") if r % 2 == 0 else ("batch", "plain")):
                    w = work / f"jobs-{r}-{mode}"
                    w.mkdir()
                    if mode == "plain":
                        wall, dig = one_by_one(w, args.texel_size)
                        runs.append({"mode": "plain", "repeat": r, "wall_s": wall, "exr": dig})
                    else:
                        wall, dig, rec = batch(w, args.texel_size)
                        runs.append({"mode": "batch", "repeat": r, "wall_s": wall, "exr": dig,
                                     "jobs_s": {j["job"]: j["seconds"] for j in rec["jobs"]},
                                     "failed": rec["failed"]})
                    print(f"  {mode} r{r}: {wall:.1f} s", flush=True)
            plain = sorted(x["wall_s"] for x in runs if x["mode"] == "plain")
            bat = sorted(x["wall_s"] for x in runs if x["mode"] == "batch")
            n = results["jobs"]
            results["jobs_per_hour"] = {"plain": 3600 * n / plain[len(plain) // 2],
                                        "batch": 3600 * n / bat[len(bat) // 2]}
            results["speedup"] = plain[len(plain) // 2] / bat[len(bat) // 2]
            results["identical_outputs"] = len({json.dumps(x["exr"], sort_keys=True)
                                                for x in runs}) == 1
            results["job_runs"] = [{k: v for k, v in x.items() if k != "exr"} for x in runs]
        if not args.skip_gather:
            g = split_gather(work, args.gather_texel_size, args.repeats)
            loc = sorted(r["indirect_s"] for r in g["rows"] if r["mode"] == "local")
            spl = sorted(r["indirect_s"] for r in g["rows"] if r["mode"] == "split")
            results["gather"] = {"identical": g["identical"],
                                 "indirect_local_s": loc[len(loc) // 2],
                                 "indirect_split_s": spl[len(spl) // 2],
                                 "speedup": loc[len(loc) // 2] / spl[len(spl) // 2],
                                 "rows": [{k: v for k, v in r.items() if k != "exr"}
                                          for r in g["rows"]]}
    finally:
        results["load_after"] = _load()
        shutil.rmtree(work, ignore_errors=True)
    out = Path(__file__).with_name("results.json")
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps({k: v for k, v in results.items() if k not in ("job_runs",)}, indent=2))


if __name__ == "__main__":
    main()
