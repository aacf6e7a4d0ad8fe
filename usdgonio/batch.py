"""``usdgonio batch``: many solves (stages x variants x time codes) on a Dask cluster.

A *job* is one ``usdgonio solve``: a stage, optional variant selections, a time code, solve
options and an output name. Jobs come from a TOML file (:func:`load_jobs`, format below) or a
glob pattern of stages. Each job runs in a Dask worker process (:func:`run_job`) and writes, in
``OUTDIR/<name>/``, the solve's usual files (``<name>.usda`` and its layers, the
``<name>.lightmaps/`` EXRs, ``<name>.sensors.csv`` with a sensors CSV), ``report.json`` (the
solve's summary) and ``job.json`` (the job, the digest of its inputs, the SHA-256 of each output).
The folder is written as ``OUTDIR/.tmp-<name>-<pid>`` and renamed when complete, so a job's folder
appears complete or not at all. ``OUTDIR/batch.json`` holds one record per job.

JOBS file (TOML; read with ``tomllib``, ``tomli`` on Python 3.10)::

    [options]                    # optional: solve options of every job of the file
    quality = "draft"

    [[job]]                      # one job
    stage = "stages/room_downlight.usda"   # relative to the JOBS file
    name = "room"                # output name (default: stage stem + variants + time)
    variants = { lightingVariant = "optionB" }   # variant set name -> variant
    time = 12.0                  # USD time code (default: the stage's startTimeCode)
    texel_size = 0.05            # any solve option (SOLVE_OPTIONS)
    sensors = "sensors.csv"      # sensors CSV (results in <name>.sensors.csv)

    [[matrix]]                   # every combination: stage x variants x times
    stage = "shot.usda"
    variants = { lightingVariant = ["optionA", "optionB"] }
    times = [0, 12, 24]
    name = "shot-{lightingVariant}-t{time}"   # optional; {stage}, {time}, {<variant set>}

Jobs are listed in the order of the ``[[job]]`` tables, then of each ``[[matrix]]`` expanded
(variant combinations in sorted set order, then times). An option in a job (or matrix) wins
over the command line's, which wins over the file's ``[options]``. A variant selection applies
to every prim holding a variant set of that name; it is authored in a new root layer
``<name>.input.usda`` of the job's folder that sublayers the untouched stage (the baked stage
sublayers that one).

With ``split_gather`` (``--split-gather``) each job's final gather is also split across the
workers (:mod:`usdgonio.dgather`), for batches of fewer jobs than workers.

Determinism: a job's outputs are byte-identical in a batch, on any worker and as a plain
``usdgonio solve`` of the same stage, time and options (the solve is deterministic per seed).
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import itertools
import json
import math
import os
import re
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from distributed.diagnostics.plugin import WorkerPlugin

from radiosity.memory import peak_resident_bytes

from .dgather import IN_WORKER
from .errors import UsdGonioError
from .fileio import atomic_write

__all__ = ["Job", "BatchError", "SOLVE_OPTIONS", "load_jobs", "run_job", "run_batch",
           "format_table", "input_digest", "job_complete", "job_memory_limit",
           "MainThreadImports", "MAIN_THREAD_MODULES", "prepare_workers"]

#: Solve options a job may set, with their types (names of :class:`usdgonio.solve.SolveOptions`).
SOLVE_OPTIONS = {"quality": str, "texel_size": float, "error_target": float, "bounces": int,
                 "max_texels": int, "seed": int, "lightmaps": bool, "preview": bool,
                 "sensors": str}
_JOB_KEYS = {"stage", "name", "variants", "time"} | set(SOLVE_OPTIONS)
_MATRIX_KEYS = {"stage", "name", "variants", "times"} | set(SOLVE_OPTIONS)
_STAGE_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
#: Digest format: bump when what :func:`input_digest` covers changes.
DIGEST_VERSION = 1


class BatchError(UsdGonioError):
    """A JOBS file or pattern that cannot be turned into jobs."""


@dataclass(frozen=True)
class Job:
    """One solve of a batch. ``stage`` and a ``sensors`` option are absolute paths;
    ``variants`` maps variant set names to variants; ``time`` is a USD time code or None."""

    name: str
    stage: str
    variants: dict = field(default_factory=dict)
    time: float | None = None
    options: dict = field(default_factory=dict)

    def spec(self) -> dict:
        """The job as plain JSON data (what :func:`run_job` receives and ``job.json`` keeps)."""
        return {"name": self.name, "stage": self.stage, "variants": dict(sorted(
            self.variants.items())), "time": self.time, "options": dict(sorted(
                self.options.items()))}


# ---------------------------------------------------------------------------------- jobs
def _load_toml(path: Path) -> dict:
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise BatchError(f"{path}: not valid TOML: {exc}") from None


def _safe_name(text: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(text)).strip("._") or "job"
    return name


def _time_text(t) -> str:
    return f"{float(t):g}"


def _default_name(stage: Path, variants: dict, t) -> str:
    parts = [stage.stem] + [str(v) for _, v in sorted(variants.items())]
    if t is not None:
        parts.append(f"t{_time_text(t)}")
    return "-".join(parts)


def _check_options(where: str, table: dict, base: Path) -> dict:
    out = {}
    for key, kind in SOLVE_OPTIONS.items():
        if key not in table:
            continue
        value = table[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise BatchError(f"{where}: {key} must be a {kind.__name__}, got {value!r}")
        if key == "sensors":
            value = str((base / value).resolve())
        out[key] = value
    return out


def _unknown(where: str, table: dict, allowed: set) -> None:
    extra = sorted(set(table) - allowed)
    if extra:
        raise BatchError(f"{where}: unknown key {extra[0]!r} (allowed: "
                         f"{', '.join(sorted(allowed))})")


def _stage_path(where: str, table: dict, base: Path) -> Path:
    if not isinstance(table.get("stage"), str):
        raise BatchError(f"{where}: 'stage' (a path) is required")
    return (base / table["stage"]).resolve()


def _time(where: str, value):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise BatchError(f"{where}: time must be a finite number, got {value!r}")
    return float(value)


def _jobs_from_file(path: Path, cli_options: dict) -> list[Job]:
    data = _load_toml(path)
    _unknown(str(path), data, {"options", "job", "matrix"})
    base = path.parent
    file_options = _check_options(f"{path}: [options]", data.get("options", {}), base)
    _unknown(f"{path}: [options]", data.get("options", {}), set(SOLVE_OPTIONS))
    defaults = {**file_options, **cli_options}
    jobs: list[Job] = []
    for i, table in enumerate(data.get("job", [])):
        where = f"{path}: job {i + 1}"
        _unknown(where, table, _JOB_KEYS)
        stage = _stage_path(where, table, base)
        variants = table.get("variants", {})
        if not isinstance(variants, dict) or not all(isinstance(v, str)
                                                     for v in variants.values()):
            raise BatchError(f"{where}: variants must map variant set names to variant names")
        t = _time(where, table.get("time"))
        name = table.get("name") or _default_name(stage, variants, t)
        jobs.append(Job(_safe_name(name), str(stage), dict(variants), t,
                        {**defaults, **_check_options(where, table, base)}))
    for i, table in enumerate(data.get("matrix", [])):
        where = f"{path}: matrix {i + 1}"
        _unknown(where, table, _MATRIX_KEYS)
        stage = _stage_path(where, table, base)
        axes = table.get("variants", {})
        if not isinstance(axes, dict) or not all(
                isinstance(v, list) and v and all(isinstance(x, str) for x in v)
                for v in axes.values()):
            raise BatchError(f"{where}: variants must map variant set names to lists of "
                             f"variant names")
        times = table.get("times", [None])
        if not isinstance(times, list) or not times:
            raise BatchError(f"{where}: times must be a non-empty list of numbers")
        times = [_time(where, t) for t in times]
        options = {**defaults, **_check_options(where, table, base)}
        sets = sorted(axes)
        for combo in itertools.product(*(axes[s] for s in sets)):
            variants = dict(zip(sets, combo))
            for t in times:
                if "name" in table:
                    try:
                        name = str(table["name"]).format(stage=stage.stem, time=_time_text(t)
                                                         if t is not None else "", **variants)
                    except (KeyError, IndexError, ValueError) as exc:
                        raise BatchError(f"{where}: name template {table['name']!r}: "
                                         f"unknown field {exc}") from None
                else:
                    name = _default_name(stage, variants, t)
                jobs.append(Job(_safe_name(name), str(stage), variants, t, options))
    if not jobs:
        raise BatchError(f"{path}: no job ([[job]] or [[matrix]] tables)")
    return jobs


def load_jobs(spec: str, cli_options: dict | None = None) -> list[Job]:
    """The jobs of ``spec``: a TOML jobs file (module doc), one stage, or a glob pattern of
    stages (expanded here, sorted). ``cli_options`` (solve options given on the command line)
    apply to every job unless the job sets them. Names must be unique."""
    cli_options = {k: v for k, v in (cli_options or {}).items() if v is not None}
    if "sensors" in cli_options:
        cli_options["sensors"] = str(Path(cli_options["sensors"]).resolve())
    path = Path(spec)
    if path.is_file() and path.suffix.lower() not in _STAGE_SUFFIXES:
        jobs = _jobs_from_file(path, cli_options)
    else:
        matches = [Path(p) for p in sorted(glob.glob(spec))] if glob.has_magic(spec) else (
            [path] if path.exists() else [])
        matches = [p for p in matches if p.is_file()]
        if not matches:
            raise BatchError(f"{spec}: no such file, and no stage matches the pattern")
        bad = [p for p in matches if p.suffix.lower() not in _STAGE_SUFFIXES]
        if bad:
            raise BatchError(f"{bad[0]}: not a USD stage (.usd/.usda/.usdc/.usdz) nor a TOML "
                             f"jobs file")
        jobs = [Job(_safe_name(p.stem), str(p.resolve()), {}, None, dict(cli_options))
                for p in matches]
    seen: dict[str, Job] = {}
    for job in jobs:
        if job.name in seen:
            raise BatchError(f"{spec}: two jobs are named {job.name!r} ({seen[job.name].stage} "
                             f"and {job.stage}); give them distinct names")
        seen[job.name] = job
    return jobs


# --------------------------------------------------------------------------- one job
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _variant_layer(job: Job, layer_path: Path, final_dir: Path):
    """Write ``layer_path``: a root layer sublayering the job's stage (relative to the job's
    final folder) with the job's variant selections; returns the composed stage."""
    from pxr import Sdf, Usd, UsdGeom

    from .usd.stage import open_stage

    src = open_stage(job.stage)
    layer = Sdf.Layer.CreateNew(str(layer_path))
    layer.subLayerPaths.append(os.path.relpath(job.stage, final_dir))
    src_root = src.GetRootLayer()
    # stage metadata is read from the root layer only: carry the input's over
    layer.timeCodesPerSecond = src_root.timeCodesPerSecond
    layer.framesPerSecond = src_root.framesPerSecond
    if src_root.HasStartTimeCode():
        layer.startTimeCode = src_root.startTimeCode
    if src_root.HasEndTimeCode():
        layer.endTimeCode = src_root.endTimeCode
    if src_root.defaultPrim:
        layer.defaultPrim = src_root.defaultPrim
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(src))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(src))
    for set_name, variant in sorted(job.variants.items()):
        holders = [p for p in stage.Traverse() if p.GetVariantSets().HasVariantSet(set_name)]
        if not holders:
            raise BatchError(f"{job.stage}: no prim has a variant set {set_name!r}")
        for prim in holders:
            vset = prim.GetVariantSets().GetVariantSet(set_name)
            if variant not in vset.GetVariantNames():
                raise BatchError(f"{prim.GetPath()}: variant set {set_name!r} has no variant "
                                 f"{variant!r} (it has {', '.join(vset.GetVariantNames())})")
            vset.SetVariantSelection(variant)
    layer.Save()
    return stage


