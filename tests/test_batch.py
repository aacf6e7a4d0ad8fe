"""``usdgonio batch`` on a LocalCluster of 2 worker processes: a matrix of variants x time codes
matches the same solves run one by one (byte-identical EXRs and CSVs), a broken stage fails
alone, a worker killed mid-job costs nothing but a retry, ``--resume`` solves only what is
missing or changed, and the exact gather split across workers equals the local one.

The stage is a 2 m closed room with a block, whose lamp is a variant (optionA: animated
intensity and position; optionB: static), solved at draft quality with 0.25 m texels.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import usdgonio  # noqa: F401  (plugin registration first)
from click.testing import CliRunner

pytest.importorskip("distributed")

from usdgonio.batch import (Job, dask_client, job_complete, job_memory_limit,  # noqa: E402
                            load_jobs, run_batch)
from usdgonio.cli import cli  # noqa: E402
from usdgonio.solve import SolveOptions, solve  # noqa: E402

ROOM = """#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Z"
)

def Xform "World" (
    variants = {
        string lightingVariant = "optionA"
    }
    prepend variantSets = "lightingVariant"
)
{
    def Mesh "Room"
    {
        int[] faceVertexCounts = [4, 4, 4, 4, 4, 4]
        int[] faceVertexIndices = [0, 3, 2, 1, 4, 5, 6, 7, 0, 1, 5, 4, 1, 2, 6, 5, 2, 3, 7, 6, 3, 0, 4, 7]
        point3f[] points = [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0), (-1, -1, 2), (1, -1, 2), (1, 1, 2), (-1, 1, 2)]
        uniform token orientation = "leftHanded"
        uniform token subdivisionScheme = "none"
    }
    def Mesh "Block"
    {
        int[] faceVertexCounts = [4, 4, 4, 4, 4]
        int[] faceVertexIndices = [0, 1, 2, 3, 4, 7, 6, 5, 0, 4, 5, 1, 1, 5, 6, 2, 2, 6, 7, 3]
        point3f[] points = [(-0.3, -0.3, 0.5), (0.3, -0.3, 0.5), (0.3, 0.3, 0.5), (-0.3, 0.3, 0.5), (-0.3, -0.3, 0), (0.3, -0.3, 0), (0.3, 0.3, 0), (-0.3, 0.3, 0)]
        uniform token subdivisionScheme = "none"
    }
    variantSet "lightingVariant" = {
        "optionA" {
            def SphereLight "Lamp"
            {
                float inputs:intensity.timeSamples = { 0: 200, 10: 400 }
                float inputs:radius = 0.02
                double3 xformOp:translate.timeSamples = { 0: (0.4, 0.2, 1.8), 10: (-0.4, 0.2, 1.8) }
                uniform token[] xformOpOrder = ["xformOp:translate"]
            }
        }
        "optionB" {
            def SphereLight "Lamp"
            {
                float inputs:intensity = 300
                float inputs:radius = 0.02
                double3 xformOp:translate = (0, -0.5, 1.5)
                uniform token[] xformOpOrder = ["xformOp:translate"]
            }
        }
    }
}
"""

SENSORS = "x,y,z,nx,ny,nz\n0.6,0.6,0.01,0,0,1\n-0.6,0.5,0.01,0,0,1\n0,0,1.99,0,0,-1\n"
OPTIONS = {"quality": "draft", "texel_size": 0.25, "bounces": 0}
VARIANTS = ("optionA", "optionB")
TIMES = (0, 5, 10)


def _digests(folder: Path, name: str) -> dict[str, str]:
    """SHA-256 of a solve's EXRs and sensors CSV, by file name."""
    files = sorted((folder / f"{name}.lightmaps").glob("*.exr")) + [folder / f"{name}.sensors.csv"]
    assert len(files) >= 3
    return {p.name.replace(name, "J"): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("batch_inputs")
    (d / "room.usda").write_text(ROOM)
    (d / "sensors.csv").write_text(SENSORS)
    (d / "jobs.toml").write_text(
        '[options]\nquality = "draft"\ntexel_size = 0.25\nbounces = 0\n\n'
        '[[matrix]]\nstage = "room.usda"\nsensors = "sensors.csv"\n'
        'variants = { lightingVariant = ["optionA", "optionB"] }\ntimes = [0, 5, 10]\n'
        'name = "room-{lightingVariant}-t{time}"\n\n'
        '[[job]]\nstage = "missing.usda"\nname = "broken"\n')
    return d


@pytest.fixture(scope="module")
def plain(inputs, tmp_path_factory):
    """The six solves run one by one (plain ``solve``), on stages authored here."""
    from pxr import Sdf, Usd, UsdGeom

    d = tmp_path_factory.mktemp("batch_plain")
    out = {}
    for variant in VARIANTS:
        layer = Sdf.Layer.CreateNew(str(d / f"{variant}.usda"))
        layer.subLayerPaths.append(str(inputs / "room.usda"))
        stage = Usd.Stage.Open(layer)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)  # stage metadata is the root layer's
        UsdGeom.SetStageUpAxis(stage, "Z")
        stage.GetPrimAtPath("/World").GetVariantSet("lightingVariant").SetVariantSelection(variant)
        layer.Save()
        for t in TIMES:
            name = f"room-{variant}-t{t}"
            o = d / name
            o.mkdir()
            solve(d / f"{variant}.usda", o / f"{name}.usda",
                  SolveOptions(time_code=float(t), sensors=inputs / "sensors.csv",
                               sensors_out=o / f"{name}.sensors.csv", **OPTIONS))
            out[name] = _digests(o, name)
    return out


