"""One of each: quality presets, model registry, stage errors, atomic writes; a cheap CLI import."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------- start-up
def test_cli_import_does_not_load_the_engine():
    """``usdgonio --help`` must not pay for numpy, scipy, OpenUSD's Usd, OIIO or Embree."""
    code = ("import json, sys, usdgonio.cli; "
            "print(json.dumps(sorted({m.split('.')[0] if not m.startswith('pxr.') else m "
            "for m in sys.modules})))")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=True, cwd=ROOT)
    loaded = set(json.loads(out.stdout))
    heavy = {"numpy", "scipy", "matplotlib", "OpenImageIO", "embreex", "pymeshlab", "xatlas",
             "pxr", "pxr.Tf", "pxr.Plug", "pxr.Usd", "pxr.Sdf", "pxr.UsdGeom"}
    assert not heavy & loaded, sorted(heavy & loaded)


@pytest.mark.parametrize("given", [None, ("OPENBLAS_NUM_THREADS", "3"), ("OMP_NUM_THREADS", "2")])
def test_cli_asks_one_blas_thread_unless_the_user_chose(given):
    """The command line sets ``OPENBLAS_NUM_THREADS=1`` before numpy loads (its import loads no
    numpy: above), and leaves a thread count the user set alone."""
    from usdgonio.blas_threads import VARIABLES

    code = ("import os, usdgonio.cli, numpy; "
            "print(os.environ.get('OPENBLAS_NUM_THREADS'), os.environ.get('OMP_NUM_THREADS'))")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for k in VARIABLES:
        env.pop(k, None)
    if given:
        env[given[0]] = given[1]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=True, cwd=ROOT).stdout.split()
    expect = {None: ["1", "None"], "OPENBLAS_NUM_THREADS": ["3", "None"],
              "OMP_NUM_THREADS": ["None", "2"]}[given and given[0]]
    assert out == expect


@pytest.mark.parametrize("first", ["usdgonio", "pxr"])
def test_schema_plugin_is_live_whether_usd_loads_before_or_after(first):
    """``import usdgonio`` does not load OpenUSD (the plugin is registered on the first import
    of ``pxr.Usd``) and the schemas are live either way: OpenUSD loaded after usdgonio, or
    already loaded before it (then the plugin is registered directly); the environment of child
    processes is left alone."""
    code = ("import sys\n"
            + ("from pxr import Usd\n" if first == "pxr" else "")
            + "import usdgonio\n"
            + "assert ('pxr.Usd' in sys.modules) == (sys.argv[1] == 'pxr')\n"
            + "from pxr import Usd\n"
            + "s = Usd.Stage.CreateInMemory()\n"
            + "p = s.DefinePrim('/L', 'SphereLight')\n"
            + "p.ApplyAPI('GonioLightAPI')\n"
            + "assert p.HasAPI('GonioLightAPI') and p.GetAttribute('gonio:file').IsDefined()\n"
            + "assert 'PXR_PLUGINPATH_NAME' not in __import__('os').environ\n"
            + "print('live')\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("PXR_PLUGINPATH_NAME", None)
    out = subprocess.run([sys.executable, "-c", code, first], capture_output=True, text=True,
                         env=env, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.strip() == "live", out.stderr


# ------------------------------------------------------------------------- quality presets
def test_quality_presets_are_one_frozen_object_and_drive_the_cli():
    from click import Choice

    from radiosity.quality import DEFAULT, NAMES, PRESETS, Quality, preset
    from usdgonio.cli_solve import solve_command

    assert NAMES == ("draft", "default", "high") and DEFAULT in PRESETS
    q = preset("draft")
    assert isinstance(q, Quality) and preset(q) is q
    with pytest.raises(dataclasses.FrozenInstanceError):
        q.error_target = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="unknown quality 'best'"):
        preset("best")
    # increasing cost: more texels, more edge samples, tighter target, finer gather lattice
    seq = [PRESETS[n] for n in NAMES]
    for a, b in zip(seq, seq[1:]):
        assert a.target_texels < b.target_texels and a.max_texels < b.max_texels
        assert a.edge_samples_per_side <= b.edge_samples_per_side
        assert a.error_target > b.error_target
        assert a.texel_spacing_fraction > b.texel_spacing_fraction
        assert a.area_target > b.area_target
    option = next(p for p in solve_command.params if p.name == "quality")
    assert isinstance(option.type, Choice) and tuple(option.type.choices) == NAMES
    assert option.default == DEFAULT
    for name in NAMES:
        assert PRESETS[name].describe() in option.help


def test_bake_reads_the_preset(monkeypatch):
    """A preset object passed down is what the bake uses (its texel budget here)."""
    np = pytest.importorskip("numpy")
    from radiosity.bake import bake_direct
    from radiosity.geometry import MeshData
    from radiosity.quality import preset

    quad = MeshData("floor", np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float),
                    np.array([[0, 1, 2], [0, 2, 3]]))
    tiny = dataclasses.replace(preset("draft"), name="tiny", target_texels=100)
    res = bake_direct([quad], [], quality=tiny)
    assert res.quality == "tiny"
    assert res.texel_size == pytest.approx(0.1)  # sqrt(1 m^2 / 100) rounded to 1-2-2.5-5