def input_digest(job: Job, stage, skip_layer: str | None = None) -> str:
    """SHA-256 over the job's spec, the usdgonio version and the content of every file the solve
    reads: the stage's layers (but ``skip_layer``, the generated variant layer), every asset an
    attribute points at (photometry, textures) at the job's time, the sensors CSV."""
    from pxr import Sdf, Usd

    from . import __version__
    from .usd.stage import read_time

    h = hashlib.sha256(json.dumps([DIGEST_VERSION, __version__, job.spec()],
                                  sort_keys=True).encode())
    files: set[str] = set()
    for layer in stage.GetUsedLayers():
        real = layer.realPath
        if real and real != skip_layer:
            files.add(real)
    t = read_time(stage, job.time)
    for prim in stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)):
        for attr in prim.GetAttributes():
            if attr.GetTypeName() != Sdf.ValueTypeNames.Asset:
                continue
            value = attr.Get(t)
            if value is not None and value.resolvedPath:
                files.add(value.resolvedPath)
    if job.options.get("sensors"):
        files.add(job.options["sensors"])
    for name in sorted(files):
        h.update(name.encode() + b"\0")
        h.update((_sha256(Path(name)) if os.path.isfile(name) else "missing").encode())
    return h.hexdigest()


def job_complete(folder: Path, digest: str | None = None) -> bool:
    """True if ``folder/job.json`` exists, every output it lists has its recorded SHA-256 and
    (if given) its input digest is ``digest``."""
    try:
        record = json.loads((folder / "job.json").read_text())
        if digest is not None and record.get("input_digest") != digest:
            return False
        return all(_sha256(folder / rel) == sha for rel, sha in record["outputs"].items())
    except (OSError, ValueError, KeyError, TypeError):
        return False


