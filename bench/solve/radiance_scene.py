"""Export a usdgonio stage to a Radiance scene, for benchmark-time reference runs only.

Radiance (through the ``pyradiance`` wheel, which ships its binaries) is the lighting
community's validated simulator; here it is a *reference*, never a runtime dependency of
``usdgonio``.

What is exported (engine frame: metres, Z-up, as :func:`usdgonio.stage.read_scene` and
:func:`usdgonio.usd.read_lights` give it):

* every triangle of every mesh as a Radiance ``polygon`` with a ``plastic`` material of the
  triangle's diffuse reflectance ρ (grey RGB = ρ, specularity 0, roughness 0). Radiance surfaces
  reflect on both sides; the benchmark stages are closed rooms seen from inside, so this is
  what the stage means.
* every :class:`~radiosity.lights.PointLuminaire` that came from a photometry file, converted by
  Radiance's own ``ies2rad`` (``-dm``: metres; ``-m scale`` for the light's UsdLux / gonio scale)
  and placed with ``xform``: rotation = the light's local->world rotation as extrinsic X, Y, Z
  Euler angles, then translation to its position. ``ies2rad`` and the project share the light
  frame (nadir -Z, C0 along +X, C90 along +Y), so no extra turn is needed. A luminaire with a
  zero luminous opening becomes a ``light`` sphere of radius 0.5 mm (``ies2rad``'s point-source
  shape) with ``brightdata`` interpolated by ``source.cal`` - Radiance's own interpolation of the
  table, not the project's reconstruction.

Radiance works in radiometric units with a luminous efficacy of 179 lm/W for its "white":
``rtrace -I`` returns RGB irradiance [W/m²]; illuminance [lux] = 179 (0.265 R + 0.670 G +
0.065 B) (:func:`to_lux`).
"""

from __future__ import annotations

import os
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["radiance_env", "export_stage", "RadianceScene", "rtrace_irradiance", "to_lux",
           "WHITE_EFFICACY"]

#: Radiance's luminous efficacy of equal-energy white [lm/W] (``WHTEFFICACY`` in color.h).
WHITE_EFFICACY = 179.0


def _pyradiance_dirs() -> tuple[Path, Path]:
    try:
        import pyradiance
    except ImportError as exc:  # benchmark-only dependency
        raise SystemExit("bench/solve needs pyradiance (pip install pyradiance): "
                         f"{exc}") from None
    root = Path(pyradiance.__file__).resolve().parent
    return root / "bin", root / "lib"


def radiance_env() -> dict:
    """Environment with Radiance's binaries first on PATH and its library on RAYPATH."""
    bin_dir, lib_dir = _pyradiance_dirs()
    env = dict(os.environ)
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    env["RAYPATH"] = f".{os.pathsep}{lib_dir}"
    return env


def _run(cmd: list[str], cwd: Path, env: dict, stdin: bytes | None = None,
         timeout: float | None = None) -> bytes:
    """Run ``cmd``; :class:`subprocess.TimeoutExpired` after ``timeout`` s (the child is killed)."""
    proc = subprocess.run(cmd, cwd=cwd, env=env, input=stdin, capture_output=True,
                          timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): "
                           f"{proc.stderr.decode(errors='replace').strip()}")
    return proc.stdout


@dataclass
class RadianceScene:
    """An exported scene: ``octree`` (compiled by oconv) and the files it was built from."""

    directory: Path
    octree: Path
    rad_files: list[Path]
    n_polygons: int
    lights: list[dict] = field(default_factory=list)


