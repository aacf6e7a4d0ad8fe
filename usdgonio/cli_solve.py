"""``usdgonio solve`` and ``usdgonio preview``.

::

    usdgonio solve STAGE -o OUT [--texel-size M] [--quality draft|default|high]
                   [--sensors S.csv --sensors-out E.csv] [--report report.json] [--seed N]
                   [--bounces N] [--error-target E] [--no-lightmaps] [--max-texels N]
                   [--time T] [--default-reflectance R] [--no-preview-layer] [--look L]
                   [--scheduler ADDRESS] [--memory-limit GB] [--quiet]
    usdgonio preview OUT -o view.png [--camera PRIM] [--width N] [--height N] [--quantity ...]

``solve`` writes OUT (a new root layer over the untouched STAGE), its data and preview layers,
the lightmap EXRs in ``<OUT base>.lightmaps/`` and, with ``--sensors``, the results CSV; it
prints a summary table on stdout (``--report`` also writes it as JSON) and its progress on stderr
(a bar per phase on a terminal, elsewhere a line every 10 s; never with ``--quiet``). ``preview`` ray-casts a solved
stage into a false-colour PNG with a lux legend.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click

from radiosity.quality import DEFAULT as DEFAULT_QUALITY, NAMES as QUALITY_NAMES, PRESETS

from .cli_common import warn

__all__ = ["solve_command", "preview_command", "PhaseProgress"]


class PhaseProgress:
    """Progress of a solve on a stream (stderr), callable as ``progress(phase, done, total)``.

    On a terminal: a one-line bar per phase, redrawn at most 10 times/s. Elsewhere (a batch log,
    a pipe): a line at most every :attr:`INTERVAL` seconds, ``usdgonio: progress: <phase>
    <pct> % (<done>/<total>), <phase s> s (total <s> s)[: <note>]``, also while a phase is busy between
    calls (a daemon thread keeps time). :meth:`note` attaches a detail (the solver's round) to
    the next line. Silent when ``enabled`` is False.
    """

    WIDTH = 24
    INTERVAL = 10.0

    def __init__(self, stream=None, enabled: bool = True, tty: bool | None = None,
                 interval: float | None = None):
        import threading

        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(tty if tty is not None else getattr(self.stream, "isatty", bool)())
        self.interval = float(interval if interval is not None else self.INTERVAL)
        self.phase: str | None = None
        self.t_phase = 0.0
        self.t_start = time.perf_counter()
        self._last = 0.0
        self._state = (0, 0)
        self._note = ""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        self._last_line = self.t_start

    def __call__(self, phase: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        with self._lock:
            if phase != self.phase:
                if self.tty:
                    self._end_bar()
                self.phase, self.t_phase, self._last, self._note = phase, now, 0.0, ""
            self._state = (done, total)
        if not self.tty:
            self._start_clock()
            if now - self._last_line >= self.interval:
                self._line(now)
            return
        if now - self._last < 0.1 and done < total and self._last:
            return
        self._last = now
        frac = 1.0 if total <= 0 else min(1.0, max(0.0, done / total))
        fill = int(round(frac * self.WIDTH))
        bar = "#" * fill + "-" * (self.WIDTH - fill)
        self.stream.write(f"\r  {phase:<13} [{bar}] {done}/{total}  {now - self.t_phase:6.1f} s")
        self.stream.flush()

    def note(self, text: str) -> None:
        """A detail of the current phase, shown on the next progress line (not on a terminal)."""
        self._note = str(text)

    def _line(self, now: float) -> None:
        with self._lock:
            if self.phase is None:
                return
            done, total = self._state
            pct = 100.0 if total <= 0 else 100.0 * min(1.0, max(0.0, done / total))
            note = f": {self._note}" if self._note else ""
            self.stream.write(f"usdgonio: progress: {self.phase} {pct:.0f} % ({done}/{total}), "
                              f"{now - self.t_phase:.0f} s (total {now - self.t_start:.0f} s)"
                              f"{note}\n")
            self.stream.flush()
            self._last_line = now

    def _start_clock(self) -> None:
        import threading

        if self._thread is None:
            def tick():
                while not self._stop.wait(max(0.05, self.interval / 10)):
                    now = time.perf_counter()
                    if now - self._last_line >= self.interval:
                        self._line(now)

            self._thread = threading.Thread(target=tick, name="usdgonio-progress", daemon=True)
            self._thread.start()

    def _end_bar(self) -> None:
        if self.phase is not None:
            self.stream.write("\n")
            self.stream.flush()

    def close(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        if self.enabled and self.tty:
            self._end_bar()
        self.phase = None


#: Address space [bytes] below which the native libraries crash instead of failing an allocation
#: (measured on 2 cores: USD's stage open and OpenBLAS segfault or abort under ``RLIMIT_AS`` =
#: 1.45 GiB, Embree's scene commit under 1.8 GiB; a solve under 1.9 GiB ends in the one-line
#: out-of-memory error).
MIN_ADDRESS_SPACE = int(2.0 * (1 << 30))


def _check_address_space() -> None:
    """A one-line error when ``RLIMIT_AS`` (``prlimit --as``) is below :data:`MIN_ADDRESS_SPACE`."""
    import resource

    from .errors import UsdGonioError

    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY and soft < MIN_ADDRESS_SPACE:
        raise UsdGonioError(f"out of memory: the address-space limit of {soft / 2**30:.2f} GiB is "
                            f"below the {MIN_ADDRESS_SPACE / 2**30:.1f} GiB the native libraries "
                            f"(USD, Embree, OpenBLAS) need, under which they crash instead of "
                            f"failing; raise it (prlimit --as / ulimit -v)")


@click.command("solve")
@click.argument("stage", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="Baked root layer to write (.usda/.usdc/.usd); it sublayers STAGE.")
@click.option("--texel-size", type=float, default=None, metavar="M",
              help="Lightmap texel edge in metres (default: automatic for the quality).")
@click.option("--quality", type=click.Choice(QUALITY_NAMES), default=DEFAULT_QUALITY,
              show_default=True, help="Preset of texel budget, shadow-edge sampling and indirect "
                                      "error target (" + "; ".join(
                                          q.describe() for q in PRESETS.values()) + ").")
@click.option("--sensors", "sensors", type=click.Path(path_type=Path), default=None,
              help="Sensors CSV: x,y,z,nx,ny,nz in stage units, world space.")
@click.option("--sensors-out", "sensors_out", type=click.Path(path_type=Path), default=None,
              help="Results CSV: the sensors, then E_direct,E_indirect,E_total in lux.")
@click.option("--report", "report_path", type=click.Path(path_type=Path), default=None,
              help="Also write the summary as JSON.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of every random choice (same seed, same bytes).")
@click.option("--bounces", type=click.IntRange(min=0), default=1, show_default=True,
              help="0 = direct light only; >0 = direct + interreflected light (hierarchical "
                   "radiosity to the quality's error target, every bounce).")
@click.option("--error-target", "error_target", type=float, default=None, metavar="E",
              help="Relative error target of the total light a user reads (direct light "
                   "is exact, so it bounds what the indirect light adds), e.g. 0.02: the "
                   "area-weighted mean of each surface point's error relative to its own total, "
                   "split between the radiosity solve and the texel gather (the report shows "
                   "the split); with --no-lightmaps the mean relative error of the sensors' "
                   "total light (default: the quality's: " + ", ".join(
                       f"{q.name} {q.error_target:g}" for q in PRESETS.values()) + ").")
@click.option("--lightmaps/--no-lightmaps", default=True, show_default=True,
              help="--no-lightmaps: sensors only (--sensors or GonioSensorGrid prims); the "
                   "interreflection solve then refines only what the sensors see.")
@click.option("--max-texels", type=click.IntRange(min=4096), default=None,
              help="Cap on the total lightmap texels (default: the quality's).")
@click.option("--time", "time_code", type=float, default=None, metavar="T",
              help="Time code to read the stage at (default: its startTimeCode).")
@click.option("--default-reflectance", "default_reflectance",
              type=click.FloatRange(0.0, 0.99), default=None, metavar="R",
              help="Reflectance of faces whose material cannot be read and that have no "
                   "displayColor (default 0.5).")
@click.option("--emissive-scale", "emissive_scale", type=click.FloatRange(min=0.0),
              default=1.0, show_default=True, metavar="CD_M2",
              help="Luminance [cd/m2] of an emissive material per unit of its emission's "
                   "luminance (UsdPreviewSurface emissiveColor has no physical unit).")
@click.option("--no-preview-layer", "no_preview", is_flag=True,
              help="Do not write the preview layer (displayColor + preview material binding).")
@click.option("--look", type=click.Choice(("authored", "lightmap")), default="authored",
              show_default=True,
              help="gonioLook variant selected in OUT: the user's materials for final renders, "
                   "or the lightmap for every purpose (for DCCs that ignore preview bindings).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Dask scheduler (tcp://host:8786): split the texel final gather across its "
                   "workers (same result as local).")
@click.option("--report-html", "report_html", type=click.Path(path_type=Path), default=None,
              help="Also write the lighting report (as `usdgonio report`), .html or .pdf.")
@click.option("--require", "requirements", multiple=True, metavar="[GRID=]EM:U0",
              help="Requirement checked in --report-html (see `usdgonio report --help`).")
@click.option("--memory-limit", "memory_limit", type=float, default=None, metavar="GB",
              help="Memory the solve may use, in GB (default: half of the available memory); "
                   "phases that would exceed it degrade, as the summary says.")
@click.option("--no-cache", "no_cache", is_flag=True,
              help="Rebuild the luminaires' tabulated models and the solver mesh instead of "
                   "reading them from the on-disk cache ($USDGONIO_CACHE_DIR, else "
                   "$XDG_CACHE_HOME/usdgonio/models).")
@click.option("-q", "--quiet", is_flag=True, help="No progress and no warnings.")
def solve_command(stage: Path, output: Path, texel_size, quality, sensors, sensors_out,
                  report_path, seed, bounces, error_target, lightmaps, max_texels, time_code,
                  default_reflectance, emissive_scale, no_preview, look, scheduler, report_html,
                  requirements, memory_limit, no_cache, quiet) -> None:
    """Solve STAGE's illuminance (direct + interreflected): lightmaps (EXR, lux), a baked
    stage, sensor values."""
    from .report import format_report, write_report_json
    from .report_html import parse_requirement
    from .solve import SolveOptions, solve

    reqs = [parse_requirement(text) for text in requirements]
    _check_address_space()
    if stage.is_file():  # `-o out/room.usda --report out/r.json` works in a fresh folder
        from .fileio import prepare_output_path

        for path in (output, report_path, sensors_out, report_html):
            if path is not None:
                prepare_output_path(path)
    options = SolveOptions(texel_size=texel_size, quality=quality, seed=seed, sensors=sensors,
                           sensors_out=sensors_out, bounces=bounces, max_texels=max_texels,
                           preview=not no_preview, error_target=error_target,
                           lightmaps=lightmaps, time_code=time_code,
                           default_reflectance=default_reflectance, look=look,
                           scheduler=scheduler, emissive_scale=emissive_scale,
                           memory_limit=memory_limit, model_cache=not no_cache)
    from .usd.diagnostics import new_messages, usd_diagnostics

    progress = PhaseProgress(enabled=not quiet)
    diag = None
    try:
        with usd_diagnostics() as diag:  # USD's warnings are printed as ours, never raw
            result = solve(stage, output, options, progress)
    except Exception:
        progress.close()
        if not quiet and diag is not None:  # what USD said may be the cause of the error
            for text in diag.messages:
                warn(stage, text)
        raise
    finally:
        progress.close()
    if not quiet:
        for text in result.messages + new_messages(diag.messages, result.messages):
            warn(stage, text)
    if report_path is not None:
        write_report_json(report_path, result.report)
    click.echo(format_report(result.report))
    if report_html is not None:
        from .cli_report import print_verdicts
        from .report_html import write_report

        print_verdicts(write_report(output, report_html, reqs))


@click.command("preview")
@click.argument("stage", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="PNG to write.")
@click.option("--camera", "camera", default=None, metavar="PRIM",
              help="Camera prim path (default: the stage's first camera, else an automatic view).")
@click.option("--width", type=click.IntRange(16, 8192), default=640, show_default=True)
@click.option("--height", type=click.IntRange(16, 8192), default=None,
              help="Image height (default: from the camera's aspect ratio).")
@click.option("--scale", "scale", type=click.Choice(("linear", "log")), default="linear",
              show_default=True, help="Colour scale of the illuminance.")
@click.option("--max-lux", type=float, default=None,
              help="Illuminance at the top of the colour scale (default: 99th percentile).")
def preview_command(stage: Path, output: Path, camera, width, height, scale, max_lux) -> None:
    """Draw a false-colour picture of a solved stage (illuminance, lux legend) as a PNG."""
    from .preview import render_preview

    if stage.is_file():
        from .fileio import prepare_output_path

        prepare_output_path(output)

    from .usd.diagnostics import usd_diagnostics

    diag = None
    try:
        with usd_diagnostics() as diag:  # USD's warnings as ours (a missing input sublayer...)
            info = render_preview(stage, output, camera=camera, width=width, height=height,
                                  scale=scale, max_lux=max_lux)
    finally:
        for text in diag.messages if diag is not None else []:
            warn(stage, text)
    click.echo(f"wrote {output} ({info['width']}x{info['height']}, camera {info['camera']}, "
               f"{info['lux_min']:.4g}-{info['lux_max']:.4g} lux in view)")
