"""On-disk cache of tabulated luminaire models: a second solve of a stage pays nothing for them.

Building a measured model (e.g. ``kernel``) and tabulating it for the solver's inner loop takes
about a second per photometric file; the result depends only on the table (the photometry's
content, in absolute candela and its light frame), the model's name, parameters and code, and
the tabulation steps. :func:`cached_tabulation` keys an entry by a SHA-256 of all of these, so a
changed file, model, parameter or model code never reuses a stale entry.

Entries are ``<key>.npz`` files holding the grid and its own key and checksum. A file that does not
load, names another key, or whose values do not match their checksum is rebuilt and overwritten,
never trusted. Writes are atomic (:mod:`radiosity.atomic`), so concurrent solves at worst both
build the same entry.

Location: ``$USDGONIO_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/usdgonio/models``, else
``~/.cache/usdgonio/models`` (:func:`default_cache_dir`). ``usdgonio solve --no-cache`` bypasses it.
"""

from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from . import model_class
from .table import AngularTable
from .tabulated import MAX_VALUES, TOLERANCE, TabulatedModel

__all__ = ["cached_tabulation", "default_cache_dir", "cache_key", "code_digest", "FORMAT"]

#: Layout of an entry; bump when the stored arrays change meaning (2: the grid's angles may be
#: non-uniform, refined where the model needs it).
FORMAT = 2
#: Tabulation steps [deg] of the solver's fast path (polar, plane).
STEPS = (0.5, 1.0)


def default_cache_dir() -> Path:
    """``$USDGONIO_CACHE_DIR``, else ``$XDG_CACHE_HOME/usdgonio/models``, else
    ``~/.cache/usdgonio/models``."""
    env = os.environ.get("USDGONIO_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "usdgonio" / "models"


@lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 of the intensity models' source code: an edited model never reads old entries."""
    h = hashlib.sha256()
    for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
        if path.name != "cache.py":
            h.update(path.name.encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def table_digest(table: AngularTable) -> str:
    """SHA-256 of a table's content: angles, candela, light frame, periodicity."""
    h = hashlib.sha256()
    for array in (table.polar_deg, table.plane_deg, table.candela, table.rotation):
        a = np.ascontiguousarray(array, dtype=np.float64)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(bytes([bool(table.periodic)]))
    return h.hexdigest()


def cache_key(table: AngularTable, name: str, params: dict | None = None) -> str:
    """The entry's key: the table's content, the model's name, version, parameters and code,
    the tabulation's steps, tolerance and size bound, and the entry format."""
    cls = model_class(name)
    spec = {"format": FORMAT, "model": name, "version": int(cls.version),
            "params": sorted((str(k), repr(v)) for k, v in (params or {}).items()),
            "steps": STEPS, "tolerance": TOLERANCE, "max_values": MAX_VALUES,
            "code": code_digest(), "table": table_digest(table)}
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()


def _values_digest(values: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(values, dtype=np.float64).tobytes()).hexdigest()


def _load(path: Path, key: str) -> dict | None:
    """The entry's arrays if ``path`` is a sound entry of ``key``, else ``None``."""
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in ("key", "checksum", "polar", "plane", "values")}
    except Exception:  # noqa: BLE001 - a damaged file fails in many ways: all mean "rebuild"
        return None
    values = data["values"]
    ok = (str(data["key"]) == key and values.ndim == 2
          and values.shape == (len(data["plane"]), len(data["polar"]))
          and values.dtype == np.float64 and np.all(np.isfinite(values))
          and str(data["checksum"]) == _values_digest(values))
    return data if ok else None


def _store(path: Path, key: str, model: TabulatedModel) -> None:
    from ..atomic import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    values = model.grid.candela
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as out:
            np.savez(out, key=np.array(key), checksum=np.array(_values_digest(values)),
                     polar=model.grid.polar_deg, plane=model.grid.plane_deg, values=values)


def cached_tabulation(table: AngularTable, name: str, params: dict | None = None, *,
                      source=None, directory: str | os.PathLike | None = None,
                      stats: dict | None = None) -> TabulatedModel:
    """The solver's tabulated fast path of model ``name`` (with ``params``) of ``table``.

    Read from the cache in ``directory`` (default :func:`default_cache_dir`) when a sound entry
    exists; else built (from ``source``, the already built model, if given) and stored. A cache
    directory that cannot be written is not an error: the model is then simply not stored.
    ``stats`` (optional dict) counts ``hits``, ``misses`` and ``rebuilt`` (corrupt entries).
    """
    params = dict(params or {})
    key = cache_key(table, name, params)
    path = Path(directory if directory is not None else default_cache_dir()) / f"{key}.npz"
    counts = stats if stats is not None else {}
    if path.exists():
        from .. import memory

        plan = memory.active()
        if plan is not None:
            # the entry's arrays (uncompressed: its size on disk), and the checksum's copy
            plan.require("lights", 2 * path.stat().st_size,
                         f"reading the tabulated {name} model of a luminaire from {path.name}")
        data = _load(path, key)
        if data is not None:
            counts["hits"] = counts.get("hits", 0) + 1
            return TabulatedModel.from_grid(table, data["polar"], data["plane"], data["values"],
                                            source_name=name)
        counts["rebuilt"] = counts.get("rebuilt", 0) + 1
    counts["misses"] = counts.get("misses", 0) + 1
    if source is None:
        source = model_class(name)(table, **params)
    model = TabulatedModel(table, source=source, polar_step_deg=STEPS[0],
                           plane_step_deg=STEPS[1], error_samples=0)
    try:
        _store(path, key, model)
    except OSError:
        pass  # a read-only or full cache directory only costs the next solve the rebuild
    return model
