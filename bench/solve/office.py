"""Speed against error on the office stage, sensor workload (issue 5 §2 "Radiance", §3).

    python3 bench/solve/office.py [--fresh] [--rerun-ours] [--repeats K]

``stages/office.usda`` (centimetres, Y-up): a 4 x 3 x 2.8 m office, a desk (top at 0.75 m)
under a BEGA 50804K3 up/down linear pendant at 2.0 m (luminous opening 0.6 x 0.045 m), like
Albin & Péroche's Figure 8. The room is closed (floor, ceiling and four walls meet; checked
below by tracing rays in the Radiance export).

1. **Sensors** (:func:`office_sensors`): 9 x 9 on the desk top, 8 x 6 on the floor (8 of them
   under the desk, in its shadow), 3 x 2 on each wall at 1.0 and 2.4 m (not at the
   luminaire's 2.0 m, its horizon, where both models give ~0 direct light), 4 x 3 on the
   ceiling (none straight above the luminaire, which Radiance's light rectangles shade from
   indirect light), all 1 mm in front of their surface and facing into the room.
   Written as ``out/office/sensors.csv`` in **stage units, Y-up world space**; the engine frame
   (metres, Z-up) for Radiance comes from the project's own reader
   (:func:`usdgonio.solve.read_sensors_csv` with :func:`usdgonio.frame.stage_to_engine`).
2. **Radiance scenes** (:func:`radiance_scene.export_stage`). *area*: the stage as authored;
   ``ies2rad`` turns the luminous opening into two 0.6 x 0.045 m ``light`` rectangles (down
   and up) with ``source.cal``'s bilinear table - what a Radiance user gets. *point*: a layer
   that points the luminaire at a copy of its IES file with the opening set to 0, so
   ``ies2rad`` makes a point source (0.5 mm sphere) like usdgonio's far-field point source: the
   like-for-like control.
3. **Direct light** ``rtrace -I -ab 0 -dt 0`` on both scenes against usdgonio's E_direct
   (kernel as authored, and bilinear = ``source.cal``'s interpolation), shadowed sensors
   (E_direct = 0 in the reference) excluded from these relative errors. Every Radiance run
   uses ``-ds 0.02`` (source subdivision): at the default ``-ds 0.2`` the 0.6 m source is cut
   into 2-3 pieces and the penumbra beside the desk is wrong by up to 16 % (reported);
   ``-ds 0.005`` against ``-ds 0.02`` shows the area quadrature converged.
4. **References** ``-ab 12 -lr 12 -ad 16384 -as 0 -aa 0 -lw 1e-8 -dt 0 -ds 0.02`` on each
   scene (``-n 2``), convergence by ``-ad 8192``. Not run.py's ``-ab 8 -ad 4096 -lw 1e-5``:
   Radiance's adaptive super-sampling (default ``-as 512``) biases pure MC low by about
   1.3/sqrt(ad) of the indirect light here (see ``UNBIASED``); run.py's setting is run once on
   the area scene and compared. Indirect reference = reference - ``-ab 0`` of the same scene
   with the same ``-ds`` (as run.py; the sensor's own direct term is the same deterministic
   calculation in both).
5. **Radiance sweeps** (``-n 1``, wall time of the rtrace process, scene load included), all
   with ``-ds 0.02``, on both scenes: the brief's pure MC ``-ab 8 -ad 16/32/64/256 -aa 0
   -lw 0.5/ad`` (Radiance's defaults otherwise, so super-sampled), the reference's own
   estimator at ``-ad 64/256/1024/4096`` (``-as 0 -lr 12``), and the ambient cache
   ``-ab 2|4 -ad 512 -as 256 -aa 0.2 -ar 256`` (run.py's cache settings).
6. **Ours** ``usdgonio solve --no-lightmaps --error-target E`` for E in 0.2 ... 0.005 and the
   full solve (lightmaps) at ``--quality draft|default``, on the stage as authored (kernel)
   and on run.py's :func:`bilinear_variant`. Wall time and peak RSS of the whole process
   (``os.wait4``), CPU time, the report's indirect stats (elements, links, rays,
   error_estimate, stop reason).

Errors are relative errors per sensor, mean |e| and max |e| (and the bias of the mean). With
``--repeats K`` (default 2) the cheap timed runs (our sensor-only solves and the Radiance
sweep runs up to ``RETIME_BELOW`` = 30 s) are run K more times, interleaved (same load);
times are medians. Radiance 6.0a's sampling is not repeatable (six runs of one ``-ad 64``
command gave six results), so a sweep row's errors are medians over its runs too (each run's
errors are in the JSON); our solves are seeded and every repeat's sensor CSV is checked
byte-identical. Radiance results are cached in ``out/office/radiance_runs.json`` (key:
scene, points hash, options); our solves' outputs stay in ``out/office`` and are re-read
unless ``--rerun-ours``. Writes ``results_office.md``, ``results_office.json`` and
``pareto_office.png`` next to this file (atomically).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
for _p in (str(HERE), str(ROOT)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

from radiance_scene import (RadianceScene, export_stage, radiance_env,  # noqa: E402
                            to_lux)
from common import (bilinear_variant, errors, installed_env, override_layer,  # noqa: E402
                    usdgonio_command)
from radiosity.atomic import atomic_path  # noqa: E402

STAGE = ROOT / "stages" / "office.usda"
OUT = HERE / "out" / "office"
#: area-source subdivision of every run (Radiance's default -ds 0.2 cuts the 0.6 m source into
#: 2-3 pieces and gets the penumbra beside the desk wrong by up to 16 %; -ds 0.02 costs nothing
#: measurable here); the point scene is unaffected
DS = ["-ds", "0.02"]
#: Radiance's pure Monte Carlo irradiance is biased low by its adaptive super-sampling
#: (``-as``, default 512, used whenever 4 sqrt(ad) <= as: every -ad up to 16384; ambcomp.c says
#: "introduces bias"): measured here on the point scene, the mean indirect of
#: ``-ab 12 -ad N -aa 0 -lw 1e-8`` rose by 1.9 / 1.0 / 0.4 % from N = 2048 / 4096 / 8192 to
#: 16384, and ``-as 0`` at N = 1024 already read 0.6 % above N = 16384 with super-sampling.
#: The reference therefore turns it off, and follows every path to 12 reflections
#: (``-lr 12 -lw 1e-8``: no weight cut-off, no roulette; 0.5^12 of the indirect left out).
UNBIASED = ["-ab", "12", "-lr", "12", "-as", "0", "-aa", "0", "-lw", "1e-8", "-dt", "0", *DS]
REFERENCE = ["-ad", "16384", *UNBIASED]
REFERENCE_CHECK = ["-ad", "8192", *UNBIASED]
#: run.py's reference setting (with -ds 0.02), run once on the area scene for comparison
BRIEF_REFERENCE = ["-ab", "8", "-ad", "4096", "-aa", "0", "-lw", "1e-5", "-dt", "0", *DS]
AB0 = ["-ab", "0", "-dt", "0", *DS]
AB0_FINE = ["-ab", "0", "-dt", "0", "-ds", "0.005"]
AB0_DEFAULT_DS = ["-ab", "0", "-dt", "0"]
#: the brief's pure MC sweep (Radiance defaults otherwise: -as 512, -lr -10 roulette)
MC_SWEEP = [["-ab", "8", "-ad", str(n), "-aa", "0", "-lw", f"{0.5 / n:.3g}", *DS]
            for n in (16, 32, 64, 256)]
#: the reference's estimator at fewer divisions: Radiance's pure MC without its biases
MC_UNBIASED_SWEEP = [["-ad", str(n), *UNBIASED] for n in (64, 256, 1024, 4096)]
CACHE_SWEEP = [["-ab", str(b), "-ad", "512", "-as", "256", "-aa", "0.2", "-ar", "256", *DS]
               for b in (2, 4)]
FAMILIES = {"radiance pure MC -lw 0.5/ad": MC_SWEEP,
            "radiance pure MC -as 0 -lr 12": MC_UNBIASED_SWEEP,
            "radiance ambient cache": CACHE_SWEEP}
#: sweep runs up to this long [s] are re-timed by --repeats
RETIME_BELOW = 30.0
ERROR_TARGETS = (0.2, 0.1, 0.05, 0.02, 0.005)
QUALITIES = ("draft", "default")
VARIANTS = {"kernel": "stage as authored (gonio:model kernel)",
            "bilinear": "gonio:model bilinear (Radiance's source.cal interpolation)"}
#: the issue's sensor-workload goal: within 2x of Radiance's best at 1 % mean error
GOAL_ERROR = 0.01
#: rtrace processes for the (untimed) references
REFERENCE_NPROC = 2
#: sensor offset from its surface [stage units = cm]
OFFSET_CM = 0.1


# ----------------------------------------------------------------------------- sensors
def office_sensors() -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Sensor points and normals in **stage** units (cm) and Y-up world space, and each one's
    group (``desk | floor | walls | ceiling``). Room: x in [0, 400], y (up) in [0, 280],
    z in [-300, 0]; desk top y = 75, x in [120, 280], z in [-190, -110]."""
    pts, nrm, grp = [], [], []

    def add(p, n, g):
        pts.append(np.asarray(p, float) + OFFSET_CM * np.asarray(n, float))
        nrm.append(n)
        grp.append(g)

    for i in range(9):
        for j in range(9):
            add((120 + 160 * (i + 0.5) / 9, 75.0, -110 - 80 * (j + 0.5) / 9), (0, 1, 0), "desk")
    for i in range(8):
        for j in range(6):
            add((25 + 50 * i, 0.0, -25 - 50 * j), (0, 1, 0), "floor")
    for h in (100.0, 240.0):
        for a in (100.0, 200.0, 300.0):
            add((a, h, 0.0), (0, 0, -1), "walls")
            add((a, h, -300.0), (0, 0, 1), "walls")
        for a in (-75.0, -150.0, -225.0):
            add((0.0, h, a), (1, 0, 0), "walls")
            add((400.0, h, a), (-1, 0, 0), "walls")
    for i in range(4):
        for j in range(3):
            add((50 + 100 * i, 280.0, -50 - 100 * j), (0, -1, 0), "ceiling")
    return np.array(pts), np.array(nrm, float), grp