# --------------------------------------------------------------------------- name registry
def test_model_registry_names_match_the_classes():
    import radiosity.gonio as gonio

    for name in gonio.MODEL_NAMES:
        assert gonio.model_class(name).name == name
    assert gonio.DEFAULT_MODEL in gonio.MODEL_NAMES and gonio.FAST_MODEL in gonio.MODEL_NAMES
    with pytest.raises(ValueError, match="unknown model 'nope'"):
        gonio.model_class("nope")
    with pytest.raises(AttributeError):
        gonio.NoSuchThing  # noqa: B018


def test_one_stage_error_and_one_open_stage(tmp_path):
    import usdgonio.errors
    import usdgonio.stage
    import usdgonio.usd

    assert usdgonio.stage.StageError is usdgonio.usd.StageError is usdgonio.errors.StageError
    assert usdgonio.stage.open_stage is usdgonio.usd.open_stage
    with pytest.raises(usdgonio.usd.StageError, match="no such file"):
        usdgonio.stage.read_scene(tmp_path / "missing.usda")


# ---------------------------------------------------------------------------- atomic files
def test_atomic_path_replaces_on_success_only_and_innermost_first(tmp_path):
    import contextlib

    from radiosity.atomic import atomic_path

    root, data = tmp_path / "root.usda", tmp_path / "data.usda"
    root.write_text("old root")
    with pytest.raises(RuntimeError):
        with atomic_path(root) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".usda"
            tmp.write_text("new root")
            raise RuntimeError("boom")
    assert root.read_text() == "old root" and sorted(tmp_path.iterdir()) == [root]

    order = []
    real_replace = os.replace

    def spy(a, b):
        order.append(Path(b).name)
        real_replace(a, b)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(os, "replace", spy)
        with contextlib.ExitStack() as stack:
            for target in (root, data):  # the root entered first is replaced last
                stack.enter_context(atomic_path(target)).write_text(target.stem)
    assert order == ["data.usda", "root.usda"]
    assert root.read_text() == "root" and data.read_text() == "data"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.usda", "root.usda"]
    mask = os.umask(0)
    os.umask(mask)
    assert data.stat().st_mode & 0o777 == 0o666 & ~mask


def test_atomic_path_unwritable_directory_raises_the_given_error(tmp_path):
    from radiosity.atomic import atomic_path
    from usdgonio.errors import UsdGonioError

    with pytest.raises(UsdGonioError, match="missing/out.exr: cannot write"):
        with atomic_path(tmp_path / "missing" / "out.exr", error=UsdGonioError):
            pass


# --------------------------------------------------------------------------- the HR solver
def test_solver_object_steps_compose_and_visibility_is_passed_in():
    """``solve_indirect`` is a :class:`HierarchicalSolver`: its transport operator's ``rmatvec``
    is the adjoint of ``matvec``, the error estimate's parts add up to the reported estimate,
    and every link visibility goes through the ``visibility`` passed in (no monkeypatching)."""
    np = pytest.importorskip("numpy")
    from radiosity.hr import links as hr_links
    from radiosity.hr import solve_indirect
    from radiosity.hr.error_estimate import ErrorEstimate
    from radiosity.hr.solver import HierarchicalSolver, RoundSolution, SolverSettings
    from radiosity.hr.transport import TransportOperator
    from radiosity.visibility import Occluders

    sys.path.insert(0, str(ROOT / "tests"))
    from test_hr_solver import box, mesh_of, point_light

    tri = box([0, 0, 0], [2, 1.5, 1], 2)
    pts = tri.reshape(-1, 3)
    occ = Occluders(pts, np.arange(len(pts)).reshape(-1, 3))
    direct = point_light([0.6, 0.7, 0.8], 20.0, occ)
    calls = []

    def counting(*args):
        calls.append(args[5])                        # n_rays
        return hr_links.link_visibility(*args)

    solver = HierarchicalSolver(mesh_of(tri, 0.6), direct, occ, SolverSettings(error_target=0.1),
                                seed=3, visibility=counting)
    solver.start()
    assert calls and solver.links is not None and len(solver.links) > 0
    op = solver.assemble()
    assert isinstance(op, TransportOperator) and op.shape == (len(op.leaves),) * 2
    rng = np.random.default_rng(0)
    x, u = rng.random(op.shape[0]), rng.random(op.shape[0])
    assert u @ op.matvec(x) == pytest.approx(op.rmatvec(u) @ x, rel=1e-12)
    sol = solver.solve(op)
    assert isinstance(sol, RoundSolution)
    b = op.rho * solver.direct.Ed[op.leaves]
    np.testing.assert_allclose(sol.resid, b - (sol.x - op.rho * op.matvec(sol.x)), atol=1e-12)
    errors = solver.estimate_errors(op, sol)
    assert isinstance(errors, ErrorEstimate) and errors.norm > 0
    assert errors.total == pytest.approx(errors.link.sum() + errors.direct.sum()
                                         + errors.residual, rel=1e-12)
    shares = errors.shares()
    assert shares["links"] + shares["direct"] + shares["residual"] == pytest.approx(
        errors.relative, rel=1e-12)
    assert sum(shares[f"links_{k}"] for k in errors.link_parts) == pytest.approx(
        shares["links"], rel=1e-12)
    n_links = len(solver.links)
    assert solver.refine(op, sol, errors) is None          # 0.1 is not met by the root links
    assert len(solver.links) != n_links and solver.x_start is not None

    calls.clear()
    a = solve_indirect(mesh_of(tri, 0.6), direct, occ, error_target=0.1, seed=3,
                       visibility=counting)
    b_ = solve_indirect(mesh_of(tri, 0.6), direct, occ, error_target=0.1, seed=3)
    assert calls and a.stats.converged
    np.testing.assert_array_equal(a.H_leaf, b_.H_leaf)     # the default is link_visibility
    p = a.stats.error_parts
    assert p["links"] + p["direct"] + p["residual"] == pytest.approx(a.error_estimate, rel=1e-12)
    assert "link_visibility =" not in (ROOT / "bench" / "scaling" / "run.py").read_text()


