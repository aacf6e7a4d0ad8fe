"""On-disk cache of tabulated luminaire models: a second solve of a stage pays nothing for them.

Building a measured model (e.g. ``kernel``) and tabulating it for the solver's inner loop takes
about a second per photometric file; the result depends only on the table (the photometry's
content, in absolute candela and its light frame), the model's name, parameters and code, and
the tabulation steps. :func:`cached_tabulation` keys an entry by a SHA-256 of all of these, so a
changed file, model, parameter or model code never reuses a stale entry.

Entries are ``<key>.npz`` files (:mod:`radiosity.npz_cache`: checksummed, rebuilt when damaged,
written atomically, a hit planned in memory first) in :func:`default_cache_dir`.
``usdgonio solve --no-cache`` bypasses it.
"""

from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..npz_cache import default_cache_dir, fetch
from . import model_class
from .table import AngularTable
from .tabulated import MAX_VALUES, TOLERANCE, TabulatedModel

__all__ = ["cached_tabulation", "default_cache_dir", "cache_key", "code_digest", "FORMAT"]

#: Layout of an entry; bump when the stored arrays change meaning (2: the grid's angles may be
#: non-uniform, refined where the model needs it; 3: the checksum covers every array).
FORMAT = 3
#: Tabulation steps [deg] of the solver's fast path (polar, plane).
STEPS = (0.5, 1.0)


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
    built = {}

    def build():
        model = built["model"] = TabulatedModel(
            table, source=source if source is not None else model_class(name)(table, **params),
            polar_step_deg=STEPS[0], plane_step_deg=STEPS[1], error_samples=0)
        return {"polar": model.grid.polar_deg, "plane": model.grid.plane_deg,
                "values": np.asarray(model.grid.candela, np.float64)}

    data = fetch(path, key, build, phase="lights", stats=stats,
                 what=f"reading the tabulated {name} model of a luminaire from {path.name}")
    if "model" in built:
        return built["model"]
    return TabulatedModel.from_grid(table, data["polar"], data["plane"], data["values"],
                                    source_name=name)
