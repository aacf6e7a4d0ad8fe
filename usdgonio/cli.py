"""The ``usdgonio`` command line.

::

    usdgonio photometry inspect FILE [--json]
    usdgonio photometry plot FILE -o OUT.png [--model NAME]
    usdgonio photometry sample FILE --directions D.csv -o OUT.csv [--model NAME]

Every user error (:class:`~usdgonio.errors.UsdGonioError`, an unreadable or unwritable file, a bad
option) is one line on stderr, ``usdgonio: error: <message>``, with exit status 2; warnings are
``usdgonio: warning: <file>: <text>``. Outputs are written atomically; inputs are never modified.
The ``light`` group lives in :mod:`.cli_light`, ``solve`` and ``preview`` in :mod:`.cli_solve`;
what they share with this module in :mod:`.cli_common`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from . import blas_threads  # noqa: F401  (first: before anything loads numpy's BLAS)

import click

from . import __version__
from .cli_common import (EXIT_ERROR, PROG, default_model, model_names, os_error_message,
                         error_line, warn)
from .cli_batch import batch_command
from .cli_light import light
from .cli_report import report_command
from .cli_solve import preview_command, solve_command
from .errors import UsdGonioError

__all__ = ["cli", "main", "PROG", "error_line", "warn"]


# ---------------------------------------------------------------------------------- group
class UsdGonioGroup(click.Group):
    """A click group that reports every error as one line with exit status 2."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name or PROG, complete_var, standalone_mode, **extra)
        try:
            result = super().main(args, prog_name or PROG, complete_var, standalone_mode=False,
                                  **extra)
        except click.exceptions.Abort:
            click.echo(error_line("aborted"), err=True)
            sys.exit(1)
        except click.UsageError as exc:
            hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx is not None else ""
            click.echo(error_line(exc.format_message() + hint), err=True)
            sys.exit(EXIT_ERROR)
        except click.ClickException as exc:
            click.echo(error_line(exc.format_message()), err=True)
            sys.exit(EXIT_ERROR)
        except UsdGonioError as exc:
            click.echo(error_line(str(exc)), err=True)
            sys.exit(EXIT_ERROR)
        except OSError as exc:
            click.echo(error_line(os_error_message(exc)), err=True)
            sys.exit(EXIT_ERROR)
        except MemoryError as exc:  # wherever it was raised: one line, never a traceback
            click.echo(error_line(_out_of_memory(exc)), err=True)
            sys.exit(EXIT_ERROR)
        except Exception as exc:  # C++ allocators (pymeshlab, OpenImageIO) raise their own types
            # (and a shared library that cannot be mapped under an address-space limit)
            if not any(k in str(exc) for k in ("bad_alloc", "failed to map segment")):
                raise
            click.echo(error_line(_out_of_memory(exc)), err=True)
            sys.exit(EXIT_ERROR)
        sys.exit(result if isinstance(result, int) else 0)


def _out_of_memory(exc: BaseException) -> str:
    detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return (f"out of memory ({detail}); give a larger --memory-limit or address space, or a "
            f"coarser --quality")


def _input_file(path: Path) -> Path:
    """``path`` if it is an existing regular file, else :class:`UsdGonioError`."""
    if not path.exists():
        raise UsdGonioError(f"{path}: no such file")
    if path.is_dir():
        raise UsdGonioError(f"{path}: is a directory, not a file")
    return path


def _load(path: Path):
    """Read a photometric file and print its warnings on stderr."""
    from .photometry import read_photometry

    photometry = read_photometry(_input_file(path))
    for text in photometry.warnings:
        warn(path, text)
    return photometry


def _build(photometry, model_name: str):
    from radiosity.gonio import build_model

    try:
        return build_model(model_name, photometry.table)
    except ValueError as exc:  # unknown name or bad parameters: a user error
        raise UsdGonioError(f"{photometry.path}: model {model_name!r}: {exc}") from None


_FILE = click.argument("file", type=click.Path(path_type=Path, dir_okay=True))
_MODEL = click.option("--model", "model_name", type=click.Choice(model_names()),
                      default=default_model(), show_default=True,
                      help="Reconstruction of the table evaluated between samples.")


# --------------------------------------------------------------------------------- groups
@click.group(cls=UsdGonioGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", "-V", prog_name=PROG,
                      message="%(prog)s %(version)s")
def cli() -> None:
    """Radiosity global illumination for OpenUSD stages with measured (IES / EULUMDAT)
    luminaires."""


@cli.group()
def photometry() -> None:
    """Read, inspect, plot and sample IES LM-63 and EULUMDAT files.

    Light frame: photometric nadir (gamma 0) is -Z, C0 is +X, C90 is +Y.
    """


# ------------------------------------------------------------------------------- inspect
def _fmt(value: float | None, unit: str = "") -> str:
    if value is None:
        return "-"
    return f"{value:.6g} {unit}".rstrip()