def _atomic_write(path: Path, data: bytes | str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)


def write_sensors(path: Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Write the sensors CSV (stage units) and return them in the engine frame [m, Z-up]
    through the project's own reader, with their groups."""
    import usdgonio  # noqa: F401
    from usdgonio.frame import stage_to_engine
    from usdgonio.solve import read_sensors_csv
    from usdgonio.usd import open_stage

    p, n, groups = office_sensors()
    rows = ["x,y,z,nx,ny,nz"] + [",".join(f"{v:.9g}" for v in r) for r in np.hstack([p, n])]
    _atomic_write(path, "\n".join(rows) + "\n")
    sensors = read_sensors_csv(path, stage_to_engine(open_stage(STAGE)))
    return np.asarray(sensors.points, float), np.asarray(sensors.normals, float), groups


# ------------------------------------------------------------------------------ Radiance
def point_source_stage() -> Path:
    """A layer over the office whose luminaire files point at a copy of the IES file with the
    luminous opening set to 0 (for ``ies2rad`` only: usdgonio reads the table from the stage)."""
    from pxr import Sdf

    from radiance_scene import _light_file

    source, layer, over = override_layer(STAGE)
    done: dict[str, Path] = {}
    for prim in source.Traverse():
        if not prim.HasAttribute("gonio:file"):
            continue
        src = _light_file(source, str(prim.GetPath()))
        if str(src) not in done:
            dst = OUT / f"{src.stem}.point.ies"
            _atomic_write(dst, _zero_opening(src))
            done[str(src)] = dst
        for name in ("gonio:file", "inputs:shaping:ies:file"):
            if prim.HasAttribute(name):
                over.OverridePrim(prim.GetPath()).CreateAttribute(
                    name, Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(str(done[str(src)])))
    if not done:
        raise SystemExit(f"{STAGE}: no GonioLightAPI light to make a point-source variant of")
    path = OUT / "office.point.usda"
    with atomic_path(path) as tmp:
        layer.Export(str(tmp))
    return path


def _zero_opening(ies: Path) -> str:
    """The IES text with the width, length and height of the luminous opening (fields 8-10 of
    the line after ``TILT=NONE``) set to 0."""
    lines = ies.read_text(errors="replace").splitlines()
    k = next((i for i, t in enumerate(lines) if t.strip().upper().startswith("TILT=")), None)
    if k is None or lines[k].strip().upper() != "TILT=NONE" or k + 1 >= len(lines):
        raise SystemExit(f"{ies}: expected TILT=NONE followed by the 10-number header line")
    fields = lines[k + 1].split()
    if len(fields) != 10:
        raise SystemExit(f"{ies}:{k + 2}: expected 10 numbers, got {len(fields)}")
    lines[k + 1] = " ".join(fields[:7] + ["0", "0", "0"])
    return "\n".join(lines) + "\n"


def points_hash(pts: np.ndarray, nrm: np.ndarray) -> str:
    return hashlib.sha1(np.round(np.hstack([pts, nrm]), 9).tobytes()).hexdigest()[:12]


def _run_timed(cmd: list[str], cwd: Path | None = None, env: dict | None = None,
               stdin: bytes | None = None) -> tuple[bytes, dict]:
    """Run ``cmd``; its stdout and {wall [s], cpu [s] (user + sys of it and its waited-for
    children), peak_rss_mb (largest resident set of them)}."""
    import tempfile

    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdin=subprocess.PIPE, stdout=out,
                                stderr=err)
        if stdin:
            proc.stdin.write(stdin)
        proc.stdin.close()
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        data, message = out.read(), err.read().decode(errors="replace").strip()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {message}")
    return data, {"wall": wall, "cpu": usage.ru_utime + usage.ru_stime,
                  "peak_rss_mb": usage.ru_maxrss / 1024.0}