def _reset_peak_rss() -> bool:
    """Reset this process's peak resident set (Linux ``clear_refs``), so that the ``VmHWM`` read
    by :func:`radiosity.memory.peak_resident_bytes` after a job is that job's; False if unsupported."""
    try:
        with open("/proc/self/clear_refs", "w") as handle:
            handle.write("5")
        return True
    except OSError:
        return False


#: A job plans its solve in its worker's memory limit times the nanny's kill fraction
#: (``distributed.worker.memory.terminate``, 0.95) less this margin: 0.90 of the limit.
WORKER_MEMORY_MARGIN = 0.05


def job_memory_limit(cap_gb: float | None = None) -> tuple[float | None, str | None]:
    """(GB, why) the solve of a job running in this Dask worker plans its memory in
    (:class:`radiosity.memory.MemoryPlan`): its worker's memory limit times the nanny's kill
    fraction less :data:`WORKER_MEMORY_MARGIN`, at most ``cap_gb``; outside a worker, or for a
    worker without a limit, ``cap_gb`` or ``(None, None)`` (the solve's own default)."""
    share = worker_gb = None
    with contextlib.suppress(ImportError, ValueError, AttributeError):
        import dask
        from distributed import get_worker

        limit = get_worker().memory_manager.memory_limit
        kill = dask.config.get("distributed.worker.memory.terminate", 0.95) or 1.0
        if limit:
            worker_gb = limit / 1e9
            share = max(float(kill) - WORKER_MEMORY_MARGIN, 0.5)
    if worker_gb and (cap_gb is None or share * worker_gb < cap_gb):
        return share * worker_gb, f"{share:g} of the Dask worker's memory limit of {worker_gb:.3g} GB"
    if cap_gb is not None:
        return float(cap_gb), f"batch --memory-limit {cap_gb:g}"
    return None, None


