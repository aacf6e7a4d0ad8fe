"""Scaling run of the hierarchical radiosity solver (issue 5 §3, last paragraph).

    nice -n 10 python3 bench/scaling/run.py [--exponents 3,4,5,6,3.5,4.5,5.5] [--series fixed,follow]
        [--error-target 0.1] [--budget 1000] [--follow-ratio 0.25] [--follow-cap 60000]
        [--occluders solver|input] [--timeout 600] [--mem-cap-gb 12] [--total-budget 2700]
        [--radiosity DIR] [--chunk-rays N] [--merge] [--out DIR] [--report-only]

The published results: ``--radiosity <git archive of radiosity/ at 5b73e1c>`` (a frozen copy,
since the engine was being edited during the run), the defaults, then
``--exponents 5.5,6 --series follow --follow-cap 125000 --merge`` (about 17 + 17 min).

Time and peak memory of the indirect solve against the number of *input* triangles
(10^3 ... 10^6) on the synthetic room of :mod:`scene` (fixed room, 12 objects whose tessellation
grows), in two series:

* ``fixed``  -- the solver-mesh budget stays at ``--budget`` root patches (``solve_indirect``'s
  default): the remesher absorbs the input, so only the mesh phase should follow the input.
* ``follow`` -- ``target_patches = --follow-ratio x input`` (capped at ``--follow-cap``, where
  the solve would pass ~12 GB): the question whether HR with clustering grows near-linearly in
  the number of patches.

Each size runs in its own subprocesses, one per phase, so that the peak resident memory of each
is clean (``os.wait4`` rusage of that child; a watchdog polls ``/proc/<pid>/status`` and kills a
child above ``--mem-cap-gb``; ``--timeout`` seconds per child). Failures are recorded as such.

* **mesh** phase: ``build_solver_mesh`` (pymeshlab clean + midpoint pre-split + isotropic remesh)
  of the input scene; the solver mesh goes to a temporary ``.npz``.
* **solve** phase: ``solve_indirect`` on that solver mesh (so its own ``times['mesh']`` is ~0),
  the point source's shadowed direct light as the ``direct`` callable.
* **whole** = Embree occluders of the input + mesh + solve (times added; peak = the larger of the
  two children's, a lower bound of a one-process pipeline's peak).

``--occluders solver`` (default) builds the solve's Embree scene from the solver mesh itself;
``input`` uses the input triangles as ``usdgonio solve`` does -- on curved input the remeshed
chords then lie *inside* the input surface and are shadowed by it (see results.md).

Exponents are log-log least-squares fits ``t ~ n^p`` over the successful sizes (all of them,
and the upper half, where fixed costs no longer dominate). Wall times carry the load of other
processes on this shared 2-core machine (the 1-min load average is recorded per child); CPU
times (user + system of the child) are recorded too.

Writes ``results.json``, ``results.md`` and ``scaling.png`` next to this file (atomically).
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

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]

PHASES = ("mesh", "solve")


# ------------------------------------------------------------------------------ children
def _rss_mb() -> float:
    """Current resident set size of this process [MB] (VmRSS)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _child(args) -> None:
    """One phase of one size; prints one JSON line on stdout."""
    sys.path.insert(0, str(HERE))
    t0 = time.perf_counter()
    from scene import build_scene, point_light, resolution_for  # noqa: E402

    import radiosity  # noqa: E402  (first: the path the run records)
    from radiosity.hr import SolverMesh, build_solver_mesh, solve_indirect  # noqa: E402
    from radiosity.visibility import Occluders  # noqa: E402

    out: dict = {"radiosity": str(Path(radiosity.__file__).parent), "import_s":
                 time.perf_counter() - t0}
    t = time.perf_counter()
    scene = build_scene(args.n)
    conc = scene.concatenated()
    out["scene_s"] = time.perf_counter() - t
    out["n_input"] = int(len(conc.triangles))
    out["resolution"] = list(resolution_for(args.n))
    if args.child == "mesh":
        out["rss_before_mb"] = _rss_mb()
        t = time.perf_counter()
        m = build_solver_mesh(scene, target_patches=args.tp)
        out["mesh_s"] = time.perf_counter() - t
        out["patches"] = len(m)
        out["target_length_m"] = m.target_length
        np.savez(args.mesh, tri=m.tri, rho=m.rho, material=m.material, flipped=m.flipped,
                 target_length=m.target_length)
    else:
        t = time.perf_counter()
        occ_in = Occluders(conc.points, conc.triangles)
        out["occluders_input_s"] = time.perf_counter() - t
        with np.load(args.mesh) as z:
            m = SolverMesh(tri=z["tri"], rho=z["rho"], material=z["material"],
                           flipped=z["flipped"], target_length=float(z["target_length"]))
        out["patches"] = len(m)
        t = time.perf_counter()
        if args.occluders == "solver":
            occ = Occluders(m.tri.reshape(-1, 3), np.arange(3 * len(m)).reshape(-1, 3))
            del occ_in
        else:
            occ = occ_in
        out["occluders_solve_s"] = time.perf_counter() - t
        log = []
        t_solve = time.perf_counter()

        def say(msg):
            log.append(f"{time.perf_counter() - t_solve:8.1f}s rss {_rss_mb():7.0f} MB  {msg}")
            print(log[-1], file=sys.stderr, flush=True)

        out["rss_before_mb"] = _rss_mb()
        t = time.perf_counter()
        kw = {"visibility": _chunked_visibility(args.chunk_rays)} if args.chunk_rays else {}
        sol = solve_indirect(m, point_light(occ), occ, error_target=args.error_target, seed=0,
                             progress=say, **kw)
        out["solve_s"] = time.perf_counter() - t
        st = sol.stats.as_dict()
        out["stats"] = st
        out["initial_links"] = next((int(s.split("initial links:")[1]) for s in log
                                     if "initial links:" in s), None)
        em, ab = sol.emitted_flux, sol.absorbed_flux
        out["emitted_lm"] = em
        out["absorbed_lm"] = ab
        out["balance"] = (ab - em) / em if em > 0 else None
        out["log"] = log
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    out["self_maxrss_mb"] = ru.ru_maxrss / 1024.0
    print("RESULT " + json.dumps(out), flush=True)


