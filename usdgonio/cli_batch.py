"""``usdgonio batch``: solve many jobs on a Dask cluster (:mod:`usdgonio.batch`).

::

    usdgonio batch JOBS -o OUTDIR [--scheduler ADDRESS] [--workers N] [--retries K] [--resume]
                   [--quality Q] [--texel-size M] [--error-target E] [--bounces N]
                   [--max-texels N] [--seed N] [--sensors S.csv] [--memory-limit GB]
                   [--split-gather] [-q]

JOBS is a TOML jobs file or a (quoted) glob pattern of stages. The solve options given here apply
to every job that does not set its own. Exit status: the number of failed jobs (at most 100);
0 when every job was solved or skipped as up to date.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click

from radiosity.quality import NAMES as QUALITY_NAMES

__all__ = ["batch_command"]

#: Cap of the exit status (the number of failed jobs).
MAX_EXIT = 100


class _JobsProgress:
    """One line on stderr, ``jobs [####----] done/total  failed  seconds``, on a terminal."""

    WIDTH = 24

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def __call__(self, done: int, total: int, failed: int) -> None:
        if not self.enabled:
            return
        fill = int(round(self.WIDTH * done / max(total, 1)))
        bar = "#" * fill + "-" * (self.WIDTH - fill)
        sys.stderr.write(f"\r  jobs [{bar}] {done}/{total}  {failed} failed  "
                         f"{time.perf_counter() - self.t0:7.1f} s")
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()


@click.command("batch")
@click.argument("jobs")
@click.option("-o", "--output", "outdir", type=click.Path(path_type=Path, file_okay=False),
              required=True, help="Folder of the results: one sub-folder per job, batch.json.")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="An existing Dask scheduler (tcp://host:8786); default: a local cluster.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Worker processes of the local cluster (default: one per core).")
@click.option("--retries", type=click.IntRange(min=0), default=1, show_default=True,
              help="Times a job is run again when its worker dies (killed, out of memory).")
@click.option("--resume", is_flag=True,
              help="Skip jobs whose outputs are complete and whose inputs are unchanged.")
@click.option("--quality", type=click.Choice(QUALITY_NAMES), default=None)
@click.option("--texel-size", type=float, default=None, metavar="M")
@click.option("--error-target", type=float, default=None, metavar="E")
@click.option("--bounces", type=click.IntRange(min=0), default=None)
@click.option("--max-texels", type=click.IntRange(min=4096), default=None)
@click.option("--seed", type=int, default=None)
@click.option("--sensors", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Sensors CSV of every job (results in OUTDIR/<job>/<job>.sensors.csv).")
@click.option("--memory-limit", "memory_limit", type=click.FloatRange(min=0, min_open=True),
              default=None, metavar="GB",
              help="Memory of each worker of the local cluster (default: the available memory "
                   "shared between them); every job plans its solve within its worker's limit.")
@click.option("--split-gather", is_flag=True,
              help="Also split each job's texel final gather across the workers (for batches "
                   "of fewer jobs than workers; same results).")
@click.option("-q", "--quiet", is_flag=True, help="No progress line.")
def batch_command(jobs: str, outdir: Path, scheduler, workers, retries, resume, quality,
                  texel_size, error_target, bounces, max_texels, seed, sensors, memory_limit,
                  split_gather, quiet) -> int:
    """Solve every job of JOBS (a TOML jobs file or a quoted glob of stages) on Dask: one
    folder per job in OUTDIR, OUTDIR/batch.json, a table at the end."""
    from .batch import format_table, load_jobs, run_batch

    cli_options = {"quality": quality, "texel_size": texel_size, "error_target": error_target,
                   "bounces": bounces, "max_texels": max_texels, "seed": seed,
                   "sensors": str(sensors) if sensors is not None else None}
    job_list = load_jobs(jobs, cli_options)
    progress = _JobsProgress(enabled=not quiet and sys.stderr.isatty())
    records = run_batch(job_list, outdir, scheduler=scheduler, workers=workers,
                        retries=retries, resume=resume, split_gather=split_gather,
                        memory_limit=memory_limit,
                        progress=progress)
    click.echo(format_table(records))
    return min(sum(r["status"] == "failed" for r in records), MAX_EXIT)