def _one_line(exc: BaseException) -> str:
    text = "; ".join(p.strip() for p in str(exc).splitlines() if p.strip())
    if isinstance(exc, (UsdGonioError, OSError)):
        return text or type(exc).__name__
    return f"internal error: {type(exc).__name__}: {text}"


def _summary(report: dict) -> dict:
    """What the batch table shows of a solve's report."""
    grids = {k: {"mean": v["mean"], "max": v["max"]}
             for k, v in report.get("illuminance_lux", {}).items() if v.get("n")}
    return {"error_estimate": (report.get("indirect") or {}).get("error_estimate"),
            "illuminance_lux": grids, "warnings": list(report.get("messages", []))}


def _solve_job(job: Job, tmp: Path, final: Path, resume: bool, split: bool,
               memory_cap: float | None) -> dict:
    from .report import write_report_json
    from .solve import SolveOptions, solve

    if job.variants:
        source = tmp / f"{job.name}.input.usda"
        stage = _variant_layer(job, source, final)
        digest = input_digest(job, stage, skip_layer=str(source.resolve()))
    else:
        from .usd.stage import open_stage

        source = Path(job.stage)
        digest = input_digest(job, open_stage(source))
    if resume and job_complete(final, digest):
        record = json.loads((final / "job.json").read_text())
        return {"status": "skipped", **record.get("summary", {})}
    opts = dict(job.options)
    sensors = opts.pop("sensors", None)
    memory_limit, memory_source = job_memory_limit(memory_cap)
    options = SolveOptions(time_code=job.time, sensors=Path(sensors) if sensors else None,
                           memory_limit=memory_limit, memory_source=memory_source,
                           scheduler=IN_WORKER if split else None,
                           sensors_out=tmp / f"{job.name}.sensors.csv" if sensors else None,
                           **opts)
    result = solve(source, tmp / f"{job.name}.usda", options)
    write_report_json(tmp / "report.json", result.report)
    outputs = {str(p.relative_to(tmp)): _sha256(p)
               for p in sorted(tmp.rglob("*")) if p.is_file()}
    summary = _summary(result.report)
    with atomic_write(tmp / "job.json") as out:
        json.dump({"job": job.spec(), "input_digest": digest, "outputs": outputs,
                   "summary": summary}, out, indent=2)
        out.write("\n")
    if final.exists():  # a stale or changed earlier result: swap it out, then drop it
        old = final.with_name(f".old-{job.name}-{os.getpid()}")
        os.rename(final, old)
        os.rename(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, final)
    return {"status": "ok", **summary}