def _chunked_visibility(max_rays: int):
    """Experiment (``--chunk-rays``), *not* the solver's default: the links' visibility
    (``solve_indirect(visibility=...)``, new links and re-tests of blocked links with up to 256
    rays each) cast at most ``max_rays`` rays per call (same estimator, other random draws), to
    measure what chunking would save in peak memory."""
    from radiosity.hr.links import link_visibility

    def chunked(elem, tree, recv, send, occluders, n_rays, rng):
        step = max(1, int(max_rays) // int(n_rays))
        if len(recv) <= step:
            return link_visibility(elem, tree, recv, send, occluders, n_rays, rng)
        return np.concatenate([link_visibility(elem, tree, recv[i:i + step], send[i:i + step],
                                               occluders, n_rays, rng)
                               for i in range(0, len(recv), step)])

    return chunked


# ------------------------------------------------------------------------------- parent
def _proc_rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except (FileNotFoundError, ProcessLookupError):
        pass
    return 0.0


def run_child(cmd: list[str], env: dict, timeout: float, mem_cap_mb: float, log_path: Path):
    """Run ``cmd``; returns (status, result dict or None, rusage-based info)."""
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    with open(log_path, "w") as err:
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, env=env, text=True)
        status = "ok"
        watch_peak = 0.0
        ru = None
        rc = None
        while True:
            pid, st, ru_ = os.wait4(p.pid, os.WNOHANG)
            if pid == p.pid:
                rc, ru = os.waitstatus_to_exitcode(st), ru_
                break
            rss = _proc_rss_mb(p.pid)
            watch_peak = max(watch_peak, rss)
            el = time.perf_counter() - t0
            if rss > mem_cap_mb:
                status = f"memory cap ({mem_cap_mb / 1024:.0f} GB) exceeded"
            elif el > timeout:
                status = f"time-out ({timeout:.0f} s)"
            if status != "ok":
                p.kill()
                _, st, ru = os.wait4(p.pid, 0)
                rc = os.waitstatus_to_exitcode(st)
                break
            time.sleep(0.25)
        p.returncode = rc
        stdout = p.stdout.read()
        p.stdout.close()
    wall = time.perf_counter() - t0
    info = {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "maxrss_mb": ru.ru_maxrss / 1024.0,
            "watch_peak_mb": watch_peak, "load1_start": load0, "load1_end": os.getloadavg()[0],
            "returncode": rc}
    res = None
    for line in stdout.splitlines():
        if line.startswith("RESULT "):
            res = json.loads(line[7:])
    if status == "ok" and (rc != 0 or res is None):
        tail = log_path.read_text().strip().splitlines()[-1:] if log_path.exists() else []
        status = f"failed (exit {rc}): {tail[0] if tail else 'no output'}"
        if rc == -9:
            status = "killed (signal 9, likely the kernel's OOM killer)"
    return status, res, info


