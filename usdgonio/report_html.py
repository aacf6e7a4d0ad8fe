"""Lighting report of a baked stage (``usdgonio report``): HTML, or PDF through headless Chromium.

Everything comes from the baked stage: every ``GonioSensorGrid`` (the stage's own grids and the
sensors of ``solve --sensors``, recorded under ``GonioLightmaps/Sensors``) with its
``gonio:sensor:illuminance{,Direct,Indirect}`` values, the lights (``usdgonio light list``'s
reading), and the solve's settings, error estimate and time on the ``GonioBakeSettings`` prim.

Per grid: the average Em, Emin, Emax (lux), the uniformity U0 = Emin / Em and Emin / Emax
(EN 12464-1 specifies a task area by a maintained Em and a U0), an isolux / false-colour plot of
the grid on its own plane with the luminaires marked, and the values table. A requirement
``Em:U0`` (e.g. ``500:0.6``; ``GRID=500:0.6`` for one grid, by prim path or name) is checked as
Em >= required Em and U0 >= required U0. Lengths are metres in the engine frame (Z-up).
"""

from __future__ import annotations

import base64
import html
import io
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import UsdGonioError

__all__ = ["GridResult", "Requirement", "read_baked_results", "grid_stats", "parse_requirement",
           "render_html", "write_report", "find_chromium", "CHROMIUM_FLAGS"]

#: Flags for a headless Chromium that touches nothing outside its own profile folder.
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync")


class ReportError(UsdGonioError):
    """A stage or requirement the report cannot use (one line)."""


@dataclass
class GridResult:
    """One sensor grid: ``points`` (n, 3) m (engine frame), unit ``normals``, lux per sensor."""

    path: str
    points: np.ndarray
    normals: np.ndarray
    total: np.ndarray
    direct: np.ndarray
    indirect: np.ndarray

    @property
    def name(self) -> str:
        return self.path.rsplit("/", 1)[-1]


@dataclass(frozen=True)
class Requirement:
    """Required average illuminance [lux] and uniformity U0 for one grid (``grid`` None: all)."""

    em: float
    u0: float
    grid: str | None = None

    def applies(self, grid: GridResult) -> bool:
        return self.grid is None or self.grid in (grid.path, grid.name)

    def __str__(self) -> str:
        return f"Em \u2265 {self.em:g} lx, U0 \u2265 {self.u0:g}"


def parse_requirement(text: str) -> Requirement:
    """``"500:0.6"`` or ``"GRID=500:0.6"`` -> :class:`Requirement` (:class:`ReportError` else)."""
    grid, _, spec = text.rpartition("=")
    try:
        em_text, u0_text = spec.split(":")
        em, u0 = float(em_text), float(u0_text)
    except ValueError:
        raise ReportError(f"--require {text!r}: expected Em:U0 (e.g. 500:0.6) or "
                          f"GRID=Em:U0") from None
    if not (np.isfinite(em) and em >= 0 and np.isfinite(u0) and 0 <= u0 <= 1):
        raise ReportError(f"--require {text!r}: Em must be >= 0 lux and U0 in [0, 1]")
    return Requirement(em, u0, grid or None)