class RadianceRuns:
    """``rtrace -h -I+`` runs, cached by (scene tag, points hash, options)."""

    def __init__(self, path: Path, fresh: bool):
        self.path = path
        self.data = {} if fresh or not path.exists() else json.loads(path.read_text())

    def _save(self) -> None:
        _atomic_write(self.path, json.dumps(self.data))

    def count(self, tag: str, pts, nrm, opts) -> int:
        rec = self.data.get(f"{tag} | {points_hash(pts, nrm)} | {' '.join(opts)}")
        return len(rec["timings"]) if rec else 0

    def rtrace(self, tag: str, scene: RadianceScene, pts, nrm, opts, nproc: int = 1,
               retime: bool = False) -> tuple[np.ndarray, dict]:
        key = f"{tag} | {points_hash(pts, nrm)} | {' '.join(opts)}"
        rec = self.data.get(key)
        if rec is None or retime:
            rays = np.hstack([pts, nrm])
            text = ("\n".join(" ".join(f"{v:.9g}" for v in r) for r in rays) + "\n").encode()
            load = os.getloadavg()[0]
            cmd = ["rtrace", "-h", "-I+", "-n", str(nproc), *opts, scene.octree.name]
            out, timing = _run_timed(cmd, scene.directory, radiance_env(), text)
            values = np.array(out.split(), dtype=float).reshape(-1, 3)
            if len(values) != len(rays):
                raise RuntimeError(f"rtrace returned {len(values)} values for {len(rays)} rays")
            E = to_lux(values)
            # Radiance 6.0a's sampling differs from run to run (measured: six runs of the
            # same -ad 64 command, six results): every repeat's values are kept
            if rec is None:
                rec = {"E": E.tolist(), "nproc": nproc, "timings": []}
            else:
                rec.setdefault("E_repeats", []).append(E.tolist())
            rec["timings"].append({**timing, "load_before": load})
            self.data[key] = rec
            self._save()
            print(f"  rtrace [{tag}] {' '.join(opts)}: {timing['wall']:.1f} s", flush=True)
        return np.array(rec["E"]), _median_timing(rec["timings"])

    def all_values(self, tag: str, pts, nrm, opts) -> list[np.ndarray]:
        """The values of every run of ``opts`` (the first, then the repeats)."""
        rec = self.data[f"{tag} | {points_hash(pts, nrm)} | {' '.join(opts)}"]
        return [np.array(rec["E"])] + [np.array(e) for e in rec.get("E_repeats", [])]


def _median_timing(timings: list[dict]) -> dict:
    return {"seconds": float(np.median([t["wall"] for t in timings])),
            "cpu_seconds": float(np.median([t["cpu"] for t in timings])),
            "repeats": len(timings),
            "load_before": [round(t["load_before"], 2) for t in timings]}


def closure_check(scene: RadianceScene, pts: np.ndarray, nrm: np.ndarray,
                  n_dirs: int = 256) -> dict:
    """Trace ``n_dirs`` Fibonacci-sphere directions from every sensor moved 5 cm into the room
    (``rtrace -ab 0 -oL``, Radiance's first-hit distance): rays that escape the room return
    1e10. Returns the counts and the largest finite distance [m]."""
    k = np.arange(n_dirs) + 0.5
    z = 1 - 2 * k / n_dirs
    phi = np.pi * (1 + 5 ** 0.5) * k
    d = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    org = np.repeat(pts + 0.05 * nrm, n_dirs, axis=0)
    rays = np.hstack([org, np.tile(d, (len(pts), 1))])
    text = ("\n".join(" ".join(f"{v:.9g}" for v in r) for r in rays) + "\n").encode()
    out, _ = _run_timed(["rtrace", "-h", "-ab", "0", "-oL", scene.octree.name],
                        scene.directory, radiance_env(), text)
    dist = np.array(out.split(), dtype=float)
    if len(dist) != len(rays):
        raise RuntimeError(f"rtrace -oL returned {len(dist)} values for {len(rays)} rays")
    escaped = dist >= 1e9
    return {"rays": int(len(rays)), "escaped": int(escaped.sum()),
            "max_hit_distance_m": float(dist[~escaped].max()),
            "closed": bool(not escaped.any())}


