"""``usdgonio light``: author measured luminaires on USD stages and list a stage's lights.

::

    usdgonio light add STAGE --photometry FILE (-o OUT | --in-place) [--prim PATH]
                       [--position X Y Z] [--aim X Y Z | --rotate RX RY RZ] [--model NAME]
                       [--type auto|point|sphere|disk|rect] [--tilt DEG] [--multiplier F]
    usdgonio light import STAGE (-o OUT | --in-place) [--model NAME]
    usdgonio light list STAGE [--json] [--time T]

``-o OUT`` writes a new root layer that sublayers STAGE and holds the edits (STAGE is never
opened for writing); ``--in-place`` rewrites STAGE's root layer atomically. Positions and aim
points are world coordinates in stage units; ``list`` prints metres, Z-up.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import click

from .cli_common import default_model, model_names, warn

__all__ = ["light"]

_STAGE = click.argument("stage", type=click.Path(path_type=Path))
_OUTPUT = click.option("-o", "--output", type=click.Path(path_type=Path), default=None,
                       help="New USD layer to write: it sublayers STAGE and holds the edits.")
_IN_PLACE = click.option("--in-place", is_flag=True,
                         help="Edit STAGE's root layer itself (rewritten atomically).")


def _model_option(default):
    return click.option("--model", "model_name", type=click.Choice(model_names()),
                        default=default, show_default=True,
                        help="Reconstruction of the table the solver evaluates (gonio:model).")


def _session(stage: Path, output: Path | None, in_place: bool):
    from .usd.stage import EditSession

    if output is None and not in_place:
        raise click.UsageError("give -o OUT (a new layer over STAGE) or --in-place")
    if output is not None and in_place:
        raise click.UsageError("-o/--output and --in-place exclude each other")
    return EditSession(stage, output=output, in_place=in_place)


def _where(session) -> str:
    return str(session.output_path)


@click.group()
@click.pass_context
def light(ctx) -> None:
    """Add measured (IES / EULUMDAT) luminaires to USD stages; import and list lights.

    Light frame: the photometric nadir (gamma 0) is the light's local -Z, C0 is +X, C90 is +Y.
    """
    from .usd.diagnostics import usd_diagnostics

    # USD's own warnings (a sublayer that does not load...) printed as ours once the command
    # ends: the callback is registered first so that it runs after the delegate has collected
    ctx.call_on_close(lambda: [click.echo(f"usdgonio: warning: {text}", err=True)
                               for text in diag.messages])
    diag = ctx.with_resource(usd_diagnostics())


# ---------------------------------------------------------------------------------- add
@light.command("add")
@_STAGE
@click.option("--photometry", "photometry_file", type=click.Path(path_type=Path), required=True,
              help="IES LM-63 (.ies) or EULUMDAT (.ldt) file of the luminaire.")
@click.option("--prim", "prim_path", default=None,
              help="Prim path of the light (default /<defaultPrim>/Lights/<file stem>). An "
                   "existing light there is updated; any other prim is an error.")
@click.option("--position", nargs=3, type=float, default=None, metavar="X Y Z",
              help="World position in stage units (default: origin for a new light).")
@click.option("--aim", nargs=3, type=float, default=None, metavar="X Y Z",
              help="World point (stage units) the photometric nadir points at.")
@click.option("--rotate", nargs=3, type=float, default=None, metavar="RX RY RZ",
              help="rotateXYZ in degrees from USD's default (emission along stage -Z).")
@click.option("--type", "light_type", default="auto", show_default=True,
              type=click.Choice(("auto", "point", "sphere", "disk", "rect")),
              help="UsdLux light type; auto follows the file's luminous opening.")
@click.option("--tilt", "tilt_deg", type=float, default=0.0, show_default=True,
              help="Installed lamp tilt [deg] for files with TILT data.")
@click.option("--multiplier", type=float, default=1.0, show_default=True,
              help="Extra factor on the candela table (gonio:multiplier, e.g. maintenance).")
@_model_option(default_model())
@_OUTPUT
@_IN_PLACE
def add(stage, photometry_file, prim_path, position, aim, rotate, light_type, tilt_deg,
        multiplier, model_name, output, in_place):
    """Add a measured luminaire (UsdLux light + GonioLightAPI) to STAGE."""
    from .usd.lights_author import add_light

    if aim and rotate:
        raise click.UsageError("--aim and --rotate exclude each other")
    if not (multiplier >= 0):
        raise click.BadParameter("must be >= 0", param_hint="--multiplier")
    session = _session(stage, output, in_place)
    with session:
        prim, notes = add_light(session, photometry_file, prim_path=prim_path,
                                position=position, aim=aim, rotate=rotate, model=model_name,
                                light_type=light_type, tilt_deg=tilt_deg, multiplier=multiplier)
        path = str(prim.GetPath())
        type_name = prim.GetTypeName()
    for text in notes:
        warn(photometry_file, text)
    click.echo(f"{path}: {type_name} with GonioLightAPI ({photometry_file.name}) -> "
               f"{_where(session)}")


# ------------------------------------------------------------------------------- import
@light.command("import")
@_STAGE
@_model_option(default_model())
@_OUTPUT
@_IN_PLACE
def import_(stage, model_name, output, in_place):
    """Add GonioLightAPI to STAGE's UsdLux lights that have a ShapingAPI IES file."""
    from .usd.lights_import import import_ies_lights

    session = _session(stage, output, in_place)
    with session:
        imported, notes = import_ies_lights(session, model=model_name)
    for text in notes:
        warn(stage, text)
    for item in imported:
        click.echo(f"{item.prim}: {item.file} ({item.flux_lm:.6g} lm, peak "
                   f"{item.candela_max:.6g} cd)")
    click.echo(f"{len(imported)} light(s) imported -> {_where(session)}")