def grid_stats(values) -> dict:
    """Em (mean), Emin, Emax [lux], U0 = Emin / Em and Ud = Emin / Emax (None when undefined)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"n": 0, "em": None, "emin": None, "emax": None, "u0": None, "ud": None}
    em, emin, emax = float(v.mean()), float(v.min()), float(v.max())
    return {"n": int(v.size), "em": em, "emin": emin, "emax": emax,
            "u0": emin / em if em > 0 else None, "ud": emin / emax if emax > 0 else None}


# ------------------------------------------------------------------------------- reading
def read_baked_results(stage_path) -> dict:
    """``{"stage", "settings", "grids", "lights"}`` read from a baked stage (module doc)."""
    import warnings

    from .frame import stage_to_engine
    from .solve import read_sensor_grids
    from .usd.schema import BAKE_SETTINGS
    from .usd.lights_read import read_lights
    from .usd.stage import open_stage

    stage = open_stage(stage_path)
    settings = {}
    for prim in stage.Traverse():
        if prim.GetTypeName() == BAKE_SETTINGS:
            for attr in prim.GetAttributes():
                name = attr.GetName()
                if name.startswith(("gonio:bake:", "gonio:preview:")) and attr.HasValue():
                    value = attr.Get()
                    if hasattr(value, "resolvedPath"):   # asset: where it really is
                        value = value.resolvedPath or value.path
                    settings[name.split(":", 2)[2]] = value
            break
    if not settings:
        raise ReportError(f"{stage_path}: no GonioBakeSettings prim: not a stage written by "
                          f"usdgonio solve")
    grids = []
    for g in read_sensor_grids(stage, stage_to_engine(stage)):
        prim = stage.GetPrimAtPath(g.path)

        def values(suffix: str, n=len(g.points)) -> np.ndarray:
            attr = prim.GetAttribute(f"gonio:sensor:illuminance{suffix}")
            v = np.asarray(attr.Get() if attr and attr.HasValue() else [], dtype=float)
            return v if v.size == n else np.full(n, np.nan)
        grids.append(GridResult(g.path, g.points, g.normals, values(""), values("Direct"),
                                values("Indirect")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # light list's own warnings belong to `light list`
        lights = read_lights(stage, model="bilinear")
    light_rows = [{"prim": L.metadata["prim"], "kind": L.metadata["kind"],
                   "file": L.metadata.get("file"), "flux_lm": L.metadata.get("flux_lm"),
                   "position": (np.asarray(L.position, float) if hasattr(L, "position")
                                else None)} for L in lights]
    return {"stage": str(stage_path), "settings": settings, "grids": grids, "lights": light_rows}


# ------------------------------------------------------------------------------- geometry
def plane_coordinates(grid: GridResult) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, 2) coordinates [m] of the sensors in the grid's plane, and the plane's axes u, v:
    the normal is the mean sensor normal; u follows +X (or +Y when the plane faces X), so a
    floor grid is seen from above in plan, x to the right and y up."""
    n = grid.normals.mean(axis=0) if len(grid.normals) else np.array([0.0, 0.0, 1.0])
    n = n / np.linalg.norm(n) if np.linalg.norm(n) > 1e-9 else np.array([0.0, 0.0, 1.0])
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = ref - n * (ref @ n)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return np.column_stack([grid.points @ u, grid.points @ v]), u, v


def _lattice(ab: np.ndarray, decimals: int = 4):
    """Columns and rows of a full rectangular lattice of points (else None)."""
    a, b = np.round(ab[:, 0], decimals), np.round(ab[:, 1], decimals)
    cols, rows = np.unique(a), np.unique(b)
    if cols.size * rows.size != len(ab) or cols.size < 2 or rows.size < 2:
        return None
    ia, ib = np.searchsorted(cols, a), np.searchsorted(rows, b)
    index = np.full((rows.size, cols.size), -1)
    index[ib, ia] = np.arange(len(ab))
    return (cols, rows, index) if np.all(index >= 0) else None


# ------------------------------------------------------------------------------- plotting
def _nice_levels(lo: float, hi: float, n: int = 10) -> np.ndarray:
    from matplotlib.ticker import MaxNLocator

    if not hi > lo:
        return np.array([lo, lo + max(abs(lo) * 1e-3, 1e-6)])
    return MaxNLocator(nbins=n, steps=[1, 2, 2.5, 5, 10]).tick_values(lo, hi)