def run_job(spec: dict, outdir: str, resume: bool = False, split_gather: bool = False,
            memory_limit: float | None = None) -> dict:
    """Solve one job (:meth:`Job.spec`) into ``outdir/<name>/`` (module doc); with
    ``split_gather`` its final gather is split across the cluster's workers (the job's task
    frees its thread meanwhile; same result). The solve plans its memory in its Dask worker's
    limit, at most ``memory_limit`` [GB] (:func:`job_memory_limit`). Never raises for a job's own failure: returns its
    record (``status`` ok / skipped / failed, ``error`` one line, ``seconds`` (wall),
    ``cpu_seconds``, ``peak_memory_mb``, ``error_estimate``, ``illuminance_lux``, ``warnings``,
    ``worker``)."""
    import warnings

    import usdgonio  # noqa: F401  (registers the schemas before any stage opens)

    job = Job(spec["name"], spec["stage"], dict(spec.get("variants") or {}), spec.get("time"),
              dict(spec.get("options") or {}))
    out = Path(outdir)
    final = out / job.name
    tmp = out / f".tmp-{job.name}-{os.getpid()}"
    _reset_peak_rss()
    t0, c0 = time.perf_counter(), time.process_time()
    record = {"job": job.name, "stage": job.stage, "variants": job.variants, "time": job.time,
              "worker": f"{os.uname().nodename}:{os.getpid()}", "error": None}
    try:
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            record.update(_solve_job(job, tmp, final, resume, split_gather, memory_limit))
    except Exception as exc:  # noqa: BLE001 - a job's failure is its record, never the batch's
        record.update(status="failed", error=_one_line(exc))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    record["seconds"] = round(time.perf_counter() - t0, 3)
    record["cpu_seconds"] = round(time.process_time() - c0, 3)  # this worker's threads
    record["peak_memory_mb"] = round(peak_resident_bytes() / 2**20, 1)
    return record