# ------------------------------------------------------------------------------ ours
def run_ours(stage: Path, tag: str, sensors_csv: Path, extra: list[str], rerun: bool,
             retime: bool = False) -> dict:
    """``usdgonio solve`` in a fresh process; returns its sensor CSV columns, report and
    timings. A finished earlier run is re-read unless ``rerun``; ``retime`` runs it again and
    appends the timing (the outputs are overwritten by identical ones: same seed)."""
    stem = tag.replace(".", "p")          # e0.2 -> e0p2: no dot for with_suffix to eat
    out = {k: OUT / f"{stem}.{k}" for k in ("usda", "csv", "json", "proc.json")}
    meta_path = out["proc.json"]
    meta = json.loads(meta_path.read_text()) if meta_path.exists() and not rerun else None
    if meta is None or retime:
        cmd = [*usdgonio_command(), "solve", str(stage), "-o", str(out["usda"]),
               "--sensors", str(sensors_csv), "--sensors-out", str(out["csv"]),
               "--report", str(out["json"]), "-q", *extra]
        load = os.getloadavg()[0]
        source = solver_source_hash()
        _, timing = _run_timed(cmd, env=installed_env())
        meta = meta or {"command": cmd, "timings": []}
        meta["timings"].append({**timing, "load_before": load, "source_sha1": source,
                                "csv_sha1": hashlib.sha1(out["csv"].read_bytes()).hexdigest()})
        _atomic_write(meta_path, json.dumps(meta, indent=1))
        print(f"  ours {tag}: {timing['wall']:.1f} s", flush=True)
    data = np.genfromtxt(out["csv"], delimiter=",", names=True)
    report = json.loads(out["json"].read_text())
    return {"data": data, "report": report, "timing": _median_timing(meta["timings"]),
            "peak_rss_mb": max(t["peak_rss_mb"] for t in meta["timings"]),
            "same_output_every_run": len({t["csv_sha1"] for t in meta["timings"]}) == 1,
            "source_sha1": sorted({t["source_sha1"] for t in meta["timings"]})}


def solver_source_hash() -> str:
    """sha1 of the solver's sources (radiosity/, usdgonio/solve.py): which solver was timed
    (other engineers edit it while the benchmark is developed)."""
    h = hashlib.sha1()
    for f in sorted([*(ROOT / "radiosity").rglob("*.py"), ROOT / "usdgonio" / "solve.py"]):
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


# --------------------------------------------------------------------------- analysis
def rel_errors(E: np.ndarray, ref: np.ndarray, keep: np.ndarray | None = None) -> dict:
    keep = np.ones(len(ref), bool) if keep is None else keep
    return {**errors(np.asarray(E, float)[keep], np.asarray(ref, float)[keep]),
            "n": int(keep.sum())}


def by_group(E: np.ndarray, ref: np.ndarray, groups: np.ndarray,
             keep: np.ndarray | None = None) -> dict:
    keep = np.ones(len(ref), bool) if keep is None else keep
    return {g: rel_errors(E, ref, keep & (groups == g)) for g in ("desk", "floor", "walls",
                                                                  "ceiling")
            if np.any(keep & (groups == g))}


def fastest_reaching(err: float, rows: list[dict], key: str = "mean_rel") -> dict | None:
    """The fastest Radiance run whose ``key`` error is at most ``err`` (None if none)."""
    ok = [r for r in rows if r[key] <= err]
    return min(ok, key=lambda r: r["seconds"]) if ok else None


