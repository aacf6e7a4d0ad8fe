"""The summary of a solve: a dict (written as JSON with ``--report``) and a text table.

Keys of :func:`build_report`'s dict::

    source, output                 the input stage and the baked root
    meshes, triangles, lights      counts (meshes: every renderable mesh, instancer copies too)
    baked_meshes, texels, atlas_texels, edge_texels, texel_size_m
    rays                           every Embree ray cast (lightmap shadow rays + sensors)
    sensors                        sensors solved (CSV + GonioSensorGrid prims)
    seconds                        wall time per phase [s] (usdgonio.solve.PHASES) and "total"
    bake_seconds                   the bake's own sub-phases (occluders, atlas, texels, ...)
    rays_per_second                rays / (direct + shadow-edge + sensor seconds)
    peak_memory_mb                 peak resident memory of the process [MB] (getrusage)
    memory                         the memory plan: limit_gb, source, degraded (one line per
                                   degradation; radiosity.memory, usdgonio.solve)
    quality, seed, bounces         what was asked
    illuminance_lux                min / mean / max over the lightmap texels and per sensor set
    messages                       warnings of the run, one line each
    not_solved                     emitters the solver does not solve yet: {prim, kind, detail}
                                   (DomeLight, mesh lights, emissive materials)
    materials                      per material: {reflectance (None: fell back), source}
    area_lights                    per light modelled with an emitting surface: its shape, the
                                   texels and other receivers (sensors, solver points) integrated
                                   over it, and the distance [m] beyond which it is a point

Times are wall-clock seconds (``time.perf_counter``); memory is the peak resident set (``VmHWM``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from radiosity.memory import peak_resident_bytes

from .fileio import atomic_write

__all__ = ["build_report", "format_report", "write_report_json", "peak_memory_mb",
           "not_solved_text"]


def peak_memory_mb() -> float:
    """Peak resident set size of this process [MB] (see :func:`radiosity.memory.peak_resident_bytes`)."""
    return peak_resident_bytes() / 2**20


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"n": 0}
    return {"n": int(v.size), "min": float(v.min()), "mean": float(v.mean()),
            "max": float(v.max())}


def build_report(*, geometry, lights, bake, sensor_sets, seconds: dict, extra_rays: int,
                 options, output, messages, indirect: dict | None = None,
                 texel_totals: list | None = None, not_solved: list | None = None,
                 materials: dict | None = None) -> dict:
    """The summary dict of one solve (module doc); ``texel_totals``: total lux per texel of each
    baked mesh (default: their direct light)."""
    bs = bake.stats
    if texel_totals is None:
        texel_totals = [mb.direct for mb in bake.meshes]
    texel_values = np.concatenate(texel_totals) if len(texel_totals) else []
    shadow_s = (bs["seconds"].get("direct", 0.0) + bs["seconds"].get("shadow edges", 0.0)
                + seconds.get("direct", 0.0))
    rays = int(bs["rays"]) + int(extra_rays)
    return {
        "source": str(geometry.source),
        "output": str(output),
        "meshes": len(geometry.meshes),
        "baked_meshes": len(bake.meshes),
        "triangles": int(geometry.n_triangles),
        "lights": len(lights),
        "texels": int(bs["texels"]),
        "atlas_texels": int(bs["atlas_texels"]),
        "edge_texels": int(bs["edge_texels"]),
        "texel_size_m": float(bs["texel_size_m"]),
        "rays": rays,
        "rays_per_second": float(rays / shadow_s) if shadow_s > 0 else None,
        "sensors": int(sum(len(s) for s in sensor_sets)),
        "seconds": {k: round(float(v), 4) for k, v in seconds.items()},
        "bake_seconds": dict(bs["seconds"]),
        "peak_memory_mb": round(peak_memory_mb(), 1),
        "quality": options.quality,
        "seed": int(options.seed),
        "bounces": int(options.bounces),
        "illuminance_lux": {"texels": _stats(texel_values),
                            **{s.path: _stats(s.e_total) for s in sensor_sets}},
        "messages": list(messages),
        "not_solved": [dict(item) for item in (not_solved or [])],
        "materials": {k: dict(v) for k, v in (materials or {}).items()},
        "area_lights": _area_lights(lights, bs.get("area_texels", {})),
        # the interreflection solver: elements, links, rays, error estimate, stop reason...
        "indirect": _plain(indirect or {}),
    }


def _area_lights(lights, texels: dict) -> dict:
    """Lights integrated over their surfaces: shape, receivers so integrated, switch distance."""
    from radiosity.area import AreaLuminaire
    from radiosity.dome import DomeLuminaire

    from radiosity.emissive import EmissiveMesh

    out = {}
    for light in lights:
        if isinstance(light, EmissiveMesh):
            out[light.name] = {"shape": f"emissive mesh, {len(light.triangles)} triangles, "
                                        f"{float(light.luminance.max()):.4g} cd/m2",
                               "texels": int(texels.get(light.name, 0)),
                               "receivers": int(light.receivers), "switch_m": None}
        elif isinstance(light, DomeLuminaire):
            out[light.name] = {"shape": light.describe(),
                               "texels": int(texels.get(light.name, 0)),
                               "receivers": int(light.receivers), "switch_m": None}
        elif isinstance(light, AreaLuminaire):
            switch = light.switch_m
            out[light.name] = {"shape": light.shape.name, "texels": int(texels.get(light.name, 0)),
                               "receivers": int(light.area_receivers),
                               "switch_m": float(switch) if np.isfinite(switch) else None}
    return out


def _plain(stats: dict) -> dict:
    """JSON-safe copy of the solver's statistics (numpy scalars to Python numbers)."""
    out = {}
    for key, value in stats.items():
        if isinstance(value, dict):
            out[key] = _plain(value)
        elif isinstance(value, (np.integer, np.floating, np.bool_)):
            out[key] = value.item()
        elif isinstance(value, float) and not np.isfinite(value):
            out[key] = None
        else:
            out[key] = value
    return out


