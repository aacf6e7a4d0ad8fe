"""The issue-9 Teapot case: the CC0 Teapot ``Fancy`` variant on a 2 x 2 m floor under one
measured downlight 1.2 m above, solved under an address-space cap.

    python3 bench/memory/teapot.py [--limit-gb 8] [--workdir /tmp/teapot] [-- solve options]

Writes the stage (the asset is referenced, never copied or modified), then runs
``usdgonio solve`` under ``prlimit --as`` and reports its exit status, wall time and peak
resident memory (the children's ``getrusage``).
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ASSET = REPO.parent / "shared" / "assets" / "Teapot" / "Teapot.usd"
LUMINAIRE = REPO / "stages" / "photometry" / "arnoldusd_profile_BEGA_50804K3.ies"


def write_stage(directory: Path, asset: Path = ASSET, luminaire: Path = LUMINAIRE) -> Path:
    """``teapot_lit.usda`` in ``directory``: the asset (Y-up, metres) referenced with
    ``modelVariant = "Fancy"``, a 2 x 2 m grey floor at y = 0 and the luminaire at y = 1.2 m
    aimed at the origin (added by ``usdgonio light add``). Returns the lit stage's path."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

    directory.mkdir(parents=True, exist_ok=True)
    base = directory / "teapot_scene.usda"
    stage = Usd.Stage.CreateNew(str(base))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    pot = stage.DefinePrim("/World/Teapot")
    pot.GetReferences().AddReference(str(asset))
    pot.GetVariantSets().GetVariantSet("modelVariant").SetVariantSelection("Fancy")
    floor = UsdGeom.Mesh.Define(stage, "/World/Floor")
    floor.CreatePointsAttr([Gf.Vec3f(-1, 0, 1), Gf.Vec3f(1, 0, 1), Gf.Vec3f(1, 0, -1),
                            Gf.Vec3f(-1, 0, -1)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    floor.CreateSubdivisionSchemeAttr("none")
    mat = UsdShade.Material.Define(stage, "/World/Looks/FloorGrey")
    shader = UsdShade.Shader.Define(stage, "/World/Looks/FloorGrey/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.5, 0.5, 0.5))
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(floor.GetPrim()).Bind(mat)
    stage.GetRootLayer().Save()
    lit = directory / "teapot_lit.usda"
    subprocess.run([sys.executable, "-m", "usdgonio", "light", "add", str(base), "--photometry",
                    str(luminaire), "--position", "0", "1.2", "0", "--aim", "0", "0", "0",
                    "-o", str(lit)], check=True)
    return lit


def run_capped(cmd: list[str], limit_bytes: int) -> dict:
    """Run ``cmd`` under ``prlimit --as``; exit status, wall seconds, peak RSS [MB], stderr."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(["prlimit", f"--as={limit_bytes}", *cmd], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    out, err = proc.communicate()
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)  # the only child this process waited
    return {"returncode": proc.returncode, "seconds": time.perf_counter() - t0,
            "peak_rss_mb": usage.ru_maxrss / 1024.0, "stdout": out, "stderr": err}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit-gb", type=float, default=8.0)
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/usdgonio-teapot"))
    ap.add_argument("solve_args", nargs="*")
    args = ap.parse_args()
    if not ASSET.is_file():
        print(f"teapot: asset not found: {ASSET}", file=sys.stderr)
        return 1
    lit = write_stage(args.workdir)
    (args.workdir / "out").mkdir(exist_ok=True)
    cmd = [sys.executable, "-m", "usdgonio", "solve", str(lit), "-o",
           str(args.workdir / "out" / "teapot_baked.usda"), "--report",
           str(args.workdir / "out" / "report.json"), *args.solve_args]
    r = run_capped(cmd, int(args.limit_gb * (1 << 30)))
    print(r["stdout"])
    print(r["stderr"][-4000:], file=sys.stderr)
    print(f"exit {r['returncode']}, {r['seconds']:.1f} s, peak RSS {r['peak_rss_mb']:.0f} MB "
          f"under --as {args.limit_gb:g} GB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
