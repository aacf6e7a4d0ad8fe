"""Converged Radiance reference for the plate gaps of issue 10 (``tests/hard_scenes.plate_gap``)
and the closed torus (``tests/hard_scenes.torus``, 60 sensors, whose indirect light is not
uniform: only its mean is known analytically).

``python3 bench/hard_cases/gap_reference.py [--gaps 0.002,0.005,0.01,0.02,0.05] [--tori 0.5,0.8]``

Each gap's scene goes to Radiance as it is built (``pyradiance`` ships the binaries; benchmark
time only): every triangle a ``polygon`` of ``plastic`` grey ``rho`` (specularity 0, roughness
0; Radiance reflects on both sides, and every surface here is a closed box seen from outside
or a closed room seen from inside, so only the front faces are ever seen), the isotropic source
a ``light`` sphere of radius 5 mm and radiance ``I / (179 pi r^2)`` (its intensity is
``L pi r^2`` in every direction; a uniform sphere lights any point that sees all of it exactly
as a point source does). ``rtrace -I`` gives irradiance; lux = 179 x the grey value.

Settings (pure Monte Carlo, no irradiance cache): ``-aa 0 -as 0 -ab 10 -lw 1e-6 -lr -10``
(reflectance 0.5: bounces past 10 carry ~0.1 % of the indirect light)
and ``-ad`` at two levels (:data:`AD_LOW`, :data:`AD_HIGH`); each sensor's value is the mean of
:data:`REPEATS` independent traces at the high level (repeated in one run, so the random
sequence runs on), and its standard error and the low-level value are stored beside it
(convergence). Writes
``gap_reference.json`` next to this file: per gap (key ``"0.01"``) or torus (``"torus_0.8"``,
``-ab`` :data:`TORUS_BOUNCES`, one ``-ad`` :data:`TORUS_AD`, :data:`TORUS_REPEATS` traces a
sensor and :data:`TORUS_REPEATS_DARK` at those the lamp does not see) the sensors (metres,
normals), E_total [lux], its standard error, the traces of each, the settings, and the wall
time. The tori's bounces: with ``-lr`` negative Russian roulette ends the paths, so ``-ab`` 32
costs what 12 does (measured: 4.8 vs 5.0 s for 4096 samples at a dark sensor of the rho 0.5
torus) and leaves out rho^32 of the indirect light.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1] / "tests"))
sys.path.insert(0, str(HERE.parents[1] / "bench" / "solve"))

from hard_scenes import plate_gap, torus  # noqa: E402
from radiosity.atomic import atomic_open  # noqa: E402
from radiance_scene import WHITE_EFFICACY, _run, radiance_env  # noqa: E402

GAPS = (0.002, 0.005, 0.01, 0.02, 0.05)
AD_LOW = 2048
AD_HIGH = 8192
REPEATS = 3
BASE = ["-aa", "0", "-as", "0", "-ab", "10", "-lw", "1e-6", "-lr", "-10", "-dj", "0",
        "-ds", "0", "-dt", "0", "-dc", "1", "-dr", "0", "-dp", "0", "-st", "1", "-u+"]
LIGHT_RADIUS = 0.005
#: Bounces for the closed tori: rho^b of the indirect light is left out (0.8^32 = 8e-4).
TORUS_BOUNCES = 32
TORUS_SENSORS = 30
#: The tori's -ad and repeats, no low-level pass. Sensors the lamp does not see (indirect
#: light only, a few lux beside hundreds) are the noisy ones: they get TORUS_REPEATS_DARK
#: independent traces, the rest TORUS_REPEATS (at least 4 each, so that each standard error
#: has 3 degrees of freedom; two traces, as until session 11, gave standard errors within a
#: factor ~3 of the truth).
TORUS_AD, TORUS_REPEATS, TORUS_REPEATS_DARK = 1024, 4, 16


def export(case, out: Path) -> Path:
    """``scene.oct`` of ``case`` (module doc) in ``out``."""
    lines = []
    for rho in sorted({float(r) for m in case.scene for r in
                       np.broadcast_to(m.reflectance, (len(m.triangles),))}):
        lines += [f"void plastic grey{rho:.6g}", "0", "0", f"5 {rho:.6g} {rho:.6g} {rho:.6g} 0 0",
                  ""]
    k = 0
    for m in case.scene:
        refl = np.broadcast_to(m.reflectance, (len(m.triangles),))
        for tri, rho in zip(m.points[m.triangles], refl):
            coords = " ".join(f"{v:.12g}" for v in tri.reshape(-1))
            lines += [f"grey{float(rho):.6g} polygon t{k}", "0", "0", f"9 {coords}", ""]
            k += 1
    for j, light in enumerate(case.lights):
        intensity = float(light.scale * light.intensity.value)          # isotropic [cd]
        L = intensity / (WHITE_EFFICACY * np.pi * LIGHT_RADIUS ** 2)
        x, y, z = light.position
        lines += [f"void light lamp{j}", "0", "0", f"3 {L:.9g} {L:.9g} {L:.9g}", "",
                  f"lamp{j} sphere bulb{j}", "0", "0", f"4 {x:.12g} {y:.12g} {z:.12g} "
                  f"{LIGHT_RADIUS:.9g}", ""]
    (out / "scene.rad").write_text("\n".join(lines))
    oct_ = out / "scene.oct"
    oct_.write_bytes(_run(["oconv", "scene.rad"], out, radiance_env()))
    return oct_


def rtrace_lux(out: Path, points, normals, ad: int, repeats,
               base=BASE) -> tuple[np.ndarray, float]:
    """(repeats, k) lux: each sensor traced ``repeats`` times in one run (the random sequence
    runs on, so the repeats are independent samples), and the wall time [s]. ``repeats`` may
    be one count per sensor: then a list of k arrays, sensor i's of ``repeats[i]`` values."""
    per = np.broadcast_to(np.asarray(repeats, int), (len(points),))
    order = np.concatenate([np.arange(len(points))[per > r] for r in range(per.max())])
    rays = np.hstack([points, normals])[order]
    text = "\n".join(" ".join(f"{v:.12g}" for v in r) for r in rays) + "\n"
    cmd = ["rtrace", "-h", "-I+", *base, "-ad", str(ad), "-n", "2", "scene.oct"]
    t0 = time.perf_counter()
    res = _run(cmd, out, radiance_env(), text.encode())
    wall = time.perf_counter() - t0
    v = np.array(res.split(), float).reshape(-1, 3)
    lux = WHITE_EFFICACY * (0.265 * v[:, 0] + 0.670 * v[:, 1] + 0.065 * v[:, 2])
    if np.ndim(repeats) == 0:
        return lux.reshape(int(repeats), len(points)), wall
    return [lux[order == i] for i in range(len(points))], wall


