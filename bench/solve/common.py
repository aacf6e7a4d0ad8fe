"""What the `bench/solve` workloads share: the output folder, the converged Radiance reference
setting, the stage's sensors, the bilinear-luminaire variant of a stage and the error summary.
(Its own module so that ``run.py``, ``lightmap.py``, ``office.py`` and ``sensor_sweep.py`` import
it, and not each other.)"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from radiosity.atomic import atomic_path  # noqa: E402

OUT = HERE / "out"
#: the converged pure Monte Carlo reference, and the check of its convergence
REFERENCE = ["-ab", "8", "-ad", "4096", "-aa", "0", "-lw", "1e-5", "-dt", "0"]
REFERENCE_CHECK = ["-ab", "8", "-ad", "2048", "-aa", "0", "-lw", "1e-5", "-dt", "0"]


def usdgonio_command() -> list[str]:
    """The ``usdgonio`` console script as pip installs it (beside this interpreter), not a
    version manager's shim of the same name found first on ``PATH``: pyenv's bash shim adds
    ~0.07 s of CPU and ~0.4 s of wall time at a load of 7 to every process (``usdgonio --help``:
    0.126 against 0.052 s CPU, medians of 10 paired runs), which is not the program's own cost."""
    own = Path(sys.executable).parent / "usdgonio"
    return [str(own)] if own.is_file() and os.access(own, os.X_OK) else ["usdgonio"]


def installed_env(**extra: str) -> dict:
    """Environment of a timed ``usdgonio`` process: Python bytecode cached (under
    ``out/pycache``), as an installed package has it (pip compiles at install). With
    ``PYTHONDONTWRITEBYTECODE`` inherited every run would recompile the package's ~80 modules:
    measured 0.8 s of the 2.5 s CPU of a 169-sensor solve."""
    env = dict(os.environ, PYTHONPYCACHEPREFIX=str(OUT / "pycache"), **extra)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def sensors_of(stage_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Points [m] and normals of the stage's first GonioSensorGrid (engine frame)."""
    import usdgonio  # noqa: F401
    from pxr import Usd

    from usdgonio.frame import stage_to_engine

    stage = Usd.Stage.Open(str(stage_path))
    for prim in stage.Traverse():
        if prim.GetTypeName() == "GonioSensorGrid":
            m = stage_to_engine(stage)
            pts = np.array(prim.GetAttribute("points").Get(), float) @ m[:3, :3]
            nrm = np.array(prim.GetAttribute("normals").Get(), float) @ m[:3, :3]
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
            if prim.GetAttribute("xformOpOrder") and prim.GetAttribute("xformOpOrder").Get():
                raise SystemExit(f"{prim.GetPath()}: transformed sensor grids are not handled")
            return pts, nrm
    raise SystemExit(f"{stage_path}: no GonioSensorGrid")


def write_sensors_csv(path: Path, stage_path: Path, pts_m: np.ndarray, nrm: np.ndarray) -> None:
    """Sensors CSV in stage units (the benchmark stages are metres, Z-up: checked)."""
    import usdgonio  # noqa: F401
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(stage_path))
    if UsdGeom.GetStageMetersPerUnit(stage) != 1.0 or UsdGeom.GetStageUpAxis(stage) != "Z":
        raise SystemExit(f"{stage_path}: run.py writes sensors for metre, Z-up stages only")
    np.savetxt(path, np.hstack([pts_m, nrm]), delimiter=",", header="x,y,z,nx,ny,nz",
               comments="", fmt="%.9g")


def errors(E: np.ndarray, ref: np.ndarray) -> dict:
    rel = np.abs(E / ref - 1.0)
    return {"mean_rel": float(rel.mean()), "max_rel": float(rel.max()),
            "bias_rel": float(E.mean() / ref.mean() - 1.0)}


def override_layer(stage: Path):
    """``(source stage, anonymous layer sublayering it, stage on that layer)``: overrides
    authored on the last land in a layer that leaves ``stage`` untouched."""
    import usdgonio  # noqa: F401
    from pxr import Sdf, Usd, UsdGeom

    source = Usd.Stage.Open(str(stage))
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.subLayerPaths.append(str(stage))
    over = Usd.Stage.Open(layer)
    # stage metrics live on the root layer only: carry them over, else USD's fallbacks
    # (centimetres, Y-up) would silently rescale the scene
    UsdGeom.SetStageMetersPerUnit(over, UsdGeom.GetStageMetersPerUnit(source))
    UsdGeom.SetStageUpAxis(over, UsdGeom.GetStageUpAxis(source))
    return source, layer, over


def bilinear_variant(stage: Path) -> Path:
    """A layer in ``out/`` that sublayers ``stage`` and sets every light's ``gonio:model`` to
    ``bilinear`` (the interpolation Radiance's ``source.cal`` uses): the input is not touched."""
    from pxr import Sdf

    path = OUT / f"{stage.stem}.bilinear.usda"
    source, layer, over = override_layer(stage)
    for prim in source.Traverse():
        if prim.HasAttribute("gonio:model"):
            over.OverridePrim(prim.GetPath()).CreateAttribute(
                "gonio:model", Sdf.ValueTypeNames.Token,
                variability=Sdf.VariabilityUniform).Set("bilinear")
    OUT.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        layer.Export(str(tmp))
    return path


class RunCache:
    """Radiance runs at the sensors cached by option string in a JSON file (written
    atomically): ``rtrace(scene, pts, nrm, opts) -> (E [lux], wall [s])``."""

    def __init__(self, path: Path, fresh: bool):
        self.path = path
        self.data = {} if fresh or not path.exists() else json.loads(path.read_text())

    def rtrace(self, scene, pts, nrm, opts):
        key = " ".join(opts)
        if key not in self.data:
            load = os.getloadavg()[0]
            from radiance_scene import rtrace_irradiance, to_lux

            rgb, wall = rtrace_irradiance(scene, pts, nrm, opts)
            self.data[key] = {"E": to_lux(rgb).tolist(), "seconds": wall, "load_before": load}
            with atomic_path(self.path) as tmp:
                tmp.write_text(json.dumps(self.data))
            print(f"  rtrace {key}: {wall:.1f} s", flush=True)
        rec = self.data[key]
        return np.array(rec["E"]), rec["seconds"]


def surface_points(meshes, atlases, n: int, seed: int) -> dict:
    """``n`` points drawn uniformly by area (``seed``) on the charted triangles of ``meshes``
    (:class:`radiosity.geometry.MeshData`, engine frame) - **independent** of the texel grid:
    ``mesh`` index, ``position`` [m], front ``normal`` and lightmap ``uv`` (the triangle's
    corner UVs interpolated with the point's barycentrics, the way a DCC reads a lightmap)."""
    tri_pts, tri_uv, tri_n, owner = [], [], [], []
    for i, (m, a) in enumerate(zip(meshes, atlases)):
        good = (a.chart_of_triangle >= 0) & ~m.degenerate
        tri_pts.append(m.points[m.triangles[good]])
        tri_uv.append(a.triangle_uv[good])
        tri_n.append(m.normals[good])
        owner.append(np.full(int(good.sum()), i))
    P, UV, N, owner = (np.concatenate(x) for x in (tri_pts, tri_uv, tri_n, owner))
    area = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    t = rng.choice(len(P), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    bary = np.column_stack([1 - r1, r1 * (1 - r2), r1 * r2])
    return {"mesh": owner[t], "position": np.einsum("ij,ijk->ik", bary, P[t]),
            "normal": N[t], "uv": np.einsum("ij,ijk->ik", bary, UV[t])}