def not_solved_text(items: list, limit: int = 5) -> str:
    """``"2 emitter(s): /World/Dome (DomeLight), /World/Screen (emissive material)"``."""
    shown = ", ".join(f"{it['prim']} ({it['kind']})" for it in items[:limit])
    more = f" and {len(items) - limit} more" if len(items) > limit else ""
    return f"{len(items)} emitter(s): {shown}{more}"


def _n(x) -> str:
    return f"{x:,}".replace(",", " ") if isinstance(x, int) else str(x)


def format_report(report: dict) -> str:
    """A plain-text summary table of :func:`build_report`'s dict."""
    rows = [
        ("meshes", f"{_n(report['meshes'])} ({_n(report['baked_meshes'])} with lightmaps)"),
        ("triangles", _n(report["triangles"])),
        ("lights", _n(report["lights"])),
        ("texels", f"{_n(report['texels'])} (atlases {_n(report['atlas_texels'])}, "
                   f"{report['texel_size_m']:.4g} m/texel)" if report["baked_meshes"]
                   else "none (sensors only)"),
        ("sensors", _n(report["sensors"])),
        ("rays", f"{_n(report['rays'])}"
                 + (f" ({report['rays_per_second'] / 1e6:.2f} M/s)"
                    if report.get("rays_per_second") else "")),
    ]
    if report.get("not_solved"):
        rows.append(("not solved", not_solved_text(report["not_solved"])))
    for phase, sec in report["seconds"].items():
        if phase != "total":
            rows.append((f"time {phase}", f"{sec:.2f} s"))
    rows.append(("time total", f"{report['seconds'].get('total', 0.0):.2f} s"))
    ind = report.get("indirect") or {}
    if ind:
        est = ind.get("error_estimate")
        rows.append(("indirect", f"{_n(int(ind.get('elements', 0)))} elements, "
                                 f"{_n(int(ind.get('links', 0)))} links, error estimate "
                                 + (f"{100 * est:.2g} %" if est is not None else "-")
                                 + f" ({ind.get('stop_reason') or 'converged'})"))
        if ind.get("solver_target"):
            # the target of the total light and its split (radiosity.quality.Quality.split)
            solve, gather = ind["solver_target"], ind.get("gather_tolerance", 0.0)
            read, gathered = ind.get("texels_read", 0), ind.get("texels_gathered", 0)
            rows.append(("error target", f"{100 * (solve + gather):.3g} % of the total light: "
                         f"solve {100 * solve:.3g} %"
                         + (f", texel gather {100 * gather:.3g} % ({_n(int(read))} texel faces "
                            f"read from the solution, {_n(int(gathered))} gathered)"
                            if gather else " (sensors)")))
    for name, info in (report.get("area_lights") or {}).items():
        rows.append((f"area light {name}",
                     f"{info['shape']}: {_n(info['texels'])} texels, {_n(info['receivers'])} "
                     f"receivers in all integrated over it"
                     + (f", a point beyond {info['switch_m']:.3g} m" if info['switch_m'] else "")))
    rows.append(("peak memory", f"{report['peak_memory_mb']:.0f} MB"))
    mem = report.get("memory") or {}
    if mem.get("limit_gb") is not None:
        rows.append(("memory limit", f"{mem['limit_gb']:.3g} GB ({mem['source']})"))
    for line in mem.get("degraded", []):
        rows.append(("degraded", line))
    tex = report["illuminance_lux"].get("texels", {})
    if tex.get("n"):
        rows.append(("E texels", f"{tex['min']:.4g} / {tex['mean']:.4g} / {tex['max']:.4g} lux "
                                 f"(min / mean / max)"))
    for key, st in report["illuminance_lux"].items():
        if key != "texels" and st.get("n"):
            rows.append((f"E {Path(key).name if '/' not in key[:1] else key}",
                         f"{st['min']:.4g} / {st['mean']:.4g} / {st['max']:.4g} lux"))
    width = max(len(k) for k, _ in rows)
    line = "-" * (width + 2 + max(len(v) for _, v in rows))
    out = [f"usdgonio solve: {report['source']} -> {report['output']}", line]
    out += [f"{k:<{width}}  {v}" for k, v in rows]
    out.append(line)
    return "\n".join(out)


def write_report_json(path, report: dict) -> None:
    """Write the report as indented JSON, atomically."""
    with atomic_write(path, "w") as out:
        json.dump(report, out, indent=2, sort_keys=False)
        out.write("\n")