def reference(case, base=BASE, ad_low=AD_LOW, ad=AD_HIGH, repeats=REPEATS) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        export(case, out)
        low, wall = (rtrace_lux(out, case.points, case.normals, ad_low, 1, base) if ad_low
                     else (None, 0.0))
        runs, w1 = rtrace_lux(out, case.points, case.normals, ad, repeats, base)
        wall += w1
    if isinstance(runs, list):
        mean = np.array([r.mean() for r in runs])
        se = np.array([r.std(ddof=1) / np.sqrt(len(r)) for r in runs])
    else:
        mean = runs.mean(0)
        se = runs.std(0, ddof=1) / np.sqrt(repeats)
    reps = np.broadcast_to(np.asarray(repeats, int), (len(mean),))
    return {"points": case.points.tolist(), "normals": case.normals.tolist(),
            "E_total": mean.tolist(), "stderr": se.tolist(),
            "low_ad": None if low is None else low[0].tolist(),
            "settings": base + [f"-ad {ad_low} (low) / {ad} x {reps.min()}-{reps.max()} "
                                "(reference)"], "repeats": reps.tolist(),
            "light_radius_m": LIGHT_RADIUS, "wall_s": round(wall, 1)}


def torus_base():
    b = list(BASE)
    b[b.index("-ab") + 1] = str(TORUS_BOUNCES)
    b[b.index("-lr") + 1] = str(-TORUS_BOUNCES)
    return b


def torus_reference(rho: float) -> dict:
    """The closed torus at ``rho``: more traces at the sensors the lamp does not see."""
    from hard_scenes import direct_of

    from radiosity.bake import build_occluders

    case = torus(rho, n_sensors=TORUS_SENSORS)
    dark = direct_of(case.lights, build_occluders(case.scene))(case.points, case.normals) <= 0
    repeats = np.where(dark, TORUS_REPEATS_DARK, TORUS_REPEATS)
    return reference(case, torus_base(), 0, TORUS_AD, repeats)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--gaps", default=",".join(str(g) for g in GAPS))
    ap.add_argument("--tori", default="")
    args = ap.parse_args()
    path = HERE / "gap_reference.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    jobs = [(f"{float(g):g}", lambda g=float(g): reference(plate_gap(g)))
            for g in args.gaps.split(",") if g]
    jobs += [(f"torus_{float(r):g}", lambda r=float(r): torus_reference(r))
             for r in args.tori.split(",") if r]
    for key, make in jobs:
        row = make()
        data[key] = row
        E = np.array(row["E_total"])
        rel = np.array(row["stderr"]) / np.maximum(E, 1e-30)
        print(json.dumps({"case": key, "wall_s": row["wall_s"],
                          "max_rel_stderr": float(rel[E >= 1e-3 * E.max()].max())}), flush=True)
        with atomic_open(path) as f:
            f.write(json.dumps(data, indent=1))


if __name__ == "__main__":
    main()
