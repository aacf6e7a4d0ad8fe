"""The memory plan (radiosity.memory, usdgonio solve --memory-limit): phases that would exceed
the limit degrade and say so, or end in one line (exit 2); ray batches stay bounded; the
progress of a solve reaches a log that is not a terminal; no warning leaks."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from radiosity import memory
from radiosity.hr.links import LinkSet, link_visibility

ROOT = Path(__file__).resolve().parents[1]

ISO_IES = """IESNA:LM-63-2002
[TEST] isotropic
TILT=NONE
1 -1 1 3 1 1 2 0 0 0
1 1 100
0 90 180
0
1000 1000 1000
"""


def write_stage(path: Path, n: int = 8) -> Path:
    """A 4 x 4 m floor with a wavy 2 x 2 m canopy of ``2 n^2`` triangles over it (so the solver
    mesh, its links and the lightmaps have something to cost), an isotropic 1000 cd lamp between
    them. Z-up, metres."""
    import usdgonio  # noqa: F401  (plugin registration first)
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    from usdgonio.usd import EditSession, add_light

    ies = path.with_name("iso.ies")
    ies.write_text(ISO_IES)
    stage = Usd.Stage.Open(Sdf.Layer.CreateNew(str(path)))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())

    def mesh(name, size, k, z, wave):
        s = np.linspace(-size / 2, size / 2, k + 1)
        a, b = np.meshgrid(s, s, indexing="ij")
        h = z + wave * np.sin(3 * a) * np.cos(3 * b)
        pts = np.column_stack([a.ravel(), b.ravel(), h.ravel()])
        idx = np.arange((k + 1) ** 2).reshape(k + 1, k + 1)
        quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1)
        m = UsdGeom.Mesh.Define(stage, f"/World/{name}")
        m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
        m.CreateFaceVertexCountsAttr(Vt.IntArray([4] * (k * k)))
        m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads.reshape(-1).astype(np.int32)))
        m.CreateSubdivisionSchemeAttr("none")
        m.CreateDoubleSidedAttr(True)
        m.CreateDisplayColorPrimvar().Set([Gf.Vec3f(0.6, 0.6, 0.6)])
        m.CreateExtentAttr([Gf.Vec3f(*pts.min(0).tolist()), Gf.Vec3f(*pts.max(0).tolist())])

    mesh("Floor", 4.0, 4, 0.0, 0.0)
    mesh("Canopy", 2.0, n, 1.6, 0.1)
    stage.GetRootLayer().Save()
    with EditSession(path, in_place=True) as session:
        add_light(session, ies, prim_path="/World/Lights/L", position=(0.0, 0.0, 1.0),
                  aim=(0.0, 0.0, 0.0))
    return path


_RUNNER = textwrap.dedent("""
    import resource, sys
    limit = int(sys.argv[1])
    if limit > 0:
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    from usdgonio.cli import main
    main(sys.argv[2:])
