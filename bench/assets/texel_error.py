"""The texel gather's error against an exact gather at every texel, on a captured solve.

    python bench/assets/texel_error.py OUT.pkl [--calls 1:9] [--max-texels 3000]
                                       [--retest-share none,0.005]

``OUT.pkl`` is a ``profile_gather.py capture``: the converged solution and each
:func:`radiosity.hr.texel_gather.gather_texels` call of the solve. For each selected call the
reference is :func:`radiosity.hr.gather.gather` with 8 shadow rays per sender at every texel
(at most ``--max-texels`` of them, a fixed random subset; cached beside the pickle, computed with
every blocked sender re-tested), and each variant (the gather's
:data:`~radiosity.hr.gather.RETEST_SHARE`) re-runs the call. The error of a texel is
``|texel - reference| / max(reference + direct, floor)``: of the total light it receives, as the
gather's tolerance counts it, ``floor`` the call's (the solve's surface floor). Printed per call
and in all: exact points, shadow rays, seconds, the error's mean / 95th / 99th percentile / max
and the share of texels over the call's tolerance. Buried texels (NaN) are left out.
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def _subset(c: dict) -> dict:
    """A call recorded with ``known`` texels: the unread texels alone (the gather's input)."""
    if "known" not in c["kw"]:
        return c
    kw = dict(c["kw"])
    u = np.isnan(kw.pop("known"))
    kw["direct"] = kw["direct"][u]
    return dict(c, kw=kw, **{k: c[k][u] for k in ("points", "normals", "rows", "cols", "group")})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pkl", type=Path)
    ap.add_argument("--calls", default="1:9")
    ap.add_argument("--max-texels", type=int, default=3000)
    ap.add_argument("--retest-share", default="none,0.005")
    args = ap.parse_args(argv)
    import radiosity.hr.gather as G
    from radiosity.compiled import enable
    from radiosity.hr.texel_gather import gather_texels

    enable()
    d = pickle.load(open(args.pkl, "rb"))
    sol, calls = d["solution"], [_subset(c) for c in d["calls"]]
    lo, _, hi = args.calls.partition(":")
    sel = (range(len(calls))[slice(int(lo) if lo else None, int(hi) if hi else None)]
           if ":" in args.calls else [int(a) for a in args.calls.split(",")])
    shares = [None if s == "none" else float(s) for s in args.retest_share.split(",")]
    cache = args.pkl.with_suffix(".ref")
    cache.mkdir(exist_ok=True)
    real = G.gather
    acc = {"pts": 0}

    def exact(s, x, n, **kw):
        acc["pts"] += len(x)
        return real(s, x, n, **kw)

    tot = {v: {"pts": 0, "rays": 0, "s": 0.0, "e": [], "over": 0} for v in shares}
    for i in sel:
        c = calls[i]
        kw = dict(c["kw"])
        T = len(c["points"])
        rng = np.random.default_rng(i)
        pick = (np.arange(T) if T <= args.max_texels
                else np.sort(rng.choice(T, args.max_texels, replace=False)))
        rf = cache / f"{i}_{args.max_texels}.npy"
        if rf.exists():
            ref = np.load(rf)
        else:
            G.RETEST_SHARE = None
            ref = real(sol, c["points"][pick], c["normals"][pick], n_rays=8)
            np.save(rf, ref)
        total = np.maximum(ref + kw["direct"][pick], kw.get("floor") or 1e-9)
        line = [f"{i:4d} {T:7d} texels"]
        for v in shares:
            G.RETEST_SHARE = v
            acc["pts"], r0, t = 0, sol.occluders.rays_cast, time.perf_counter()
            out = gather_texels(sol, c["points"], c["normals"], c["rows"], c["cols"], c["group"],
                                exact=exact, **kw)
            dt, rays = time.perf_counter() - t, sol.occluders.rays_cast - r0
            got = out[pick]
            ok = np.isfinite(got)
            e = np.abs(got[ok] - ref[ok]) / total[ok]
            t_ = tot[v]
            t_["pts"] += acc["pts"]
            t_["rays"] += rays
            t_["s"] += dt
            t_["e"].append(e)
            t_["over"] += int((e > kw.get("tolerance", 0.01)).sum())
            line.append(f"| share {v}: {acc['pts']} pts {rays / 1e6:.1f} M rays {dt:.1f} s, "
                        f"err mean {e.mean():.4f} p95 {np.percentile(e, 95):.4f} "
                        f"max {e.max():.4f}")
        print(" ".join(line), flush=True)
    for v in shares:
        t_ = tot[v]
        e = np.concatenate(t_["e"])
        print(f"all, retest share {v}: {t_['pts']} exact points, {t_['rays'] / 1e6:.1f} M rays, "
              f"{t_['s']:.1f} s; error of the total: mean {e.mean():.4f}, "
              f"p95 {np.percentile(e, 95):.4f}, p99 {np.percentile(e, 99):.4f}, "
              f"max {e.max():.4f}, over the tolerance {t_['over'] / len(e):.3f} ({len(e)} texels)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
