"""``usdgonio report``: the lighting report of a baked stage (HTML, or PDF through Chromium).

::

    usdgonio report OUT.usda [-o report.html|report.pdf] [--require [GRID=]EM:U0 ...]
"""

from __future__ import annotations

from pathlib import Path

import click

__all__ = ["report_command", "REQUIRE_HELP", "print_verdicts"]

REQUIRE_HELP = ("Required average illuminance and uniformity, Em:U0 (e.g. 500:0.6, EN 12464-1 "
                "style) for every grid, or GRID=Em:U0 for one (prim path or name); repeatable.")


def print_verdicts(result: dict) -> None:
    """One line per grid: Em, Emin, Emax, U0 and pass/fail."""
    for path, s, ok in result["grids"]:
        if s["n"] == 0:
            click.echo(f"  {path}: no sensors")
            continue
        verdict = "" if ok is None else ("  PASS" if ok else "  FAIL")
        u0 = "-" if s["u0"] is None else f"{s['u0']:.3f}"
        click.echo(f"  {path}: Em {s['em']:.4g} lx, Emin {s['emin']:.4g}, Emax {s['emax']:.4g},"
                   f" U0 {u0}{verdict}")
    click.echo(f"wrote {result['path']}")


@click.command("report")
@click.argument("stage", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None,
              help="Report to write, .html or .pdf (default: <STAGE stem>.report.html beside it).")
@click.option("--require", "requirements", multiple=True, metavar="[GRID=]EM:U0",
              help=REQUIRE_HELP)
def report_command(stage: Path, output: Path | None, requirements) -> None:
    """Lighting report of a solved stage: per sensor grid Em, Emin, Emax, U0, an isolux plot
    with the luminaires and the values; the solve's settings, error estimate and time."""
    from .fileio import prepare_output_path
    from .report_html import default_report_path, parse_requirement, write_report
    from .usd.stage import open_stage

    reqs = [parse_requirement(text) for text in requirements]
    open_stage(stage)                      # a stage that does not open: one line, nothing made
    output = output or default_report_path(stage)
    prepare_output_path(output)
    print_verdicts(write_report(stage, output, reqs))
