"""The on-disk solver-mesh cache (radiosity.hr.mesh_cache): a hit returns the same root patches
without building them, any change of scene or option misses, a damaged entry is rebuilt."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity.geometry import Scene, box_mesh
from radiosity.hr import build_solver_mesh
from radiosity.hr.mesh_cache import cached_solver_mesh


def _scene(rho: float = 0.5) -> Scene:
    # 6 x 64 x 64 x 2 triangles over a budget of 200 patches: the remesher (pymeshlab) runs
    return Scene([box_mesh("Room", (0, 0, 0), (4, 3, 2.5), n=64, inward=True, reflectance=rho),
                  box_mesh("Box", (1, 1, 0), (1.6, 1.5, 0.7), n=2, reflectance=0.3)])


PARAMS = {"target_patches": 200, "remesh": True, "target_length": None, "iterations": 3,
          "featuredeg": 30.0}


def _same(a, b) -> None:
    assert len(a) == len(b) and a.target_length == b.target_length
    for name in ("tri", "rho", "material", "flipped"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_hit_returns_the_built_mesh_without_building(tmp_path):
    built = build_solver_mesh(_scene(), target_patches=200)
    stats: dict = {}
    first = build_solver_mesh(_scene(), target_patches=200, cache_dir=tmp_path)
    _same(first, built)
    calls = []

    def build(scene, **kw):
        calls.append(kw)
        return build_solver_mesh(scene, **kw)

    again = cached_solver_mesh(_scene(), build, tmp_path, PARAMS, stats)
    _same(again, built)
    assert calls == [] and stats == {"hits": 1}
    assert len(list(tmp_path.glob("mesh-*.npz"))) == 1


@pytest.mark.parametrize("change", ["reflectance", "geometry", "budget"])
def test_changed_scene_or_option_misses(tmp_path, change):
    cached_solver_mesh(_scene(), build_solver_mesh, tmp_path, PARAMS)
    scene, params = _scene(), dict(PARAMS)
    if change == "reflectance":
        scene = _scene(rho=0.6)
    elif change == "geometry":
        scene[1].points = scene[1].points + np.array([0.1, 0.0, 0.0])
    else:
        params["target_patches"] = 300
    stats: dict = {}
    mesh = cached_solver_mesh(scene, build_solver_mesh, tmp_path, params, stats)
    assert stats == {"misses": 1}
    _same(mesh, build_solver_mesh(scene, **params))


@pytest.mark.parametrize("damage", ["garbage", "values"])
def test_damaged_entry_is_rebuilt_not_trusted(tmp_path, damage):
    built = cached_solver_mesh(_scene(), build_solver_mesh, tmp_path, PARAMS)
    (path,) = tmp_path.glob("mesh-*.npz")
    if damage == "garbage":
        path.write_bytes(b"not an npz")
    else:  # a sound file whose vertices were altered after its checksum was taken
        with np.load(path) as f:
            data = {k: f[k] for k in f.files}
        data["tri"] = data["tri"] + 0.25
        with open(path, "wb") as out:
            np.savez(out, **data)
    stats: dict = {}
    mesh = cached_solver_mesh(_scene(), build_solver_mesh, tmp_path, PARAMS, stats)
    assert stats == {"rebuilt": 1, "misses": 1}
    _same(mesh, built)
    stats = {}
    cached_solver_mesh(_scene(), build_solver_mesh, tmp_path, PARAMS, stats)
    assert stats == {"hits": 1}