def format_summary(summary: dict) -> str:
    """Human-readable text of :meth:`Photometry.summary` (what ``inspect`` prints)."""
    s = summary
    rows: list[tuple[str, str]] = [
        ("File", s["file"]),
        ("Format", f"{s['format']} ({s['version']})"),
        ("Photometric type", s["photometric_type"]),
        ("Symmetry", s["symmetry"]),
        ("Grid (V x H)", f"{s['n_vertical']} x {s['n_horizontal']} stored values"),
        ("Vertical angles", "{:g} .. {:g} deg".format(*s["vertical_range_deg"])),
        ("Horizontal angles", "{:g} .. {:g} deg".format(*s["horizontal_range_deg"])),
        ("Candela multiplier", _fmt(s["multiplier"])),
        ("Ballast factor", _fmt(s["ballast_factor"])),
        ("Rated lamp flux", "absolute photometry" if s["absolute"]
         else _fmt(s["rated_lumens"], "lm")),
        ("Luminaire flux", f"{_fmt(s['flux_lm'], 'lm')} (installed condition, integrated)"),
    ]
    if s["lor"] is not None:
        rows.append(("LOR", f"{s['lor']:.4f} ({100 * s['lor']:.1f} %)"))
    rows.append(("Peak intensity", _fmt(s["candela_max"], "cd")))
    width, length, height = s["opening_m"]
    opening = f"width {width:g} m, length {length:g} m, height {height:g} m"
    if min(width, length, height) < 0:
        opening += " (negative: round shape, LM-63 sign convention)"
    rows.append(("Luminous opening", opening))
    tilt = s["tilt"]
    if tilt is None:
        rows.append(("Tilt", "none"))
    else:
        angles = tilt["angles_deg"]
        span = f", {len(angles)} angles {angles[0]:g} .. {angles[-1]:g} deg" if angles else ""
        rows.append(("Tilt", f"{tilt['source']}, lamp geometry {tilt['geometry']}{span}"))
    if s.get("input_watts") is not None:
        rows.append(("Input power", _fmt(s["input_watts"], "W")))
    warnings = s["warnings"]
    rows.append(("Warnings", str(len(warnings)) if warnings else "none"))
    label_width = max(len(label) for label, _ in rows) + 2
    lines = [f"{label + ':':<{label_width}}{value}" for label, value in rows]
    lines += [f"  - {text}" for text in warnings]
    return "\n".join(lines)


@photometry.command()
@_FILE
@click.option("--json", "as_json", is_flag=True,
              help="Print the summary as one JSON object (and nothing else) on stdout.")
def inspect(file: Path, as_json: bool) -> None:
    """Summarise a photometric FILE: format, grid, factors, flux [lm], peak [cd]."""
    p = _load(file)
    summary = p.summary()
    click.echo(json.dumps(summary) if as_json else format_summary(summary))


# ---------------------------------------------------------------------------------- plot
@photometry.command()
@_FILE
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="PNG file to write.")
@_MODEL
def plot(file: Path, output: Path, model_name: str) -> None:
    """Plot FILE: polar diagram of C0-C180 / C90-C270 and a gamma x C map, as PNG."""
    from .fileio import ensure_not_input, prepare_output_path
    from .photometry.plot import plot_photometry, save_figure_png

    ensure_not_input(output, file)
    p = _load(file)
    prepare_output_path(output)
    fig = plot_photometry(p, _build(p, model_name), model_name=model_name)
    save_figure_png(fig, output)


# -------------------------------------------------------------------------------- sample
@photometry.command()
@_FILE
@click.option("--directions", "directions_csv", type=click.Path(path_type=Path), required=True,
              help="CSV with header dx,dy,dz: unit vectors in the light-local frame.")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="CSV to write: dx,dy,dz,candela, same rows in the same order.")
@_MODEL
def sample(file: Path, directions_csv: Path, output: Path, model_name: str) -> None:
    """Evaluate FILE's intensity [cd] in the directions of a CSV (light-local frame)."""
    from .fileio import (UNIT_TOLERANCE, ensure_not_input, prepare_output_path,
                         read_directions_csv, write_sampled_csv)

    ensure_not_input(output, file, directions_csv)
    _input_file(file)
    dirs = read_directions_csv(_input_file(directions_csv))
    prepare_output_path(output)
    p = _load(file)
    if dirs.n_normalised:
        warn(directions_csv, f"{dirs.n_normalised} direction(s) not of unit length "
                             f"(|norm - 1| > {UNIT_TOLERANCE:g}) were normalised")
    candela = _build(p, model_name)(dirs.directions)
    write_sampled_csv(output, dirs.fields, candela)


cli.add_command(light)
cli.add_command(solve_command)
cli.add_command(preview_command)
cli.add_command(batch_command)
cli.add_command(report_command)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``usdgonio`` console script and ``python -m usdgonio``."""
    cli.main(args=argv, prog_name=PROG)


if __name__ == "__main__":  # pragma: no cover
    main()