def interpolated_seconds(err: float, rows: list[dict]) -> float | None:
    """Time [s] a Radiance family needs for mean error ``err``: log-log interpolation between
    its cheapest setting reaching ``err`` and the setting before it (rows in sweep order);
    the cheapest setting's time if the first already reaches it; None if none does."""
    for i, r in enumerate(rows):
        if r["mean_rel"] <= err:
            if i == 0:
                return r["seconds"]
            p = rows[i - 1]
            if p["mean_rel"] <= r["mean_rel"] or p["seconds"] >= r["seconds"]:
                return r["seconds"]
            f = np.log(p["mean_rel"] / err) / np.log(p["mean_rel"] / r["mean_rel"])
            return float(p["seconds"] * (r["seconds"] / p["seconds"]) ** f)
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fresh", action="store_true", help="ignore cached Radiance runs")
    ap.add_argument("--rerun-ours", action="store_true", help="re-run every usdgonio solve")
    ap.add_argument("--repeats", type=int, default=2,
                    help="extra interleaved timing rounds of the verdict's cheap runs")
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    results: dict = {"stage": str(STAGE.relative_to(ROOT)), "load_average_at_start":
                     os.getloadavg(), "cpu_count": os.cpu_count()}

    sensors_csv = OUT / "sensors.csv"
    pts, nrm, groups = write_sensors(sensors_csv)
    groups = np.array(groups)
    results["sensors"] = {"n": len(pts), "csv": str(sensors_csv.relative_to(ROOT)),
                          **{g: int((groups == g).sum()) for g in ("desk", "floor", "walls",
                                                                   "ceiling")}}

    scenes = {"area": export_stage(STAGE, OUT / "radiance"),
              "point": export_stage(point_source_stage(), OUT / "radiance_point")}
    results["radiance_scenes"] = {k: {"polygons": s.n_polygons, "lights": s.lights,
                                      "lights_rad": (s.directory / "lights.rad").read_text()
                                      .split("\n\n")[0]}
                                  for k, s in scenes.items()}
    results["closure"] = closure_check(scenes["area"], pts, nrm)
    print("closure:", results["closure"], flush=True)
    runs = RadianceRuns(OUT / "radiance_runs.json", args.fresh)

    # direct light and references
    ab0, ref, ind = {}, {}, {}
    refinfo = {}
    for tag, scene in scenes.items():
        ab0[tag], _ = runs.rtrace(tag, scene, pts, nrm, AB0)
        fine, _ = runs.rtrace(tag, scene, pts, nrm, AB0_FINE)
        coarse, _ = runs.rtrace(tag, scene, pts, nrm, AB0_DEFAULT_DS)
        ref[tag], t_ref = runs.rtrace(tag, scene, pts, nrm, REFERENCE, REFERENCE_NPROC)
        chk, t_chk = runs.rtrace(tag, scene, pts, nrm, REFERENCE_CHECK, REFERENCE_NPROC)
        ind[tag] = ref[tag] - ab0[tag]
        brief = {}
        if tag == "area":
            e_b, t_b = runs.rtrace(tag, scene, pts, nrm, BRIEF_REFERENCE, REFERENCE_NPROC)
            brief = {"brief_options": " ".join(BRIEF_REFERENCE), "brief_seconds": t_b["seconds"],
                     "brief_vs_reference": rel_errors(e_b, ref[tag]),
                     "brief_indirect_vs_reference_indirect": rel_errors(e_b - ab0[tag],
                                                                        ind[tag])}
        lit = ab0[tag] > 1e-6 * ab0[tag].max()
        refinfo[tag] = {"options": " ".join(REFERENCE), "nproc": REFERENCE_NPROC, **t_ref,
                        "mean_lux": float(ref[tag].mean()),
                        "mean_direct_lux": float(ab0[tag].mean()),
                        "mean_indirect_lux": float(ind[tag].mean()),
                        "indirect_min_lux": float(ind[tag].min()),
                        "check_options": " ".join(REFERENCE_CHECK), "check_seconds":
                            t_chk["seconds"],
                        "check_vs_reference": rel_errors(chk, ref[tag]),
                        # independent runs, variance ~ 1/ad: |chk - ref| has sqrt(3) times the
                        # reference's standard deviation (conservative for stratified sampling)
                        "reference_noise_estimate": {
                            "total_mean_rel": rel_errors(chk, ref[tag])["mean_rel"] / 3 ** 0.5,
                            "indirect_mean_rel": rel_errors(chk - ab0[tag], ind[tag])["mean_rel"]
                            / 3 ** 0.5},
                        "check_indirect_vs_reference_indirect":
                            rel_errors(chk - ab0[tag], ind[tag]),
                        "ab0_ds_0.005_vs_0.02": rel_errors(fine, ab0[tag], lit),
                        "ab0_default_ds_vs_0.02": rel_errors(coarse, ab0[tag], lit),
                        "shadowed_sensors": int((~lit).sum()), **brief}
    refinfo["area_vs_point"] = {
        "direct (ab0)": rel_errors(ab0["point"], ab0["area"], ab0["area"] > 0),
        "direct (ab0), area against point": rel_errors(ab0["area"], ab0["point"],
                                                       ab0["point"] > 0),
        "direct by group": by_group(ab0["point"], ab0["area"], groups, ab0["area"] > 0),
        "indirect": rel_errors(ind["point"], ind["area"]),
        "indirect by group": by_group(ind["point"], ind["area"], groups),
        "total": rel_errors(ref["point"], ref["area"])}
    results["reference"] = refinfo
    print("reference:", json.dumps({k: v for k, v in refinfo.items() if k != "area_vs_point"},
                                   default=float)[:2000], flush=True)

    # ours (and the interleaved timing rounds)
    variant_stage = {"kernel": STAGE, "bilinear": bilinear_variant(STAGE)}
    jobs = [(v, f"e{e:g}", ["--no-lightmaps", "--error-target", f"{e:g}"], True)
            for v in VARIANTS for e in ERROR_TARGETS]
    jobs += [(v, q, ["--quality", q], False) for v in VARIANTS for q in QUALITIES]
    sweep_jobs = [(fam, o) for fam, sweep in FAMILIES.items() for o in sweep]

    target = args.repeats + 1

    def n_timings(tag: str) -> int:
        path = OUT / f"{tag.replace('.', 'p')}.proc.json"
        return len(json.loads(path.read_text())["timings"]) if path.exists() else 0

    ours_raw = {}
    for v, setting, extra, _ in jobs:
        ours_raw[(v, setting)] = run_ours(variant_stage[v], f"office_{v}_{setting}",
                                          sensors_csv, extra, args.rerun_ours)
    for tag, scene in scenes.items():
        for _, opts in sweep_jobs:
            runs.rtrace(tag, scene, pts, nrm, opts, 1)
    for _ in range(target - 1):       # interleaved re-timing rounds (same load for both)
        for v, setting, extra, cheap in jobs:
            name = f"office_{v}_{setting}"
            if cheap and n_timings(name) < target:
                ours_raw[(v, setting)] = run_ours(variant_stage[v], name, sensors_csv, extra,
                                                  False, retime=True)
        for tag, scene in scenes.items():
            for _, opts in sweep_jobs:
                _, t = runs.rtrace(tag, scene, pts, nrm, opts, 1)
                if runs.count(tag, pts, nrm, opts) < target and t["seconds"] <= RETIME_BELOW:
                    runs.rtrace(tag, scene, pts, nrm, opts, 1, retime=True)

    # Radiance sweep rows
    for fam, sweep in FAMILIES.items():
        for tag in scenes:
            rows = []
            for opts in sweep:
                _, t = runs.rtrace(tag, scenes[tag], pts, nrm, opts, 1)
                each = [errors(E, ref[tag]) for E in runs.all_values(tag, pts, nrm, opts)]
                each_ind = [rel_errors(E - ab0[tag], ind[tag])
                            for E in runs.all_values(tag, pts, nrm, opts)]
                med = {k: float(np.median([e[k] for e in each]))
                       for k in ("mean_rel", "max_rel", "bias_rel")}
                rows.append({"options": " ".join(opts), **t, **med,
                             "mean_rel_range": [min(e["mean_rel"] for e in each),
                                                max(e["mean_rel"] for e in each)],
                             "each_run": each,
                             "indirect": {k: float(np.median([e[k] for e in each_ind]))
                                          for k in ("mean_rel", "max_rel", "bias_rel")},
                             "by_group_first_run": by_group(
                                 runs.all_values(tag, pts, nrm, opts)[0],
                                 ref[tag], groups)})
            results[f"{fam} [{tag}]"] = rows

    # our rows
    rows = []
    for (v, setting), got in ours_raw.items():
        d, rep = got["data"], got["report"]
        hr = rep.get("indirect", {})
        Et, Ed, Ei = (np.asarray(d[c], float) for c in ("E_total", "E_direct", "E_indirect"))
        row = {"variant": v, "setting": setting,
               "lightmaps": setting in QUALITIES, **got["timing"],
               "peak_rss_mb": got["peak_rss_mb"],
               "same_output_every_run": got["same_output_every_run"],
               "solver_source_sha1": got["source_sha1"], "report_peak_memory_mb":
                   rep.get("peak_memory_mb"), "report_seconds_total": rep["seconds"]["total"],
               "seconds_indirect": rep["seconds"].get("indirect"), "texels": rep.get("texels"),
               "elements": hr.get("elements"), "links": hr.get("links"),
               "indirect_rays": hr.get("rays"), "error_estimate": hr.get("error_estimate"),
               "stop_reason": hr.get("stop_reason"),
               "mean_direct_lux": float(Ed.mean()), "mean_indirect_lux": float(Ei.mean()),
               "mean_total_lux": float(Et.mean())}
        for tag in scenes:
            lit = ab0[tag] > 1e-6 * ab0[tag].max()
            row[tag] = {"total": errors(Et, ref[tag]),
                        "indirect": rel_errors(Ei, ind[tag]),
                        "direct": rel_errors(Ed, ab0[tag], lit),
                        "direct_shadowed_max_lux": float(np.abs(Ed[~lit]).max())
                        if np.any(~lit) else 0.0,
                        "total_by_group": by_group(Et, ref[tag], groups),
                        "indirect_by_group": by_group(Ei, ind[tag], groups)}
        rows.append(row)
    results["ours"] = rows
    results["verdict"] = verdict(results)
    results["load_average_at_end"] = os.getloadavg()
    results["benchmark_seconds"] = time.perf_counter() - t_start
    # what a from-scratch run costs: every recorded run (Radiance and ours, all repeats)
    rad_keys = {f"{t} | {points_hash(pts, nrm)} | {' '.join(o)}" for t in scenes
                for o in [AB0, AB0_FINE, AB0_DEFAULT_DS, REFERENCE, REFERENCE_CHECK,
                          *(o for _, o in sweep_jobs)]} | {
        f"area | {points_hash(pts, nrm)} | {' '.join(BRIEF_REFERENCE)}"}
    results["recorded_run_seconds"] = float(
        sum(t["wall"] for k in rad_keys for t in runs.data[k]["timings"])
        + sum(t["wall"] for v, s_, _, _ in jobs for t in json.loads(
            (OUT / f"office_{v}_{s_.replace('.', 'p')}.proc.json").read_text())["timings"]))

    _atomic_write(HERE / "results_office.json", json.dumps(results, indent=1, default=float))
    plot(results, HERE / "pareto_office.png")
    _atomic_write(HERE / "results_office.md", markdown(results))
    print(f"wrote {HERE / 'results_office.md'} ({results['benchmark_seconds']:.0f} s)")