def _euler_xyz_deg(rotation: np.ndarray) -> np.ndarray:
    """Extrinsic X, then Y, then Z angles [deg] with ``Rz Ry Rx = rotation`` (xform order)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(rotation, float)).as_euler("xyz", degrees=True)


def _light_file(stage, prim_path: str) -> Path:
    """The resolved photometry file of a light prim (``gonio:file`` or ``shaping:ies:file``)."""
    prim = stage.GetPrimAtPath(prim_path)
    for name in ("gonio:file", "inputs:shaping:ies:file"):
        attr = prim.GetAttribute(name)
        value = attr.Get() if attr and attr.HasValue() else None
        if value is not None and value.resolvedPath:
            return Path(value.resolvedPath)
    raise SystemExit(f"{prim_path}: no resolvable photometry file to give ies2rad")


def _materials_and_polygons(scene) -> tuple[list[str], int]:
    lines: list[str] = []
    names: dict[float, str] = {}
    count = 0
    for mesh in scene.meshes:
        tri_pts = mesh.points[mesh.triangles]                    # (t, 3, 3) metres, Z-up
        for rho in np.unique(mesh.reflectance):
            if float(rho) not in names:
                name = f"grey_{len(names)}"
                names[float(rho)] = name
                r = f"{float(rho):.6g}"
                lines += [f"void plastic {name}", "0", "0", f"5 {r} {r} {r} 0 0", ""]
        for k, (tri, rho) in enumerate(zip(tri_pts, mesh.reflectance)):
            area = 0.5 * np.linalg.norm(np.cross(tri[1] - tri[0], tri[2] - tri[0]))
            if area <= 1e-14:
                continue
            ident = f"{mesh.path.strip('/').replace('/', '_')}_{k}"
            coords = " ".join(f"{v:.9g}" for v in tri.reshape(-1))
            lines += [f"{names[float(rho)]} polygon {ident}", "0", "0", f"9 {coords}", ""]
            count += 1
    return lines, count


def export_stage(stage_path: str | Path, out_dir: str | Path) -> RadianceScene:
    """Write ``room.rad`` (materials, polygons), ``lights.rad`` (ies2rad + xform) and
    ``scene.oct`` into ``out_dir`` and return them. Only photometric point luminaires are
    exported; any other light stops the export (the benchmark stages have none)."""
    import usdgonio  # noqa: F401  (registers the schema plugin)
    from usdgonio.stage import read_scene
    from usdgonio.usd import open_stage, read_lights

    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    env = radiance_env()
    stage = open_stage(stage_path)
    scene = read_scene(stage)
    lines, n_poly = _materials_and_polygons(scene)
    room = out / "room.rad"
    room.write_text("# exported from " + str(stage_path) + " (metres, Z-up)\n\n"
                    + "\n".join(lines))

    light_lines: list[str] = []
    records: list[dict] = []
    converted: dict[tuple[str, float], str] = {}
    for light in read_lights(stage):
        kind = light.metadata.get("kind")
        if kind not in ("gonio", "ies"):
            raise SystemExit(f"{light.name}: light kind {kind!r} is not exported to Radiance")
        src = _light_file(stage, light.metadata["prim"])
        key = (str(src), float(light.scale))
        if key not in converted:
            base = f"lum{len(converted)}"
            _run(["ies2rad", "-dm", "-m", f"{light.scale:.9g}", "-o", base, str(src)], out, env)
            converted[key] = base
        base = converted[key]
        rx, ry, rz = _euler_xyz_deg(light.rotation)
        tx, ty, tz = light.position
        xf = ["xform", "-rx", f"{rx:.9g}", "-ry", f"{ry:.9g}", "-rz", f"{rz:.9g}",
              "-t", f"{tx:.9g}", f"{ty:.9g}", f"{tz:.9g}", f"{base}.rad"]
        light_lines.append(_run(xf, out, env).decode())
        records.append({"prim": light.name, "file": str(src), "ies2rad": base,
                        "euler_xyz_deg": [rx, ry, rz], "position_m": [tx, ty, tz],
                        "scale": light.scale, "flux_lm": light.metadata.get("flux_lm")})
    lights_rad = out / "lights.rad"
    lights_rad.write_text("\n".join(light_lines))
    octree = out / "scene.oct"
    data = _run(["oconv", "-f", lights_rad.name, room.name], out, env)
    octree.write_bytes(data)
    return RadianceScene(out, octree, [room, lights_rad], n_poly, records)


def rtrace_irradiance(scene: RadianceScene, points: np.ndarray, normals: np.ndarray,
                      options: list[str], nproc: int = 1,
                      timeout: float | None = None) -> tuple[np.ndarray, float]:
    """``rtrace -h -I+`` at world points [m] facing unit ``normals``; returns (RGB irradiance
    (n, 3) [W/m²], wall time [s] of the rtrace process, start-up included). With ``timeout``
    [s], a longer run is killed and :class:`subprocess.TimeoutExpired` raised."""
    env = radiance_env()
    rays = np.hstack([np.asarray(points, float), np.asarray(normals, float)])
    text = "\n".join(" ".join(f"{v:.9g}" for v in row) for row in rays) + "\n"
    cmd = ["rtrace", "-h", "-I+", "-n", str(nproc), *options, scene.octree.name]
    t0 = time.perf_counter()
    out = _run(cmd, scene.directory, env, text.encode(), timeout)
    wall = time.perf_counter() - t0
    values = np.array(out.split(), dtype=float).reshape(-1, 3)
    if len(values) != len(rays):
        raise RuntimeError(f"rtrace returned {len(values)} values for {len(rays)} rays")
    return values, wall


def to_lux(rgb: np.ndarray) -> np.ndarray:
    """Radiance RGB irradiance [W/m²] -> illuminance [lux]."""
    rgb = np.asarray(rgb, float)
    return WHITE_EFFICACY * (0.265 * rgb[:, 0] + 0.670 * rgb[:, 1] + 0.065 * rgb[:, 2])
