"""Texel final gather speed: the current code against a baseline revision, in one run.

Solves a stage's indirect light once (``usdgonio solve``, in process), keeping the radiosity
solution and every lightmap's texels, then times on that same solution, interleaved, medians
over repeats:

* the exact point gather (``radiosity.hr.gather.gather``, the texel samples' default
  ``n_rays=4``) on random texels of the largest lightmap: CPU and wall microseconds per sample;
* the whole texel gather (``gather_texels``) of every lightmap, at the spacing the solve used:
  CPU and wall seconds and microseconds per texel, and how far the two disagree.

The baseline is the gather as it was at ``--baseline`` (a git revision; default the commit
before the gather split), loaded from ``git show`` into a throw-away module.

    python3 bench/solve/gather_speed.py stages/slater_room.usda [--repeats 3] [--points 2048]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
#: the last commit with the one-file numpy gather
BASELINE = "655a320"


def baseline_module(rev: str):
    """``radiosity/hr/gather.py`` at ``rev`` as a module of the package (relative imports)."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:radiosity/hr/gather.py"],
                         check=True, capture_output=True, text=True).stdout
    mod = types.ModuleType("radiosity.hr._gather_baseline")
    mod.__package__ = "radiosity.hr"
    mod.__file__ = f"<{rev}:radiosity/hr/gather.py>"
    exec(compile(src, mod.__file__, "exec"), mod.__dict__)
    return mod


def capture(stage: str, extra: list[str]):
    """Run ``usdgonio solve`` on ``stage``; return (solution, [texel gather calls])."""
    import radiosity.hr.texel_gather as tg
    from usdgonio.cli import main

    calls, orig = [], tg.gather_texels

    def spy(sol, p, n, rows, cols, group, spacing=8, **kw):
        calls.append(dict(sol=sol, p=p, n=n, rows=rows, cols=cols, group=group,
                          spacing=spacing))
        return orig(sol, p, n, rows, cols, group, spacing=spacing, **kw)

    tg.gather_texels = spy
    try:
        with tempfile.TemporaryDirectory() as tmp:
            try:
                main(["solve", stage, "-o", os.path.join(tmp, "out.usda"), "-q", *extra])
            except SystemExit as exc:
                if exc.code:
                    raise
    finally:
        tg.gather_texels = orig
    return calls[0]["sol"], calls


def timed(fn):
    c0, w0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c0, time.perf_counter() - w0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("stage")
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--solve-args", default="", help="extra usdgonio solve options")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    a = ap.parse_args(argv)
    from radiosity.hr import gather as cur
    from radiosity.hr.texel_gather import gather_texels

    old = baseline_module(a.baseline)
    sol, calls = capture(a.stage, a.solve_args.split())
    big = max(calls, key=lambda c: len(c["p"]))
    rng = np.random.default_rng(0)
    pick = rng.choice(len(big["p"]), min(a.points, len(big["p"])), replace=False)
    x, n = big["p"][pick], big["n"][pick]
    cur.gather(sol, x[:8], n[:8], n_rays=4)               # compile / load the kernels
    res = {"stage": a.stage, "baseline": a.baseline, "points": len(x), "load": os.getloadavg(),
           "texels": int(sum(len(c["p"]) for c in calls)), "exact": {}, "texel": {}}
    ex = {"old": [], "new": []}
    for _ in range(a.repeats):
        for name, mod in (("old", old), ("new", cur)):
            out, c, w = timed(lambda: mod.gather(sol, x, n, n_rays=4))
            ex[name].append((c, w, out))
    ref, new = ex["old"][0][2], ex["new"][0][2]
    res["exact"] = {name: {"cpu_us": 1e6 * float(np.median([c for c, _, _ in v])) / len(x),
                           "wall_us": 1e6 * float(np.median([w for _, w, _ in v])) / len(x)}
                    for name, v in ex.items()}
    res["exact"]["max_rel_diff"] = float(np.max(np.abs(new - ref) / np.maximum(ref, 1e-9)))
    tx = {"old": [], "new": []}
    for _ in range(a.repeats):
        # a baseline after the gather split (4931e00) has no gather_texels of its own: the
        # current one with the baseline's exact gather
        old_texels = getattr(old, "gather_texels", None) or (
            lambda *args, **kw: gather_texels(*args, exact=old.gather, **kw))
        for name, fn in (("old", old_texels), ("new", gather_texels)):
            tot_c = tot_w = 0.0
            outs = []
            for cl in calls:
                out, c, w = timed(lambda: fn(sol, cl["p"], cl["n"], cl["rows"], cl["cols"],
                                             cl["group"], spacing=cl["spacing"]))
                tot_c, tot_w = tot_c + c, tot_w + w
                outs.append(out)
            tx[name].append((tot_c, tot_w, np.concatenate(outs)))
    ref, new = tx["old"][0][2], tx["new"][0][2]
    T = res["texels"]
    res["texel"] = {name: {"cpu_s": float(np.median([c for c, _, _ in v])),
                           "wall_s": float(np.median([w for _, w, _ in v])),
                           "cpu_us_per_texel": 1e6 * float(np.median([c for c, _, _ in v])) / T}
                    for name, v in tx.items()}
    lit = ref > 1e-3 * np.median(ref)
    d = np.abs(new[lit] - ref[lit]) / ref[lit]
    res["texel"]["rel_diff_median_p95_max"] = [float(np.median(d)), float(np.percentile(d, 95)),
                                                float(d.max())]
    res["load_after"] = os.getloadavg()
    print(json.dumps(res, indent=1))
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