@pytest.fixture(scope="module")
def client():
    with dask_client(workers=2, retries=1) as c:
        yield c


@pytest.fixture(scope="module")
def batch_out(inputs, client, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch_out")
    jobs = load_jobs(str(inputs / "jobs.toml"))
    return out, jobs, run_batch(jobs, out, client=client)


def test_jobs_file_matrix_and_precedence(inputs):
    jobs = load_jobs(str(inputs / "jobs.toml"), {"texel_size": 0.5, "seed": 3})
    # [[job]] tables first, then each [[matrix]] expanded (variants, then times)
    assert [j.name for j in jobs] == ["broken"] + [f"room-{v}-t{t}" for v in VARIANTS
                                                   for t in TIMES]
    j = jobs[2]
    assert j.variants == {"lightingVariant": "optionA"} and j.time == 5.0
    # the job's (matrix's) options win over the command line's, which win over [options]
    assert j.options["texel_size"] == 0.5 and j.options["seed"] == 3
    assert j.options["quality"] == "draft" and j.options["sensors"] == str(inputs / "sensors.csv")


def test_batch_matches_solves_one_by_one(batch_out, plain):
    out, jobs, records = batch_out
    by = {r["job"]: r for r in records}
    assert [r["job"] for r in records] == [j.name for j in jobs]
    for name, digests in plain.items():
        assert by[name]["status"] == "ok", by[name]
        assert job_complete(out / name)
        assert _digests(out / name, name) == digests, name
    # the time code reaches the lights: optionA's lamp moves, optionB's does not
    assert plain["room-optionA-t0"] != plain["room-optionA-t10"]
    assert plain["room-optionB-t0"] == plain["room-optionB-t10"]
    # the user's stage is untouched; the selection lives in the job's own root layer
    assert (out / "room-optionB-t5" / "room-optionB-t5.input.usda").is_file()
    summary = json.loads((out / "batch.json").read_text())
    assert summary["failed"] == 1 and len(summary["jobs"]) == 7 and summary["workers"] == 2
    assert not list(out.glob(".tmp-*"))


def test_jobs_plan_their_memory_in_their_workers_limit(batch_out, client):
    """Each job's solve plans its memory in 0.9 of its own worker's limit (the nanny kills at
    0.95), not in half of the machine as a lone solve does."""
    out, _, records = batch_out
    limits = {w["memory_limit"] for w in client.scheduler_info()["workers"].values()}
    assert len(limits) == 1  # the LocalCluster's per-worker share
    worker_gb = limits.pop() / 1e9
    for r in records:
        if r["status"] != "ok":
            continue
        mem = json.loads((out / r["job"] / "report.json").read_text())["memory"]
        assert mem["limit_gb"] == pytest.approx(0.9 * worker_gb, rel=1e-3), mem
        assert "Dask worker's memory limit" in mem["source"], mem
    # a cap below the worker's limit wins (batch --memory-limit GB)
    capped = client.submit(job_memory_limit, 0.3, pure=False).result()
    assert capped == (0.3, "batch --memory-limit 0.3")
    assert client.submit(job_memory_limit, None, pure=False).result()[0] == pytest.approx(
        0.9 * worker_gb, rel=1e-3)
    assert job_memory_limit(None) == (None, None)  # not in a worker: the solve's own default


def test_broken_stage_fails_alone(batch_out):
    out, _, records = batch_out
    failed = [r for r in records if r["status"] == "failed"]
    assert [r["job"] for r in failed] == ["broken"]
    assert "missing.usda: no such file" in failed[0]["error"]
    assert "\n" not in failed[0]["error"]
    assert not (out / "broken").exists()


def _kill_first_worker(out: Path, seen: list, stop: threading.Event) -> None:
    """Kill (SIGKILL) the worker of the first job seen running (its .tmp-<job>-<pid> folder)."""
    deadline = time.monotonic() + 60
    while not stop.is_set() and time.monotonic() < deadline:
        for p in out.glob(".tmp-*"):
            pid = int(p.name.rsplit("-", 1)[1])
            job = p.name[len(".tmp-"):].rsplit("-", 1)[0]
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                continue
            seen.append(job)
            return
        time.sleep(0.005)


def test_worker_killed_mid_job(inputs, client, plain, tmp_path):
    jobs = [j for j in load_jobs(str(inputs / "jobs.toml")) if j.name != "broken"]
    seen: list = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_first_worker, args=(tmp_path, seen, stop))
    killer.start()
    try:
        records = run_batch(jobs, tmp_path, client=client)
    finally:
        stop.set()
        killer.join()
    assert len(seen) == 1, "no worker was killed mid-job"
    assert all(r["status"] == "ok" for r in records), records
    for name, digests in plain.items():
        assert job_complete(tmp_path / name) and _digests(tmp_path / name, name) == digests
    assert not list(tmp_path.glob(".tmp-*"))
    # the nanny restarts the killed worker (a new process: seconds under load); the next tests
    # count on both workers again
    client.wait_for_workers(2, timeout=180)
    # ... and the restarted worker, too, imported pymeshlab on its main thread before any job
    assert set(map(str, client.run(_main_thread_imports).values())) == {"{'pymeshlab': True}"}