def verdict(results: dict) -> dict:
    """At equal mean error of E_total: our wall time / the fastest Radiance setting (either
    family, same scene) reaching it; per our sensor-only run, against the area reference (both
    variants) and, like for like, the point reference (bilinear)."""
    out = {}
    for tag, variants in (("area", ("kernel", "bilinear")), ("point", ("bilinear",))):
        rad = [r for fam in FAMILIES for r in results[f"{fam} [{tag}]"]]
        for v in variants:
            table = []
            for r in results["ours"]:
                if r["variant"] != v or r["lightmaps"]:
                    continue
                e = r[tag]["total"]["mean_rel"]
                best = fastest_reaching(e, rad)
                interp = [t for fam in FAMILIES
                          if (t := interpolated_seconds(e, results[f"{fam} [{tag}]"])) is not None]
                t_int = min(interp) if interp else None
                table.append({"setting": r["setting"], "seconds": r["seconds"], "mean_rel": e,
                              "radiance": best and best["options"],
                              "radiance_seconds": best and best["seconds"],
                              "radiance_mean_rel": best and best["mean_rel"],
                              "ratio": best and r["seconds"] / best["seconds"],
                              "cpu_ratio": best and r["cpu_seconds"] / best["cpu_seconds"],
                              "radiance_interpolated_seconds": t_int,
                              "ratio_interpolated": t_int and r["seconds"] / t_int})
            ours_goal = [r for r in results["ours"] if r["variant"] == v and not r["lightmaps"]
                         and r[tag]["total"]["mean_rel"] <= GOAL_ERROR]
            og = min(ours_goal, key=lambda r: r["seconds"]) if ours_goal else None
            rg = fastest_reaching(GOAL_ERROR, rad)
            gi = [t for fam in FAMILIES if (t := interpolated_seconds(
                GOAL_ERROR, results[f"{fam} [{tag}]"])) is not None]
            gi = min(gi) if gi else None
            out[f"{v} vs {tag} reference"] = {
                "per_setting": table,
                "goal_1pct": {"ours": og and {"setting": og["setting"], "seconds": og["seconds"],
                                              "mean_rel": og[tag]["total"]["mean_rel"]},
                              "radiance": rg and {"options": rg["options"],
                                                  "seconds": rg["seconds"],
                                                  "mean_rel": rg["mean_rel"]},
                              "ratio": og and rg and og["seconds"] / rg["seconds"],
                              "radiance_interpolated_seconds": gi,
                              "ratio_interpolated": og and gi and og["seconds"] / gi}}
    return out


