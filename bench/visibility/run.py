"""Visibility throughput on the rays a solve really casts: the project's path against raw embreex.

    prlimit --as=$((4<<30)) python3 bench/visibility/run.py record [--out /tmp/vis_rays.pkl]
    prlimit --as=$((4<<30)) python3 bench/visibility/run.py time [--rays /tmp/vis_rays.pkl]
        [--repeats 5] [--baseline /work/main] [--numba | --both]

``record`` runs ``usdgonio solve`` in this process at ``--quality draft`` (direct light only on
``stages/slater_room.usda`` and ``stages/room_downlight.usda``; then room_downlight with
interreflection, stopped once the gather's shadow segments are caught) with the two visibility entry
points, :meth:`~radiosity.visibility.Occluders.occluded` and ``intersect``, wrapped **here** (the
package is not patched): every call's arguments, its caller (direct light / link visibility /
gather segments / other) and its answer are pickled with its :class:`Occluders` (up to
``--cap`` rays per caller).

``record`` also stores, per call, which preparation it took in its solve (the numpy form, or the
compiled one once numba is loaded: ``radiosity.visibility._preparation``); the lightmap solve with
interreflection loads numba before its bake (``usdgonio.solve.gather_compiled``), so its direct
light is a caller of its own (``room_downlight+indirect direct``).

``time`` replays them, each caller in the form its solve used (the numpy form's callers first,
then numba is loaded and the compiled ones are timed and their answers checked again); ``--both``
times every caller in both forms, ``--numba`` all in the compiled one. Per call, (a) the project's path: the recorded call, from its inputs
(points, normals, light position or segment endpoints) to the boolean answer; (b) raw embreex:
``EmbreeScene.run`` on the very float32 rays (origin, direction, tfar) that (a) hands to Embree,
caught once through a proxy scene, stored contiguous, split in two halves over a persistent
2-thread pool (the project's thread count). Rounds alternate (a) / (b); per caller, rays/s of
both from the median round and the median per-round ratio (b's time / a's time), with the load
average. ``time`` also checks that every answer equals the recorded one (bit-identical flags on
the same rays), so recording on main and timing on a branch compares the two implementations.
``--baseline CHECKOUT`` also times that checkout's ``radiosity/visibility.py`` (loaded from its
file, the same Embree scenes rebuilt from each :class:`Occluders`' state) in the same rounds, so
before and after are measured in one run.
"""

from __future__ import annotations

import argparse
import os
import pickle
import statistics
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from radiosity import visibility  # noqa: E402
from radiosity.visibility import Occluders  # noqa: E402

CATEGORIES = {  # caller module -> category
    "radiosity.bake": "direct", "radiosity.direct": "direct", "radiosity.area": "direct",
    "radiosity.emissive": "direct", "radiosity.dome": "direct",
    "radiosity.hr.links": "links", "radiosity.hr.gather": "gather",
}


class _Stop(Exception):
    """Every caller's cap is reached: the solve can stop."""


def _caller() -> str:
    f = sys._getframe(2)
    while f is not None and f.f_globals.get("__name__") == "radiosity.visibility":
        f = f.f_back
    name = f.f_globals.get("__name__", "?") if f is not None else "?"
    return CATEGORIES.get(name, f"other:{name}")


class Recorder:
    """Wraps the class's entry points for the duration of a ``with`` block (bench only)."""

    def __init__(self, cap: int, stop_when: set[str] | None = None):
        self.cap, self.stop_when = cap, stop_when or set()
        self.calls: list[tuple] = []
        self.rays: dict[str, int] = {}

    def __enter__(self):
        self._orig = {m: getattr(Occluders, m) for m in ("occluded", "intersect")}
        for m, fn in self._orig.items():
            setattr(Occluders, m, self._wrap(m, fn))
        return self

    def __exit__(self, *exc):
        for m, fn in self._orig.items():
            setattr(Occluders, m, fn)
        return exc[0] is _Stop

    def _wrap(self, method, fn):
        rec = self

        def wrapped(occ, *args, **kw):
            out = fn(occ, *args, **kw)
            tag = _caller()
            k = len(np.asarray(args[0]).reshape(-1, 3))
            if rec.rays.get(tag, 0) < rec.cap and k:
                copy = lambda a: np.array(a) if isinstance(a, np.ndarray) else a  # noqa: E731
                rec.calls.append((tag, method, occ, tuple(copy(a) for a in args),
                                  {key: copy(v) for key, v in kw.items()}, copy(out),
                                  visibility._preparation(k) is not visibility._prepare_numpy))
                rec.rays[tag] = rec.rays.get(tag, 0) + k
            if rec.stop_when and all(rec.rays.get(t, 0) >= rec.cap for t in rec.stop_when):
                raise _Stop
            return out
        return wrapped