def _main_thread_imports():
    from usdgonio.batch import MAIN_THREAD_IMPORTED

    return dict(MAIN_THREAD_IMPORTED)


#: A batch worker's lifetime in one process: the main thread (with ``worker``: after what each
#: batch worker runs there, :class:`MainThreadImports`), a job on a task thread that uses
#: pymeshlab, the task thread exits (the worker closes), the process exits. A C-level exit
#: handler registered first runs last, after every library's static destructors, and
#: consolidates every malloc arena: a write into freed heap memory aborts the process there.
_WORKER_LIFETIME = """
import ctypes, sys, threading
libc = ctypes.CDLL(None)
libc.__cxa_atexit(libc.malloc_trim, None, None)
if sys.argv[1] == "worker":
    from usdgonio.batch import MainThreadImports
    MainThreadImports().setup(None)
def job():
    import numpy as np
    import pymeshlab
    ms = pymeshlab.MeshSet()
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]], np.int32)))
    ms.meshing_surface_subdivision_midpoint(iterations=2)
    assert ms.current_mesh().face_number() == 64
task = threading.Thread(target=job)
task.start()
task.join()
print("exited")
"""


def test_worker_lifetime_keeps_the_heap_sound():
    """The cause of 'malloc_consolidate(): unaligned fastbin chunk detected' at worker shutdown:
    pymeshlab first imported on a task thread that exits before the process corrupts the heap
    at exit (its plugins' Qt thread data is freed with the thread, then written by pymeshlab's
    static destructors); imported on the main thread first, as every batch worker does, the
    same lifetime exits cleanly, every time."""
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))

    def run(mode):
        return subprocess.run([sys.executable, "-c", _WORKER_LIFETIME, mode], env=env,
                              capture_output=True, text=True, timeout=120)

    bare = run("bare")  # the failing lifetime, reproduced: the heap check at exit aborts
    assert bare.returncode != 0 and "malloc" in bare.stderr, (bare.returncode, bare.stderr)
    for _ in range(2):
        fixed = run("worker")
        assert fixed.returncode == 0 and fixed.stdout.strip() == "exited", fixed.stderr
        assert "malloc" not in fixed.stderr



def test_resume_solves_only_what_is_missing(batch_out, client, plain, tmp_path):
    src, jobs, _ = batch_out
    out = tmp_path / "out"
    shutil.copytree(src, out)
    # an interrupted batch: one job never finished (its temporary folder is left), one output
    # was damaged, the rest are complete
    shutil.rmtree(out / "room-optionA-t0")
    (out / ".tmp-room-optionA-t0-999999").mkdir()
    exr = next((out / "room-optionB-t5" / "room-optionB-t5.lightmaps").glob("*.exr"))
    exr.write_bytes(exr.read_bytes()[:-10])
    records = run_batch(jobs, out, client=client, resume=True)
    status = {r["job"]: r["status"] for r in records}
    assert status.pop("room-optionA-t0") == "ok" and status.pop("room-optionB-t5") == "ok"
    assert status.pop("broken") == "failed"
    assert set(status.values()) == {"skipped"}
    for name, digests in plain.items():
        assert _digests(out / name, name) == digests
    assert not list(out.glob(".tmp-*"))


