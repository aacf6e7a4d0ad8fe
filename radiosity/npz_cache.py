"""Sound on-disk entries of derived arrays, shared by the luminaire models' cache
(:mod:`radiosity.gonio.cache`) and the solver meshes' (:mod:`radiosity.hr.mesh_cache`).

An entry is one ``.npz`` file: named arrays, the entry's key (a SHA-256 the caller computes from
everything the arrays depend on: inputs, options, code) and a checksum of the arrays.
:func:`fetch` returns the arrays of a sound entry, or builds, stores and returns them. A file
that does not load, names another key or fails its checksum is rebuilt and overwritten, never
trusted. Writes are atomic (:mod:`radiosity.atomic`), so concurrent solves at worst both build
the same entry; a directory that cannot be written only costs the next solve the rebuild.
Before a hit is read, the memory plan in force (:mod:`radiosity.memory`) is asked for twice the
file's size: the arrays, uncompressed, and the checksum's copy.

Location: ``$USDGONIO_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/usdgonio/models``, else
``~/.cache/usdgonio/models`` (:func:`default_cache_dir`).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["default_cache_dir", "checksum", "read_entry", "write_entry", "fetch"]


def default_cache_dir() -> Path:
    """``$USDGONIO_CACHE_DIR``, else ``$XDG_CACHE_HOME/usdgonio/models``, else
    ``~/.cache/usdgonio/models``."""
    env = os.environ.get("USDGONIO_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "usdgonio" / "models"


def checksum(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 of named arrays: each one's name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def read_entry(path: Path, key: str) -> dict[str, np.ndarray] | None:
    """The arrays of ``path`` if it is a sound entry of ``key`` (loads, names ``key``, matches
    its checksum), else None."""
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception:  # noqa: BLE001 - a damaged file fails in many ways: all mean "rebuild"
        return None
    stored_key, stored_sum = data.pop("key", None), data.pop("checksum", None)
    if stored_key is None or stored_sum is None or str(stored_key) != key:
        return None
    return data if str(stored_sum) == checksum(data) else None


def write_entry(path: Path, key: str, arrays: dict[str, np.ndarray]) -> None:
    """Store ``arrays`` as the entry of ``key`` at ``path``, atomically."""
    from .atomic import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as out:
            np.savez(out, key=np.array(key), checksum=np.array(checksum(arrays)), **arrays)


def fetch(path: Path, key: str, build: Callable[[], dict[str, np.ndarray]], *, phase: str,
          what: str, stats: dict | None = None) -> dict[str, np.ndarray]:
    """The arrays of entry ``key`` at ``path``: read when sound, else ``build()`` and stored.
    ``phase`` and ``what`` name the read in the memory plan's message (``"lights"``, ``"reading
    the tabulated kernel model of a luminaire from <file>"``). ``stats`` (optional dict) counts
    ``hits``, ``misses`` and ``rebuilt`` (damaged entries)."""
    counts = stats if stats is not None else {}
    if path.exists():
        from . import memory

        plan = memory.active()
        if plan is not None:
            plan.require(phase, 2 * path.stat().st_size, what)
        data = read_entry(path, key)
        if data is not None:
            counts["hits"] = counts.get("hits", 0) + 1
            return data
        counts["rebuilt"] = counts.get("rebuilt", 0) + 1
    counts["misses"] = counts.get("misses", 0) + 1
    arrays = build()
    try:
        write_entry(path, key, arrays)
    except OSError:
        pass  # a read-only or full cache directory only costs the next solve the rebuild
    return arrays
