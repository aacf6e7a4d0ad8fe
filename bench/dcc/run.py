"""bench/dcc: does a real DCC pick the lightmaps up? Blender (the ``bpy`` wheel, optional extra
``dcc``; not in CI, ~1 GB) imports a stage solved with ``--look lightmap`` through its own USD
importer and renders it with Cycles from the stage camera; the pixels are compared with the
lightmap values seen through the same camera by ``usdgonio preview``'s ray caster (the
luminance EXRs, i.e. what the lightmap material emits).

    python3 bench/dcc/run.py [--stage stages/room_downlight.usda] [--width 320] [--bpy-path DIR]

``--bpy-path`` is a folder holding the ``bpy`` package when it is not installed in this Python
(``pip install --target DIR bpy``); Blender runs in a subprocess (its bundled USD and usd-core
stay apart). Writes ``bench/dcc/out/`` (stage, renders), adds the stage's numbers to
``bench/dcc/results.json`` (keyed by stage name) and draws the side-by-side picture
``docs/dcc_blender.png`` (``docs/dcc_blender_<stage>.png`` for stages other than the default).

What it checks: the UVs (``lightmapUV`` survives the import), the image orientation (a V flip
would scramble the picture), the colour space (the EXR must be read raw: sRGB decoding would
bend every value), and the material network (UsdUVTexture -> UsdPreviewSurface emission).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
HERE = Path(__file__).resolve().parent


def solve(stage: Path, out: Path) -> None:
    cmd = [sys.executable, "-m", "usdgonio", "solve", str(stage), "-o", str(out),
           "--quality", "draft", "--look", "lightmap", "-q"]
    subprocess.run(cmd, check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})


def luminance_layer(baked: Path) -> Path:
    """A layer over the baked stage whose ``gonio:lightmap:file`` is the luminance EXR, so the
    preview ray caster reads what the lightmap material emits [cd/m2]."""
    import usdgonio  # noqa: F401
    from pxr import Sdf, Usd

    stage = Usd.Stage.Open(str(baked))
    layer = Sdf.Layer.CreateNew(str(baked.with_name(baked.stem + ".luminance_view.usda")))
    layer.subLayerPaths = [f"./{baked.name}"]
    for key in ("metersPerUnit", "upAxis"):
        layer.pseudoRoot.SetInfo(key, stage.GetRootLayer().pseudoRoot.GetInfo(key))
    layer.defaultPrim = stage.GetRootLayer().defaultPrim
    view = Usd.Stage.Open(layer)
    for prim in stage.Traverse():
        attr = prim.GetAttribute("gonio:lightmap:luminanceFile")
        if attr and attr.HasValue():
            lum = attr.Get().resolvedPath
            over = view.OverridePrim(prim.GetPath())
            over.CreateAttribute("gonio:lightmap:file", Sdf.ValueTypeNames.Asset).Set(
                Sdf.AssetPath(os.path.relpath(lum, baked.parent)))
    layer.Save()
    return Path(layer.realPath)


def read_exr(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(path))
    return np.asarray(buf.get_pixels(oiio.FLOAT))[..., :3]


def side_by_side(ours: np.ndarray, blender: np.ndarray, path: Path, top: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 2.9), dpi=100)
    ratio = np.where(np.isfinite(ours) & (ours > 0), blender / np.where(ours > 0, ours, 1), np.nan)
    for ax, img, title in ((axes[0], ours, "usdgonio preview ray caster [cd/m²]"),
                           (axes[1], blender, "Blender 5.0 USD import + Cycles [cd/m²]")):
        im = ax.imshow(np.nan_to_num(img), cmap="inferno", vmin=0, vmax=top)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.colorbar(im, ax=axes[:2], shrink=0.8)
    im = axes[2].imshow(ratio - 1.0, cmap="coolwarm", vmin=-0.05, vmax=0.05)
    axes[2].set_title("Blender / ours - 1", fontsize=9)
    axes[2].axis("off")
    fig.colorbar(im, ax=axes[2], shrink=0.8)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stage", type=Path, default=ROOT / "stages" / "room_downlight.usda")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--bpy-path", type=Path, default=None)
    ap.add_argument("--no-solve", action="store_true", help="reuse bench/dcc/out's baked stage")
    args = ap.parse_args()
    args.stage = args.stage.resolve()
    out_dir = HERE / "out"
    out_dir.mkdir(exist_ok=True)
    baked = out_dir / f"{args.stage.stem}.usda"
    default_stage = args.stage.resolve() == (ROOT / "stages" / "room_downlight.usda").resolve()
    t0 = time.perf_counter()
    if not args.no_solve:
        solve(args.stage, baked)
    t_solve = time.perf_counter() - t0

    from usdgonio.preview import render_preview

    view = luminance_layer(baked)
    ref = render_preview(view, out_dir / "ours_luminance.png", width=args.width)
    render_preview(baked, out_dir / "ours_illuminance.png", width=args.width)
    ours = ref["values"]
    height = ref["height"]

    env = dict(os.environ)
    if args.bpy_path is not None:
        env["PYTHONPATH"] = str(args.bpy_path)
    else:
        env.pop("PYTHONPATH", None)
    exr, info_json = out_dir / "blender.exr", out_dir / "blender.json"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, str(HERE / "blender_render.py"), str(baked), str(exr),
                    str(info_json), str(args.width), str(height), str(args.samples)],
                   check=True, env=env, stdout=subprocess.DEVNULL)
    t_blender = time.perf_counter() - t0
    blender = read_exr(exr)
    info = json.loads(info_json.read_text())

    grey = blender.mean(axis=2)
    chroma = float(np.nanmax(np.abs(blender - grey[..., None])))
    hit = np.isfinite(ours) & (ours > 0)
    rel = np.abs(grey[hit] / ours[hit] - 1.0)
    # what a wrong colour space or a V flip would give, for scale
    srgb = np.where(ours <= 0.04045, ours / 12.92, ((ours + 0.055) / 1.055) ** 2.4)
    flipped = ours[::-1]
    both = hit & np.isfinite(flipped) & (flipped > 0)
    results = {
        "stage": str(args.stage.relative_to(ROOT)), "width": args.width, "height": int(height),
        "blender": info["blender"], "camera": info["camera"], "samples": args.samples,
        "solve_s": None if args.no_solve else round(t_solve, 1),
        "blender_s": round(t_blender, 1),
        "pixels_compared": int(hit.sum()),
        "median_rel_error": float(np.median(rel)),
        "p95_rel_error": float(np.percentile(rel, 95)),
        "within_1pct": float(np.mean(rel < 0.01)),
        "within_5pct": float(np.mean(rel < 0.05)),
        "max_channel_spread": chroma,
        "median_rel_if_srgb_decoded": float(np.median(np.abs(srgb[hit] / ours[hit] - 1))),
        "median_rel_if_v_flipped": float(np.median(np.abs(ours[both] / flipped[both] - 1))),
        "background_max": float(np.max(grey[~np.isfinite(ours)])) if (~np.isfinite(ours)).any()
        else 0.0,
        "meshes": info["meshes"],
    }
    (out_dir / f"results_{args.stage.stem}.json").write_text(json.dumps(results, indent=1))
    summary_path = HERE / "results.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    if "stage" in summary:          # the single-stage layout of the first run
        summary = {Path(summary["stage"]).stem: summary}
    summary[args.stage.stem] = {k: v for k, v in results.items() if k != "meshes"}
    summary_path.write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")
    picture = "dcc_blender.png" if default_stage else f"dcc_blender_{args.stage.stem}.png"
    side_by_side(ours, grey, ROOT / "docs" / picture, float(np.percentile(ours[hit], 99)))
    print(json.dumps({k: v for k, v in results.items() if k != "meshes"}, indent=1))


if __name__ == "__main__":
    main()
