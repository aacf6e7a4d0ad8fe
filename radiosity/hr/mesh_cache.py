"""On-disk cache of solver meshes: a second solve of the same geometry does not remesh it.

The root patches (:func:`radiosity.hr.mesh.build_solver_mesh`) depend only on the input's
triangles and materials, the patch budget and the remesher's options -- not on the lights, so a
user iterating on luminaires, or solving sensors and then lightmaps of one stage, remeshes once.
Building them costs pymeshlab's import (~0.3 s of CPU: it loads its ~100 filter plugins) and
the remesh itself (seconds on 10^5-10^6 input triangles). An entry is keyed by a SHA-256 of
every input mesh's points, triangles, reflectances and sidedness (in order: the simplification
works mesh by mesh), the build's parameters, the source of the mesh modules, pymeshlab's
version and :data:`FORMAT`; a changed scene, option or code never reads a stale entry.

Entries are ``mesh-<key>.npz`` beside the luminaire models' (:mod:`radiosity.npz_cache`:
checksummed, rebuilt when damaged, written atomically, a hit planned in memory first;
``usdgonio solve --no-cache`` bypasses both).
"""

from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..npz_cache import fetch

__all__ = ["cached_solver_mesh", "mesh_key", "FORMAT"]

#: Layout of an entry; bump when the stored arrays change meaning (2: the checksum covers
#: every array).
FORMAT = 2
_ARRAYS = ("tri", "rho", "material", "flipped")


@lru_cache(maxsize=1)
def _code_digest() -> str:
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for name in ("mesh.py", "mesh_cache.py"):
        h.update(name.encode())
        h.update((here / name).read_bytes())
    try:
        from importlib.metadata import version

        h.update(version("pymeshlab").encode())
    except Exception:  # noqa: BLE001 - not installed / no metadata: the code digest still keys
        h.update(b"pymeshlab?")
    return h.hexdigest()


def _update(h, a, dtype) -> None:
    a = np.ascontiguousarray(a, dtype=dtype)
    h.update(str(a.shape).encode())
    h.update(a.tobytes())


def mesh_key(scene, params: dict) -> str:
    """The entry's key: each mesh's arrays (a Scene is a list of meshes; anything else is read
    through :func:`~radiosity.hr.mesh.scene_arrays`), ``params``, the code and the format."""
    from .mesh import scene_arrays

    h = hashlib.sha256()
    meshes = list(scene) if isinstance(scene, list) else [None]
    for m in meshes:
        if m is None:
            pts, tri, refl, ds = scene_arrays(scene)
        else:
            pts, tri = m.points, m.triangles
            refl = np.broadcast_to(np.asarray(m.reflectance, float),
                                   (len(np.asarray(tri).reshape(-1, 3)),))
            ds = bool(getattr(m, "double_sided", False))
        _update(h, np.asarray(pts).reshape(-1, 3), np.float64)
        _update(h, np.asarray(tri).reshape(-1, 3), np.int64)
        _update(h, refl, np.float64)
        _update(h, ds, np.bool_)
    spec = {"format": FORMAT, "params": sorted((str(k), repr(v)) for k, v in params.items()),
            "code": _code_digest(), "meshes": len(meshes), "scene": h.hexdigest()}
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()


def cached_solver_mesh(scene, build, directory: str | os.PathLike, params: dict,
                       stats: dict | None = None):
    """``build(scene, **params)`` (a :class:`~radiosity.hr.mesh.SolverMesh`), read from the
    cache in ``directory`` when a sound entry exists, else built and stored (a directory that
    cannot be written only costs the next solve the rebuild). ``stats`` (optional dict) counts
    ``hits``, ``misses`` and ``rebuilt`` (damaged entries)."""
    from .mesh import SolverMesh

    key = mesh_key(scene, params)
    path = Path(directory) / f"mesh-{key}.npz"
    built = {}

    def arrays():
        mesh = built["mesh"] = build(scene, **params)
        return {**{n: getattr(mesh, n) for n in _ARRAYS},
                "target_length": np.array(float(mesh.target_length))}

    data = fetch(path, key, arrays, phase="indirect", stats=stats,
                 what=f"reading the solver mesh from {path.name}")
    if "mesh" in built:
        return built["mesh"]
    return SolverMesh(**{n: data[n] for n in _ARRAYS},
                      target_length=float(data["target_length"]))