# --------------------------------------------------------------------------------- list
def _rows(lights) -> list[dict]:
    import numpy as np

    rows = []
    for item in lights:
        m = item.metadata
        if hasattr(item, "position"):
            aim = item.rotation @ np.array([0.0, 0.0, -1.0])
            position = [float(x) for x in item.position]
        else:
            aim, position = item.direction, None
        rows.append({"prim": m["prim"], "kind": m["kind"], "file": m.get("file"),
                     "flux_lm": m.get("flux_lm"), "candela_max": m.get("candela_max"),
                     "illuminance_lux": m.get("illuminance_lux"),
                     "position_m": position, "aim": [float(x) for x in aim]})
    return rows


def _fmt_vec(v) -> str:
    if v is None:
        return "-"
    return "(" + ", ".join(f"{0.0 if abs(x) < 1e-9 else x:.4g}" for x in v) + ")"


def _fmt_num(x) -> str:
    return "-" if x is None else f"{x:.6g}"


@light.command("list")
@_STAGE
@click.option("--json", "as_json", is_flag=True, help="Print one JSON array on stdout.")
@click.option("--time", "time_code", type=float, default=None,
              help="Time code to read (default: the stage's startTimeCode).")
def list_(stage, as_json, time_code):
    """List STAGE's lights: prim, kind, file, flux [lm], peak [cd], position [m], aim (Z-up)."""
    from .usd.lights_read import read_lights
    from .usd.stage import open_stage

    usd_stage = open_stage(stage)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # flux and peak come from the tables: no need to fit the lights' kernel models
        lights = read_lights(usd_stage, time_code, model="bilinear")
    for item in caught:
        warn(stage, str(item.message))
    rows = _rows(lights)
    if as_json:
        click.echo(json.dumps(rows))
        return
    header = ("prim", "kind", "file", "flux [lm]", "peak [cd]", "position [m]", "aim")
    table = [header] + [(r["prim"], r["kind"], r["file"] or "-", _fmt_num(r["flux_lm"]),
                         _fmt_num(r["candela_max"]), _fmt_vec(r["position_m"]),
                         _fmt_vec(r["aim"])) for r in rows]
    widths = [max(len(str(row[i])) for row in table) for i in range(len(header))]
    for row in table:
        click.echo("  ".join(str(cell).ljust(w) for cell, w in zip(row, widths)).rstrip())
    if not rows:
        click.echo("(no lights)")
