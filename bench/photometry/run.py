"""Benchmark of the intensity reconstructions: accuracy, flux, cross-validation, speed.

Run from the repository root::

    python3 bench/photometry/run.py            # full run (~10-20 min on 2 cores)
    python3 bench/photometry/run.py --quick    # a smaller sweep for a smoke test

Writes ``bench/photometry/results.md`` (tables), ``results.json`` (every number) and
``accuracy.png`` (the plot). Every ratio is measured in this run, against bilinear.

1. Analytic truth (radiosity.gonio.analytic) sampled on coarse (10 x 30 deg), standard
   (5 x 15 deg), non-uniform and symmetric (rotational / quadrant-stored, expanded) grids, clean
   and with 2 % and 5 % multiplicative noise (2 seeds): normalised RMS and max error over 20k
   Fibonacci directions (relative to the true peak), and flux error against the exact flux.
2. The real corpus (../shared/photometry) by leave-out cross-validation: drop every other polar
   angle, every other plane, or a random 25 % of the polar angles; rebuild; predict the dropped
   nodes; RMS error relative to the file's peak.
3. Speed: directions per second on one core and on two (two processes), build time; medians of
   3 repeats, as ratios to bilinear.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from radiosity.atomic import atomic_open, atomic_path  # noqa: E402
from radiosity.gonio import AngularTable, build_model  # noqa: E402
from radiosity.gonio.analytic import DISTRIBUTIONS, lobe, sample_table  # noqa: E402
from radiosity.gonio.cache import code_digest  # noqa: E402
from radiosity.gonio.tabulated import fibonacci_sphere  # noqa: E402
from usdgonio.photometry.symmetry import expand_planes  # noqa: E402

OUT = Path(__file__).resolve().parent
MODELS = ("bilinear", "kernel-paper", "kernel-fit", "kernel", "tabulated")
NOISES = (0.0, 0.02, 0.05, 0.10)
SEEDS = (1,)  # one fixed seed per noise level (a second doubles a 1-hour run)
#: The models' code (SHA-256 of radiosity/gonio, first 12 digits): each analytic row carries it
#: and a resumed sweep keeps only the rows of the current code.
CODE = code_digest()[:12]
#: Worker processes of the analytic and cross-validation phases (``--workers``).
WORKERS = 2
#: The accuracy sweeps compare the default model with the baseline (the published
#: ``kernel-paper`` and ``kernel-fit`` were measured in the run of 2026-12-15: git history of
#: results.md). The tabulated path equals ``kernel`` within its own stated error
#: (``model.error``, measured in the speed phase).
ANALYTIC_MODELS = ("bilinear", "kernel")
#: The default model scaled to the table's flux (``preserve_flux=True``): the flux decision.
TABLE_FLUX = "kernel, table flux"
#: Truths with every symmetry (all grids below) and the bilateral one (C0 plane mirror).
ROTATIONAL = ("cos^1", "cos^20", "batwing")
BILATERAL = lobe(50.0, 0.0, 12.0, 8000.0, 500.0, name="lobe12 C0")
TRUTHS = {**DISTRIBUTIONS, BILATERAL.name: BILATERAL}

# Catalogue grids: regular steps of real files, and irregular ones (finer near the beam, as
# manufacturers measure), stored with each symmetry a file format allows and expanded as the
# reader expands them (usdgonio.photometry.symmetry).
_IRREGULAR_POLAR = np.concatenate([np.arange(0, 30, 2.5), np.arange(30, 90, 5.0),
                                   np.arange(90, 180.1, 10.0)])
_IRREGULAR_HALF = np.array([0, 10, 20, 30, 45, 60, 75, 90, 105, 120, 135, 150, 165, 180.0])
GRIDS = {  # name -> (symmetry, polar, stored planes)
    "full 10x30": ("none", np.arange(0, 180.1, 10.0), np.arange(0, 360, 30.0)),
    "full 5x15": ("none", np.arange(0, 180.1, 5.0), np.arange(0, 360, 15.0)),
    "full irregular": ("none", _IRREGULAR_POLAR, np.array(
        [0, 10, 20, 30, 45, 60, 75, 90, 105, 120, 135, 150, 165, 180, 200, 225, 250, 270, 290,
         315, 340], float)),
    "bilateral 5x15": ("bilateral 0-180", np.arange(0, 180.1, 5.0), np.arange(0, 180.1, 15.0)),
    "bilateral irregular": ("bilateral 0-180", _IRREGULAR_POLAR, _IRREGULAR_HALF),
    "quadrant 5x15": ("quadrant", np.arange(0, 180.1, 5.0), np.arange(0, 90.1, 15.0)),
    "quadrant irregular": ("quadrant", _IRREGULAR_POLAR, _IRREGULAR_HALF[:8]),
    "axial 10": ("rotational", np.arange(0, 180.1, 10.0), np.array([0.0])),
    "axial 5": ("rotational", np.arange(0, 180.1, 5.0), np.array([0.0])),
    "axial irregular": ("rotational", _IRREGULAR_POLAR, np.array([0.0])),
}


def truth_grids(dist_name: str) -> list[str]:
    """The grids a truth is sampled on: those whose symmetry the truth has."""
    own = {BILATERAL.name: ("bilateral 0-180",), "lobe12": ("none",)}.get(dist_name)
    return [g for g, (sym, _, _) in GRIDS.items() if own is None or sym in own]


def grid_table(dist, grid: str, noise: float, seed: int) -> AngularTable:
    """``dist`` sampled on the stored planes of ``grid`` (noise on the stored values, as a file
    holds them), then expanded to the full circle by its symmetry."""
    symmetry, polar, planes = GRIDS[grid]
    stored = sample_table(dist, polar, planes, noise, seed)
    if symmetry in ("none", "rotational"):
        return stored
    full, values, _ = expand_planes(planes, stored.candela[:planes.size], symmetry)
    return AngularTable(polar, full, values)


def evaluate(model, dist, table, dirs, truth) -> dict:
    t0 = time.perf_counter()
    values = model(dirs)
    elapsed = time.perf_counter() - t0
    peak = truth.max()
    # each model's own flux (bilinear: the table's; kernel: its integral, computed once and
    # kept: integrate_sphere's quadrature, or for a one-plane file the 1-D rule)
    flux = model.flux()
    return {"nrms": float(np.sqrt(np.mean((values - truth) ** 2)) / peak),
            "max": float(np.max(np.abs(values - truth)) / peak),
            "flux_err": float(flux / dist.flux - 1.0), "eval_s": elapsed}


def _analytic_case(args) -> list[dict]:
    """Rows of every model on one table (dist, grid, noise, seed, number of directions)."""
    dist_name, grid, noise, seed, n_dirs = args
    dist = TRUTHS[dist_name]
    dirs = fibonacci_sphere(n_dirs)
    truth = dist(dirs)
    table = grid_table(dist, grid, noise, seed)
    rows = []
    for name in ANALYTIC_MODELS:
        t0 = time.perf_counter()
        model = build_model(name, table)
        build = time.perf_counter() - t0
        variants = [(name, model)]
        if name == "kernel":  # the same model scaled to the table's flux (preserve_flux=True)
            scaled = copy.copy(model)
            scaled.scale, scaled._flux = model.scale * table.flux() / model.flux(), table.flux()
            variants.append((TABLE_FLUX, scaled))
        for label, m in variants:
            r = evaluate(m, dist, table, dirs, truth)
            rows.append({"dist": dist_name, "grid": grid, "symmetry": GRIDS[grid][0],
                         "noise": noise, "seed": seed, "model": label, "build_s": build,
                         "code": CODE,
                         "table_flux_err": table.flux() / dist.flux - 1.0, **r})
    return rows


def run_analytic(quick: bool) -> list[dict]:
    """Every truth on every grid its symmetry allows, at every noise level; the tables are
    spread over :data:`WORKERS` processes. Each table's rows are appended to
    ``results_analytic.partial.jsonl`` as it completes and a rerun skips the tables found
    there with the current :data:`CODE` (an interrupted sweep resumes; rows of older code are
    dropped and their tables rerun); noisy tables first (2 % holds the hardest one)."""
    seeds = SEEDS[:1] if quick else SEEDS
    order = {0.02: 0, 0.10: 1, 0.05: 2, 0.0: 3}
    cases = sorted(((d, g, n, s, 5000 if quick else 10000) for d in TRUTHS for n in NOISES
                    for s in (seeds if n else (0,)) for g in truth_grids(d)),
                   key=lambda c: order.get(c[2], 9))
    partial = OUT / f"results_analytic{'_quick' if quick else ''}.partial.jsonl"
    rows = [json.loads(line) for line in partial.read_text().splitlines()] \
        if partial.is_file() else []
    stale = sum(r.get("code") != CODE for r in rows)
    rows = [r for r in rows if r.get("code") == CODE]
    if stale:  # rewrite the log without them, so it holds one code's rows only
        print(f"  dropping {stale} rows of older model code", flush=True)
        with atomic_open(partial) as log:
            log.write("".join(json.dumps(r) + "\n" for r in rows))
    done = {(r["dist"], r["grid"], r["noise"], r["seed"]) for r in rows}
    todo = [c for c in cases if c[:4] not in done]
    with ProcessPoolExecutor(WORKERS) as pool, open(partial, "a") as log:
        for case_rows in pool.map(_analytic_case, todo):
            rows += case_rows
            log.write("".join(json.dumps(r) + "\n" for r in case_rows))
            log.flush()
            r = case_rows[0]
            print(f"  analytic {r['dist']:9s} {r['grid']:20s} noise {r['noise']:.2f} seed "
                  f"{r['seed']}", flush=True)
    return rows


# ------------------------------------------------------------------------ cross-validation
def corpus_tables():
    from usdgonio.photometry import read_photometry

    corpus = Path(os.environ.get("USDGONIO_PHOTOMETRY", ROOT.parent / "shared" / "photometry"))
    for path in sorted(corpus.glob("*/*")):
        if path.suffix.lower() not in (".ies", ".ldt"):
            continue
        try:
            p = read_photometry(path)
        except Exception as exc:  # noqa: BLE001 - report and go on
            print(f"  skip {path.name}: {exc}")
            continue
        yield path.name, p.table


def leave_out(table: AngularTable, scheme: str, rng) -> tuple[AngularTable, np.ndarray,
                                                             np.ndarray] | None:
    """(reduced table, held-out directions, held-out candela) or None if too small."""
    n_planes = table.plane_deg.size - (1 if table.periodic else 0)
    if scheme == "every other polar":
        if table.polar_deg.size < 7:
            return None
        keep = np.arange(table.polar_deg.size) % 2 == 0
        keep[-1] = True
        planes_keep = np.ones(table.plane_deg.size, bool)
    elif scheme == "random 25% polar":
        if table.polar_deg.size < 9:
            return None
        inner = np.arange(1, table.polar_deg.size - 1)
        drop = rng.choice(inner, max(1, inner.size // 4), replace=False)
        keep = np.ones(table.polar_deg.size, bool)
        keep[drop] = False
        planes_keep = np.ones(table.plane_deg.size, bool)
    else:  # every other plane
        if n_planes < 8:
            return None
        keep = np.ones(table.polar_deg.size, bool)
        planes_keep = np.arange(table.plane_deg.size) % 2 == 0
        planes_keep[-1] = True
        if table.periodic and (table.plane_deg.size - 1) % 2:
            return None  # an odd count cannot keep the 0/360 pair periodic
    reduced = AngularTable(table.polar_deg[keep], table.plane_deg[planes_keep],
                           table.candela[np.ix_(planes_keep, keep)], table.rotation,
                           table.periodic)
    held = ~np.outer(planes_keep, keep)
    if table.periodic:
        held[-1] = False  # the repeated 360 plane is plane 0
    nodes = table.node_directions()[held]
    return reduced, nodes, table.candela[held]


def _cv_file(args) -> list[dict]:
    """Rows of every scheme and model on one corpus file (name, table)."""
    name, table = args
    rows = []
    rng = np.random.default_rng(7)
    for scheme in ("every other polar", "every other plane", "random 25% polar"):
        case = leave_out(table, scheme, rng)
        if case is None:
            continue
        reduced, dirs, held = case
        peak = table.candela_max
        for model_name in ANALYTIC_MODELS:
            try:
                model = build_model(model_name, reduced)
                err = model(dirs) - held
            except Exception as exc:  # noqa: BLE001
                print(f"  {name} {scheme} {model_name}: {exc}")
                continue
            rows.append({"file": name, "scheme": scheme, "model": model_name,
                         "nrms": float(np.sqrt(np.mean(err ** 2)) / peak)})
    return rows


def run_cv(quick: bool) -> list[dict]:
    """Every corpus file by leave-out cross-validation, spread over worker processes."""
    files = [f for i, f in enumerate(corpus_tables()) if not (quick and i % 6)]
    rows = []
    with ProcessPoolExecutor(WORKERS) as pool:
        for (name, _), file_rows in zip(files, pool.map(_cv_file, files)):
            rows += file_rows
            print(f"  cv {name}", flush=True)
    return rows


# --------------------------------------------------------------------------------- speed
#: Tables whose tabulation error is measured (the default grid and the uniform one).
TABULATION_CASES = (("lobe12", "full 5x15", 0.0), ("cos^20", "full 10x30", 0.0),
                    ("lobe12", "full irregular", 0.10), ("batwing", "axial irregular", 0.02))

def _eval_chunk(args):
    name, table, dirs = args
    model = build_model(name, table)
    t0 = time.perf_counter()
    model(dirs)
    return time.perf_counter() - t0


def run_speed(quick: bool) -> list[dict]:
    table = sample_table(DISTRIBUTIONS["lobe12"], np.arange(0, 180.1, 5.0),
                         np.arange(0, 360, 15.0))
    rows = []
    n_fast = 200_000 if quick else 2_000_000
    n_slow = 20_000 if quick else 100_000
    rng = np.random.default_rng(0)
    for name in MODELS:
        n = n_fast if name in ("bilinear", "tabulated", "kernel-paper") else n_slow
        dirs = rng.standard_normal((n, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        builds, one, two = [], [], []
        for _ in range(3):
            t0 = time.perf_counter()
            model = build_model(name, table)
            builds.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            model(dirs)
            one.append(n / (time.perf_counter() - t0))
        with ProcessPoolExecutor(2) as pool:
            halves = [(name, table, dirs[: n // 2]), (name, table, dirs[n // 2:])]
            for _ in range(3):
                times = list(pool.map(_eval_chunk, halves))
                two.append(n / max(times))  # wall time of the slower half (model built in each)
        rows.append({"model": name, "build_s": statistics.median(builds),
                     "tabulation_error": getattr(model, "error", None),
                     "dirs_per_s_1core": statistics.median(one),
                     "dirs_per_s_2cores": statistics.median(two)})
        print(f"  speed {name}", flush=True)
    for dist_name, grid, noise in TABULATION_CASES:
        t = grid_table(TRUTHS[dist_name], grid, noise, SEEDS[0] if noise else 0)
        source = build_model("kernel", t)
        t0 = time.perf_counter()
        fast = build_model("tabulated", t, source=source)
        build = time.perf_counter() - t0
        uniform = build_model("tabulated", t, source=source, tolerance=0.0)
        rows.append({"model": "tabulation", "dist": dist_name, "grid": grid, "noise": noise,
                     "support": np.ravel(source.support).tolist(), "build_s": build,
                     "shape": list(fast.grid.candela.shape), "error": fast.error,
                     "uniform_shape": list(uniform.grid.candela.shape),
                     "uniform_error": uniform.error,
                     "flux_vs_source": fast.flux() / source.flux() - 1.0})
        print(f"  tabulation {dist_name} {grid} {noise}", flush=True)
    base = next(r for r in rows if r["model"] == "bilinear")
    for r in rows:
        if r["model"] == "tabulation":
            continue
        r["speed_ratio_1core"] = r["dirs_per_s_1core"] / base["dirs_per_s_1core"]
        r["speed_ratio_2cores"] = r["dirs_per_s_2cores"] / base["dirs_per_s_2cores"]
        r["build_ratio"] = r["build_s"] / max(base["build_s"], 1e-9)
    return rows


# ------------------------------------------------------------------------------- report
def _mean(rows, key):
    return float(np.mean([r[key] for r in rows])) if rows else float("nan")


def pairs(analytic, model: str = "kernel") -> list[tuple[dict, dict]]:
    """(bilinear row, ``model`` row) of every analytic table (each seed its own table)."""
    key = ("dist", "grid", "noise", "seed")
    base = {tuple(r[k] for k in key): r for r in analytic if r["model"] == "bilinear"}
    return [(base[tuple(r[k] for k in key)], r) for r in analytic if r["model"] == model]


def goal_met(b: dict, k: dict) -> bool:
    """The goal per table: no worse than bilinear on clean data, better on noisy data."""
    return k["nrms"] <= b["nrms"] if b["noise"] == 0 else k["nrms"] < b["nrms"]


def summarise(analytic, cv, speed) -> str:
    lines = ["# bench/photometry results", "",
             f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
             f"{os.cpu_count()} cores. Analytic truths sampled on catalogue grids, "
             f"multiplicative noise (seeds {', '.join(map(str, SEEDS))}); nRMS = RMS error over "
             "the sphere relative to the true peak, flux error against the exact flux.", ""]
    pp = pairs(analytic)
    lines += ["## Verdict: kernel vs bilinear, per table (each seed a table)", "",
              "| symmetry | " + " | ".join(f"{n:.0%} noise" for n in NOISES) + " |",
              "|---|" + "---|" * len(NOISES)]
    for sym in dict.fromkeys(g[0] for g in GRIDS.values()):
        cells = []
        for n in NOISES:
            sel = [(b, k) for b, k in pp if b["symmetry"] == sym and b["noise"] == n]
            if not sel:  # an interrupted sweep: this level not run yet
                cells.append("-")
                continue
            ratio = np.mean([k["nrms"] / b["nrms"] for b, k in sel])
            cells.append(f"{sum(goal_met(b, k) for b, k in sel)}/{len(sel)} (x{ratio:.2f})")
        lines.append(f"| {sym} | " + " | ".join(cells) + " |")
    cells = []
    for n in NOISES:
        sel = [(b, k) for b, k in pp if b["noise"] == n]
        if not sel:
            cells.append("-")
            continue
        ratio = np.mean([k["nrms"] / b["nrms"] for b, k in sel])
        cells.append(f"**{sum(goal_met(b, k) for b, k in sel)}/{len(sel)}** (x{ratio:.2f})")
    lines += ["| all | " + " | ".join(cells) + " |", "",
              "(wins/tables: kernel nRMS <= bilinear's when clean, < when noisy; x: mean ratio "
              "kernel/bilinear.)", "", "Tables where the kernel does not meet the goal:", ""]
    losses = [(b, k) for b, k in pp if not goal_met(b, k)]
    for b, k in losses:
        lines.append(f"- {k['dist']} on {k['grid']}, {k['noise']:.0%} noise, seed {k['seed']}: "
                     f"{1e3 * k['nrms']:.3g} vs bilinear {1e3 * b['nrms']:.3g} x1e-3")
    if not losses:
        lines.append("- none")
    lines += ["", "## Flux error against the exact flux", "",
              "| noise | bilinear: median / worst | kernel: median / worst | kernel within "
              "bilinear's | kernel vs the table's flux: worst |", "|---|---|---|---|---|"]
    for n in NOISES:
        sel = [(b, k) for b, k in pp if b["noise"] == n]
        if not sel:
            continue
        fb = np.abs([b["flux_err"] for b, _ in sel])
        fk = np.abs([k["flux_err"] for _, k in sel])
        vs_table = max(abs((1 + k["flux_err"]) / (1 + k["table_flux_err"]) - 1) for _, k in sel)
        lines.append(f"| {n:.0%} | {100 * np.median(fb):.2f} / {100 * fb.max():.2f} % | "
                     f"{100 * np.median(fk):.2f} / {100 * fk.max():.2f} % | "
                     f"{int(np.sum(fk <= fb + 1e-4))}/{len(sel)} | {100 * vs_table:.2f} % |")
    scaled = pairs(analytic, TABLE_FLUX)
    if scaled:
        lines += ["", "The default model scaled to the table's flux (`preserve_flux=True`): its "
                  "flux error is the table's (bilinear column); its accuracy against bilinear "
                  "and against the unscaled model:", "",
                  "| noise | scaled: wins/tables vs bilinear | mean nRMS ratio scaled/unscaled "
                  "| tables where scaling lowers the nRMS |", "|---|---|---|---|"]
        own = {(k["dist"], k["grid"], k["noise"], k["seed"]): k for _, k in pp}
        for n in NOISES:
            sel = [(b, k) for b, k in scaled if b["noise"] == n]
            if not sel:
                continue
            ratios = [k["nrms"] / own[k["dist"], k["grid"], k["noise"], k["seed"]]["nrms"]
                      for _, k in sel]
            lines.append(f"| {n:.0%} | {sum(goal_met(b, k) for b, k in sel)}/{len(sel)} | "
                         f"x{np.mean(ratios):.3f} | {sum(r < 1 for r in ratios)}/{len(sel)} |")
    lines += ["", "## Analytic truth: nRMS (x1e-3), means over seeds", "",
              "| grid | dist | noise | bilinear | kernel | kernel / bilinear | flux err bilinear "
              "| flux err kernel |", "|---|---|---|---|---|---|---|---|"]
    for g in GRIDS:
        for d in TRUTHS:
            for n in NOISES:
                sel = [(b, k) for b, k in pp if (b["grid"], b["dist"], b["noise"]) == (g, d, n)]
                if not sel:
                    continue
                vb = np.mean([b["nrms"] for b, _ in sel])
                vk = np.mean([k["nrms"] for _, k in sel])
                mark = "" if all(goal_met(b, k) for b, k in sel) else " (loses)"
                lines.append(
                    f"| {g} | {d} | {n:.0%} | {1e3 * vb:.3g} | {1e3 * vk:.3g} | "
                    f"{vk / vb:.2f}{mark} | {100 * np.mean([b['flux_err'] for b, _ in sel]):+.2f} % "
                    f"| {100 * np.mean([k['flux_err'] for _, k in sel]):+.2f} % |")
    lines += ["", "## Real corpus, leave-out cross-validation: RMS error on held-out nodes "
              "(x1e-3 of the file's peak)", "",
              "| scheme | model | files | median | mean | better than bilinear |",
              "|---|---|---|---|---|---|"]
    for scheme in sorted({r["scheme"] for r in cv}):
        for m in ANALYTIC_MODELS:
            sel = [r for r in cv if r["scheme"] == scheme and r["model"] == m]
            if not sel:
                continue
            wins = 0
            for r in sel:
                b = next(x for x in cv if x["model"] == "bilinear" and x["file"] == r["file"]
                         and x["scheme"] == scheme)
                wins += r["nrms"] < b["nrms"]
            v = [r["nrms"] for r in sel]
            lines.append(f"| {scheme} | {m} | {len(sel)} | {1e3 * np.median(v):.3g} | "
                         f"{1e3 * np.mean(v):.3g} | {wins}/{len(sel)} |")
    lines += ["", "## Speed (lobe12 on 5x15 deg; medians of 3)", "",
              "| model | build s | Mdir/s 1 core | vs bilinear | Mdir/s 2 cores | vs bilinear |",
              "|---|---|---|---|---|---|"]
    for r in (r for r in speed if r["model"] != "tabulation"):
        lines.append(f"| {r['model']} | {r['build_s']:.3f} | {r['dirs_per_s_1core'] / 1e6:.3g} | "
                     f"{r['speed_ratio_1core']:.3g} | {r['dirs_per_s_2cores'] / 1e6:.3g} | "
                     f"{r['speed_ratio_2cores']:.3g} |")
        if r.get("tabulation_error"):
            e = r["tabulation_error"]
            lines.append(f"\n(tabulated vs the kernel it tabulates: RMS {e['rms']:.2g}, max "
                         f"{e['max']:.2g} of the peak over {e['samples']} directions)\n")
    tab = [r for r in speed if r["model"] == "tabulation"]
    if tab:
        lines += ["", "## Tabulated fast path against the kernel it tabulates (20k directions, "
                  "relative to the peak)", "",
                  "| table | kernel support | adaptive grid | RMS / max | uniform 0.5x1 deg | "
                  "RMS / max | flux vs kernel |", "|---|---|---|---|---|---|---|"]
        for r in tab:
            e, u = r["error"], r["uniform_error"]
            lines.append(f"| {r['dist']} {r['grid']} {r['noise']:.0%} | {r['support']} | "
                         f"{r['shape'][0]}x{r['shape'][1]} | {e['rms']:.2g} / {e['max']:.2g} | "
                         f"{r['uniform_shape'][0]}x{r['uniform_shape'][1]} | "
                         f"{u['rms']:.2g} / {u['max']:.2g} | {r['flux_vs_source']:+.1e} |")
    return "\n".join(lines) + "\n"


def plot(analytic, cv, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    ax = axes[0]
    width = 0.16
    x = np.arange(len(NOISES))
    for i, m in enumerate(ANALYTIC_MODELS):
        vals = [_mean([r for r in analytic if r["model"] == m and r["noise"] == n], "nrms")
                for n in NOISES]
        ax.bar(x + (i - 1.5) * width, vals, width, label=m)
    ax.set_xticks(x, [f"{n:.0%} noise" for n in NOISES])
    ax.set_yscale("log")
    ax.set_ylabel("mean normalised RMS error vs analytic truth")
    ax.set_title("Analytic distributions, all grids")
    ax.legend(fontsize=8)
    ax = axes[1]
    schemes = sorted({r["scheme"] for r in cv})
    cv_models = ANALYTIC_MODELS
    x = np.arange(len(schemes))
    for i, m in enumerate(cv_models):
        vals = [np.median([r["nrms"] for r in cv if r["model"] == m and r["scheme"] == s]
                          or [np.nan]) for s in schemes]
        ax.bar(x + (i - 1.5) * 0.2, vals, 0.2, label=m)
    ax.set_xticks(x, schemes, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("median RMS error on held-out nodes / peak")
    ax.set_title("Real corpus, leave-out cross-validation")
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sweep (smoke test)")
    parser.add_argument("--phases", default="analytic,cv,speed",
                        help="comma-separated phases to run now; the others are read from "
                             "their saved results_<phase>.json (run phases in parallel)")
    parser.add_argument("--report-only", action="store_true",
                        help="only merge the saved phase results into the report and plot")
    parser.add_argument("--workers", type=int, default=WORKERS,
                        help="worker processes of the analytic and cv phases")
    args = parser.parse_args()
    globals()["WORKERS"] = max(1, args.workers)
    suffix = "_quick" if args.quick else ""
    runners = {"analytic": run_analytic, "cv": run_cv, "speed": run_speed}
    results = {}
    meta_path = OUT / f"results_load{suffix}.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    for phase in runners:
        path = OUT / f"results_{phase}{suffix}.json"
        if not args.report_only and phase in args.phases.split(","):
            print(f"{phase} ...", flush=True)
            start, load = time.time(), os.getloadavg()[0]
            results[phase] = runners[phase](args.quick)
            # phases may run in parallel processes: merge into what the others wrote meanwhile
            meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
            meta[phase] = {"start": time.strftime("%H:%M", time.gmtime(start)),
                           "end": time.strftime("%H:%M", time.gmtime()),
                           "load_start": load, "load_end": os.getloadavg()[0]}
            with atomic_open(meta_path) as f:
                f.write(json.dumps(meta, indent=1))
            with atomic_open(path) as f:
                f.write(json.dumps(results[phase], indent=1))
        elif path.is_file():
            results[phase] = json.loads(path.read_text())
    if len(results) < len(runners):
        print("missing phases:", ", ".join(sorted(set(runners) - set(results))))
        return
    text = summarise(results["analytic"], results["cv"], results["speed"])
    text += "\n## Load (1-minute load average on this 2-core machine, UTC)\n\n" + "\n".join(
        f"- {phase}: {m['start']}-{m['end']}, load {m['load_start']:.1f} -> {m['load_end']:.1f}"
        for phase, m in meta.items()) + "\n"
    with atomic_open(OUT / f"results{suffix}.md") as f:
        f.write(text)
    plot(results["analytic"], results["cv"], OUT / f"accuracy{suffix}.png")
    print(text)


if __name__ == "__main__":
    main()
