"""Issue 10 hard cases, point by point, through the same calls ``usdgonio solve`` makes.

``python3 bench/hard_cases/run.py [--cases sphere_w_0.8,port_5cm,gap_1cm,gap_1cm_sensors,gap_1cm_off,...]
[--quality default]``

Each case: input occluders of the exact scene (``radiosity.bake.build_occluders``), exact direct
light at the sensors, ``radiosity.hr.solve_indirect`` on the scene (it builds its own solver
mesh) at the quality's error target, ``solution.gather`` at the sensors (``theta`` 0.3 as
``usdgonio solve``). Errors of E_total = E_direct + E_indirect against the case's reference,
where the reference is >= 1e-3 of its maximum: mean and max relative error. Prints one JSON
line per case (``results.jsonl`` beside this file holds the last run; README table).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1] / "tests"))

from hard_scenes import direct_of, plate_gap, sphere, sphere_with_port, torus  # noqa: E402

from radiosity.bake import build_occluders  # noqa: E402
from radiosity.hr import solve_indirect  # noqa: E402
from radiosity.quality import preset  # noqa: E402


def point_errors(value, ref):
    """(mean, max) relative error where ``ref >= 1e-3 max(ref)``."""
    ref = np.asarray(ref, float)
    ok = ref >= 1e-3 * ref.max()
    e = np.abs(np.asarray(value, float)[ok] / ref[ok] - 1)
    return float(e.mean()), float(e.max())


def solve_case(case, error_target, seed=0, **kw):
    """Solve ``case`` as ``usdgonio solve`` does; returns (solution, E_direct, E_indirect)."""
    occ = build_occluders(case.scene)
    direct = direct_of(case.lights, occ)
    sol = solve_indirect(case.scene, direct, occ, error_target=error_target, seed=seed, **kw)
    ed = direct(case.points, case.normals, occ)
    ei = sol.gather(case.points, case.normals, theta=0.3)
    return sol, ed, ei


def closed_case_row(name, case, error_target, uniform):
    t = time.perf_counter()
    sol, ed, ei = solve_case(case, error_target)
    wall = time.perf_counter() - t
    truth = case.flux * case.rho / (case.area * (1 - case.rho))
    row = {"case": name, "wall_s": round(wall, 1), "root_patches": sol.stats.root_patches,
           "links": sol.stats.links, "estimate": sol.error_estimate,
           "emitted_vs_flux": sol.emitted_flux / case.flux - 1,
           "balance": sol.absorbed_flux / sol.emitted_flux - 1,
           "mean_indirect_vs_truth": float(ei.mean() / truth - 1)}
    if uniform:
        row["mean"], row["max"] = point_errors(ed + ei, ed + truth)
        row["indirect_mean"], row["indirect_max"] = point_errors(ei, np.full(len(ei), truth))
    elif name in REFERENCED:
        # point by point against converged Radiance (gap_reference.py --tori)
        ref = json.loads((HERE / "gap_reference.json").read_text())[name]
        if not np.allclose(case.points, ref["points"]):
            raise SystemExit(f"{name}: gap_reference.json is stale (sensors moved): rerun it")
        R = np.asarray(ref["E_total"])
        row["mean"], row["max"] = point_errors(ed + ei, R)
        se = np.asarray(ref["stderr"]) / R
        row["reference_max_rel_stderr"] = float(np.max(se))
        row["reference_mean_rel_stderr"] = float(np.mean(se))
        rel = (ed + ei) / R - 1
        row["per_sensor_rel"] = [round(float(v), 4) for v in rel]
        # sensors whose error exceeds 3 of the reference's standard errors (beyond its noise)
        row["beyond_3_stderr"] = int((np.abs(rel) > 3 * se).sum())
    return row


def port_case_row(name, port, error_target):
    """An integrating sphere with an opening of width ``port`` [m]; sensors outside."""
    case, ref = sphere_with_port(port)
    t = time.perf_counter()
    sol, ed, ei = solve_case(case, error_target)
    wall = time.perf_counter() - t
    row = {"case": name, "wall_s": round(wall, 1), "root_patches": sol.stats.root_patches,
           "links": sol.stats.links, "estimate": sol.error_estimate,
           "balance": sol.absorbed_flux / sol.emitted_flux - 1}
    row["mean"], row["max"] = point_errors(ed + ei, ed + ref)
    row["indirect_mean"], row["indirect_max"] = point_errors(ei, ref)
    row["indirect_ratio_of_means"] = float(ei.mean() / ref.mean())
    return row


def gap_case_row(name, gap, error_target, sensors_only=False, refine_gaps=True):
    """Two slabs with an air gap of ``gap`` [m] in a room (``hard_scenes.plate_gap``); sensors
    in the gap at depths; reference: converged Radiance (``gap_reference.json``, made by
    ``gap_reference.py``). ``sensors_only``: refinement driven by the sensors' importance, as
    ``usdgonio solve --no-lightmaps`` does. ``refine_gaps``: ``solve_indirect``'s gap
    refinement (on by default; case names ending ``_off`` turn it off, ``_refine`` is the
    default's old name)."""
    ref = json.loads((HERE / "gap_reference.json").read_text())[f"{gap:g}"]
    case = plate_gap(gap)
    if not np.allclose(case.points, ref["points"]):
        raise SystemExit(f"{name}: gap_reference.json is stale (sensors moved): rerun it")
    kw = {"importance_points": (case.points, case.normals)} if sensors_only else {}
    kw["refine_gaps"] = refine_gaps
    t = time.perf_counter()
    sol, ed, ei = solve_case(case, error_target, **kw)
    wall = time.perf_counter() - t
    R = np.asarray(ref["E_total"])
    row = {"case": name, "wall_s": round(wall, 1), "root_patches": sol.stats.root_patches,
           "elements": sol.stats.elements, "links": sol.stats.links,
           "estimate": sol.error_estimate, "gap_estimate": sol.stats.error_parts.get("gaps"),
           "converged": sol.stats.converged, "stop_reason": sol.stats.stop_reason,
           "reference_max_rel_stderr": float(np.max((np.asarray(ref["stderr"]) / R)[
               R >= 1e-3 * R.max()]))}
    row["mean"], row["max"] = point_errors(ed + ei, R)
    row["per_sensor_rel"] = [round(float(v), 3) for v in (ed + ei) / R - 1]
    return row


GAPS = {"gap_2mm": 0.002, "gap_5mm": 0.005, "gap_1cm": 0.01, "gap_2cm": 0.02, "gap_5cm": 0.05}

PORTS = {"port_1cm": 0.01, "port_2cm": 0.02, "port_5cm": 0.05, "port_10cm": 0.1,
         "port_20cm": 0.2}

CASES = {
    "sphere_c_0.5": lambda: (sphere(0.5), True),
    "sphere_w_0.5": lambda: (sphere(0.5, offset=1.2), True),
    "sphere_c_0.8": lambda: (sphere(0.8), True),
    "sphere_w_0.8": lambda: (sphere(0.8, offset=1.2), True),
    "sphere_c_0.95": lambda: (sphere(0.95), True),
    "sphere_w_0.95": lambda: (sphere(0.95, offset=1.2), True),
    "torus_0.5": lambda: (torus(0.5, n_sensors=30), False),
    "torus_0.8": lambda: (torus(0.8, n_sensors=30), False),
}
#: Closed cases whose sensors have a Radiance reference (``gap_reference.json``).
REFERENCED = ("torus_0.5", "torus_0.8")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default=",".join(list(CASES) + list(PORTS) + list(GAPS)))
    ap.add_argument("--quality", default="default")
    args = ap.parse_args()
    rows = []
    for name in args.cases.split(","):
        if name in PORTS:
            row = port_case_row(name, PORTS[name], preset(args.quality).error_target)
        elif name.removesuffix("_sensors").removesuffix("_refine").removesuffix("_off") in GAPS:
            base = name.removesuffix("_sensors").removesuffix("_refine").removesuffix("_off")
            row = gap_case_row(name, GAPS[base], preset(args.quality).error_target,
                               name.endswith("_sensors"), not name.endswith("_off"))
        else:
            case, uniform = CASES[name]()
            row = closed_case_row(name, case, preset(args.quality).error_target, uniform)
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


if __name__ == "__main__":
    main()