def _solve(stage: str, out_dir: str, *extra: str) -> None:
    from usdgonio.cli import cli
    try:
        cli.main(["solve", str(ROOT / "stages" / stage), "-o", f"{out_dir}/out.usda",
                  "--quality", "draft", "-q", *extra], standalone_mode=False)
    except SystemExit:
        pass


def record(args) -> None:
    calls = []
    # (label, stage, options, stop once these callers are caught); the lightmap solve with
    # interreflection loads numba before its bake, so its direct light is recorded apart
    runs = [("slater_room", "slater_room.usda", ("--bounces", "0"), None),
            ("room_downlight", "room_downlight.usda", ("--bounces", "0"), None),
            ("room_downlight+indirect", "room_downlight.usda", (), {"gather"})]
    for label, stage, extra, stop in runs:
        with tempfile.TemporaryDirectory() as tmp, Recorder(args.cap, stop) as rec:
            t = time.perf_counter()
            _solve(stage, tmp, *extra)
        print(f"{stage} {' '.join(extra)}: {time.perf_counter() - t:.1f} s, "
              + ", ".join(f"{k} {sum(len(np.asarray(c[3][0]).reshape(-1, 3)) for c in rec.calls if c[0] == k)}"
                          for k in sorted({c[0] for c in rec.calls})), flush=True)
        calls += [(label,) + c for c in rec.calls]
    with open(args.out, "wb") as f:
        pickle.dump(calls, f, protocol=pickle.HIGHEST_PROTOCOL)
    print(f"{len(calls)} calls -> {args.out}")


class _Catch:
    """Stands in for an Embree scene: keeps a copy of the rays it is handed, then traces them."""

    def __init__(self, scene):
        self.scene, self.rays, self.lock = scene, [], threading.Lock()

    def run(self, org, d, dists=None, query="INTERSECT", output=None):
        with self.lock:
            self.rays.append((org.copy(), d.copy(), None if dists is None else
                              np.array(dists, np.float32).copy(), query, output))
        if output is None:
            return self.scene.run(org, d, dists=dists, query=query)
        return self.scene.run(org, d, dists=dists, query=query, output=output)


def _prepared(occ, method, args, kw):
    """The rays ``occ.<method>(*args, **kw)`` hands to Embree, concatenated: (org, d, tfar,
    query, output) float32 contiguous, or None when no ray reaches Embree."""
    real = occ._scene
    occ._scene = _Catch(real)
    try:
        getattr(occ, method)(*args, **kw)
        rays = occ._scene.rays
    finally:
        occ._scene = real
    if not rays:
        return None
    org = np.ascontiguousarray(np.concatenate([r[0] for r in rays if len(r[0])]), np.float32)
    d = np.ascontiguousarray(np.concatenate([r[1] for r in rays if len(r[0])]), np.float32)
    tf = np.ascontiguousarray(np.concatenate([r[2] for r in rays if len(r[0])]), np.float32)
    return org, d, tf, rays[0][3], rays[0][4]


def _baseline(checkout: str):
    """``Occluders`` of ``checkout``'s ``radiosity/visibility.py``, loaded from its file."""
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        "baseline_visibility", Path(checkout) / "radiosity" / "visibility.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    cache = {}

    def convert(occ):
        if id(occ) not in cache:
            b = mod.Occluders.__new__(mod.Occluders)
            b.__setstate__(occ.__getstate__())
            cache[id(occ)] = (occ, b)
        return cache[id(occ)][1]
    return convert