""")


def solve_capped(tmp_path: Path, stage: Path, as_limit: int, *args: str):
    """``usdgonio solve`` in a subprocess under ``RLIMIT_AS = as_limit`` bytes (0: none);
    returns (completed process, report dict or None)."""
    report = tmp_path / "report.json"
    cmd = [sys.executable, "-c", _RUNNER, str(as_limit), "solve", str(stage), "-o",
           str(tmp_path / "out" / "baked.usda"), "--report", str(report), "--quality", "draft",
           "--max-texels", "4096", "--error-target", "0.5", *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin",
                               "HOME": str(tmp_path)})
    return proc, (json.loads(report.read_text()) if report.is_file() else None)


@pytest.fixture(scope="module")
def stage(tmp_path_factory) -> Path:
    """The canopy stage, solved once without a limit first: a machine's first solve compiles
    the gather kernels into their on-disk cache (~0.16 GB of LLVM's memory, which the plan
    keeps room for when the cache is cold: the tight limit below would then have no room left
    for links)."""
    path = write_stage(tmp_path_factory.mktemp("mem") / "canopy.usda")
    proc, _ = solve_capped(tmp_path_factory.mktemp("warm"), path, 0)
    assert proc.returncode == 0, proc.stderr
    return path


def test_small_memory_limit_degrades_and_finishes(stage, tmp_path):
    """Under ``--memory-limit`` just above the interpreter's own footprint (~0.35 GB resident
    when the indirect phase is planned -- numba and the compiled ray preparation are loaded
    before the bake -- ~0.1 GB more once pymeshlab and the compiled gather kernels are loaded)
    the solve finishes: the solver mesh is made coarser, the summary says so
    and why, the process stays within the limit (peak RSS), and the values stay finite and
    non-negative."""
    limit_gb = 0.5
    proc, rep = solve_capped(tmp_path, stage, 6 << 30, "--memory-limit", str(limit_gb))
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    mem = rep["memory"]
    assert mem["limit_gb"] == pytest.approx(limit_gb) and mem["source"] == f"--memory-limit {limit_gb:g}"
    phases = {d.split(":")[0] for d in mem["degraded"]}
    assert "indirect" in phases, mem
    assert all("memory limit" in d for d in mem["degraded"])
    # the degradations are the run's warnings too (one line each on stderr)
    for d in mem["degraded"]:
        assert d in rep["messages"]
        assert f"usdgonio: warning: {stage}: {d}" in proc.stderr
        assert d in proc.stdout                        # the summary's "degraded" rows
    assert f"({mem['source']})" in proc.stdout         # and its "memory limit" row
    assert rep["peak_memory_mb"] <= limit_gb * 1e9 / 2**20
    tex = rep["illuminance_lux"]["texels"]
    assert tex["n"] > 0 and 0.0 <= tex["min"] <= tex["mean"] and np.isfinite(tex["max"])
    assert rep["indirect"]["links"] > 0
    assert any(d.startswith("indirect: solver mesh of ") for d in mem["degraded"]), mem


_CODE_STATE = textwrap.dedent("""
    from radiosity import memory
    from radiosity.hr import gather_kernels
    from usdgonio.solve import indirect_code_bytes
    before = memory.jit_state(gather_kernels), indirect_code_bytes()
    import pymeshlab  # noqa: F401
    print(before[0], before[1][0], indirect_code_bytes()[0])
