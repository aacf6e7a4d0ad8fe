"""Generate the codeless usdGonio plugin from ``schemas/schema.usda``.

Runs the usdGenSchema that ships inside the usd-core wheel (``python -m pxr.Usd.usdGenSchema``,
which needs jinja2: a development-time dependency only, ``pip install -e ".[dev]"``) in a scratch
directory, then patches ``plugInfo.json`` (usdGenSchema leaves CMake ``@PLUG_INFO_*@``
placeholders in it; a codeless plugin is a ``resource`` plugin rooted at its own directory)::

    python schemas/generate.py                      # writes usdgonio/usd/resources/
    python schemas/generate.py --output DIR         # writes DIR/{plugInfo.json,generatedSchema.usda}
    python schemas/generate.py --check              # exit 1 if the committed files are stale

The output is deterministic: the same schema.usda gives byte-identical files.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "schema.usda"
RESOURCES = HERE.parent / "usdgonio" / "usd" / "resources"
OUTPUTS = ("plugInfo.json", "generatedSchema.usda")


def _patch_pluginfo(path: Path) -> None:
    text = "".join(line for line in path.read_text(encoding="utf-8").splitlines(keepends=True)
                   if not line.lstrip().startswith("#"))
    info = json.loads(text)
    for plugin in info["Plugins"]:
        plugin["Type"] = "resource"
        plugin.pop("LibraryPath", None)
        plugin["ResourcePath"] = "."
        plugin["Root"] = "."
    path.write_text(json.dumps(info, indent=4, sort_keys=True) + "\n", encoding="utf-8")


def generate(output: Path, source: Path = SOURCE) -> list[Path]:
    """Write ``plugInfo.json`` and ``generatedSchema.usda`` for ``source`` into ``output``."""
    output.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="usdgonio-schema-") as scratch:
        work = Path(scratch)
        shutil.copyfile(source, work / "schema.usda")
        proc = subprocess.run([sys.executable, "-m", "pxr.Usd.usdGenSchema", "-q",
                               "schema.usda", "."], cwd=work, capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"usdGenSchema failed ({proc.returncode}):\n{proc.stderr.strip()}")
        _patch_pluginfo(work / "plugInfo.json")
        written = []
        for name in OUTPUTS:
            shutil.copyfile(work / name, output / name)
            written.append(output / name)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=RESOURCES)
    parser.add_argument("--check", action="store_true",
                        help="compare a fresh generation with the committed files")
    args = parser.parse_args(argv)
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            generate(Path(tmp))
            stale = [name for name in OUTPUTS
                     if not filecmp.cmp(Path(tmp) / name, RESOURCES / name, shallow=False)]
        if stale:
            print("stale: " + ", ".join(stale) + " (run python schemas/generate.py)")
            return 1
        print("up to date")
        return 0
    for path in generate(args.output):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