# ------------------------------------------------------------------------------ output
def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5), sharey=True)
    titles = {"area": "reference: Radiance, luminaire as ies2rad's area source\n"
                      "(our point source's near-field error included)",
              "point": "like for like: Radiance with a point source\n(ies2rad, opening 0)"}
    for ax, tag in zip(axes, ("area", "point")):
        for fam, (mk, col) in zip(FAMILIES, (("^-", "tab:olive"), ("v-", "tab:green"),
                                             ("s-", "tab:blue"))):
            rows = results[f"{fam} [{tag}]"]
            t = [r["seconds"] for r in rows]
            ax.plot(t, [100 * r["mean_rel"] for r in rows], mk, color=col, label=f"{fam} mean")
            ax.plot(t, [100 * r["max_rel"] for r in rows], mk, color=col, alpha=0.3,
                    label=f"{fam} max")
        for v, col in (("kernel", "tab:red"), ("bilinear", "tab:purple")):
            for lm, mk in ((False, "D-"), (True, "o--")):
                rows = [r for r in results["ours"] if r["variant"] == v and r["lightmaps"] == lm]
                if not rows:
                    continue
                t = [r["seconds"] for r in rows]
                what = "lightmaps" if lm else "sensors only"
                ax.plot(t, [100 * r[tag]["total"]["mean_rel"] for r in rows], mk, color=col,
                        label=f"usdgonio {v}, {what} mean")
                ax.plot(t, [100 * r[tag]["total"]["max_rel"] for r in rows], mk, color=col,
                        alpha=0.3, label=f"usdgonio {v}, {what} max")
                if tag == "point" or v == "kernel":
                    for r in rows:
                        ax.annotate(r["setting"], (r["seconds"], 100 * r[tag]["total"]["mean_rel"]),
                                    fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.axhline(100 * GOAL_ERROR, color="grey", lw=0.8, ls=":")
        noise = results["reference"][tag]["reference_noise_estimate"]["total_mean_rel"]
        ax.axhline(100 * noise, color="black", lw=0.8, ls="--",
                   label="the reference's own noise (estimated)" if tag == "point" else None)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time [s], whole process (shared 2-core machine)")
        ax.set_title(titles[tag], fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("relative error of E_total per sensor [%]")
    axes[1].legend(fontsize=6.5, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.suptitle(f"{results['stage']}: {results['sensors']['n']} sensors; reference rtrace "
                 f"{' '.join(REFERENCE)}", fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def _pct(x: float | None, nd: int = 2) -> str:
    return "-" if x is None else f"{100 * x:.{nd}f} %"


def _mm(e: dict) -> str:
    return f"{_pct(e['mean_rel'])} / {_pct(e['max_rel'])}"


def markdown(results: dict) -> str:
    s, ref, c = results["sensors"], results["reference"], results["closure"]
    av = ref["area_vs_point"]
    L = [f"# bench/solve: {results['stage']}, sensor workload ({s['n']} sensors)", "",
         "Generated by `python3 bench/solve/office.py` (module docstring: method); numbers in "
         "`results_office.json`. Errors: relative error per sensor, mean |e| / max |e|.",
         f"Shared 2-core machine, load average {results['load_average_at_start'][0]:.1f} at "
         f"the start, {results['load_average_at_end'][0]:.1f} at the end; the runs recorded "
         f"(all repeats) took {results['recorded_run_seconds'] / 60:.0f} min. Wall times are "
         "whole processes (rtrace `-n 1`, scene load included; `usdgonio solve` from Python "
         "start-up); the "
         "cheap runs are medians of the repeats shown.", "",
         f"Sensors (`{s['csv']}`, cm, Y-up; 1 mm in front of their surface): {s['desk']} on "
         f"the desk top (9 x 9), {s['floor']} on the floor (8 x 6, 8 in the desk's shadow), "
         f"{s['walls']} on the walls (3 x 2 per wall at 1.0 and 2.4 m), {s['ceiling']} on the "
         "ceiling (4 x 3).", "",
         f"**Closed room.** {c['rays']} rays traced from the sensors (moved 5 cm in) over the "
         f"sphere: {c['escaped']} escaped, farthest hit {c['max_hit_distance_m']:.2f} m "
         f"({'closed' if c['closed'] else 'NOT closed: light escapes'}).", "",
         "## The luminaire: area source (Radiance) against point source (usdgonio)", "",
         "`ies2rad` makes the 0.6 x 0.045 m luminous opening two `light` rectangles (down, up); "
         "usdgonio treats every luminaire as a far-field point source. The *point* scene is the "
         "same export with the opening set to 0 in a copy of the IES file.", "",
         "| direct light (`rtrace -ab 0 -dt 0`) | mean [lux] | vs area: mean / max | "
         "vs point: mean / max |", "|---|---|---|---|"]
    L.append(f"| Radiance, area source | {ref['area']['mean_direct_lux']:.2f} | - | "
             f"{_mm(av['direct (ab0), area against point'])} |")
    L.append(f"| Radiance, point source | {ref['point']['mean_direct_lux']:.2f} | "
             f"{_mm(av['direct (ab0)'])} | - |")
    for v in VARIANTS:
        r = next(r for r in results["ours"] if r["variant"] == v)
        L.append(f"| usdgonio E_direct, {v} | {r['mean_direct_lux']:.2f} | "
                 f"{_mm(r['area']['direct'])} | {_mm(r['point']['direct'])} |")
    g = av["direct by group"]
    L += ["", "Point against area source by surface (direct): " + ", ".join(
        f"{k} {_mm(e)}" for k, e in g.items()) + f"; shadowed sensors "
        f"({ref['area']['shadowed_sensors']}) excluded. The area source's quadrature: "
        f"`-ds 0.005` differs from the `-ds 0.02` used everywhere by "
        f"{_mm(ref['area']['ab0_ds_0.005_vs_0.02'])}; Radiance's default `-ds 0.2` by "
        f"{_mm(ref['area']['ab0_default_ds_vs_0.02'])} (penumbra beside the desk)."
        f" Indirect, point against area: {_mm(av['indirect'])}; total {_mm(av['total'])}.", "",
        "## References", "", "| scene | mean E_total | mean indirect (ref - ab0) | time "
        "(-n 2) | check `-ad 8192` vs it: total mean / max | indirect mean / max | est. noise of "
        "the reference: total / indirect (mean) |",
        "|---|---|---|---|---|---|---|"]
    for tag in ("area", "point"):
        r = ref[tag]
        L.append(f"| {tag} | {r['mean_lux']:.2f} | {r['mean_indirect_lux']:.2f} | "
                 f"{r['seconds']:.0f} s | {_mm(r['check_vs_reference'])} | "
                 f"{_mm(r['check_indirect_vs_reference_indirect'])} | "
                 f"{_pct(r['reference_noise_estimate']['total_mean_rel'])} / "
                 f"{_pct(r['reference_noise_estimate']['indirect_mean_rel'])} |")
    b = ref["area"]
    L += ["", f"`rtrace -I {b['options']}`. run.py's reference `{b['brief_options']}` "
          f"differs from it by {_mm(b['brief_vs_reference'])} (bias "
          f"{100 * b['brief_vs_reference']['bias_rel']:+.2f} %), indirect "
          f"{_mm(b['brief_indirect_vs_reference_indirect'])} (bias "
          f"{100 * b['brief_indirect_vs_reference_indirect']['bias_rel']:+.2f} %).", "",
          "## Speed against error", "",
          "E_total against each scene's reference; E_indirect against (reference - `-ab 0`). "
          "Radiance rows are on the scene named; our rows against both.", "",
          "| method | settings | wall [s] | CPU [s] | vs area ref: total | indirect | "
          "vs point ref: total | indirect |", "|---|---|---|---|---|---|---|---|"]
    for fam in FAMILIES:
        for tag in ("area", "point"):
            for r in results[f"{fam} [{tag}]"]:
                cells = [f"{_mm(r)}", f"{_mm(r['indirect'])}"]
                cells = cells + ["", ""] if tag == "area" else ["", ""] + cells
                L.append(f"| {fam} [{tag}] | `{r['options']}` | {r['seconds']:.1f} | "
                         f"{r['cpu_seconds']:.1f} | " + " | ".join(cells) + " |")
    for r in results["ours"]:
        what = (f"`--quality {r['setting']}` (lightmaps)" if r["lightmaps"]
                else f"`--no-lightmaps --error-target {r['setting'][1:]}`")
        L.append(f"| usdgonio {r['variant']} | {what} | {r['seconds']:.1f} | "
                 f"{r['cpu_seconds']:.1f} | {_mm(r['area']['total'])} | "
                 f"{_mm(r['area']['indirect'])} | {_mm(r['point']['total'])} | "
                 f"{_mm(r['point']['indirect'])} |")
    L += ["", "### usdgonio solve in detail", "",
          "| variant | setting | wall [s] (repeats) | report total [s] | indirect [s] | peak RSS "
          "[MB] | texels | elements | links | indirect rays | error estimate | stop | "
          "mean E_dir / E_ind [lux] |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results["ours"]:
        L.append(f"| {r['variant']} | {r['setting']} | {r['seconds']:.1f} ({r['repeats']}) | "
                 f"{r['report_seconds_total']:.1f} | {r['seconds_indirect']:.1f} | "
                 f"{r['peak_rss_mb']:.0f} | {r['texels']} | {r['elements']} | {r['links']} | "
                 f"{r['indirect_rays']} | {_pct(r['error_estimate'])} | {r['stop_reason']} | "
                 f"{r['mean_direct_lux']:.1f} / {r['mean_indirect_lux']:.2f} |")
    L += ["", "### Indirect error by surface (bilinear, against the point reference)", "",
          "| setting | " + " | ".join(("desk", "floor", "walls", "ceiling")) + " |",
          "|---|---|---|---|---|"]
    for r in results["ours"]:
        if r["variant"] == "bilinear":
            g = r["point"]["indirect_by_group"]
            L.append(f"| {r['setting']} | " + " | ".join(_mm(g[k]) for k in
                                                          ("desk", "floor", "walls", "ceiling"))
                     + " |")
    L += ["", "![error against time](pareto_office.png)", "", "## Verdict (computed)", "",
          "Our wall time / the fastest Radiance setting (any family, same scene) whose mean "
          "E_total error is at most ours; and / Radiance's time interpolated (log-log, between "
          "the two settings of a family that bracket our error; the fastest family). Below the "
          "reference's own noise (References) an error is not resolved.", "",
          "| comparison | ours | our mean error | Radiance fastest reaching it | its error | "
          "wall ratio | CPU ratio | Radiance interpolated to our error | ratio |",
          "|---|---|---|---|---|---|---|---|---|"]
    for name, v in results["verdict"].items():
        for r in v["per_setting"]:
            L.append(f"| {name} | {r['setting']}, {r['seconds']:.1f} s | {_pct(r['mean_rel'])} | "
                     + (f"`{r['radiance']}`, {r['radiance_seconds']:.1f} s | "
                        f"{_pct(r['radiance_mean_rel'])} | {r['ratio']:.2g} | "
                        f"{r['cpu_ratio']:.2g} | {r['radiance_interpolated_seconds']:.1f} s | "
                        f"{r['ratio_interpolated']:.2g} |"
                        if r["radiance"] else "none | - | - | - | - | - |"))
    L += [""]
    for name, v in results["verdict"].items():
        gl = v["goal_1pct"]
        L.append(f"- 1 % mean error, {name}: ours "
                 + (f"{gl['ours']['setting']} {gl['ours']['seconds']:.1f} s "
                    f"({_pct(gl['ours']['mean_rel'])})" if gl["ours"] else "never reaches it")
                 + "; Radiance " + (f"`{gl['radiance']['options']}` "
                                    f"{gl['radiance']['seconds']:.1f} s "
                                    f"({_pct(gl['radiance']['mean_rel'])})"
                                    if gl["radiance"] else "none")
                 + (f"; ratio {gl['ratio']:.2g} (Radiance interpolated to 1 %: "
                    f"{gl['radiance_interpolated_seconds']:.1f} s, ratio "
                    f"{gl['ratio_interpolated']:.2g})" if gl["ratio"] else ""))
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    main()