""")


def test_plan_keeps_room_for_the_code_the_indirect_phase_loads(stage, tmp_path):
    """What the indirect phase's libraries will add is planned from their state: with an empty
    numba cache (``NUMBA_CACHE_DIR``) the kernels' compile, with the cache the solve above
    filled only loading them; pymeshlab only while it is not imported."""
    from usdgonio import solve as s

    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    seen = {}
    for name, extra in (("cold", {"NUMBA_CACHE_DIR": str(tmp_path / "nb")}), ("warm", {})):
        out = subprocess.run([sys.executable, "-c", _CODE_STATE], capture_output=True, text=True,
                             timeout=120, env={**env, **extra})
        assert out.returncode == 0, out.stderr
        state, need, after = out.stdout.split()
        seen[name] = state, float(need), float(after)
    assert seen["cold"] == ("cold", s.PYMESHLAB_BYTES + s.GATHER_COMPILE_BYTES,
                            s.GATHER_COMPILE_BYTES)
    assert seen["warm"] == ("cached", s.PYMESHLAB_BYTES + s.GATHER_KERNELS_BYTES,
                            s.GATHER_KERNELS_BYTES)


def test_address_space_limit_degrades_or_says_why(stage, tmp_path):
    """Under an address-space limit (``RLIMIT_AS``, what ``prlimit --as`` sets) and no
    ``--memory-limit``, the plan sizes every phase from the address space left: the solve
    finishes, with what was degraded in the summary, or ends in one line (exit 2) -- never a
    traceback or a kill."""
    proc, rep = solve_capped(tmp_path, stage, int(1.9 * (1 << 30)))
    assert "Traceback" not in proc.stderr, proc.stderr
    if proc.returncode == 0:
        assert rep["memory"]["degraded"], rep["memory"]
        assert rep["illuminance_lux"]["texels"]["min"] >= 0.0
    else:
        assert proc.returncode == 2, proc.stderr
        lines = [ln for ln in proc.stderr.splitlines()
                 if not ln.startswith(("usdgonio: warning", "usdgonio: progress"))]
        assert len(lines) == 1 and lines[0].startswith("usdgonio: error: "), proc.stderr
        assert "memory" in lines[0]


def test_memory_limit_below_need_is_one_line(stage, tmp_path):
    """A limit no degradation fits ends in one line naming the phase, the need and the limit."""
    proc, rep = solve_capped(tmp_path, stage, 6 << 30, "--memory-limit", "0.15")
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines()
             if ln.strip() and not ln.startswith("usdgonio: progress: ")]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("usdgonio: error: ")
    assert "needs about" in lines[0] and "over the memory limit of 0.15 GB" in lines[0]
    assert lines[0].split("usdgonio: error: ")[1].split(":")[0] in ("lights", "occluders", "bake",
                                                                    "indirect")
    assert rep is None


# ---------------------------------------------------------------------------- unit level
def test_plan_require_fit_and_degrade():
    plan = memory.MemoryPlan(memory.resident_bytes() + 100e6, "test")
    assert 0 < plan.headroom() <= 100e6
    assert plan.fit(10 ** 9, 1000) <= 100_000
    assert plan.fit(10, 1000) == 10
    plan.require("x", 1e6, "a small thing")
    with pytest.raises(memory.MemoryBudgetError) as err:
        plan.require("indirect", 5e9, "many links", "try less")
    text = str(err.value)
    assert text.startswith("indirect: needs about ") and "(many links)" in text
    assert "over the memory limit of" in text and text.endswith("; try less")
    assert "\n" not in text
    plan.degrade("bake", "fewer texels")
    plan.degrade("bake", "fewer texels")
    assert plan.as_report()["degraded"] == ["bake: fewer texels"]
    with pytest.raises(ValueError):
        memory.MemoryPlan.default(-1.0)
    assert memory.MemoryPlan.default(2.5).limit == 2.5e9


def test_occluders_are_planned_before_they_are_built():
    """The ray caster's scene is required of the plan before it is allocated, and the texel
    budget is sized from what is left once it is promised (plan first, then allocate)."""
    from radiosity.geometry import MeshData
    from usdgonio.solve import SolveOptions, _texel_cap, plan_occluders

    tri = np.arange(3 * 50_000).reshape(-1, 3)
    scene = [MeshData("m", np.random.default_rng(0).random((len(tri) * 3, 3)), tri)]
    need = len(tri) * memory.BYTES_PER_OCCLUDER_TRIANGLE
    opts = SolveOptions(max_texels=10 ** 9)
    with memory.using(memory.MemoryPlan(memory.resident_bytes() + 0.5 * need, "test")):
        with pytest.raises(memory.MemoryBudgetError) as err:
            plan_occluders(scene)
        assert str(err.value).startswith("occluders: needs about ")
        assert "50000 triangles" in str(err.value)
    with memory.using(memory.MemoryPlan(memory.resident_bytes() + 4 * need, "test")):
        assert plan_occluders(scene) == need
        free, _ = _texel_cap(opts)
        promised, _ = _texel_cap(opts, reserved=need)
    assert promised < free
    # the occluders' bytes came off the headroom before the texels' share of it
    from radiosity.atlas import BYTES_PER_TEXEL
    from usdgonio.solve import BAKE_SHARE

    assert (free - promised) * BYTES_PER_TEXEL == pytest.approx(BAKE_SHARE * need, rel=0.05)


def _lobe_table():
    from radiosity.gonio.analytic import DISTRIBUTIONS, sample_table

    lobe = DISTRIBUTIONS["lobe12"]
    return lobe, sample_table(lobe, np.arange(0.0, 180.1, 5.0), np.arange(0.0, 360.0, 15.0))


def test_tabulated_grid_is_planned_before_it_is_allocated():
    """A luminaire's tabulated grid (up to 2^21 values) is required of the plan before it is
    sampled, and its refinement is bounded by what the plan's headroom holds (a degradation
    the summary lists); without a plan it refines as far as its tolerance asks."""
    from radiosity.gonio.tabulated import BYTES_PER_GRID_VALUE, TabulatedModel

    lobe, table = _lobe_table()

    def tabulate():
        return TabulatedModel(table, source=lobe, tolerance=1e-6, keep_flux=False,
                              error_samples=0)

    free = tabulate()
    first = 361 * 361 * BYTES_PER_GRID_VALUE  # the 0.5 x 1 deg grid it starts from
    assert free.grid.candela.size > 2 * 361 * 361
    # no room at all (a limit below what is resident: a room of half the grid read resident
    # memory that the allocator could hand back before the grid was asked for)
    with memory.using(memory.MemoryPlan(memory.resident_bytes() - 64e6, "test")):
        with pytest.raises(memory.MemoryBudgetError) as err:
            tabulate()
    text = str(err.value)
    assert text.startswith("lights: needs about ") and "tabulating" in text and "\n" not in text
    room = first + 6e6
    with memory.using(memory.MemoryPlan(memory.resident_bytes() + room, "test")) as plan:
        cut = tabulate()
    assert 361 * 361 <= cut.grid.candela.size <= room / BYTES_PER_GRID_VALUE
    assert cut.grid.candela.size < free.grid.candela.size
    assert any(d.startswith("lights: tabulating") and "memory limit" in d
               for d in plan.degraded), plan.degraded


class _CountingOccluders:
    """Real occluders that record the largest batch asked of them."""

    def __init__(self, occ):
        self.occ = occ
        self.largest = 0
        self.total = 0

    def occluded(self, origins, targets, on, tn):
        self.largest = max(self.largest, len(origins))
        self.total += len(origins)
        return self.occ.occluded(origins, targets, on, tn)


def test_link_visibility_batches_are_bounded_and_do_not_change_it():
    """However many links, one batch never holds more rays than the plan's ray batch (the
    Teapot's blocked-link re-test was 15.7 M rays in one batch), and the visibility is the same
    to the bit as in one batch: the random strata do not depend on the batching."""
    from radiosity.hr.cluster import ClusterTree
    from radiosity.hr.elements import Elements
    from radiosity.visibility import Occluders

    # a floor strip of 32 triangles facing a ceiling strip, a plate half-way between them
    k = 32
    x = np.arange(k, dtype=float)
    floor = np.stack([np.c_[x, 0 * x, 0 * x], np.c_[x + 1, 0 * x, 0 * x],
                      np.c_[x, 0 * x + 1, 0 * x]], 1)
    ceil = floor[:, ::-1] + [0.0, 0.0, 2.0]
    tri = np.concatenate([floor, ceil])
    elem = Elements(tri, np.full(2 * k, 0.5))
    tree = ClusterTree(tri, elem.normal[: 2 * k], elem.area[: 2 * k])
    plate = np.array([[8.0, -1, 1], [20, -1, 1], [8, 3, 1], [20, 3, 1]])
    occ = Occluders(np.concatenate([tri.reshape(-1, 3), plate]),
                    np.concatenate([np.arange(6 * k).reshape(-1, 3),
                                    6 * k + np.array([[0, 1, 2], [1, 3, 2]])]))
    recv = np.repeat(np.arange(k), k)
    send = np.tile(np.arange(k, 2 * k), k)
    whole = link_visibility(elem, tree, recv, send, occ, 64, np.random.default_rng(5))
    counting = _CountingOccluders(occ)
    plan = memory.MemoryPlan(memory.resident_bytes() + 4 * memory.MIN_RAY_BATCH
                             * memory.BYTES_PER_RAY / memory.RAY_SHARE, "test")
    with memory.using(plan):
        batch = memory.ray_batch()
        cut = link_visibility(elem, tree, recv, send, counting, 64, np.random.default_rng(5))
    assert memory.MIN_RAY_BATCH <= batch < memory.RAY_BATCH
    assert counting.total == len(recv) * 64 > batch
    assert counting.largest <= batch
    assert np.array_equal(cut, whole)
    assert whole.min() == 0.0 and whole.max() == 1.0         # the plate shadows some links
    assert 0 < np.count_nonzero((whole > 0) & (whole < 1))  # and some only in part
    assert [d for d in plan.degraded if d.startswith("rays: ")]
    assert memory.ray_batch() == memory.RAY_BATCH  # no plan in force: the full batch


def test_a_small_ray_batch_cut_is_not_a_degradation():
    """A batch cut a little (the Teapot's 1 010 041 of 1 048 576 rays under an address-space cap)
    gives the same rays and results, so the summary does not list it; a cut to half or less
    is listed, once, with the limit that binds."""
    per_ray = memory.BYTES_PER_RAY / memory.RAY_SHARE
    plan = memory.MemoryPlan(memory.resident_bytes() + 0.96 * memory.RAY_BATCH * per_ray, "test")
    with memory.using(plan):
        batch = memory.ray_batch()
    assert memory.RAY_BATCH_REPORTED < batch < memory.RAY_BATCH
    assert plan.degraded == []
    plan = memory.MemoryPlan(memory.resident_bytes() + 0.3 * memory.RAY_BATCH * per_ray, "test")
    with memory.using(plan):
        first, again = memory.ray_batch(), memory.ray_batch()
    assert first == again <= memory.RAY_BATCH_REPORTED
    assert len(plan.degraded) == 1 and plan.degraded[0].startswith("rays: ")


def test_linkset_append_is_amortised_and_exact():
    """Many small appends give the arrays and transport weights a single concatenation would,
    the attributes stay writable views, and ``keep`` filters rows of both."""
    rng = np.random.default_rng(2)
    links = LinkSet(5)
    ref = {name: [] for name in LinkSet._names}
    blocks = []
    for i in range(300):
        m = int(rng.integers(0, 7))
        vals = (rng.integers(0, 99, m), rng.integers(-9, 99, m), rng.random(m), rng.random(m),
                rng.random(m), rng.random(m), np.full(m, 4))
        tw = sp.random(m, 5, density=0.4, random_state=i, format="csr")
        links.append(*vals, tw=tw if i % 3 else None)
        for name, v in zip(LinkSet._names, vals):
            ref[name].append(v)
        blocks.append(tw if i % 3 else sp.csr_matrix((m, 5)))
    for name in LinkSet._names:
        assert np.array_equal(getattr(links, name), np.concatenate(ref[name]))
    full = sp.vstack(blocks, format="csr")
    assert (links.tw != full).nnz == 0 and links.tw.shape == full.shape
    links.vis[:3] = -1.0
    assert np.all(links.vis[:3] == -1.0)
    mask = rng.random(len(links)) < 0.5
    links.keep(mask)
    assert np.array_equal(links.F, np.concatenate(ref["F"])[mask])
    assert (links.tw != full[np.flatnonzero(mask)]).nnz == 0
    assert len(links) == int(mask.sum())


def test_progress_lines_off_a_terminal():
    """Off a terminal (a log), a line with the phase, the fraction and the elapsed time comes
    every interval even while the phase makes no call; ``-q`` (disabled) prints nothing."""
    import time

    import usdgonio.cli  # noqa: F401  (cli_solve is imported through it)
    from usdgonio.cli_solve import PhaseProgress

    buf = io.StringIO()
    bar = PhaseProgress(buf, enabled=True, tty=False, interval=0.2)
    bar("indirect", 1, 4)
    bar.note("round 2: 100 elements")
    time.sleep(0.75)
    bar.close()
    lines = [ln for ln in buf.getvalue().splitlines() if ln]
    assert 2 <= len(lines) <= 5, lines
    assert lines[-1].startswith("usdgonio: progress: indirect 25 % (1/4), ")
    assert lines[-1].endswith(": round 2: 100 elements") and "total" in lines[-1]
    quiet = io.StringIO()
    off = PhaseProgress(quiet, enabled=False, tty=False, interval=0.01)
    off("read", 0, 1)
    time.sleep(0.05)
    off.close()
    assert quiet.getvalue() == ""


def test_gather_bisection_ratio_without_warning():
    """The bisection's miss ratio where both samples are dark: 0 without a miss, inf with one,
    and no 0/0 warning (issue 9: it leaked to the terminal)."""
    import warnings

    from radiosity.hr.texel_lattice import unresolved_midpoints

    class _Index:
        def find(self, r, c, g):
            return np.full(len(r), -1, np.int64)

    xyz = np.array([[0.0, 0, 0], [4.0, 0, 0], [8.0, 0, 0]])
    E = np.zeros(3)
    g = np.zeros((3, 2))
    sid = np.array([0, 1, 2])
    b = np.array([[1], [2], [1]])
    ok = np.ones((3, 1), bool)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t, r = unresolved_midpoints(xyz, np.zeros(3, int), np.array([0, 4, 8]), np.zeros(3, int),
                                     _Index(), sid, E, g, b, ok, None, 0.01, 0.0, np.zeros(3))
    assert len(t) == 0


def test_shepard_weights_trace_in_ray_batches_with_the_same_result():
    """The texel gather's Shepard weights trace every texel's sample pairs: under a plan they go
    in blocks of at most one ray batch (all of the Teapot's 800 k texels at once held the
    solve's peak), and the weights and cuts are the same to the bit as in one block."""
    from radiosity.hr.texel_interp import shepard_weights

    class Vis:
        largest = calls = 0

        def trace(self, a, b):
            Vis.largest, Vis.calls = max(Vis.largest, len(a)), Vis.calls + 1
            return (a * 31 + b) % 7 == 0                    # some pairs blocked, deterministic

    rng = np.random.default_rng(2)
    T, k = 30_000, 4
    n = rng.normal(size=(T, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n[: 9 * T // 10] = [0.0, 0.0, 1.0]                      # a tenth tilted away: weight 0
    group = (rng.uniform(size=T) < 0.05).astype(np.int64)   # a twentieth on another chart
    q = np.arange(T)
    s = rng.integers(0, T, (T, k))
    d = rng.uniform(0.1, 3.0, (T, k))
    R = rng.uniform(1.0, 4.0, T)
    whole = shepard_weights(Vis(), n, group, q, s, d, R, 0.5)
    assert Vis.calls == 1 and Vis.largest > 4 * memory.MIN_RAY_BATCH
    Vis.largest = Vis.calls = 0
    plan = memory.MemoryPlan(memory.resident_bytes() + 2 * memory.MIN_RAY_BATCH
                             * memory.BYTES_PER_RAY / memory.RAY_SHARE, "test")
    with memory.using(plan):
        batch = memory.ray_batch()
        cut = shepard_weights(Vis(), n, group, q, s, d, R, 0.5)
    assert batch < memory.RAY_BATCH and Vis.calls > 1 and Vis.largest <= batch
    assert np.array_equal(cut[0], whole[0]) and np.array_equal(cut[1], whole[1])
    assert whole[1].any() and (whole[0] > 0).any()


def test_rasterize_chunks_follow_the_plan_with_the_same_texels():
    """A lightmap's rasterisation enumerates (texel, triangle) pairs in chunks: under a small
    plan the chunks are cut (2 M pairs at once were +550 MB, the Teapot bake's peak) and every
    texel is the same to the bit."""
    from radiosity import texels as tx
    from radiosity.atlas import build_atlas
    from radiosity.geometry import box_mesh

    box = box_mesh("box", [0, 0, 0], [1, 1, 1], 4)
    atlas = build_atlas(box, 0.004)
    calls = []
    whole = tx.rasterize(box, atlas, progress=lambda d, t: calls.append(d))
    n_whole = len(calls)
    plan = memory.MemoryPlan(memory.resident_bytes() + 4 * tx._MIN_CHUNK_PAIRS
                             * tx.BYTES_PER_PAIR, "test")
    calls.clear()
    with memory.using(plan):
        cut = tx.rasterize(box, atlas, progress=lambda d, t: calls.append(d))
    assert len(calls) > 4 * n_whole
    assert [d for d in plan.degraded if d.startswith("texels: rasterisation chunks cut")]
    for f in ("rows", "cols", "triangle", "position", "normal", "coverage", "distance",
              "touch_offsets", "touch_triangles"):
        assert np.array_equal(getattr(cut, f), getattr(whole, f)), f


def test_default_limit_is_half_the_machine_whatever_the_other_processes_hold(monkeypatch):
    """The default limit does not follow the other processes' memory from run to run (it did:
    half of what was available, so a shared machine's solves of one stage differed); only a
    busy machine, with less than the limit available, lowers it (to BUSY_SHARE of that)."""
    monkeypatch.setattr(memory, "memory_total_bytes", lambda: 16e9)
    monkeypatch.setattr(memory, "resident_bytes", lambda: 0.1e9)
    limits = set()
    for free in (15.0e9, 14.1e9, 12.7e9, 10.2e9):
        monkeypatch.setattr(memory, "memory_available_bytes", lambda f=free: f)
        plan = memory.MemoryPlan.default()
        limits.add(plan.limit)
        assert plan.source == "0.5 of the 16 GB memory"
    assert limits == {8e9}
    monkeypatch.setattr(memory, "memory_available_bytes", lambda: 5.9e9)
    plan = memory.MemoryPlan.default()
    assert plan.limit == pytest.approx(memory.BUSY_SHARE * 6e9)
    assert plan.source.startswith("0.8 of the 6 GB available")