def fit(n, y):
    """Least-squares exponent p and prefactor of ``y = c n^p`` in log-log; None if < 2 points."""
    n, y = np.asarray(n, float), np.asarray(y, float)
    ok = (n > 0) & (y > 0) & np.isfinite(y)
    if ok.sum() < 2:
        return None
    p, c = np.polyfit(np.log10(n[ok]), np.log10(y[ok]), 1)
    return {"p": float(p), "c": float(10 ** c), "points": int(ok.sum())}


def _atomic_write(path: Path, text: str | bytes) -> None:
    from radiosity.atomic import atomic_open

    with atomic_open(path, "wb" if isinstance(text, bytes) else "w") as f:
        f.write(text)


def summarise(runs: list[dict]) -> dict:
    """Exponents per series and phase (input triangles; patches; links)."""
    out = {}
    for series in sorted({r["series"] for r in runs}):
        rs = sorted([r for r in runs if r["series"] == series and r["status"] == "ok"],
                    key=lambda r: r["n_input"])
        if not rs:
            continue
        n = [r["n_input"] for r in rs]
        k = [r["patches"] for r in rs]
        half = rs[len(rs) // 2:] if len(rs) >= 4 else rs
        nh = [r["n_input"] for r in half]
        wide = max(k) >= 2 * min(k)     # a fit against patches needs a range of patches
        fk = (lambda x, y: fit(x, y)) if wide else (lambda x, y: None)
        d = {}
        for key in ("mesh_s", "solve_s", "whole_s", "mesh_cpu_s", "solve_cpu_s", "mesh_peak_mb",
                    "solve_peak_mb", "whole_peak_mb", "solve_delta_mb"):
            d[key] = {"vs_input": fit(n, [r[key] for r in rs]),
                      "vs_input_upper": fit(nh, [r[key] for r in half]),
                      "vs_patches": fk(k, [r[key] for r in rs])}
        d["patches_vs_input"] = fit(n, k)
        d["links_vs_patches"] = fk(k, [r["links"] for r in rs])
        d["initial_links_vs_patches"] = fk(k, [r["initial_links"] for r in rs])
        out[series] = d
    return out


def _fmt_p(f):
    return "–" if f is None else f"{f['p']:.2f}"


def write_markdown(meta: dict, runs: list[dict], summ: dict) -> str:
    L = ["# Scaling of the hierarchical radiosity solver (`bench/scaling`)", "",
         f"Generated by `bench/scaling/run.py` on {meta['date']} ({meta['cpus']} cores, shared; "
         f"1-min load average {meta['load_min']:.1f}–{meta['load_max']:.1f} during the runs). "
         f"Solver: `{meta['radiosity']}` (commit {meta['commit']}). Error target "
         f"{meta['error_target']}, seed 0, occluders of the solve: {meta['occluders']}.", "",
         "Scene: fixed 8 x 6 x 3 m room (12 triangles), 6 geodesic spheres + 6 tessellated "
         "cubes floating in a 4 x 3 grid, one isotropic 1000 cd point source 0.3 m under the "
         "ceiling; only the objects' tessellation grows. Bottlenecks, bugs and profiles found "
         "by this run: `findings.md`.", ""]
    titles = {"fixed": f"Series 1: fixed solver-mesh budget ({meta['budget']} root patches)",
              "follow": f"Series 2: budget follows the input ({meta['follow_ratio']} x input, "
                        f"capped at {meta['follow_cap']})",
              "follow_chunked": "Experiment: series 2 with the blocked-link re-tests cast in "
                                "batches of at most 2^20 rays (`--chunk-rays 1048576`, a "
                                "wrapper in this bench, not the solver's code; time-out "
                                "1200 s)"}
    names = [x for x in titles if any(r["series"] == x for r in runs)]
    names += sorted({r["series"] for r in runs} - set(names))
    for series in names:
        title = titles.get(series, series)
        rs = sorted([r for r in runs if r["series"] == series], key=lambda r: r["n_request"])
        if not rs:
            continue
        L += [f"## {title}", "",
              "| input tri | budget | root patches | mesh s (CPU) | solve s (CPU) | whole s | "
              "mesh peak MB | solve peak MB | elements | links (initial) | rays | rounds | "
              "estimate | stop | balance | load |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|"]
        for r in rs:
            if r["status"] != "ok":
                tail = [t for t in r.get("solve_log_tail", []) if "rss" in t]
                last = " ".join(tail[-1].split()) if tail else ""
                L.append(f"| {r.get('n_input', r['n_request'])} | {r['budget']} | "
                         f"{r.get('patches', '–')} | {r.get('mesh_s', float('nan')):.1f} | "
                         f"**{r['status']}**" + (f" (last: {last})" if last else "") +
                         f" | | {r.get('mesh_peak_mb', float('nan')):.0f} | "
                         f"{r.get('solve_peak_mb', float('nan')):.0f} | | | | | | | | "
                         f"{r.get('load', float('nan')):.1f} |")
                continue
            L.append(f"| {r['n_input']} | {r['budget']} | {r['patches']} | {r['mesh_s']:.1f} "
                     f"({r['mesh_cpu_s']:.1f}) | {r['solve_s']:.1f} ({r['solve_cpu_s']:.1f}) | "
                     f"{r['whole_s']:.1f} | {r['mesh_peak_mb']:.0f} | "
                     f"{r['solve_peak_mb']:.0f} | {r['elements']} | {r['links']} "
                     f"({r['initial_links']}) | {r['rays']:.3g} | {r['rounds']} | "
                     f"{r['estimate']:.3f} | {r['stop_reason']} | {100 * r['balance']:+.2f} % | "
                     f"{r['load']:.1f} |")
        s = summ.get(series)
        if s:
            L += ["", "Fitted exponents p of y ~ n^p (log-log least squares; all sizes / upper "
                      "half; against root patches):", "",
                  "| quantity | vs input (all) | vs input (upper half) | vs root patches |",
                  "|---|---:|---:|---:|"]
            for key, name in (("mesh_s", "mesh time (wall)"), ("mesh_cpu_s", "mesh time (CPU)"),
                              ("solve_s", "solve time (wall)"), ("solve_cpu_s", "solve time (CPU)"),
                              ("whole_s", "whole time (wall)"), ("mesh_peak_mb", "mesh peak RSS"),
                              ("solve_peak_mb", "solve peak RSS"),
                              ("solve_delta_mb", "solve peak RSS above its start"),
                              ("whole_peak_mb", "whole peak RSS")):
                f = s[key]
                L.append(f"| {name} | {_fmt_p(f['vs_input'])} | {_fmt_p(f['vs_input_upper'])} "
                         f"| {_fmt_p(f['vs_patches'])} |")
            L.append(f"| root patches | {_fmt_p(s['patches_vs_input'])} | | |")
            L.append(f"| links (final) | | | {_fmt_p(s['links_vs_patches'])} |")
            L.append(f"| initial links | | | {_fmt_p(s['initial_links_vs_patches'])} |")
        L.append("")
    L += ["Columns: *mesh* = `build_solver_mesh` (pymeshlab); *solve* = `solve_indirect` on the "
          "solver mesh (CPU: user + system of the whole solve child, which also builds the scene "
          "and the input's occluders, <= 2 s); *whole* = input occluders + mesh + solve "
          "(wall); peaks are the children's "
          "maximum resident set sizes (each phase its own process); *balance* = (absorbed − "
          "emitted) / emitted flux of the closed room; *load* = 1-min load average at the start "
          "of the solve child.", ""]
    return "\n".join(L)


def plot(runs: list[dict], summ: dict, path: Path) -> None:
    """Three log-log panels: times and peak memory against input triangles, links against root
    patches; runs that failed are drawn hollow at the time / memory they had reached."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(17, 5.2))
    style = {"fixed": ("o", "-"), "follow": ("s", "--"), "follow_chunked": ("^", ":")}
    for series in sorted({r["series"] for r in runs}, key=lambda x: list(style).index(x)
                         if x in style else 9):
        m, ls = style.get(series, ("d", "-."))
        rs = sorted([r for r in runs if r["series"] == series and r["status"] == "ok"],
                    key=lambda r: r["n_input"])
        bad = [r for r in runs if r["series"] == series and r["status"] != "ok"
               and "n_input" in r]
        n = np.array([r["n_input"] for r in rs], float)
        for key, c in (("mesh_s", "C0"), ("solve_s", "C1"), ("whole_s", "C2")):
            if series == "follow_chunked" and key != "solve_s":
                continue
            f = summ.get(series, {}).get(key, {}).get("vs_input")
            lab = f"{series}: {key[:-2]}" + (f" (p={f['p']:.2f})" if f else "")
            rr = rs
            if key == "mesh_s":  # the mesh phase also of sizes whose solve failed
                rr = sorted([r for r in runs if r["series"] == series and "mesh_s" in r],
                            key=lambda r: r["n_input"])
            ax[0].loglog([r["n_input"] for r in rr], [r[key] for r in rr], m + ls, color=c,
                         label=lab)
        for key, c in (("mesh_peak_mb", "C0"), ("solve_peak_mb", "C1")):
            if series == "follow_chunked" and key != "solve_peak_mb":
                continue
            f = summ.get(series, {}).get(key, {}).get("vs_input")
            lab = f"{series}: {key[:-8]} peak" + (f" (p={f['p']:.2f})" if f else "")
            ax[1].loglog(n, [r[key] / 1024 for r in rs], m + ls, color=c, label=lab)
        if bad:
            nb = [r["n_input"] for r in bad]
            ax[0].loglog(nb, [r["solve_info"]["wall_s"] if "solve_info" in r else np.nan
                              for r in bad], m, mfc="none", color="r", ms=9,
                         label=f"{series}: solve killed (time reached)")
            ax[1].loglog(nb, [r.get("solve_peak_mb", np.nan) / 1024 for r in bad], m,
                         mfc="none", color="r", ms=9, label=f"{series}: solve killed (peak)")
        rk = sorted(rs, key=lambda r: r["patches"])
        k = np.array([r["patches"] for r in rk], float)
        col = {"fixed": "C3", "follow": "C4"}.get(series, "C5")
        ax[2].loglog(k, [r["links"] for r in rk], m + "-", color=col,
                     label=f"{series}: final links")
        ax[2].loglog(k, [r["initial_links"] for r in rk], m + ":", color=col,
                     label=f"{series}: initial links")
    ax[1].axhline(12.0, color="r", lw=0.6, ls=":")
    for a, t, xl, yl in ((ax[0], "time", "input triangles", "s"),
                         (ax[1], "peak resident memory (12 GB cap dotted)", "input triangles",
                          "GB"),
                         (ax[2], "links against root patches", "root patches", "links")):
        a.set_title(t)
        a.set_xlabel(xl)
        a.set_ylabel(yl)
        a.grid(True, which="both", alpha=0.3)
    if len(ax[2].lines):
        xs = np.array(ax[2].get_xlim())
        ax[2].loglog(xs, 80 * xs, color="k", lw=0.6, ls="--", label="80 per patch (slope 1)")
    for a in ax:
        a.legend(fontsize=7)
    fig.tight_layout()
    from radiosity.atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--child", choices=PHASES, help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--tp", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--mesh", help=argparse.SUPPRESS)
    ap.add_argument("--exponents", default="3,4,5,6,3.5,4.5,5.5",
                    help="log10 of the input triangle counts, in run order")
    ap.add_argument("--series", default="fixed,follow")
    ap.add_argument("--error-target", type=float, default=0.1)
    ap.add_argument("--budget", type=int, default=1000, help="fixed series' target_patches")
    ap.add_argument("--follow-ratio", type=float, default=0.25)
    ap.add_argument("--follow-cap", type=int, default=60000)
    ap.add_argument("--occluders", choices=("solver", "input"), default="solver")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per child")
    ap.add_argument("--mem-cap-gb", type=float, default=12.0)
    ap.add_argument("--total-budget", type=float, default=2700.0,
                    help="no new size is started after this many seconds")
    ap.add_argument("--radiosity", default=None,
                    help="directory prepended to PYTHONPATH (a snapshot of the engine)")
    ap.add_argument("--chunk-rays", type=int, default=0,
                    help="experiment: cast the solver's blocked-link re-tests in batches of at "
                         "most this many rays (0 = the solver as it is)")
    ap.add_argument("--out", default=str(HERE), help="directory for results.*")
    ap.add_argument("--report-only", action="store_true",
                    help="rewrite results.md and scaling.png from results.json, run nothing")
    ap.add_argument("--merge", action="store_true",
                    help="keep earlier runs in results.json not re-run now")
    args = ap.parse_args(argv)
    if args.child:
        _child(args)
        return 0
    if args.report_only:
        data = json.loads((Path(args.out) / "results.json").read_text())
        meta, runs = data["meta"], data["runs"]
        summ = summarise(runs)
        data["summary"] = summ
        out_dir = Path(args.out)
        _atomic_write(out_dir / "results.json", json.dumps(data, indent=1))
        _atomic_write(out_dir / "results.md", write_markdown(meta, runs, summ))
        plot(runs, summ, out_dir / "scaling.png")
        return 0
    if not (args.error_target > 0):
        ap.error(f"--error-target must be > 0, got {args.error_target}")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    logs = out_dir / "logs"
    logs.mkdir(exist_ok=True)
    env = dict(os.environ)
    if args.radiosity:
        env["PYTHONPATH"] = args.radiosity + os.pathsep + env.get("PYTHONPATH", "")
    commit = "unknown"
    src = Path(args.radiosity or ROOT)
    if (src / "COMMIT").exists():
        commit = (src / "COMMIT").read_text().strip() + " (snapshot)"
    else:
        try:
            commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                    capture_output=True, text=True).stdout.strip() + " + working tree"
        except OSError:
            pass
    exps = [float(e) for e in args.exponents.split(",") if e.strip()]
    series = [s.strip() for s in args.series.split(",") if s.strip()]
    plan = [(e, s) for e in exps for s in series]
    runs = []
    prev = out_dir / "results.json"
    if args.merge and prev.exists():
        runs = json.loads(prev.read_text())["runs"]
    tmpdir = Path(tempfile.mkdtemp(prefix="hr_scaling_"))
    t_start = time.perf_counter()
    loads = []
    meta = {}
    for e, s in plan:
        n_req = int(round(10 ** e))
        tp = args.budget if s == "fixed" else int(min(args.follow_cap,
                                                      max(50, round(args.follow_ratio * n_req))))
        rec = {"series": s, "exponent": e, "n_request": n_req, "budget": tp}
        runs = [r for r in runs if not (r["series"] == s and r["n_request"] == n_req)]
        if time.perf_counter() - t_start > args.total_budget:
            rec["status"] = "skipped (bench time budget)"
            runs.append(rec)
            continue
        mesh_file = tmpdir / f"{s}_{n_req}.npz"
        base = [sys.executable, str(Path(__file__).resolve()), "--n", str(n_req), "--tp", str(tp),
                "--mesh", str(mesh_file), "--error-target", str(args.error_target),
                "--occluders", args.occluders, "--chunk-rays", str(args.chunk_rays)]
        tag = f"{s}_1e{e:g}"
        print(f"[{time.perf_counter() - t_start:7.0f}s] {tag}: mesh (budget {tp})", flush=True)
        st, res, info = run_child(base + ["--child", "mesh"], env, args.timeout,
                                  args.mem_cap_gb * 1024, logs / f"{tag}_mesh.log")
        loads += [info["load1_start"], info["load1_end"]]
        rec["mesh_info"] = info
        if res:
            rec.update(n_input=res["n_input"], patches=res["patches"], mesh_s=res["mesh_s"],
                       mesh_cpu_s=info["cpu_s"], mesh_peak_mb=info["maxrss_mb"],
                       target_length_m=res["target_length_m"], resolution=res["resolution"])
            meta["radiosity"] = res["radiosity"]
        if st != "ok":
            rec["status"] = f"mesh: {st}"
            runs.append(rec)
            _write(out_dir, args, runs, loads, meta, commit)
            print(f"    {rec['status']}", flush=True)
            continue
        print(f"    {res['n_input']} input -> {res['patches']} patches in {res['mesh_s']:.1f} s; "
              f"solve", flush=True)
        st, res2, info2 = run_child(base + ["--child", "solve"], env, args.timeout,
                                    args.mem_cap_gb * 1024, logs / f"{tag}_solve.log")
        loads += [info2["load1_start"], info2["load1_end"]]
        rec["solve_info"] = info2
        rec["load"] = info2["load1_start"]
        rec["solve_peak_mb"] = info2["maxrss_mb"]
        if st != "ok":
            rec["status"] = f"solve: {st}"
            lp = logs / f"{tag}_solve.log"
            rec["solve_log_tail"] = lp.read_text().strip().splitlines()[-8:] if lp.exists() else []
            runs.append(rec)
            _write(out_dir, args, runs, loads, meta, commit)
            print(f"    {rec['status']}", flush=True)
            continue
        stt = res2["stats"]
        rec.update(status="ok", solve_s=res2["solve_s"], solve_cpu_s=info2["cpu_s"],
                   occluders_input_s=res2["occluders_input_s"],
                   occluders_solve_s=res2["occluders_solve_s"],
                   whole_s=res2["occluders_input_s"] + rec["mesh_s"] + res2["solve_s"]
                   + (res2["occluders_solve_s"] if args.occluders == "solver" else 0.0),
                   whole_peak_mb=max(rec["mesh_peak_mb"], info2["maxrss_mb"]),
                   solve_delta_mb=info2["maxrss_mb"] - res2["rss_before_mb"],
                   solve_rss_before_mb=res2["rss_before_mb"],
                   elements=stt["elements"], leaves=stt["leaves"], links=stt["links"],
                   cluster_links=stt["cluster_links"], rays=stt["rays"], rounds=stt["rounds"],
                   iterations=stt["iterations"], estimate=stt["error_estimate"],
                   converged=stt["converged"], stop_reason=stt["stop_reason"],
                   solver_times=stt["times"], error_parts=stt["error_parts"],
                   initial_links=res2["initial_links"], balance=res2["balance"],
                   emitted_lm=res2["emitted_lm"], absorbed_lm=res2["absorbed_lm"],
                   log=res2["log"])
        runs.append(rec)
        print(f"    solve {res2['solve_s']:.1f} s, {stt['links']} links, estimate "
              f"{stt['error_estimate']:.3f} ({stt['stop_reason']}), peak "
              f"{info2['maxrss_mb']:.0f} MB", flush=True)
        # results after every size, so an interrupted bench keeps what it measured
        _write(out_dir, args, runs, loads, meta, commit)
    _write(out_dir, args, runs, loads, meta, commit)
    for f in tmpdir.iterdir():
        f.unlink()
    tmpdir.rmdir()
    print(f"done in {time.perf_counter() - t_start:.0f} s; {out_dir / 'results.md'}")
    return 0


def _write(out_dir, args, runs, loads, meta, commit):
    summ = summarise(runs)
    m = {"date": time.strftime("%Y-%m-%d %H:%M"), "cpus": os.cpu_count(),
         "load_min": min(loads) if loads else float("nan"),
         "load_max": max(loads) if loads else float("nan"),
         "radiosity": meta.get("radiosity", "?"), "commit": commit,
         "error_target": args.error_target, "occluders": args.occluders, "budget": args.budget,
         "follow_ratio": args.follow_ratio, "follow_cap": args.follow_cap,
         "timeout_s": args.timeout, "mem_cap_gb": args.mem_cap_gb, "chunk_rays": args.chunk_rays}
    _atomic_write(out_dir / "results.json", json.dumps({"meta": m, "summary": summ, "runs": runs},
                                                       indent=1))
    _atomic_write(out_dir / "results.md", write_markdown(m, runs, summ))
    plot(runs, summ, out_dir / "scaling.png")


if __name__ == "__main__":
    sys.exit(main())