def test_resume_resolves_a_changed_input(inputs, client, tmp_path):
    stage = tmp_path / "room.usda"
    stage.write_text(ROOM)
    job = Job("one", str(stage), {}, 5.0, dict(OPTIONS))
    out = tmp_path / "out"
    assert run_batch([job], out, client=client)[0]["status"] == "ok"
    assert run_batch([job], out, client=client, resume=True)[0]["status"] == "skipped"
    stage.write_text(ROOM.replace("inputs:intensity = 300", "inputs:intensity = 301"))
    assert run_batch([job], out, client=client, resume=True)[0]["status"] == "ok"
    changed = Job("one", str(stage), {}, 5.0, {**OPTIONS, "seed": 1})
    assert run_batch([changed], out, client=client, resume=True)[0]["status"] == "ok"


def test_split_gather_equals_local(client):
    """The exact gather split in chunks across the 2 workers (the solution, Embree occluders
    included, shipped once per worker) gives the local gather's values bit for bit."""
    import numpy as np

    from radiosity.hr import SolverMesh, solve_indirect
    from radiosity.hr.gather import gather
    from radiosity.visibility import Occluders
    from usdgonio.dgather import ALIGN, SplitGather

    from helpers import rect_grid

    X, Y, Z = np.eye(3) * 2.0
    o = np.zeros(3)
    faces = [rect_grid(o, X, Y, 2, 2), rect_grid(o + Z, Y, X, 2, 2), rect_grid(o, Z, X, 2, 2),
             rect_grid(o + Y, X, Z, 2, 2), rect_grid(o, Y, Z, 2, 2), rect_grid(o + X, Z, Y, 2, 2),
             rect_grid(np.array([0.7, 0.7, 0.5]), 0.6 * np.eye(3)[0], 0.6 * np.eye(3)[1], 1, 1)]
    tri = np.concatenate(faces)
    pts = tri.reshape(-1, 3)
    occ = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))
    lamp = np.array([1.3, 1.0, 1.9])

    def direct(p, n):
        d = p - lamp
        r = np.linalg.norm(d, axis=1)
        e = 100.0 * np.maximum(0.0, -(n * d).sum(1) / r) / r ** 2
        return np.where(occ.occluded(p, np.broadcast_to(lamp, p.shape), n, None), 0.0, e)

    mesh = SolverMesh(tri=tri, rho=np.full(len(tri), 0.5), material=np.zeros(len(tri), int),
                      flipped=np.zeros(len(tri), bool), target_length=0.0)
    sol = solve_indirect(mesh, direct, occ, error_target=0.2, seed=0)
    rng = np.random.default_rng(3)
    k = 4 * ALIGN + 17              # over MIN_POINTS, not a multiple of the chunk size
    x = np.column_stack([rng.uniform(0.05, 1.95, (k, 2)), np.zeros(k)])
    n = np.tile([0.0, 0.0, 1.0], (k, 1))
    client.wait_for_workers(2, timeout=180)  # a worker restarted by an earlier test, under load
    split = SplitGather(client, sol)
    assert np.array_equal(split(sol, x, n, n_rays=4), gather(sol, x, n, n_rays=4))
    assert split.stats["workers"] == 2 and split.stats["chunks"] >= 2
    assert split.stats["points"] == k


def test_cli_glob_exit_status_counts_failures(client, tmp_path):
    (tmp_path / "a.usda").write_text(ROOM)
    (tmp_path / "b.usda").write_text("#usda 1.0\nthis is not usd\n")
    res = CliRunner().invoke(cli, ["batch", str(tmp_path / "*.usda"), "-o", str(tmp_path / "o"),
                                   "--scheduler", client.scheduler.address, "--quality",
                                   "draft", "--texel-size",
                                   "0.25", "--bounces", "0"])
    assert res.exit_code == 1, res.output
    lines = res.output.splitlines()
    assert any(line.startswith("a ") and " ok " in line for line in lines)
    assert any(line.startswith("b ") and " failed " in line for line in lines)
    assert "2 jobs: 1 solved, 0 skipped (up to date), 1 failed" in res.output
    rec = json.loads((tmp_path / "o" / "batch.json").read_text())
    assert [j["status"] for j in rec["jobs"]] == ["ok", "failed"]
    bad = CliRunner().invoke(cli, ["batch", str(tmp_path / "none-*.usda"), "-o",
                                   str(tmp_path / "o")])
    assert bad.exit_code == 2 and "no stage matches the pattern" in bad.output