def timing(args) -> None:
    with open(args.rays, "rb") as f:
        calls = pickle.load(f)
    base = _baseline(args.baseline) if args.baseline else None
    from radiosity.compiled import enabled

    if args.numba:  # as in a solve that turned the compiled loops on (radiosity.compiled)
        visibility.load_compiled()
    # recorded before the preparation was: the numpy form unless the compiled loops were on
    calls = [c if len(c) == 8 else (*c, enabled()) for c in calls]
    threads = visibility.THREADS
    pool = ThreadPoolExecutor(threads)
    groups: dict[str, list] = {}
    mismatched = mismatched_base = 0
    checked = len(calls)
    for stage, tag, method, occ, a, kw, answer, compiled in calls:
        got = getattr(occ, method)(*a, **kw)
        same = (np.array_equal(got, answer) if method == "occluded" else
                all(np.array_equal(x, y) for x, y in zip(got, answer)))
        mismatched += not same
        if base is not None:
            got = getattr(base(occ), method)(*a, **kw)
            mismatched_base += not (np.array_equal(got, answer) if method == "occluded" else
                                    all(np.array_equal(x, y) for x, y in zip(got, answer)))
        prep = _prepared(occ, method, a, kw)
        forms = ("numpy", "compiled") if args.both else (
            ("compiled",) if compiled or args.numba else ("numpy",))
        for form in forms:
            groups.setdefault((form, f"{stage.split('.')[0]} {tag}"), []).append(
                (occ, method, a, kw, prep, answer))

    def ours(items, convert=lambda occ: occ):
        for occ, method, a, kw, *_ in items:
            getattr(convert(occ), method)(*a, **kw)

    def raw(items, dists):
        for (occ, *_, prep, _), tf in zip(items, dists):
            if prep is None:
                continue
            org, d, _, query, output = prep
            k = len(org)
            step = -(-k // threads)
            parts = [slice(s, min(s + step, k)) for s in range(0, k, step)]
            kwx = {} if output is None else {"output": output}
            list(pool.map(lambda s: occ._scene.run(org[s], d[s], dists=tf[s], query=query,
                                                   **kwx), parts))

    print(f"load before: {os.getloadavg()}, {threads} threads, {args.repeats} rounds")
    extra = " baseline Mrays/s | baseline/raw |" if base else ""
    print("| calls | caller | preparation | rays | ours Mrays/s | raw Mrays/s | ours/raw |" + extra)
    print("|---|---|---|---:|---:|---:|---:|" + ("---:|---:|" if base else ""))
    # as each call ran in its solve: the numpy form's groups first, then numba is loaded
    for (form, name), items in sorted(groups.items(), key=lambda g: g[0][0] == "compiled"):
        if form == "compiled" and not enabled():
            visibility.load_compiled()
            for occ, method, a, kw, _, answer in (i for (f, _), g in groups.items()
                                                  if f == "compiled" for i in g):
                got = getattr(occ, method)(*a, **kw)
                mismatched += not (np.array_equal(got, answer) if method == "occluded" else
                                   all(np.array_equal(x, y) for x, y in zip(got, answer)))
                checked += 1
        n_rays = sum(len(np.asarray(a[0]).reshape(-1, 3)) for _, _, a, *_ in items)
        t_ours, t_raw, t_base = [], [], []
        ours(items)  # warm
        if base:
            ours(items, base)
        for _ in range(args.repeats):
            if base:
                t = time.perf_counter()
                ours(items, base)
                t_base.append(time.perf_counter() - t)
            dists = [None if p is None else p[2].copy() for *_, p, _ in items]
            t = time.perf_counter()
            ours(items)
            t_ours.append(time.perf_counter() - t)
            t = time.perf_counter()
            raw(items, dists)
            t_raw.append(time.perf_counter() - t)
        ratio = statistics.median(r / o for r, o in zip(t_raw, t_ours))
        row = (f"| {len(items)} | {name} | {form} | {n_rays} | {n_rays / statistics.median(t_ours) / 1e6:.2f} "
               f"| {n_rays / statistics.median(t_raw) / 1e6:.2f} | {ratio:.2f} |")
        if base:
            row += (f" {n_rays / statistics.median(t_base) / 1e6:.2f} | "
                    f"{statistics.median(r / b for r, b in zip(t_raw, t_base)):.2f} |")
        print(row, flush=True)
    print(f"answers identical to the recorded ones: {checked - mismatched} / {checked} calls"
          + (f"; baseline {len(calls) - mismatched_base} / {len(calls)}" if base else ""))
    print(f"load after: {os.getloadavg()}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("--out", default="/tmp/vis_rays.pkl")
    r.add_argument("--cap", type=int, default=4_000_000, help="rays recorded per caller")
    t = sub.add_parser("time")
    t.add_argument("--rays", default="/tmp/vis_rays.pkl")
    t.add_argument("--repeats", type=int, default=5)
    t.add_argument("--numba", action="store_true",
                   help="load numba first: the compiled preparation (else the numpy form)")
    t.add_argument("--both", action="store_true",
                   help="time every caller in both forms: the numpy form, then numba is loaded")
    t.add_argument("--baseline", help="checkout whose radiosity/visibility.py is timed too")
    args = ap.parse_args()
    record(args) if args.cmd == "record" else timing(args)


if __name__ == "__main__":
    main()