# ---------------------------------------------------------------------------- workers
#: Native libraries a worker imports on its main thread before it runs any job.
#: ``pymeshlab`` loads its ~100 filter plugins as Qt objects owned by the importing thread.
#: Imported from a Dask task thread, the plugins outlive that thread (it exits when the worker
#: closes, and Qt frees the thread's data then); at process exit pymeshlab's static plugin
#: manager destroys them and each one decrements the freed thread data's reference count: a
#: write into freed heap memory, seen as ``malloc_consolidate(): unaligned fastbin chunk
#: detected`` (an abort) at worker shutdown. The main thread lives until the process exits.
MAIN_THREAD_MODULES = ("pymeshlab",)


class MainThreadImports(WorkerPlugin):
    """Imports :data:`MAIN_THREAD_MODULES` on each worker's main thread (a worker plugin's
    ``setup`` runs in the worker's event loop, on its main thread), on every worker the
    scheduler has or gets (a restarted one included). ``threads`` (worker side) maps each
    module to whether it was imported on the main thread."""

    name = "usdgonio-main-thread-imports"

    def setup(self, worker) -> None:
        import importlib
        import threading

        on_main = threading.current_thread() is threading.main_thread()
        for module in MAIN_THREAD_MODULES:
            if module not in sys.modules:
                importlib.import_module(module)
                MAIN_THREAD_IMPORTED[module] = on_main


#: Worker side: module -> True if :class:`MainThreadImports` imported it on the main thread.
MAIN_THREAD_IMPORTED: dict[str, bool] = {}


def prepare_workers(client) -> None:
    """Register :class:`MainThreadImports` with ``client``'s scheduler (idempotent)."""
    client.register_plugin(MainThreadImports(), name=MainThreadImports.name)


# ------------------------------------------------------------------------------ batch
@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None, retries: int = 1,
                memory_limit: float | None = None):
    """A ``distributed.Client``: of ``scheduler`` (an address), else of a new LocalCluster of
    ``workers`` processes (default one per core), one thread each, each with a memory limit of
    ``memory_limit`` [GB] (default its share of the available memory). A worker that dies costs its task ``retries`` more
    attempts (``distributed.scheduler.allowed-failures``; an existing scheduler keeps its own)."""
    import logging
    import warnings

    import dask
    from distributed import Client, LocalCluster

    from .solve import memory_available_bytes

    for name in ("distributed", "tornado"):
        logging.getLogger(name).setLevel(logging.CRITICAL)
    config = {"distributed.scheduler.allowed-failures": int(retries),
              # one task per worker at a time: a worker that dies holds no queued job
              "distributed.scheduler.worker-saturation": 1.0,
              "distributed.worker.daemon": False,
              # workers run as a plain solve does: Dask's defaults (MALLOC_TRIM_THRESHOLD_=65536,
              # one BLAS thread) doubled a job's CPU time (12 s of system time in page faults)
              "distributed.nanny.pre-spawn-environ": {},
              "distributed.admin.tick.limit": "1h"}
    with dask.config.set(config):
        if scheduler is not None:
            with Client(scheduler, timeout="30s") as client:
                prepare_workers(client)
                yield client
            return
        n = int(workers or os.cpu_count() or 1)
        mem = memory_limit * 1e9 * n if memory_limit else memory_available_bytes()
        with warnings.catch_warnings():  # e.g. "port 8787 in use": Dask's, not the user's
            warnings.simplefilter("ignore")
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   memory_limit=int(mem / n) if mem else "auto",
                                   dashboard_address=None, silence_logs=logging.CRITICAL)
        with cluster, Client(cluster) as client:
            prepare_workers(client)
            yield client


def _cleanup(outdir: Path) -> None:
    """Drop the temporary folders of jobs whose worker died (none is live after a batch)."""
    for p in list(outdir.glob(".tmp-*")) + list(outdir.glob(".old-*")):
        shutil.rmtree(p, ignore_errors=True)


def _write_batch_json(outdir: Path, records: list[dict], meta: dict) -> None:
    with atomic_write(outdir / "batch.json") as out:
        json.dump({**meta, "jobs": records,
                   "failed": sum(r["status"] == "failed" for r in records)}, out, indent=2)
        out.write("\n")


