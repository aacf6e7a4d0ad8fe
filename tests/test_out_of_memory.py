"""Running out of memory anywhere in a command ends in the project's one line
(``usdgonio: error: ... out of memory ...``, exit 2), never a traceback: a ``MemoryError`` or a
C++ ``std::bad_alloc`` injected into the dome quadrature (bake and radiosity solver), into the
preview after a solve, and a real allocation failure under a small ``RLIMIT_AS``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from radiosity.dome import DomeLuminaire
from usdgonio.cli import cli

ROOT = Path(__file__).resolve().parents[1]


def _stage(path: Path) -> Path:
    """A 2 x 2 m floor and a wall under a uniform DomeLight."""
    from pxr import Gf, Usd, UsdGeom, UsdLux, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    mesh = UsdGeom.Mesh.Define(stage, "/World/Floor")
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in
                                         [(0, 0, 0), (2, 0, 0), (2, 2, 0), (0, 2, 0),
                                          (0, 2, 1), (2, 2, 1)]]))
    mesh.CreateFaceVertexCountsAttr([4, 4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3, 3, 2, 5, 4])
    mesh.CreateSubdivisionSchemeAttr("none")
    UsdLux.DomeLight.Define(stage, "/World/Sky").CreateIntensityAttr(1000.0)
    stage.GetRootLayer().Save()
    return path


def _one_line(result, fd_err: str) -> str:
    stderr = result.stderr + fd_err
    assert isinstance(result.exception, SystemExit) and result.exit_code == 2, \
        (result.exception, stderr)
    assert "Traceback" not in stderr and "Traceback" not in result.output
    lines = [ln for ln in stderr.splitlines()
             if ln.strip() and not ln.startswith(("usdgonio: progress", "usdgonio: warning"))]
    assert len(lines) == 1 and lines[0].startswith("usdgonio: error: "), stderr
    assert "out of memory" in lines[0], lines[0]
    return lines[0]


def _solve(tmp_path, *extra):
    return CliRunner().invoke(cli, ["solve", str(_stage(tmp_path / "s.usda")), "-o",
                                    str(tmp_path / "out" / "s.usda"), "--quality", "draft",
                                    "--max-texels", "4096", *extra])


@pytest.mark.parametrize("error", [MemoryError(), RuntimeError("std::bad_alloc")],
                         ids=["MemoryError", "bad_alloc"])
@pytest.mark.parametrize("at_call", [1, 3], ids=["bake", "solver"])
def test_allocation_failure_in_a_solve_is_one_line(tmp_path, capfd, monkeypatch, error, at_call):
    calls = [0]
    real = DomeLuminaire._estimate

    def failing(self, *a, **k):
        calls[0] += 1
        if calls[0] >= at_call:
            raise error
        return real(self, *a, **k)

    monkeypatch.setattr(DomeLuminaire, "_estimate", failing)
    result = _solve(tmp_path)
    line = _one_line(result, capfd.readouterr().err)
    assert calls[0] >= at_call
    if at_call == 1:
        assert "bake" in line or "direct" in line, line   # the phase is named


def test_allocation_failure_after_a_solve_is_one_line(tmp_path, capfd, monkeypatch):
    assert _solve(tmp_path, "--bounces", "0").exit_code == 0
    capfd.readouterr()
    import usdgonio.preview

    def failing(*a, **k):
        raise MemoryError("cannot allocate the image")

    monkeypatch.setattr(usdgonio.preview, "render_preview", failing)
    result = CliRunner().invoke(cli, ["preview", str(tmp_path / "out" / "s.usda"), "-o",
                                      str(tmp_path / "view.png")])
    assert "cannot allocate the image" in _one_line(result, capfd.readouterr().err)


_RUNNER = """
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (int(sys.argv[1]), int(sys.argv[1])))
from usdgonio.cli import main
sys.argv = ["usdgonio"] + sys.argv[2:]
main()
"""


@pytest.mark.parametrize("gib", [1.2, 2.2])
def test_real_allocation_failure_under_rlimit_as_is_one_line(tmp_path, gib):
    """Under 2.2 GiB of address space a high-quality solve of the little stage (4 M texels
    wanted), with the memory plan told there is plenty (so it does not degrade first), fails a
    real numpy allocation: one line. Under 1.2 GiB the native libraries (USD, Embree,
    OpenBLAS) would segfault before any Python error could be raised: the solve refuses to
    start, in one line."""
    stage = _stage(tmp_path / "s.usda")
    cmd = [sys.executable, "-c", _RUNNER, str(int(gib * (1 << 30))), "solve", str(stage), "-o",
           str(tmp_path / "out" / "s.usda"), "--quality", "high", "--memory-limit", "64"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin",
                               "HOME": str(tmp_path)})
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert proc.returncode == 2, proc.stderr[-3000:]
    lines = [ln for ln in proc.stderr.splitlines()
             if ln.strip() and not ln.startswith(("usdgonio: progress", "usdgonio: warning"))]
    assert len(lines) == 1 and lines[0].startswith("usdgonio: error: "), proc.stderr[-3000:]
    assert "out of memory" in lines[0]
    assert ("native libraries" in lines[0]) == (gib < 2.0), lines[0]