# ------------------------------------------------------------------------- one of each
def _modules(*packages):
    """{module name: parsed AST} of every .py file under ``packages`` (repository paths)."""
    import ast

    out = {}
    for pkg in packages:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = (f, ast.parse(f.read_text()))
    return out


def _imports(name, path, nodes, known):
    """The modules of ``known`` that the import statements among ``nodes`` name."""
    import ast

    base = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    deps = set()
    for n in nodes:
        if isinstance(n, ast.Import):
            deps.update(a.name for a in n.names)
        elif isinstance(n, ast.ImportFrom):
            pkg = ".".join((base[:len(base) - n.level + 1] if n.level else [])
                           + ([n.module] if n.module else []))
            subs = {f"{pkg}.{a.name}" for a in n.names} & set(known)
            deps |= subs | ({pkg} if len(subs) < len(n.names) else set())
    return deps & set(known) - {name}


def test_no_class_is_defined_twice_in_the_packages():
    """Same name, same thing: one ``StageError``, one ``MeshBake``, one ``SampleSet``..."""
    import ast
    import collections

    where = collections.defaultdict(list)
    for name, (_, tree) in _modules("radiosity", "usdgonio").items():
        for n in tree.body:
            if isinstance(n, ast.ClassDef):
                where[n.name].append(name)
    assert {k: v for k, v in where.items() if len(v) > 1} == {}


def test_no_import_circles():
    """No module-level import cycle in the packages; no module but the entry point (lazy
    imports too) imports ``usdgonio.cli``, so the command modules share helpers through
    ``cli_common``; ``bench/solve``'s modules never import its ``run``."""
    import ast

    mods = _modules("radiosity", "usdgonio")
    graph = {m: _imports(m, f, t.body, mods) for m, (f, t) in mods.items()}
    state: dict = {}

    def visit(m, path):
        state[m] = "open"
        for d in sorted(graph[m]):
            assert state.get(d) != "open", " -> ".join(path + [m, d])
            if d not in state:
                visit(d, path + [m])
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    for m, (f, t) in mods.items():
        if m != "usdgonio.__main__":  # the entry point
            assert "usdgonio.cli" not in _imports(m, f, ast.walk(t), mods), m
    bench = _modules("bench/solve")
    for m, (f, t) in bench.items():
        names = {a.name for n in ast.walk(t) if isinstance(n, (ast.Import, ast.ImportFrom))
                 for a in n.names} | {n.module for n in ast.walk(t)
                                      if isinstance(n, ast.ImportFrom) and n.module}
        assert m.endswith(".run") or "run" not in names, m


def test_files_are_moved_into_place_only_by_the_atomic_module():
    """``os.replace`` / ``os.rename`` appear in the packages only in :mod:`radiosity.atomic`
    (and the batch's swap of a whole job directory, which it is not made for)."""
    import ast

    found = set()
    for name, (_, tree) in _modules("radiosity", "usdgonio", "bench/scaling").items():
        for n in ast.walk(tree):
            if (isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
                    and n.func.attr in ("replace", "rename") and isinstance(n.func.value, ast.Name)
                    and n.func.value.id == "os"):
                found.add(name)
    assert found == {"radiosity.atomic", "usdgonio.batch"}