def run_batch(jobs: list[Job], outdir, *, scheduler: str | None = None,
              workers: int | None = None, retries: int = 1, resume: bool = False,
              split_gather: bool = False, memory_limit: float | None = None,
              progress=None, client=None) -> list[dict]:
    """Run ``jobs`` on Dask (:func:`dask_client`, or ``client``), one :func:`run_job` task each
    (``memory_limit`` [GB]: each local worker's limit, and at most what a job plans in);
    returns their records in ``jobs`` order and writes ``outdir/batch.json`` (rewritten as jobs
    finish). ``progress(done, total, failed)`` is called as jobs finish. A task lost with its
    worker more often than allowed is a failed record."""
    from distributed import as_completed

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    _cleanup(out)
    t0 = time.perf_counter()
    records: dict[str, dict] = {}
    meta = {"outdir": str(out.resolve()), "scheduler": scheduler}
    context = contextlib.nullcontext(client) if client is not None else dask_client(
        scheduler, workers, retries, memory_limit)
    try:
        with context as c:
            prepare_workers(c)
            meta["workers"] = len(c.scheduler_info().get("workers", {}))
            futures = {c.submit(run_job, job.spec(), str(out.resolve()), resume, split_gather,
                                memory_limit, pure=False,
                                key=f"usdgonio-job-{job.name}-{os.urandom(4).hex()}"): job
                       for job in jobs}
            if progress:
                progress(0, len(jobs), 0)
            for fut in as_completed(futures):
                job = futures[fut]
                try:
                    rec = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: that job only
                    rec = {"job": job.name, "stage": job.stage, "variants": job.variants,
                           "time": job.time, "status": "failed", "seconds": None,
                           "peak_memory_mb": None,
                           "error": f"worker lost ({type(exc).__name__}): "
                                    f"{_one_line(exc)[:200]}"}
                records[job.name] = rec
                meta["seconds"] = round(time.perf_counter() - t0, 3)
                ordered = [records[j.name] for j in jobs if j.name in records]
                _write_batch_json(out, ordered, meta)
                if progress:
                    progress(len(records), len(jobs),
                             sum(r["status"] == "failed" for r in records.values()))
    finally:
        _cleanup(out)
    return [records[j.name] for j in jobs]


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def format_table(records: list[dict]) -> str:
    """The end-of-batch table: job, status, wall time, peak memory, error estimate, mean/max lux
    of each sensor grid (and of the texels), warnings; failed jobs' errors below it."""
    head = ("job", "status", "wall s", "peak MB", "err est", "E mean/max lux", "warnings")
    rows = []
    for r in records:
        lux = r.get("illuminance_lux") or {}
        # sensor sets are a CSV file (shown by its name) or a GonioSensorGrid prim path
        cells = [f"{Path(k).name if k.endswith('.csv') else k} {v['mean']:.4g}/{v['max']:.4g}"
                 for k, v in lux.items()]
        est = r.get("error_estimate")
        rows.append((r["job"], r["status"], _fmt(r.get("seconds"), ".1f"),
                     _fmt(r.get("peak_memory_mb"), ".0f"),
                     "-" if est is None else f"{100 * est:.2g} %",
                     "; ".join(cells) or "-", str(len(r.get("warnings") or []))))
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    line = "  ".join("-" * w for w in widths)
    text = [("  ".join(f"{h:<{w}}" for h, w in zip(head, widths))).rstrip(), line]
    text += [("  ".join(f"{c:<{w}}" for c, w in zip(row, widths))).rstrip() for row in rows]
    failed = [r for r in records if r["status"] == "failed"]
    text.append(line)
    text.append(f"{len(records)} jobs: {sum(r['status'] == 'ok' for r in records)} solved, "
                f"{sum(r['status'] == 'skipped' for r in records)} skipped (up to date), "
                f"{len(failed)} failed")
    text += [f"  {r['job']}: {r['error']}" for r in failed]
    return "\n".join(text)
