"""The on-disk cache of tabulated luminaire models: hit, miss on changed content, corrupt entries."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from radiosity.gonio import AngularTable, TabulatedModel, build_model
from radiosity.gonio.cache import cache_key, cached_tabulation, default_cache_dir
from radiosity.gonio.tabulated import fibonacci_sphere

ROOT = Path(__file__).resolve().parents[1]


def small_table(peak: float = 1000.0) -> AngularTable:
    """A coarse rotationally symmetric table (fast to model and to tabulate): 19 polar angles,
    the same in 5 planes over the full circle."""
    polar = np.linspace(0.0, 180.0, 19)
    plane = np.linspace(0.0, 360.0, 5)
    cd = peak * np.maximum(np.cos(np.radians(polar)), 0.0) ** 2 + 5.0 + 20.0 * np.sin(
        np.radians(polar)) ** 4
    return AngularTable(polar, plane, np.tile(cd, (len(plane), 1)), periodic=True)


def fresh(table: AngularTable, name: str = "kernel") -> TabulatedModel:
    """What the solver used before the cache: the model built and tabulated in memory."""
    return TabulatedModel(table, source=build_model(name, table), error_samples=0)


def test_hit_returns_the_same_model_without_building(tmp_path, monkeypatch):
    table = small_table()
    stats: dict = {}
    first = cached_tabulation(table, "kernel", directory=tmp_path, stats=stats)
    assert stats == {"misses": 1} and len(list(tmp_path.glob("*.npz"))) == 1
    from radiosity.gonio import model_class

    def no_build(*args, **kwargs):
        raise AssertionError("a cache hit built the model")

    monkeypatch.setattr(model_class("kernel"), "__init__", no_build)
    second = cached_tabulation(table, "kernel", directory=tmp_path, stats=stats)
    monkeypatch.undo()
    assert stats == {"misses": 1, "hits": 1}
    ref = fresh(table)
    np.testing.assert_array_equal(second.grid.candela, ref.grid.candela)
    np.testing.assert_array_equal(first.grid.candela, ref.grid.candela)
    d = fibonacci_sphere(2000)
    np.testing.assert_array_equal(second(d), ref(d))
    assert second.flux() == pytest.approx(ref.flux(), rel=1e-15)


def test_a_hit_is_planned_before_it_is_read(tmp_path):
    # the entry's grid (up to 16 MB) is required of the memory plan in force before it is read
    from radiosity import memory

    table = small_table()
    cached_tabulation(table, "kernel", directory=tmp_path)
    size = next(tmp_path.glob("*.npz")).stat().st_size
    with memory.using(memory.MemoryPlan(memory.resident_bytes() + size / 2, "test")):
        with pytest.raises(memory.MemoryBudgetError) as err:
            cached_tabulation(table, "kernel", directory=tmp_path)
    assert str(err.value).startswith("lights: needs about ") and ".npz" in str(err.value)
    with memory.using(memory.MemoryPlan(memory.resident_bytes() + 50e6, "test")):
        stats: dict = {}
        cached_tabulation(table, "kernel", directory=tmp_path, stats=stats)
    assert stats == {"hits": 1}


def test_changed_content_model_or_parameters_miss(tmp_path):
    table = small_table()
    stats: dict = {}
    cached_tabulation(table, "kernel", directory=tmp_path, stats=stats)
    brighter = small_table(peak=1001.0)
    got = cached_tabulation(brighter, "kernel", directory=tmp_path, stats=stats)
    np.testing.assert_array_equal(got.grid.candela, fresh(brighter).grid.candela)
    cached_tabulation(table, "kernel-paper", directory=tmp_path, stats=stats)
    assert stats == {"misses": 3} and len(list(tmp_path.glob("*.npz"))) == 3
    keys = {cache_key(table, "kernel"), cache_key(brighter, "kernel"),
            cache_key(table, "kernel-paper"), cache_key(table, "kernel", {"bandwidth": 2.0})}
    assert len(keys) == 4


def test_model_version_is_part_of_the_key(monkeypatch):
    from radiosity.gonio import model_class

    table = small_table()
    before = cache_key(table, "kernel")
    monkeypatch.setattr(model_class("kernel"), "version", model_class("kernel").version + 1)
    assert cache_key(table, "kernel") != before


@pytest.mark.parametrize("damage", ["garbage", "truncated", "other_key", "wrong_values"])
def test_corrupt_entry_is_rebuilt_not_trusted(tmp_path, damage):
    table = small_table()
    cached_tabulation(table, "kernel", directory=tmp_path)
    (path,) = tmp_path.glob("*.npz")
    good = path.read_bytes()
    if damage == "garbage":
        path.write_bytes(b"not an npz at all")
    elif damage == "truncated":
        path.write_bytes(good[: len(good) // 2])
    else:
        with np.load(path) as f:
            data = {k: f[k] for k in f.files}
        if damage == "other_key":
            data["key"] = np.array("0" * 64)
        else:  # plausible numbers under the right key, checksum left stale
            data["values"] = data["values"] * 1.01
        with open(path, "wb") as out:
            np.savez(out, **data)
    stats: dict = {}
    got = cached_tabulation(table, "kernel", directory=tmp_path, stats=stats)
    assert stats == {"rebuilt": 1, "misses": 1}
    np.testing.assert_array_equal(got.grid.candela, fresh(table).grid.candela)
    assert path.read_bytes() == good  # rewritten sound (and deterministic)
    assert cached_tabulation(table, "kernel", directory=tmp_path, stats=stats) is not None
    assert stats["hits"] == 1


def test_location_and_solve_lights_use_the_cache(tmp_path, monkeypatch):
    monkeypatch.delenv("USDGONIO_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "usdgonio" / "models"
    monkeypatch.setenv("USDGONIO_CACHE_DIR", str(tmp_path / "c"))
    assert default_cache_dir() == tmp_path / "c"

    from usdgonio.solve import read_solve_lights, read_stage_scene

    stage, geometry = read_stage_scene(ROOT / "stages" / "room_downlight.usda")
    stats: dict = {}
    cold, _ = read_solve_lights(stage, geometry, cache_stats=stats)
    assert stats.get("misses", 0) >= 1 and not stats.get("hits")
    warm, _ = read_solve_lights(stage, geometry, cache_stats=stats)
    assert stats["hits"] == stats["misses"]
    plain, _ = read_solve_lights(stage, geometry, model_cache=False)
    d = fibonacci_sphere(500)
    for a, b, c in zip(cold, warm, plain):
        assert a.metadata.get("evaluated_as") == c.metadata.get("evaluated_as")
        np.testing.assert_array_equal(b.intensity(d), c.intensity(d))


def test_non_uniform_grid_round_trips_and_tolerance_is_part_of_the_key(tmp_path, monkeypatch):
    # an asymmetric table: the grid is refined where the model needs it, stored and read back
    from radiosity.gonio import cache
    from radiosity.gonio.analytic import DISTRIBUTIONS, sample_table

    table = sample_table(DISTRIBUTIONS["lobe12"], np.arange(0.0, 180.1, 10.0),
                         np.arange(0.0, 360.0, 30.0))
    stats: dict = {}
    built = cached_tabulation(table, "kernel", directory=tmp_path, stats=stats)
    assert np.ptp(np.diff(built.grid.plane_deg)) > 1e-6 or np.ptp(np.diff(built.grid.polar_deg)) > 1e-6
    read = cached_tabulation(table, "kernel", directory=tmp_path, stats=stats)
    assert stats == {"misses": 1, "hits": 1}
    d = fibonacci_sphere(5000)
    np.testing.assert_array_equal(read(d), built(d))
    assert read.flux() == built.flux()
    before = cache_key(table, "kernel")
    monkeypatch.setattr(cache, "TOLERANCE", cache.TOLERANCE / 2)
    assert cache_key(table, "kernel") != before