def plot_grid_png(grid: GridResult, lights: list[dict]) -> bytes:
    """Isolux / false-colour plot of ``grid`` on its plane, luminaires marked (PNG bytes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.tri import Triangulation

    ab, u, v = plane_coordinates(grid)
    values = grid.total
    fig, ax = plt.subplots(figsize=(7.2, 5.4), dpi=110)
    span = np.ptp(ab, axis=0) if len(ab) else np.zeros(2)
    cmap = matplotlib.colormaps["turbo"]
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    levels = _nice_levels(lo, hi)
    flat = len(ab) >= 3 and np.linalg.matrix_rank(ab - ab.mean(axis=0), tol=1e-6) == 2
    lattice = _lattice(ab) if flat else None
    if flat:
        if lattice is not None:  # a rectangular grid: contour its cells (no Delaunay diagonals)
            cols, rows, index = lattice
            args = (cols, rows, values[index])
            filled = ax.contourf(*args, levels=levels, cmap=cmap)
            lines = ax.contour(*args, levels=levels, colors="k", linewidths=0.6, alpha=0.7)
        else:
            tri = Triangulation(ab[:, 0], ab[:, 1])
            filled = ax.tricontourf(tri, values, levels=levels, cmap=cmap)
            lines = ax.tricontour(tri, values, levels=levels, colors="k", linewidths=0.6,
                                  alpha=0.7)
        ax.clabel(lines, lines.levels[::2], fmt=lambda x: f"{x:g}", fontsize=7, inline=True)
        fig.colorbar(filled, ax=ax, label="illuminance [lx]", shrink=0.9)
    else:
        sc = ax.scatter(ab[:, 0], ab[:, 1], c=values, cmap=cmap, s=60, vmin=lo,
                        vmax=hi if hi > lo else lo + 1)
        fig.colorbar(sc, ax=ax, label="illuminance [lx]", shrink=0.9)
    ax.plot(ab[:, 0], ab[:, 1], ".", color="k", ms=2, alpha=0.6)
    margin = max(0.15 * float(span.max()) if span.size else 0.0, 0.25)
    box = (ab.min(axis=0) - margin, ab.max(axis=0) + margin) if len(ab) else None
    for light in lights:
        if light["position"] is None:
            continue
        pa, pb = float(light["position"] @ u), float(light["position"] @ v)
        if box is not None and not (box[0][0] <= pa <= box[1][0] and box[0][1] <= pb <= box[1][1]):
            continue
        ax.plot(pa, pb, marker="X", ms=11, mfc="white", mec="black", mew=1.4, ls="none",
                zorder=5)
        ax.annotate(light["prim"].rsplit("/", 1)[-1], (pa, pb), xytext=(6, 6),
                    textcoords="offset points", fontsize=7, zorder=6,
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
    if box is not None:
        ax.set_xlim(box[0][0], box[1][0])
        ax.set_ylim(box[0][1], box[1][1])
    ax.set_aspect("equal")
    ax.set_xlabel(f"{_axis_name(u)} [m]")
    ax.set_ylabel(f"{_axis_name(v)} [m]")
    ax.set_title(f"{grid.path}  ·  isolux [lx], luminaires \u2716", fontsize=9)
    ax.grid(alpha=0.15)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def _axis_name(axis: np.ndarray) -> str:
    k = int(np.argmax(np.abs(axis)))
    if abs(axis[k]) > 0.999:
        return ("-" if axis[k] < 0 else "") + "xyz"[k]
    return "(" + ", ".join(f"{c:.2f}" for c in axis) + ")"


# ---------------------------------------------------------------------------------- html
_CSS = """
body{font:14px/1.45 -apple-system,'Segoe UI',Roboto,Helvetica,Arial,sans-serif;color:#1d2430;
margin:0;background:#f4f6f9}
main{max-width:1000px;margin:0 auto;padding:28px 32px 48px;background:#fff;min-height:100vh}
h1{font-size:24px;margin:0 0 4px}h2{font-size:18px;margin:32px 0 10px;border-bottom:2px solid
#e3e8ef;padding-bottom:4px}h3{font-size:15px;margin:18px 0 8px}
.sub{color:#5b6677;margin:0 0 18px}
.cards{display:flex;flex-wrap:wrap;gap:10px;margin:10px 0 14px}
.card{flex:1 1 120px;border:1px solid #e3e8ef;border-radius:8px;padding:8px 12px;background:#fafbfd}
.card .k{font-size:12px;color:#5b6677}.card .v{font-size:20px;font-weight:600}
.badge{display:inline-block;padding:2px 10px;border-radius:12px;font-weight:600;font-size:13px}
.pass{background:#dff5e3;color:#11672a}.fail{background:#fde2e1;color:#a4161a}
.none{background:#eef1f5;color:#5b6677}
table{border-collapse:collapse;font-size:12.5px;margin:6px 0}
td,th{border:1px solid #e3e8ef;padding:3px 7px;text-align:right}
th{background:#f2f5f9;font-weight:600}
table.kv td:first-child{text-align:left;color:#5b6677}table.kv td{text-align:left}
.plot{max-width:100%;height:auto;border:1px solid #e3e8ef;border-radius:6px}
.scroll{overflow-x:auto}
.lattice td{min-width:34px}
.note{color:#5b6677;font-size:12px}
section.grid{page-break-inside:avoid}
@media print{body{background:#fff}main{padding:0}section.grid{page-break-before:always}}
"""


def _fmt(x, digits: int = 4, unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "&ndash;"
    return f"{x:.{digits}g}{unit}"


def _cell_colour(value: float, lo: float, hi: float) -> str:
    import matplotlib

    t = 0.5 if not hi > lo else (value - lo) / (hi - lo)
    r, g, b, _ = matplotlib.colormaps["turbo"](0.15 + 0.7 * float(np.clip(t, 0, 1)))
    return f"rgba({int(255 * r)},{int(255 * g)},{int(255 * b)},0.35)"


def _values_table(grid: GridResult, ab: np.ndarray) -> str:
    lattice = _lattice(ab) if len(ab) else None
    values = grid.total
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    if lattice is not None:
        cols, rows, index = lattice
        head = "".join(f"<th>{c:.3g}</th>" for c in cols)
        body = []
        for r in range(len(rows) - 1, -1, -1):          # plan view: larger v on top
            cells = "".join(
                f"<td style='background:{_cell_colour(values[i], lo, hi)}'>{values[i]:.0f}</td>"
                for i in index[r])
            body.append(f"<tr><th>{rows[r]:.3g}</th>{cells}</tr>")
        return (f"<p class='note'>illuminance [lx] at each sensor; columns and rows: plane "
                f"coordinates [m] as in the plot</p><div class='scroll'><table class='lattice'>"
                f"<tr><th></th>{head}</tr>{''.join(body)}</table></div>")
    rows = "".join(
        f"<tr><td>{k + 1}</td><td>{p[0]:.3f}</td><td>{p[1]:.3f}</td><td>{p[2]:.3f}</td>"
        f"<td>{_fmt(d, 5)}</td><td>{_fmt(i, 5)}</td><td><b>{_fmt(t, 5)}</b></td></tr>"
        for k, (p, d, i, t) in enumerate(zip(grid.points, grid.direct, grid.indirect, values)))
    return ("<div class='scroll'><table><tr><th>#</th><th>x [m]</th><th>y [m]</th><th>z [m]</th>"
            "<th>E direct [lx]</th><th>E indirect [lx]</th><th>E [lx]</th></tr>"
            f"{rows}</table></div>")


def _verdict(stats: dict, reqs: list[Requirement]) -> tuple[str, bool | None]:
    if not reqs:
        return "<span class='badge none'>no requirement given</span>", None
    ok_all = True
    parts = []
    for req in reqs:
        ok = (stats["em"] is not None and stats["em"] >= req.em and
              stats["u0"] is not None and stats["u0"] >= req.u0)
        ok_all &= ok
        parts.append(f"<span class='badge {'pass' if ok else 'fail'}'>"
                     f"{'PASS' if ok else 'FAIL'}</span> {html.escape(str(req))}")
    return " ".join(parts), ok_all


def _split(s: dict) -> str:
    """The error target's split: the radiosity solve's target and the texel gather's tolerance
    (stages written before the split have neither)."""
    solver, gather = s.get("solverTarget"), s.get("gatherTolerance")
    if not solver:
        return "&ndash;"
    return (f"{100 * solver:.3g} % / {100 * gather:.3g} %" if gather
            else f"{100 * solver:.3g} % / &ndash; (sensors: exact gather)")


def _settings_rows(settings: dict) -> list[tuple[str, str]]:
    s = settings
    est = s.get("errorEstimate")
    target = s.get("errorTarget")
    rows = [("source stage", html.escape(str(s.get("source", "?")))),
            ("quality / seed", f"{s.get('quality', '?')} / {s.get('seed', '?')}"),
            ("interreflection", f"{s.get('solver', '?')}, bounces {s.get('bounces', '?')}"),
            ("lightmap texel", f"{_fmt(s.get('texelSize'), 3)} m"
             if s.get("texelSize") else "no lightmaps (sensors only)"),
            ("error target (total light)", f"{100 * target:.3g} %" if target else "&ndash;"),
            ("split: solve / texel gather", _split(s)),
            ("error estimate (solve)", f"{100 * est:.3g} %" if est is not None and est >= 0
             else "&ndash;"),
            ("stop reason", html.escape(str(s.get("stopReason") or "&ndash;"))),
            ("elements / links", f"{s.get('elements', 0):,} / {s.get('links', 0):,}"
             .replace(",", " ")),
            ("solve time", f"{s['solveSeconds']:.1f} s" if "solveSeconds" in s else "&ndash;"),
            ("usdgonio", str(s.get("version", "?")))]
    return rows


def render_html(data: dict, requirements: list[Requirement] = ()) -> str:
    """The report page of :func:`read_baked_results`'s ``data`` (self-contained HTML)."""
    grids: list[GridResult] = data["grids"]
    title = f"Lighting report \u2014 {Path(data['stage']).name}"
    verdicts = []
    sections = []
    for grid in grids:
        stats = grid_stats(grid.total)
        reqs = [r for r in requirements if r.applies(grid)]
        verdict, ok = _verdict(stats, reqs)
        verdicts.append((grid, stats, ok))
        ab, _, _ = plane_coordinates(grid)
        png = base64.b64encode(plot_grid_png(grid, data["lights"])).decode("ascii")
        cards = "".join(
            f"<div class='card'><div class='k'>{k}</div><div class='v'>{v}</div></div>"
            for k, v in (("E<sub>m</sub> [lx]", _fmt(stats["em"], 4)),
                         ("E<sub>min</sub> [lx]", _fmt(stats["emin"], 4)),
                         ("E<sub>max</sub> [lx]", _fmt(stats["emax"], 4)),
                         ("U<sub>0</sub> = E<sub>min</sub>/E<sub>m</sub>", _fmt(stats["u0"], 3)),
                         ("E<sub>min</sub>/E<sub>max</sub>", _fmt(stats["ud"], 3)),
                         ("sensors", str(stats["n"]))))
        sections.append(
            f"<section class='grid'><h2>{html.escape(grid.path)}</h2><p>{verdict}</p>"
            f"<div class='cards'>{cards}</div>"
            f"<img class='plot' alt='isolux plot of {html.escape(grid.path)}' "
            f"src='data:image/png;base64,{png}'>"
            f"<h3>Values</h3>{_values_table(grid, ab)}</section>")
    summary_rows = "".join(
        f"<tr><td style='text-align:left'>{html.escape(g.path)}</td><td>{s['n']}</td>"
        f"<td>{_fmt(s['em'], 4)}</td><td>{_fmt(s['emin'], 4)}</td><td>{_fmt(s['emax'], 4)}</td>"
        f"<td>{_fmt(s['u0'], 3)}</td><td>{_fmt(s['ud'], 3)}</td><td>"
        + ("&ndash;" if ok is None else
           f"<span class='badge {'pass' if ok else 'fail'}'>{'PASS' if ok else 'FAIL'}</span>")
        + "</td></tr>" for g, s, ok in verdicts)
    summary = ("<table><tr><th style='text-align:left'>sensor grid</th><th>n</th>"
               "<th>E<sub>m</sub> [lx]</th><th>E<sub>min</sub> [lx]</th><th>E<sub>max</sub> [lx]"
               "</th><th>U<sub>0</sub></th><th>E<sub>min</sub>/E<sub>max</sub></th>"
               f"<th>requirement</th></tr>{summary_rows}</table>" if grids else
               "<p>No sensor grid in this stage: give <code>usdgonio solve --sensors</code> a "
               "CSV, or add GonioSensorGrid prims.</p>")
    lights = "".join(
        f"<tr><td style='text-align:left'>{html.escape(L['prim'])}</td>"
        f"<td style='text-align:left'>{html.escape(L['kind'])}</td>"
        f"<td style='text-align:left'>{html.escape(Path(L['file']).name if L['file'] else '-')}"
        f"</td><td>{_fmt(L['flux_lm'], 5)}</td><td>"
        + ("&ndash;" if L["position"] is None else
           ", ".join(f"{c:.3f}" for c in L["position"])) + "</td></tr>"
        for L in data["lights"])
    settings = "".join(f"<tr><td>{k}</td><td>{v}</td></tr>"
                       for k, v in _settings_rows(data["settings"]))
    return (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body><main>"
            f"<h1>{html.escape(title)}</h1><p class='sub'>{html.escape(data['stage'])} &middot; "
            f"illuminance in lux (lx), lengths in metres, Z up</p>"
            f"<h2>Summary</h2>{summary}"
            f"<p class='note'>U<sub>0</sub> = E<sub>min</sub> / E<sub>m</sub> (EN 12464-1); "
            f"a requirement Em:U0 passes when both are met.</p>"
            f"<h2>Solve</h2><table class='kv'>{settings}</table>"
            f"<h2>Luminaires</h2><table><tr><th style='text-align:left'>prim</th>"
            f"<th style='text-align:left'>kind</th><th style='text-align:left'>file</th>"
            f"<th>flux [lm]</th><th>position [m]</th></tr>{lights}</table>"
            f"{''.join(sections)}</main></body></html>\n")


# ----------------------------------------------------------------------------------- output
def find_chromium() -> str | None:
    """A Chromium (or Chrome) executable on PATH, else None."""
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    return None


def chromium(args: list[str], timeout: float = 120.0) -> None:
    """Run headless Chromium with :data:`CHROMIUM_FLAGS` and a fresh profile folder."""
    exe = find_chromium()
    if exe is None:
        raise ReportError("a PDF needs Chromium on PATH (Debian: apt-get install chromium); "
                          "write the report as .html instead")
    with tempfile.TemporaryDirectory(prefix="usdgonio-chromium-") as profile:
        try:
            subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
                           check=True, timeout=timeout, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError) as exc:
            raise ReportError(f"chromium failed: {exc}") from None


def write_report(stage_path, out_path, requirements: list[Requirement] = ()) -> dict:
    """Write the report of ``stage_path`` to ``out_path`` (``.html`` or ``.pdf``, atomically).
    Returns ``{"grids": [(path, stats, passed)], "path": out_path}``."""
    from .fileio import atomic_write, check_output_path

    out = Path(out_path)
    suffix = out.suffix.lower()
    if suffix not in (".html", ".htm", ".pdf"):
        raise ReportError(f"{out}: the report is .html or .pdf")
    check_output_path(out)
    data = read_baked_results(stage_path)
    names = {g.path for g in data["grids"]} | {g.name for g in data["grids"]}
    for req in requirements:
        if req.grid is not None and req.grid not in names:
            raise ReportError(f"--require {req.grid}=...: no sensor grid {req.grid!r} in "
                              f"{stage_path} (grids: {', '.join(sorted(names)) or 'none'})")
    page = render_html(data, list(requirements))
    if suffix == ".pdf":
        with tempfile.TemporaryDirectory(prefix="usdgonio-report-") as tmp:
            page_path = Path(tmp) / "report.html"
            page_path.write_text(page, encoding="utf-8")
            pdf = Path(tmp) / "report.pdf"
            chromium(["--no-pdf-header-footer", f"--print-to-pdf={pdf}", page_path.as_uri()])
            if not pdf.is_file():
                raise ReportError("chromium wrote no PDF")
            with atomic_write(out, "wb") as handle:
                handle.write(pdf.read_bytes())
    else:
        with atomic_write(out, "w") as handle:
            handle.write(page)
    results = []
    for grid in data["grids"]:
        stats = grid_stats(grid.total)
        reqs = [r for r in requirements if r.applies(grid)]
        results.append((grid.path, stats, _verdict(stats, reqs)[1]))
    return {"grids": results, "path": out}


def default_report_path(stage_path) -> Path:
    """``<stage stem>.report.html`` next to the stage."""
    p = Path(stage_path)
    return p.with_name(f"{p.stem}.report.html")

